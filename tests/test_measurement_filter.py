""" "The E-PLL is the filter" (issue 14, item 1, third bullet; ``epll.filter = "epll"``): no
low-pass in series, the droop law reads the three-phase E-PLLs' P and Q, wf sets their
amplitude loops (k1 = wf/√2). Checks: with the E-PLLs replaced by a first-order tracker of S
the model is the ``dynamic_network`` level (eigenvalues to 1e-9); the model's A is the
Jacobian of its own right-hand side, has the structural zero and is affine in its coefficients
[1, wf, kp, kv', kv'·wf]; its least-damped modes are those of an EMT run with the same chain
(growth included, to 2 %); the key's rules."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from conftest import CONFIGS
from contract.test_levels import test_a_is_the_jacobian_of_the_levels_own_rhs as test_level_a
from contract.test_levels import test_batched_equals_single as test_level_batched
from contract.test_levels import test_structural_zero_is_found as test_level_structural
from netgen import to_toml
from refmodel import central_jacobian, match

from droopdesign import names
from droopdesign.analysis.levels import level_analysis
from droopdesign.config import EpllSpec, SimulationSpec, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.errors import ConfigError
from droopdesign.model import Gains, operating_point, system_from_config
from droopdesign.model.dynamic import build_dynamic_model
from droopdesign.model.epll_filter import TRACKER_BLOCK, build_epll_filter_model
from droopdesign.model.levels import build_level
from droopdesign.simulate import get_simulator
from droopdesign.validate import matrix_pencil, validate_run

__all__ = ["test_level_a", "test_level_batched", "test_level_structural"]  # the contract

SPEC = EpllSpec(chain=names.EPLL_THREE_PHASE, filter=names.EPLL)
A0_PHASE = 480.0 * np.sqrt(2.0 / 3.0)


def _config(case: str):
    return parse_config((CONFIGS / f"{case}.toml").read_text(), case)


@pytest.fixture(scope="module", params=["paper_case1", "paper_case2", "paper_case1_coupling"])
def filt(request):
    config = _config(request.param)
    system = system_from_config(config)
    return config, system, build_epll_filter_model(config, system, epll=SPEC)


def _level_config(case: str, a0: float = A0_PHASE):
    doc = tomllib.loads((CONFIGS / f"{case}.toml").read_text())
    doc.pop("design", None)
    epll = {"a0_v": a0, "chain": "three_phase", "filter": "epll"}
    doc["model"] = {"fidelity": names.DYNAMIC_NETWORK_EPLL, "epll": epll}
    return parse_config(to_toml(doc), f"{case}:filter")


@pytest.fixture(scope="module", params=["paper_case1", "paper_case1_coupling"])
def built(request):
    """The level contract's `built` for ``dynamic_network_epll`` with ``filter = "epll"``."""
    config = _level_config(request.param)
    system = system_from_config(config)
    level = names.DYNAMIC_NETWORK_EPLL
    return level, request.param, config, system, build_level(level, config, system)


@pytest.mark.parametrize("case", ["paper_case1", "paper_case2", "paper_case1_coupling"])
def test_with_a_first_order_tracker_it_is_the_dynamic_network_level(case):
    config = _config(case)
    system = system_from_config(config)
    tracker = build_epll_filter_model(config, system, epll=SPEC, block=TRACKER_BLOCK)
    dyn = build_dynamic_model(config, system)
    for scale in (1.0, 0.7):
        g = Gains(system.gains.kp * scale, system.gains.kv / scale, system.gains.wf * scale)
        lam_t, lam_d = match(
            np.linalg.eigvals(tracker.state_matrix(g)), np.linalg.eigvals(dyn.state_matrix(g))
        )
        np.testing.assert_allclose(lam_t, lam_d, rtol=0, atol=1e-9 * np.max(np.abs(lam_d)))


def test_a_is_the_jacobian_of_its_own_rhs(filt):
    _, _, model = filt
    a, x0 = model.state_matrix(), np.asarray(model.x0)
    assert np.max(np.abs(model.rhs(x0))) < 1e-8 * np.max(np.abs(a @ np.maximum(np.abs(x0), 1)))
    jac = central_jacobian(model.rhs, x0, 1e-4 * np.maximum(np.abs(x0), 1.0))
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-6 * np.max(np.abs(a)))
    assert len(model.state_names) == a.shape[0] == x0.size


def test_structural_zero_and_affine_in_its_coefficients(filt):
    _, system, model = filt
    a = model.state_matrix()
    v = model.structural_vector()
    assert np.max(np.abs(a @ v)) < 1e-9 * np.max(np.abs(a)) * np.max(np.abs(model.x0))
    g = system.gains
    rng = np.random.default_rng(3)
    for _ in range(2):  # the affine basis against the Jacobian at other gains
        s = rng.uniform(0.5, 2.0, (3, system.n))
        gains = Gains(g.kp * s[0], g.kv * s[1], g.wf * s[2])
        jac = central_jacobian(
            lambda x, gg=gains: model.rhs(x, gg),
            np.asarray(model.x0),
            1e-4 * np.maximum(np.abs(model.x0), 1.0),
        )
        single = model.state_matrix(gains)
        np.testing.assert_allclose(single, jac, rtol=0, atol=1e-6 * np.max(np.abs(single)))


