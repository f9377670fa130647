"""Small pandapower nets for the import tests, and pandapower's own power flow of a net (the
reference the imported config is held to)."""

from __future__ import annotations

import copy
import math

import numpy as np


def mixed_net():
    """Two voltage levels (20 kV, 0.4 kV) with an external grid, a line with charging and
    shunt conductance, a Dyn5 transformer (150°) with magnetizing losses, an LV loop, loads,
    a capacitor bank, an sgen with a storage unit beside it (one inverter), and a gen without
    a rating."""
    import pandapower as pp

    net = pp.create_empty_network(name="mixed test net", f_hz=50.0)
    b = [pp.create_bus(net, vn, name=f"b{k}") for k, vn in enumerate((20, 20, 0.4, 0.4, 0.4, 0.4))]
    pp.create_ext_grid(net, b[0], vm_pu=1.02, name="grid")
    pp.create_line_from_parameters(
        net,
        b[0],
        b[1],
        2.0,
        r_ohm_per_km=0.3,
        x_ohm_per_km=0.35,
        c_nf_per_km=250.0,
        max_i_ka=0.4,
        g_us_per_km=1.5,
        name="mv line",
    )
    pp.create_transformer_from_parameters(
        net,
        b[1],
        b[2],
        sn_mva=0.63,
        vn_hv_kv=20.0,
        vn_lv_kv=0.4,
        vkr_percent=1.2,
        vk_percent=6.0,
        pfe_kw=1.4,
        i0_percent=0.5,
        shift_degree=150.0,
        name="T1",
    )
    for f, t, km in ((2, 3, 0.1), (3, 4, 0.08), (2, 4, 0.15), (4, 5, 0.05)):
        pp.create_line_from_parameters(
            net,
            b[f],
            b[t],
            km,
            r_ohm_per_km=0.21,
            x_ohm_per_km=0.08,
            c_nf_per_km=260.0,
            max_i_ka=0.3,
            name=f"l{f}{t}",
        )
    pp.create_load(net, b[1], p_mw=0.15, q_mvar=0.05, name="mv load")
    pp.create_load(net, b[5], p_mw=0.12, q_mvar=0.04, scaling=0.9, name="lv load")
    pp.create_shunt(net, b[5], q_mvar=-0.02, p_mw=0.0, name="cap")
    pp.create_sgen(net, b[3], p_mw=0.08, q_mvar=0.01, sn_mva=0.1, name="pv")
    pp.create_storage(net, b[3], p_mw=-0.02, q_mvar=0.0, max_e_mwh=0.1, sn_mva=0.05, name="bat")
    pp.create_gen(net, b[4], p_mw=0.05, vm_pu=1.0, name="diesel")
    return net


def user_flow(net):
    """pandapower's own power flow of `net` as a user runs it (``runpp`` with its defaults,
    solved to 1e-10 MVA); a copy is solved and returned. The reference every imported config's
    operating point is held to."""
    import pandapower as pp

    net = copy.deepcopy(net)
    pp.runpp(net, tolerance_mva=1e-10, max_iteration=50, numba=False)
    return net


def compare_voltages(result, ref_net):
    """Largest |V| error (pu) and spread of the angle error (deg) of the imported config's
    operating point against the solved pandapower net `ref_net`, bus by bus (each of the
    net's buses; the sources' internal nodes behind a coupling reactance are not in it)."""
    from droopdesign.config import build_config
    from droopdesign.io import toml
    from droopdesign.io.netimport import render
    from droopdesign.model import operating_point, system_from_config

    config = build_config(toml.loads(render(result, "test")), "imported")
    system = system_from_config(config)
    op = operating_point(system)
    v = op.bus_voltages
    v_sys = config.system.voltage_v
    dv, da = [], []
    for k, name in enumerate(system.network.bus_names):
        if name not in result.bus_index:  # a source's internal node behind its coupling
            continue
        idx = result.bus_index[name]
        dv.append(abs(v[k]) / v_sys - float(ref_net.res_bus.vm_pu[idx]))
        ang = math.degrees(np.angle(v[k])) + result.angle_offset_deg[name]
        da.append(math.remainder(ang - float(ref_net.res_bus.va_degree[idx]), 360.0))
    return max(abs(x) for x in dv), max(da) - min(da), op


def write_matpower_m(mpc, path) -> None:
    """Write the MATPOWER case `mpc` (``to_mpc(net)["mpc"]``) as a ``.m`` file: version 2,
    the standard columns of bus (13), gen (21) and branch (13)."""
    text = f"function mpc = {path.stem}\nmpc.version = '2';\nmpc.baseMVA = {float(mpc['baseMVA'])!r};\n"
    for key, cols in (("bus", 13), ("gen", 21), ("branch", 13)):
        rows = np.atleast_2d(np.asarray(mpc[key], dtype=float))[:, :cols]
        body = "\n".join("\t".join(repr(float(x)) for x in row) + ";" for row in rows)
        text += f"mpc.{key} = [\n{body}\n];\n"
    path.write_text(text, encoding="utf-8")
