"""The phasor backend at the ``inverter_dynamics`` level: a small set-point step follows the
linear response of the level's A (expm), with both solvers (two independent right-hand
sides: casadi SX and numpy), and the run rests at the level's equilibrium without an event."""

from __future__ import annotations

import numpy as np
import pytest
from contract import test_levels as contract
from contract.test_simulators import _step_response
from test_inverter_level import DOCS, LEVEL

from droopdesign import names
from droopdesign.config import EventSpec, SimulationSpec
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.levels import build_level
from droopdesign.simulate import get_simulator

INVERTER = 1


def _run(doc_name: str, solver: str, step_rel: float, t_end_s: float = 0.3):
    cfg = contract._config(DOCS[doc_name], LEVEL)
    system = system_from_config(cfg)
    model = build_level(LEVEL, cfg, system)
    dp = step_rel * abs(model.op.p0_w[INVERTER])
    sc = SimulationSpec(
        backend=names.PHASOR,
        solver=solver,
        fidelity=LEVEL,
        t_end_s=t_end_s,
        dt_s=1e-3,
        events=(EventSpec(0.0, "p_step_w", system.network.inverter_names[INVERTER], dp),),
        rtol=1e-11,
        atol=1e-13,
    )
    res = get_simulator(names.PHASOR, solver).run(cfg, system, operating_point(system), sc)
    assert res.status == "ok", res.message
    g = system.gains
    b = np.zeros(model.x0.size)
    b[3 * INVERTER] = g.kp[INVERTER] * g.wf[INVERTER] * dp
    x0 = np.zeros(model.x0.size)  # the paper's law (the config's): Δω jumps by kp·ΔP0
    x0[3 * INVERTER] = g.kp[INVERTER] * dp if names.SETPOINT_AFTER_FILTER[cfg.setpoint] else 0.0
    lin = _step_response(model.state_matrix(), b, x0, res.t_s[::10])
    lin[res.t_s[::10] <= 0.0] = 0.0  # the sample at t = 0 holds the state before the step
    return model, res, lin, res.states_of(model.state_names)[::10] - np.asarray(model.x0)


@pytest.mark.parametrize("solver", names.SIMULATION_SOLVERS)
@pytest.mark.parametrize(
    "doc_name", ["case2+loops+Lc", "random4+loops", "case1_coupling, loops at DG1 only"]
)
def test_a_small_step_follows_the_levels_linear_response(doc_name, solver):
    _, _, lin, dev = _run(doc_name, solver, 1e-6)
    scale = np.max(np.abs(lin), axis=0)
    moving = scale > 1e-6 * np.max(scale)
    assert np.max(np.abs(dev - lin)[:, moving] / scale[moving]) < 1e-3


def test_droop_mode_with_virtual_impedance_follows_it_in_frequency_and_magnitude():
    """droop mode: the power-flow equilibrium is exact to its Newton tolerance (~1e-10 of the
    power scale), so the step is larger and, as EMT in the contract, Δω and |e| are compared
    (they do not rotate with the angle the step builds up)."""
    model, _, lin, dev = _run("case1+loops+Zv,droop", names.CVODES, 1e-4)
    n = model.system.n
    x0 = np.asarray(model.x0)
    ed, eq = x0[1 : 3 * n : 3], x0[2 : 3 * n : 3]
    mag = np.hypot(ed, eq)
    want = np.hstack(
        [lin[:, 0 : 3 * n : 3], (ed * lin[:, 1::3][:, :n] + eq * lin[:, 2::3][:, :n]) / mag]
    )
    x = dev + x0
    got = np.hstack(
        [dev[:, 0 : 3 * n : 3], np.hypot(x[:, 1 : 3 * n : 3], x[:, 2 : 3 * n : 3]) - mag]
    )
    scale = np.max(np.abs(want), axis=0)
    assert np.max(np.abs(got - want) / scale) < 5e-3


def test_outputs_are_measured_at_the_filter_output():
    model, res, _, _ = _run("case2+loops+Lc", names.CVODES, 0.0, t_end_s=0.05)
    n, nn = model.system.n, model.n_network
    x = np.asarray(model.x0)
    vo = x[3 * n + nn :].reshape(n, 8)[:, 6] + 1j * x[3 * n + nn :].reshape(n, 8)[:, 7]
    for i, name in enumerate(model.system.network.inverter_names):
        np.testing.assert_allclose(res.outputs[f"{name}.vo_ll_v"], abs(vo[i]), rtol=1e-9)
        np.testing.assert_allclose(res.outputs[f"{name}.p_w"], model.op.p_w[i], rtol=1e-7)
        np.testing.assert_allclose(res.outputs[f"{name}.q_var"], model.op.q_var[i], rtol=1e-6)
        np.testing.assert_allclose(res.outputs[f"{name}.v_ll_v"], abs(model.op.e[i]), rtol=1e-9)
