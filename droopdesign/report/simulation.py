"""Export a `SimulationRun`: time series (CSV), verdict (JSON) and paper-like figures (PNG)."""

from __future__ import annotations

import csv
import io
import textwrap
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from droopdesign import __version__
from droopdesign.pipeline import SimulationRun
from droopdesign.report.figures import (  # FIGURE_POINTS, decimated: re-exported
    FIGURE_POINTS,  # noqa: F401
    decimated,
    fixed_layout,
    new_figure,
    png_bytes,
)
from droopdesign.report.files import dumps, write_atomic
from droopdesign.report.provenance import config_record


def timeseries_csv(run: SimulationRun) -> str:
    """All outputs as CSV (RFC 4180, fields quoted where needed), first column ``t_s``.

    Column names are the output keys ``<element>.<quantity>`` (the quantity after the last dot),
    so any printable element name survives a round trip through `csv.reader`.
    """
    res = run.result
    names = list(res.outputs)
    data = np.column_stack([res.t_s] + [res.outputs[k] for k in names])
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["t_s", *names])
    # Numbers never need quoting: one %-format per row (as f"{x:.10g}" each, twice as fast).
    row_fmt = ",".join(["%.10g"] * data.shape[1])
    buf.write("".join(row_fmt % tuple(row) + "\n" for row in data.tolist()))
    return buf.getvalue()


def output_element(key: str) -> str:
    """The element of the output key ``<element>.<quantity>`` (element names may hold dots)."""
    return key.rpartition(".")[0]


def simulation_dict(run: SimulationRun) -> dict[str, Any]:
    """The verdict and the run's metadata as a JSON-ready dict."""
    sc = run.scenario
    return {
        "droopdesign_version": __version__,
        "version": __version__,
        "config": config_record(run.config.source, run.config.source_text),
        "system": run.config.system.name,
        "backend": run.result.backend,
        "measurement": sc.measurement,
        "status": run.result.status,
        "message": run.result.message,
        "wall_time_s": run.wall_s,
        "solver_steps": run.result.solver_steps,
        "scenario": {
            "t_end_s": sc.t_end_s,
            "dt_s": sc.dt_s,
            "rtol": sc.rtol,
            "atol": sc.atol,
            "events": [asdict(e) for e in sc.events],
            "initialization": "from the computed equilibrium (t = 0), set-point steps at the event times",
        },
        **run.verdict.to_dict(),
        # the run's notes (command-line overrides) and the verdict's, neither hiding the other
        "notes": [*run.notes, *run.verdict.notes],
    }


def _verdict_line(run: SimulationRun) -> str:
    """PASS, or FAIL with its first reason (cut and wrapped to fit a figure's title)."""
    v = run.verdict
    if v.passed:
        return "PASS"
    first = v.reasons[0] if v.reasons else "no reason recorded"
    short = textwrap.shorten(first, width=150, placeholder=" …")
    return "FAIL\n" + "\n".join(textwrap.wrap(short, width=78))


