"""The E-PLL alone: lock, tracking of frequency and amplitude steps, small-signal dynamics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from droopdesign.config import EpllSpec
from droopdesign.simulate.epll import EpllGains, locked_state, run_epll

W60 = 2 * math.pi * 60.0
A0 = 480.0 * math.sqrt(2.0)


def _stepped_signal(t_step: float, f2_hz: float, a2: float):
    """√2-free peak form: A0·cos θ before `t_step`, then a2·cos θ at f2 (θ continuous)."""

    def x(t: float) -> float:
        if t < t_step:
            return A0 * math.cos(W60 * t + 0.4)
        th = W60 * t_step + 0.4 + 2 * math.pi * f2_hz * (t - t_step)
        return a2 * math.cos(th)

    return x


def test_locks_from_offset_and_tracks_frequency_and_amplitude_steps():
    gains = EpllGains.from_spec(EpllSpec())
    t = np.arange(0.0, 0.9, 1e-4)
    sig = _stepped_signal(0.3, 59.5, 0.9 * A0)
    # start off-lock: 10 % amplitude error, 0.3 rad phase error, 1 Hz frequency error
    x0 = np.array([1.1 * A0 / math.sqrt(2), 2 * math.pi * 1.0, 0.1])
    tr = run_epll(sig, t, gains, W60, x0, breakpoints=(0.3, 0.6))
    locked = (t > 0.25) & (t < 0.3)
    assert np.max(np.abs(tr.f_hz[locked] / 60.0 - 1)) < 1e-3
    assert np.max(np.abs(tr.amplitude_rms[locked] * math.sqrt(2) / A0 - 1)) < 1e-3
    wrapped = np.angle(np.exp(1j * (tr.phase_rad[locked] - (W60 * t[locked] + 0.4))))
    assert np.max(np.abs(wrapped)) < 1e-3
    after = t > 0.55
    assert np.max(np.abs(tr.f_hz[after] / 59.5 - 1)) < 1e-3
    assert np.max(np.abs(tr.amplitude_rms[after] * math.sqrt(2) / (0.9 * A0) - 1)) < 1e-3
    # and converges exactly (no steady-state error) on a pure sinusoid
    assert tr.f_hz[-1] == pytest.approx(59.5, rel=1e-7)
    assert tr.amplitude_rms[-1] == pytest.approx(0.9 * A0 / math.sqrt(2), rel=1e-7)


def test_locked_state_is_an_equilibrium():
    gains = EpllGains.from_spec(EpllSpec())
    t = np.linspace(0.0, 0.1, 101)
    tr = run_epll(
        lambda s: A0 * math.cos(W60 * s + 1.0), t, gains, W60, locked_state(A0 / math.sqrt(2), 1.0)
    )
    assert np.max(np.abs(tr.states - tr.states[0])) < 1e-9 * A0


def _floquet_exponents(spec: EpllSpec, amplitude_peak: float) -> np.ndarray:
    """Exponents log(μ)/T of the monodromy matrix over one period at lock (numerical)."""
    gains = EpllGains.from_spec(spec)
    period = 1 / 60.0
    x_lock = locked_state(amplitude_peak / math.sqrt(2), 0.3)

    def flow(x0):
        tr = run_epll(
            lambda s: amplitude_peak * math.cos(W60 * s + 0.3),
            np.array([0.0, period]),
            gains,
            W60,
            x0,
            rtol=1e-12,
            atol=1e-12,
        )
        return tr.states[-1]

    h = np.array([1e-3, 1e-3, 1e-6])
    m = np.empty((3, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = h[j]
        m[:, j] = (flow(x_lock + d) - flow(x_lock - d)) / (2 * h[j])
    return np.log(np.linalg.eigvals(m).astype(complex)) / period


def test_small_signal_loop_has_design_damping_and_natural_frequency():
    # decoupled amplitude loop (small k1): the phase/frequency pair is −ξωn ± jωn√(1−ξ²)
    spec = EpllSpec(k1=1.0, xi=0.85, wn_rad_s=200.0)
    lam = _floquet_exponents(spec, A0)
    pair = lam[np.argmax(lam.imag)]
    wn, xi = abs(pair), -pair.real / abs(pair)
    assert wn == pytest.approx(200.0, rel=0.03)
    assert xi == pytest.approx(0.85, rel=0.03)
    amp = lam[np.argmin(np.abs(lam.imag) + np.abs(lam.real + math.sqrt(2) * spec.k1))]
    assert amp.real == pytest.approx(-math.sqrt(2) * spec.k1, rel=0.05)
    # A0 is the input peak at which the loop has the design: a smaller input slows it by √ratio
    lam_half = _floquet_exponents(spec, A0 / 4)
    pair_half = lam_half[np.argmax(lam_half.imag)]
    assert abs(pair_half) == pytest.approx(100.0, rel=0.03)


def test_paper_gains_couple_amplitude_and_phase_loops():
    """With the paper's k1 = 200 the amplitude pole (−√2·k1 ≈ −283 averaged) is near the phase
    loop and the double-frequency terms couple them; the loop stays stable and fast."""
    lam = _floquet_exponents(EpllSpec(), A0)
    assert np.all(lam.real < -150.0)
    assert np.max(np.abs(lam.imag)) < 250.0
