"""The report sections of an analysis record (`analysis.json`, written by
`droopdesign.report.analysis`)."""

from __future__ import annotations

import math
from typing import Any

from droopdesign import (
    names,
)
from droopdesign.report.blocks import (
    _MAX_ROWS,
    MISSING,
    Block,
    KeyValues,
    Run,
    Section,
    Table,
    Text,
    _config_blocks,
    _eigen_table,
    _get,
    _is_num,
    _other_fields,
    _safe,
    fcomplex,
    fnum,
    fvalue,
)
from droopdesign.report.paper import (
    LITERAL_FIT_RAD_S,
    PAPER_GAINS,
    damping,
    match_published,
    paper_case,
)

# ---------------------------------------------------------------------------------------------
# analyze


_ANALYSIS_KNOWN = (
    "droopdesign_version",
    "version",
    "config",
    "system",
    "model",
    "states",
    "operating_point",
    "eigenvalues",
    "margins",
    "levels",
    "trust",
    "across_levels",
    "participation_states",
    "participation",
    "sensitivities",
    "sensitivity_units",
    "a_matrix",
)


def _margins_blocks(margins: Any, caption: str = "margins (structural mode excluded)") -> list:
    if not isinstance(margins, dict):
        return []
    titles = {
        "min_damping": "minimum damping ratio",
        "decay_rate_1_s": "decay rate (1/s)",
        "droop_voltage_min_damping": "minimum damping, droop/voltage modes",
        "droop_voltage_decay_rate_1_s": "decay rate (1/s), droop/voltage modes",
    }
    rows = [
        (titles.get(k, k), fnum(v, ".4f") if _is_num(v) else fvalue(v)) for k, v in margins.items()
    ]
    return [KeyValues(rows, caption)]


def _operating_point(op: Any) -> list[Block]:
    if not isinstance(op, dict):
        return [Text("no operating point recorded", "note")]
    blocks: list[Block] = [
        KeyValues(
            [
                ("mode", fvalue(op.get("mode"))),
                ("frequency (Hz)", fnum(op.get("frequency_hz"), ".6f")),
                ("largest dispatch residual (W, var)", fnum(op.get("max_residual_w_var"), ".3g")),
            ]
        )
    ]
    invs = op.get("inverters")
    if isinstance(invs, list) and invs:
        cols = [
            ("name", "inverter", None),
            ("bus", "bus", None),
            ("v_ll_rms_v", "|V| (V LL rms)", ".3f"),
            ("angle_deg", "angle (deg)", ".4f"),
            ("p_w", "P (W)", ".1f"),
            ("q_var", "Q (var)", ".1f"),
            ("p_set_w", "P set (W)", ".1f"),
            ("q_set_var", "Q set (var)", ".1f"),
            ("residual_p_w", "residual P (W)", ".3g"),
            ("residual_q_var", "residual Q (var)", ".3g"),
            ("kp_rad_s_per_w", "kp (rad/s/W)", ".4g"),
            ("kv_v_per_var", "kv (V/var)", ".4g"),
            ("wf_rad_s", "wf (rad/s)", ".4g"),
        ]
        present = [c for c in cols if any(isinstance(i, dict) and c[0] in i for i in invs)]
        rows = [
            [
                fnum(i.get(k), spec) if spec else fvalue(i.get(k))
                for k, _, spec in present
                if isinstance(i, dict)
            ]
            for i in invs
            if isinstance(i, dict)
        ]
        blocks.append(Table([c[1] for c in present], rows, "inverters", "operating-point"))
    buses = op.get("buses")
    if isinstance(buses, list) and buses:
        rows = [
            [
                fvalue(b.get("name")),
                fnum(b.get("v_ll_rms_v"), ".3f"),
                fnum(b.get("angle_deg"), ".4f"),
            ]
            for b in buses
            if isinstance(b, dict)
        ]
        blocks.append(Table(["bus", "|V| (V LL rms)", "angle (deg)"], rows, "buses"))
    return blocks


def _trust(tr: Any) -> list[Block]:
    if not isinstance(tr, dict):
        return [Text("no fidelity check recorded", "note")]
    trusted = tr.get("trusted")
    reason = fvalue(tr.get("reason"))
    if trusted is True:
        head = Text(f"The quasi-static (paper's) model can be trusted here: {reason}.", "pass")
    elif trusted is False:
        head = Text(
            "WARNING: the quasi-static (paper's) model is NOT safe for this network and these "
            f"gains: {reason}.",
            "warning",
        )
    else:
        head = Text(f"Fidelity check not conclusive: {reason}.", "note")
    rows = []
    other = tr.get("level") if isinstance(tr.get("level"), str) else names.DEFAULT_DYNAMIC_LEVEL
    for level in (names.PAPER_LEVEL, other):
        ld = _get(tr, "least_damped", level, default={})
        rows.append(
            [
                level,
                fcomplex(_get(ld, "re"), _get(ld, "im"), 3),
                fnum(_get(tr, "min_damping", level), ".4f"),
                fnum(_get(tr, "decay_rate_1_s", level), ".3f"),
            ]
        )
    table = Table(
        ["level", "least-damped droop/voltage mode (1/s)", "damping", "decay rate (1/s)"],
        rows,
        f"relative difference {fnum(tr.get('relative_difference'), '.3f')} "
        f"(threshold {fnum(tr.get('threshold'), '.3g')})",
    )
    return [head, table]


