"""A pandapower net as a droopdesign config document (the rules: docs/import.md).

pandapower is imported inside the functions, so this module loads without it; the format
registry (`droopdesign.io.netimport`) turns its absence into a one-line error. The nets come
from the readers of `droopdesign.io.pandapower_json` and `droopdesign.io.matpower` (never
from `pandapower.from_json`, which imports what a file names).
"""

from __future__ import annotations

import copy
import math
import warnings
from collections import Counter, deque
from typing import Any

from droopdesign.errors import ConfigError
from droopdesign.io.import_types import UNSUPPORTED_TABLES, ImportOptions, ImportResult

#: Largest |ratio − 1| of a transformer taken as nominal.
RATIO_TOL = 1e-9
#: Longest name the config accepts.
MAX_NAME = 200


def _num(v: Any, default: float = math.nan) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return default
    return x if math.isfinite(x) else default


def _clean(name: Any, fallback: str) -> str:
    s = "" if name is None or (isinstance(name, float) and math.isnan(name)) else str(name)
    s = "".join(ch for ch in s if ch.isprintable()).strip()[:MAX_NAME]
    return s or fallback


def _label(net: Any, table: str, idx: Any) -> str:
    """How messages name an element: ``table[idx] 'name'``."""
    name = net[table].at[idx, "name"] if "name" in net[table] else None
    nm = _clean(name, "")
    return f"{table}[{idx}]" + (f" {nm!r}" if nm else "")


def _table(net: Any, table: str) -> Any:
    """The in-service rows of `table` (an empty frame where the net has no such table)."""
    df = net[table] if table in net else None
    if df is None or len(df) == 0:
        return []
    return df[df["in_service"].astype(bool)] if "in_service" in df else df


def _refuse_or_drop(net: Any, opts: ImportOptions, warnings: list[str]) -> None:
    """Refuse (or, where `opts.drop` names the table, leave out) the elements no config key
    represents."""
    for table in UNSUPPORTED_TABLES:
        rows = _table(net, table)
        if len(rows) == 0:
            continue
        labels = [_label(net, table, i) for i in rows.index]
        if table not in opts.drop:
            raise ConfigError(
                labels[0],
                f"a {table} element cannot be represented in a droopdesign config; pass "
                f"--drop {table} to leave {'it' if len(labels) == 1 else 'all ' + str(len(labels))} out",
            )
        net[table].loc[rows.index, "in_service"] = False
        warnings.append(f"left out (--drop {table}): {', '.join(labels)}")


def _ext_grids(net: Any, opts: ImportOptions, warnings: list[str]) -> None:
    rows = _table(net, "ext_grid")
    if len(rows) == 0 or opts.ext_grid == "inverter":
        return
    labels = [_label(net, "ext_grid", i) for i in rows.index]
    if opts.ext_grid == "error":
        raise ConfigError(
            labels[0],
            "an external grid has no place in an islanded config; pass --ext-grid inverter "
            "(a grid-forming inverter with its power-flow slack power) or --ext-grid drop",
        )
    net.ext_grid.loc[rows.index, "in_service"] = False
    warnings.append(f"left out (--ext-grid drop): {', '.join(labels)}")


def _switches(net: Any, warnings: list[str]) -> None:
    """Closed bus-bus switches fuse their buses; an open line or transformer switch takes its
    element out (as pandapower's power flow does, less the charging of the still-closed
    end)."""
    import pandapower as pp

    sw = net.switch if "switch" in net else []
    for idx in list(sw.index) if len(sw) else []:
        if idx not in net.switch.index:  # fused away with its bus
            continue
        et, closed = sw.at[idx, "et"], bool(sw.at[idx, "closed"])
        bus, elem = int(sw.at[idx, "bus"]), int(sw.at[idx, "element"])
        if et == "b" and closed:
            if _num(sw.at[idx, "z_ohm"], 0.0) > 0:
                raise ConfigError(
                    _label(net, "switch", idx),
                    "a bus-bus switch with an impedance cannot be represented",
                )
            if bus != elem:
                pp.toolbox.fuse_buses(net, bus, elem)
        elif et in ("l", "t") and not closed:
            table = "line" if et == "l" else "trafo"
            if bool(net[table].at[elem, "in_service"]):
                net[table].at[elem, "in_service"] = False
                warnings.append(
                    f"{_label(net, table, elem)} left out: {_label(net, 'switch', idx)} is open"
                )


