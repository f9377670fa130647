"""The ``dynamic_network`` level built sparse, for networks above ``[model] dense_max_states``.

The same model as `droopdesign.model.dynamic` (its equations, its elimination of the buses
without a source or capacitance, its droop rows from `components.droop.droop_linear_parts`),
with every network operator a `scipy.sparse` matrix: the incidence products, the algebraic
buses' Kirchhoff solve and the clusters' offsets by sparse LU, the realification and the
state placement by sparse products, and A's four gain parts (a0, w, p, v) as CSR matrices.
The dense build holds four m × m arrays (470 MB each at 1000 inverters, 7664 states) and
dense incidence products; this one holds O(nnz). The two agree to rounding
(`tests/test_sparse_level.py`: parts within 1e-12 of the largest entry); networks at or below
the threshold keep the dense build, bit for bit.

Only the analysis builds it (`droopdesign.model.levels.build_level` with ``sparse=True``): its
`DynamicModel.state_matrix` is then a CSR matrix, which the few-modes search
(`droopdesign.analysis.fewmodes`) factors as it is.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from droopdesign.config import Config
from droopdesign.model.components.droop import droop_linear_parts
from droopdesign.model.dynamic import (
    Branch,
    DynamicModel,
    DynamicNetwork,
    LinearNetwork,
    assemble_dynamic_model,
    combine_sparse_parts,
    dense_parts,
    dynamic_network,
    dynamic_operating_point,
    dynamic_state_count,
    linear_network,
)
from droopdesign.model.operating_point import OperatingPoint
from droopdesign.model.system import DroopSystem
from droopdesign.network.ybus import sparse_incidence

Sparse = scipy.sparse.csr_matrix

__all__ = [
    "build_dynamic_model_sparse",
    "combine_sparse_parts",
    "linear_network_sparse",
    "quasi_static_parts_sparse",
    "sparse_parts",
]


def _incidence(net: DynamicNetwork, branches: tuple[Branch, ...]) -> Sparse:
    """Bus × branch incidence of `branches` (+1 at a, −1 at b)."""
    a = np.array([br.a for br in branches], dtype=int)
    b = np.array([br.b for br in branches], dtype=int)
    return sparse_incidence(len(net.bus_names), a, b)


def _solve(lhs: Sparse, rhs: Sparse) -> Sparse:
    """lhs⁻¹·rhs by one sparse LU, the right-hand side columns solved together."""
    lu = scipy.sparse.linalg.splu(scipy.sparse.csc_matrix(lhs, dtype=complex))
    out = Sparse(lu.solve(np.asarray(rhs.toarray(), complex)))
    out.eliminate_zeros()
    return out


def _algebraic_voltages(net: DynamicNetwork, known: Sparse, leaving_rl: Sparse) -> Sparse:
    """`elimination.algebraic_voltages` in sparse arithmetic: the algebraic buses' KCL (a
    conductance Laplacian, bordered by the clusters' free offsets) solved for their voltages."""
    elim = net.elimination
    alg = np.asarray(elim.algebraic_bus)
    if alg.size == 0:
        return known
    res = tuple(br for br in net.branches if br.l_h <= 0)
    n_bus = known.shape[0]
    if res:
        inc = _incidence(net, res)
        g = scipy.sparse.diags(np.array([1.0 / br.r_ohm for br in res]))
        lap = Sparse(inc @ g @ inc.T)
    else:
        lap = Sparse((n_bus, n_bus))
    w = Sparse(np.asarray(elim.cluster)[alg])
    c = w.shape[1]
    border = scipy.sparse.bmat([[lap[alg][:, alg], w], [w.T, Sparse((c, c))]])
    rhs = scipy.sparse.vstack([-(lap[alg] @ known + leaving_rl[alg]), Sparse((c, known.shape[1]))])
    sol = _solve(Sparse(border), Sparse(rhs))[: alg.size]
    keep = np.ones(n_bus, bool)
    keep[alg] = False
    place = Sparse((np.ones(alg.size), (alg, np.arange(alg.size))), shape=(n_bus, alg.size))
    return Sparse(scipy.sparse.diags(keep.astype(float)) @ known + place @ sol)


