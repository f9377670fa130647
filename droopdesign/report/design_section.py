"""The report sections of a design record (`design.json`, written by
`droopdesign.report.design`)."""

from __future__ import annotations

from typing import Any

from droopdesign.report.analysis_section import (
    _margins_blocks,
)
from droopdesign.report.blocks import (
    Block,
    Bullets,
    KeyValues,
    Run,
    Section,
    Table,
    Text,
    _config_blocks,
    _eigen_table,
    _flat_scalars,
    _is_num,
    _other_fields,
    _safe,
    fnum,
    fvalue,
    generic_blocks,
)
from droopdesign.report.simulation_section import (
    _before_after,
    _identified,
    _sim_summary,
    _verdict_text,
)

# ---------------------------------------------------------------------------------------------
# design


_DESIGN_KNOWN = (
    "kind",
    "droopdesign_version",
    "version",
    "config",
    "system",
    "status",
    "passed",
    "reasons",
    "method",
    "seed",
    "objective",
    "inverters",
    "gains",
    "gains_before",
    "eigenvalues",
    "eigenvalues_before",
    "margins",
    "specifications",
    "sharing",
    "validation",
    "timings",
    "before_after",
)

_GOOD = ("ok", "optimal", "feasible", "success", "pass", "passed")
_BAD = ("fail", "failed", "infeasible", "error", "unstable")


def _design_summary(d: dict[str, Any]) -> list[Block]:
    status = d.get("status")
    passed = d.get("passed")
    tone = "note"
    if passed is True or (isinstance(status, str) and status.lower() in _GOOD):
        tone = "pass"
    if passed is False or (isinstance(status, str) and status.lower() in _BAD):
        tone = "fail"
    head = f"design status: {fvalue(status)}"
    if isinstance(passed, bool):
        head += f" ({'passed' if passed else 'not passed'})"
    blocks: list[Block] = [Text(head, tone)]
    reasons = d.get("reasons")
    if isinstance(reasons, list) and reasons:
        blocks.append(Bullets([fvalue(r, 400) for r in reasons], "reasons"))
    rows = [
        ("system", fvalue(d.get("system"))),
        ("method", fvalue(d.get("method"))),
    ]
    if "seed" in d:
        rows.append(("seed", fvalue(d.get("seed"))))
    obj = d.get("objective")
    if isinstance(obj, dict):
        rows += [(f"objective.{k}", fvalue(v)) for k, v in _flat_scalars(obj)]
    else:
        rows.append(("objective", fvalue(obj)))
    blocks.append(KeyValues(rows))
    return blocks


def _gain_lists(gains: Any) -> dict[str, list]:
    if not isinstance(gains, dict):
        return {}
    return {
        k: v for k, v in gains.items() if isinstance(v, list) and k not in ("inverters", "names")
    }


def _gains(d: dict[str, Any]) -> list[Block]:
    gains = d.get("gains")
    lists = _gain_lists(gains)
    n = max((len(v) for v in lists.values()), default=0)
    if not n:
        return generic_blocks(gains, "gains")
    names = d.get("inverters") or gains.get("inverters") or gains.get("names")
    before = _gain_lists(d.get("gains_before"))
    units = {"kp": "kp (rad/s/W)", "kv": "kv (V/var)", "wf": "wf (rad/s)"}
    header = ["inverter"]
    for k in lists:
        header += (
            [f"{units.get(k, k)} before", units.get(k, k)] if k in before else [units.get(k, k)]
        )
    rows = []

    def cell(v: list, i: int) -> str:
        return fnum(v[i], ".6g") if i < len(v) else ""

    for i in range(n):
        name = names[i] if isinstance(names, list) and i < len(names) else f"#{i + 1}"
        if isinstance(name, dict):
            name = name.get("name", f"#{i + 1}")
        row = [fvalue(name)]
        for k, v in lists.items():
            row += [cell(before[k], i), cell(v, i)] if k in before else [cell(v, i)]
        rows.append(row)
    cap = "designed gains" + (" (and the config's, before the design)" if before else "")
    blocks: list[Block] = [Table(header, rows, cap, "gains")]
    rest = {k: v for k, v in gains.items() if k not in lists and k not in ("inverters", "names")}
    if rest:
        blocks += generic_blocks(rest, "gains")
    return blocks


def _is_sim_record(x: Any) -> bool:
    return isinstance(x, dict) and "verdict" in x and ("backend" in x or "reasons" in x)


def _folded_identified(v: dict[str, Any], run: Run, sink: list) -> list[Block]:
    """Identified modes of a validation run, folded (they recur in its own folder's section,
    which also puts them in the CSV)."""
    blocks = _identified(v, run, [])
    for b in blocks:
        if isinstance(b, Table):
            b.collapsed = True
    return blocks


def _validation(v: Any, run: Run, sink: list) -> list[Block]:
    if not isinstance(v, dict):
        return generic_blocks(v, "validation")
    if _is_sim_record(v):
        return _sim_summary(v) + _folded_identified(v, run, sink)
    blocks: list[Block] = []
    rest = {}
    for k, sub in v.items():
        if _is_sim_record(sub):
            blocks.append(Text(f"validation by {fvalue(k)}", ""))
            blocks += _sim_summary(sub)
            blocks += _folded_identified(sub, run, sink)
        elif k in ("verdict", "passed", "pass"):
            blocks.insert(0, _verdict_text(sub, "validation"))
        else:
            rest[k] = sub
    if rest:
        blocks += generic_blocks(rest, "validation")
    return blocks


def _design_margins(m: Any) -> list[Block]:
    if isinstance(m, dict) and all(_is_num(x) or x is None for x in m.values()):
        return _margins_blocks(m, "margins")
    return generic_blocks(m, "margins")


def _design_sections(run: Run, seen: dict[str, str], sink: list, notes: list) -> list[Section]:
    d = run.data or {}
    out = [
        _safe("Design record", lambda: _design_summary(d), notes),
        _safe("Config and version", lambda: _config_blocks(d, run, seen), notes),
        _safe("Gains", lambda: _gains(d), notes, d.get("gains")),
        _safe(
            "Eigenvalues of the design",
            lambda: _eigen_table(
                d.get("eigenvalues"),
                "eigenvalues of A with the designed gains",
                run,
                "design",
                sink,
            ),
            notes,
            d.get("eigenvalues"),
        ),
    ]
    if "eigenvalues_before" in d:

        def before() -> list[Block]:
            blocks = _eigen_table(
                d.get("eigenvalues_before"),
                "eigenvalues of A with the config's gains (before the design)",
                run,
                "before design",
                sink,
            )
            for b in blocks:
                if isinstance(b, Table):
                    b.collapsed = True
            return blocks

        out.append(_safe("Eigenvalues before the design", before, notes))
    if "margins" in d:
        out.append(_safe("Margins", lambda: _design_margins(d["margins"]), notes))
    for key, title in (("specifications", "Specifications"), ("sharing", "Power sharing")):
        if key in d:
            out.append(_safe(title, lambda key=key: generic_blocks(d[key], key), notes, d[key]))
    if "validation" in d:
        out.append(_safe("Validation", lambda: _validation(d["validation"], run, sink), notes))
    if "before_after" in d:
        out.append(_safe("Before and after", lambda: _before_after(d["before_after"]), notes))
    if "timings" in d:
        out.append(_safe("Timings", lambda: generic_blocks(d["timings"], "timings"), notes))
    return out + _other_fields(d, _DESIGN_KNOWN)
