"""Analytic eigenvalue sensitivities ∂λ/∂kp_i, ∂λ/∂kv_i, ∂λ/∂wf_i.

For a simple eigenvalue λ with right vector v and left vector w (wᴴv = 1),
∂λ/∂g = wᴴ·(dA/dg)·v. dA/dg is exact: A is affine in (wf, kp·wf, kv·wf) at a fixed operating
point. In ``droop`` mode the operating point moves with kp and kv; that part of dA/dg is the
directional derivative of A along de*/dg, with de*/dg from the implicit-function theorem on the
droop power flow and the directional derivative taken by complex step (exact to rounding).

`dynamic_eigen_sensitivities` does the same at the ``dynamic_network`` level, where in ``droop``
mode the equilibrium includes the frequency ω* and the network at ω* (reactances ω*·L): the
implicit-function theorem is applied to the droop power flow on the network at its own ω*
(`droopdesign.model.dynamic_batch`), whose Jacobian, like the gain-direct and the
operating-point parts of dA/dg, is taken by complex step through real-arithmetic assemblies.
"""

from __future__ import annotations

import numpy as np

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.analysis.modes import Modes
from droopdesign.model import DroopSystem, OperatingPoint, combine_parts, state_matrix_parts
from droopdesign.model.dynamic import DynamicModel
from droopdesign.model.dynamic_batch import DynamicOperators, interleave
from droopdesign.model.operating_point import droop_jacobian, droop_unknowns

GAIN_NAMES = names.GAIN_NAMES


