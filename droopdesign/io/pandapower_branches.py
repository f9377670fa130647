"""The branches of a pandapower net as config lines (the rules: docs/import.md): lines as pi
sections, two-winding transformers as pandapower's T model (an ideal transformer at the tap
ratio on the high-voltage side, the leakage impedance split at a star node that carries the
magnetizing admittance), `impedance` elements as lines. Every impedance is referred to the
config's voltage V_sys; a branch's ``shift_deg`` is absorbed into the buses' angles by the
caller.

pandapower is not imported here: the functions read the net's tables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from droopdesign.errors import ConfigError

#: Largest |ratio − 1| of a transformer taken as nominal.
RATIO_TOL = 1e-9


@dataclass
class BranchRow:
    """One config line in the making: its ends (net bus indices, or star-node keys), its
    impedance referred to V_sys and its transformer, and the net's flow into its from end.

    Attributes
    ----------
    shift_deg : float
        Phase shift of its ideal transformer (deg): the to end's angle lags by it.
    flow_va : complex or None
        pandapower's complex power into the from end (VA), the shunt conductance that the
        config models as a load left out; None where pandapower's results do not give it.
    """

    name: str
    label: str
    a: int
    b: int
    r_ohm: float
    x_ohm: float
    b_siemens: float = 0.0
    ratio: float = 1.0
    shift_deg: float = 0.0
    flow_va: complex | None = None
    ends_load_s: dict[int, complex] = field(default_factory=dict)


def num(v: Any, default: float = math.nan) -> float:
    """`v` as a finite float, else `default`."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return default
    return x if math.isfinite(x) else default


def rows_of(net: Any, table: str) -> Any:
    """The in-service rows of `table` (an empty list where the net has no such table)."""
    df = net[table] if table in net else None
    if df is None or len(df) == 0:
        return []
    return df[df["in_service"].astype(bool)] if "in_service" in df else df


def _res(net: Any, table: str, i: Any, cols: tuple[str, str]) -> complex | None:
    res = net[f"res_{table}"] if f"res_{table}" in net else None
    if res is None or i not in res.index:
        return None
    p, q = num(res.at[i, cols[0]]), num(res.at[i, cols[1]])
    return complex(p, q) * 1e6 if math.isfinite(p + q) else None


def line_rows(net: Any, label: Any, v_kv: float, f_hz: float) -> list[BranchRow]:
    """In-service lines as pi sections; a shunt conductance g becomes a constant admittance at
    each end, g/2 (`BranchRow.ends_load_s`: its power at the bus's nominal voltage, VA)."""
    out = []
    rows = rows_of(net, "line")
    for i in rows.index if len(rows) else []:
        f, t = int(rows.at[i, "from_bus"]), int(rows.at[i, "to_bus"])
        vf = float(net.bus.at[f, "vn_kv"])
        if vf != float(net.bus.at[t, "vn_kv"]):
            raise ConfigError(label("line", i), "joins buses of different nominal voltages")
        k = (v_kv / vf) ** 2
        n_par = max(num(rows.at[i, "parallel"], 1.0), 1.0)
        length = num(rows.at[i, "length_km"])
        r = num(rows.at[i, "r_ohm_per_km"]) * length / n_par
        x = num(rows.at[i, "x_ohm_per_km"]) * length / n_par
        b = 2 * math.pi * f_hz * num(rows.at[i, "c_nf_per_km"], 0.0) * 1e-9 * length * n_par
        g = (
            num(rows.at[i, "g_us_per_km"], 0.0) * 1e-6 * length * n_par
            if "g_us_per_km" in rows
            else 0.0
        )
        if not math.isfinite(r + x) or math.hypot(r, x) * k < 1e-6 or r < 0 or x < 0:
            raise ConfigError(
                label("line", i),
                f"series impedance r = {r} ohm, x = {x} ohm cannot be represented (needs r, x ≥ 0 and |z| ≥ 1e-6 ohm)",
            )
        if b < 0:
            raise ConfigError(label("line", i), "negative shunt capacitance")
        s_g = g / 2 * (vf * 1e3) ** 2  # W at nominal voltage, each end
        flow = _res(net, "line", i, ("p_from_mw", "q_from_mvar"))
        if flow is not None and g:
            vm = num(net.res_bus.at[f, "vm_pu"])
            flow -= s_g * vm**2
        row = BranchRow(str(i), label("line", i), f, t, r * k, x * k, b / k, flow_va=flow)
        row.ends_load_s = {f: complex(s_g), t: complex(s_g)} if g else {}
        out.append(row)
    return out


