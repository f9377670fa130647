"""Two solvers' runs of one scenario compared within the solvers' own error estimates.

A run at tolerances (rtol, atol) is compared with the same solver's run at 10 × both: with a
global error growing as tol^p (p > 0.3, so 10^p − 1 ≥ 1), the error of the tested run is at
most the gap between the two, e(tol) ≤ |x(tol) − x(10·tol)|, an a-posteriori estimate made by
the solver itself, on whatever machine runs it. Two solvers' runs then differ by at most the
sum of their estimates; and the estimate must be far below what the run shows, or the
comparison would prove nothing.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from droopdesign.config import SimulationSpec
from droopdesign.simulate.result import SimulationResult


def loosened(sc: SimulationSpec) -> SimulationSpec:
    """`sc` at 10 × its rtol and atol."""
    return dataclasses.replace(sc, rtol=10 * sc.rtol, atol=10 * sc.atol)


def assert_solvers_agree(
    run: Callable[[str, SimulationSpec], SimulationResult],
    sc: SimulationSpec,
    solvers: tuple[str, str] = ("cvodes", "scipy"),
    swing: float = 100.0,
    moving: Callable[[str], bool] = lambda name: True,
) -> tuple[SimulationResult, SimulationResult]:
    """Run `sc` by both `solvers` (``run(solver, scenario)``) at its tolerances and at 10 ×
    them; assert that the tested runs differ by at most the sum of their error estimates and
    that every output `moving` selects (default: all) moves, peak to peak, at least `swing`
    times that sum. Returns the two tested runs."""
    runs = {
        (s, k): run(s, spec) for s in solvers for k, spec in (("at", sc), ("x10", loosened(sc)))
    }
    for key, r in runs.items():
        assert r.status == "ok", (key, r.message)
    a, b = runs[solvers[0], "at"], runs[solvers[1], "at"]
    for name in a.outputs:
        err = sum(
            float(np.max(np.abs(runs[s, "at"].outputs[name] - runs[s, "x10"].outputs[name])))
            for s in solvers
        )
        gap = float(np.max(np.abs(a.outputs[name] - b.outputs[name])))
        assert gap <= err, (name, gap, err)
        if moving(name):
            assert np.ptp(b.outputs[name]) > swing * err, (name, np.ptp(b.outputs[name]), err)
    return a, b
