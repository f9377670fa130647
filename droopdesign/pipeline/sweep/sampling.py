"""The points of a sweep, by index range: grid enumeration, random and Latin-hypercube samples.

Grid points enumerate the Cartesian product of `SweepPlan.grids` (the last axis varying
fastest). Random samples are drawn in fixed blocks of `RANDOM_BLOCK` points, one generator per
block seeded by ``(seed, block)``, so any range of points is drawn without the others; a Latin
hypercube's strata are drawn jointly, once per `PointSampler` (the run that owns it), and
sliced. Either way the points depend only on the sweep definition, not on the chunk size.
"""

from __future__ import annotations

import numpy as np

from droopdesign.pipeline.sweep.plan import SweepPlan

#: Random samples are drawn in blocks of this many points (one generator per block).
RANDOM_BLOCK = 4096


def lhs_unit(seed: int, d: int, total: int) -> np.ndarray:
    """A Latin hypercube of `total` points in [0, 1)^d: one point in each of `total` strata
    per dimension. Shape (total, d)."""
    rng = np.random.default_rng([seed, 0x1A5])
    u = np.empty((total, d))
    for j in range(d):
        u[:, j] = (rng.permutation(total) + rng.random(total)) / total
    return u


def random_unit(seed: int, d: int, start: int, stop: int) -> np.ndarray:
    """Points [start, stop) of the uniform samples in [0, 1)^d of `seed` (drawn in blocks of
    `RANDOM_BLOCK`). Shape (stop − start, d)."""
    first, last = start // RANDOM_BLOCK, (stop - 1) // RANDOM_BLOCK
    blocks = [
        np.random.default_rng([seed, b]).random((RANDOM_BLOCK, d)) for b in range(first, last + 1)
    ]
    u = np.concatenate(blocks)
    off = start - first * RANDOM_BLOCK
    return u[off : off + (stop - start)]


class PointSampler:
    """The axis values of one plan's points, by index range.

    Holds the plan's Latin hypercube (``method = "lhs"``) once drawn, so that a run asking for
    its chunks one by one draws it once, not once per chunk. Create one per run (or per use):
    it is the only owner of that array.

    Parameters
    ----------
    plan : SweepPlan
    """

    def __init__(self, plan: SweepPlan) -> None:
        self.plan = plan
        self._lhs: np.ndarray | None = None

    def _unit(self, start: int, stop: int) -> np.ndarray:
        spec, d = self.plan.spec, len(self.plan.axes)
        if spec.method != "lhs":
            return random_unit(spec.seed, d, start, stop)
        if self._lhs is None:
            self._lhs = lhs_unit(spec.seed, d, self.plan.total)
        return self._lhs[start:stop]

    def values(self, start: int, stop: int) -> np.ndarray:
        """Axis values of points [start, stop), shape (stop − start, len(plan.axes)).

        Columns in `plan.axes` (enumeration) order; units of each axis's param.

        Raises
        ------
        ValueError
            The range is empty or outside the sweep.
        """
        plan = self.plan
        if not 0 <= start < stop <= plan.total:
            raise ValueError(f"point range [{start}, {stop}) outside [0, {plan.total})")
        if plan.spec.method == "grid":
            idx = np.unravel_index(np.arange(start, stop), tuple(g.size for g in plan.grids))
            return np.column_stack([g[i] for g, i in zip(plan.grids, idx, strict=True)])
        u = self._unit(start, stop)
        out = np.empty_like(u)
        for j, a in enumerate(plan.axes):
            if a.spacing == "log":
                out[:, j] = np.exp(np.log(a.low) + u[:, j] * np.log(a.high / a.low))
            else:
                out[:, j] = a.low + u[:, j] * (a.high - a.low)
        return out


def point_values(plan: SweepPlan, start: int, stop: int) -> np.ndarray:
    """Axis values of points [start, stop), shape (stop − start, len(plan.axes)), columns in
    `plan.axes` order, units of each axis's param (one `PointSampler` call: a run asking for
    many ranges of one Latin hypercube keeps its sampler instead).

    Raises
    ------
    ValueError
        The range is empty or outside the sweep.
    """
    return PointSampler(plan).values(start, stop)
