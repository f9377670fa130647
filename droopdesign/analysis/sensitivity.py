"""Analytic eigenvalue sensitivities ∂λ/∂kp_i, ∂λ/∂kv_i, ∂λ/∂wf_i.

For a simple eigenvalue λ with right vector v and left vector w (wᴴv = 1),
∂λ/∂g = wᴴ·(dA/dg)·v. dA/dg is exact: A is affine in (wf, kp·wf, kv·wf) at a fixed operating
point. In ``droop`` mode the operating point moves with kp and kv; that part of dA/dg is the
directional derivative of A along de*/dg, with de*/dg from the implicit-function theorem on the
droop power flow and the directional derivative taken by complex step (exact to rounding).
"""

from __future__ import annotations

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.analysis.modes import Modes
from droopdesign.model import DroopSystem, OperatingPoint, combine_parts, state_matrix_parts
from droopdesign.model.operating_point import droop_jacobian, droop_unknowns

GAIN_NAMES = ("kp", "kv", "wf")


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
    _, w, p, v = state_matrix_parts(op.e.real, op.e.imag, system.network.y_reduced)
    s_w, s_p, s_v = (_block_sum(_modal_diag(left, x, right), n) for x in (w, p, v))
    sens = np.empty((left.shape[1], n, 3), complex)
    sens[:, :, 0] = (g.wf[:, None] * s_p).T
    sens[:, :, 1] = (g.wf[:, None] / c * s_v).T
    sens[:, :, 2] = (s_w + g.kp[:, None] * s_p + kv_ll[:, None] * s_v).T
    if system.mode == "droop":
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
    a = combine_parts(state_matrix_parts(ed, eq, system.network.y_reduced), g.kp, kv_ll, g.wf)
    return a.imag / h
