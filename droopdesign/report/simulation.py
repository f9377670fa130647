"""Export a `SimulationRun`: time series (CSV), verdict (JSON) and figures (PNG, drawn by
`droopdesign.report.run_figures`)."""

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
    decimated,  # noqa: F401
)
from droopdesign.report.files import dumps, write_atomic
from droopdesign.report.provenance import config_record
from droopdesign.report.run_figures import (
    Traces,
    figure_names,
    per_unit_bases,
    traces,
    write_run_figures,
)


def timeseries_csv(run: SimulationRun) -> str:
    """All outputs as CSV (RFC 4180, fields quoted where needed), first column ``t_s``.

    Column names are the output keys ``<element>.<quantity>`` (the quantity after the last dot),
    so any printable element name survives a round trip through `csv.reader`. The numbers are
    written by pyarrow's CSV writer in one call, each as the shortest text that reads back as
    the same float64 (``nan``, ``inf`` and ``-0`` included): the file holds the run's arrays
    exactly.
    """
    import pyarrow as pa
    import pyarrow.csv as pa_csv

    res = run.result
    names = list(res.outputs)
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(["t_s", *names])
    cols = [np.ascontiguousarray(res.t_s, float)]
    cols += [np.ascontiguousarray(res.outputs[k], float) for k in names]
    # from the buffers: pa.array(ndarray) would import pandas (0.3 s) to look for its types
    arrays = [pa.Array.from_buffers(pa.float64(), c.size, [None, pa.py_buffer(c)]) for c in cols]
    table = pa.Table.from_arrays(arrays, names=[f"c{j}" for j in range(len(cols))])
    body = pa.BufferOutputStream()
    pa_csv.write_csv(table, body, pa_csv.WriteOptions(include_header=False))
    return buf.getvalue() + body.getvalue().to_pybytes().decode("ascii")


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
        "per_unit": per_unit_bases(run.config),
    }


def _verdict_line(run: SimulationRun) -> str:
    """PASS, or FAIL with its first reason (cut and wrapped to fit a figure's title)."""
    v = run.verdict
    if v.passed:
        return "PASS"
    first = v.reasons[0] if v.reasons else "no reason recorded"
    short = textwrap.shorten(first, width=150, placeholder=" …")
    return "FAIL\n" + "\n".join(textwrap.wrap(short, width=78))


def figure_title(run: SimulationRun) -> str:
    """The title of a run's figures: system, backend and verdict."""
    return f"{run.config.system.name}: {run.result.backend}, verdict {_verdict_line(run)}"


def run_traces(run: SimulationRun, units: str = "pu") -> Traces:
    """The run's signals as its figures draw them (`droopdesign.report.run_figures`)."""
    res = run.result
    invs = tuple(run.system.network.inverter_names)
    return traces(res.t_s, res.outputs, invs, per_unit_bases(run.config), units)


def write_simulation(
    run: SimulationRun, out: str | Path, figures: str = "main", units: str = "pu"
) -> list[Path]:
    """Write timeseries.csv, verdict.json and the figures to `out`; returns the paths.

    Parameters
    ----------
    run : SimulationRun
    out : str or Path
        The folder (made if missing).
    figures : {"main", "all", "none"}
        ``main``: ``response.png`` (P, Q, |E|, f of every inverter); ``all``: also
        ``loads.png`` and ``epll.png`` (`droopdesign.report.run_figures`); ``none``.
    units : {"pu", "si"}
        The figures' units: per unit on each unit's rating, or SI.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        write_atomic(out / "timeseries.csv", timeseries_csv(run)),
        write_atomic(out / "verdict.json", dumps(simulation_dict(run))),
    ]
    names = figure_names(figures)
    if names:
        paths += write_run_figures(run_traces(run, units), figure_title(run), out, names)
    return paths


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