def _figures(run: SimulationRun, out: Path) -> list[Path]:
    """The four PNGs of a run, each drawn once on the Agg canvas from decimated series."""
    res = run.result
    t = res.t_s
    invs = run.system.network.inverter_names
    loads = sorted({output_element(k) for k in res.outputs if k.startswith("load@")})
    title = f"{run.config.system.name}: {res.backend}, verdict {_verdict_line(run)}"
    n_title = title.count("\n") + 1
    paths = []

    def save(fig, name: str, axes_titles: int = 1) -> None:
        fig.suptitle(title, y=1.0 - 0.08 / fig.get_figheight(), va="top")
        fixed_layout(fig, title_lines=n_title + axes_titles)
        paths.append(write_atomic(out / name, png_bytes(fig, dpi=110)))

    for group, label, fname in (
        (invs, "inverter", "power_inverters.png"),
        (loads, "load", "power_loads.png"),
    ):
        if not group:
            continue
        fig, ax = new_figure((8, 6), 2, 1, sharex=True)
        for name in group:
            ax[0].plot(*decimated(t, res.outputs[f"{name}.p_w"] / 1e3), label=name)
            ax[1].plot(*decimated(t, res.outputs[f"{name}.q_var"] / 1e3), label=name)
        ax[0].set_ylabel("P (kW)")
        ax[1].set_ylabel("Q (kvar)")
        ax[1].set_xlabel("t (s)")
        ax[0].legend(loc="best", fontsize=8)
        ax[0].set_title(f"real and reactive power of each {label}")
        save(fig, fname)

    fig, ax = new_figure((8, 3.5))
    peak = np.sqrt(2.0 / 3.0)
    for name in invs:
        ax.plot(*decimated(t, res.outputs[f"{name}.v_ll_v"] * peak), label=f"{name} commanded")
        if f"{name}.epll_v_amp_v" in res.outputs:
            amp = res.outputs[f"{name}.epll_v_amp_v"]
            ax.plot(*decimated(t, amp), "--", label=f"{name} E-PLL")
    ax.set_ylabel("phase-to-neutral peak (V)")
    ax.set_xlabel("t (s)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("voltage amplitude of each inverter")
    save(fig, "voltage.png")

    fig, ax = new_figure((8, 3.5))
    for name in invs:
        ax.plot(*decimated(t, res.outputs[f"{name}.f_hz"]), label=f"{name} droop")
        if f"{name}.epll_f_hz" in res.outputs:
            ax.plot(*decimated(t, res.outputs[f"{name}.epll_f_hz"]), "--", label=f"{name} E-PLL")
    ax.set_ylabel("frequency (Hz)")
    ax.set_xlabel("t (s)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("frequency of each inverter")
    save(fig, "frequency.png")
    return paths


def write_simulation(run: SimulationRun, out: str | Path) -> list[Path]:
    """Write timeseries.csv, verdict.json and the figures to `out`; returns the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        write_atomic(out / "timeseries.csv", timeseries_csv(run)),
        write_atomic(out / "verdict.json", dumps(simulation_dict(run))),
    ]
    return paths + _figures(run, out)


def metrics_line(s: dict[str, Any]) -> str:
    """One line of a run's response metrics (`droopdesign.validate.metrics` summary: the worst
    output of each metric)."""
    return (
        f"response (worst output; docs/metrics.md): settling P {s['p_settling_s'] * 1e3:.1f} ms "
        f"({s['p_settling_output']}), Q {s['q_settling_s'] * 1e3:.1f} ms "
        f"({s['q_settling_output']}); overshoot P {s['p_overshoot_pct']:.1f} % "
        f"({s['p_overshoot_output']}), Q {s['q_overshoot_pct']:.1f} % ({s['q_overshoot_output']})"
        f"; ISE P {s['p_ise_sum_s']:.4g} s, Q {s['q_ise_sum_s']:.4g} s (summed); f peak "
        f"{s['f_peak_mhz']:.1f} mHz ({s['f_peak_output']}), RoCoF {s['rocof_hz_s']:.3g} Hz/s, "
        f"settling {s['f_settling_s'] * 1e3:.1f} ms (±10 mHz); V {s['v_deviation_pct']:.3g} % "
        f"({s['v_deviation_output']})"
    )


def output_lines(outputs: dict[str, dict[str, float]], indent: str = "  ") -> list[str]:
    """One line per inverter of every output's figures (`ResponseMetrics.to_dict` outputs):
    P and Q settling, overshoot, ISE; f peak deviation and settling; V deviation."""
    by: dict[str, dict[str, dict[str, float]]] = {}
    for key, figs in outputs.items():
        name, _, quantity = key.rpartition(".")
        by.setdefault(name, {})[quantity] = figs
    lines = []
    for name, q in by.items():
        parts = []
        for quantity, label in (("p_w", "P"), ("q_var", "Q")):
            if quantity in q:
                f = q[quantity]
                parts.append(
                    f"{label} {f['settling_time_s'] * 1e3:.1f} ms, {f['overshoot_pct']:.1f} %, "
                    f"ISE {f['ise_s']:.3g} s"
                )
        if "f_hz" in q:
            f = q["f_hz"]
            parts.append(
                f"f {f['f_peak_mhz']:.1f} mHz, {f['settling_time_s'] * 1e3:.1f} ms, RoCoF "
                f"{f['rocof_hz_s']:.3g} Hz/s"
            )
        if "v_ll_v" in q:
            parts.append(f"V {q['v_ll_v']['v_deviation_pct']:.3g} %")
        lines.append(f"{indent}{name}: " + "; ".join(parts))
    return lines


def simulation_text(run: SimulationRun) -> str:
    """A short readable summary: status, verdict, reasons, equilibrium errors, slowest settling."""
    v = run.verdict
    lines = [
        f"{run.config.system.name} ({run.config.source}): {run.result.backend}, "
        f"measurement {run.scenario.measurement}, {run.result.t_s.size} samples in {run.wall_s:.2f} s "
        f"({run.result.solver_steps} solver steps)",
        *(f"note: {n}" for n in run.notes),
        f"simulation status: {run.result.status} {run.result.message}".rstrip(),
        f"verdict: {'PASS' if v.passed else 'FAIL'}",
    ]
    shown = 8
    lines += [f"  - {r}" for r in v.reasons[:shown]]
    if len(v.reasons) > shown:
        lines.append(f"  - ... and {len(v.reasons) - shown} more (verdict.json)")
    lines += [f"  note: {note}" for note in v.notes]
    if v.equilibrium_error:
        worst = max(v.equilibrium_error, key=v.equilibrium_error.get)
        lines.append(
            f"largest deviation from the predicted equilibrium: {worst} {v.equilibrium_error[worst] * 100:.3g} % of its step"
        )
    if v.metrics is not None:
        lines.append(metrics_line(v.metrics.summary()))
        lines += output_lines(v.metrics.to_dict()["outputs"])
    strong = [m for m in v.identified_modes if m["well_excited"]]
    for m in strong:
        lines.append(
            f"identified mode {m['re']:9.3f} {m['im']:+9.3f}j  (A: {m['nearest_re']:.3f} "
            f"{m['nearest_im']:+.3f}j, {m['rel_error'] * 100:.2f} %, energy {m['energy']:.2f})"
        )
    return "\n".join(lines) + "\n"
