"""The phasor backend at the dynamic_network_epll fidelity: two right-hand sides and solvers,
expm of the level's A, the post-event equilibrium, and agreement with the EMT E-PLL run."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from droopdesign.config import SimulationSpec, load_config, parse_config
from droopdesign.config.types import EpllSpec, EventSpec
from droopdesign.errors import ConfigError
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.dynamic_epll import build_epll_model
from droopdesign.simulate import get_simulator
from droopdesign.validate import validate_run

sys.path.insert(0, str(Path(__file__).resolve().parent))
from netgen import to_toml  # noqa: E402
from refmodel import central_jacobian, match  # noqa: E402
from test_phasor_dynamic import NET_EVENTS, post_event_config, post_event_system  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STEPS = (EventSpec(0.5, "p_step_rel", "DG2", 0.10), EventSpec(0.5, "q_step_rel", "DG3", 0.10))
LEVEL = "dynamic_network_epll"
#: The paper's E-PLL with k1 = ωn = 300 rad/s: the level is stable (−16.5 ± 168.6j dominant).
STABLE_EPLL = EpllSpec(a0_v=480.0 * np.sqrt(2.0), k1=300.0, xi=0.85, wn_rad_s=300.0)


@pytest.fixture(scope="module")
def paper():
    cfg = load_config(ROOT / "configs" / "paper_case1.toml")
    system = system_from_config(cfg)
    return cfg, system, operating_point(system)


def test_casadi_rhs_equals_the_numpy_rhs(paper):
    """The phasor backend's SX right-hand side (the composition of the E-PLL components,
    cvodes path) and `EpllModel.rhs` (written separately in the level's model) agree at random
    states; at the locked equilibrium both vanish. (On every post-event segment the backend's
    casadi form equals the composition's numpy one: tests/test_composed_phasor.py.)"""
    from composedref import phasor_rhs_against_level

    cfg, system, _ = paper
    em = build_epll_model(cfg, system, epll=cfg.simulation.epll)
    for seed in (5, 6, 7):
        got, want = phasor_rhs_against_level(em, cfg, system, LEVEL, cfg.simulation.epll, seed)
        assert np.max(np.abs(got - want)) <= 1e-9 * np.max(np.abs(want))
    from droopdesign.model.compose import compose
    from droopdesign.model.presets import composition, level_preset

    comp = composition(level_preset(LEVEL, cfg, cfg.simulation.epll), cfg, epll=cfg.simulation.epll)
    model = compose(comp, cfg, system)
    x, par, rhs = model.casadi_rhs(ca.SX)
    f0 = np.asarray(ca.Function("f", [x, par], [rhs])(model.x0, model.param_vector()))
    x0 = np.asarray(em.x0)
    assert np.max(np.abs(f0)) < 1e-8 * np.max(np.abs(em.state_matrix() @ np.maximum(x0, 1.0)))


def test_cvodes_and_scipy_agree_through_a_load_step_and_a_trip(paper):
    cfg = paper[0]
    events = (EventSpec(0.05, "p_step_rel", "DG2", 0.1), *NET_EVENTS)
    sc = SimulationSpec(
        fidelity=LEVEL,
        t_end_s=0.4,
        dt_s=5e-4,
        rtol=1e-12,
        atol=1e-10,
        events=events,
        epll=cfg.simulation.epll,
    )
    a = get_simulator("phasor", "cvodes").run(*paper, sc)
    b = get_simulator("phasor", "scipy").run(*paper, sc)
    assert a.status == b.status == "ok"
    assert a.backend.endswith(f"({LEVEL})")
    assert {"DG1.epll_f_hz", "DG1.epll_v_amp_v", "DG1.p_w", "load@2.q_var"} <= set(a.outputs)
    for name in a.outputs:
        dev = np.max(np.abs(a.outputs[name] - b.outputs[name])) / np.ptp(b.outputs[name])
        assert dev <= 1e-6, (name, dev)


def test_small_perturbation_follows_expm(paper):
    cfg, system, op = paper
    em = build_epll_model(cfg, system, epll=cfg.simulation.epll)
    a = em.state_matrix()
    x0 = np.asarray(em.x0)
    rng = np.random.default_rng(3)
    # small enough that the quadratic terms stay well below 1e-3 (they are 1.7e-3 at 1e-7,
    # 1.7e-2 at 1e-6: the deviation from expm scales with the perturbation, it is nonlinear)
    dx0 = 3e-8 * rng.standard_normal(x0.size) * np.maximum(np.abs(x0), 1.0)
    sc = SimulationSpec(
        fidelity=LEVEL, t_end_s=0.3, dt_s=1e-3, rtol=1e-11, atol=1e-11, epll=cfg.simulation.epll
    )
    res = get_simulator("phasor", "cvodes").run(cfg, system, op, sc, initial_state=x0 + dx0)
    assert res.status == "ok", res.message
    lin = np.stack([expm(a * t) @ dx0 for t in res.t_s[::15]])
    dev = res.states[::15] - x0
    scale = np.max(np.abs(lin), axis=0)
    # the paper's E-PLL makes the level unstable (+8.15 1/s): the perturbation grows ~11×,
    # still linear
    assert np.max(scale / np.abs(dx0).clip(1e-300)) > 3.0
    assert np.max(np.abs(dev - lin) / scale) < 1e-3


def test_settles_to_the_equilibrium_of_the_post_event_network(paper):
    """With a stable E-PLL (k1 = ωn = 300) the run settles after a load step and a trip at the
    locked equilibrium of the level's model built on the post-event network."""
    cfg, system, op = paper
    sc = SimulationSpec(
        fidelity=LEVEL,
        t_end_s=1.5,
        dt_s=1e-3,
        rtol=1e-11,
        atol=1e-9,
        events=NET_EVENTS,
        epll=STABLE_EPLL,
    )
    res = get_simulator("phasor", "cvodes").run(cfg, system, op, sc)
    assert res.status == "ok", res.message
    em0 = build_epll_model(cfg, system, epll=STABLE_EPLL)
    new_cfg = post_event_config(cfg, {"2": 1.3}, {"1-2"})
    new = build_epll_model(new_cfg, post_event_system(system, em0.op, new_cfg), epll=STABLE_EPLL)
    for i, name in enumerate(system.network.inverter_names):
        want = {
            "p_w": new.op.p_w[i],
            "q_var": new.op.q_var[i],
            "v_ll_v": abs(new.op.e[i]),
            "f_hz": new.op.omega_rad_s / (2 * np.pi),
            "epll_f_hz": new.op.omega_rad_s / (2 * np.pi),
            "epll_v_amp_v": np.sqrt(2.0) * new.x0[new.n_base + 6 * i],
        }
        for q, value in want.items():
            y = res.outputs[f"{name}.{q}"]
            step = abs(value - y[0])
            assert step > 1e-5 * abs(value), (name, q)
            assert abs(y[-1] - value) <= 1e-5 * step + 1e-12 * abs(value), (name, q)
    # the E-PLL amplitudes (rotation-invariant) of both E-PLLs, and no ripple left
    x_end = res.states[-1]
    nb, n = em0.n_base, system.n
    for j in (0, 3):
        got = x_end[nb + j : nb + 6 * n : 6]
        want = np.asarray(new.x0)[new.n_base + j : new.n_base + 6 * n : 6]
        np.testing.assert_allclose(got, want, rtol=1e-7)
    assert np.max(np.abs(x_end[nb + 6 * n :])) < 1e-6 * np.max(np.abs(x_end[nb : nb + 6 * n]))


def _growth(t: np.ndarray, y: np.ndarray, t0: float, period: float, count: int) -> float:
    """Growth rate (1/s) of an oscillation's envelope: slope of log peak-to-peak over
    `count` consecutive windows of two periods from `t0`."""
    starts = t0 + 2 * period * np.arange(count)
    amp = [np.log(np.ptp(y[(t >= a) & (t < a + 2 * period)])) for a in starts]
    return float(np.polyfit(starts + period, amp, 1)[0])


def test_follows_the_emt_epll_run_of_the_paper_step(paper):
    """The paper's case I and step with the paper's E-PLL, against EMT (measurement = epll).

    docs/epll_model.md: the level's dominant mode is +8.15 + 151.48j where EMT's is
    +9.27 + 150.30j (|Δλ| = 1.63 1/s, Re Δλ = 1.12 1/s: the unmodelled ripple of P_m, Q_m);
    both grow. Over a window T after the step, modes e^{λt} and e^{λ't} differ by at most
    |Δλ|·T of their amplitude, so for T = 50 ms every output follows EMT within |Δλ|·T = 8 %
    of its range (measured ≤ 3.9 %). Later the runs part at the rate Re Δλ: over 0.6–0.93 s
    the envelopes grow at 9.5 (phasor) and 10.7 1/s (EMT; the doc identifies +10.4 1/s for
    this large step, nonlinear), 1.2 1/s apart. Measured (and run here) with the step passing
    the low-pass ([droop] setpoint = "filtered"): under the paper's law the jump of Δω, |E| at
    the step also excites the E-PLLs' lock transient, which the bound does not count (DG1's
    |V|, which barely moves, then parts by 8.3 % of its range against the 8.1 % bound)."""
    cfg = dataclasses.replace(paper[0], setpoint="filtered")
    paper = (cfg, *paper[1:])
    kw = {
        "t_end_s": 1.0,
        "dt_s": 2e-4,
        "rtol": 1e-10,
        "atol": 1e-8,
        "events": STEPS,
        "epll": cfg.simulation.epll,
    }
    ph = get_simulator("phasor", "cvodes").run(*paper, SimulationSpec(fidelity=LEVEL, **kw))
    emt = get_simulator("emt", "cvodes").run(
        *paper, SimulationSpec(backend="emt", measurement="epll", **kw)
    )
    assert ph.status == emt.status == "ok"
    t = ph.t_s
    np.testing.assert_array_equal(t, emt.t_s)
    d_lambda, window = abs((8.15 + 151.48j) - (9.27 + 150.30j)), 0.05
    early = (t >= 0.5) & (t <= 0.5 + window)
    names = [k for k in emt.outputs if not k.startswith("load")]
    assert {"DG1.epll_f_hz", "DG3.epll_v_amp_v"} <= set(names)
    for name in names:
        a, b = ph.outputs[name][early], emt.outputs[name][early]
        assert np.max(np.abs(a - b)) <= d_lambda * window * np.ptp(b), name
    # before the step both sit at the same equilibrium (the E-PLLs locked, no ripple)
    before = t < 0.5
    for name in ("DG1.p_w", "DG2.q_var", "DG1.epll_v_amp_v"):
        ref = abs(emt.outputs[name][0])
        assert np.max(np.abs(ph.outputs[name][before] - emt.outputs[name][before])) < 1e-6 * ref
    # the growing oscillation: both grow, the level Re Δλ ≈ 1.12 1/s slower than EMT
    lam = np.linalg.eigvals(build_epll_model(paper[0], paper[1], epll=kw["epll"]).state_matrix())
    period = 2 * np.pi / float(np.max(lam[lam.real > 0].imag))
    for name in ("DG1.p_w", "DG3.p_w"):
        g_ph = _growth(t, ph.outputs[name], 0.6, period, 4)
        g_emt = _growth(t, emt.outputs[name], 0.6, period, 4)
        assert g_ph > float(np.max(lam.real)) > 0, (name, g_ph)
        assert 0.4 < g_emt - g_ph < 2.0, (name, g_emt, g_ph)


def test_the_loader_accepts_the_epll_level_for_the_phasor_backend():
    doc = {
        "system": {"name": "one inverter", "frequency_hz": 60.0, "voltage_v": 480.0},
        "droop": {"kp": 5e-4, "kv": 5e-4, "wf": 75.4},
        "buses": [{"name": "1", "load": {"p_w": 10000.0, "q_var": 3000.0}}],
        "inverters": [{"name": "G", "bus": "1", "p_w": 10000.0, "q_var": 3000.0}],
        "simulation": {"backend": "phasor", "fidelity": LEVEL, "t_end_s": 0.05, "dt_s": 1e-3},
    }
    cfg = parse_config(to_toml(doc))
    assert cfg.simulation.fidelity == LEVEL
    system = system_from_config(cfg)
    res = get_simulator("phasor", "cvodes").run(
        cfg, system, operating_point(system), cfg.simulation
    )
    assert res.status == "ok" and res.backend == f"phasor/cvodes ({LEVEL})"
    # one inverter on its own load sits at its equilibrium (exactly the dispatch)
    np.testing.assert_allclose(res.outputs["G.p_w"], 10000.0, rtol=1e-9)
    doc["simulation"]["fidelity"] = "dynamic"
    with pytest.raises(ConfigError, match=r"simulation\.fidelity"):
        parse_config(to_toml(doc))


def test_the_verdicts_a_is_the_linearization_of_the_run_after_network_events(paper):
    """After a load step and a trip the run keeps its current E-PLLs normalized by the initial
    currents; the A the verdict judges it by is the Jacobian of exactly that model at the
    post-event equilibrium (central differences here), not a renormalized one."""
    cfg, system, op = paper
    sc = SimulationSpec(
        backend="phasor",
        fidelity=LEVEL,
        measurement="epll",
        epll=STABLE_EPLL,
        t_end_s=2.0,
        dt_s=2e-4,
        events=NET_EVENTS,
    )
    res = get_simulator("phasor", "cvodes").run(cfg, system, op, sc)
    v = validate_run(cfg, system, op, sc, res)
    assert v.model_level == LEVEL
    em0 = build_epll_model(cfg, system, epll=STABLE_EPLL)
    new_cfg = post_event_config(cfg, {"2": 1.3}, {"1-2"})
    renormalized = build_epll_model(
        new_cfg, post_event_system(system, em0.op, new_cfg), epll=STABLE_EPLL
    )
    run_model = dataclasses.replace(renormalized, loop=em0.loop)  # what the run integrates
    x0 = np.asarray(run_model.x0)
    assert np.max(np.abs(run_model.rhs(x0)[: run_model.n_base])) < 1e-6 * np.max(np.abs(x0))
    jac = central_jacobian(run_model.rhs, x0, 1e-5 * np.maximum(np.abs(x0), 1.0))
    lam = np.linalg.eigvals(jac)
    lam = lam[np.argsort(np.abs(lam))][1:]  # the structural zero
    judged = np.asarray(v.model_eigenvalues)
    got, want = match(judged, lam)
    assert np.max(np.abs(got - want) / np.abs(want)) < 1e-5
    # and the renormalized model's spectrum is measurably different (the check can fail)
    other = np.linalg.eigvals(renormalized.state_matrix())
    other = other[np.argsort(np.abs(other))][1:]
    a, b = match(judged, other)
    assert np.max(np.abs(a - b) / np.abs(b)) > 1e-3