def _modal_diag(left: np.ndarray, x: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Row contributions conj(L) * (X @ R): summing rows r gives w_kᴴ·X[r-rows]·v_k, (m, m)."""
    return left.conj() * (x @ right)


def _block_sum(c: np.ndarray, n: int) -> np.ndarray:
    """Sum the (3n, m) row contributions over each inverter's three rows: (n, m)."""
    return c.reshape(n, 3, -1).sum(axis=1)


def eigen_sensitivities(
    system: DroopSystem, op: OperatingPoint, modes: Modes, *, chunk: int = 16
) -> np.ndarray:
    """∂λ_k/∂g for every mode and gain.

    The gain-direct part costs three m×m matrix products, since ∂A/∂g_i lives on inverter i's
    rows only; the operating-point part (``droop`` mode) one product per gain, in chunks of
    `chunk` gains.

    Returns
    -------
    ndarray of complex, shape (m, n, 3)
        ``[k, i, j]`` = ∂λ_k / ∂g_j of inverter i, g = (kp, kv, wf) as in `GAIN_NAMES`
        (1/s per rad/s/W, per V/var, per rad/s). The structural mode's row is 0.
    """
    n = system.n
    g = system.gains
    c = system.basis_scale
    kv_ll = g.kv / c
    left, right = np.asarray(modes.left), np.asarray(modes.right)
    _, w, p, v = state_matrix_parts(
        op.e.real, op.e.imag, system.network.y_reduced, system.network.measure
    )
    s_w, s_p, s_v = (_block_sum(_modal_diag(left, x, right), n) for x in (w, p, v))
    sens = np.empty((left.shape[1], n, 3), complex)
    sens[:, :, 0] = (g.wf[:, None] * s_p).T
    sens[:, :, 1] = (g.wf[:, None] / c * s_v).T
    sens[:, :, 2] = (s_w + g.kp[:, None] * s_p + kv_ll[:, None] * s_v).T
    if not system.fixed_equilibrium:
        for lo in range(0, 2 * n, chunk):
            da = _operating_point_part(system, op, range(lo, min(lo + chunk, 2 * n)))
            for k, gi in enumerate(range(lo, min(lo + chunk, 2 * n))):
                sens[:, gi % n, gi // n] += _modal_diag(left, da[k], right).sum(axis=0)
    sens[np.asarray(modes.structural)] = 0.0
    return frozen(sens)


def _operating_point_part(system: DroopSystem, op: OperatingPoint, gains: range) -> np.ndarray:
    """(∂A/∂e*)·(de*/dg) for the gains indexed kp_0..kp_{n-1}, kv_0..kv_{n-1}: (len, 3n, 3n)."""
    n = system.n
    g = system.gains
    c = system.basis_scale
    kv_ll = g.kv / c
    u = droop_unknowns(op.e[None, :], np.array([op.omega_rad_s]))
    jac = droop_jacobian(system, u, g.kp[None], kv_ll[None])[0]
    e0 = system.e0_basis_v / c
    # ∂F/∂g (F from droop_mismatch) for the requested gains, columns of a (2n, len) matrix
    idx = np.array(list(gains))
    dfdg = np.zeros((2 * n, idx.size))
    for k, gi in enumerate(idx):
        i = gi % n
        if gi < n:
            dfdg[i, k] = -(system.omega0[i] - op.omega_rad_s) / g.kp[i] ** 2
        else:
            dfdg[n + i, k] = -(e0[i] - np.abs(op.e[i])) / kv_ll[i] ** 2 / c
    du = -np.linalg.solve(jac, dfdg)  # (2n unknowns, len)
    dtheta = np.vstack([np.zeros((1, idx.size)), du[: n - 1]])
    dmag = du[n - 1 : 2 * n - 1]
    unit = op.e / np.abs(op.e)
    de = (1j * op.e)[:, None] * dtheta + unit[:, None] * dmag  # (n, len)
    h = 1e-20 * float(np.max(np.abs(op.e)))
    ed = op.e.real[None, :] + 1j * h * de.real.T  # (len, n)
    eq = op.e.imag[None, :] + 1j * h * de.imag.T
    a = combine_parts(
        state_matrix_parts(ed, eq, system.network.y_reduced, system.network.measure),
        g.kp,
        kv_ll,
        g.wf,
    )
    return a.imag / h


#: Complex-step size (relative to each direction's unit perturbation).
_CS_STEP = 1e-20


def dynamic_eigen_sensitivities(
    system: DroopSystem, model: DynamicModel, modes: Modes, *, chunk: int = 16
) -> np.ndarray:
    """∂λ_k/∂g at the ``dynamic_network`` level, for every mode of `model` and every gain.

    ``dispatch`` mode: the gain-direct part only (the equilibrium does not move). ``droop``
    mode: plus the motion of the equilibrium (e*, ω* and with ω* the network's j·ω*·L, j·ω*·C
    terms) with kp and kv, by the implicit-function theorem on the droop power flow at ω*.

    Parameters
    ----------
    system : DroopSystem
        The system `model` was built for (set-points, gains, mode).
    model : DynamicModel
    modes : Modes
        Modes of ``model.state_matrix()`` (left and right eigenvectors, structural mask).
    chunk : int
        Gains per complex-step batch (memory ∝ chunk·3n·m).

    Returns
    -------
    ndarray of complex, shape (m, n, 3)
        ``[k, i, j]`` = ∂λ_k / ∂g_j of inverter i, g = (kp, kv, wf) as in `GAIN_NAMES`
        (1/s per rad/s/W, per V/var, per rad/s). The structural mode's row is 0.

    Raises
    ------
    TypeError
        For a model of another level (the ``dynamic_network_epll`` states differ).
    """
    if not isinstance(model, DynamicModel):
        raise TypeError(f"a DynamicModel is needed (got {type(model).__name__})")
    ops = DynamicOperators.from_network(model.network)
    n, c = system.n, system.basis_scale
    g = system.gains
    kp, kv_ll, wf = np.asarray(g.kp), np.asarray(g.kv) / c, np.asarray(g.wf)
    x0 = np.asarray(model.x0)
    zr = np.concatenate([interleave(np.asarray(model.op.e)), x0[3 * n :]])
    omega = float(model.op.omega_rad_s)
    # directions, gain j of inverter i at index j·n + i: (dz, dω, dkp, dkv', dwf)
    dirs = 3 * n
    dz = np.zeros((dirs, zr.size))
    dw = np.zeros(dirs)
    dg = np.zeros((3, dirs, n))
    for j, scale in enumerate((1.0, 1.0 / c, 1.0)):
        dg[j, j * n + np.arange(n), np.arange(n)] = scale
    if not system.fixed_equilibrium:
        dz[: 2 * n], dw[: 2 * n] = _equilibrium_motion(system, model, ops, zr, omega)
    left, right = np.asarray(modes.left), np.asarray(modes.right)
    _, r1 = ops.network_rows()
    net_term = (left[3 * n :].conj() * (r1 @ right)).sum(axis=0)  # ∂(wᴴAv)/∂ω, network rows
    sens = np.empty((dirs, left.shape[1]), complex)
    h = _CS_STEP
    for lo in range(0, dirs, chunk):
        sl = slice(lo, min(lo + chunk, dirs))
        rows = ops.inverter_rows(
            zr + 1j * h * dz[sl], kp + 1j * h * dg[0, sl], kv_ll + 1j * h * dg[1, sl],
            wf + 1j * h * dg[2, sl],
        ).imag / h  # fmt: skip
        sens[sl] = (left[: 3 * n].conj() * (rows @ right)).sum(axis=-2)
        sens[sl] += dw[sl, None] * net_term
    out = sens.reshape(3, n, -1).transpose(2, 1, 0).copy()
    out[np.asarray(modes.structural)] = 0.0
    return frozen(out)


def _equilibrium_motion(
    system: DroopSystem, model: DynamicModel, ops: DynamicOperators, zr: np.ndarray, omega: float
) -> tuple[np.ndarray, np.ndarray]:
    """(dz/dg (2n, 2·size), dω*/dg (2n,)) for g = kp_0..kp_{n-1}, kv_0..kv_{n-1}.

    The droop power flow G(u, g) = 0 at the network of ω*, u = (θ_2..θ_n, |e|, ω*):
    du/dg = −(∂G/∂u)⁻¹·∂G/∂g, both by complex step of `DynamicOperators.droop_residual`
    through z(u) = (e, X(ω*)·e) linearized exactly (dX/dω from F(ω)·Z(ω) = 0).
    """
    n, c = system.n, system.basis_scale
    g = system.gains
    kp, kv_ll = np.asarray(g.kp), np.asarray(g.kv) / c
    e = np.asarray(model.op.e)
    mag = np.abs(e)
    x = ops.steady_state(np.array(omega))
    dx = ops.steady_state_derivative(omega, x)
    # unknown directions (2n): θ_2..θ_n, |e_1..n|, ω, each as (dz, d|e|, dω)
    de = np.zeros((2 * n, n), complex)
    de[np.arange(n - 1), np.arange(1, n)] = 1j * e[1:]
    de[n - 1 + np.arange(n), np.arange(n)] = e / mag
    dz_u = np.concatenate([de, de @ x.T], axis=1)
    dz_u[-1, n:] = dx @ e
    dz_u = interleave(dz_u)
    dmag_u = np.zeros((2 * n, n))
    dmag_u[n - 1 + np.arange(n), np.arange(n)] = 1.0
    dw_u = np.zeros(2 * n)
    dw_u[-1] = 1.0
    # gain directions (2n): kp_i, kv_i
    eye = np.eye(n)
    zero = np.zeros((n, n))
    d_kp = np.vstack([eye, zero])
    d_kv = np.vstack([zero, eye / c])
    h = _CS_STEP
    zs = np.concatenate([dz_u, np.zeros((2 * n, zr.size))])
    ms = np.concatenate([dmag_u, np.zeros((2 * n, n))])
    ws = np.concatenate([dw_u, np.zeros(2 * n)])
    kps = np.concatenate([np.zeros((2 * n, n)), d_kp])
    kvs = np.concatenate([np.zeros((2 * n, n)), d_kv])
    res = ops.droop_residual(
        system, zr + 1j * h * zs, mag + 1j * h * ms, omega + 1j * h * ws,
        kp + 1j * h * kps, kv_ll + 1j * h * kvs,
    ).imag / h  # fmt: skip
    jac_u, jac_g = res[: 2 * n].T, res[2 * n :].T  # (2n equations, 2n)
    du = -np.linalg.solve(jac_u, jac_g)  # (2n unknowns, 2n gains)
    return du.T @ dz_u, du[-1]


def eigenvector_derivatives(
    eigenvalues: np.ndarray,
    right: np.ndarray,
    left: np.ndarray,
    k: int,
    x: np.ndarray,
    y: np.ndarray,
    *,
    gap_tol: float = 1e-10,
) -> tuple[np.ndarray, np.ndarray]:
    """Derivatives of mode k's right and left eigenvectors along d directions of A.

    For simple eigenvalues, with W = V⁻¹ (rows w_l, w_l·v_k = δ_lk) and the normalization
    w_k·dv_k = 0 (= −dw_k·v_k, so w_k·v_k = 1 is kept):

        dv_k = Σ_{l≠k} (w_l·dA·v_k)/(λ_k − λ_l) v_l,   dw_k = Σ_{l≠k} (w_k·dA·v_l)/(λ_k − λ_l) w_l.

    Products w_k[i]·v_k[i] (participation factors) do not depend on the normalization left
    free, so their derivatives follow from these exactly.

    Parameters
    ----------
    eigenvalues : ndarray of complex, shape (m,)
        λ (1/s).
    right : ndarray of complex, shape (m, m)
        V, columns the right eigenvectors.
    left : ndarray of complex, shape (m, m)
        W = V⁻¹, rows the left eigenvectors.
    k : int
        The mode.
    x : ndarray of complex, shape (m, d)
        ``x[l, j]`` = w_l·(∂A/∂p_j)·v_k (1/s per unit of p_j).
    y : ndarray of complex, shape (m, d)
        ``y[l, j]`` = w_k·(∂A/∂p_j)·v_l.
    gap_tol : float
        Eigenvalue gaps |λ_k − λ_l| below gap_tol·max(1, |λ_k|) are treated as a repeated
        eigenvalue, where the vectors are not differentiable: their terms are left out.

    Returns
    -------
    dv : ndarray of complex, shape (m, d)
        ∂v_k/∂p_j in state coordinates (column j).
    dw : ndarray of complex, shape (m, d)
        ∂w_k/∂p_j in state coordinates (column j).
    """
    gap = eigenvalues[k] - eigenvalues
    ok = np.abs(gap) > gap_tol * max(1.0, abs(eigenvalues[k]))
    ok[k] = False
    inv = np.where(ok, 1.0 / np.where(ok, gap, 1.0), 0.0)
    dv = right @ (x * inv[:, None])
    dw = left.T @ (y * inv[:, None])
    return dv, dw


def affine_row_blocks(basis: np.ndarray, n: int) -> np.ndarray:
    """The nonzero rows of the gain terms of an affine basis, (3, n, 3, m).

    `droopdesign.model.AffineStateMatrix` (and the dynamic levels' affine bases) hold
    [A0, W_1..W_n, P_1..P_n, V_1..V_n] where the terms of inverter i live on its three rows
    3i..3i+2 only; ``[t, i, a]`` is row 3i+a of term t (W, P, V) of inverter i.
    """
    t = np.arange(3)[:, None, None]
    i = np.arange(n)[None, :, None]
    a = np.arange(3)[None, None, :]
    return np.asarray(basis)[1 + t * n + i, 3 * i + a]


def modal_gain_products(blocks: np.ndarray, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """w_k·B_c·v_k for every mode k and every gain term c of an affine basis, (m, 3n).

    Uses the row structure (`affine_row_blocks`): 9n·m² operations instead of 3n·m³.

    Parameters
    ----------
    blocks : ndarray, shape (3, n, 3, m)
        `affine_row_blocks` of the basis (real, as A is).
    left, right : ndarray of complex, shape (m, m)
        W (rows w_k) and V (columns v_k), W·V = I.

    Returns
    -------
    ndarray of complex, shape (m, 3n)
        Columns ordered as the basis' gain terms: W_1..W_n, P_1..P_n, V_1..V_n.
    """
    n = blocks.shape[1]
    flat = blocks.reshape(9 * n, -1)  # real: two real products, not one complex
    bv = (flat @ right.real + 1j * (flat @ right.imag)).reshape(3, n, 3, -1)
    wl = left[:, : 3 * n].T.reshape(n, 3, -1)  # (n, 3, modes): w_k at row 3i+a
    s = (bv * wl[None]).sum(axis=2)  # (3, n, modes)
    return s.transpose(2, 0, 1).reshape(-1, 3 * n)
