"""Shipped benchmark nets, built with pandapower (the ``builtin`` import format).

``cigre_lv``: pandapower's CIGRE LV benchmark network (``create_cigre_network_lv``: the
residential, industrial and commercial feeders of CIGRE TF C6.04.02, each behind its 20/0.4 kV
transformer, tied at the 20 kV bus) islanded: the external grid at the 20 kV bus is removed and
grid-forming inverters stand where the feeders were supplied (each transformer's LV bus, rated
as that transformer) and at the five residential customer buses (R11, R15–R18, 30 kVA each,
the rooftop PV-and-battery sites of the residential feeder). pandapower's version of the
network carries no generation, so these sites are this tool's choice (docs/import.md says
why). The dispatch shares the load by rating: the feeder heads are PV buses at 1.0 pu (R1 the power
flow's slack), the customer sites run at unity power factor.
"""

from __future__ import annotations

from typing import Any

#: Grid-forming sites of ``cigre_lv``: bus name -> rating (MVA); None: the feeder's transformer.
CIGRE_LV_SITES = {
    "Bus R1": None,
    "Bus I1": None,
    "Bus C1": None,
    "Bus R11": 0.03,
    "Bus R15": 0.03,
    "Bus R16": 0.03,
    "Bus R17": 0.03,
    "Bus R18": 0.03,
}

#: The builtin nets by name.
BUILTINS = ("cigre_lv",)


def cigre_lv_microgrid() -> Any:
    """The islanded CIGRE LV microgrid (see the module docstring) as a pandapower net."""
    import pandapower as pp
    import pandapower.networks as pn

    net = pn.create_cigre_network_lv()
    net.name = "CIGRE LV microgrid (islanded)"
    net.ext_grid.drop(net.ext_grid.index, inplace=True)
    idx = {str(n): int(i) for i, n in net.bus.name.items()}
    ratings = {}
    for bus, sn in CIGRE_LV_SITES.items():
        b = idx[bus]
        if sn is None:
            sn = float(net.trafo.sn_mva[net.trafo.lv_bus == b].iloc[0])
        ratings[bus] = sn
    total_load = float((net.load.p_mw * net.load.scaling).sum())
    share = total_load / sum(ratings.values())
    for bus, sn in ratings.items():
        site = bus.removeprefix("Bus ")
        name = f"GFM {site}" if CIGRE_LV_SITES[bus] is None else f"PV {site}"
        if CIGRE_LV_SITES[bus] is None:  # feeder heads: PV buses at 1.0 pu, R1 the slack
            pp.create_gen(
                net,
                idx[bus],
                p_mw=share * sn,
                vm_pu=1.0,
                sn_mva=sn,
                slack=bus == "Bus R1",
                name=name,
            )
        else:  # customer sites: unity power factor
            pp.create_sgen(net, idx[bus], p_mw=share * sn, q_mvar=0.0, sn_mva=sn, name=name)
    return net


def load_builtin(source: str) -> Any:
    """The builtin net named `source` (one of `BUILTINS`)."""
    from droopdesign.errors import ConfigError

    if source != "cigre_lv":
        raise ConfigError("", f"no builtin net {source!r}; known: {', '.join(BUILTINS)}")
    return cigre_lv_microgrid()
