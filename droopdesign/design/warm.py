"""A warm start from the nearest smaller problem: the same design with shared gains.

A design with per-inverter gains has d = n·(gains per inverter) variables; the same design
with one value of each gain for every inverter has at most three. Its optimum, solved first
(in milliseconds), is a feasible point of the larger problem (every inverter at the shared
value) and a start for it near a good region: the per-inverter search then only has to find
how far each inverter should move from the shared design.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from droopdesign.design.problem import DesignProblem, Variables


def shared_problem(problem: DesignProblem) -> DesignProblem | None:
    """The problem with each per-inverter gain shared by all inverters, or None.

    The shared variable's band is the intersection of the inverters' bands (None where it is
    empty, or where no gain is per inverter); the ratios of the specifications (per-inverter
    ratings) stay as they are.
    """
    spec = problem.spec
    if spec.impedance:  # rebuilt rows past kp, kv, wf: no smaller problem of the gains alone
        return None
    gains = []
    for gs in spec.gains:
        if gs.fixed or not gs.per_inverter:
            gains.append(gs)
            continue
        lo, hi = max(gs.lo), min(gs.hi)
        if not lo < hi:
            return None
        gains.append(replace(gs, lo=(lo,), hi=(hi,)))
    if all(a is b for a, b in zip(gains, spec.gains, strict=True)):
        return None
    shared = replace(spec, gains=tuple(gains))
    variables = Variables.from_spec(shared, problem.system.network.inverter_names)
    g = problem.variables.gains(np.asarray(problem.z_nominal)[None])[:, 0]
    return replace(problem, spec=shared, variables=variables, z_nominal=variables.z_of(*g))


def warm_start(
    problem: DesignProblem, solve: Callable[[DesignProblem], np.ndarray]
) -> np.ndarray | None:
    """The optimum of `shared_problem` (found by `solve`) as a point z (d,) of `problem`, or
    None where there is no smaller problem."""
    small = shared_problem(problem)
    if small is None:
        return None
    z_small = solve(small)
    kp, kv, wf = small.variables.gains(np.asarray(z_small)[None])[:, 0]
    return problem.variables.z_of(kp, kv, wf)
