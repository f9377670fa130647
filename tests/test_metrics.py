"""Response metrics (docs/metrics.md) against hand-computed values on analytic responses.

First-order step y = 1 − e^(−t/τ): 2 % settling τ·ln 50, no overshoot, ISE τ/2·(1 − e^(−2T/τ)).
Second-order step (ζ, ωn): overshoot 100·exp(−πζ/√(1−ζ²)), ISE (1 + 4ζ²)/(4ζωn) (the classical
closed form), settling the last crossing of the 2 % band (found by root bracketing of the
exact error). A pulse A·t·e^(−t/τ) (no net move): overshoot its peak A·τ/e, ISE A²τ³/4. A
sinusoidal frequency 60 + a·sin(ωt): nadir 60 − a, zenith 60 + a, windowed RoCoF
2a·|sin(ωT/2)|/T, peak deviation a. Each against the event's commanded step, the worst output
of each metric named.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.optimize

from droopdesign.validate.metrics import (
    F_BAND_HZ,
    RATING_FLOOR,
    ROCOF_WINDOW_S,
    SETTLE_BAND,
    frequency_extremes,
    normalized_ise,
    overshoot_pct,
    peak_deviation,
    reference_steps,
    response_metrics,
    rocof,
    settling_time,
)

DT = 1e-5


def _first_order(tau: float, t_end: float, t_event: float = 0.0):
    t = np.arange(0.0, t_end + DT / 2, DT)
    y = np.where(t > t_event, 1.0 - np.exp(-(t - t_event) / tau), 0.0)
    return t, y


def _second_order_error(zeta: float, wn: float, t: np.ndarray) -> np.ndarray:
    s = zeta * wn
    wd = wn * math.sqrt(1 - zeta**2)
    return np.exp(-s * t) * (np.cos(wd * t) + s / wd * np.sin(wd * t))


def test_first_order_step():
    tau, t_end = 0.02, 0.5
    t, y = _first_order(tau, t_end)
    final = float(y[-1])
    assert settling_time(t, y, final, SETTLE_BAND) == pytest.approx(tau * math.log(50), abs=2 * DT)
    assert overshoot_pct(y, final, 1.0) == 0.0
    ise = normalized_ise(t, y, final, 1.0)
    assert ise == pytest.approx(tau / 2 * (1 - math.exp(-2 * t_end / tau)), rel=1e-6)


def test_first_order_against_a_larger_commanded_step():
    """An output moving by half the commanded step Δ: its band is 2 % of Δ (it settles at
    τ·ln 25, |e| = 0.5·e^(−t/τ) ≤ 0.02), its ISE a quarter of the unit step's."""
    tau = 0.01
    t, y = _first_order(tau, 0.4, t_event=0.1)
    i_event = int(np.searchsorted(t, 0.1, side="right")) - 1
    half = 0.5 * y
    ts = settling_time(t, half, float(half[-1]), SETTLE_BAND * 1.0, i_event)
    assert ts == pytest.approx(tau * math.log(25), abs=2 * DT)
    assert normalized_ise(t, half, float(half[-1]), 1.0, i_event) == pytest.approx(
        tau / 8, rel=1e-5
    )


@pytest.mark.parametrize("zeta, wn", [(0.2, 100.0), (0.5, 40.0), (0.05, 300.0)])
def test_second_order_step(zeta, wn):
    t_end = 12.0 / (zeta * wn)
    t = np.arange(0.0, t_end + DT / 2, DT)
    e = _second_order_error(zeta, wn, t)
    step = 2.5  # a step of 2.5 units from 1.0 to 3.5
    y = 3.5 - step * e
    final = float(y[-1])
    expected_os = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert overshoot_pct(y, final, step) == pytest.approx(expected_os, rel=1e-4)
    ise = normalized_ise(t, y, final, step)
    assert ise == pytest.approx((1 + 4 * zeta**2) / (4 * zeta * wn), rel=1e-4)
    # the exact last crossing of |e| = 2 %: bracket the last sample outside the band
    outside = np.flatnonzero(np.abs(e) > SETTLE_BAND)
    k = outside[-1]
    sign = np.sign(e[k])
    t_cross = scipy.optimize.brentq(
        lambda x: _second_order_error(zeta, wn, np.array([x]))[0] - sign * SETTLE_BAND,
        t[k],
        t[k + 1],
    )
    tol = SETTLE_BAND * step
    assert settling_time(t, y, final, tol) == pytest.approx(t_cross, abs=1.5 * DT)
    # the envelope bound: settling no later than ln(50/√(1−ζ²))/(ζωn)
    assert settling_time(t, y, final, tol) <= math.log(50 / math.sqrt(1 - zeta**2)) / (zeta * wn)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_an_output_that_does_not_move_counts_its_excursion_either_way(sign):
    """A pulse sign·A·t·e^(−t/τ) returns to where it was: no direction, so its overshoot is
    its peak A·τ/e (at t = τ) of the commanded step, whichever way it swings."""
    a, tau, step = 500.0, 0.01, 100.0
    t = np.arange(0.0, 0.3 + DT / 2, DT)
    y = 7.0 + sign * a * t * np.exp(-t / tau)
    peak = a * tau / math.e
    assert overshoot_pct(y, float(y[-1]), step) == pytest.approx(100 * peak / step, rel=1e-6)
    assert normalized_ise(t, y, float(y[-1]), step) == pytest.approx(
        a**2 * tau**3 / 4 / step**2, rel=1e-4
    )
    assert peak_deviation(y) == pytest.approx(peak, rel=1e-6)


