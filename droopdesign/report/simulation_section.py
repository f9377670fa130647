"""The report sections of a simulation record (`verdict.json`, written by
`droopdesign.report.simulation`)."""

from __future__ import annotations

import math
from typing import Any

from droopdesign.report.blocks import (
    _MAX_ROWS,
    MISSING,
    Block,
    Bullets,
    KeyValues,
    Run,
    Section,
    Table,
    Text,
    _config_blocks,
    _eigen_table,
    _is_num,
    _other_fields,
    _safe,
    fcomplex,
    fnum,
    fvalue,
    generic_blocks,
    records_table,
)
from droopdesign.report.paper import (
    damping,
)

# ---------------------------------------------------------------------------------------------
# simulate


_SIM_KNOWN = (
    "droopdesign_version",
    "version",
    "config",
    "system",
    "backend",
    "measurement",
    "status",
    "message",
    "wall_time_s",
    "notes",
    "scenario",
    "verdict",
    "reasons",
    "simulation_status",
    "settled",
    "equilibrium_error_rel_step",
    "settling_time_s",
    "overshoot_pct",
    "predicted_final",
    "simulated_final",
    "identified_modes",
    "model_level",
    "model_eigenvalues",
    "tolerances",
    "response_metrics",
)

#: (summary key, output key, label, format, scale) of the response metrics' summary rows
#: (`droopdesign.validate.metrics`, docs/metrics.md).
_RESPONSE_ROWS = (
    ("p_settling_s", "p_settling_output", "worst P settling, 2 % band (ms)", ".1f", 1e3),
    ("q_settling_s", "q_settling_output", "worst Q settling, 2 % band (ms)", ".1f", 1e3),
    ("p_overshoot_pct", "p_overshoot_output", "worst P overshoot (% of step)", ".3g", 1.0),
    ("q_overshoot_pct", "q_overshoot_output", "worst Q overshoot (% of step)", ".3g", 1.0),
    ("p_ise_s", "p_ise_output", "worst P ISE (s)", ".4g", 1.0),
    ("q_ise_s", "q_ise_output", "worst Q ISE (s)", ".4g", 1.0),
    ("p_ise_sum_s", None, "summed P ISE (s)", ".4g", 1.0),
    ("q_ise_sum_s", None, "summed Q ISE (s)", ".4g", 1.0),
    ("f_peak_mhz", "f_peak_output", "frequency peak deviation (mHz)", ".4g", 1.0),
    ("rocof_hz_s", "rocof_output", "RoCoF over 100 ms (Hz/s)", ".4g", 1.0),
    ("f_settling_s", "f_settling_output", "frequency settling, ±10 mHz (ms)", ".1f", 1e3),
    ("f_nadir_hz", None, "frequency nadir (Hz)", ".6g", 1.0),
    ("f_zenith_hz", None, "frequency zenith (Hz)", ".6g", 1.0),
    ("v_deviation_pct", "v_deviation_output", "voltage peak deviation (% of nominal)", ".3g", 1.0),
)
#: (per-output key, column label, format, scale) of the per-output table.
_RESPONSE_COLUMNS = (
    ("reference_step", "reference step", ".5g", 1.0),
    ("settling_time_s", "settling (ms)", ".1f", 1e3),
    ("overshoot_pct", "overshoot (%)", ".3g", 1.0),
    ("ise_s", "ISE (s)", ".4g", 1.0),
    ("f_peak_mhz", "peak Δf (mHz)", ".4g", 1.0),
    ("rocof_hz_s", "RoCoF (Hz/s)", ".4g", 1.0),
    ("v_deviation_pct", "peak ΔV (%)", ".3g", 1.0),
)


def _response(m: Any) -> list[Block]:
    """The response metrics of a run: the worst output of every metric, then every output's
    figures."""
    if not isinstance(m, dict):
        return [Text("no response metrics (the run failed)", "note")]
    rows = []
    for k, at, label, f, sc in _RESPONSE_ROWS:
        v = m.get(k)
        text = fnum(v * sc, f) if _is_num(v) else fvalue(v)
        rows.append((label, f"{text} ({fvalue(m.get(at))})" if at and m.get(at) else text))
    blocks: list[Block] = [KeyValues(rows, "response (the worst output of each metric)")]
    per = m.get("outputs")
    if isinstance(per, dict) and per:
        table = [
            [
                k,
                *(
                    fnum(v[c] * sc, f) if isinstance(v, dict) and _is_num(v.get(c)) else ""
                    for c, _, f, sc in _RESPONSE_COLUMNS
                ),
            ]
            for k, v in per.items()
        ]
        blocks.append(
            Table(
                ["output", *(label for _, label, _, _ in _RESPONSE_COLUMNS)],
                table,
                "response per output",
                collapsed=True,
            )
        )
    return blocks


