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
from droopdesign.model import DroopSystem, OperatingPoint, state_matrix_parts
from droopdesign.model.operating_point import droop_jacobian, droop_unknowns

GAIN_NAMES = ("kp", "kv", "wf")


def state_matrix_derivatives(system: DroopSystem, op: OperatingPoint) -> np.ndarray:
    """dA/dg for every gain: shape (n, 3, 3n, 3n), g in (kp_i, kv_i, wf_i).

    Units: 1/s per gain unit (kp in rad/s/W, kv in V/var of the voltage basis, wf in rad/s).
    """
    n = system.n
    g = system.gains
    c = system.basis_scale
    kv_ll = g.kv / c
    y = system.network.y_reduced
    _, w, p, v = state_matrix_parts(op.e.real, op.e.imag, y)
    out = np.zeros((n, 3, 3 * n, 3 * n))
    for i in range(n):
        rows = slice(3 * i, 3 * i + 3)
        out[i, 0, rows] = g.wf[i] * p[rows]
        out[i, 1, rows] = g.wf[i] / c * v[rows]
        out[i, 2, rows] = w[rows] + g.kp[i] * p[rows] + kv_ll[i] * v[rows]
    if system.mode == "droop":
        out[:, :2] += _operating_point_part(system, op)
    return out


def _operating_point_part(system: DroopSystem, op: OperatingPoint) -> np.ndarray:
    """(∂A/∂e*)·(de*/dg) for g in (kp_i, kv_i): shape (n, 2, 3n, 3n)."""
    n = system.n
    g = system.gains
    c = system.basis_scale
    kv_ll = g.kv / c
    u = droop_unknowns(op.e[None, :], np.array([op.omega_rad_s]))
    jac = droop_jacobian(system, u, g.kp[None], kv_ll[None])[0]
    e0 = system.e0_basis_v / c
    # ∂F/∂kp_i and ∂F/∂kv_i (F from droop_mismatch), columns of a (2n, 2n) matrix
    dfdg = np.zeros((2 * n, 2 * n))
    idx = np.arange(n)
    dfdg[idx, idx] = -(system.omega0 - op.omega_rad_s) / g.kp**2
    dfdg[n + idx, n + idx] = -(e0 - np.abs(op.e)) / kv_ll**2 / c
    du = -np.linalg.solve(jac, dfdg)  # (2n unknowns, 2n gains)
    dtheta = np.vstack([np.zeros((1, 2 * n)), du[: n - 1]])
    dmag = du[n - 1 : 2 * n - 1]
    unit = op.e / np.abs(op.e)
    de = (1j * op.e)[:, None] * dtheta + unit[:, None] * dmag  # (n, 2n)
    h = 1e-20 * float(np.max(np.abs(op.e)))
    ed = op.e.real[None, :] + 1j * h * de.real.T  # (2n, n)
    eq = op.e.imag[None, :] + 1j * h * de.imag.T
    a0, w, p, v = state_matrix_parts(ed, eq, system.network.y_reduced)
    rows = lambda x: np.repeat(x, 3)[:, None]  # noqa: E731
    a = a0 + rows(g.wf) * w + rows(g.kp * g.wf) * p + rows(kv_ll * g.wf) * v
    da = a.imag / h  # (2n, 3n, 3n)
    return np.stack([da[:n], da[n:]], axis=1)


def eigen_sensitivities(system: DroopSystem, op: OperatingPoint, modes: Modes) -> np.ndarray:
    """∂λ_k/∂g for every mode and gain.

    Returns
    -------
    ndarray of complex, shape (m, n, 3)
        ``[k, i, j]`` = ∂λ_k / ∂g_j of inverter i, g = (kp, kv, wf) as in `GAIN_NAMES`
        (1/s per rad/s/W, per V/var, per rad/s). The structural mode's row is 0.
    """
    da = state_matrix_derivatives(system, op)
    sens = np.einsum("ak,gjab,bk->kgj", modes.left.conj(), da, modes.right)
    sens[modes.structural] = 0.0
    return frozen(sens)
