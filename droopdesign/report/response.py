"""Before / after figure and summary lines of a design's response.

For the EMT validation (else the phasor one), the run with the config's gains (*before*, dashed) and
the one with the designed gains (*after*, solid) are overlaid in one figure of four panels (P, Q,
the droop voltage |E| line-to-line rms and f of every inverter, per unit by default), each
inverter in its own colour; the title gives both runs' worst settling time, largest overshoot
and summed ISE.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

from droopdesign import names
from droopdesign.pipeline.design import DesignRun
from droopdesign.report.files import write_atomic
from droopdesign.report.run_figures import before_after_png, per_unit_bases, traces


def _summary_text(s: dict[str, Any]) -> str:
    return (
        f"settling {s['worst_settling_time_s'] * 1e3:.1f} ms, overshoot "
        f"{s['max_overshoot_pct']:.0f} %, ISE {s['ise_sum_s']:.4f} s"
    )


def figure_label(run: DesignRun) -> str | None:
    """The validation the before/after figures show: EMT with the low-pass measurement A
    assumes when it ran, else the first (phasor)."""
    labels = [
        lb
        for lb in run.validation_labels
        if "before" in run.before_after.get("runs", {}).get(lb, {})
    ]
    if not labels:
        return None
    return names.EMT if names.EMT in labels else labels[0]


def before_after_figures(run: DesignRun, out: Path, units: str = "pu") -> list[Path]:
    """``before_after_<label>.png`` for the validation `figure_label` picks: P, Q, |E| and f
    of every inverter (`droopdesign.report.run_figures.before_after_png`), per unit or SI."""
    paths: list[Path] = []
    runs = run.before_after.get("runs", {})
    drawn = figure_label(run)
    bases = per_unit_bases(run.config)
    for label, before, after in zip(
        run.validation_labels, run.validations_before, run.validations, strict=False
    ):
        rec = runs.get(label, {})
        if label != drawn or "before" not in rec:
            continue
        t_first = min([ev.t_s for ev in after.scenario.events], default=0.0)
        title = (
            f"{run.config.system.name}, {label}: before (dashed) {_summary_text(rec['before'])}"
            f"\nafter (solid) {_summary_text(rec['after'])}"
        )
        invs = tuple(i.name for i in run.config.inverters)
        tb, ta = (
            traces(r.result.t_s, r.result.outputs, invs, bases, units) for r in (before, after)
        )
        png = before_after_png(tb, ta, title, max(0.0, t_first - 0.05))
        paths.append(write_atomic(out / f"before_after_{label}.png", png))
    return paths


def before_after_lines(run: DesignRun) -> list[str]:
    """Summary lines: per validation, before → after of the traded figures."""
    lines = []
    for label, rec in run.before_after.get("runs", {}).items():
        if "trade" not in rec:
            lines.append(f"response {label}: {rec.get('note', '')}")
            continue
        tr = rec["trade"]
        lines.append(
            f"response {label} (before -> after): settling "
            f"{tr['worst_settling_time_s']['before'] * 1e3:.1f} -> "
            f"{tr['worst_settling_time_s']['after'] * 1e3:.1f} ms, overshoot "
            f"{tr['max_overshoot_pct']['before']:.1f} -> {tr['max_overshoot_pct']['after']:.1f} %,"
            f" ISE {tr['ise_sum_s']['before']:.4f} -> {tr['ise_sum_s']['after']:.4f} s, "
            f"|Δf| {tr['f_max_deviation_hz']['before']:.4f} -> "
            f"{tr['f_max_deviation_hz']['after']:.4f} Hz, |ΔV| "
            f"{tr['v_max_deviation_v']['before']:.3f} -> {tr['v_max_deviation_v']['after']:.3f} V"
        )
    return lines


def performance_record(run: DesignRun) -> dict[str, Any] | None:
    """The ``[design.performance]`` limits as given (None when there are none)."""
    perf = run.spec.performance
    return None if perf is None else {k: v for k, v in asdict(perf).items() if v is not None}