def trafo_ratio(net: Any, i: Any, label: str) -> tuple[float, float, float]:
    """(ratio, vn_hv, vn_lv): the transformer's off-nominal ratio against its buses' nominal
    voltages and its rated voltages with the tap applied (kV), as pandapower's power flow
    takes them (a ``Ratio`` tap changer; a tap without a changer type is ignored, as
    pandapower's power flow ignores it).

    Raises
    ------
    ConfigError
        A phase-shifting or tabular tap, or a second tap changer off neutral.
    """
    tr = net.trafo
    hv, lv = num(tr.at[i, "vn_hv_kv"]), num(tr.at[i, "vn_lv_kv"])
    step, pos, neu = (num(tr.at[i, c]) for c in ("tap_step_percent", "tap_pos", "tap_neutral"))
    kind = str(tr.at[i, "tap_changer_type"]) if "tap_changer_type" in tr else "Ratio"
    # pandapower (3.x) applies a tap only of a tap changer type; without one, it ignores it
    off = kind != "nan" and kind != "None" and math.isfinite(pos + neu) and pos != neu
    if off and (num(tr.at[i, "tap_step_degree"], 0.0) != 0.0 or kind != "Ratio"):
        raise ConfigError(label, f"a phase-shifting or tabular tap ({kind}) cannot be represented")
    off = off and math.isfinite(step)
    if "tap_dependency_table" in tr and bool(tr.at[i, "tap_dependency_table"] is True):
        raise ConfigError(label, "a tap-dependent impedance table cannot be represented")
    p2, n2 = (
        num(tr.at[i, "tap2_pos"]) if "tap2_pos" in tr else math.nan,
        num(tr.at[i, "tap2_neutral"]) if "tap2_neutral" in tr else math.nan,
    )
    if math.isfinite(p2) and math.isfinite(n2) and p2 != n2:
        raise ConfigError(label, "a second tap changer off neutral cannot be represented")
    if off:
        tap = 1 + (pos - neu) * step / 100
        if str(tr.at[i, "tap_side"]) == "hv":
            hv *= tap
        else:
            lv *= tap
    hb = float(net.bus.at[int(tr.at[i, "hv_bus"]), "vn_kv"])
    lb = float(net.bus.at[int(tr.at[i, "lv_bus"]), "vn_kv"])
    ratio = (hv / hb) / (lv / lb)
    return (1.0 if abs(ratio - 1) <= RATIO_TOL else ratio), hv, lv


