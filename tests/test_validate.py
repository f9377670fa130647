"""Mode identification (matrix pencil) and the validation verdict."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest
from netgen import random_network_doc, to_toml

from droopdesign.config import SimulationSpec, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.model import operating_point, system_from_config
from droopdesign.simulate import get_simulator
from droopdesign.validate import matrix_pencil, validate_run

ROOT = Path(__file__).resolve().parents[1]
PAPER_STEPS = (EventSpec(0.5, "p_step_rel", "DG2", 0.10), EventSpec(0.5, "q_step_rel", "DG3", 0.10))


def test_pencil_recovers_known_modes_from_noisy_signals():
    dt = 1e-3
    t = np.arange(500) * dt
    lam = np.array([-36.5 + 132j, -36.8 + 73.2j, -91.8 + 0j, -5.0 + 20j])
    rng = np.random.default_rng(0)
    sig = []
    for _ in range(5):
        c = rng.standard_normal(4) + 1j * rng.standard_normal(4)
        sig.append(np.real(np.exp(np.outer(t, lam)) @ c))
    sig = np.array(sig)
    sig += 1e-3 * np.std(sig) * rng.standard_normal(sig.shape)
    ident = matrix_pencil(sig, dt, order=7)
    expected = np.concatenate([lam, np.conj(lam[[0, 1, 3]])])
    for z in expected:
        assert np.min(np.abs(ident.eigenvalues - z)) < 0.01 * abs(z), (z, ident.eigenvalues)


def _paper(case: str):
    doc = tomllib.loads((ROOT / "configs" / f"{case}.toml").read_text())
    cfg = parse_config(to_toml(doc))
    system = system_from_config(cfg)
    return cfg, system, operating_point(system)


@pytest.mark.parametrize("setpoint", ["step", "filtered"])
@pytest.mark.parametrize("case", ["paper_case1", "paper_case2"])
def test_paper_scenario_passes_and_modes_match_a(case, setpoint):
    cfg, system, op = _paper(case)
    cfg = dataclasses.replace(cfg, setpoint=setpoint)
    scenario = SimulationSpec(t_end_s=1.0, dt_s=5e-4, events=PAPER_STEPS, rtol=1e-10, atol=1e-9)
    res = get_simulator("phasor", "cvodes").run(cfg, system, op, scenario)
    v = validate_run(cfg, system, op, scenario, res)
    assert v.passed, v.reasons
    assert max(v.equilibrium_error.values()) < 1e-4  # settles on the predicted equilibrium
    strong = [m for m in v.identified_modes if m["well_excited"]]
    for m in strong:  # the dominant identified modes are eigenvalues of A, to 5 %
        assert m["rel_error"] < 0.05, m
    # the well-excited oscillatory pair of case I/II: −36.8 ± 73.2j
    assert any(abs(complex(m["re"], abs(m["im"])) - complex(-36.9, 73.1)) < 1.5 for m in strong)
    # a step that passes the low-pass ("filtered") excites its real modes too; under the paper's
    # law the measured powers are continuous at the step and the oscillatory pair dominates
    assert len(strong) >= (3 if setpoint == "filtered" else 2)
    assert all(0.0 <= ts < 0.5 for ts in v.settling_time_s.values())
    assert max(v.settling_time_s.values()) > 0.01  # the steps are resolved, not instantaneous


def test_unstable_design_fails_without_exception():
    doc = random_network_doc(np.random.default_rng(14), "dispatch")
    doc["droop"] = {"kp": 0.1, "kv": 0.028, "wf": 75.4}
    for inv in doc["inverters"]:
        for k in ("kp", "kv", "wf"):
            inv.pop(k)
    cfg = parse_config(to_toml(doc))
    system = system_from_config(cfg)
    op = operating_point(system)
    scenario = SimulationSpec(
        t_end_s=0.5, dt_s=1e-3, events=(EventSpec(0.05, "p_step_rel", "G0", 0.05),)
    )
    res = get_simulator("phasor", "cvodes").run(cfg, system, op, scenario)
    v = validate_run(cfg, system, op, scenario, res)
    assert not v.passed and v.reasons
    assert v.to_dict()["verdict"] == "fail"


def test_run_too_short_to_settle_fails():
    cfg, system, op = _paper("paper_case1")
    scenario = SimulationSpec(t_end_s=0.53, dt_s=5e-4, events=PAPER_STEPS)
    res = get_simulator("phasor", "scipy").run(cfg, system, op, scenario)
    v = validate_run(cfg, system, op, scenario, res)
    assert not v.passed and not v.settled
    assert any("not settled" in r for r in v.reasons)


def test_single_inverter_and_no_event_runs_pass():
    """Outputs that barely move carry only solver noise: they must not fail the verdict."""
    doc = {
        "system": {"name": "one", "frequency_hz": 60.0, "voltage_v": 480.0},
        "model": {"fidelity": "quasi_static"},
        "droop": {"kp": 5e-4, "kv": 5e-4, "wf": 75.4},
        "buses": [{"name": "a", "load": {"p_w": 8000.0, "q_var": 3000.0}}],
        "inverters": [{"name": "G", "bus": "a", "p_w": 8000.0, "q_var": 3000.0}],
    }
    cfg = parse_config(to_toml(doc))
    system = system_from_config(cfg)
    op = operating_point(system)
    for events in ((EventSpec(0.1, "p_step_rel", "G", 0.1),), ()):
        scenario = SimulationSpec(t_end_s=0.5, dt_s=5e-4, events=events)
        res = get_simulator("phasor", "cvodes").run(cfg, system, op, scenario)
        v = validate_run(cfg, system, op, scenario, res)
        assert v.passed, (events, v.reasons)


def test_islanding_trip_is_reported_as_such():
    doc = {
        "system": {"name": "two", "frequency_hz": 60.0, "voltage_v": 480.0},
        "model": {"fidelity": "quasi_static"},
        "droop": {"kp": 5e-4, "kv": 5e-4, "wf": 75.4},
        "buses": [
            {"name": "a", "load": {"p_w": 5000.0, "q_var": 1000.0}},
            {"name": "b", "load": {"p_w": 6000.0, "q_var": 2000.0}},
        ],
        "lines": [{"from": "a", "to": "b", "r_ohm": 0.5, "x_ohm": 1.0}],
        "inverters": [
            {"name": "A", "bus": "a", "p_w": 5600.0, "q_var": 1600.0},
            {"name": "B", "bus": "b", "p_w": 5400.0, "q_var": 1400.0},
        ],
        "operating_point": {"mode": "droop"},
    }
    cfg = parse_config(to_toml(doc))
    system = system_from_config(cfg)
    op = operating_point(system)
    scenario = SimulationSpec(t_end_s=0.4, dt_s=1e-3, events=(EventSpec(0.1, "trip", "a-b", 1.0),))
    res = get_simulator("phasor", "cvodes").run(cfg, system, op, scenario)
    assert res.status == "ok"
    v = validate_run(cfg, system, op, scenario, res)
    assert not v.passed and "2 islands" in v.reasons[0]


def _network_events_case():
    """Case I with a P step, then a load step and a line trip that keep the network connected."""
    cfg, system, op = _paper("paper_case1")
    events = (
        EventSpec(0.1, "p_step_rel", "DG2", 0.05),
        EventSpec(0.4, "load_scale", "2", 1.2),
        EventSpec(0.7, "trip", cfg.lines[0].name, 0.0),
    )
    return cfg, system, op, events


@pytest.mark.parametrize(
    ("backend", "fidelity", "measurement", "epll"),
    [
        ("phasor", "dynamic_network", "lowpass", None),
        ("emt", "dynamic_network", "lowpass", None),
        # a stable E-PLL (the paper's k1 = ωn = 200 is unstable on case I)
        ("phasor", "dynamic_network_epll", "lowpass", 300.0),
        ("emt", "dynamic_network", "epll", 300.0),
    ],
)
def test_network_events_are_judged_on_the_post_event_dynamic_network(
    backend, fidelity, measurement, epll
):
    """The settled state after a load step and a trip equals the dynamic level's equilibrium
    of the post-event network, and the identified modes are eigenvalues of its A."""
    cfg, system, op, events = _network_events_case()
    sc = SimulationSpec(
        backend=backend,
        fidelity=fidelity,
        measurement=measurement,
        t_end_s=1.3,
        dt_s=2e-4,
        events=events,
        rtol=1e-9,
        atol=1e-7,
    )
    if epll is not None:
        sc = dataclasses.replace(sc, epll=dataclasses.replace(sc.epll, k1=epll, wn_rad_s=epll))
    res = get_simulator(backend, "cvodes").run(cfg, system, op, sc)
    v = validate_run(cfg, system, op, sc, res)
    level = "dynamic_network_epll" if epll is not None else "dynamic_network"
    assert v.model_level == level
    assert v.passed, v.reasons
    assert max(v.equilibrium_error.values()) < 0.01
    assert any(m["well_excited"] and m["rel_error"] < 0.05 for m in v.identified_modes)


def test_pencil_at_two_orders_from_one_factorization():
    """The verdict's stabilization check identifies at two orders from one QR and SVD: both
    orders find the true poles, which do not move between the orders (a spurious pole of the
    noise does)."""
    from droopdesign.validate.pencil import matrix_pencil_orders

    t = np.arange(600) * 1e-3
    rng = np.random.default_rng(5)
    sig = np.vstack(
        [
            np.exp(-20 * t) * np.cos(90 * t + k)
            + 0.3 * np.exp(-45 * t)
            + 1e-4 * rng.standard_normal(t.size)
            for k in range(3)
        ]
    )
    low, high = matrix_pencil_orders(sig, 1e-3, (4, 7))
    assert low.eigenvalues.size == 4 and high.eigenvalues.size == 7
    for true in (complex(-20, 90), complex(-20, -90), complex(-45, 0)):
        for ident in (low, high):
            assert np.min(np.abs(ident.eigenvalues - true)) < 0.05 * abs(true)
    strong = low.eigenvalues[low.energy > 0.05]
    assert all(np.min(np.abs(high.eigenvalues - lam)) < 1e-2 * abs(lam) for lam in strong)
