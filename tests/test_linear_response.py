"""The linear step response of a level (`droopdesign.analysis.linear_response`) and the
response search's linear screen (`droopdesign.pipeline.response.LinearScreen`).

References: the nonlinear phasor simulation of the same level (its difference from the linear
response is the second-order remainder: half the step, a quarter of the error); python-control's
`forced_response` of api `to_statespace` (a second integrator of the same A, B, C, D); the droop
law's set-point jump kp·ΔP0, kv'·ΔQ0 (the paper's law); the level built at each design's gains
(`state_space` one by one) for the batch's `LinearForm`.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from droopdesign.analysis import linear_response as lr
from droopdesign.config import EventSpec, SimulationSpec, load_config
from droopdesign.design.nonaffine import with_design
from droopdesign.model import system_from_config
from droopdesign.model.levels import build_level
from droopdesign.pipeline.simulate import run_simulation

ROOT = Path(__file__).resolve().parents[1]
CASE1 = ROOT / "configs" / "paper_case1.toml"
LEVEL = "dynamic_network"


def _config(setpoint: str = "step", level: str = LEVEL):
    cfg = load_config(CASE1)
    return replace(cfg, setpoint=setpoint, model=replace(cfg.model, fidelity=level))


def _model(cfg):
    return build_level(cfg.model.fidelity, cfg, system_from_config(cfg))


def _linear(cfg, t, du, t_e=0.0):
    model = _model(cfg)
    a, b, c, d = lr.state_space(model, model.state_matrix(), cfg.setpoint)
    return lr.step_responses(a[None], b[None], c, d[None], t, [(t_e, du)]).y[0]


def _run(cfg, events: tuple, t_end_s: float = 0.1, dt_s: float = 1e-4):
    sc = SimulationSpec(
        backend="phasor",
        fidelity=cfg.model.fidelity,
        t_end_s=t_end_s,
        dt_s=dt_s,
        rtol=1e-11,
        atol=1e-9,
        events=events,
    )
    return run_simulation(replace(cfg, simulation=sc)).result


def _simulated(cfg, kind: str, value: float):
    """(t, {output: y − y before the event}) of a phasor run of one set-point step of DG2 at
    t = 0 (tight tolerances: the integration's error, ~5e-6 var in Q here, well below the
    remainders compared)."""
    res = _run(cfg, (EventSpec(t_s=0.0, kind=kind, target="DG2", value=value),))
    return res.t_s, {k: np.asarray(y) - y[0] for k, y in res.outputs.items()}


#: Each linear output row (per inverter, `OUTPUTS` order) as the simulation names it, and the
#: factor of the linear unit to the simulation's (Δω rad/s → Δf Hz).
_AS_SIMULATED = (("p_w", 1.0), ("q_var", 1.0), ("f_hz", 1 / (2 * np.pi)), ("v_ll_v", 1.0))


def _errors(cfg, kind: str, value: float, column: int) -> np.ndarray:
    """max_t |y_sim − y_lin| of every output for a step `value` of input `column`."""
    t, sim = _simulated(cfg, kind, value)
    du = np.zeros(6)
    du[column] = value
    y = _linear(cfg, t, du)
    inverters = ("DG1", "DG2", "DG3")
    err = []
    for i, name in enumerate(inverters):
        for j, (key, scale) in enumerate(_AS_SIMULATED):
            err.append(np.max(np.abs(sim[f"{name}.{key}"] - scale * y[4 * i + j])))
    return np.array(err)


@pytest.mark.parametrize("kind, column, share", [("p_step_w", 2, 0.04), ("q_step_var", 3, 0.04)])
def test_linear_step_response_is_the_simulation_to_second_order(kind, column, share):
    """The simulation of a set-point step h of DG2 (P0 and Q0 in turn, under the paper's law)
    minus the linear response is the model's second-order remainder c·h² + O(h³): halving h
    divides it by 4·(1 + O(h/S)), S DG2's power (h/S = 4 % here; 10 % allowed, the outputs
    whose remainder at h/2 is at least 40× the integration's error). The remainder is also
    small against the response itself (of the order of h/S)."""
    cfg = _config()
    op_power = 13951.0 if kind == "p_step_w" else 5538.0  # DG2's P0, Q0 (the config)
    h = share * op_power
    e1, e2 = _errors(cfg, kind, h, column), _errors(cfg, kind, h / 2, column)
    big = e2 > 40 * 5e-6  # outputs whose remainder is resolved (W, var, Hz, V alike)
    ratio = e1[big] / e2[big]
    assert np.all(np.abs(ratio - 4.0) < 0.4), ratio
    _, sim = _simulated(cfg, kind, h)
    scale = max(np.max(np.abs(sim["DG2.p_w"])), np.max(np.abs(sim["DG2.q_var"])))
    assert e1[:2].max() < 5 * share * scale


@pytest.mark.parametrize("setpoint", ["step", "filtered"])
def test_step_response_matches_python_control(setpoint):
    """The eigendecomposition's step response against python-control's `forced_response` of
    api `to_statespace` (its own discretization of the same A, B, C, D): both exact up to
    rounding (5e-13 of the response here), so they agree to 1e-9 of it (or cond(V)·1e-16·N,
    the eigendecomposition's worst case, where larger)."""
    import tomllib

    import control

    import droopdesign as dd

    droop = {**tomllib.loads(CASE1.read_text())["droop"], "setpoint": setpoint}
    case = dd.load(CASE1).with_tables(model={"fidelity": LEVEL}, droop=droop)
    ss = dd.analyze(case).to_statespace()
    t = np.arange(0.0, 0.2 + 1e-12, 2e-4)
    k = ss.input_labels.index("p0_w@DG2")
    u = np.zeros((ss.ninputs, t.size))
    u[k] = 100.0  # from t = 0 on: forced_response starts from x̃ = 0 with the step applied
    ref = control.forced_response(ss, T=t, U=u).outputs
    du = np.zeros(ss.ninputs)
    du[k] = 100.0
    ours = lr.step_responses(ss.A[None], ss.B[None], ss.C, ss.D[None], t, [(0.0, du)])
    cond = float(ours.eigvec_cond[0])
    assert ours.ok[0] and cond < lr.MAX_EIGVEC_COND
    y = ours.y[0]
    assert np.all(y[:, 0] == 0.0)  # the sample at the event's time is the one before it
    for row in range(ref.shape[0]):
        scale = np.max(np.abs(ref[row])) or 1.0
        err = np.max(np.abs(y[row, 1:] - ref[row, 1:])) / scale
        assert err < max(1e-9, 1e-16 * cond * t.size), (row, err)


def test_the_paper_law_jumps_by_d_and_the_filtered_law_does_not():
    """Just after a set-point step the outputs are D·Δu: under the paper's law Δω jumps by
    kp·ΔP0 and |E| by kv'·ΔQ0 (the droop law's jump, independent of the network), the other
    inverters' not at all; under ``filtered`` nothing jumps (D = 0)."""
    tau = np.array([0.0, 1e-9])
    du = np.zeros(6)
    du[2], du[3] = 100.0, 50.0  # ΔP0 of DG2 (W), ΔQ0 of DG2 (var)
    cfg = _config("step")
    system = system_from_config(cfg)
    kp, kv_ll = system.gains.kp[1], system.gains.kv[1] / system.basis_scale
    y = _linear(cfg, tau, du)[:, 1]
    assert y[4 + 2] == pytest.approx(kp * 100.0, rel=1e-6)  # DG2's Δω (rad/s)
    assert y[4 + 3] == pytest.approx(kv_ll * 50.0, rel=1e-6)  # DG2's Δ|E| (V)
    assert np.allclose(y[[2, 3, 10, 11]], 0.0, atol=1e-9 * kp * 100.0)  # DG1's, DG3's
    filtered = _linear(_config("filtered"), tau, du)[:, 1]
    assert np.max(np.abs(filtered[[2, 6, 10]])) < 1e-6 * kp * 100.0
    assert np.max(np.abs(filtered[[3, 7, 11]])) < 1e-6 * kv_ll * 50.0


def test_the_batch_equals_the_level_built_at_each_design():
    """`LinearForm.matrices` (the affine A, B and D scaled by the gains) at three designs
    against `state_space` of the level built at each design's gains, and the batch's step
    responses against each design's own (blocks of `CHUNK` included)."""
    cfg = _config()
    system = system_from_config(cfg)
    form = lr.linear_form(_model(cfg), cfg.setpoint)
    wf = np.array([[75.4, 75.4, 75.4], [120.0, 60.0, 150.0], [30.0, 250.0, 90.0]])
    kp = np.full((3, 3), 5e-4) * np.array([[1.0], [0.5], [2.0]])
    kv = np.full((3, 3), 5e-4) * np.array([[1.0], [2.0], [0.7]])
    a, b, d = form.matrices(kp, kv / system.basis_scale, wf)
    t = np.arange(0.0, 0.3, 1e-4)
    du = np.array([0.0, 0.0, 1395.7, 0.0, 0.0, 428.4])
    batch = lr.step_responses(
        np.repeat(a, 3, 0), np.repeat(b, 3, 0), form.c, np.repeat(d, 3, 0), t, [(0.1, du)]
    )
    for k in range(3):
        g = np.stack([kp[k], kv[k], wf[k]])
        model = _model(with_design(cfg, g))
        a1, b1, c1, d1 = lr.state_space(model, model.state_matrix(), cfg.setpoint)
        # A: the same basis products; B and D: the central differences of the right-hand
        # side and the set-point jump at other gains, exact but for rounding (~|x0|·1e-16 per
        # unit step: ~1e-10 of their largest entry)
        for ours, theirs in ((a[k], a1), (b[k], b1), (d[k], d1), (form.c, c1)):
            assert np.max(np.abs(ours - theirs)) <= 1e-8 * np.max(np.abs(theirs))
        one = lr.step_responses(a1[None], b1[None], c1, d1[None], t, [(0.1, du)]).y[0]
        for j in range(3 * k, 3 * k + 3):
            err = np.max(np.abs(batch.y[j] - one), axis=1)
            assert np.all(err <= 1e-8 * np.max(np.abs(one), axis=1) + 1e-12), (k, j, err)


@pytest.fixture(scope="module")
def screen_case():
    """The main job's search scenario (phasor, dynamic_network level) with the config's gains:
    its run, its linear screen and the design variables."""
    from droopdesign.design.problem import design_problem
    from droopdesign.pipeline.design import validation_scenarios
    from droopdesign.pipeline.response import linear_screen

    cfg = load_config(CASE1)
    problem = design_problem(cfg)
    _, scenario = validation_scenarios(cfg, problem.spec)[0]
    reference = run_simulation(scenario)
    screen = linear_screen(scenario, reference, problem.variables.gains, problem.d)
    assert not isinstance(screen, str), screen
    return problem, reference, screen


def test_the_screen_reads_the_simulations_metrics_off_the_linear_response(screen_case):
    """At the config's gains the screen's figures (the same metric functions on the linear
    response of the 10 % steps) are the simulation's to the linearization's error: settling
    within a few samples, the overshoot and the peaks within ~1 % (the steps' share of the
    inverters' power is 10 %, the remainder a few % of that)."""
    _, reference, screen = screen_case
    lin, sim = screen.at_config, reference.verdict.metrics.summary()
    dt = float(reference.result.t_s[1] - reference.result.t_s[0])
    for key in ("p_settling_s", "q_settling_s", "f_settling_s"):
        assert lin[key] == pytest.approx(sim[key], abs=10 * dt), key
    for key in ("p_overshoot_pct", "q_overshoot_pct", "f_peak_mhz", "p_ise_sum_s", "q_ise_sum_s"):
        assert lin[key] == pytest.approx(sim[key], rel=1e-2), key
    assert lin["p_settling_output"] == sim["p_settling_output"]


def test_the_simulation_decides_what_the_screen_proposes(screen_case):
    """`screened_search` with a `simulate` that agrees with the screen settles after a few
    simulations on a design better than the config's gains; one whose frequency peak grows
    away from the config's gains (the screen does not see it) makes every proposal fail in
    simulation: the search falls back to COBYLA on the simulations and the result is judged by
    `simulate` alone."""
    from droopdesign.pipeline.response import (
        MAX_CONFIRMATIONS,
        response_loss,
        screened_search,
    )

    problem, reference, screen = screen_case
    ref = reference.verdict.metrics.summary()
    z0 = np.clip(np.asarray(problem.z_nominal), 0.0, 1.0)
    starts = {"config": z0}
    calls = []

    def agree(z):
        calls.append(z)
        return screen.summaries(z[None])[0]

    s = screened_search(screen, agree, lambda z: 0.0, starts, ref, 40)
    assert s.evaluations == len(calls) <= 1 + MAX_CONFIRMATIONS
    assert s.loss == pytest.approx(response_loss(agree(np.asarray(s.z)), ref))
    assert s.loss < 1.0
    assert "more simulations" not in s.how

    def peak_grows(z):
        out = dict(screen.summaries(z[None])[0])
        out["f_peak_mhz"] = ref["f_peak_mhz"] * (1.0 + float(np.sum(np.abs(z - z0))))
        return out

    s = screened_search(screen, peak_grows, lambda z: 0.0, starts, ref, 12)
    assert "more simulations" in s.how
    assert s.evaluations <= 12
    assert s.loss == pytest.approx(response_loss(peak_grows(np.asarray(s.z)), ref))
    assert s.ratios["f_peak_mhz"] <= 1.0 + 1e-9  # only the config's gains hold it


def test_no_screen_where_the_scenario_switches_the_network_or_the_equilibrium_moves():
    """The linear screen needs a fixed equilibrium and one network: a load step or ``droop``
    mode gets a reason (the search then runs on the simulations)."""
    from droopdesign.pipeline.response import linear_screen

    cfg = _config()
    sc = SimulationSpec(
        backend="phasor",
        fidelity=LEVEL,
        t_end_s=0.3,
        dt_s=1e-3,
        events=(EventSpec(t_s=0.1, kind="load_scale", target="2", value=1.2),),
    )
    stepped = replace(cfg, simulation=sc)
    run = run_simulation(stepped)

    def gains(z):
        return np.broadcast_to(np.array([[5e-4], [5e-4], [75.4]])[:, None, :], (3, len(z), 3))

    assert "switches the network" in linear_screen(stepped, run, gains, 1)
    droop = replace(stepped, operating_point=replace(cfg.operating_point, mode="droop"))
    assert "droop mode" in linear_screen(droop, run, gains, 1)

    def with_impedance(z):  # kp, kv, wf, Rv, Lv (`droopdesign.design.nonaffine`)
        return np.concatenate([gains(z), np.zeros((2, len(z), 3))])

    assert "more than kp, kv and wf" in linear_screen(stepped, run, with_impedance, 1)
