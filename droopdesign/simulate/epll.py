"""Running the enhanced PLL (E-PLL) on a given signal (the lock, tracking and small-signal
tests of tests/test_epll.py); its gains and equations are the component
`droopdesign.model.components.epll` (re-exported here)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from droopdesign.model.components.epll import SQRT2, EpllGains, epll_rhs

__all__ = ["SQRT2", "EpllGains", "EpllTrace", "epll_rhs", "locked_state", "run_epll"]


def locked_state(amplitude_rms: float, phase_rad: float) -> np.ndarray:
    """E-PLL state [Â, Δω̂, ψ̂] locked onto √2·A·cos(ω_ref·t + phase): [A, 0, phase]."""
    return np.array([float(amplitude_rms), 0.0, float(phase_rad)])


@dataclass(frozen=True)
class EpllTrace:
    """An E-PLL run on a given signal.

    Attributes
    ----------
    t_s : ndarray, shape (N,)
        Output times (s).
    amplitude_rms : ndarray, shape (N,)
        Â (signal unit, rms; the peak estimate is √2·Â).
    omega_rad_s : ndarray, shape (N,)
        ω̂ (rad/s).
    phase_rad : ndarray, shape (N,)
        φ̂ (rad), unwrapped.
    states : ndarray, shape (N, 3)
        [Â, Δω̂, ψ̂] relative to the reference frame.
    """

    t_s: np.ndarray
    amplitude_rms: np.ndarray
    omega_rad_s: np.ndarray
    phase_rad: np.ndarray
    states: np.ndarray

    @property
    def f_hz(self) -> np.ndarray:
        """Estimated frequency ω̂/2π (Hz)."""
        return self.omega_rad_s / (2.0 * math.pi)


def run_epll(
    signal: Callable[[float], float],
    t_s: np.ndarray,
    gains: EpllGains,
    omega_ref: float,
    x0: np.ndarray,
    *,
    breakpoints: Sequence[float] = (),
    rtol: float = 1e-9,
    atol: float = 1e-9,
) -> EpllTrace:
    """Integrate one E-PLL driven by `signal` (scipy ``solve_ivp``, DOP853).

    Parameters
    ----------
    signal : callable
        x(t) (signal unit), t in s.
    t_s : ndarray, shape (N,)
        Increasing output times (s); the run starts at ``t_s[0]``.
    gains : EpllGains
    omega_ref : float
        Frame frequency ω_ref (rad/s) of the states Δω̂ and ψ̂.
    x0 : ndarray, shape (3,)
        Initial [Â, Δω̂, ψ̂] at ``t_s[0]`` (see `locked_state`).
    breakpoints : sequence of float
        Times (s) where `signal` jumps (amplitude or frequency steps); the integration restarts
        there so the step-size control never straddles a discontinuity.
    rtol, atol : float
        Integrator tolerances.

    Raises
    ------
    RuntimeError
        If the integrator fails.
    """
    t_s = np.asarray(t_s, float)

    def rhs(t: float, y: np.ndarray) -> list[float]:
        return list(epll_rhs(signal(t), y[0], y[1], y[2], omega_ref * t, gains))

    cuts = sorted({t_s[0], *[b for b in breakpoints if t_s[0] < b < t_s[-1]], t_s[-1]})
    y = np.asarray(x0, float)
    out = [y[None, :]]
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        sel = t_s[(t_s > a) & (t_s <= b)]
        teval = sel if sel.size and sel[-1] == b else np.append(sel, b)
        sol = solve_ivp(rhs, (a, b), y, method="DOP853", t_eval=teval, rtol=rtol, atol=atol)
        if sol.status != 0:
            raise RuntimeError(f"E-PLL integration failed at t = {sol.t[-1]:g} s: {sol.message}")
        y = sol.y[:, -1]
        keep = np.isin(teval, sel)
        out.append(sol.y.T[keep])
    states = np.concatenate(out)
    return EpllTrace(
        t_s=t_s,
        amplitude_rms=states[:, 0],
        omega_rad_s=omega_ref + states[:, 1],
        phase_rad=omega_ref * t_s + states[:, 2],
        states=states,
    )