def _cluster_offsets(net: DynamicNetwork, inv_l: np.ndarray, drive: Sparse, offset: Sparse):
    """`elimination.cluster_offsets` in sparse arithmetic: y = −(C·L⁻¹·D_y)⁻¹·C·L⁻¹·D·z."""
    cl = Sparse(np.asarray(net.elimination.constraint)) @ scipy.sparse.diags(inv_l)
    return -_solve(Sparse(cl @ offset), Sparse(cl @ drive))


def linear_network_sparse(net: DynamicNetwork, omega: float) -> LinearNetwork:
    """`droopdesign.model.dynamic.linear_network` with sparse operators (same equations; its
    ``f``, ``h``, ``m``, ``bus`` and ``branch`` are complex CSR matrices)."""
    n, k = net.inverter_bus.size, net.node_bus.size
    rl = net.rl
    n_rl = len(rl)
    t = Sparse(net.current_basis)
    n_x = t.shape[1]
    size = n + n_x + k
    i_rl = Sparse(scipy.sparse.hstack([Sparse((n_rl, n)), t, Sparse((n_rl, k))]), dtype=complex)
    nb = len(net.bus_names)
    rows = np.concatenate([net.inverter_bus, net.node_bus]).astype(int)
    cols = np.concatenate([np.arange(n), n + n_x + np.arange(k)])
    known = Sparse((np.ones(rows.size, complex), (rows, cols)), shape=(nb, size))
    inc_rl = _incidence(net, rl)
    elim = net.elimination
    v_bus = known if elim is None else _algebraic_voltages(net, known, Sparse(inc_rl @ i_rl))
    r_rl = scipy.sparse.diags(np.array([br.r_ohm for br in rl], dtype=float))
    drive = Sparse(inc_rl.T @ v_bus - r_rl @ i_rl)
    inv_l = np.array([1.0 / br.l_h for br in rl])
    if elim is not None and elim.constraint.shape[0]:
        w = Sparse(np.asarray(elim.cluster))
        v_bus = Sparse(v_bus + w @ _cluster_offsets(net, inv_l, drive, Sparse(inc_rl.T @ w)))
        drive = Sparse(inc_rl.T @ v_bus - r_rl @ i_rl)
    cur = _branch_currents(net, i_rl, v_bus)
    eps = net.epsilon
    sel = np.arange(n_x) if elim is None else np.asarray(elim.independent)
    rot_x = Sparse(
        (np.full(n_x, 1j * omega / eps), (np.arange(n_x), n + np.arange(n_x))), (n_x, size)
    )
    f_x = Sparse(scipy.sparse.diags(inv_l / eps) @ drive)[sel] - rot_x
    leaving = Sparse(_incidence(net, net.branches) @ cur)
    node = np.arange(k)
    scale = scipy.sparse.diags(-1.0 / (eps * np.asarray(net.node_c_f, float)))
    rot_v = Sparse((np.full(k, 1j * omega / eps), (node, n + n_x + node)), shape=(k, size))
    f_v = Sparse(scale @ leaving[np.asarray(net.node_bus)]) - rot_v
    mbus = net.inverter_bus if net.measure_bus is None else net.measure_bus
    return LinearNetwork(
        f=Sparse(scipy.sparse.vstack([f_x, f_v])),
        h=leaving[np.asarray(net.inverter_bus)],
        n=n,
        n_rl=n_x,
        n_node=k,
        m=v_bus[np.asarray(mbus)],
        bus=v_bus,
        branch=cur,
    )


def _branch_currents(net: DynamicNetwork, i_rl: Sparse, v_bus: Sparse) -> Sparse:
    """Every branch's current over z (branch order): the R-L ones from `i_rl`, the resistive
    ones by Ohm's law on the voltage across."""
    has_l = np.array([br.l_h > 0 for br in net.branches], dtype=bool)
    nbr = has_l.size
    rl_at = np.flatnonzero(has_l)
    place_l = Sparse((np.ones(rl_at.size), (rl_at, np.arange(rl_at.size))), (nbr, rl_at.size))
    cur = place_l @ i_rl
    res = tuple(br for br in net.branches if br.l_h <= 0)
    if res:
        res_at = np.flatnonzero(~has_l)
        place_r = Sparse((np.ones(res_at.size), (res_at, np.arange(res_at.size))), (nbr, len(res)))
        g = scipy.sparse.diags(np.array([1.0 / br.r_ohm for br in res], dtype=float))
        cur = cur + place_r @ (g @ (_incidence(net, res).T @ v_bus))
    return Sparse(cur)


