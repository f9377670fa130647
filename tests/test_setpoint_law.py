"""Where the set-points enter the droop law (``[droop] setpoint``): the paper's law ("step",
P0, Q0 added after the measurement low-pass) and the filtered form share every A and differ at
a set-point step by the droop law's jump alone (issue 21, item 1).

References: A of each level against the central-difference Jacobian of the simulator's own
right-hand side under both forms; the jump against kp·ΔP0 and kv·ΔQ0 whatever wf; the
difference of the two nonlinear runs against the linear response exp(A·t)·Δx0 of that jump,
whose residual must be second order in the step (it halves with the step).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from droopdesign import names
from droopdesign.config import SimulationSpec, load_config, parse_config
from droopdesign.config.types import EpllSpec, EventSpec
from droopdesign.errors import ConfigError
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.levels import build_level
from droopdesign.simulate import get_simulator
from droopdesign.simulate.emt import emt_problem
from droopdesign.simulate.phasor import PHASOR_MODELS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from netgen import to_toml  # noqa: E402
from refmodel import central_jacobian  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
T_EVENT = 0.02
PHASOR_LEVELS = (names.QUASI_STATIC, names.DYNAMIC_NETWORK)


def _paper(setpoint: str, wf: float | None = None):
    cfg = dataclasses.replace(load_config(ROOT / "configs" / "paper_case1.toml"), setpoint=setpoint)
    if wf is not None:
        n = len(cfg.inverters)
        cfg = cfg.with_gains([5e-4] * n, [5e-4] * n, [wf] * n)
    system = system_from_config(cfg)
    return cfg, system, operating_point(system)


def _scenario(backend: str, level: str, eps: float, t_end: float = 0.12, dt: float = 2e-4):
    events = (
        EventSpec(T_EVENT, "p_step_rel", "DG2", eps),
        EventSpec(T_EVENT, "q_step_rel", "DG3", eps),
    )
    return SimulationSpec(
        backend=backend,
        fidelity=level,
        measurement=names.LOWPASS,
        t_end_s=t_end,
        dt_s=dt,
        rtol=1e-10,
        atol=1e-9,
        events=events,
    )


def test_setpoint_key_default_choices_and_typo():
    doc = {
        "system": {"frequency_hz": 60.0, "voltage_v": 480.0},
        "buses": [{"name": "1", "load": {"p_w": 1e4, "q_var": 3e3}}],
        "inverters": [{"name": "G", "bus": "1", "p_w": 1e4, "q_var": 3e3}],
        "droop": {"kp": 5e-4, "kv": 5e-4, "wf": 75.4},
    }
    assert parse_config(to_toml(doc), "c").setpoint == names.SETPOINT_STEP
    for form in names.SETPOINT_FORMS:
        doc["droop"]["setpoint"] = form
        assert parse_config(to_toml(doc), "c").setpoint == form
    doc["droop"]["setpoint"] = "filter"
    with pytest.raises(ConfigError, match="droop.setpoint"):
        parse_config(to_toml(doc), "c")


@pytest.mark.parametrize("setpoint", names.SETPOINT_FORMS)
@pytest.mark.parametrize("level", PHASOR_LEVELS)
def test_both_forms_integrate_the_models_whose_jacobian_is_a(level, setpoint):
    """The simulator's right-hand side of every segment, before and after the step, has A of
    the level (at its equilibrium) as its Jacobian, under both forms."""
    cfg, system, op = _paper(setpoint)
    problem = PHASOR_MODELS[level](cfg, system, op, _scenario(names.PHASOR, level, 0.1))
    a = build_level(level, cfg, system).state_matrix()
    x0 = np.asarray(problem.x0)
    f0 = problem.models[0].numpy(0.0, x0)
    assert np.max(np.abs(f0)) < 1e-8 * np.max(np.abs(x0))  # starts at the level's equilibrium
    steps = 1e-3 * np.maximum(np.abs(x0), 1.0)
    jac = central_jacobian(lambda x: problem.models[0].numpy(0.0, x), x0, steps)
    np.testing.assert_allclose(jac, a, rtol=0, atol=1e-8 * np.max(np.abs(a)))


@pytest.mark.parametrize("wf", [20.0, 300.0])
@pytest.mark.parametrize(
    ("backend", "level", "measurement"),
    [
        (names.PHASOR, names.QUASI_STATIC, names.LOWPASS),
        (names.PHASOR, names.DYNAMIC_NETWORK, names.LOWPASS),
        (names.PHASOR, names.DYNAMIC_NETWORK_EPLL, names.EPLL),
        (names.EMT, names.DYNAMIC_NETWORK, names.LOWPASS),
        (names.EMT, names.DYNAMIC_NETWORK, names.EPLL),
    ],
)
def test_step_law_moves_the_frequency_at_once_whatever_wf(backend, level, measurement, wf):
    """Under "step" DG2's frequency jumps by kp·ΔP0/2π at the step (one output step after it:
    the jump plus at most the rate's drift over that step), under "filtered" only by the
    drift; DG3's |E| likewise by kv·ΔQ0."""
    dt = 1e-5
    moved = {}
    for form in names.SETPOINT_FORMS:
        cfg, system, op = _paper(form, wf)
        sc = dataclasses.replace(
            _scenario(backend, level, 0.1, t_end=T_EVENT + 20 * dt, dt=dt), measurement=measurement
        )
        if measurement == names.EPLL:  # a stable E-PLL (the paper's at wf = 300 grows)
            sc = dataclasses.replace(
                sc, epll=EpllSpec(a0_v=480.0 * np.sqrt(2.0), k1=300.0, xi=0.85, wn_rad_s=300.0)
            )
        res = get_simulator(backend, names.CVODES).run(cfg, system, op, sc)
        assert res.status == "ok", res.message
        i = int(np.searchsorted(res.t_s, T_EVENT))
        assert res.t_s[i] == pytest.approx(T_EVENT)
        f, v = res.outputs["DG2.f_hz"], res.outputs["DG3.v_ll_v"]
        # the drift over one output step, bounded by the largest change between later steps
        drift_f = 2 * np.max(np.abs(np.diff(f[i + 1 : i + 6])))
        drift_v = 2 * np.max(np.abs(np.diff(v[i + 1 : i + 6])))
        moved[form] = (f[i + 1] - f[i], drift_f, v[i + 1] - v[i], drift_v)
    dp0 = 0.1 * abs(op.p0_w[1])
    dq0 = 0.1 * abs(op.q0_var[2])
    jump_f = 5e-4 * dp0 / (2 * np.pi)
    jump_v = 5e-4 * dq0  # kv in V per var on the line-to-line basis
    df, drift_f, dv, drift_v = moved[names.SETPOINT_STEP]
    assert abs(df - jump_f) <= drift_f, (df, jump_f, drift_f)
    assert abs(dv - jump_v) <= drift_v, (dv, jump_v, drift_v)
    df, drift_f, dv, drift_v = moved[names.SETPOINT_FILTERED]
    assert abs(df) <= drift_f < 0.1 * jump_f
    assert abs(dv) <= drift_v < 0.1 * jump_v


