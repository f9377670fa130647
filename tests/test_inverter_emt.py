"""EMT with the averaged converter (inner loops in each controller's dq frame, LC filter and
network in abc) against the ``inverter_dynamics`` level: it rests at the level's equilibrium,
and the modes a set-point step excites, identified by the matrix pencil, are eigenvalues of the
level's A (2 %), on the Pogaku case and on paper case I with Pogaku's filter and loops."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import CONFIGS
from contract import test_levels as contract
from test_inverter_level import DOCS, LEVEL
from twosolvers import assert_solvers_agree

from droopdesign import names
from droopdesign.config import EventSpec, SimulationSpec, load_config
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.levels import build_level
from droopdesign.simulate import get_simulator
from droopdesign.validate import matrix_pencil

T_STEP = 0.02
#: The runs' tolerances (voltages V and currents A, Δω rad/s for atol).
RTOL, ATOL = 1e-9, 1e-7


def _case(name: str):
    if name == "pogaku":
        return load_config(CONFIGS / "pogaku_microgrid.toml")
    return contract._config(DOCS[name], LEVEL)


def _spec(system, t_end: float, step_w: float, solver: str = names.CVODES) -> SimulationSpec:
    """EMT at this level, a step of `step_w` (W) in the first inverter's P0 at `T_STEP`."""
    inv = system.network.inverter_names[0]
    return SimulationSpec(
        backend=names.EMT,
        solver=solver,
        fidelity=LEVEL,
        t_end_s=t_end,
        dt_s=2e-4,
        rtol=RTOL,
        atol=ATOL,
        events=(EventSpec(T_STEP, "p_step_w", inv, step_w),),
    )


def _run(config, t_end: float, step_w: float, solver: str = names.CVODES):
    system = system_from_config(config)
    model = build_level(LEVEL, config, system)
    sc = _spec(system, t_end, step_w, solver)
    res = get_simulator(names.EMT, solver).run(config, system, operating_point(system), sc)
    assert res.status == "ok", res.message
    assert res.level == LEVEL
    return model, res


@pytest.mark.parametrize("case", ["pogaku", "case1_coupling+loops"])
def test_emt_identified_modes_are_the_levels_eigenvalues(case):
    config = _case(case)
    model, res = _run(config, 1.0, 500.0)
    i0 = int(np.searchsorted(res.t_s, T_STEP)) + 5
    keys = [k for k in res.outputs if k.endswith((".p_w", ".q_var")) and not k.startswith("load")]
    sig = np.array([res.outputs[k][i0::5] - res.outputs[k][-1] for k in keys])
    ident = matrix_pencil(sig, 1e-3, order=16)
    lam = np.linalg.eigvals(model.state_matrix())
    strong = [z for z, en in zip(ident.eigenvalues, ident.energy, strict=True) if en > 0.05]
    assert len(strong) >= 3
    for z in strong:
        assert np.min(np.abs(lam - z)) < 0.02 * abs(z), (z, lam[np.argmin(np.abs(lam - z))])


def test_emt_rests_at_the_levels_equilibrium_before_the_step():
    config = _case("pogaku")
    model, res = _run(config, 0.05, 500.0)
    before = res.t_s < T_STEP
    for i, name in enumerate(model.system.network.inverter_names):
        for key, want in (("p_w", model.op.p_w[i]), ("q_var", model.op.q_var[i])):
            got = res.outputs[f"{name}.{key}"][before]
            assert np.max(np.abs(got - want)) < 1e-6 * np.max(np.abs(model.op.p_w)), (name, key)
        # at rest the solver only adds its local error, rtol·|x| + atol a step (ten steps'
        # worth allowed: measured 0.05 of it for |V|, 0.01 for f); a level's equilibrium that
        # is not the EMT model's would drift far more within the 20 ms
        f0 = model.op.omega_rad_s / (2 * np.pi)
        f_tol = 10 * ATOL / (2 * np.pi)  # Δω ≈ 0 at rest: its error is atol's
        assert np.max(np.abs(res.outputs[f"{name}.f_hz"][before] - f0)) < f_tol, name
        v0 = abs(model.op.e[i])
        v_tol = 10 * (RTOL * v0 + ATOL)
        assert np.max(np.abs(res.outputs[f"{name}.v_ll_v"][before] - v0)) < v_tol, name


def test_emt_cvodes_and_scipy_agree():
    """Two right-hand sides (casadi SX and numpy) of the same averaged model, within the two
    solvers' own error estimates (tests/twosolvers.py)."""
    config = _case("pogaku")
    system = system_from_config(config)
    op = operating_point(system)

    def run(solver: str, spec: SimulationSpec):
        spec = dataclasses.replace(spec, solver=solver)
        return get_simulator(names.EMT, solver).run(config, system, op, spec)

    def powers(name: str) -> bool:  # within 20 ms of the step only these move far (|V|: 1 mV)
        return name.endswith((".p_w", ".q_var")) and not name.startswith("load")

    assert_solvers_agree(run, _spec(system, 0.04, 500.0), moving=powers)


@pytest.mark.parametrize("backend", [names.PHASOR, names.EMT])
def test_the_verdict_judges_the_run_against_this_levels_model(backend):
    from droopdesign.validate import validate_run

    config = _case("pogaku")
    system = system_from_config(config)
    sc = SimulationSpec(
        backend=backend,
        fidelity=LEVEL,
        t_end_s=1.5,
        dt_s=5e-4,
        events=(EventSpec(0.05, "p_step_w", "DG1", 2000.0),),
    )
    op = operating_point(system)
    res = get_simulator(backend, names.CVODES).run(config, system, op, sc)
    verdict = validate_run(config, system, op, sc, res)
    assert verdict.model_level == LEVEL
    assert verdict.passed, verdict.reasons
    lam = np.linalg.eigvals(build_level(LEVEL, config, system).state_matrix())
    assert len(verdict.model_eigenvalues) == lam.size - 1  # this level's A (structural dropped)