def _power_flow(net: Any) -> None:
    """pandapower's power flow of the net as imported: every load constant-impedance at
    nominal voltage, the transformers' magnetizing admittance split between their ends
    ("pi"), angles with the transformer phase shifts.

    The loads are solved as pandapower shunts (constant admittance) of the same power at the
    bus's nominal voltage: pandapower applies a load's ``const_z_*_percent`` to its bus's net
    injection (static generators on the bus included), which is not a constant impedance.
    """
    import pandapower as pp

    rows = _table(net, "load")
    for i in rows.index if len(rows) else []:
        sc = _num(rows.at[i, "scaling"], 1.0)
        b = int(rows.at[i, "bus"])
        pp.create_shunt(
            net,
            b,
            q_mvar=_num(rows.at[i, "q_mvar"]) * sc,
            p_mw=_num(rows.at[i, "p_mw"]) * sc,
            vn_kv=float(net.bus.at[b, "vn_kv"]),
            name=f"load {i} as impedance",
        )
        net.load.at[i, "in_service"] = False
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pp.runpp(net, trafo_model="pi", calculate_voltage_angles=True, numba=False)
    except Exception as exc:  # noqa: BLE001 - pandapower raises several types
        raise ConfigError(
            "", f"pandapower's power flow of the net failed ({type(exc).__name__}: {exc})"
        ) from None


def _buses(net: Any, opts: ImportOptions, warnings: list[str]) -> dict[int, str]:
    """The in-service, supplied buses: net index -> unique config name."""
    rows = _table(net, "bus")
    vm = net.res_bus.vm_pu
    dead = [i for i in rows.index if not math.isfinite(_num(vm.get(i)))]
    if dead:
        labels = [_label(net, "bus", i) for i in dead]
        if "isolated_buses" not in opts.drop:
            raise ConfigError(
                labels[0],
                f"no source supplies this bus{' and ' + str(len(dead) - 1) + ' more' if len(dead) > 1 else ''} "
                "(the config's network must be connected); pass --drop isolated_buses to leave them out",
            )
        warnings.append(f"left out (--drop isolated_buses): {', '.join(labels)}")
    names: dict[int, str] = {}
    seen: set[str] = set()
    for i in rows.index:
        if i in dead:
            continue
        nm = _clean(rows.at[i, "name"], str(i))
        if nm in seen:
            nm = f"{nm} #{i}"
        seen.add(nm)
        names[int(i)] = nm
    return names


def _angle_offsets(net: Any, buses: dict[int, str]) -> dict[int, float]:
    """Each bus's sum of transformer phase shifts from the first bus of its area (deg):
    pandapower's angle is the config's plus it. A loop whose shifts do not cancel cannot be
    represented without a phase-shifting transformer."""
    adj: dict[int, list[tuple[int, float, str]]] = {b: [] for b in buses}
    for i in _table(net, "line").index if len(_table(net, "line")) else []:
        f, t = int(net.line.at[i, "from_bus"]), int(net.line.at[i, "to_bus"])
        if f in adj and t in adj:
            adj[f].append((t, 0.0, "")), adj[t].append((f, 0.0, ""))
    for i in _table(net, "trafo").index if len(_table(net, "trafo")) else []:
        h, lv = int(net.trafo.at[i, "hv_bus"]), int(net.trafo.at[i, "lv_bus"])
        sh = _num(net.trafo.at[i, "shift_degree"], 0.0)
        if h in adj and lv in adj:
            lab = _label(net, "trafo", i)
            adj[h].append((lv, -sh, lab)), adj[lv].append((h, sh, lab))
    off: dict[int, float] = {}
    for start in buses:
        if start in off:
            continue
        off[start] = 0.0
        todo = deque([start])
        while todo:
            b = todo.popleft()
            for nb, d, lab in adj[b]:
                if nb not in off:
                    off[nb] = off[b] + d
                    todo.append(nb)
                elif abs(math.remainder(off[nb] - off[b] - d, 360.0)) > 1e-9:
                    raise ConfigError(
                        lab,
                        "its phase shift closes a loop whose shifts do not cancel; a "
                        "phase-shifting transformer cannot be represented",
                    )
    return off