def test_frequency_extremes_rocof_and_peak():
    a, w = 0.05, 2 * math.pi * 3.0
    t = np.arange(0.0, 1.0, 1e-5)
    f = np.stack([60.0 + a * np.sin(w * t), 60.0 + 0.5 * a * np.cos(w * t)])
    nadir, zenith = frequency_extremes(f)
    assert nadir == pytest.approx(60 - a, abs=1e-9)
    assert zenith == pytest.approx(60 + a, abs=1e-9)
    # the change over T = 100 ms: 2a·|sin(ωT/2)|/T at its largest
    expected = 2 * a * abs(math.sin(w * ROCOF_WINDOW_S / 2)) / ROCOF_WINDOW_S
    assert rocof(t, f) == pytest.approx(expected, rel=1e-6)
    # a short window approaches the derivative's amplitude aω
    assert rocof(t, f, window_s=1e-4) == pytest.approx(a * w, rel=1e-4)
    assert peak_deviation(f[0]) == pytest.approx(a, rel=1e-9)


def test_reference_steps_commanded_else_predicted_floored_at_the_rating():
    outs = ["G1.p_w", "G1.q_var", "G2.p_w", "G2.q_var", "G1.f_hz", "G2.v_ll_v"]
    ratings = {"G1": 2e4, "G2": 1e4}
    change = {"G1.p_w": -300.0, "G1.q_var": 50.0, "G2.p_w": 900.0, "G2.q_var": -500.0}
    # a P step commanded (1 kW): every P output against it; no Q step: the predicted change,
    # at least 1 % of the rating
    steps = reference_steps(outs, {"p_w": 1000.0, "q_var": 0.0}, change, ratings)
    assert steps == {
        "G1.p_w": 1000.0,
        "G2.p_w": 1000.0,
        "G1.q_var": RATING_FLOOR * 2e4,
        "G2.q_var": 500.0,
    }


def _two_inverters():
    """Two inverters' analytic responses after an event at t = 0: P and Q first- or
    second-order, f sinusoidal decaying, V a dip."""
    t = np.arange(0.0, 1.0 + DT / 2, DT)
    p1 = 1e4 + 400.0 * (1 - np.exp(-t / 0.02))  # settles at 0.02·ln(400/(0.02·1000))
    p2 = 8e3 + 600.0 * (1 - _second_order_error(0.3, 80.0, t))
    q1 = 3e3 - 200.0 * (1 - _second_order_error(0.5, 120.0, t))
    q2 = 2e3 + 300.0 * (1 - np.exp(-t / 0.05))
    f1 = 60.0 + 0.05 * np.exp(-5.0 * t) * np.sin(2 * math.pi * 3.0 * t)
    f2 = 60.0 - 0.02 * (1 - np.exp(-t / 0.03))
    v1 = 480.0 - 2.4 * (1 - np.exp(-t / 0.01))
    v2 = 478.0 - 4.8 * (t / 0.02) * np.exp(1.0 - t / 0.02)  # a 4.8 V dip at t = 20 ms
    outs = {
        "A.p_w": p1,
        "A.q_var": q1,
        "A.f_hz": f1,
        "A.v_ll_v": v1,
        "B.p_w": p2,
        "B.q_var": q2,
        "B.f_hz": f2,
        "B.v_ll_v": v2,
    }
    return t, outs


