"""Mode identification from sampled responses: the matrix pencil method (Hua & Sarkar, 1990).

Several signals that share the same poles (the outputs of one linear(ized) system after a step)
are identified together: their Hankel matrices are stacked, the signal subspace is taken from an
SVD, and the poles are the eigenvalues of the shifted-subspace pencil.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from droopdesign._arrays import frozen


@dataclass(frozen=True)
class IdentifiedModes:
    """Modes identified from sampled signals.

    Attributes
    ----------
    eigenvalues : ndarray of complex, shape (M,)
        Continuous-time poles λ = ln(z)/dt (1/s), strongest first.
    amplitudes : ndarray of complex, shape (n_signals, M)
        Complex residues: signal s ≈ Σ_m amplitudes[s, m]·exp(λ_m·t).
    energy : ndarray, shape (M,)
        Share of the (normalized) signal energy carried by each mode; sums to ≈ 1.
    singular_values : ndarray
        Of the stacked Hankel matrix, normalized by the largest (to judge the model order).
    """

    eigenvalues: np.ndarray
    amplitudes: np.ndarray
    energy: np.ndarray
    singular_values: np.ndarray


def matrix_pencil(
    signals: np.ndarray,
    dt: float,
    *,
    order: int | None = None,
    rel_tol: float = 1e-6,
    scales: np.ndarray | None = None,
) -> IdentifiedModes:
    """Identify common poles of `signals` sampled every `dt` seconds.

    Parameters
    ----------
    signals : ndarray, shape (n_signals, N) or (N,)
        Uniformly sampled responses (remove any known offset first, or let a pole at 0 take it).
    dt : float
        Sample interval (s).
    order : int, optional
        Number of modes; by default, the singular values above `rel_tol` times the largest.
    rel_tol : float
        Relative singular-value threshold for the automatic order.
    scales : ndarray, shape (n_signals,), optional
        Divide each signal by this before identification (e.g. the size of its step), so that
        a signal that barely moves weighs little. By default each signal is scaled to unit norm.
    """
    return matrix_pencil_orders(signals, dt, (order,), rel_tol=rel_tol, scales=scales)[0]


def matrix_pencil_orders(
    signals: np.ndarray,
    dt: float,
    orders: tuple[int | None, ...],
    *,
    rel_tol: float = 1e-6,
    scales: np.ndarray | None = None,
) -> list[IdentifiedModes]:
    """`matrix_pencil` at several model orders from one factorization of the Hankel matrix
    (its QR and SVD are the costly part; a stabilization check needs two orders)."""
    y = np.atleast_2d(np.asarray(signals, dtype=float))
    n_sig, n = y.shape
    if n < 8:
        raise ValueError(f"matrix pencil needs at least 8 samples, got {n}")
    norms = np.linalg.norm(y, axis=1) if scales is None else np.asarray(scales, float).copy()
    norms[norms == 0] = 1.0
    yn = y / norms[:, None]
    pencil = n // 3
    rows = n - pencil
    idx = np.arange(rows)[:, None] + np.arange(pencil + 1)[None, :]
    hankel = np.vstack([s[idx] for s in yn])
    # the SVD of the tall Hankel matrix through its R factor: same σ and right vectors, cheaper
    _, sv, vh = np.linalg.svd(np.linalg.qr(hankel, mode="r"), full_matrices=False)
    sv_rel = sv / sv[0]
    out = []
    for order in orders:
        m = int(np.sum(sv_rel > rel_tol)) if order is None else int(order)
        m = max(1, min(m, pencil))
        out.append(_modes_of_subspace(vh[:m].conj().T, yn, norms, dt, sv_rel))
    return out


def _modes_of_subspace(
    v: np.ndarray, yn: np.ndarray, norms: np.ndarray, dt: float, sv_rel: np.ndarray
) -> IdentifiedModes:
    """Poles of the shifted signal subspace `v` (pencil + 1, m), their residues and energy."""
    n = yn.shape[1]
    z = np.linalg.eigvals(np.linalg.pinv(v[:-1]) @ v[1:])
    lam = np.log(z.astype(complex)) / dt
    with np.errstate(over="ignore", invalid="ignore"):
        vander = z[None, :] ** np.arange(n)[:, None]
    # a spurious pole whose powers leave the floating-point range over the record (|z|^n past
    # 1e150) explains nothing: its column is zeroed, so its residue and energy are 0
    vander[:, ~(np.abs(vander) <= 1e150).all(axis=0)] = 0.0
    # the columns scaled to unit norm before the solve: a growing pole's column is |z|^n
    # larger than a decaying one's, and lstsq's rank cut (relative to the largest singular
    # value) would otherwise drop the decaying columns and hand their energy to fit noise
    col = np.linalg.norm(vander, axis=0)
    col[col == 0] = 1.0
    scaled, *_ = np.linalg.lstsq(vander / col, yn.T.astype(complex), rcond=None)  # (m, n_sig)
    coef = scaled / col[:, None]
    energy = np.sum(np.abs(scaled) ** 2, axis=1)
    energy = energy / max(energy.sum(), 1e-300)
    order_ = np.argsort(-energy)
    amps = (coef * norms[None, :]).T  # (n_sig, m), in the signals' units
    return IdentifiedModes(
        eigenvalues=frozen(lam[order_]),
        amplitudes=frozen(amps[:, order_]),
        energy=frozen(energy[order_]),
        singular_values=frozen(sv_rel),
    )


def explained_shares(
    signals: np.ndarray, dt: float, eigenvalues: np.ndarray, scales: np.ndarray | None = None
) -> np.ndarray:
    """For each pole, the share of the signals' energy that it alone (with its complex
    conjugate, each signal with its own least-squares residue) explains: its counterpart in
    the response. A pole that only fits a cancellation between others (a fit artefact that
    can carry a large `IdentifiedModes.energy`) explains almost nothing alone.

    Parameters
    ----------
    signals : ndarray, shape (n_signals, N) or (N,)
        The sampled responses the poles were identified from.
    dt : float
        Sample interval (s).
    eigenvalues : ndarray of complex, shape (M,)
        Continuous-time poles (1/s).
    scales : ndarray, shape (n_signals,), optional
        As in `matrix_pencil` (default: each signal to unit norm).

    Returns
    -------
    ndarray, shape (M,)
        Shares in [0, 1].
    """
    y = np.atleast_2d(np.asarray(signals, dtype=float))
    norms = np.linalg.norm(y, axis=1) if scales is None else np.asarray(scales, float).copy()
    norms[norms == 0] = 1.0
    yn = (y / norms[:, None]).T.astype(complex)
    lam = np.asarray(eigenvalues, complex)
    t = np.arange(y.shape[1]) * dt
    total = max(float(np.sum(np.abs(yn) ** 2)), 1e-300)
    shares = np.empty(lam.size)
    for k, z in enumerate(lam):
        pair = [z] if abs(z.imag) <= 1e-12 * max(abs(z), 1.0) else [z, np.conj(z)]
        with np.errstate(over="ignore", invalid="ignore"):
            basis = np.exp(np.outer(t, pair))
        if not (np.abs(basis) <= 1e150).all():  # a pole that leaves the floating-point range
            shares[k] = 0.0  # over the record explains nothing of a finite signal
            continue
        coef, *_ = np.linalg.lstsq(basis, yn, rcond=None)
        left = float(np.sum(np.abs(yn - basis @ coef) ** 2))
        shares[k] = min(max(1.0 - left / total, 0.0), 1.0)
    return shares
