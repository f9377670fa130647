"""Exact elimination of the algebraic buses of the dynamic levels (no fictitious capacitance).

A bus without a source and without shunt capacitance (no inverter, no pi-section B/2, no
``[model] node_capacitance_f``) has no state of its own: its voltage is an algebraic function
of the network's states and sources, as in the EMT backend (`droopdesign.simulate.emt`).
Kirchhoff's current law at such buses is written here once for the dynamic levels:

- A *cluster* is a set of algebraic buses connected by resistive (L = 0) branches that has no
  resistive branch to any other bus (nor to ground). On a cluster, KCL constrains the R-L
  branch currents: the currents entering it sum to zero (C·i_RL = 0, one row per cluster;
  an R-L load to ground at a load-only bus with R-L lines is the common case). One current per
  cluster is then dependent; `independent_currents` chooses which (the cluster's last R-L
  branch in branch order: its load's, since loads follow the lines) and gives the basis T with
  i_RL = T·ξ, ξ the remaining currents (states, named after their branches).
- The other algebraic buses have a resistive path to a known voltage: their KCL is solved for
  their voltages (a conductance Laplacian; the cluster buses take part with their common
  voltage offset left free).
- The cluster voltage offsets y follow from the branch equations: with
  ε·L·di_RL/dt = D·z + D_y·y (D: voltages across and resistive drops; D_y: how the clusters'
  offsets enter), C·di_RL/dt = 0 gives y = −(C·L⁻¹·D_y)⁻¹·C·L⁻¹·D·z. The j·ω·L·i terms drop
  out of y exactly (C·T = 0), so the bus voltages do not depend on the frame frequency.

The reduced model is the exact one of the circuit (the limit C → 0 of a small node
capacitance, without its fast node modes): `tests/test_dynamic.py` compares the two.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.errors import ConfigError
from droopdesign.model.array_ops import DENSE, GROUND, ArrayOps


class _Branch(Protocol):
    name: str
    a: int
    b: int
    r_ohm: float
    l_h: float


@dataclass(frozen=True)
class Elimination:
    """The algebraic buses of a dynamic network and the independent R-L branch currents.

    Attributes
    ----------
    algebraic_bus : ndarray of int, shape (q,)
        Buses without a source and without capacitance, in bus order.
    cluster : ndarray, shape (n_bus, c)
        Indicator (0/1) of each cluster (module docstring) over the buses.
    constraint : ndarray, shape (c, n_rl)
        C with C·i_RL = 0: the R-L currents entering each cluster (+1 in, −1 out; −1/ratio
        at the a end of a branch with an ideal transformer there).
    independent : ndarray of int, shape (n_x,)
        Indices (into the network's R-L branches) of the currents that stay states.
    basis : ndarray, shape (n_rl, n_x)
        T with i_RL = T·ξ.
    """

    algebraic_bus: np.ndarray
    cluster: np.ndarray
    constraint: np.ndarray
    independent: np.ndarray
    basis: np.ndarray


def _resistive_components(
    n_bus: int, algebraic: np.ndarray, branches: Sequence[_Branch]
) -> list[tuple[list[int], bool]]:
    """Connected components of the algebraic buses over resistive branches, and whether each
    has a resistive branch to a non-algebraic bus or ground."""
    is_alg = np.zeros(n_bus, bool)
    is_alg[algebraic] = True
    parent = {int(b): int(b) for b in algebraic}

    def root(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    exits: set[int] = set()
    for br in branches:
        if br.l_h > 0:
            continue
        ends = [x for x in (br.a, br.b) if x != GROUND and is_alg[x]]
        if len(ends) == 2:
            parent[root(ends[0])] = root(ends[1])
        elif len(ends) == 1:
            exits.add(ends[0])
    comps: dict[int, list[int]] = {}
    for b in algebraic:
        comps.setdefault(root(int(b)), []).append(int(b))
    has_exit = {r: any(root(x) == r for x in exits) for r in comps}
    return [(members, has_exit[r]) for r, members in comps.items()]


def independent_currents(constraint: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(independent, T): a maximal set of R-L currents free under C·i = 0 and the basis T
    (n_rl × n_x) with i = T·ξ, ξ = i[independent].

    Gauss–Jordan elimination of C with, in each row, the last remaining column as pivot.
    """
    c = np.array(constraint, float)
    n_rl = c.shape[1]
    pivots: list[int] = []
    for r in range(c.shape[0]):
        nz = np.flatnonzero(np.abs(c[r]) > 1e-12)
        nz = nz[~np.isin(nz, pivots)]
        if nz.size == 0:
            raise ConfigError("lines", "the dynamic network has a bus with no branch to the rest")
        p = int(nz[-1])
        c[r] /= c[r, p]
        for s in range(c.shape[0]):
            if s != r and c[s, p] != 0:
                c[s] -= c[s, p] * c[r]
        pivots.append(p)
    free = np.array([j for j in range(n_rl) if j not in pivots], dtype=int)
    t = np.zeros((n_rl, free.size))
    t[free, np.arange(free.size)] = 1.0
    for r, p in enumerate(pivots):
        t[p] = -c[r, free]
    return free, t


def eliminate(n_bus: int, algebraic_bus: np.ndarray, branches: Sequence[_Branch]) -> Elimination:
    """The `Elimination` of the algebraic buses `algebraic_bus` of a network of `branches`.

    Raises
    ------
    ConfigError
        For a bus connected to nothing.
    """
    rl = [br for br in branches if br.l_h > 0]
    comps = [m for m, out in _resistive_components(n_bus, algebraic_bus, branches) if not out]
    cluster = np.zeros((n_bus, len(comps)))
    for k, members in enumerate(comps):
        cluster[members, k] = 1.0
    constraint = np.zeros((len(comps), len(rl)))
    for j, br in enumerate(rl):
        if br.b != GROUND:
            constraint[:, j] += cluster[br.b]
        constraint[:, j] -= cluster[br.a] / getattr(br, "ratio", 1.0)  # i/ratio leaves a
    independent, basis = independent_currents(constraint)
    return Elimination(
        algebraic_bus=frozen(np.asarray(algebraic_bus, dtype=int)),
        cluster=frozen(cluster),
        constraint=frozen(constraint),
        independent=frozen(independent),
        basis=frozen(basis),
    )


def algebraic_voltages(
    elim: Elimination,
    branches: Sequence[_Branch],
    known: Any,
    leaving_rl: Any,
    ops: ArrayOps = DENSE,
) -> Any:
    """Bus voltages (n_bus × size) over z, up to the clusters' offsets: the known rows
    (sources, capacitor nodes) plus the algebraic buses' KCL solved for their voltages.

    Parameters
    ----------
    known : ndarray or CSR, shape (n_bus, size)
        Voltage rows (V per unit of z) of the buses with a source or a capacitance (zero rows
        elsewhere).
    leaving_rl : ndarray or CSR, shape (n_bus, size)
        Net R-L current leaving every bus (A per unit of z).
    ops : ArrayOps
        The arrays' kind (`droopdesign.model.array_ops`: dense, or sparse above ``[model]
        dense_max_states``).
    """
    alg = np.asarray(elim.algebraic_bus)
    if alg.size == 0:
        return known
    n_bus = known.shape[0]
    res = tuple(br for br in branches if br.l_h <= 0)
    g = np.array([1.0 / br.r_ohm for br in res], dtype=float)
    # the conductance Laplacian Inc·G·Incᵀ of the resistive branches (S)
    lap = ops.laplacian(res, g, n_bus)
    w = ops.mat(elim.cluster)[alg]
    c = w.shape[1]
    border = ops.block([[lap[alg][:, alg], w], [w.T, None]])
    rhs = ops.vstack([-(lap[alg] @ known + leaving_rl[alg]), ops.zeros((c, known.shape[1]))])
    return ops.set_rows(known, alg, ops.solve(border, rhs)[: alg.size])


def cluster_offsets(
    elim: Elimination, inv_l: np.ndarray, drive: Any, offset_drive: Any, ops: ArrayOps = DENSE
) -> Any:
    """The clusters' voltage offsets y (c × size, V per unit of z) over z (module docstring).

    Parameters
    ----------
    inv_l : ndarray, shape (n_rl,)
        1/L of the R-L branches (1/H).
    drive : ndarray or CSR, shape (n_rl, size)
        D: the R-L branches' voltage across minus R·i (V per unit of z), without the offsets.
    offset_drive : ndarray or CSR, shape (n_rl, c)
        D_y: the offsets' part of the voltage across (V per V of offset).
    ops : ArrayOps
        The arrays' kind (as `algebraic_voltages`).
    """
    con = ops.mat(elim.constraint)
    if con.shape[0] == 0:
        return ops.zeros((0, drive.shape[1]), complex)
    cl = ops.scale_cols(con, inv_l)
    return -ops.solve(cl @ offset_drive, cl @ drive)
