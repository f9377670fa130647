"""The 100-inverter feeder of issue 15's done-when, built as a pandapower net (what an engineer
keeps): an islanded 20 kV, 50 Hz rural overhead-line feeder with 100 grid-forming sites.

    python3 benchmarks/feeder100_net.py OUT.json [--n 100] [--seed 0]

writes the net with ``pandapower.to_json`` (the study's input, `benchmarks/feeder100.py`).

The network (the choice, stated): one MV busbar (the former substation, islanded) feeding
three radial trunks; bus k (1 … n + n // 3) hangs on one of the four latest buses of trunk
k mod 3 (a trunk with laterals), by an overhead line of pandapower's standard types
(243-AL1/39-ST1A 20.0 on the trunks' first sections, 149-AL1/24-ST1A 20.0 after: r and x per
km from pandapower's library) of 0.3–1.5 km. The lines' charging (10.5–11 nF/km: 0.1 Mvar on
the whole feeder, 1 % of its load) is neglected (c = 0): with it, every MV bus is a node of the
dynamic levels whose LC modes (|λ| ≈ 1e5 1/s, ζ ≈ 4e-4 on the cable variant of this feeder)
the few-modes search does not get past (results/benchmarks/study100.md). Every bus but the busbar has a constant-impedance load of 30–120 kW at
power factor 0.95. The sites: a 1.5 MVA battery at the busbar (a ``gen`` at 1.0 pu, the power
flow's slack) and n − 1 PV-and-battery sites (``sgen``) at buses 1 … n − 1, rated 100, 160 or
250 kVA, each dispatched the same share of its rating at power factor 0.96 so that the sites
together carry the load. Each site's step-up transformer is not in the net: the import gives
every inverter its reactance as the coupling reactance (``--coupling-x-pu 0.06``, the vk of
pandapower's 20/0.4 kV standard types). With the transformers and their 0.4 kV buses in the
net (233 buses, 232 branches) the validation runs at 100 inverters took 10–16 s (phasor) and
over 114 s (EMT, stopped by its wall-time limit) against a few seconds at 133 buses.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

#: Trunks leaving the busbar.
TRUNKS = 3
#: Line types: the trunks' first sections, then the rest (charging neglected).
TRUNK_LINE = "243-AL1/39-ST1A 20.0"
LATERAL_LINE = "149-AL1/24-ST1A 20.0"
#: Sections per trunk that use the heavier line.
HEAVY_SECTIONS = 4
#: Site ratings (MVA) and the busbar battery's.
SITE_RATINGS_MVA = (0.10, 0.16, 0.25)
HEAD_RATING_MVA = 1.5
#: Power factors of the loads and of the sites' dispatch.
LOAD_PF, SITE_PF = 0.95, 0.96


def feeder_net(n_inv: int = 100, seed: int = 0) -> Any:
    """The islanded feeder of `n_inv` sites as a pandapower net (see the module docstring)."""
    import pandapower as pp

    rng = np.random.default_rng(seed)
    nb = n_inv + n_inv // 3
    net = pp.create_empty_network(name=f"feeder{n_inv}", f_hz=50.0)
    buses = [pp.create_bus(net, 20.0, name="busbar" if k == 0 else f"n{k}") for k in range(nb)]
    trunks: list[list[int]] = [[0] for _ in range(TRUNKS)]
    for k in range(1, nb):
        trunk = trunks[k % TRUNKS]
        parent = trunk[-1 - int(rng.integers(0, min(4, len(trunk))))]
        line_type = TRUNK_LINE if len(trunk) <= HEAVY_SECTIONS else LATERAL_LINE
        km = float(np.round(rng.uniform(0.3, 1.5), 3))
        data = pp.load_std_type(net, line_type, "line")
        pp.create_line_from_parameters(
            net,
            buses[parent],
            buses[k],
            km,
            r_ohm_per_km=data["r_ohm_per_km"],
            x_ohm_per_km=data["x_ohm_per_km"],
            c_nf_per_km=0.0,
            max_i_ka=data["max_i_ka"],
            name=f"l{k}",
        )
        trunk.append(k)
    tan_load = math.tan(math.acos(LOAD_PF))
    load = 0.0
    for k in range(1, nb):
        p = float(np.round(rng.uniform(0.03, 0.12), 4))
        pp.create_load(net, buses[k], p_mw=p, q_mvar=p * tan_load, name=f"load n{k}")
        load += p
    ratings = [float(rng.choice(SITE_RATINGS_MVA)) for _ in range(1, n_inv)]
    share = load / (HEAD_RATING_MVA + sum(ratings))
    tan_site = math.tan(math.acos(SITE_PF))

    pp.create_gen(
        net,
        buses[0],
        p_mw=share * HEAD_RATING_MVA,
        vm_pu=1.0,
        sn_mva=HEAD_RATING_MVA,
        slack=True,
        name="BESS",
    )
    for k, sn in enumerate(ratings, start=1):
        p = share * sn
        pp.create_sgen(net, buses[k], p_mw=p, q_mvar=p * tan_site, sn_mva=sn, name=f"PV{k}")
    return net


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="the pandapower JSON file to write")
    ap.add_argument("--n", type=int, default=100, help="grid-forming sites (default 100)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    import pandapower as pp

    pp.to_json(feeder_net(args.n, args.seed), args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
