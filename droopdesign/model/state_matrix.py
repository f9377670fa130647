"""The linearized state matrix A(kp, kv, wf) of N droop inverters (paper eqs. 9–24, generalized).

States, per inverter i in config order: x_i = [Δω_i (rad/s), Δe_d,i (V), Δe_q,i (V)], with
e = e_d + j·e_q the inverter's line-to-line rms voltage phasor in the frame rotating at the
equilibrium frequency ω*. The nonlinear model it linearizes (see `droopdesign.model.phasor`):

    dω/dt   = −wf·(ω − ω0) − kp·wf·(P − P0)
    d|e|/dt = −wf·(|e| − E0) − kv'·wf·(Q − Q0),        kv' = kv / c  (voltage basis, SPEC §2)
    de/dt   = (e/|e|)·d|e|/dt + j·(ω − ω*)·e

with S = P + jQ = e·conj(I) and I = Y_red·e (behind a coupling impedance, S = v·conj(I) with
v = M·e the voltage at the point of common coupling, `Network.measure`). Linearized (c_i = e_d,i/|e_i|, s_i = e_q,i/|e_i|):

    Δω̇_i  = −wf_i·Δω_i − kp_i·wf_i·ΔP_i
    Δė_d,i = −e_q,i·Δω_i − wf_i·c_i·(c_i·Δe_d,i + s_i·Δe_q,i) − kv'_i·wf_i·c_i·ΔQ_i
    Δė_q,i =  e_d,i·Δω_i − wf_i·s_i·(c_i·Δe_d,i + s_i·Δe_q,i) − kv'_i·wf_i·s_i·ΔQ_i

and ΔS = (I_s + E_s·Y_s)·Δe (paper eq. 17) with, from S = e·conj(I),

    P = e_d·i_d + e_q·i_q,   Q = e_q·i_d − e_d·i_q.

Typos of the paper fixed here: eq. 14 writes Q = e_d·i_d − e_q·i_q; eq. 15's Q rows carry the
opposite sign ([i_q, −i_d] and [−e_q, e_d], i.e. Q = e_d·i_q − e_q·i_d, which would make the
voltage droop E = E0 − kv·Q a positive feedback). The Q rows used are [−i_q, i_d] and [e_q, −e_d].

A is affine in the gains: A = A0 + Σ_i (wf_i·W_i + kp_i·wf_i·P_i + kv'_i·wf_i·V_i), where W_i,
P_i, V_i live on inverter i's three rows. `AffineStateMatrix` keeps that basis so a batch of
designs costs one matrix product.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.model.components.droop import droop_linear_parts


def real_admittance(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """G = Re Y and B = Im Y (S)."""
    return np.ascontiguousarray(y.real), np.ascontiguousarray(y.imag)


def state_matrix_parts(
    ed: np.ndarray, eq: np.ndarray, y: np.ndarray, measure: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The gain-free parts of A at an operating point.

    Parameters
    ----------
    ed, eq : ndarray, shape (..., n)
        Real and imaginary parts of the inverter voltages (V, LL rms). Only real arithmetic and
        sqrt are used, so a complex dtype may carry complex-step perturbations.
    y : ndarray of complex, shape (n, n)
        Kron-reduced admittance (S).
    measure : ndarray of complex, shape (n, n), optional
        `Network.measure`: the powers are measured at v = measure·e (a coupling impedance),
        S = v·conj(Y e); None: at the sources, v = e.

    Returns
    -------
    a0, w, p, v : ndarray, shape (..., 3n, 3n)
        A = a0 + rows(wf)·w + rows(kp·wf)·p + rows(kv'·wf)·v, where rows(g) scales inverter i's
        three rows by g_i.
    """
    g, b = real_admittance(y)
    n = g.shape[0]
    lead = ed.shape[:-1]
    dtype = np.result_type(ed, eq, float)
    i_d = ed @ g.T - eq @ b.T
    i_q = ed @ b.T + eq @ g.T
    if measure is None:
        mr, mi, vd, vq = np.eye(n), np.zeros((n, n)), ed, eq
    else:
        mr, mi = real_admittance(measure)
        vd, vq = ed @ mr.T - eq @ mi.T, ed @ mi.T + eq @ mr.T
    i_d_, i_q_ = i_d[..., :, None], i_q[..., :, None]
    vd_, vq_ = vd[..., :, None], vq[..., :, None]
    # dP_i/de_j and dQ_i/de_j, (..., n, n) each, from dS_i = (M de)_i·conj(I_i) + v_i·conj((Y de)_i)
    dp_ded = mr * i_d_ + mi * i_q_ + vd_ * g + vq_ * b
    dp_deq = mr * i_q_ - mi * i_d_ + vq_ * g - vd_ * b
    dq_ded = mi * i_d_ - mr * i_q_ + vq_ * g - vd_ * b
    dq_deq = mr * i_d_ + mi * i_q_ - vd_ * g - vq_ * b

    # ∂P/∂x, ∂Q/∂x over the 3n states (nothing depends on Δω)
    jp = np.zeros(lead + (n, 3 * n), dtype)
    jq = np.zeros(lead + (n, 3 * n), dtype)
    jp[..., 1::3], jp[..., 2::3] = dp_ded, dp_deq
    jq[..., 1::3], jq[..., 2::3] = dq_ded, dq_deq
    return droop_linear_parts(ed, eq, jp, jq)