def _least_damped(model) -> np.ndarray:
    lam = np.linalg.eigvals(model.state_matrix())
    lam = lam[(np.abs(lam) > 1e-6) & (lam.imag >= 0)]
    return lam[np.argsort(-lam.real)]


def test_the_model_predicts_the_emt_modes_growth_included():
    config = _config("paper_case1")
    system = system_from_config(config)
    lam = _least_damped(build_epll_filter_model(config, system, epll=SPEC))[:2]
    assert lam[0].real > 0  # the paper's gains with the E-PLL as the filter: case I grows
    sc = SimulationSpec(
        backend="emt",
        measurement=names.EPLL,
        epll=SPEC,
        t_end_s=0.15,
        dt_s=2e-4,
        rtol=1e-10,
        atol=1e-8,
        events=(
            EventSpec(0.02, "p_step_rel", "DG1", 1e-4),
            EventSpec(0.02, "q_step_rel", "DG3", 1e-4),
        ),
    )
    op = operating_point(system)
    res = get_simulator("emt", "cvodes").run(config, system, op, sc)
    assert res.status == "ok", res.message
    verdict = validate_run(config, system, op, sc, res)  # judged on this chain's A
    assert not verdict.passed and verdict.reasons[0].startswith("unstable: grows")
    m = build_epll_filter_model(config, system, epll=SPEC).x0.size  # 3 + 12 + 18 states
    assert verdict.model_level == names.DYNAMIC_NETWORK_EPLL
    assert len(verdict.model_eigenvalues) == m - 1 == 32
    i0 = int(np.searchsorted(res.t_s, 0.02)) + 5
    keys = [k for k in res.outputs if k.startswith("DG") and k.endswith((".p_w", ".q_var"))]
    x = np.array([res.outputs[k] for k in keys])[:, i0::5]
    ident = matrix_pencil(np.diff(x, axis=1), 1e-3, order=12).eigenvalues
    for mode in lam:
        near = ident[np.argmin(np.abs(ident - mode))]
        assert abs(near - mode) < 0.02 * abs(mode), (near, mode)
        assert abs(near.real - mode.real) < 0.02 * abs(mode), (near, mode)


def test_filter_key_rules():
    doc = tomllib.loads((CONFIGS / "paper_case1.toml").read_text())
    doc.pop("design", None)
    doc["simulation"] = {"backend": "emt", "measurement": "epll", "epll": {"filter": "epll"}}
    with pytest.raises(ConfigError, match="filter.*three_phase"):
        parse_config(to_toml(doc), "c")
    doc["simulation"]["epll"]["chain"] = "three_phase"
    assert parse_config(to_toml(doc), "c").simulation.epll.filter == names.EPLL
    doc["model"] = {"fidelity": "dynamic_network_epll", "epll": dict(doc["simulation"]["epll"])}
    config = parse_config(to_toml(doc), "c")
    model = build_level(names.DYNAMIC_NETWORK_EPLL, config, system_from_config(config))
    assert model.state_groups.count("droop") == 3 and "voltage" not in model.state_groups


def test_eigenvalue_sensitivities_are_the_derivatives_of_the_eigenvalues():
    config = _level_config("paper_case1")
    system = system_from_config(config)
    an = level_analysis(config, system, names.DYNAMIC_NETWORK_EPLL)
    lam = np.asarray(an.modes.eigenvalues)
    k = int(np.argmax(np.where(np.asarray(an.modes.structural), -np.inf, lam.real)))
    g = system.gains
    for j, (name, h) in enumerate((("kp", 1e-8), ("kv", 1e-8), ("wf", 1e-3))):
        vals = {x: np.array(getattr(g, x), float) for x in ("kp", "kv", "wf")}
        out = []
        for sign in (1.0, -1.0):
            v = {x: y.copy() for x, y in vals.items()}
            v[name][1] += sign * h  # DG2's gain
            a = an.model.state_matrix(Gains(v["kp"], v["kv"], v["wf"]))
            mu = np.linalg.eigvals(a)
            out.append(mu[np.argmin(np.abs(mu - lam[k]))])
        fd = (out[0] - out[1]) / (2 * h)
        sens = np.asarray(an.sensitivities)[k, 1, j]
        assert abs(sens - fd) < 1e-5 * abs(fd) + 1e-9, (name, sens, fd)


