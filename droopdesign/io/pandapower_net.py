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
from dataclasses import replace
from functools import partial
from typing import Any

from droopdesign.errors import ConfigError
from droopdesign.io.import_types import UNSUPPORTED_TABLES, ImportOptions, ImportResult
from droopdesign.io.matpower import F_HZ
from droopdesign.io.pandapower_branches import (
    BranchRow,
    impedance_rows,
    line_rows,
    trafo_rows,
)
from droopdesign.io.stiff_sites import stiff_sites_warning

#: Longest name the config accepts.
MAX_NAME = 200
#: Source tables that become droop inverters, with the sign of their result P (pandapower's
#: storage uses the load convention).
SOURCE_TABLES = (("gen", 1.0), ("sgen", 1.0), ("storage", -1.0), ("ext_grid", 1.0))
#: A load's ZIP fractions (pandapower); any nonzero one makes it voltage dependent.
ZIP_COLUMNS = ("const_z_p_percent", "const_i_p_percent", "const_z_q_percent", "const_i_q_percent")


#: The frequency pandapower's MATPOWER converter assumes (Hz): it turns a branch's charging
#: susceptance into a capacitance at it.
MATPOWER_F_HZ = F_HZ


def set_frequency(net: Any, f_hz: float) -> None:
    """Give a net read from a MATPOWER case (``from_mpc`` at `MATPOWER_F_HZ`) the nominal
    frequency `f_hz` (Hz), keeping every line's charging susceptance B = 2π·f·C: C scales by
    MATPOWER_F_HZ / f_hz (reactances are given at the nominal frequency, as MATPOWER's)."""
    scale = MATPOWER_F_HZ / f_hz
    if "line" in net and len(net.line):
        net.line["c_nf_per_km"] = net.line["c_nf_per_km"] * scale
    net.f_hz = float(f_hz)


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
    element out, a line open at one end leaving its charging at the other (`_hang_line`), as
    pandapower's power flow keeps it."""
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
                kept = _hang_line(net, elem, bus) if table == "line" else ""
                warnings.append(
                    f"{_label(net, table, elem)} left out: {_label(net, 'switch', idx)} is open{kept}"
                )


def _hang_line(net: Any, line: int, open_bus: int) -> str:
    """A line open at `open_bus` alone still loads its other end with its pi section ending
    in the open air (as pandapower's power flow keeps it): y = y_sh + 1/(z + 1/y_sh), y_sh the
    end's half of the charging and conductance; added there as a pandapower shunt. Returns
    the warning's note ("" where nothing hangs: both ends open, or no charging)."""
    import pandapower as pp

    ln = net.line
    ends = (int(ln.at[line, "from_bus"]), int(ln.at[line, "to_bus"]))
    sw = net.switch
    opened = {
        int(sw.at[i, "bus"])
        for i in sw.index
        if sw.at[i, "et"] == "l"
        and int(sw.at[i, "element"]) == line
        and not bool(sw.at[i, "closed"])
    }
    closed_end = [b for b in ends if b not in opened]
    n_par = max(_num(ln.at[line, "parallel"], 1.0), 1.0)
    km = _num(ln.at[line, "length_km"])
    f_hz = _num(getattr(net, "f_hz", 50.0), 50.0)
    g = _num(ln.at[line, "g_us_per_km"], 0.0) * 1e-6 if "g_us_per_km" in ln else 0.0
    y_sh = (
        complex(g, 2 * math.pi * f_hz * _num(ln.at[line, "c_nf_per_km"], 0.0) * 1e-9)
        * km
        * n_par
        / 2
    )
    if len(closed_end) != 1 or y_sh == 0:
        return ""
    z = complex(_num(ln.at[line, "r_ohm_per_km"]), _num(ln.at[line, "x_ohm_per_km"])) * km / n_par
    y = y_sh + 1 / (z + 1 / y_sh)  # S
    b = closed_end[0]
    s = y.conjugate() * float(net.bus.at[b, "vn_kv"]) ** 2  # MVA at the bus's nominal voltage
    pp.create_shunt(
        net,
        b,
        q_mvar=s.imag,
        p_mw=s.real,
        vn_kv=float(net.bus.at[b, "vn_kv"]),
        name=f"{_label(net, 'line', line)} open at one end",
    )
    return f" (its charging at {_label(net, 'bus', b)} kept, {-s.imag * 1e6:.4g} var)"