def _refer(net: Any, bus: int, v_sys_kv: float) -> float:
    """(V_sys / V_bus)²: multiplies an impedance at `bus`'s level to refer it to V_sys."""
    return (v_sys_kv / float(net.bus.at[bus, "vn_kv"])) ** 2


def _shunt_load(loads: dict[int, complex], bus: int, s_va: complex) -> None:
    loads[bus] = loads.get(bus, 0j) + s_va


def _lines(
    net: Any, buses: dict[int, str], v_kv: float, f_hz: float, loads: dict[int, complex]
) -> list[dict[str, Any]]:
    """Lines as pi sections referred to V_sys; their shunt conductance as loads at both ends."""
    out = []
    rows = _table(net, "line")
    for i in rows.index if len(rows) else []:
        f, t = int(rows.at[i, "from_bus"]), int(rows.at[i, "to_bus"])
        if f not in buses or t not in buses:
            continue
        if net.bus.at[f, "vn_kv"] != net.bus.at[t, "vn_kv"]:
            raise ConfigError(_label(net, "line", i), "joins buses of different nominal voltages")
        k = _refer(net, f, v_kv)
        n_par = max(_num(rows.at[i, "parallel"], 1.0), 1.0)
        length = _num(rows.at[i, "length_km"])
        r = _num(rows.at[i, "r_ohm_per_km"]) * length / n_par
        x = _num(rows.at[i, "x_ohm_per_km"]) * length / n_par
        b = 2 * math.pi * f_hz * _num(rows.at[i, "c_nf_per_km"], 0.0) * 1e-9 * length * n_par
        g = (
            _num(rows.at[i, "g_us_per_km"], 0.0) * 1e-6 * length * n_par
            if "g_us_per_km" in rows
            else 0.0
        )
        if not math.isfinite(r + x) or math.hypot(r, x) * k < 1e-6 or r < 0 or x < 0:
            raise ConfigError(
                _label(net, "line", i),
                f"series impedance r = {r} ohm, x = {x} ohm cannot be represented (needs r, x ≥ 0 and |z| ≥ 1e-6 ohm)",
            )
        if b < 0:
            raise ConfigError(_label(net, "line", i), "negative shunt capacitance")
        for end in (f, t):  # G/2 at each end, at nominal voltage: P = G/2 · V²
            _shunt_load(loads, end, g / 2 * (float(net.bus.at[end, "vn_kv"]) * 1e3) ** 2)
        name = _clean(rows.at[i, "name"], f"line {i}")
        out.append(
            {
                "name": name,
                "from": buses[f],
                "to": buses[t],
                "r_ohm": r * k,
                "x_ohm": x * k,
                "b_siemens": b / k,
            }
        )
    return out


def _trafo_ratio(net: Any, i: Any) -> float:
    """The transformer's off-nominal ratio (1 where its rated voltages, with the tap, equal
    its buses'); a phase-shifting tap is refused."""
    tr = net.trafo
    hv, lv = _num(tr.at[i, "vn_hv_kv"]), _num(tr.at[i, "vn_lv_kv"])
    step, pos, neu = (_num(tr.at[i, c]) for c in ("tap_step_percent", "tap_pos", "tap_neutral"))
    if _num(tr.at[i, "tap_step_degree"], 0.0) != 0.0 and pos != neu and math.isfinite(pos):
        raise ConfigError(_label(net, "trafo", i), "a phase-shifting tap cannot be represented")
    if all(math.isfinite(v) for v in (step, pos, neu)) and pos != neu:
        tap = 1 + (pos - neu) * step / 100
        side = str(tr.at[i, "tap_side"])
        hv, lv = (hv * tap, lv) if side == "hv" else (hv, lv * tap)
    hb = float(net.bus.at[int(tr.at[i, "hv_bus"]), "vn_kv"])
    lb = float(net.bus.at[int(tr.at[i, "lv_bus"]), "vn_kv"])
    return (hv / hb) / (lv / lb)


