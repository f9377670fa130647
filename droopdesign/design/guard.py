"""Gradients of the counted-mode guard band ρ_k = clip((s/2 − σ_k)/(s/4), 0, 1).

σ_k is mode k's share of participation in the droop and voltage states (polar coordinates),
σ_k = Σ_{i∈droop} |p_ik| / Σ_i |p_ik|, p_ik = ŵ_k[i]·v̂_k[i] with v̂ = T·v and ŵ = w·T⁻¹ (T the
Cartesian → polar map, constant at a ``dispatch`` operating point). Its derivative follows from
the eigenvector derivatives (`droopdesign.analysis.sensitivity.eigenvector_derivatives`):
dp_ik = dŵ_k[i]·v̂_k[i] + ŵ_k[i]·dv̂_k[i], d|p| = Re(p̄·dp)/|p|, and the quotient rule. Along a
design variable z_j, ∂A/∂z_j = Σ_c B_c·∂c/∂z_j with B_c the affine basis of A (each gain term
on one inverter's three rows) and c the coefficients [1, wf_i, kp_i·wf_i, kv'_i·wf_i]
(`coefficient_jacobian`). One gradient costs, per mode inside the band, two m×m×d products
and O(n·m·d) more, against d extra eigen-decompositions for the forward differences it
replaces (`guard_gradient_fd`, kept as the reference and the benchmark's old code path).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from droopdesign.analysis.sensitivity import eigenvector_derivatives


def coefficient_jacobian(
    kp: np.ndarray,
    kv: np.ndarray,
    wf: np.ndarray,
    basis_scale: float,
    gain_jacobian: np.ndarray,
) -> np.ndarray:
    """∂c/∂z (1 + 3n, d) of the affine coefficients c = [1, wf, kp·wf, kv'·wf].

    Parameters
    ----------
    kp, kv, wf : ndarray, shape (n,)
        Gains at z: rad/s per W, V per var, rad/s.
    basis_scale : float
        kv' = kv / basis_scale (the voltage basis of A).
    gain_jacobian : ndarray, shape (3, n, d)
        ∂(kp, kv, wf)/∂z (`Variables.gain_jacobian`).
    """
    jp, jv, jw = gain_jacobian
    zero = np.zeros((1, jp.shape[1]))
    return np.concatenate(
        [
            zero,
            jw,
            kp[:, None] * jw + wf[:, None] * jp,
            (kv[:, None] * jw + wf[:, None] * jv) / basis_scale,
        ]
    )


def share_gradient(
    eigenvalues: np.ndarray,
    right: np.ndarray,
    left: np.ndarray,
    k: int,
    *,
    transform: np.ndarray,
    droop_states: np.ndarray,
    blocks: np.ndarray,
    dcoef: np.ndarray,
    transform_inv: np.ndarray | None = None,
) -> np.ndarray:
    """∂σ_k/∂z (d,): the gradient of mode k's droop/voltage participation share.

    Parameters
    ----------
    eigenvalues, right, left : ndarray
        λ (m,), V (m, m) and W = V⁻¹ (m, m) of A at z.
    k : int
        The mode (simple eigenvalue).
    transform : ndarray, shape (m, m)
        T, Cartesian → polar states.
    droop_states : ndarray of bool, shape (m,)
    blocks : ndarray, shape (3, n, 3, m)
        The inverter rows of the gain terms of A's affine basis
        (`droopdesign.analysis.sensitivity.affine_row_blocks`).
    dcoef : ndarray, shape (1 + 3n, d)
        ∂c/∂z (`coefficient_jacobian`).
    transform_inv : ndarray, shape (m, m), optional
        T⁻¹, when the caller has it (one inverse for every mode of a gradient); default:
        computed here.
    """
    v_k, w_k = right[:, k], left[k]
    n, m = blocks.shape[1], v_k.size
    dc = dcoef[1:].reshape(3, n, -1)  # (term, inverter, d); the constant term has none
    dav = np.zeros((dc.shape[-1], m), complex)  # (d, m): ∂A/∂z_j · v_k, on inverter rows
    dav[:, : 3 * n] = np.einsum("tij,tia->jia", dc, blocks @ v_k).reshape(-1, 3 * n)
    wb = np.einsum("ia,tiam->tim", w_k[: 3 * n].reshape(n, 3), blocks)
    wda = np.einsum("tij,tim->jm", dc, wb)  # (d, m): w_k · ∂A/∂z_j
    x = left @ dav.T  # x[l, j] = w_l·∂_jA·v_k
    y = wda @ right  # y[j, l] = w_k·∂_jA·v_l
    dv, dw = eigenvector_derivatives(eigenvalues, right, left, k, x, y.T)
    t_inv = np.linalg.inv(transform) if transform_inv is None else transform_inv
    vp, wp = transform @ v_k, w_k @ t_inv
    dvp, dwp = transform @ dv, t_inv.T @ dw  # (m, d)
    p = wp * vp
    dp = dwp * vp[:, None] + wp[:, None] * dvp
    mag = np.abs(p)
    dmag = np.where(
        mag[:, None] > 0, (p.conj()[:, None] * dp).real / np.where(mag > 0, mag, 1.0)[:, None], 0.0
    )
    total, part = mag.sum(), mag[droop_states].sum()
    return (dmag[droop_states].sum(axis=0) * total - part * dmag.sum(axis=0)) / total**2


def guard_gradient(
    eigenvalues: np.ndarray,
    right: np.ndarray,
    left: np.ndarray,
    guard: np.ndarray,
    *,
    min_share: float,
    transform: np.ndarray,
    droop_states: np.ndarray,
    blocks: np.ndarray,
    dcoef: np.ndarray,
    transform_inv: np.ndarray | None = None,
    modes: np.ndarray | None = None,
) -> np.ndarray:
    """∂ρ/∂z (m, d), analytic: nonzero only for the modes inside the band (0 < ρ_k < 1).

    Parameters
    ----------
    guard : ndarray, shape (m,)
        ρ at z (inf for the structural mode).
    min_share : float
        s, the counting threshold.

    modes : ndarray of int, optional
        Only these modes' rows (the others 0): the slots' candidates (a 100-inverter
        dynamic_network design had 84 modes in the band, 29 ms each, of which only a few can
        be a slot).

    Other parameters are those of `share_gradient` (`transform_inv`: T⁻¹ where the caller
    has it, else computed once here when a mode is in the band).
    """
    out = np.zeros((eigenvalues.size, dcoef.shape[1]))
    band = np.flatnonzero((guard > 0) & (guard < 1))
    if modes is not None:
        band = np.intersect1d(band, modes)
    if band.size and transform_inv is None:
        transform_inv = np.linalg.inv(transform)  # one T⁻¹ for every mode
    for k in band:
        ds = share_gradient(
            eigenvalues,
            right,
            left,
            int(k),
            transform=transform,
            droop_states=droop_states,
            blocks=blocks,
            dcoef=dcoef,
            transform_inv=transform_inv,
        )
        out[k] = -ds / (0.25 * min_share)
    return out


def guard_gradient_fd(
    z: np.ndarray,
    eigenvalues: np.ndarray,
    guard: np.ndarray,
    decompose: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    h: float = 1e-6,
) -> np.ndarray:
    """∂ρ/∂z (m, d) by forward differences (the previous code path, for reference).

    Parameters
    ----------
    z : ndarray, shape (d,)
    eigenvalues, guard : ndarray, shape (m,)
        λ and ρ at z.
    decompose : callable
        (batch, d) designs ↦ (λ (batch, m), ρ (batch, m)).
    h : float
        Step in z (taken backwards at the upper bound); modes matched by nearest eigenvalue.
    """
    d = z.size
    out = np.zeros((eigenvalues.size, d))
    band = np.flatnonzero((guard > 0) & (guard < 1))
    if band.size == 0:
        return out
    step = np.where(z + h <= 1.0, h, -h)
    lam_h, guard_h = decompose(z[None, :] + np.diag(step))
    for j in range(d):
        for k in band:
            near = int(np.argmin(np.abs(lam_h[j] - eigenvalues[k])))
            out[k, j] = (guard_h[j, near] - guard[k]) / step[j]
    return out