def _before_after(ba: Any) -> list[Block]:
    """The design's response against the config's gains, per validation scenario."""
    runs = ba.get("runs") if isinstance(ba, dict) else None
    if not isinstance(runs, dict) or not runs:
        return [Text("no before/after runs (not simulated)", "note")]
    blocks: list[Block] = []
    for label, rec in runs.items():
        trade = rec.get("trade") if isinstance(rec, dict) else None
        if not isinstance(trade, dict):
            blocks.append(Text(f"{label}: {fvalue(rec)}", "note"))
            continue
        rows = [
            [
                k,
                _at(fnum(v.get("before")), v.get("before_output")),
                _at(fnum(v.get("after")), v.get("after_output")),
                "better" if v.get("better") else "worse or equal",
            ]
            for k, v in trade.items()
            if isinstance(v, dict)
        ]
        tones = [
            "pass" if v.get("better") else "fail" for v in trade.values() if isinstance(v, dict)
        ]
        blocks.append(
            Table(
                ["figure", "config's gains (worst at)", "design (worst at)", ""],
                rows,
                f"{label}: response before and after",
                row_tones=tones,
            )
        )
    steady = ba.get("steady_state")
    if isinstance(steady, dict) and steady:
        rows = [[k, fnum(v.get("before")), fnum(v.get("after"))] for k, v in steady.items()]
        blocks.append(
            Table(
                ["figure (load step)", "config's gains", "design"],
                rows,
                "steady state of the load step (magnitudes)",
            )
        )
    return blocks


def _at(value: str, output: Any) -> str:
    """`value` with the output it is worst at, when named."""
    return f"{value} ({fvalue(output)})" if output else value


def _verdict_text(verdict: Any, what: str = "verdict") -> Text:
    if isinstance(verdict, str) and verdict.lower() in ("pass", "passed", "ok"):
        return Text(f"{what}: PASS", "pass")
    if isinstance(verdict, bool):
        return Text(f"{what}: {'PASS' if verdict else 'FAIL'}", "pass" if verdict else "fail")
    if isinstance(verdict, str) and verdict.lower() in ("fail", "failed"):
        return Text(f"{what}: FAIL", "fail")
    return Text(f"{what}: {fvalue(verdict)}", "note")


def _sim_summary(d: dict[str, Any]) -> list[Block]:
    blocks: list[Block] = [_verdict_text(d.get("verdict"))]
    blocks.append(
        KeyValues(
            [
                ("system", fvalue(d.get("system"))),
                ("backend", fvalue(d.get("backend"))),
                ("measurement", fvalue(d.get("measurement"))),
                ("model level of the prediction", fvalue(d.get("model_level"))),
                ("simulation status", fvalue(d.get("status", d.get("simulation_status")))),
                ("message", fvalue(d.get("message")) if d.get("message") else ""),
                ("settled", fvalue(d.get("settled"))),
                ("wall time (s)", fnum(d.get("wall_time_s"), ".3f")),
            ]
        )
    )
    reasons = d.get("reasons")
    if isinstance(reasons, list) and reasons:
        blocks.append(Bullets([fvalue(r, 400) for r in reasons], "reasons"))
    notes = d.get("notes")
    if isinstance(notes, list) and notes:
        blocks.append(Bullets([fvalue(n, 400) for n in notes], "notes"))
    return blocks


def _scenario(sc: Any) -> list[Block]:
    if not isinstance(sc, dict):
        return [Text("no scenario recorded", "note")]
    rows = [(k, fvalue(v)) for k, v in sc.items() if k != "events"]
    blocks: list[Block] = [KeyValues(rows)]
    ev = sc.get("events")
    if isinstance(ev, list) and ev:
        blocks.append(records_table(ev, "events"))
    return blocks