def test_response_metrics_name_the_worst_output_of_each_metric():
    t, outs = _two_inverters()
    steps = {"A.p_w": 1000.0, "B.p_w": 1000.0, "A.q_var": 500.0, "B.q_var": 500.0}
    m = response_metrics(
        t, outs, steps=steps, i_event=0, i_first=0, f_nominal_hz=60.0, v_nominal_v=480.0
    )
    s = m.summary()
    # P: A first order (τ = 20 ms, move 400 of Δ = 1000), B second order (ζ = 0.3, 600 of Δ)
    ts_a = 0.02 * math.log(400.0 / (SETTLE_BAND * 1000.0))
    assert m.settling_time_s["A.p_w"] == pytest.approx(ts_a, abs=2 * DT)
    os_b = 600.0 * math.exp(-math.pi * 0.3 / math.sqrt(1 - 0.09)) / 1000.0 * 100
    assert m.overshoot_pct["B.p_w"] == pytest.approx(os_b, rel=1e-4)
    assert s["p_overshoot_pct"] == m.overshoot_pct["B.p_w"]
    assert s["p_overshoot_output"] == "B.p_w"
    assert s["p_settling_output"] == "B.p_w"  # ζ = 0.3 at 80 rad/s: ~150 ms against 60 ms
    ise_a = (400.0 / 1000.0) ** 2 * 0.02 / 2
    ise_b = (600.0 / 1000.0) ** 2 * (1 + 4 * 0.09) / (4 * 0.3 * 80.0)
    assert m.ise_s["A.p_w"] == pytest.approx(ise_a, rel=1e-4)
    assert m.ise_s["B.p_w"] == pytest.approx(ise_b, rel=1e-4)
    assert s["p_ise_sum_s"] == pytest.approx(ise_a + ise_b, rel=1e-4)
    assert (s["p_ise_output"], s["p_ise_s"]) == ("B.p_w", m.ise_s["B.p_w"])
    # Q: B first order τ = 50 ms, 300 of Δ = 500, settles last
    ts_qb = 0.05 * math.log(300.0 / (SETTLE_BAND * 500.0))
    assert s["q_settling_output"] == "B.q_var"
    assert s["q_settling_s"] == pytest.approx(ts_qb, abs=2 * DT)
    assert s["q_overshoot_output"] == "A.q_var"
    os_qa = 200.0 * math.exp(-math.pi * 0.5 / math.sqrt(0.75)) / 500.0 * 100
    assert s["q_overshoot_pct"] == pytest.approx(os_qa, rel=1e-4)
    # f: A's damped sine peaks at t* = atan(ω/5)/ω (34 mHz), B's lag at 20 mHz
    w = 2 * math.pi * 3.0
    t_star = math.atan(w / 5.0) / w
    peak_a = 0.05 * math.exp(-5.0 * t_star) * math.sin(w * t_star)
    assert (s["f_peak_output"], s["f_peak_mhz"]) == ("A.f_hz", pytest.approx(1e3 * peak_a))
    assert m.f_peak_mhz["B.f_hz"] == pytest.approx(20.0, rel=1e-9)
    # B settles into ±10 mHz of its end at 0.03·ln 2; A last leaves it much later
    assert m.settling_time_s["B.f_hz"] == pytest.approx(0.03 * math.log(2.0), abs=2 * DT)
    f1, final = outs["A.f_hz"], float(outs["A.f_hz"][-1])
    k = np.flatnonzero(np.abs(f1 - final) > F_BAND_HZ)[-1]
    sign = np.sign(f1[k] - final)
    crossing = scipy.optimize.brentq(
        lambda x: 0.05 * math.exp(-5.0 * x) * math.sin(w * x) + 60.0 - final - sign * F_BAND_HZ,
        t[k],
        t[k + 1],
    )
    assert s["f_settling_output"] == "A.f_hz"
    assert s["f_settling_s"] == pytest.approx(crossing, abs=1.5 * DT)
    # B's RoCoF: its largest 100 ms change is the first, 0.02·(1 − e^(−T/0.03))/T
    rocof_b = 0.02 * (1 - math.exp(-ROCOF_WINDOW_S / 0.03)) / ROCOF_WINDOW_S
    assert m.rocof_hz_s["B.f_hz"] == pytest.approx(rocof_b, rel=1e-6)
    assert s["rocof_hz_s"] == max(m.rocof_hz_s.values())
    # V: A dips 2.4 V, B 4.8 V: 1 % of 480 V
    assert m.v_deviation_pct["A.v_ll_v"] == pytest.approx(0.5, rel=1e-6)
    assert (s["v_deviation_output"], s["v_deviation_pct"]) == ("B.v_ll_v", pytest.approx(1.0))
    # the record lists every output's figures and the definitions
    rec = m.to_dict()
    assert rec["outputs"]["A.q_var"]["reference_step"] == 500.0
    assert rec["outputs"]["B.f_hz"]["f_peak_mhz"] == pytest.approx(20.0)
    assert set(rec["outputs"]) == set(outs)
    assert rec["definitions"]["settle_band"] == SETTLE_BAND