#: How the record's ``trusted`` reads in the table of every level.
_ACROSS_VERDICT = {None: "reference", True: "may be trusted", False: "NOT to be trusted"}


def _across(checks: list[Any]) -> list[Block]:
    """The least-damped counted mode on every computed level against the most faithful one
    (the analysis record's ``across_levels``)."""
    rows, tones = [], []
    for c in checks:
        c = c if isinstance(c, dict) else {}
        ld = c.get("least_damped") if isinstance(c.get("least_damped"), dict) else {}
        trusted = c.get("trusted")
        rows.append(
            [
                fvalue(c.get("level")),
                fcomplex(ld.get("re"), ld.get("im"), 3),
                fnum(c.get("min_damping"), ".4f"),
                fnum(c.get("decay_rate_1_s"), ".3f"),
                fnum(_pct(c.get("relative_difference")), ".1f"),
                _ACROSS_VERDICT.get(trusted, fvalue(trusted)),
            ]
        )
        tones.append("fail" if trusted is False else "")
    ref = next((r[0] for r, c in zip(rows, checks, strict=True) if c.get("trusted") is None), "?")
    header = [
        "level",
        "least-damped droop/voltage mode (1/s)",
        "damping",
        "decay rate (1/s)",
        "difference (%)",
        "verdict",
    ]
    caption = f"every level the config builds, against {ref} (decay rate difference)"
    return [Table(header, rows, caption, kind="across_levels", row_tones=tones)]


def _pct(x: Any) -> Any:
    return 100.0 * x if _is_num(x) else x


def _participation(data: dict[str, Any]) -> list[Block]:
    states = data.get("participation_states")
    part = data.get("participation")
    eigs = data.get("eigenvalues")
    if not isinstance(states, list) or not isinstance(part, list) or not part:
        return []
    header = ["mode", "eigenvalue (1/s)"] + [fvalue(s) for s in states]
    rows = []
    for k, row in enumerate(part[:_MAX_ROWS]):
        if not isinstance(row, list):
            continue
        e = (
            eigs[k]
            if isinstance(eigs, list) and k < len(eigs) and isinstance(eigs[k], dict)
            else {}
        )
        cells = [(f"{v:.2f}" if v >= 0.005 else "") if _is_num(v) else fvalue(v) for v in row]
        rows.append([f"λ{k + 1}", fcomplex(e.get("re"), e.get("im"), 2), *cells])
    return [
        Table(
            header,
            rows,
            "participation factors |p| / Σ|p| of each mode (rows) in each state (columns); "
            "blank below 0.005",
            "participation",
            collapsed=True,
        )
    ]


def _sensitivities(data: dict[str, Any]) -> list[Block]:
    sens = data.get("sensitivities")
    eigs = data.get("eigenvalues")
    if not isinstance(sens, list) or not sens or not isinstance(sens[0], dict):
        return [Text("eigenvalue sensitivities not recorded for this run", "note")]
    cols = [(inv, g) for inv, gs in sens[0].items() if isinstance(gs, dict) for g in gs]
    header = ["mode"] + [f"∂Re λ/∂{g} {inv}" for inv, g in cols]
    rows = []
    for k, s in enumerate(sens[:_MAX_ROWS]):
        e = (
            eigs[k]
            if isinstance(eigs, list) and k < len(eigs) and isinstance(eigs[k], dict)
            else {}
        )
        if e.get("structural"):
            continue
        rows.append([f"λ{k + 1}"] + [fnum(_get(s, inv, g, "re"), ".4g") for inv, g in cols])
    units = data.get("sensitivity_units")
    cap = "real part of the eigenvalue sensitivities"
    if isinstance(units, dict):
        cap += "; units: " + ", ".join(f"{k} {fvalue(v)}" for k, v in units.items())
    return [Table(header, rows, cap, "sensitivities", collapsed=True)]