def _trafos(
    net: Any,
    buses: dict[int, str],
    v_kv: float,
    opts: ImportOptions,
    loads: dict[int, complex],
    warnings: list[str],
) -> list[dict[str, Any]]:
    """Two-winding transformers as their series impedance referred to V_sys (no shunt
    susceptance); the magnetizing admittance as loads, half at each end."""
    out = []
    rows = _table(net, "trafo")
    for i in rows.index if len(rows) else []:
        h, lv = int(rows.at[i, "hv_bus"]), int(rows.at[i, "lv_bus"])
        if h not in buses or lv not in buses:
            continue
        lab = _label(net, "trafo", i)
        ratio = _trafo_ratio(net, i)
        if abs(ratio - 1) > RATIO_TOL:
            if not opts.nominal_taps:
                raise ConfigError(
                    lab,
                    f"off-nominal ratio {ratio:.6g} (tap off neutral, or rated voltages other than its buses'); "
                    "pass --nominal-taps to import it at its nominal ratio",
                )
            warnings.append(
                f"{lab} imported at its nominal ratio (--nominal-taps; its ratio is {ratio:.6g})"
            )
        sn = _num(rows.at[i, "sn_mva"])
        n_par = max(_num(rows.at[i, "parallel"], 1.0), 1.0)
        vk, vkr = _num(rows.at[i, "vk_percent"]) / 100, _num(rows.at[i, "vkr_percent"], 0.0) / 100
        if not (sn > 0 and vk > 0 and 0 <= vkr <= vk):
            raise ConfigError(lab, "needs sn_mva > 0 and 0 ≤ vkr_percent ≤ vk_percent > 0")
        z_base = v_kv**2 / sn  # ohm at V_sys (kV²/MVA)
        r, x = vkr * z_base / n_par, math.sqrt(vk**2 - vkr**2) * z_base / n_par
        pfe = _num(rows.at[i, "pfe_kw"], 0.0) * 1e3 * n_par
        s_m = _num(rows.at[i, "i0_percent"], 0.0) / 100 * sn * 1e6 * n_par
        q_m = math.sqrt(max(s_m**2 - pfe**2, 0.0))
        for end in (h, lv):
            _shunt_load(loads, end, complex(pfe, q_m) / 2)
        name = _clean(rows.at[i, "name"], f"trafo {i}")
        out.append(
            {
                "name": name,
                "from": buses[h],
                "to": buses[lv],
                "r_ohm": r,
                "x_ohm": x,
                "b_siemens": 0.0,
            }
        )
    return out


def _loads(net: Any, buses: dict[int, str], loads: dict[int, complex]) -> None:
    """Loads (constant impedance at nominal voltage) and shunts (constant admittance at the
    shunt's rated voltage, resized to the bus's nominal one) added per bus (VA)."""
    rows = _table(net, "load")
    for i in rows.index if len(rows) else []:
        b = int(rows.at[i, "bus"])
        sc = _num(rows.at[i, "scaling"], 1.0)
        _shunt_load(
            loads, b, complex(_num(rows.at[i, "p_mw"]), _num(rows.at[i, "q_mvar"])) * sc * 1e6
        )
    rows = _table(net, "shunt")
    for i in rows.index if len(rows) else []:
        b = int(rows.at[i, "bus"])
        step = _num(rows.at[i, "step"], 1.0)
        k = (
            float(net.bus.at[b, "vn_kv"]) / _num(rows.at[i, "vn_kv"], float(net.bus.at[b, "vn_kv"]))
        ) ** 2
        _shunt_load(
            loads, b, complex(_num(rows.at[i, "p_mw"]), _num(rows.at[i, "q_mvar"])) * step * k * 1e6
        )
    for b in list(loads):
        if b in buses and loads[b].real < -1e-9 * max(1.0, abs(loads[b])):
            raise ConfigError(
                f"load at {_label(net, 'bus', b)}",
                f"negative real power {loads[b].real:.6g} W (a source modelled as a load) cannot be a "
                "constant impedance; model it as an sgen",
            )