@pytest.mark.parametrize("case", ["paper_case1", "paper_case1_coupling"])
def test_phasor_backends_casadi_rhs_is_the_models_rhs(case):
    # the phasor backend integrates the E-PLL-filter component's chain: off the equilibrium,
    # both formulations of the E-PLLs away from lock agree
    from composedref import phasor_rhs_against_level

    config = _config(case)
    system = system_from_config(config)
    model = build_epll_filter_model(config, system, epll=SPEC)
    for seed in (1, 2, 3):
        got, ref = phasor_rhs_against_level(
            model, config, system, names.DYNAMIC_NETWORK_EPLL, epll=SPEC, seed=seed
        )
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_phasor_run_follows_the_emt_run_with_the_same_chain():
    config = _config("paper_case1")
    system = system_from_config(config)
    op = operating_point(system)
    events = (
        EventSpec(0.02, "p_step_rel", "DG1", 1e-4),
        EventSpec(0.02, "q_step_rel", "DG3", 1e-4),
    )
    runs = {}
    for backend in (names.PHASOR, names.EMT):
        sc = SimulationSpec(
            backend=backend,
            fidelity=names.DYNAMIC_NETWORK_EPLL,
            measurement=names.EPLL,
            epll=SPEC,
            t_end_s=0.1,
            dt_s=2e-4,
            rtol=1e-10,
            atol=1e-8,
            events=events,
        )
        runs[backend] = get_simulator(backend, "cvodes").run(config, system, op, sc)
        assert runs[backend].status == "ok", runs[backend].message
    for key in ("DG1.p_w", "DG3.q_var", "DG1.f_hz", "DG2.v_ll_v"):
        ph, emt = runs[names.PHASOR].outputs[key], runs[names.EMT].outputs[key]
        excursion = np.max(np.abs(emt - emt[0]))
        assert np.max(np.abs(ph - emt)) < 0.01 * excursion, key  # measured: 7e-4 of it
    # network events too (the composition's jump acts on the network states alone):
    # tests/test_composed_phasor.py::test_the_epll_filter_composition_follows_emt_through_a_load_step


def test_a_design_or_sweep_on_the_filter_chains_level_is_accepted():
    # refused until the design and the sweep counted modes by the model's own state groups
    # (tests/test_design_filter.py checks their numbers)
    text = _level_config_text("paper_case1")
    design = '[design]\nfidelity = "dynamic_network_epll"\nkp = [1e-4, 1e-3]\n'
    assert parse_config(text + design, "c").design.fidelity == names.DYNAMIC_NETWORK_EPLL
    sweep = (
        '[sweep]\nfidelity = "dynamic_network_epll"\n\n'
        '[[sweep.axes]]\nparam = "kp"\nmin = 1e-4\nmax = 1e-3\npoints = 3\n'
    )
    assert parse_config(text + sweep, "c").sweep.fidelity == names.DYNAMIC_NETWORK_EPLL


def _level_config_text(case: str) -> str:
    doc = tomllib.loads((CONFIGS / f"{case}.toml").read_text())
    doc.pop("design", None)
    doc.pop("sweep", None)
    doc["model"] = {
        "fidelity": names.DYNAMIC_NETWORK_EPLL,
        "epll": {"chain": "three_phase", "filter": "epll"},
    }
    return to_toml(doc)


def test_emt_refuses_the_filter_chain_with_capacitance_at_an_inverter_bus():
    doc = tomllib.loads((CONFIGS / "paper_case1.toml").read_text())
    doc.pop("design", None)
    doc["lines"][0]["b_siemens"] = 1e-4  # a pi section: capacitance at inverter buses 1 and 2
    config = parse_config(to_toml(doc), "pi")
    system = system_from_config(config)
    sc = SimulationSpec(backend=names.EMT, measurement=names.EPLL, epll=SPEC, t_end_s=0.01)
    with pytest.raises(ConfigError, match="simulation.epll.filter"):
        get_simulator(names.EMT, "cvodes").run(config, system, operating_point(system), sc)


@pytest.mark.parametrize("backend", [names.PHASOR, names.EMT])
def test_a_growing_filter_chain_run_stops_where_its_droop_law_leaves_the_band(backend):
    """With the E-PLL as the filter Δω and |E| are the algebraic law of the E-PLLs' powers
    (EMT holds their state slots): the divergence check reads the law, so a growing run (case I,
    the paper's gains and ωn = 200 rad/s, A0 LL: +22.96 1/s, docs/measurement_finding.md)
    stops as diverged with every returned frequency inside the band, not "ok" far outside it
    (EMT read the held slots: "ok" to 1 s with DG frequencies 37.9 Hz off)."""
    from droopdesign.simulate.integrate import DIVERGENCE_FREQ_REL

    config = _level_config("paper_case1", a0=480.0 * np.sqrt(2.0))
    system = system_from_config(config)
    sc = SimulationSpec(
        backend=backend,
        fidelity=names.DYNAMIC_NETWORK_EPLL,
        measurement=names.EPLL,
        epll=config.model.epll,
        t_end_s=1.0,
        dt_s=1e-4,
        rtol=1e-8,
        atol=1e-6,
        events=(EventSpec(0.02, "p_step_rel", "DG1", 0.01),),
    )
    res = get_simulator(backend, "cvodes").run(config, system, operating_point(system), sc)
    assert res.status == "diverged", (res.status, res.message)
    f = np.array([res.outputs[f"{inv.name}.f_hz"] for inv in config.inverters])
    band = DIVERGENCE_FREQ_REL * config.system.frequency_hz
    dev = np.max(np.abs(f - f[:, :1]))  # Δω/2π: from the equilibrium the run starts at
    assert 0.5 * band < dev <= band  # it grew to the band (from a 1 % step) and stopped there
    assert res.t_s[-1] < sc.t_end_s