def _paper_comparison(data: dict[str, Any]) -> list[Block] | None:
    case = paper_case(data.get("system"))
    if case is None:
        return None
    label, published = case
    eigs = _get(data, "levels", names.PAPER_LEVEL, "eigenvalues")
    if not isinstance(eigs, list) and _get(data, "model", "fidelity") == names.PAPER_LEVEL:
        eigs = data.get("eigenvalues")
    if not isinstance(eigs, list):
        return [Text("No quasi-static eigenvalues recorded: nothing to compare.", "note")]
    lam = [
        complex(e["re"], e["im"])
        for e in eigs
        if isinstance(e, dict) and _is_num(e.get("re")) and _is_num(e.get("im"))
    ]
    if len(lam) < len(published):
        return [Text("Fewer computed eigenvalues than published ones: no comparison.", "note")]
    pairs, left = match_published(lam, published)
    rows = [[fcomplex(p.real, p.imag), fcomplex(c.real, c.imag), f"{d:.3f}"] for p, c, d in pairs]
    worst = max(d for _, _, d in pairs)
    blocks: list[Block] = [
        Table(
            [
                f"published ({label})",
                "droopdesign, quasi-static (the paper's model)",
                "|Δ| (rad/s)",
            ],
            rows,
            f"the paper's {label} against the computed eigenvalues, paired to minimize the total "
            f"distance; largest difference {worst:.1f} rad/s",
            "paper-comparison",
        ),
        Text(
            "Computed but not in the published table: "
            + "; ".join(
                f"{fcomplex(z.real, z.imag, 2)} (ζ {fnum(damping(z), '.3f')})"
                for z in sorted(left, key=lambda z: -z.real)
            )
            + "."
        ),
        Text(
            "droopdesign computes the physically consistent model (S = V·I*, 480 V line-to-line "
            "rms) and does not reproduce the published values, which lack its lightly damped "
            f"pairs. A paper-literal reconstruction (eq. 15's Q sign taken as printed, loop gains "
            f"as if the network were at about 129 V, the three slowest eigenvalues left out) "
            f"comes within {LITERAL_FIT_RAD_S:.2f} rad/s of every published value; see "
            "docs/paper_comparison.md in the droopdesign repository."
        ),
    ]
    invs = _get(data, "operating_point", "inverters", default=[])
    changed = sorted(
        {
            k
            for inv in invs
            if isinstance(inv, dict)
            for k, v in PAPER_GAINS.items()
            if _is_num(inv.get(k)) and not math.isclose(inv[k], v, rel_tol=1e-9)
        }
    )
    if changed:
        blocks.append(
            Text(
                "This run's gains differ from the paper's (" + ", ".join(changed) + "): "
                "the comparison is for orientation only.",
                "warning",
            )
        )
    return blocks


def _analysis_sections(run: Run, seen: dict[str, str], sink: list, notes: list) -> list[Section]:
    d = run.data or {}
    fidelity = _get(d, "model", "fidelity", default="configured level")
    out = [
        _safe(
            "Summary",
            lambda: [
                KeyValues(
                    [
                        ("system", fvalue(d.get("system"))),
                        ("model fidelity", fvalue(_get(d, "model", "fidelity"))),
                        ("voltage basis", fvalue(_get(d, "model", "voltage_basis"))),
                        (
                            "states",
                            fnum(len(d["states"]))
                            if isinstance(d.get("states"), list)
                            else MISSING,
                        ),
                    ]
                ),
                *_margins_blocks(d.get("margins")),
            ],
            notes,
        ),
        _safe("Config and version", lambda: _config_blocks(d, run, seen), notes),
        _safe("Operating point", lambda: _operating_point(d.get("operating_point")), notes),
        _safe(
            f"Eigenvalues ({fvalue(fidelity)})",
            lambda: _eigen_table(
                d.get("eigenvalues"),
                f"eigenvalues of A at the {fvalue(fidelity)} level, damping ratio, damped "
                "frequency, label and the three states with the largest participation",
                run,
                str(fidelity),
                sink,
            ),
            notes,
        ),
    ]
    if "trust" in d:
        out.append(_safe("Fidelity check", lambda: _trust(d.get("trust")), notes))
    if isinstance(d.get("across_levels"), list) and len(d["across_levels"]) >= 3:
        out.append(_safe("Levels across", lambda: _across(d["across_levels"]), notes))
    levels = d.get("levels")
    if isinstance(levels, dict):
        for name, lv in levels.items():
            if name == fidelity or not isinstance(lv, dict):
                continue
            out.append(
                _safe(
                    f"Eigenvalues ({fvalue(name)})",
                    lambda name=name, lv=lv: (
                        _eigen_table(
                            lv.get("eigenvalues"),
                            f"eigenvalues of A at the {fvalue(name)} level"
                            + (" (the paper's model)" if name == names.PAPER_LEVEL else ""),
                            run,
                            str(name),
                            sink,
                        )
                        + _margins_blocks(lv.get("margins"))
                    ),
                    notes,
                    lv,
                )
            )
    comparison = None
    try:
        comparison = _paper_comparison(d)
    except Exception as exc:  # noqa: BLE001
        notes.append(f"paper comparison could not be made ({type(exc).__name__}: {exc})")
    if comparison:
        out.append(Section("Paper comparison", comparison))
    part = _safe("Participation factors", lambda: _participation(d), notes)
    if part.blocks:
        out.append(part)
    if "sensitivities" in d:
        out.append(_safe("Eigenvalue sensitivities", lambda: _sensitivities(d), notes))
    return out + _other_fields(d, _ANALYSIS_KNOWN)