#: Source tables that become droop inverters, with the sign of their result P (pandapower's
#: storage uses the load convention).
SOURCE_TABLES = (("gen", 1.0), ("sgen", 1.0), ("storage", -1.0), ("ext_grid", 1.0))


def _sources(net: Any, buses: dict[int, str], warnings: list[str]) -> dict[int, list[dict]]:
    """Every in-service source (ext_grids that are still in service included), grouped by bus:
    its label, dispatch P, Q (W, var, from pandapower's power flow) and rating (VA)."""
    by_bus: dict[int, list[dict]] = {}
    unrated = []
    for table, sign in SOURCE_TABLES:
        rows = _table(net, table)
        res = net[f"res_{table}"] if len(rows) else None
        for i in rows.index if len(rows) else []:
            b = int(rows.at[i, "bus"])
            if b not in buses:
                continue
            p = sign * _num(res.at[i, "p_mw"], 0.0) * 1e6
            q = _num(res.at[i, "q_mvar"], 0.0) * 1e6 * (sign if table == "storage" else 1.0)
            lab = _label(net, table, i)
            rating = _num(rows.at[i, "sn_mva"]) * 1e6 if "sn_mva" in rows else math.nan
            if not rating > 0:
                rating = math.hypot(p, q)
                unrated.append(lab)
            if not rating > 0:
                raise ConfigError(lab, "has no sn_mva and no dispatch: give it a rating (sn_mva)")
            name = _clean(rows.at[i, "name"], f"{table} {i}") if "name" in rows else f"{table} {i}"
            by_bus.setdefault(b, []).append({"name": name, "p": p, "q": q, "rating": rating})
    if unrated:
        warnings.append(f"rated at their dispatched |S| (no sn_mva): {', '.join(unrated)}")
    return by_bus


def _inverters(
    by_bus: dict[int, list[dict]],
    buses: dict[int, str],
    opts: ImportOptions,
    f_hz: float,
    v_v: float,
) -> list[dict[str, Any]]:
    """One droop inverter per source bus (parallel sources summed: equal droop at rating makes
    them one source of the summed rating); kp = 2π·Δf/rating, kv = ΔV/rating."""
    df = opts.frequency_droop_hz if opts.frequency_droop_hz is not None else 0.01 * f_hz
    dv = opts.voltage_droop_v if opts.voltage_droop_v is not None else 0.02 * v_v
    out, seen = [], set()
    for b in sorted(by_bus):
        src = by_bus[b]
        name = "+".join(s["name"] for s in src)[:MAX_NAME]
        if name in seen or name == f"load@{buses[b]}":
            name = f"{name} @{buses[b]}"[:MAX_NAME]
        seen.add(name)
        rating = sum(s["rating"] for s in src)
        out.append(
            {
                "name": name,
                "bus": buses[b],
                "p_w": sum(s["p"] for s in src),
                "q_var": sum(s["q"] for s in src),
                "rating_va": rating,
                "kp": 2 * math.pi * df / rating,
                "kv": dv / rating,
                "wf": opts.wf_rad_s,
            }
        )
        if opts.coupling_x_pu > 0:
            out[-1]["coupling_x_ohm"] = opts.coupling_x_pu * v_v**2 / rating
        if opts.coupling_r_pu > 0:
            out[-1]["coupling_r_ohm"] = opts.coupling_r_pu * v_v**2 / rating
    return out


def _unique_branch_names(lines: list[dict[str, Any]], buses: dict[int, str]) -> None:
    """Make the branch names unique (a repeat gets ``#2``, ``#3``, …) and keep them off the
    names the results give the loads (``load@<bus>``)."""
    taken = {f"load@{b}" for b in buses.values()}
    for line in lines:
        base, k = line["name"], 1
        while line["name"] in taken:
            k += 1
            line["name"] = f"{base} #{k}"[:MAX_NAME]
        taken.add(line["name"])


