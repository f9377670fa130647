"""One phasor simulator over any composition (issue 22, item 3; `simulate/composed_phasor.py`).

- Contract, for every registered component combination that fits (and a mixed one): on every
  segment of a run with a set-point step and a load step, the casadi right-hand side the
  integrator gets equals the composed model's numpy right-hand side on that segment's
  network and set-points.
- Its runs equal the level's own model (`build_level`, its numpy right-hand side written
  separately in `droopdesign.model`) integrated by scipy, from a state off the equilibrium,
  with both of the backend's solvers.
"""

from __future__ import annotations

import dataclasses
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from conftest import CONFIGS
from contract.test_compositions import COMBOS, THREE, _composition, _config, _fits

from droopdesign import names
from droopdesign.config import SimulationSpec, load_config
from droopdesign.config.types import EventSpec
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.compose import Composition, Slots
from droopdesign.simulate.composed_phasor import composed_problem
from droopdesign.simulate.integrate import integrate

EVENTS = {
    "pogaku_design": (
        EventSpec(0.01, "p_step_rel", "DG1", 0.1),
        EventSpec(0.02, "load_scale", "3", 1.2),
    ),
    "paper_case1_coupling": (
        EventSpec(0.01, "q_step_rel", "DG2", 0.1),
        EventSpec(0.02, "load_scale", "2", 1.3),
    ),
}


def _scenario(level: str = names.DYNAMIC_NETWORK, events=(), **kw) -> SimulationSpec:
    return SimulationSpec(fidelity=level, t_end_s=0.03, dt_s=1e-3, events=events, **kw)


def _contract_problem(stem: str, comp: Composition):
    config = _config(stem)
    system = system_from_config(config)
    op = operating_point(system)
    problem = composed_problem(config, system, op, _scenario(events=EVENTS[stem]), comp=comp)
    assert len(problem.models) == 3
    rng = np.random.default_rng(3)
    x0 = np.asarray(problem.x0)
    x = x0 + 1e-3 * np.maximum(np.abs(x0), 1.0) * rng.standard_normal(x0.size)
    for k, seg_model in enumerate(problem.models):
        rhs = seg_model.casadi()
        f_ca = np.array(ca.Function("f", [rhs.x, rhs.p], [rhs.ode])(x, seg_model.params)).ravel()
        f_np = seg_model.numpy(0.0, x)
        np.testing.assert_allclose(f_ca, f_np, rtol=0, atol=1e-12 * np.abs(f_np).max())
        if seg_model.enter is not None:
            assert np.all(np.isfinite(seg_model.enter(x))), k
    return problem


def _applicable():
    """(config, network, slots) of every fitting combination the config can build (the PI
    loops and LC filter only where every inverter gives them)."""
    out = []
    for stem in sorted(EVENTS):
        config = _config(stem)
        names_ = tuple(i.name for i in config.inverters)
        loops = all(i.has_inner_loops for i in config.inverters)
        for network, slots in COMBOS:
            if _fits(network, slots, names_) and (loops or slots.inner != "pi_loops"):
                out.append((stem, network, slots))
    return out


@pytest.mark.parametrize(("stem", "network", "slots"), _applicable(), ids=str)
def test_the_simulators_rhs_is_the_models_for_every_combination(stem, network, slots):
    config = _config(stem)
    _contract_problem(stem, _composition(network, slots, len(config.inverters)))


def test_the_simulators_rhs_is_the_models_for_a_mixed_composition():
    slots = (
        Slots(measurement="epll_filter"),
        Slots(measurement="epll", inner="pi_loops", filter="lc"),
        Slots(inner="pi_loops", filter="lc"),
        Slots(),
    )
    _contract_problem("pogaku_design", Composition("dynamic", slots, {"epll": THREE}))


def _shipped(stem: str, level: str, **kw):
    config = load_config(CONFIGS / f"{stem}.toml")
    sc = config.simulation
    events = tuple(replace(ev, t_s=0.01) for ev in sc.events)
    return config, replace(sc, fidelity=level, t_end_s=0.03, events=events, **kw)


RUNS = [
    ("paper_case1", level, {})
    for level in (names.QUASI_STATIC, names.DYNAMIC_NETWORK, names.DYNAMIC_NETWORK_EPLL)
] + [
    ("paper_case1", names.DYNAMIC_NETWORK_EPLL, {"epll": THREE}),
    (
        "paper_case1",
        names.DYNAMIC_NETWORK_EPLL,
        {"epll": replace(THREE, combine=names.EPLL_SUM, phase_loop=names.EPLL_WF_PHASE_LOOP)},
    ),
    (
        "paper_case1",
        names.DYNAMIC_NETWORK_EPLL,
        {"epll": replace(THREE, filter=names.LOWPASS, combine=names.EPLL_SUM)},
    ),
    ("paper_case1_coupling", names.INVERTER_DYNAMICS, {}),
    ("pogaku_design", names.QUASI_STATIC, {}),
    ("pogaku_design", names.DYNAMIC_NETWORK, {}),
    ("pogaku_design", names.INVERTER_DYNAMICS, {}),
]