def realify_sparse(mat: Sparse) -> Sparse:
    """`droopdesign.model.dynamic.realify` of a sparse complex matrix: the interleaved (re, im)
    real matrix, [[re, −im], [im, re]] per entry."""
    mat = scipy.sparse.csr_matrix(mat)
    eye = scipy.sparse.identity(2, format="csr")
    rot = Sparse(np.array([[0.0, -1.0], [1.0, 0.0]]))
    re, im = Sparse(mat.real), Sparse(mat.imag)
    return Sparse(scipy.sparse.kron(re, eye) + scipy.sparse.kron(im, rot))


def z_columns_sparse(mat: Sparse, n: int, m: int) -> Sparse:
    """`droopdesign.model.dynamic.z_columns` (mat @ state_to_z(n, m)) of a sparse matrix."""
    to = np.concatenate(
        [
            np.ravel(np.column_stack([3 * np.arange(n) + 1, 3 * np.arange(n) + 2])),
            np.arange(3 * n, m),
        ]
    )
    place = Sparse((np.ones(m - n), (np.arange(m - n), to)), shape=(m - n, m))
    return Sparse(mat @ place)


def droop_parts_sparse(e: np.ndarray, jp: Sparse, jq: Sparse) -> tuple[Sparse, ...]:
    """The inverters' rows (3n × m) of the gain parts (a0, w, p, v), sparse, from the one
    linearization `droop_linear_parts`: its per-inverter blocks on the inverter's own three
    states (a0, w) and its coefficients of ∂P/∂x (p) and ∂Q/∂x (v)."""
    n, m = jp.shape
    ed, eq = e.real[:, None], e.imag[:, None]
    unit = np.zeros((n, 1, 3))  # ∂P/∂x = ∂Q/∂x = 1 on the first local column
    unit[:, 0, 0] = 1.0
    a0b, wb, pb, vb = droop_linear_parts(ed, eq, unit, unit)  # (n, 3, 3) each
    pc, vc = pb[:, :, :1], vb[:, :, :1]  # the coefficients of ∂P/∂x and ∂Q/∂x
    r = (3 * np.arange(n))[:, None, None] + np.arange(3)[None, :, None]
    c = (3 * np.arange(n))[:, None, None] + np.arange(3)[None, None, :]
    rr, cc = np.broadcast_to(r, (n, 3, 3)).ravel(), np.broadcast_to(c, (n, 3, 3)).ravel()

    def block(x: np.ndarray) -> Sparse:
        out = Sparse((x.ravel(), (rr, cc)), shape=(3 * n, m))
        out.eliminate_zeros()
        return out

    rows, cols = np.arange(3 * n), np.repeat(np.arange(n), 3)  # row 3i + r: inverter i

    def coef(x: np.ndarray, j: Sparse) -> Sparse:
        cmat = Sparse((x[:, :, 0].ravel(), (rows, cols)), shape=(3 * n, n))
        cmat.eliminate_zeros()
        return Sparse(cmat @ j)

    return block(a0b), block(wb), coef(pc, jp), coef(vc, jq)