def _rows(g: np.ndarray) -> np.ndarray:
    """Per-row scale (..., 3n, 1) from per-inverter values (..., n)."""
    return np.repeat(g, 3, axis=-1)[..., :, None]


def state_matrix(
    e: np.ndarray,
    y: np.ndarray,
    kp: np.ndarray,
    kv_ll: np.ndarray,
    wf: np.ndarray,
    measure: np.ndarray | None = None,
) -> np.ndarray:
    """State matrix A (1/s, in the states' units) for one design or a batch.

    Parameters
    ----------
    e : ndarray of complex, shape (..., n)
        Inverter voltage phasors at the equilibrium (V, LL rms).
    y : ndarray of complex, shape (n, n)
        Kron-reduced admittance (S).
    kp : ndarray, shape (..., n)
        Frequency droop gains (rad/s per W).
    kv_ll : ndarray, shape (..., n)
        Voltage droop gains against the LL rms magnitude (V per var): kv / basis scale.
    wf : ndarray, shape (..., n)
        Measurement corners (rad/s).
    measure : ndarray of complex, shape (n, n), optional
        `Network.measure` (see `state_matrix_parts`).

    Returns
    -------
    ndarray, shape (..., 3n, 3n)
    """
    return combine_parts(state_matrix_parts(np.real(e), np.imag(e), y, measure), kp, kv_ll, wf)


def combine_parts(
    parts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    kp: np.ndarray,
    kv_ll: np.ndarray,
    wf: np.ndarray,
) -> np.ndarray:
    """A = a0 + rows(wf)·w + rows(kp·wf)·p + rows(kv'·wf)·v from `state_matrix_parts`."""
    a0, w, p, v = parts
    return a0 + _rows(wf) * w + _rows(kp * wf) * p + _rows(kv_ll * wf) * v


def structural_vector(e: np.ndarray) -> np.ndarray:
    """Right null vector of A: a common rotation of every voltage (shape (..., 3n)).

    Per inverter [0, −e_q, e_d]; A·v = 0 for every gain, since a common angle shift leaves every
    power unchanged.
    """
    e = np.asarray(e)
    out = np.zeros(e.shape[:-1] + (3 * e.shape[-1],))
    out[..., 1::3] = -e.imag
    out[..., 2::3] = e.real
    return out


@dataclass(frozen=True)
class AffineStateMatrix:
    """A = Σ_k coeff_k(gains)·basis_k at a gain-independent operating point (dispatch mode).

    Attributes
    ----------
    basis : ndarray, shape (1 + 3n, 3n, 3n)
        [A0, W_1..W_n, P_1..P_n, V_1..V_n]; W_i etc. hold only inverter i's rows.
    """

    basis: np.ndarray

    @classmethod
    def at(
        cls, e: np.ndarray, y: np.ndarray, measure: np.ndarray | None = None
    ) -> AffineStateMatrix:
        """The basis at equilibrium voltages `e` (V, LL rms) for admittance `y` (S), powers
        measured at `measure`·e (`Network.measure`; None: at the sources)."""
        a0, w, p, v = state_matrix_parts(e.real, e.imag, y, measure)
        n = e.shape[-1]
        basis = np.zeros((1 + 3 * n, 3 * n, 3 * n))
        basis[0] = a0
        for i in range(n):
            rows = slice(3 * i, 3 * i + 3)
            for t, part in enumerate((w, p, v)):
                basis[1 + t * n + i, rows] = part[rows]
        return cls(basis=frozen(basis))

    @staticmethod
    def coefficients(kp: np.ndarray, kv_ll: np.ndarray, wf: np.ndarray) -> np.ndarray:
        """Coefficients (..., 1 + 3n): [1, wf, kp·wf, kv'·wf]."""
        kp, kv_ll, wf = np.broadcast_arrays(kp, kv_ll, wf)
        one = np.ones(kp.shape[:-1] + (1,))
        return np.concatenate([one, wf, kp * wf, kv_ll * wf], axis=-1)

    def evaluate(self, kp: np.ndarray, kv_ll: np.ndarray, wf: np.ndarray) -> np.ndarray:
        """A for gains of shape (..., n): one matrix product, shape (..., 3n, 3n)."""
        c = self.coefficients(kp, kv_ll, wf)
        m = self.basis.shape[-1]
        return (c.reshape(-1, c.shape[-1]) @ self.basis.reshape(self.basis.shape[0], -1)).reshape(
            c.shape[:-1] + (m, m)
        )
