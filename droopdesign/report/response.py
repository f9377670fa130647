"""Before / after figure and summary lines of a design's response.

For the EMT validation (else the phasor one), the run with the config's gains (*before*, dashed) and
the one with the designed gains (*after*, solid) are overlaid in one figure of four panels (P, Q,
the droop voltage |E| line-to-line rms and f of every inverter, per unit by default), each
inverter in its own colour; the title gives both runs' worst P and Q settling time and
overshoot and the frequency's peak deviation (docs/metrics.md).
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

from droopdesign import names
from droopdesign.pipeline.design import DesignRun
from droopdesign.report.files import write_atomic
from droopdesign.report.run_figures import before_after_png, per_unit_bases, traces
from droopdesign.report.simulation import output_lines


def _summary_text(s: dict[str, Any]) -> str:
    return (
        f"settling P/Q {s['p_settling_s'] * 1e3:.1f}/{s['q_settling_s'] * 1e3:.1f} ms, "
        f"overshoot {s['p_overshoot_pct']:.0f}/{s['q_overshoot_pct']:.0f} %, "
        f"f peak {s['f_peak_mhz']:.1f} mHz"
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


#: (figure, label, scale, format, unit) of the before/after summary lines.
_LINE_FIGURES = (
    ("p_settling_s", "P settling", 1e3, ".1f", "ms"),
    ("q_settling_s", "Q settling", 1e3, ".1f", "ms"),
    ("p_overshoot_pct", "P overshoot", 1.0, ".1f", "%"),
    ("q_overshoot_pct", "Q overshoot", 1.0, ".1f", "%"),
    ("p_ise_sum_s", "P ISE", 1.0, ".4f", "s"),
    ("q_ise_sum_s", "Q ISE", 1.0, ".4f", "s"),
    ("f_peak_mhz", "f peak", 1.0, ".2f", "mHz"),
    ("rocof_hz_s", "RoCoF", 1.0, ".3g", "Hz/s"),
    ("v_deviation_pct", "|ΔV|", 1.0, ".3f", "%"),
)


def _figure_text(tr: dict[str, Any], key: str, label: str, scale: float, f: str, unit: str) -> str:
    v = tr[key]
    b, a = format(v["before"] * scale, f), format(v["after"] * scale, f)
    at = v.get("after_output")
    where = f" ({_short(v.get('before_output'))} -> {_short(at)})" if at else ""
    return f"{label} {b} -> {a} {unit}{where}"


def _short(output: Any) -> str:
    """The inverter of an output key (``DG2.q_var`` → ``DG2``)."""
    return str(output).rpartition(".")[0] or str(output)


def before_after_lines(run: DesignRun) -> list[str]:
    """Summary lines: per validation, before → after of the traded figures, each with the
    inverter it is worst at (before -> after)."""
    lines = []
    for label, rec in run.before_after.get("runs", {}).items():
        if "trade" not in rec:
            lines.append(f"response {label}: {rec.get('note', '')}")
            continue
        tr = rec["trade"]
        parts = [_figure_text(tr, *fig) for fig in _LINE_FIGURES if fig[0] in tr]
        lines.append(f"response {label} (before -> after, worst output): " + ", ".join(parts))
        for tag in ("before", "after"):
            per = rec.get(f"{tag}_outputs")
            if isinstance(per, dict):
                lines += [f"  {tag} {ln.strip()}" for ln in output_lines(per)]
    return lines


def performance_record(run: DesignRun) -> dict[str, Any] | None:
    """The ``[design.performance]`` limits as given (None when there are none)."""
    perf = run.spec.performance
    return None if perf is None else {k: v for k, v in asdict(perf).items() if v is not None}