def _islands(net: Any, opts: ImportOptions, warnings: list[str]) -> None:
    """Keep one island of the net: its connected parts over in-service lines, transformers,
    impedances and closed switches (fused before) that hold a source. A net with several is
    refused (one line: how many, and ``--island K``) unless `opts.island` picks one; the other
    buses are taken out of service (and every element at them with them)."""
    buses = [int(b) for b in _table(net, "bus").index]
    parent = {b: b for b in buses}

    def root(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for table, ends in (
        ("line", ("from_bus", "to_bus")),
        ("trafo", ("hv_bus", "lv_bus")),
        ("impedance", ("from_bus", "to_bus")),
    ):
        rows = _table(net, table)
        for i in rows.index if len(rows) else []:
            a, b = (int(rows.at[i, c]) for c in ends)
            if a in parent and b in parent:
                parent[root(a)] = root(b)
    sourced = {
        root(int(r.bus))
        for t, _ in SOURCE_TABLES
        for _, r in (_table(net, t).iterrows() if len(_table(net, t)) else [])
        if int(r.bus) in parent
    }
    comps: dict[int, list[int]] = {}
    for b in buses:
        comps.setdefault(root(b), []).append(b)
    islands = sorted((m for r, m in comps.items() if r in sourced), key=min)
    if len(islands) <= 1 and opts.island in (None, 1):
        return
    n = len(islands)
    sizes = ", ".join(
        f"{k + 1}: {len(m)} buses from {_label(net, 'bus', min(m))}" for k, m in enumerate(islands)
    )
    if opts.island is None or opts.island > n:
        raise ConfigError(
            "--island" if opts.island else "",
            f"the net has {n} island{'s' if n > 1 else ''} with sources ({sizes}); pass "
            f"--island K (1 to {n}) to import one of them",
        )
    keep = set(islands[opts.island - 1])
    out = [b for b in buses if b not in keep and root(b) in sourced]
    net.bus.loc[out, "in_service"] = False
    warnings.append(f"imported island {opts.island} of {n} (--island; {sizes})")


def _has_slack(net: Any) -> bool:
    """Whether pandapower's power flow has a slack: an in-service ext_grid or slack gen at an
    in-service bus."""
    live = {int(i) for i in _table(net, "bus").index}
    grids = _table(net, "ext_grid")
    if len(grids) and any(int(b) in live for b in grids["bus"]):
        return True
    gens = _table(net, "gen")
    return bool(
        len(gens)
        and "slack" in gens
        and any(int(b) in live for b in gens["bus"][gens["slack"].astype(bool)])
    )


def _power_flow(net: Any) -> None:
    """pandapower's power flow of the net as the user runs it (``runpp`` with its defaults:
    the transformers' T model, loads with their ZIP fractions; angles with the transformer
    phase shifts), solved to 1e-10 MVA."""
    import pandapower as pp

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pp.runpp(
                net,
                calculate_voltage_angles=True,
                numba=False,
                tolerance_mva=1e-10,
                max_iteration=50,
            )
    except Exception as exc:  # noqa: BLE001 - pandapower raises several types
        raise ConfigError(
            "", f"pandapower's power flow of the net failed ({type(exc).__name__}: {exc})"
        ) from None


def _buses(net: Any, opts: ImportOptions, warnings: list[str], solved: bool) -> dict[int, str]:
    """The in-service, supplied buses: net index -> unique config name. Unsupplied: no
    power-flow voltage (`solved`), else no source on their connected part."""
    rows = _table(net, "bus")
    if solved:
        vm = net.res_bus.vm_pu
        dead = [i for i in rows.index if not math.isfinite(_num(vm.get(i)))]
    else:
        dead = _unsourced(net, [int(i) for i in rows.index])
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


def _unsourced(net: Any, buses: list[int]) -> list[int]:
    """The buses without a path to a source (over in-service branches)."""
    adj: dict[int, set[int]] = {b: set() for b in buses}
    for table, ends in (
        ("line", ("from_bus", "to_bus")),
        ("trafo", ("hv_bus", "lv_bus")),
        ("impedance", ("from_bus", "to_bus")),
    ):
        rows = _table(net, table)
        for i in rows.index if len(rows) else []:
            a, b = (int(rows.at[i, c]) for c in ends)
            if a in adj and b in adj:
                adj[a].add(b), adj[b].add(a)
    todo = deque(
        int(r.bus)
        for t, _ in SOURCE_TABLES
        for _, r in (_table(net, t).iterrows() if len(_table(net, t)) else [])
        if int(r.bus) in adj
    )
    seen = set(todo)
    while todo:
        for nb in adj[todo.popleft()] - seen:
            seen.add(nb)
            todo.append(nb)
    return [b for b in buses if b not in seen]


def _angle_offsets(rows: list[BranchRow], nodes: list[int]) -> dict[int, float]:
    """Each node's sum of transformer phase shifts from the first node of its area (deg):
    pandapower's angle is the config's plus it. A loop whose shifts do not cancel cannot be
    represented without a phase-shifting transformer."""
    adj: dict[int, list[tuple[int, float, str]]] = {b: [] for b in nodes}
    for br in rows:
        adj[br.a].append((br.b, -br.shift_deg, br.label))
        adj[br.b].append((br.a, br.shift_deg, br.label))
    off: dict[int, float] = {}
    for start in nodes:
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


def _nominal_taps(net: Any, opts: ImportOptions, warnings: list[str]) -> None:
    """With `opts.nominal_taps`, set every tap to neutral before the power flow (so the
    dispatch and the network agree), warned by name."""
    rows = _table(net, "trafo")
    if not opts.nominal_taps or len(rows) == 0:
        return
    moved = []
    for i in rows.index:
        pos, neu = _num(rows.at[i, "tap_pos"]), _num(rows.at[i, "tap_neutral"])
        if math.isfinite(pos) and math.isfinite(neu) and pos != neu:
            net.trafo.at[i, "tap_pos"] = neu
            moved.append(_label(net, "trafo", i))
    if moved:
        warnings.append(
            f"taps set to neutral before the power flow (--nominal-taps): {', '.join(moved)}"
        )


def _bus_loads(net: Any, buses: dict[int, str], solved: bool) -> dict[int, complex]:
    """Each bus's loads and shunts (VA): with a power flow (`solved`), what they draw at the
    bus's solved voltage (pandapower's ``res_load``, its ZIP fractions applied, and
    ``res_shunt``); without, at the nominal voltage."""
    out: dict[int, complex] = {}
    for table in ("load", "shunt"):
        rows = _table(net, table)
        for i in rows.index if len(rows) else []:
            b = int(rows.at[i, "bus"])
            if b not in buses:
                continue
            if solved:
                s = complex(
                    _num(net[f"res_{table}"].at[i, "p_mw"], 0.0),
                    _num(net[f"res_{table}"].at[i, "q_mvar"], 0.0),
                )
            elif table == "load":
                s = complex(_num(rows.at[i, "p_mw"]), _num(rows.at[i, "q_mvar"])) * _num(
                    rows.at[i, "scaling"], 1.0
                )
            else:
                vb = float(net.bus.at[b, "vn_kv"])
                k = (vb / _num(rows.at[i, "vn_kv"], vb)) ** 2
                s = (
                    complex(_num(rows.at[i, "p_mw"]), _num(rows.at[i, "q_mvar"]))
                    * _num(rows.at[i, "step"], 1.0)
                    * k
                )
            out[b] = out.get(b, 0j) + s * 1e6
    return out


def _zip_loads(net: Any, buses: dict[int, str], warnings: list[str]) -> dict[int, complex]:
    """The loads and shunts (VA) pandapower's solved network draws at each bus with a ZIP load
    (const_z or const_i ≠ 0): the sources' dispatch less the bus's injection into the network
    (``runpp``'s own Ybus and voltages, shunts in it). pandapower combines a bus's ZIP
    fractions over its net injection (the other loads and the sources at it included), so
    ``res_load`` can differ from what its solution draws; where it does, warned by name."""
    rows = _table(net, "load")
    cols = [c for c in ZIP_COLUMNS if c in rows] if len(rows) else []
    zip_bus = {
        int(rows.at[i, "bus"])
        for i in (rows.index if cols else [])
        if any(_num(rows.at[i, c], 0.0) != 0 for c in cols)
    }
    zip_bus &= set(buses)
    if not zip_bus:
        return {}
    src = _source_injections(net)
    try:  # pandapower's solved network: its own Ybus and voltages
        ppc = net._ppc["internal"]
        inj = ppc["V"] * (ppc["Ybus"] @ ppc["V"]).conj() * float(net.sn_mva)
        lookup = net._pd2ppc_lookups["bus"]
    except (AttributeError, KeyError, TypeError):  # another pandapower's internals
        warnings.append(
            "ZIP loads sized by res_load: this pandapower's solved network could not be read"
        )
        return {}
    elements = _bus_loads(net, buses, True)
    out = {}
    for b in sorted(zip_bus):
        out[b] = (src.get(b, 0j) - complex(inj[lookup[b]])) * 1e6 + _shunt_power(net, b)
        d = out[b] - elements.get(b, 0j)
        if abs(d) > 1e-9 * abs(out[b]) + 1e-3:
            warnings.append(
                f"{_label(net, 'bus', b)}: pandapower applies its loads' ZIP fractions to the "
                f"bus's net injection, so its solution draws {d.real:.6g} W, {d.imag:.6g} var "
                "more than res_load says there; the config's load is the solution's"
            )
    return out


def _source_injections(net: Any) -> dict[int, complex]:
    """Every bus's sources' power-flow injection (MVA, generator convention)."""
    src: dict[int, complex] = {}
    for table, sign in SOURCE_TABLES:
        rows = _table(net, table)
        for i in rows.index if len(rows) else []:
            r = net[f"res_{table}"]
            s = complex(_num(r.at[i, "p_mw"], 0.0), _num(r.at[i, "q_mvar"], 0.0))
            b = int(rows.at[i, "bus"])
            src[b] = src.get(b, 0j) + (sign * s if table == "storage" else s)
    return src


def _shunt_power(net: Any, b: int) -> complex:
    """The shunts' power at bus `b` (VA; pandapower keeps them in its Ybus)."""
    rows = _table(net, "shunt")
    return sum(
        (
            complex(
                _num(net.res_shunt.at[i, "p_mw"], 0.0), _num(net.res_shunt.at[i, "q_mvar"], 0.0)
            )
            * 1e6
            for i in (rows.index if len(rows) else [])
            if int(rows.at[i, "bus"]) == b
        ),
        0j,
    )


def _sources(
    net: Any, buses: dict[int, str], warnings: list[str], solved: bool
) -> dict[int, list[dict]]:
    """Every in-service source (ext_grids that are still in service included), grouped by bus:
    its label, P, Q (W, var: pandapower's power flow where it was `solved`, else the element's
    own p_mw, q_mvar, a gen's Q 0, the droop set-points) and rating (VA)."""
    by_bus: dict[int, list[dict]] = {}
    unrated = []
    for table, sign in SOURCE_TABLES:
        rows = _table(net, table)
        res = (net[f"res_{table}"] if solved else rows) if len(rows) else None
        for i in rows.index if len(rows) else []:
            b = int(rows.at[i, "bus"])
            if b not in buses:
                continue
            p = sign * _num(res.at[i, "p_mw"], 0.0) * 1e6
            q_mvar = _num(res.at[i, "q_mvar"], 0.0) if "q_mvar" in res else 0.0
            q = q_mvar * 1e6 * (sign if table == "storage" else 1.0)
            lab = _label(net, table, i)
            rating = _num(rows.at[i, "sn_mva"]) * 1e6 if "sn_mva" in rows else math.nan
            if not rating > 0:
                rating = math.hypot(p, q)
                unrated.append(lab)
            if not rating > 0:
                raise ConfigError(lab, "has no sn_mva and no dispatch: give it a rating (sn_mva)")
            name = _clean(rows.at[i, "name"], f"{table} {i}") if "name" in rows else f"{table} {i}"
            by_bus.setdefault(b, []).append(
                {"name": name, "p": p, "q": q, "rating": rating, "table": table}
            )
    if unrated:
        warnings.append(f"rated at their dispatched |S| (no sn_mva): {', '.join(unrated)}")
    return by_bus


def _sgen_mapping(
    by_bus: dict[int, list[dict]], opts: ImportOptions, solved: bool, warnings: list[str]
) -> ImportOptions:
    """`opts` with the sgens' mapping this net allows: grid-following units need the
    dispatch (a slack) and a grid-forming source beside them.

    Raises
    ------
    ConfigError
        Every source is an sgen and they are to be grid-following (nothing forms the grid).
    """
    if opts.sgen_as != "grid_following":
        return opts
    tables = {s["table"] for src in by_bus.values() for s in src}
    if "sgen" not in tables:
        return opts
    if tables == {"sgen"}:
        raise ConfigError(
            "--sgen-as",
            "the net's only sources are sgens, which become grid-following units and form no "
            "grid; pass --sgen-as grid_forming (or add a gen, storage or --ext-grid inverter)",
        )
    if not solved:
        warnings.append(
            "no slack: the sgens are imported as grid-forming droop inverters (grid-following "
            'units need operating_point.mode = "dispatch"), as with --sgen-as grid_forming'
        )
        return replace(opts, sgen_as="grid_forming")
    return opts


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
        following = opts.sgen_as == "grid_following" and all(s["table"] == "sgen" for s in src)
        x_pu = opts.coupling_x_pu if opts.coupling_x_pu > 0 or not following else GFL_FILTER_X_PU
        if x_pu > 0:
            out[-1]["coupling_x_ohm"] = x_pu * v_v**2 / rating
        if opts.coupling_r_pu > 0:
            out[-1]["coupling_r_ohm"] = opts.coupling_r_pu * v_v**2 / rating
        if following:
            out[-1]["grid_following"] = grid_following_gains(out[-1], f_hz, v_v)
    return out


#: A grid-following unit's defaults (`grid_following_gains`): its filter reactance where
#: ``--coupling-x-pu`` gives none (pu of its rating), its PLL's natural frequency (Hz) and
#: damping on a stiff grid, its voltage low-pass (rad/s), its current loop's bandwidth (Hz).
GFL_FILTER_X_PU = 0.1
GFL_PLL_HZ, GFL_PLL_ZETA = 20.0, 0.7
GFL_LOWPASS_RAD_S = 1000.0
GFL_CURRENT_HZ = 200.0


def grid_following_gains(entry: dict[str, Any], f_hz: float, v_v: float) -> dict[str, float]:
    """``[inverters.grid_following]`` of an imported unit: the SRF-PLL of natural frequency
    ωn = 2π·`GFL_PLL_HZ` and damping `GFL_PLL_ZETA` on a stiff grid of the config's voltage V
    (s² + kp·V·s + ki·V: kp = 2ζωn/V, ki = ωn²/V), and the current loop of bandwidth
    α = 2π·`GFL_CURRENT_HZ` through its filter L = X/ω0, R: kpc = α·L, kic = α·R, or α²·L/10
    (its zero a decade below α) where R = 0."""
    wn, alpha = 2 * math.pi * GFL_PLL_HZ, 2 * math.pi * GFL_CURRENT_HZ
    ell = entry["coupling_x_ohm"] / (2 * math.pi * f_hz)
    r = entry.get("coupling_r_ohm", 0.0)
    return {
        "kp_pll": 2 * GFL_PLL_ZETA * wn / v_v,
        "ki_pll": wn**2 / v_v,
        "wlp_rad_s": GFL_LOWPASS_RAD_S,
        "kpc": alpha * ell,
        "kic": alpha * r if r > 0 else alpha**2 * ell / 10,
    }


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
        An element cannot be represented (named), the net has no source or several islands
        (without `opts.island`), or pandapower's power flow of it fails.
    """
    net = copy.deepcopy(net)
    warnings: list[str] = []
    _refuse_or_drop(net, opts, warnings)
    _ext_grids(net, opts, warnings)
    _switches(net, warnings)
    _islands(net, opts, warnings)
    _nominal_taps(net, opts, warnings)
    solved = _has_slack(net)
    if solved:
        _power_flow(net)
    else:
        warnings.append(
            "no slack (ext_grid or slack gen): the inverters' set-points are the elements' "
            "p_mw, q_mvar at nominal voltage and frequency, the operating point the droop "
            'power flow (operating_point.mode = "droop"); loads at nominal voltage'
        )
    buses = _buses(net, opts, warnings, solved)
    by_bus = _sources(net, buses, warnings, solved)
    if not by_bus:
        raise ConfigError(
            "", "the net has no in-service gen, sgen, storage or ext_grid to become an inverter"
        )
    opts = _sgen_mapping(by_bus, opts, solved, warnings)
    f_hz = _num(getattr(net, "f_hz", 50.0), 50.0)
    v_kv = opts.voltage_kv or _voltage_level(net, buses, by_bus)
    rows, stars = _branch_rows(net, buses, v_kv, f_hz)
    nodes = {**buses, **stars}
    off = _angle_offsets(rows, list(nodes))
    lines = [_line_entry(br, nodes) for br in rows]
    _unique_branch_names(lines, nodes)
    bus_rows = _bus_entries(net, buses, stars, rows, v_kv, solved, warnings)
    name = opts.name or _clean(getattr(net, "name", ""), default_name)
    doc = {
        "system": {"name": name, "frequency_hz": f_hz, "voltage_v": v_kv * 1e3},
        "operating_point": {"mode": "dispatch", "max_residual_rel": 1e-6}
        if solved
        else {"mode": "droop"},
        "buses": bus_rows,
        "lines": lines,
        "inverters": _inverters(by_bus, buses, opts, f_hz, v_kv * 1e3),
    }
    hint = stiff_sites_warning(doc)
    if hint:
        warnings.append(hint)
    ref = min(off[b] for b in buses) if buses else 0.0
    return ImportResult(
        document=doc,
        warnings=tuple(warnings),
        notes=_notes(
            net, v_kv, opts, f_hz, any(s["table"] == "sgen" for v in by_bus.values() for s in v)
        ),
        bus_index={nm: b for b, nm in buses.items()},
        angle_offset_deg={nm: off[b] - ref for b, nm in nodes.items()},
        reference=_reference(net, buses, rows, lines, off, ref) if solved else {},
    )


def _branch_rows(
    net: Any, buses: dict[int, str], v_kv: float, f_hz: float
) -> tuple[list[BranchRow], dict[int, str]]:
    """The branches with both ends imported, and the transformers' star nodes (key -> name,
    keys above every bus index)."""
    base = (max(int(i) for i in net.bus.index) + 1) if len(net.bus) else 0
    label = partial(_label, net)
    rows = line_rows(net, label, v_kv, f_hz) + impedance_rows(net, label, v_kv)
    rows += trafo_rows(net, label, v_kv, lambda i: base + int(i))
    for br in rows:  # the element's name, else "<table> <index>"; a star's lv half ":lv"
        table, idx = br.label.split("[", 1)[0], int(br.name.split(":")[0])
        nm = _clean(net[table].at[idx, "name"], f"{table} {idx}")
        br.name = nm + (":lv" if br.name.endswith(":lv") else "")
    stars: dict[int, str] = {}
    for br in rows:
        for end in (br.a, br.b):
            if end >= base and end not in stars:
                i = end - base
                stars[end] = f"{_clean(net.trafo.at[i, 'name'], f'trafo {i}')}:star"
    kept = [br for br in rows if all(e in buses or e in stars for e in (br.a, br.b))]
    inside = {br.b for br in kept if br.a in buses and br.b in stars}
    inside &= {br.a for br in kept if br.b in buses and br.a in stars}  # both halves kept
    kept = [br for br in kept if all(e in buses or e in inside for e in (br.a, br.b))]
    stars = {k: nm for k, nm in stars.items() if k in inside}
    taken = set(buses.values())
    for k, nm in stars.items():
        while nm in taken:
            nm += "#"
        stars[k] = nm
        taken.add(nm)
    return kept, stars


def _line_entry(br: BranchRow, nodes: dict[int, str]) -> dict[str, Any]:
    entry = {
        "name": br.name[:MAX_NAME],
        "from": nodes[br.a],
        "to": nodes[br.b],
        "r_ohm": br.r_ohm,
        "x_ohm": br.x_ohm,
        "b_siemens": br.b_siemens,
    }
    if br.ratio != 1.0:
        entry["ratio"] = br.ratio
    return entry


def _bus_entries(
    net: Any,
    buses: dict[int, str],
    stars: dict[int, str],
    rows: list[BranchRow],
    v_kv: float,
    solved: bool,
    warnings: list[str],
) -> list[dict[str, Any]]:
    """The ``[[buses]]``: per bus one constant-impedance load drawing, at its power-flow
    voltage (``v_v``), what its loads and shunts draw there, plus the constant admittances
    (line conductance, magnetizing, impedance shunts) at that voltage; at the nominal voltage
    without a power flow or where only constant admittances sit."""
    drawn = _bus_loads(net, buses, solved)
    if solved:
        drawn.update(_zip_loads(net, buses, warnings))
    fixed: dict[int, complex] = {}
    for br in rows:
        for end, s in br.ends_load_s.items():
            fixed[end] = fixed.get(end, 0j) + s
    out = []
    for b, nm in {**buses, **stars}.items():
        row: dict[str, Any] = {"name": nm}
        at_flow = solved and b in drawn  # else: the power at the nominal voltage
        vm = _num(net.res_bus.at[b, "vm_pu"]) if at_flow else 1.0
        s = drawn.get(b, 0j) + fixed.get(b, 0j) * vm**2  # VA at that voltage
        if s.real < -1e-9 * max(1.0, abs(s)):
            raise ConfigError(
                f"load at {_label(net, 'bus', b) if b in buses else nm}",
                f"negative real power {s.real:.6g} W (a source modelled as a load) cannot be a "
                "constant impedance; model it as an sgen",
            )
        if abs(s) > 0:
            row["load"] = {"p_w": max(s.real, 0.0), "q_var": s.imag}
            if at_flow:
                row["load"]["v_v"] = vm * v_kv * 1e3
        out.append(row)
    return out


def _reference(
    net: Any,
    buses: dict[int, str],
    rows: list[BranchRow],
    lines: list[dict[str, Any]],
    off: dict[int, float],
    ref: float,
) -> dict[str, Any]:
    """pandapower's solution the config should reproduce (`ImportResult.reference`)."""
    return {
        "vm_pu": {nm: float(net.res_bus.at[b, "vm_pu"]) for b, nm in buses.items()},
        "va_deg": {
            nm: float(net.res_bus.at[b, "va_degree"]) - (off[b] - ref) for b, nm in buses.items()
        },
        "flow_va": {
            ln["name"]: (br.flow_va.real, br.flow_va.imag)
            for br, ln in zip(rows, lines, strict=True)
            if br.flow_va is not None
        },
    }


