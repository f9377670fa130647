"""The structural reduction: every state in the frame of inverter 1's voltage.

Every state matrix of the droop model has one zero eigenvalue, a common rotation of all
phasors (right null vector j·z0). `reduce_structural` writes the linearized model in the frame
of inverter 1's voltage angle, which drops that mode and gives matrices of different operating
points the same coordinates (what a common Lyapunov function needs); ``docs/lmi.md`` §2.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from droopdesign.errors import ConfigError


def phasor_state(e: np.ndarray) -> np.ndarray:
    """Equilibrium state of the quasi-static model: per inverter [Δω = 0, e_d, e_q] (V).

    Parameters
    ----------
    e : ndarray of complex, shape (n,)
        Inverter voltage phasors (V, line-to-line rms).
    """
    e = np.asarray(e, complex)
    x0 = np.zeros(3 * e.size)
    x0[1::3], x0[2::3] = e.real, e.imag
    return x0


def _complex_pairs(m: int, n: int) -> list[tuple[int, int]]:
    """(re, im) state indices of every phasor: inverter voltages, then the network pairs."""
    pairs = [(3 * i + 1, 3 * i + 2) for i in range(n)]
    pairs += [(j, j + 1) for j in range(3 * n, m, 2)]
    return pairs


def reduction_map(x0: np.ndarray, n_inverters: int) -> np.ndarray:
    """The map T ((m−1) × m) from Δx to the states in the frame of inverter 1's voltage.

    For every phasor state z (inverter voltages, branch currents, node voltages)
    Δz' = (Δz − j·z0·Δδ1)·e^{−jδ1,0} with Δδ1 = Im(Δe_1 / e_1,0); frequencies are unchanged.
    The state e_q,1' (identically zero: inverter 1 defines the frame) is dropped. The
    structural vector (a common rotation j·z0) spans ker T.

    Parameters
    ----------
    x0 : ndarray, shape (m,)
        Equilibrium state: per inverter [Δω, e_d, e_q] (rad/s, V), then (re, im) pairs.
    n_inverters : int
    """
    x0 = np.asarray(x0, float)
    m, n = x0.size, int(n_inverters)
    if n < 1 or m < 3 * n or (m - 3 * n) % 2:
        raise ConfigError(
            "x0",
            f"a state of length {m} does not have the layout [ω, e_d, e_q]×{n} + (re, im) pairs",
        )
    e1 = complex(x0[1], x0[2])
    if abs(e1) == 0:
        raise ConfigError("x0", "inverter 1's equilibrium voltage is zero: no reference frame")
    grad = np.zeros(m)  # Δδ1 = grad · Δx
    grad[1], grad[2] = -e1.imag / abs(e1) ** 2, e1.real / abs(e1) ** 2
    rot = np.conj(e1) / abs(e1)  # e^{−jδ1,0}
    t = np.zeros((m, m))
    for i in range(n):
        t[3 * i, 3 * i] = 1.0
    for p, q in _complex_pairs(m, n):
        w_re = x0[q] * grad  # Re(Δz − j z0 Δδ1) = Δz_d + z0_q Δδ1
        w_re[p] += 1.0
        w_im = -x0[p] * grad  # Im(...) = Δz_q − z0_d Δδ1
        w_im[q] += 1.0
        t[p] = rot.real * w_re - rot.imag * w_im
        t[q] = rot.imag * w_re + rot.real * w_im
    return np.delete(t, 2, axis=0)


def reduce_structural(
    a: np.ndarray, x0: np.ndarray, n_inverters: int
) -> tuple[np.ndarray, np.ndarray]:
    """State matrix on the quotient by the structural zero mode, in inverter 1's frame.

    A_r = T·A·R with T from `reduction_map` and R = pinv(T) (any right inverse gives the same
    A_r, since A annihilates ker T). A_r is the state matrix of the linearized model written in
    the frame of inverter 1's voltage angle, so matrices of different operating points share
    their coordinates. eig(A_r) = eig(A) without the structural zero.

    Parameters
    ----------
    a : ndarray, shape (m, m)
        State matrix (1/s), quasi-static (m = 3n) or dynamic-network layout.
    x0 : ndarray, shape (m,)
        Its equilibrium state (see `phasor_state` for the quasi-static level,
        `DynamicModel.x0` for the dynamic one).
    n_inverters : int

    Returns
    -------
    a_r : ndarray, shape (m − 1, m − 1)
    t : ndarray, shape (m − 1, m)
        Δx_r = T·Δx.

    Raises
    ------
    ConfigError
        If the shapes do not match or A does not annihilate the structural vector.
    """
    a = np.asarray(a, float)
    t = reduction_map(x0, n_inverters)
    m = t.shape[1]
    if a.shape != (m, m):
        raise ConfigError("a", f"expected a ({m}, {m}) state matrix, got shape {a.shape}")
    v0 = structural_state(x0, n_inverters)
    if np.linalg.norm(a @ v0) > 1e-8 * max(np.linalg.norm(a, 2) * np.linalg.norm(v0), 1e-300):
        raise ConfigError(
            "a", "A does not annihilate the structural vector of x0 (wrong equilibrium state?)"
        )
    r = np.linalg.pinv(t)
    return t @ a @ r, t


def structural_state(x0: np.ndarray, n_inverters: int) -> np.ndarray:
    """The structural vector j·z0 (a common rotation of every phasor) in the state layout."""
    x0 = np.asarray(x0, float)
    v = np.zeros_like(x0)
    for p, q in _complex_pairs(x0.size, int(n_inverters)):
        v[p], v[q] = -x0[q], x0[p]
    return v


def reduced_state_names(names: Sequence[str]) -> tuple[str, ...]:
    """Names of the reduced states: the phasor states in inverter 1's frame (primed), e_q,1' out."""
    out = [s if s.endswith(".omega") else s + "'" for s in names]
    del out[2]
    return tuple(out)
