"""The verdict cannot be fooled by its own identification (issue 14, item 4): a response that
grows is always failed with ``unstable: grows`` and its growth rate, read from the envelope
and checked against the known rate of synthetic signals; poles outside the resolved band or
without a counterpart in the response are never strong; ``order_consistent`` (not
``stable``) names the stabilization check."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest
from netgen import to_toml

from droopdesign.config import SimulationSpec, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.model import operating_point, system_from_config
from droopdesign.pipeline import run_simulation
from droopdesign.simulate import get_simulator
from droopdesign.validate import validate_run
from droopdesign.validate.growth import envelope_growth
from droopdesign.validate.pencil import explained_shares

ROOT = Path(__file__).resolve().parents[1]
STEPS = (EventSpec(0.5, "p_step_rel", "DG2", 0.10), EventSpec(0.5, "q_step_rel", "DG3", 0.10))
SIGMA, OMEGA = 9.5, 150.2  # the issue's EMT growth of case I with the E-PLLs (1/s, rad/s)
HF = 2007.0  # rad/s: the frequency of the pole the old verdict named as the dominant mode


def _synthetic(t: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """A mode exp(σt)·cos(ωt) of amplitude 0.1 at t = 0.5 s, a constant high-frequency
    component of 5e-3 and white noise of 1e-3 (at σ = 25 the mode rises out of them only in
    the last 0.1 s)."""
    y = 0.1 * np.exp(sigma * (t - 0.5)) * np.cos(OMEGA * t + 0.3)
    y += 5e-3 * np.cos(HF * t) + 1e-3 * rng.standard_normal(t.size)
    return y


@pytest.mark.parametrize("sigma", [SIGMA, 4.0, 25.0])
def test_envelope_growth_rate_of_a_noisy_growing_signal(sigma):
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 0.5, 1e-4)
    y = _synthetic(t, sigma, rng)
    g = envelope_growth(t, {"y": y}, 0.0, {"y": 1e-2}, 1.0 / 0.5)
    assert g is not None and g.signal == "y"
    # the envelope's slope is the mode's rate once it dominates the constant parts
    assert g.rate_1_s == pytest.approx(sigma, rel=0.25)


def test_envelope_growth_is_none_for_decay_noise_and_steps():
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 0.5, 1e-4)
    decaying = _synthetic(t, -9.5, rng) * np.exp(-9.5 * 0.5)
    step = 1.0 - np.exp(-30 * t) * np.cos(73 * t) + 1e-3 * rng.standard_normal(t.size)
    flat = 5e-3 * np.cos(HF * t) + 1e-3 * rng.standard_normal(t.size)
    sig = {"decaying": decaying, "step": step, "flat": flat}
    assert envelope_growth(t, sig, 0.0, dict.fromkeys(sig, 1e-2), 2.0) is None
    # a growth below the visible floor is not reported either
    tiny = {"tiny": 1e-6 * np.exp(SIGMA * t) * np.cos(OMEGA * t)}
    assert envelope_growth(t, tiny, 0.0, {"tiny": 1e-3}, 2.0) is None


def test_a_cancelling_pole_pair_explains_nothing_alone():
    t = np.arange(600) * 1e-3
    y = np.exp(-20 * t) * np.cos(100 * t)
    lam = np.array([-20 + 100j, -20 - 100j, 116 + 2007j, 116 - 2007j])
    share = explained_shares(y, 1e-3, lam)
    assert share[0] > 0.99 and share[2] < 0.01


def _near(mode: dict, lam: complex) -> bool:
    return abs(complex(mode["re"], abs(mode["im"])) - lam) < 0.05 * abs(lam)


def test_the_issues_growing_emt_pair_is_the_strong_mode():
    # issue 14's case: case I's EMT run with the paper's single-phase E-PLLs and A0 at the
    # phase peak grows; its growing pair (+10.7 ± 150.7j, alone 97 % of the response) was
    # identified but not strong, because the pencil's least squares lost the energy of every
    # column next to the |z|^n-large ones of fast spurious growing poles
    text = (ROOT / "configs" / "paper_case1.toml").read_text()
    old = "a0_v = 678.8225099390856"
    assert old in text
    run = run_simulation(parse_config(text.replace(old, "a0_v = 391.9183588")))
    v = run.verdict
    assert not v.passed and v.growth is not None
    strong = [m for m in v.identified_modes if m["strong"]]
    assert strong and _near(strong[0], complex(v.growth.rate_1_s, 150.7)), strong[:2]
    # it is the pole A predicts (A's E-PLL level: its nearest eigenvalue, within 2 %)
    lam_a = complex(strong[0]["nearest_re"], abs(strong[0]["nearest_im"]))
    assert _near(strong[0], lam_a) and lam_a.real > 0


@pytest.fixture(scope="module")
def paper_run():
    doc = tomllib.loads((ROOT / "configs" / "paper_case1.toml").read_text())
    cfg = parse_config(to_toml(doc))
    system = system_from_config(cfg)
    op = operating_point(system)
    sc = SimulationSpec(t_end_s=1.0, dt_s=2e-4, events=STEPS, rtol=1e-10, atol=1e-9)
    return cfg, system, op, sc, get_simulator("phasor", "cvodes").run(cfg, system, op, sc)


def test_a_growing_response_is_always_named_with_its_rate(paper_run):
    cfg, system, op, sc, res = paper_run
    clean = validate_run(cfg, system, op, sc, res)
    assert clean.passed and clean.growth is None, clean.reasons
    assert all("stable" not in m and "order_consistent" in m for m in clean.identified_modes)
    # the same run with a growing oscillation, a high-frequency component and noise added
    rng = np.random.default_rng(3)
    t = res.t_s
    after = np.clip(t - 0.5, 0.0, None)
    outputs = dict(res.outputs)
    for k in [k for k in outputs if k.endswith(".p_w") and k.startswith("DG")]:
        size = 20.0  # W, against steps of ~1.4 kW
        add = size * (np.exp(SIGMA * after) * np.cos(OMEGA * after) - 1.0) * (t > 0.5)
        add += size * (np.cos(HF * t) + 0.2 * rng.standard_normal(t.size))
        outputs[k] = outputs[k] + add
    grown = dataclasses.replace(res, outputs=outputs)
    v = validate_run(cfg, system, op, sc, grown)
    assert not v.passed
    assert v.reasons[0].startswith("unstable: grows at +")
    assert v.growth is not None and v.growth.rate_1_s == pytest.approx(SIGMA, rel=0.25)
    assert v.to_dict()["growth"]["rate_1_s"] == v.growth.rate_1_s
    # no pole outside the resolved band, nor one that explains nothing, is a strong mode
    for m in v.identified_modes:
        if m["strong"]:
            assert m["in_band"] and m["explained_share"] >= 0.5 * v.tolerances.mode_energy
        if abs(m["im"]) > 0.9 * HF:
            assert not m["strong"], m
    # the growing pair itself is found and strong: its energy is not lost to the pencil's
    # least squares (whose columns of growing poles are |z|^n larger than the others')
    grow = [
        m
        for m in v.identified_modes
        if abs(complex(m["re"], abs(m["im"])) - (SIGMA + OMEGA * 1j)) < 0.05 * OMEGA
    ]
    assert grow and all(m["strong"] for m in grow), grow
    # a growing identified mode is never shown as consistent-and-stable: the key is gone
    assert all("stable" not in m for m in v.identified_modes)


def test_a_diverged_run_reports_its_growth(paper_run):
    cfg, system, op, sc, res = paper_run
    t = res.t_s
    keep = t <= 0.9
    after = np.clip(t[keep] - 0.5, 0.0, None)
    outputs = {k: np.asarray(y)[keep] for k, y in res.outputs.items()}
    for k in [k for k in outputs if k.endswith(".p_w") and k.startswith("DG")]:
        outputs[k] = outputs[k] + 50.0 * np.exp(20.0 * after) * np.sin(OMEGA * after)
    cut = dataclasses.replace(
        res,
        status="diverged",
        message="voltage out of range",
        t_s=t[keep],
        outputs=outputs,
        states=np.asarray(res.states)[keep],
    )
    v = validate_run(cfg, system, op, sc, cut)
    assert not v.passed and v.reasons[0].startswith("unstable: grows at +")
    assert v.growth.rate_1_s == pytest.approx(20.0, rel=0.25)
    assert any(r.startswith("simulation diverged") for r in v.reasons)


def test_a_remote_outputs_slow_onset_is_judged_at_the_disturbances_scale():
    """The growth test's visible excursion of an output is the settling band of the largest
    predicted step of its quantity, not of its own (near-zero) step: a remote inverter whose P
    barely moves in steady state rises from 1e-8 W to a few W after a step elsewhere, the onset
    of its transient, which is no growth of the run (a 100-inverter feeder read it as
    'grows at +60.8 1/s' while A has every mode stable)."""
    from droopdesign.validate.growth import envelope_growth
    from droopdesign.validate.verdict import Tolerances, _Response, _visible

    t = np.linspace(0.0, 0.6, 1201)
    t_event = 0.1
    tau = np.clip(t - t_event, 0.0, None)
    # a local output: a 1 kW step that settles; a remote one: the slow onset of a 3 W transient
    local = 1000.0 * (1 - np.exp(-tau / 0.02))
    remote = 3.0 * (tau / 0.5) ** 6
    outputs = ["G0.p_w", "G78.p_w"]
    resp = _Response(refs={"G0.p_w": 1000.0, "G78.p_w": 1e-3}, floors=dict.fromkeys(outputs, 1e-6))
    tol = Tolerances()
    visible = _visible(outputs, resp, tol)
    assert visible["G78.p_w"] == pytest.approx(tol.settle_band * 1000.0 + 1e-6)
    signals = {"G0.p_w": local, "G78.p_w": remote}
    own = {k: tol.settle_band * resp.refs[k] + 1e-6 for k in outputs}
    # judged by its own step the onset reads as growth; at the disturbance's scale it does not
    assert envelope_growth(t, signals, t_event, own, 1.0) is not None
    assert envelope_growth(t, signals, t_event, visible, 1.0) is None
    # a real instability of that output still grows into visibility and is reported
    grows = 0.5 * np.exp(12.0 * tau) * np.sin(150.0 * tau)
    found = envelope_growth(t, {"G0.p_w": local, "G78.p_w": grows}, t_event, visible, 1.0)
    assert found is not None and found.signal == "G78.p_w"
    assert found.rate_1_s == pytest.approx(12.0, rel=0.25)
