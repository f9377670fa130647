"""The enhanced phase-locked loop (E-PLL) of Karimi-Ghartemani, as used by the paper (§III):
its gains and its equations, written once (the EMT backend, the E-PLL level's instantaneous
form and the casadi right-hand sides all use `epll_rhs`).

Equations (paper eqs. 25–28 with the error factor e(t) that its eqs. 26–27 drop restored)::

    e(t)   = x(t) − √2·Â·cos φ̂
    dÂ/dt  =  2·k1·e·cos φ̂
    dω̂/dt  = −2·k2·e·sin φ̂
    dφ̂/dt  =  ω̂ − 2·k3·e·sin φ̂

Conventions, checked by the lock test (tests/test_epll.py):

- The input is read as x(t) = √2·A·cos θ(t). At lock Â = A, φ̂ = θ and ω̂ = dθ/dt, so **Â is the
  rms amplitude** of x (the peak amplitude is √2·Â) and φ̂ is its cosine phase.
- The signs are those of a gradient descent on e²/2 (∂ŷ/∂Â = √2 cos φ̂, ∂ŷ/∂φ̂ = −√2 Â sin φ̂
  with ŷ = √2 Â cos φ̂): amplitude, frequency and phase estimates all move to reduce the error.
- Small signal, averaged over the double-frequency terms, with x̂_peak the peak amplitude of x and
  ε = θ − φ̂ the phase error: e·sin φ̂ ≈ −(x̂_peak/2)·ε and e·cos φ̂ ≈ (x̂_peak − √2 Â)/2, so ::

      dε/dt = Δω_in − Δω̂ − x̂_peak·k3·ε,   dΔω̂/dt = x̂_peak·k2·ε,   dÂ/dt = √2·k1·(x̂_peak/√2 − Â)

  The phase/frequency loop is s² + x̂_peak·k3·s + x̂_peak·k2 and the amplitude loop has the pole
  −√2·k1. With k2 = ωn²/A0 and k3 = 2ξωn/A0 (`EpllGains.from_spec`), **A0 is the peak
  amplitude of the input at which the loop has the design ξ and ωn**: for a peak x̂_peak ≠ A0 the
  loop has ωn' = ωn·√(x̂_peak/A0) and ξ' = ξ·√(x̂_peak/A0). (The paper's A0 = 480·√2 V is the
  peak of a 480 V line-to-line voltage; a phase-to-neutral input of that system peaks at
  480·√(2/3) ≈ 392 V, which gives ωn' ≈ 0.76·ωn.)

States here are relative to a reference frame of angular frequency ω_ref (fixed by the caller), so
integrator tolerances stay meaningful: [Â (signal unit, rms), Δω̂ = ω̂ − ω_ref (rad/s),
ψ̂ = φ̂ − ω_ref·t (rad)].
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from droopdesign import names
from droopdesign.config import EpllSpec

SQRT2 = math.sqrt(2.0)
SQRT3 = math.sqrt(3.0)


@dataclass(frozen=True)
class EpllGains:
    """Gains of one E-PLL.

    Attributes
    ----------
    k1 : float or array
        Amplitude-loop gain (1/s); the amplitude estimate's pole is −√2·k1.
    k2 : float or array
        Frequency-loop gain (rad/s² per signal unit).
    k3 : float or array
        Phase-loop gain (rad/s per signal unit).

    Per-inverter arrays (numpy, or casadi DM/SX in a casadi right-hand side) are gains of one
    E-PLL per inverter.
    """

    k1: Any
    k2: Any
    k3: Any

    @classmethod
    def from_spec(cls, spec: EpllSpec, amplitude_peak: float | None = None) -> EpllGains:
        """Gains of `spec`, normalized by `amplitude_peak` instead of ``spec.a0_v`` when given.

        Parameters
        ----------
        spec : EpllSpec
            k1 (1/s), ξ, ωn (rad/s) and A0 (peak amplitude, signal unit).
        amplitude_peak : float, optional
            Peak amplitude (signal unit, e.g. A for a current) at which the loop must have the
            design ξ and ωn: k2 = ωn²/amplitude_peak, k3 = 2ξωn/amplitude_peak.
        """
        a0 = spec.a0_v if amplitude_peak is None else float(amplitude_peak)
        return cls(k1=spec.k1, k2=spec.wn_rad_s**2 / a0, k3=2.0 * spec.xi * spec.wn_rad_s / a0)


def epll_rhs(
    x: Any,
    a_hat: Any,
    dw_hat: Any,
    psi_hat: Any,
    theta_ref: Any,
    gains: EpllGains,
    xp: ModuleType = np,
) -> tuple[Any, Any, Any]:
    """Derivatives of the E-PLL states (see the module docstring).

    Works elementwise on floats, numpy arrays (``xp=numpy``) or casadi SX (``xp=casadi``).

    Parameters
    ----------
    x : float or array
        The input signal x(t) (signal unit).
    a_hat, dw_hat, psi_hat : float or array
        States Â (rms, signal unit), Δω̂ = ω̂ − ω_ref (rad/s), ψ̂ = φ̂ − ω_ref·t (rad).
    theta_ref : float or array
        Reference phase ω_ref·t (rad).
    gains : EpllGains
    xp : module
        ``numpy`` or ``casadi`` (supplies cos and sin).

    Returns
    -------
    d_a_hat, d_dw_hat, d_psi_hat
        dÂ/dt (unit/s), dΔω̂/dt (rad/s²), dψ̂/dt (rad/s).
    """
    phi = theta_ref + psi_hat
    c, s = xp.cos(phi), xp.sin(phi)
    e = x - SQRT2 * a_hat * c
    return 2.0 * gains.k1 * e * c, -2.0 * gains.k2 * e * s, dw_hat - 2.0 * gains.k3 * e * s


#: Phase shifts (rad) of phases a, b, c: phase k reads √2·A·cos(θ − 2πk/3).
THREE_PHASE_SHIFTS = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)


def epll_chain_rhs(
    xs: tuple[Any, ...],
    a_hat: Any,
    dw_hat: Any,
    psi_hat: Any,
    theta_ref: Any,
    gains: EpllGains,
    xp: ModuleType = np,
    combine: str = names.EPLL_AVERAGE,
) -> tuple[Any, Any, Any]:
    """Derivatives of one E-PLL of a chain (`droopdesign.names.EPLL_CHAINS`) from its phase
    inputs `xs`: one signal (phase a), the single-phase E-PLL `epll_rhs`; three (phases a, b,
    c), the three-phase E-PLL, the error-driven updates of the three phases (2·k1·e_k·cos φ̂_k,
    −2·k2·e_k·sin φ̂_k, −2·k3·e_k·sin φ̂_k with the phase estimates φ̂_k = φ̂ − 2πk/3 of one
    set of states, its states phase a's) combined by `combine` (``epll.combine``): their mean
    (``average``) or their sum (``sum``); the phase integrates ω̂ once, dψ̂/dt = Δω̂ + the
    combined phase update.

    For a balanced input x_k = √2·A·cos(θ − 2πk/3) the double-frequency terms of the three
    updates cancel exactly: the three-phase E-PLL is, at every instant, the first-order average
    of the single-phase one with its gains times g_c = `combination_gain` (1 for the mean, 3
    for the sum): dÂ/dt = √2·g_c·k1·(A·cos(θ − φ̂) − Â), dΔω̂/dt = √2·g_c·k2·A·sin(θ − φ̂),
    dψ̂/dt = Δω̂ + √2·g_c·k3·A·sin(θ − φ̂), so its estimates carry no ripple and the averaged
    level with no ripple harmonics models it exactly.

    Parameters
    ----------
    xs : tuple of 1 or 3 floats or arrays
        The phase signals (signal unit).
    a_hat, dw_hat, psi_hat, theta_ref, gains, xp
        As in `epll_rhs`.
    combine : str
        ``average`` or ``sum`` (`droopdesign.names.EPLL_COMBINATIONS`); unused for one phase.
    """
    if len(xs) == 1:
        return epll_rhs(xs[0], a_hat, dw_hat, psi_hat, theta_ref, gains, xp)
    if len(xs) != 3:
        raise ValueError(f"an E-PLL reads 1 or 3 phases, got {len(xs)}")
    if combine not in names.EPLL_COMBINATIONS:
        raise ValueError(f"combine must be one of {names.EPLL_COMBINATIONS}, got {combine!r}")
    parts = [
        epll_rhs(x, a_hat, dw_hat, psi_hat - s, theta_ref, gains, xp)
        for x, s in zip(xs, THREE_PHASE_SHIFTS, strict=True)
    ]
    weight = 1.0 if combine == names.EPLL_SUM else 1.0 / len(parts)
    d_amp = weight * (parts[0][0] + parts[1][0] + parts[2][0])
    d_dw = weight * (parts[0][1] + parts[1][1] + parts[2][1])
    d_psi = dw_hat + weight * sum(p[2] - dw_hat for p in parts)  # ω̂ itself once
    return d_amp, d_dw, d_psi


def combination_gain(spec: EpllSpec) -> float:
    """g_c: the factor on k1, k2, k3 of the chain's first-order average (`epll_chain_rhs`):
    3 for the ``three_phase`` chain with ``combine = "sum"``, else 1 (the mean of the three
    phases' updates, or the single phase's own update)."""
    three = spec.chain == names.EPLL_THREE_PHASE and spec.combine == names.EPLL_SUM
    return float(len(THREE_PHASE_SHIFTS)) if three else 1.0


def averaged_gains(gains: EpllGains, spec: EpllSpec) -> EpllGains:
    """The gains of the first-order average of `spec`'s chain whose E-PLL has the per-update
    gains `gains`: each times `combination_gain`."""
    g = combination_gain(spec)
    return EpllGains(gains.k1 * g, gains.k2 * g, gains.k3 * g)


def filter_gains(gains: EpllGains, wf: Any, spec: EpllSpec) -> EpllGains:
    """The per-update gains of an E-PLL of `spec`'s chain that is the power filter of corner
    `wf` (rad/s; ``epll.filter = "epll"``), from its configured gains `gains` (k2 = ωn²/A0,
    k3 = 2ξωn/A0 with ωn = ``wn_rad_s``, or the operating-point normalization).

    k1 = wf/(√2·g_c), g_c = `combination_gain`: the chain's averaged amplitude tracker
    dÂ/dt = √2·g_c·k1·(|X| − Â) is then the first-order lag of corner wf. With
    ``phase_loop = "wf"`` the phase/frequency loop's ωn is wf too (ξ and the normalization
    kept): k2·(wf/ωn)², k3·(wf/ωn); with ``own`` it keeps `gains`' k2, k3. Arithmetic only
    (numpy arrays of wf per inverter, complex-step safe)."""
    k1 = wf / (SQRT2 * combination_gain(spec))
    if spec.phase_loop == names.EPLL_WF_PHASE_LOOP:
        r = wf / spec.wn_rad_s
        return EpllGains(k1, gains.k2 * r * r, gains.k3 * r)
    return EpllGains(k1, gains.k2, gains.k3)


def algebraic_droop(law: Any, p_m: Any, q_m: Any) -> tuple[Any, Any]:
    """(Δω, |E|) of the paper's droop law with no low-pass (``epll.filter = "epll"``):
    Δω = ω0 − ω* − kp·(P_m − P0), |E| = E0 − kv'·(Q_m − Q0), the fixed point of the low-pass
    rates of `law` (a `droopdesign.model.components.droop.DroopLaw`; arithmetic only)."""
    dw = -law.omega_offset - law.kp * (p_m - law.p0)
    return dw, law.e0 - law.kv_ll * (q_m - law.q0)


def input_gain(spec: EpllSpec) -> complex:
    """c such that an E-PLL of `spec` reads the rms phasor c·X_a (X_a: phase a's): 1 for the
    ``phase`` input, √3·e^{jπ/6} for ``line_to_line`` (x_a − x_b)."""
    if spec.input == names.EPLL_LINE_TO_LINE_INPUT:
        return SQRT3 * cmath.exp(1j * math.pi / 6.0)
    return 1.0 + 0.0j


def power_scale(spec: EpllSpec) -> float:
    """s with P + jQ = s·Â_v·Â_i·e^{j(φ̂_v − φ̂_i)} (three-phase total from the rms estimates):
    3/|c|², i.e. 3 for the ``phase`` input, 1 for ``line_to_line`` (the 30° of voltage and
    current cancel)."""
    return 3.0 / abs(input_gain(spec)) ** 2


def chain_signals(phases: Sequence[Any], spec: EpllSpec) -> tuple[Any, ...]:
    """The inputs of one E-PLL of `spec`'s chain from the phase signals (a, b, c): phase a (or
    a − b) for the ``single_phase`` chain; the three phases (or a − b, b − c, c − a) for
    ``three_phase`` (as `epll_chain_rhs` takes them)."""
    ph = [phases[0], phases[1], phases[2]]
    if spec.input == names.EPLL_LINE_TO_LINE_INPUT:
        ph = [ph[0] - ph[1], ph[1] - ph[2], ph[2] - ph[0]]
    return tuple(ph) if spec.chain == names.EPLL_THREE_PHASE else (ph[0],)
