"""Contract of every simulation backend, parametrized from the registry: for every backend,
every level it is judged on and both solvers, a small set-point step on paper case I follows
the linear response of that level's A (expm), as each level's own test checks from a perturbed
initial state (tests/test_phasor_sim.py, test_phasor_dynamic.py, test_phasor_epll.py)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from droopdesign import names
from droopdesign.config import EventSpec, SimulationSpec, load_config
from droopdesign.model import equilibrium_state, operating_point, state_matrix, system_from_config
from droopdesign.model.dynamic import build_dynamic_model
from droopdesign.model.dynamic_epll import build_epll_model
from droopdesign.simulate import REGISTRY, get_simulator

ROOT = Path(__file__).resolve().parents[2]
INVERTER = 1  # DG2 takes the step
#: The step of DG2's P0, relative to |P0|: small enough that the run is linear to well below
#: the tolerance. The phasor states e_d, e_q rotate with the angle the frequency step builds
#: up, quadratically in the step (measured on case I at 1e-4: 2.7e-2 of e_d's linear motion,
#: at 1e-5: 2.7e-3); EMT is compared on Δω and |E|, which do not rotate.
STEP_REL = {names.PHASOR: 1e-6, names.EMT: 1e-4}
#: Largest |run − linear response| over the largest |linear response| of each state: the
#: levels' own expm tests' 1e-3 for the phasor models; EMT is a different model of the same
#: level (no node capacitance, abc circuit), compared on its droop states Δω and |E|.
TOL = {names.PHASOR: 1e-3, names.EMT: 1e-3}
#: EMT measuring with its E-PLLs against the E-PLL level: their dominant modes differ by
#: |Δλ| = 1.63 1/s (+8.15 + 151.48j against +9.27 + 150.30j, docs/epll_model.md: the ripple
#: the level does not model), so within a window T they agree to |Δλ|·T; over T = 50 ms, 8 %
#: (test_phasor_epll.py::test_follows_the_emt_epll_run_of_the_paper_step).
#: That bound holds for a step that passes the low-pass ([droop] setpoint = "filtered"), which
#: this case uses: under the paper's law the set-point's jump of Δω also excites the E-PLLs'
#: lock transient (~10 ms at ωn = 200 rad/s), where the EMT's single-phase E-PLLs and the
#: averaged level differ by up to 14 % of DG3's small |E| motion (not bounded by the modes;
#: the level's phasor run follows A to 1e-3 under both forms, and the jump itself is checked
#: in EMT with E-PLLs by tests/test_setpoint_law.py).
EMT_EPLL_WINDOW_S = 0.05
EMT_EPLL_TOL = abs((8.15 + 151.48j) - (9.27 + 150.30j)) * EMT_EPLL_WINDOW_S
#: Solver tolerances: the phasor runs' atol below the levels' own expm tests' 1e-11, as the
#: E-PLL level's ripple states move by only ~1e-7 for this step (measured worst 2.7e-4 of
#: 1e-3, the linearization's own error); EMT's, those of its agreement tests.
SOLVER_TOL = {
    names.PHASOR: {"rtol": 1e-11, "atol": 1e-13},
    names.EMT: {"rtol": 1e-10, "atol": 1e-8},
}


def _cases():
    for backend in REGISTRY:
        for level in get_simulator(backend, names.CVODES).levels:
            for solver in names.SIMULATION_SOLVERS:
                if backend == names.EMT and solver == names.SCIPY:
                    continue  # the scipy EMT run takes seconds; cvodes ↔ scipy: test_emt.py
                yield pytest.param(backend, level, solver, id=f"{backend}-{level}-{solver}")


@pytest.fixture(scope="module")
def paper():
    cfg = load_config(ROOT / "configs" / "paper_case1.toml")
    system = system_from_config(cfg)
    return cfg, system, operating_point(system)


def _level_model(level, cfg, system, op):
    """(A, equilibrium state, state names) of `level`'s model (the phasor backend's states are
    picked by these names, `SimulationResult.states_of`)."""
    if not names.level_info(level).network_dynamics:
        g = system.gains
        a = state_matrix(op.e, system.network.y_reduced, g.kp, g.kv / system.basis_scale, g.wf)
        return a, equilibrium_state(op), system.state_names()
    if names.level_info(level).epll:
        em = build_epll_model(
            cfg, system, epll=cfg.simulation.epll, harmonics=cfg.model.epll_harmonics
        )
        return em.state_matrix(), np.asarray(em.x0), em.state_names
    dm = build_dynamic_model(cfg, system)
    return dm.state_matrix(), np.asarray(dm.x0), dm.state_names


def _step_response(a: np.ndarray, b: np.ndarray, x0: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """expm(A·t)·x0 + ∫₀ᵗ expm(A·s)·b ds at every t (rows): the linear response to an input
    step b from the initial deviation x0."""
    m = a.shape[0]
    aug = np.zeros((m + 1, m + 1))
    aug[:m, :m], aug[:m, m] = a, b
    return np.stack([expm(aug * t)[:m] @ np.append(x0, 1.0) for t in t_s])


@pytest.mark.parametrize(("backend", "level", "solver"), list(_cases()))
def test_a_small_setpoint_step_follows_the_levels_linear_response(paper, backend, level, solver):
    cfg, system, op = paper
    if backend == names.EMT and names.level_info(level).measurement == names.EPLL:
        cfg = dataclasses.replace(cfg, setpoint=names.SETPOINT_FILTERED)  # EMT_EPLL_TOL
    a, x_eq, state_names = _level_model(level, cfg, system, op)
    base_p0 = abs(op.p0_w[INVERTER]) if level == names.QUASI_STATIC else None
    if base_p0 is None:  # a dynamic level's own equilibrium set-points are the steps' base
        base_p0 = abs(build_dynamic_model(cfg, system).op.p0_w[INVERTER])
    dp = STEP_REL[backend] * base_p0
    sc = SimulationSpec(
        backend=backend,
        solver=solver,
        fidelity=level,
        measurement=names.level_info(level).measurement,
        epll=cfg.simulation.epll,
        t_end_s=0.3,
        dt_s=1e-3,
        events=(EventSpec(0.0, "p_step_w", system.network.inverter_names[INVERTER], dp),),
        **SOLVER_TOL[backend],
    )
    res = get_simulator(backend, solver).run(cfg, system, op, sc)
    assert res.status == "ok", res.message
    assert res.level == level
    # the droop law's input: dΔω_i/dt = … + kp_i·wf_i·P0_i, and under the paper's law
    # ([droop] setpoint = "step", the config's) the jump Δω_i += kp_i·ΔP0_i at the step
    g, n = system.gains, system.n
    kp = np.broadcast_to(g.kp, (n,))[INVERTER]
    b = np.zeros(a.shape[0])
    b[3 * INVERTER] = kp * np.broadcast_to(g.wf, (n,))[INVERTER]
    x0 = np.zeros(a.shape[0])
    x0[3 * INVERTER] = kp * dp if names.SETPOINT_AFTER_FILTER[cfg.setpoint] else 0.0
    rows, tol = slice(None, None, 10), TOL[backend]
    if backend == names.EMT and names.level_info(level).measurement == names.EPLL:
        rows, tol = slice(0, int(round(EMT_EPLL_WINDOW_S / sc.dt_s)) + 1), EMT_EPLL_TOL
    lin = _step_response(a, b * dp, x0, res.t_s[rows])
    lin[res.t_s[rows] <= 0.0] = 0.0  # the sample at t = 0 holds the state before the step
    if backend == names.EMT:
        # EMT's droop states [Δω, |E|, δ]: compare Δω and |E| (|e| linearized at x_eq)
        ed, eq = x_eq[1 : 3 * n : 3], x_eq[2 : 3 * n : 3]
        mag = np.hypot(ed, eq)
        lin = np.hstack(
            [lin[:, 0 : 3 * n : 3], (ed * lin[:, 1 : 3 * n : 3] + eq * lin[:, 2 : 3 * n : 3]) / mag]
        )
        x = res.states[rows]
        dev = np.hstack([x[:, 0 : 3 * n : 3], x[:, 1 : 3 * n : 3]]) - np.hstack(
            [res.states[0, 0 : 3 * n : 3], res.states[0, 1 : 3 * n : 3]]
        )
    else:
        dev = res.states_of(state_names)[rows] - x_eq
    scale = np.max(np.abs(lin), axis=0)
    moving = scale > 1e-6 * np.max(scale)
    worst = np.max(np.abs(dev - lin)[:, moving] / scale[moving])
    assert worst < tol, worst


@pytest.mark.parametrize(("backend", "level", "solver"), list(_cases()))
def test_an_unstable_design_stops_as_diverged_where_the_band_is_left(paper, backend, level, solver):
    """An unstable design and a set-point step: every backend, level and solver stops with
    status ``diverged`` at the first output outside the divergence band (the one check of the
    integration loop), its arrays ending there. The design: kp × 50 (test_emt.py's, unstable
    with network dynamics), and for the quasi-static level, which that leaves stable,
    kp × 1000, kv × 100 (+43 1/s)."""
    from droopdesign.simulate.integrate import DIVERGENCE_PU

    cfg, system, _ = paper
    g = system.gains
    kp, kv = (50, 1) if names.level_info(level).network_dynamics else (1000, 100)
    unstable = system.with_gains(dataclasses.replace(g, kp=kp * g.kp, kv=kv * g.kv))
    op = operating_point(unstable)
    name = system.network.inverter_names[INVERTER]
    sc = SimulationSpec(
        backend=backend,
        solver=solver,
        fidelity=level,
        measurement=names.level_info(level).measurement,
        epll=cfg.simulation.epll,
        t_end_s=1.0,
        dt_s=1e-4,
        events=(EventSpec(0.01, "p_step_rel", name, 0.1),),
    )
    res = get_simulator(backend, solver).run(cfg, unstable, op, sc)
    assert res.status == "diverged", res.message
    assert res.t_s[-1] < 0.1 and "at t = " in res.message
    assert res.t_s.size == res.states.shape[0] == res.outputs[f"{name}.v_ll_v"].size
    v_max = DIVERGENCE_PU * system.network.voltage_v
    assert np.all(np.isfinite(res.states)) and np.max(res.outputs[f"{name}.v_ll_v"]) <= v_max