def trafo_rows(net: Any, label: Any, v_kv: float, star_key: Any) -> list[BranchRow]:
    """In-service two-winding transformers in pandapower's T model (``trafo_model="t"``, its
    default): the ideal transformer at the from (hv) end, the leakage impedance (referred to
    the tapped LV rating, as pandapower does) split by ``leakage_*_ratio_hv`` (default 0.5)
    at a star node `star_key(i)` that carries the magnetizing admittance
    (`BranchRow.ends_load_s`, VA at V_sys); without magnetizing, one line hv → lv."""
    out = []
    rows = rows_of(net, "trafo")
    for i in rows.index if len(rows) else []:
        h, lv_bus = int(rows.at[i, "hv_bus"]), int(rows.at[i, "lv_bus"])
        lab = label("trafo", i)
        ratio, _, vn_lv = trafo_ratio(net, i, lab)
        sn = num(rows.at[i, "sn_mva"])
        n_par = max(num(rows.at[i, "parallel"], 1.0), 1.0)
        vk, vkr = num(rows.at[i, "vk_percent"]) / 100, num(rows.at[i, "vkr_percent"], 0.0) / 100
        if not (sn > 0 and vk > 0 and 0 <= vkr <= vk):
            raise ConfigError(lab, "needs sn_mva > 0 and 0 ≤ vkr_percent ≤ vk_percent > 0")
        lb = float(net.bus.at[lv_bus, "vn_kv"])
        k = (v_kv / lb) ** 2  # ohm at the LV bus -> ohm at V_sys
        z_base = vn_lv**2 / sn  # ohm at the LV bus (kV²/MVA), pandapower's tapped LV rating
        r, x = vkr * z_base / n_par * k, math.sqrt(vk**2 - vkr**2) * z_base / n_par * k
        pfe = num(rows.at[i, "pfe_kw"], 0.0) * 1e-3 * n_par  # MW at vn_lv
        s_m = num(rows.at[i, "i0_percent"], 0.0) / 100 * sn * n_par
        q_m = math.sqrt(max(s_m**2 - pfe**2, 0.0))
        y_m = complex(pfe, -q_m) / vn_lv**2  # S at the LV bus
        shift = num(rows.at[i, "shift_degree"], 0.0)
        flow = _res(net, "trafo", i, ("p_hv_mw", "q_hv_mvar"))
        if y_m == 0:
            out.append(BranchRow(str(i), lab, h, lv_bus, r, x, 0.0, ratio, shift, flow))
            continue
        fr = (
            num(rows.at[i, "leakage_resistance_ratio_hv"], 0.5)
            if "leakage_resistance_ratio_hv" in rows
            else 0.5
        )
        fx = (
            num(rows.at[i, "leakage_reactance_ratio_hv"], 0.5)
            if "leakage_reactance_ratio_hv" in rows
            else 0.5
        )
        star = star_key(i)
        hv_part = BranchRow(str(i), lab, h, star, r * fr, x * fx, 0.0, ratio, shift, flow)
        hv_part.ends_load_s = {star: (y_m / k).conjugate() * (v_kv * 1e3) ** 2}  # VA at V_sys
        out.append(hv_part)
        out.append(BranchRow(f"{i}:lv", lab, star, lv_bus, r * (1 - fr), x * (1 - fx)))
    return out


def impedance_rows(net: Any, label: Any, v_kv: float) -> list[BranchRow]:
    """In-service pandapower `impedance` elements (per unit of their ``sn_mva`` on each end's
    nominal voltage, so across two levels a transformer at nominal ratio) as lines; their
    shunt parts gf + j·bf, gt + j·bt as constant admittances at the ends. An asymmetric one
    (rft ≠ rtf or xft ≠ xtf) is refused."""
    out = []
    rows = rows_of(net, "impedance")
    for i in rows.index if len(rows) else []:
        f, t = int(rows.at[i, "from_bus"]), int(rows.at[i, "to_bus"])
        lab = label("impedance", i)
        rft, xft = num(rows.at[i, "rft_pu"]), num(rows.at[i, "xft_pu"])
        if (num(rows.at[i, "rtf_pu"]), num(rows.at[i, "xtf_pu"])) != (rft, xft):
            raise ConfigError(
                lab, "an asymmetric impedance (rft ≠ rtf or xft ≠ xtf) cannot be represented"
            )
        sn = num(rows.at[i, "sn_mva"])  # per unit on sn and each end's own nominal voltage:
        z_ohm = (v_kv**2) / sn  # ohm at V_sys per pu of the element (kV²/MVA)
        r, x = rft * z_ohm, xft * z_ohm
        if not (sn > 0 and r >= 0 and x >= 0 and math.hypot(r, x) >= 1e-6):
            raise ConfigError(lab, "needs sn_mva > 0, rft_pu, xft_pu ≥ 0 and a nonzero impedance")
        row = BranchRow(
            str(i), lab, f, t, r, x, flow_va=_res(net, "impedance", i, ("p_from_mw", "q_from_mvar"))
        )
        for bus, g, b in ((f, "gf_pu", "bf_pu"), (t, "gt_pu", "bt_pu")):
            y_pu = complex(num(rows.at[i, g], 0.0), num(rows.at[i, b], 0.0)) if g in rows else 0j
            if y_pu:
                row.ends_load_s[bus] = y_pu.conjugate() * sn * 1e6  # VA at nominal voltage
        if row.flow_va is not None:
            vm = num(net.res_bus.at[f, "vm_pu"])
            row.flow_va -= row.ends_load_s.get(f, 0j) * vm**2
        out.append(row)
    return out