def _voltage_level(net: Any, buses: dict[int, str], by_bus: dict[int, list]) -> float:
    """The level holding the most inverters (ties: the most buses, then the lowest), kV."""
    inv = Counter(float(net.bus.at[b, "vn_kv"]) for b in by_bus)
    allb = Counter(float(net.bus.at[b, "vn_kv"]) for b in buses)
    return min(allb, key=lambda v: (-inv.get(v, 0), -allb[v], v))


def net_to_document(net: Any, opts: ImportOptions, default_name: str) -> ImportResult:
    """The config document of the pandapower `net` (a copy is converted; `net` is unchanged).

    Raises
    ------
    ConfigError
        An element cannot be represented (named), the net has no source, or pandapower's
        power flow of it fails.
    """
    net = copy.deepcopy(net)
    warnings: list[str] = []
    _refuse_or_drop(net, opts, warnings)
    _ext_grids(net, opts, warnings)
    _switches(net, warnings)
    _power_flow(net)
    buses = _buses(net, opts, warnings)
    by_bus = _sources(net, buses, warnings)
    if not by_bus:
        raise ConfigError(
            "", "the net has no in-service gen, sgen, storage or ext_grid to become an inverter"
        )
    f_hz = _num(getattr(net, "f_hz", 50.0), 50.0)
    v_kv = opts.voltage_kv or _voltage_level(net, buses, by_bus)
    off = _angle_offsets(net, buses)
    loads: dict[int, complex] = {}
    lines = _lines(net, buses, v_kv, f_hz, loads) + _trafos(net, buses, v_kv, opts, loads, warnings)
    _unique_branch_names(lines, buses)
    _loads(net, buses, loads)
    bus_rows = []
    for b, nm in buses.items():
        row: dict[str, Any] = {"name": nm}
        s = loads.get(b, 0j)  # powers at nominal voltage are invariant under referral
        if abs(s) > 0:
            row["load"] = {"p_w": max(s.real, 0.0), "q_var": s.imag}
        bus_rows.append(row)
    name = opts.name or _clean(getattr(net, "name", ""), default_name)
    doc = {
        "system": {"name": name, "frequency_hz": f_hz, "voltage_v": v_kv * 1e3},
        "operating_point": {"mode": "dispatch"},
        "buses": bus_rows,
        "lines": lines,
        "inverters": _inverters(by_bus, buses, opts, f_hz, v_kv * 1e3),
    }
    ref = min(off[b] for b in buses) if buses else 0.0
    return ImportResult(
        document=doc,
        warnings=tuple(warnings),
        notes=_notes(net, v_kv, opts, f_hz),
        bus_index={nm: b for b, nm in buses.items()},
        angle_offset_deg={nm: off[b] - ref for b, nm in buses.items()},
    )


def _notes(net: Any, v_kv: float, opts: ImportOptions, f_hz: float) -> tuple[str, ...]:
    df = opts.frequency_droop_hz if opts.frequency_droop_hz is not None else 0.01 * f_hz
    dv = opts.voltage_droop_v if opts.voltage_droop_v is not None else 0.02 * v_kv * 1e3
    levels = sorted({float(v) for v in net.bus.vn_kv})
    return (
        f"Impedances referred to {v_kv * 1e3:g} V (the net's levels: {', '.join(f'{v:g}' for v in levels)} kV);",
        "transformers: series impedance at nominal ratio, magnetizing as loads half at each end;",
        "loads and shunts: constant impedance at nominal voltage; bus angles: pandapower's less the",
        "transformer phase shifts; inverters: every gen, sgen, storage (and ext_grid with",
        f"--ext-grid inverter), one per bus, dispatched by pandapower's power flow, kp = 2π·{df:g} Hz/rating,",
        f"kv = {dv:g} V/rating, wf = {opts.wf_rad_s:g} rad/s, coupling reactance {opts.coupling_x_pu:g} pu of the rating"
        + (f", resistance {opts.coupling_r_pu:g} pu." if opts.coupling_r_pu else "."),
    )
