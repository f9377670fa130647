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
from typing import Any

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.model.array_ops import DENSE, ArrayOps, ops_of


def real_admittance(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """G = Re Y and B = Im Y (S)."""
    return DENSE.real_imag(y)


def state_matrix_parts(
    ed: np.ndarray,
    eq: np.ndarray,
    y: np.ndarray,
    measure: np.ndarray | None = None,
    ops: ArrayOps = DENSE,
) -> tuple[Any, Any, Any, Any]:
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
    ops : ArrayOps
        The arrays' kind (`droopdesign.model.array_ops`): `DENSE`, or `SPARSE` for CSR parts
        with `y` and `measure` held sparse (their exact zeros dropped; no batch: ed, eq real
        of shape (n,)).

    Returns
    -------
    a0, w, p, v : ndarray or CSR, shape (..., 3n, 3n)
        A = a0 + rows(wf)·w + rows(kp·wf)·p + rows(kv'·wf)·v (1/s and 1/s per unit of gain),
        where rows(g) scales inverter i's three rows by g_i.
    """
    g, b = ops.real_imag(y)
    n = g.shape[0]
    i_d = ops.apply(g, ed) - ops.apply(b, eq)
    i_q = ops.apply(b, ed) + ops.apply(g, eq)
    if measure is None:
        mr, mi, vd, vq = ops.eye(n), ops.zeros((n, n)), ed, eq
    else:
        mr, mi = ops.real_imag(measure)
        vd, vq = ops.apply(mr, ed) - ops.apply(mi, eq), ops.apply(mi, ed) + ops.apply(mr, eq)
    i_d_, i_q_, vd_, vq_ = ops.row_scales(i_d, i_q, vd, vq)  # "x_ * mat" = diag(x)·mat
    # dP_i/de_j and dQ_i/de_j, (..., n, n) each, from dS_i = (M de)_i·conj(I_i) + v_i·conj((Y de)_i)
    dp_ded = i_d_ * mr + i_q_ * mi + vd_ * g + vq_ * b
    dp_deq = i_q_ * mr - i_d_ * mi + vq_ * g - vd_ * b
    dq_ded = i_d_ * mi - i_q_ * mr + vq_ * g - vd_ * b
    dq_deq = i_d_ * mr + i_q_ * mi - vd_ * g - vq_ * b

    # ∂P/∂x, ∂Q/∂x over the 3n states [Δω, e_d, e_q] (nothing depends on Δω)
    d, q = slice(1, 3 * n, 3), slice(2, 3 * n, 3)
    jp = ops.place_cols([(dp_ded, d), (dp_deq, q)], 3 * n)
    jq = ops.place_cols([(dq_ded, d), (dq_deq, q)], 3 * n)
    return ops.droop_rows(ed, eq, jp, jq)


def _rows(g: np.ndarray, m: int) -> np.ndarray:
    """Per-row scale (..., m) from per-inverter values (..., n): g_i on inverter i's three
    rows, 0 on the m − 3n rows after them."""
    rep = np.repeat(g, 3, axis=-1)
    if rep.shape[-1] == m:
        return rep
    return np.concatenate([rep, np.zeros(rep.shape[:-1] + (m - rep.shape[-1],))], axis=-1)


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
    parts: tuple[Any, Any, Any, Any],
    kp: np.ndarray,
    kv_ll: np.ndarray,
    wf: np.ndarray,
) -> Any:
    """A = a0 + rows(wf)·w + rows(kp·wf)·p + rows(kv'·wf)·v (1/s) from `state_matrix_parts`
    or a level's parts (m × m, the inverters' 3n rows first; dense, batched over (...,), or
    CSR: then A is CSR). kp in rad/s per W, kv_ll in V per var, wf in rad/s."""
    a0, w, p, v = parts
    ops, m = ops_of(a0), a0.shape[-2]
    sc = ops.scale_rows
    return ops.mat(
        a0 + sc(_rows(wf, m), w) + sc(_rows(kp * wf, m), p) + sc(_rows(kv_ll * wf, m), v)
    )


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