@pytest.mark.parametrize("solver", [names.CVODES, names.SCIPY])
@pytest.mark.parametrize(("stem", "level", "kw"), RUNS, ids=str)
def test_its_runs_are_the_levels_own_model_integrated(stem, level, kw, solver):
    """From a state off the equilibrium, the phasor backend's run (the composition, either
    solver) equals the level's own numpy right-hand side (`build_level`, written separately)
    integrated by scipy's Radau at rtol 1e-11: every state within 1000 steps' worth of the
    run's local error tolerance rtol·max|x| + atol (the right-hand sides are equal to rounding,
    tests/test_presets.py; the kick of 1 % moves the states by far more)."""
    import scipy.integrate

    from droopdesign.model.compose import compose
    from droopdesign.model.levels import build_level
    from droopdesign.simulate.composed_phasor import scenario_composition

    config, sc = _shipped(stem, level, **kw)
    sc = replace(sc, events=(), t_end_s=0.02, rtol=1e-10, atol=1e-9)
    system = system_from_config(config)
    op = operating_point(system)
    epll = kw.get("epll")
    hand = build_level(level, config if epll is None else _with_epll(config, epll), system)
    model_names = compose(scenario_composition(config, sc), config, system).state_names
    perm = np.array([model_names.index(nm) for nm in hand.state_names])
    rng = np.random.default_rng(4)
    x0 = np.asarray(hand.x0)
    kick = x0 + 1e-2 * np.maximum(np.abs(x0), 1.0) * rng.standard_normal(x0.size)
    xc = np.empty_like(kick)
    xc[perm] = kick
    run = integrate(composed_problem(config, system, op, sc, initial_state=xc), sc, solver)
    assert run.status == "ok", run.message
    t = np.asarray(run.t_s)
    ref = scipy.integrate.solve_ivp(
        lambda _t, x: hand.rhs(x), (0.0, t[-1]), kick, "Radau", t_eval=t, rtol=1e-11, atol=1e-9
    )
    got = np.asarray(run.states)[:, perm]
    err = np.max(np.abs(got - ref.y.T), axis=0)
    tol = 1000 * (sc.rtol * np.max(np.abs(ref.y), axis=1) + sc.atol)  # 1000 steps' worth
    excursion = np.max(np.abs(ref.y.T - x0), axis=0)
    assert np.all(err <= tol), np.max(err / tol)
    assert np.max(excursion / tol) > 1e3  # the run moved far more than the tolerance


def _with_epll(config, epll):
    """`config` measuring with `epll` at the E-PLL level ([model] epll)."""
    return dataclasses.replace(config, model=dataclasses.replace(config.model, epll=epll))


def test_the_epll_filter_composition_follows_emt_through_a_load_step():
    """Today's phasor backend refuses a network event with the E-PLL as the filter (its jump
    was written for one state layout); the composition's jump acts on the network states of
    any composition, the E-PLLs continuous: the run follows the EMT run with the same chain
    (measured: within 7e-6 of each signal's excursion)."""
    from droopdesign.simulate import get_simulator
    from droopdesign.simulate.composed_phasor import ComposedPhasorSimulator

    config = load_config(CONFIGS / "paper_case1.toml")
    system = system_from_config(config)
    op = operating_point(system)
    runs = {}
    for backend in (names.PHASOR, names.EMT):
        sc = SimulationSpec(
            backend=backend,
            fidelity=names.DYNAMIC_NETWORK_EPLL,
            measurement=names.EPLL,
            epll=THREE,
            t_end_s=0.1,
            dt_s=2e-4,
            rtol=1e-10,
            atol=1e-8,
            events=(EventSpec(0.02, "load_scale", "2", 1.3),),
        )
        sim = (
            ComposedPhasorSimulator()
            if backend == names.PHASOR
            else get_simulator(backend, names.CVODES)
        )
        runs[backend] = sim.run(config, system, op, sc)
        assert runs[backend].status == "ok", runs[backend].message
    for key in ("DG1.p_w", "DG3.q_var", "DG1.f_hz", "DG2.v_ll_v"):
        ph, emt = runs[names.PHASOR].outputs[key], runs[names.EMT].outputs[key]
        assert np.max(np.abs(ph - emt)) < 1e-3 * np.max(np.abs(emt - emt[0])), key


@pytest.mark.parametrize("setpoint", [names.SETPOINT_STEP, names.SETPOINT_FILTERED])
def test_a_components_jump_at_a_set_point_step_is_applied(setpoint):
    """The hook a component's state jump at a change of its parameters goes through
    (`Component.jump`, applied by the simulator at the switching into a segment): the droop
    law under ``[droop] setpoint = "step"`` (the paper's law, P0 after the low-pass) moves Δω by
    kp·ΔP0 at once and leaves e (no ΔQ0); under ``"filtered"`` nothing jumps."""
    from droopdesign.model.compose import compose

    config = dataclasses.replace(load_config(CONFIGS / "paper_case1.toml"), setpoint=setpoint)
    system = system_from_config(config)
    model = compose(Composition.uniform("dynamic", system.n, Slots()), config, system)
    step = np.array([0.0, 500.0, 0.0])
    after = model.with_params(p0=np.asarray(model.params["p0"]) + step)
    x = after.parameter_jump(model.x0, model)
    assert model.jumps and model.parameter_jump(model.x0, model) is None
    if setpoint == names.SETPOINT_FILTERED:
        assert x is None
        return
    expected = np.array(model.x0)
    expected[0 : 3 * system.n : 3] += np.asarray(system.gains.kp) * step
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