def _notes(
    net: Any, v_kv: float, opts: ImportOptions, f_hz: float, sgens: bool = False
) -> tuple[str, ...]:
    df = opts.frequency_droop_hz if opts.frequency_droop_hz is not None else 0.01 * f_hz
    dv = opts.voltage_droop_v if opts.voltage_droop_v is not None else 0.02 * v_kv * 1e3
    levels = sorted({float(v) for v in net.bus.vn_kv})
    return (
        f"Impedances referred to {v_kv * 1e3:g} V (the net's levels: {', '.join(f'{v:g}' for v in levels)} kV);",
        "transformers: pandapower's T model (an ideal transformer at the tap ratio, the leakage",
        "impedance split at a star bus with the magnetizing load); loads and shunts: one constant",
        "impedance per bus drawing their power-flow P, Q at the bus's power-flow voltage (v_v);",
        "bus angles: pandapower's less the transformer phase shifts; inverters: every gen, sgen,",
        "storage (and ext_grid with --ext-grid inverter), one per bus, dispatched by pandapower's",
        f"power flow (runpp), kp = 2π·{df:g} Hz/rating,",
        f"kv = {dv:g} V/rating, wf = {opts.wf_rad_s:g} rad/s, coupling reactance {opts.coupling_x_pu:g} pu of the rating"
        + (f", resistance {opts.coupling_r_pu:g} pu." if opts.coupling_r_pu else "."),
    ) + (_gfl_note(opts) if sgens else ())


def _gfl_note(opts: ImportOptions) -> tuple[str, ...]:
    """The header lines of the sgens' mapping."""
    if opts.sgen_as != "grid_following":
        return ("sgens: grid-forming droop inverters as the gens (--sgen-as grid_forming).",)
    x = opts.coupling_x_pu if opts.coupling_x_pu > 0 else GFL_FILTER_X_PU
    return (
        "sgens (a bus of sgens only): grid-following units, their filter the coupling reactance",
        f"({x:g} pu), SRF-PLL ωn = 2π·{GFL_PLL_HZ:g} Hz, ζ {GFL_PLL_ZETA:g} on a stiff grid, its voltage low-pass",
        f"{GFL_LOWPASS_RAD_S:g} rad/s, current loop 2π·{GFL_CURRENT_HZ:g} Hz (kpc = α·L, kic = α·R or α²·L/10).",
    )