def _linear_response(a: np.ndarray, dx0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """exp(A·(t − t_e))·Δx0 at the times `t` (rows), on a uniform grid."""
    step = expm(a * (t[1] - t[0]))
    v = expm(a * (t[0] - T_EVENT)) @ dx0
    rows = []
    for _ in t:
        rows.append(v)
        v = step @ v
    return np.array(rows)


def _difference_residual(backend: str, level: str, eps: float) -> float:
    """max |(x_step − x_filtered) − exp(A·t)·Δx0| / max |exp(A·t)·Δx0| after a step of
    relative size `eps` (P0 of DG2 and Q0 of DG3), over the droop states ([Δω, |E|, δ] in EMT,
    compared with A's response mapped to polar), every state at a phasor level."""
    runs = {}
    for form in names.SETPOINT_FORMS:
        cfg, system, op = _paper(form)
        sc = _scenario(backend, level, eps)
        runs[form] = get_simulator(backend, names.CVODES).run(cfg, system, op, sc)
        assert runs[form].status == "ok", runs[form].message
    cfg, system, op = _paper(names.SETPOINT_STEP)
    sc = _scenario(backend, level, eps)
    t = runs[names.SETPOINT_STEP].t_s
    x_e = runs[names.SETPOINT_STEP].states[int(np.searchsorted(t, T_EVENT))]
    problem = (
        PHASOR_MODELS[level](cfg, system, op, sc)
        if backend == names.PHASOR
        else emt_problem(cfg, system, op, sc)
    )
    dx0 = problem.models[1].enter(x_e) - x_e  # the step's jump (the network is unchanged)
    model = build_level(level, cfg, system)
    post = t > T_EVENT + 1e-12
    d = (runs[names.SETPOINT_STEP].states - runs[names.SETPOINT_FILTERED].states)[post]
    n = system.n
    if backend == names.PHASOR:
        lin = _linear_response(model.state_matrix(), dx0, t[post])
        return float(np.max(np.abs(d - lin)) / np.max(np.abs(lin)))
    x0 = np.asarray(model.x0)
    ed, eq = x0[1 : 3 * n : 3], x0[2 : 3 * n : 3]
    mag = np.hypot(ed, eq)
    dz = np.zeros_like(x0)  # the EMT jump [Δω, |E|] in A's Cartesian states
    dz[0 : 3 * n : 3] = dx0[0 : 3 * n : 3]
    dz[1 : 3 * n : 3], dz[2 : 3 * n : 3] = (
        ed / mag * dx0[1 : 3 * n : 3],
        eq / mag * dx0[1 : 3 * n : 3],
    )
    lin = _linear_response(model.state_matrix(), dz, t[post])
    polar = np.empty((lin.shape[0], 3 * n))
    polar[:, 0::3] = lin[:, 0 : 3 * n : 3]
    polar[:, 1::3] = (ed * lin[:, 1 : 3 * n : 3] + eq * lin[:, 2 : 3 * n : 3]) / mag
    polar[:, 2::3] = (ed * lin[:, 2 : 3 * n : 3] - eq * lin[:, 1 : 3 * n : 3]) / mag**2
    dp = d[:, : 3 * n]
    return max(
        float(np.max(np.abs(dp[:, j::3] - polar[:, j::3])) / np.max(np.abs(polar[:, j::3])))
        for j in range(3)
    )


@pytest.mark.parametrize(
    ("backend", "level"),
    [
        (names.PHASOR, names.QUASI_STATIC),
        (names.PHASOR, names.DYNAMIC_NETWORK),
        (names.EMT, names.DYNAMIC_NETWORK),
    ],
)
def test_the_two_forms_differ_by_the_linear_response_of_the_jump(backend, level):
    """Both runs follow the same ODE after the step from states that differ by the jump Δx0,
    so their difference is exp(A·t)·Δx0 to first order: the residual is second order in the
    step (relative to the response, of the order of the relative step ε, and halving with ε;
    the solvers' errors, at rtol 1e-10, are far below)."""
    eps = 1e-3
    r1, r2 = (
        _difference_residual(backend, level, 2 * eps),
        _difference_residual(backend, level, eps),
    )
    assert r2 < eps, (r1, r2)
    assert 1.6 < r1 / r2 < 2.4, (r1, r2)


def test_filtered_form_is_refused_where_the_e_pll_is_the_filter():
    cfg, system, op = _paper(names.SETPOINT_FILTERED)
    spec = EpllSpec(a0_v=480.0 * np.sqrt(2.0), chain=names.EPLL_THREE_PHASE, filter=names.EPLL)
    for backend, level in (
        (names.EMT, names.DYNAMIC_NETWORK),
        (names.PHASOR, "dynamic_network_epll"),
    ):
        sc = dataclasses.replace(_scenario(backend, level, 0.1), measurement=names.EPLL, epll=spec)
        with pytest.raises(ConfigError, match="droop.setpoint"):
            get_simulator(backend, names.CVODES).run(cfg, system, op, sc)


@pytest.mark.parametrize("backend", [names.PHASOR, names.EMT])
def test_inverter_level_droop_reference_jumps_with_the_setpoint(backend):
    """With inner loops and LC filters (Pogaku's microgrid), the droop law's Δω and |E| (the
    loops' reference) jump by kp·ΔP0 and kv·ΔQ0 at the step under "step" and not under
    "filtered"; the loops and filters follow continuously."""
    dt, dp, dq = 1e-5, 2000.0, 1000.0
    base = load_config(ROOT / "configs" / "pogaku_microgrid.toml")
    events = (
        EventSpec(T_EVENT, "p_step_w", "DG1", dp),
        EventSpec(T_EVENT, "q_step_var", "DG1", dq),
    )
    sc = SimulationSpec(
        backend=backend,
        fidelity=names.INVERTER_DYNAMICS,
        t_end_s=T_EVENT + 20 * dt,
        dt_s=dt,
        rtol=1e-10,
        atol=1e-9,
        events=events,
    )
    inv = base.inverters[0]
    for form in names.SETPOINT_FORMS:
        cfg = dataclasses.replace(base, setpoint=form)
        system = system_from_config(cfg)
        res = get_simulator(backend, names.CVODES).run(cfg, system, operating_point(system), sc)
        assert res.status == "ok", res.message
        i = int(np.searchsorted(res.t_s, T_EVENT))
        f, v = res.outputs["DG1.f_hz"], res.outputs["DG1.v_ll_v"]  # the droop law's ω, |E|
        drift_f = 2 * np.max(np.abs(np.diff(f[i + 1 : i + 6])))
        drift_v = 2 * np.max(np.abs(np.diff(v[i + 1 : i + 6])))
        jump_f = inv.kp * dp / (2 * np.pi) if form == names.SETPOINT_STEP else 0.0
        jump_v = inv.kv * dq if form == names.SETPOINT_STEP else 0.0
        assert abs(f[i + 1] - f[i] - jump_f) <= drift_f, (form, f[i + 1] - f[i], jump_f)
        assert abs(v[i + 1] - v[i] - jump_v) <= drift_v, (form, v[i + 1] - v[i], jump_v)
        assert drift_f < 0.1 * inv.kp * dp / (2 * np.pi) and drift_v < 0.1 * inv.kv * dq