def sparse_parts(
    lin: LinearNetwork, e: np.ndarray, z0: np.ndarray, m: int
) -> tuple[Sparse, Sparse, Sparse, Sparse]:
    """A's gain parts (a0, w, p, v), m × m CSR, of the sparse linear network `lin` at the
    equilibrium phasors z0 (as `droopdesign.model.dynamic.build_dynamic_model`)."""
    n = lin.n
    f_real = z_columns_sparse(realify_sparse(lin.f), n, m)
    h_real = z_columns_sparse(realify_sparse(lin.h), n, m)
    m_real = z_columns_sparse(realify_sparse(lin.m), n, m)
    cur, vm = lin.h @ z0, lin.m @ z0
    hd, hq, md, mq = h_real[0::2], h_real[1::2], m_real[0::2], m_real[1::2]

    def scaled(x: np.ndarray, mat: Sparse) -> Sparse:
        return Sparse(scipy.sparse.diags(x) @ mat)

    vr, vi, cr, ci = vm.real, vm.imag, cur.real, cur.imag
    jp = scaled(vr, hd) + scaled(vi, hq) + scaled(cr, md) + scaled(ci, mq)
    jq = scaled(vi, hd) - scaled(vr, hq) + scaled(cr, mq) - scaled(ci, md)
    a0r, wr, pr, vr_ = droop_parts_sparse(e, Sparse(jp), Sparse(jq))
    low = Sparse((m - 3 * n, m))
    a0 = Sparse(scipy.sparse.vstack([a0r, f_real]))
    return a0, *(Sparse(scipy.sparse.vstack([x, low])) for x in (wr, pr, vr_))  # type: ignore[return-value]


def build_dynamic_model_sparse(
    config: Config,
    system: DroopSystem,
    node_capacitance_f: float | None = None,
    op: OperatingPoint | None = None,
) -> DynamicModel:
    """The dynamic-network model of `config` (as `droopdesign.model.dynamic.build_dynamic_model`),
    built sparse when it has more than ``[model] dense_max_states`` states, else densely (the
    same code path as the dense build, bit for bit)."""
    net = dynamic_network(config, node_capacitance_f)
    sys_w, op = dynamic_operating_point(system, net, op=op)
    w = op.omega_rad_s
    if dynamic_state_count(net) <= config.model.dense_max_states:
        return assemble_dynamic_model(net, sys_w, op, linear_network(net, w), dense_parts)
    return assemble_dynamic_model(net, sys_w, op, linear_network_sparse(net, w), sparse_parts)


def quasi_static_parts_sparse(
    e: np.ndarray, y: np.ndarray, measure: np.ndarray | None = None
) -> tuple[Sparse, Sparse, Sparse, Sparse]:
    """`droopdesign.model.state_matrix.state_matrix_parts` at one operating point with the
    Kron-reduced admittance `y` held sparse (its exact zeros dropped): the same ∂P/∂e, ∂Q/∂e
    (dS_i = (M de)_i·conj(I_i) + v_i·conj((Y de)_i)) and the droop rows of
    `droop_linear_parts`, as (3n × 3n) CSR matrices."""
    n = e.size
    ys = Sparse(y)
    ys.eliminate_zeros()
    g, b = Sparse(ys.real), Sparse(ys.imag)
    ed, eq = e.real, e.imag
    i_d, i_q = g @ ed - b @ eq, b @ ed + g @ eq
    if measure is None:
        mr, mi, vd, vq = scipy.sparse.identity(n, format="csr"), Sparse((n, n)), ed, eq
    else:
        ms = Sparse(measure)
        ms.eliminate_zeros()
        mr, mi = Sparse(ms.real), Sparse(ms.imag)
        vd, vq = mr @ ed - mi @ eq, mi @ ed + mr @ eq

    def d(x: np.ndarray) -> scipy.sparse.dia_matrix:
        return scipy.sparse.diags(x)

    dp_ded = d(i_d) @ mr + d(i_q) @ mi + d(vd) @ g + d(vq) @ b
    dp_deq = d(i_q) @ mr - d(i_d) @ mi + d(vq) @ g - d(vd) @ b
    dq_ded = d(i_d) @ mi - d(i_q) @ mr + d(vq) @ g - d(vd) @ b
    dq_deq = d(i_d) @ mr + d(i_q) @ mi - d(vd) @ g - d(vq) @ b
    # ∂P/∂x, ∂Q/∂x over the 3n states [Δω, e_d, e_q] (nothing depends on Δω)
    place_d = Sparse((np.ones(n), (np.arange(n), 3 * np.arange(n) + 1)), shape=(n, 3 * n))
    place_q = Sparse((np.ones(n), (np.arange(n), 3 * np.arange(n) + 2)), shape=(n, 3 * n))
    jp = Sparse(dp_ded @ place_d + dp_deq @ place_q)
    jq = Sparse(dq_ded @ place_d + dq_deq @ place_q)
    return droop_parts_sparse(e, jp, jq)  # type: ignore[return-value]