def _identified(d: dict[str, Any], run: Run, sink: list) -> list[Block]:
    modes = d.get("identified_modes")
    if not isinstance(modes, list) or not modes:
        return [Text("no modes identified from the response", "note")]
    header = [
        "mode",
        "identified (1/s)",
        "damping",
        "freq (Hz)",
        "energy",
        "nearest eigenvalue of A (1/s)",
        "relative error",
        "well excited",
    ]
    rows, tones = [], []
    for k, m in enumerate(modes[:_MAX_ROWS]):
        if not isinstance(m, dict):
            continue
        re, im = m.get("re"), m.get("im")
        z = complex(re, im) if _is_num(re) and _is_num(im) else None
        zeta = damping(z) if z is not None else None
        freq = abs(im) / (2 * math.pi) if _is_num(im) else None
        rows.append(
            [
                f"{k + 1}",
                fcomplex(re, im, 3),
                fnum(zeta, ".4f"),
                fnum(freq, ".3f"),
                fnum(m.get("energy"), ".3f"),
                fcomplex(m.get("nearest_re"), m.get("nearest_im"), 3),
                fnum(m.get("rel_error"), ".2%") if _is_num(m.get("rel_error")) else MISSING,
                fvalue(m.get("well_excited")),
            ]
        )
        tones.append("fail" if _is_num(re) and re > 0 else "")
        sink.append(
            {
                "run": run.rel,
                "file": run.file.name if run.file else "",
                "table": "identified_modes",
                "level": "simulation",
                "mode": k + 1,
                "re": re,
                "im": im,
                "damping": zeta,
                "freq_hz": freq,
                "energy": m.get("energy"),
                "nearest_re": m.get("nearest_re"),
                "nearest_im": m.get("nearest_im"),
                "rel_error": m.get("rel_error"),
                "well_excited": m.get("well_excited"),
            }
        )
    return [
        Table(
            header,
            rows,
            "modes identified from the simulated response (matrix pencil) and the nearest "
            "eigenvalue of A",
            "identified-modes",
            tones,
        )
    ]


def _signals(d: dict[str, Any]) -> list[Block]:
    cols = [
        ("predicted_final", "predicted final", ".6g", 1.0),
        ("simulated_final", "simulated final", ".6g", 1.0),
        ("equilibrium_error_rel_step", "equilibrium error (% of step)", ".3g", 100.0),
        ("settling_time_s", "settling time (ms)", ".1f", 1e3),
        ("overshoot_pct", "overshoot (%)", ".3g", 1.0),
    ]
    present = [c for c in cols if isinstance(d.get(c[0]), dict)]
    if not present:
        return []
    outputs: list[str] = []
    for c in present:
        outputs += [k for k in d[c[0]] if k not in outputs]
    rows = []
    for n in outputs:
        row = [n]
        for key, _, spec, scale in present:
            v = d[key].get(n)
            row.append(fnum(v * scale, spec) if _is_num(v) else fvalue(v) if n in d[key] else "")
        rows.append(row)
    return [Table(["signal"] + [c[1] for c in present], rows, "figures of merit per signal")]


def _simulate_sections(run: Run, seen: dict[str, str], sink: list, notes: list) -> list[Section]:
    d = run.data or {}
    out = [
        _safe("Verdict", lambda: _sim_summary(d), notes),
        _safe("Config and version", lambda: _config_blocks(d, run, seen), notes),
        _safe("Scenario", lambda: _scenario(d.get("scenario")), notes),
        _safe("Identified modes", lambda: _identified(d, run, sink), notes),
    ]
    sig = _safe("Settling, overshoot and equilibrium", lambda: _signals(d), notes)
    if sig.blocks:
        out.append(sig)
    if "response_metrics" in d:
        out.append(_safe("Response metrics", lambda: _response(d["response_metrics"]), notes))
    if "model_eigenvalues" in d:
        level = fvalue(d.get("model_level", "model"))

        def model_eigs() -> list[Block]:
            blocks = _eigen_table(
                d.get("model_eigenvalues"),
                f"eigenvalues of A the response is judged against ({level})",
                run,
                level,
                sink,
            )
            for b in blocks:
                if isinstance(b, Table):
                    b.collapsed = True
            return blocks

        out.append(_safe("Eigenvalues of the model", model_eigs, notes))
    if isinstance(d.get("tolerances"), dict):
        out.append(
            _safe("Tolerances", lambda: generic_blocks(d["tolerances"], "tolerances"), notes)
        )
    return out + _other_fields(d, _SIM_KNOWN)
