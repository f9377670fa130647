"""Checks of a pandapower net before and after its conversion (`droopdesign.io.netimport`).

Before: every number the conversion and pandapower's power flow read is finite and in range
and every element's bus exists (`check_net`), so that a malformed net is one line naming the
element, the column and the rule, not a floating-point error of the power flow. After: a
source the power flow dispatched beyond its rating is warned about (`rating_warnings`).
pandapower's own log lines are kept off stderr while it works (`quiet_pandapower`): they go
to the ``droopdesign.io`` logger at DEBUG (``-vv``, ``--log-file``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from droopdesign.errors import ConfigError

#: The rules: ``pos`` finite and > 0, ``nonneg`` finite and ≥ 0, ``finite``, ``rating``
#: (> 0, or ≤ 0 / missing: unrated), ``bus`` an index of the bus table.
RULES: dict[str, tuple[tuple[str, str], ...]] = {
    "line": (
        ("from_bus", "bus"),
        ("to_bus", "bus"),
        ("length_km", "pos"),
        ("r_ohm_per_km", "nonneg"),
        ("x_ohm_per_km", "nonneg"),
        ("c_nf_per_km", "nonneg"),
        ("g_us_per_km", "nonneg"),
        ("parallel", "pos"),
    ),
    "trafo": (
        ("hv_bus", "bus"),
        ("lv_bus", "bus"),
        ("sn_mva", "pos"),
        ("vn_hv_kv", "pos"),
        ("vn_lv_kv", "pos"),
        ("vk_percent", "pos"),
        ("vkr_percent", "nonneg"),
        ("pfe_kw", "nonneg"),
        # negative in MATPOWER cases converted by pandapower (case118); its power flow takes
        # the magnitude, |i0|, and so does the import (`pandapower_branches`)
        ("i0_percent", "finite"),
        ("shift_degree", "finite"),
        ("parallel", "pos"),
    ),
    "load": (("bus", "bus"), ("p_mw", "finite"), ("q_mvar", "finite"), ("scaling", "finite")),
    "sgen": (
        ("bus", "bus"),
        ("p_mw", "finite"),
        ("q_mvar", "finite"),
        ("scaling", "finite"),
        ("sn_mva", "rating"),
    ),
    "gen": (("bus", "bus"), ("p_mw", "finite"), ("vm_pu", "pos"), ("sn_mva", "rating")),
    "storage": (
        ("bus", "bus"),
        ("p_mw", "finite"),
        ("q_mvar", "finite"),
        ("scaling", "finite"),
        ("sn_mva", "rating"),
    ),
    "ext_grid": (("bus", "bus"), ("vm_pu", "pos"), ("va_degree", "finite")),
    "shunt": (("bus", "bus"), ("p_mw", "finite"), ("q_mvar", "finite"), ("step", "nonneg")),
}
#: Columns a table must have: what the conversion and pandapower's power flow read of it
#: (the others of `RULES` are optional).
REQUIRED = {
    "bus": ("name", "vn_kv", "in_service"),
    "line": (
        "name",
        "from_bus",
        "to_bus",
        "length_km",
        "r_ohm_per_km",
        "x_ohm_per_km",
        "c_nf_per_km",
        "parallel",
        "in_service",
    ),
    "trafo": (
        "name",
        "hv_bus",
        "lv_bus",
        "sn_mva",
        "vn_hv_kv",
        "vn_lv_kv",
        "vk_percent",
        "vkr_percent",
        "pfe_kw",
        "i0_percent",
        "shift_degree",
        "tap_side",
        "tap_pos",
        "tap_neutral",
        "tap_step_percent",
        "tap_step_degree",
        "parallel",
        "in_service",
    ),
    "load": ("bus", "p_mw", "q_mvar", "scaling", "in_service"),
    "sgen": ("bus", "p_mw", "q_mvar", "in_service"),
    "gen": ("bus", "p_mw", "vm_pu", "in_service"),
    "storage": ("bus", "p_mw", "q_mvar", "in_service"),
    "ext_grid": ("bus", "vm_pu", "in_service"),
    "shunt": ("bus", "p_mw", "q_mvar", "step", "vn_kv", "in_service"),
    "switch": ("bus", "element", "et", "closed", "z_ohm"),
}
_RULE_TEXT = {
    "pos": "a finite number > 0",
    "nonneg": "a finite number ≥ 0",
    "finite": "a finite number",
    "rating": "a finite number (≤ 0 or missing: unrated)",
}
#: Largest magnitude of a value of `RULES`, in the net's units (MW, kV, ohm/km, km, %): far
#: beyond any network (a config's own bound, 1e12 in SI units, refuses what is too large
#: with its key), and the conversion's products of such values stay finite.
MAX_MAGNITUDE = 1e9
#: The table a switch's element is in, by its ``et``.
SWITCH_TABLES = {"b": "bus", "l": "line", "t": "trafo", "t3": "trafo3w"}
#: Largest |S| / rating of a dispatched source that passes without a warning.
RATING_TOL = 1.0 + 1e-6


def label(net: Any, table: str, idx: Any) -> str:
    """How messages name an element: ``table[idx] 'name'`` (printable characters only)."""
    name = net[table].at[idx, "name"] if "name" in net[table] else None
    text = "" if name is None or (isinstance(name, float) and math.isnan(name)) else str(name)
    text = "".join(ch for ch in text if ch.isprintable()).strip()[:200]
    return f"{table}[{idx}]" + (f" {text!r}" if text else "")


def _number(v: Any) -> float:
    if isinstance(v, bool):
        return float(v)
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _shown(v: Any) -> str:
    """A cell value as a message shows it (numbers plainly, not as numpy reprs)."""
    if v is None or isinstance(v, (str, bool)):
        return repr(v)
    try:
        return f"{float(v):g}"
    except (TypeError, ValueError):
        return repr(v)[:80]


def _broken(rule: str, v: Any, buses: set[int]) -> bool:
    if rule == "bus":
        x = _number(v)
        return not (math.isfinite(x) and x.is_integer() and int(x) in buses)
    x = _number(v)
    if rule == "rating":
        return v is not None and not math.isnan(x) and not math.isfinite(x)
    if not math.isfinite(x):
        return True
    return (rule == "pos" and x <= 0) or (rule == "nonneg" and x < 0)


def _in_service(df: Any) -> Any:
    return df[df["in_service"].astype(bool)] if "in_service" in df else df


def check_net(net: Any) -> None:
    """Refuse a net whose buses, elements or switches break `RULES` (in-service elements)
    or `REQUIRED`.

    Raises
    ------
    ConfigError
        Naming the element (``line[3] 'name'``), the column, the rule and the value.
    """
    if "bus" not in net or len(net.bus) == 0:
        raise ConfigError("", "the net has no buses")
    f_hz = net.f_hz if "f_hz" in net else 50.0
    if _broken("pos", f_hz, set()) or _number(f_hz) > MAX_MAGNITUDE:
        raise ConfigError(
            "f_hz", f"the net's frequency must be a number in (0, 1e6] Hz, got {_shown(f_hz)}"
        )
    for table, cols in REQUIRED.items():
        df = net[table] if table in net else None
        missing = [c for c in cols if df is not None and len(df) and c not in df]
        if missing:
            raise ConfigError(table, f"the table has no column {missing[0]!r}")
        for flag in ("in_service", "closed"):
            if df is not None and flag in df:
                for i, v in df[flag].items():
                    if not isinstance(v, (bool, np.bool_)):
                        raise ConfigError(
                            label(net, table, i), f"{flag} must be true or false, got {_shown(v)}"
                        )
    buses = {int(i) for i in net.bus.index}
    for i in net.bus.index:
        v = net.bus.at[i, "vn_kv"] if "vn_kv" in net.bus else None
        if _broken("pos", v, buses) or _number(v) > MAX_MAGNITUDE:
            raise ConfigError(
                label(net, "bus", i), f"vn_kv must be {_RULE_TEXT['pos']}, got {_shown(v)}"
            )
    for table, rules in RULES.items():
        df = net[table] if table in net else None
        if df is None or len(df) == 0:
            continue
        rows = _in_service(df)
        for col, rule in rules:
            if col not in rows:
                continue
            for i, v in rows[col].items():
                if _broken(rule, v, buses):
                    what = "an index of the bus table" if rule == "bus" else _RULE_TEXT[rule]
                    raise ConfigError(
                        label(net, table, i), f"{col} must be {what}, got {_shown(v)}"
                    )
                if rule != "bus" and abs(_number(v)) > MAX_MAGNITUDE:
                    raise ConfigError(
                        label(net, table, i),
                        f"{col} must be at most {MAX_MAGNITUDE:g} in magnitude, got {_shown(v)}",
                    )
    _check_switches(net, buses)


def _check_switches(net: Any, buses: set[int]) -> None:
    sw = net.switch if "switch" in net else None
    if sw is None or len(sw) == 0:
        return
    for i in sw.index:
        et = sw.at[i, "et"] if "et" in sw else None
        if et not in SWITCH_TABLES:
            raise ConfigError(label(net, "switch", i), f"et must be one of b, l, t, t3, got {et!r}")
        if _broken("bus", sw.at[i, "bus"], buses):
            raise ConfigError(label(net, "switch", i), "bus must be an index of the bus table")
        table = SWITCH_TABLES[et]
        target = {int(k) for k in net[table].index} if table in net else set()
        if _broken("bus", sw.at[i, "element"], target):
            raise ConfigError(
                label(net, "switch", i), f"element must be an index of the {table} table"
            )


def rating_warnings(document: dict[str, Any]) -> list[str]:
    """One warning per inverter of an imported config whose dispatch |S| exceeds its rating
    (pandapower's power flow gives a slack source whatever the others do not supply)."""
    out = []
    for inv in document.get("inverters", []):
        s = math.hypot(inv["p_w"], inv["q_var"])
        rating = inv["rating_va"]
        if rating > 0 and s > RATING_TOL * rating:
            out.append(
                f"inverter {inv['name']!r} is dispatched at |S| = {s / 1e3:.6g} kVA, "
                f"{s / rating:.4g}× its rating of {rating / 1e3:.6g} kVA (the net's set points, "
                "or a slack's share of pandapower's power flow); check the net's sn_mva"
            )
    return out


@contextmanager
def quiet_pandapower() -> Iterator[None]:
    """Send pandapower's log records to the ``droopdesign.io`` logger at DEBUG while the
    block runs (they would reach stderr through Python's last-resort handler)."""
    pp_logger = logging.getLogger("pandapower")
    target = logging.getLogger("droopdesign.io")

    class _Forward(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            try:
                text = record.getMessage()
            except Exception:  # noqa: BLE001 - a record whose arguments do not format
                text = str(record.msg)
            target.debug("pandapower: %s", text.replace("\n", " "))

    handler = _Forward(logging.DEBUG)
    saved = pp_logger.propagate
    pp_logger.addHandler(handler)
    pp_logger.propagate = False
    try:
        yield
    finally:
        pp_logger.removeHandler(handler)
        pp_logger.propagate = saved
