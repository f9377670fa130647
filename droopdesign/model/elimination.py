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
import scipy.sparse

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

    The three matrices are read-only CSR (held sparse: at 3000 inverters of
    `tests/scalegen.py`'s feeders they have 6000 × 9000 and 9000 × 3000 dense positions, a
    few entries a row); `DENSE.mat` makes ndarrays of them for the dense build.

    Attributes
    ----------
    algebraic_bus : ndarray of int, shape (q,)
        Buses without a source and without capacitance, in bus order.
    cluster : CSR, shape (n_bus, c)
        Indicator (0/1) of each cluster (module docstring) over the buses.
    constraint : CSR, shape (c, n_rl)
        C with C·i_RL = 0: the R-L currents entering each cluster (+1 in, −1 out; −1/ratio
        at the a end of a branch with an ideal transformer there).
    independent : ndarray of int, shape (n_x,)
        Indices (into the network's R-L branches) of the currents that stay states.
    basis : CSR, shape (n_rl, n_x)
        T with i_RL = T·ξ.
    """

    algebraic_bus: np.ndarray
    cluster: Any
    constraint: Any
    independent: np.ndarray
    basis: Any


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
    exit_roots = {root(x) for x in exits}
    return [(members, r in exit_roots) for r, members in comps.items()]


def _sealed(mat: Any) -> Any:
    """A read-only CSR copy of `mat` without explicit zeros."""
    out = scipy.sparse.csr_matrix(mat, dtype=float, copy=True)
    out.eliminate_zeros()
    for arr in (out.data, out.indices, out.indptr):
        arr.flags.writeable = False
    return out


def independent_currents(constraint: Any) -> tuple[np.ndarray, Any]:
    """(independent, T): a maximal set of R-L currents free under C·i = 0 and the basis T
    (n_rl × n_x, CSR) with i = T·ξ, ξ = i[independent].

    Gauss–Jordan elimination of C (dense or sparse, c × n_rl) with, in each row, the last
    remaining column as pivot; rows held as {column: value} (the same arithmetic as on the
    dense rows, entry by entry, without their zeros).
    """
    c = scipy.sparse.csr_matrix(constraint, dtype=float)
    n_rl = c.shape[1]
    rows = [
        dict(zip(c.indices[c.indptr[r] : c.indptr[r + 1]].tolist(),
                 c.data[c.indptr[r] : c.indptr[r + 1]].tolist(), strict=True))
        for r in range(c.shape[0])
    ]  # fmt: skip
    holders: dict[int, set[int]] = {}  # column → rows with an entry there
    for r, row in enumerate(rows):
        for j in row:
            holders.setdefault(j, set()).add(r)
    pivots: list[int] = []
    taken: set[int] = set()
    for r, row in enumerate(rows):
        nz = sorted(j for j, x in row.items() if abs(x) > 1e-12 and j not in taken)
        if not nz:
            raise ConfigError("lines", "the dynamic network has a bus with no branch to the rest")
        p = nz[-1]
        piv = row[p]
        for j in row:
            row[j] /= piv
        for s in sorted(holders.get(p, set()) - {r}):
            f = rows[s].get(p, 0.0)
            if f == 0:
                continue
            for j, x in row.items():
                rows[s][j] = rows[s].get(j, 0.0) - f * x
                holders.setdefault(j, set()).add(s)
        pivots.append(p)
        taken.add(p)
    free = np.array([j for j in range(n_rl) if j not in taken], dtype=int)
    col_of = {int(j): k for k, j in enumerate(free)}
    ti = list(free.tolist())
    tj = list(range(free.size))
    tv = [1.0] * free.size
    for r, p in enumerate(pivots):
        for j, x in rows[r].items():
            if j in col_of and x != 0:
                ti.append(p)
                tj.append(col_of[j])
                tv.append(-x)
    t = scipy.sparse.csr_matrix((tv, (ti, tj)), shape=(n_rl, free.size))
    return free, _sealed(t)


def eliminate(n_bus: int, algebraic_bus: np.ndarray, branches: Sequence[_Branch]) -> Elimination:
    """The `Elimination` of the algebraic buses `algebraic_bus` of a network of `branches`.

    Raises
    ------
    ConfigError
        For a bus connected to nothing.
    """
    rl = [br for br in branches if br.l_h > 0]
    comps = [m for m, out in _resistive_components(n_bus, algebraic_bus, branches) if not out]
    of = np.full(n_bus, -1)
    for k, members in enumerate(comps):
        of[members] = k
    cluster = scipy.sparse.csr_matrix(
        (np.ones(int(np.sum(of >= 0))), (np.flatnonzero(of >= 0), of[of >= 0])),
        shape=(n_bus, len(comps)),
    )
    ci, cj, cv = [], [], []
    for j, br in enumerate(rl):
        # +1 into b; i/ratio leaves a (an ideal transformer at the a end)
        for bus, sign in ((br.b, 1.0), (br.a, -1.0 / getattr(br, "ratio", 1.0))):
            if bus != GROUND and of[bus] >= 0:
                ci.append(int(of[bus]))
                cj.append(j)
                cv.append(sign)
    constraint = scipy.sparse.coo_matrix((cv, (ci, cj)), shape=(len(comps), len(rl))).tocsr()
    constraint.sum_duplicates()
    independent, basis = independent_currents(constraint)
    return Elimination(
        algebraic_bus=frozen(np.asarray(algebraic_bus, dtype=int)),
        cluster=_sealed(cluster),
        constraint=_sealed(constraint),
        independent=frozen(independent),
        basis=basis,
    )


def solve_sizes(elim: Elimination | None) -> tuple[int, ...]:
    """The sizes of the sparse systems `algebraic_voltages` and `cluster_offsets` solve for a
    network, in that order (none for a solve they skip): the unknowns a descriptor build
    keeps (`droopdesign.model.array_ops.DescriptorOps`)."""
    if elim is None:
        return ()
    alg, c = int(np.asarray(elim.algebraic_bus).size), int(elim.cluster.shape[1])
    return ((alg + c,) if alg else ()) + ((c,) if elim.constraint.shape[0] else ())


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
