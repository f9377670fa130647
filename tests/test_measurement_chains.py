"""The measurement chains (issue 14, item 1): the three-phase E-PLL chain (``epll.chain =
"three_phase"``) meets the level contract, its EMT estimates carry no double-frequency ripple
(a balanced steady state gives constant measured P and Q, where the single-phase chain's
ripple), and its averaged level (``dynamic_network_epll``, exact with no ripple harmonics)
predicts the EMT run's least-damped mode, growth or decay rate included, to 2 %."""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest
from conftest import CONFIGS
from contract.test_levels import (
    test_a_is_the_jacobian_of_the_levels_own_rhs as test_three_phase_a_is_the_jacobian,
)
from contract.test_levels import test_batched_equals_single as test_three_phase_batched
from contract.test_levels import test_structural_zero_is_found as test_three_phase_structural
from netgen import to_toml

from droopdesign import names
from droopdesign.config import SimulationSpec, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.errors import ConfigError
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.components.epll import EpllGains, epll_chain_rhs, epll_rhs
from droopdesign.model.levels import build_level
from droopdesign.simulate import get_simulator
from droopdesign.simulate.emt import EmtSimulator
from droopdesign.validate import matrix_pencil, validate_run

__all__ = [  # the level contract, collected here against the three-phase chain's `built`
    "test_three_phase_a_is_the_jacobian",
    "test_three_phase_batched",
    "test_three_phase_structural",
]

LEVEL = names.DYNAMIC_NETWORK_EPLL
A0_PHASE = 480.0 * np.sqrt(2.0 / 3.0)


A0_LL = 480.0 * np.sqrt(2.0)


def _doc(case: str, chain: str, a0: float = A0_PHASE, **epll_and_droop) -> dict:
    doc = tomllib.loads((CONFIGS / f"{case}.toml").read_text())
    doc.pop("design", None)
    epll = {k: epll_and_droop.pop(k) for k in ("input", "normalization") if k in epll_and_droop}
    doc["droop"].update(epll_and_droop)
    doc["model"] = {
        "fidelity": LEVEL,
        "epll": {"a0_v": a0, "chain": chain, **epll},
    }
    return doc


def _config(case: str, chain: str, a0: float = A0_PHASE, **kw):
    return parse_config(to_toml(_doc(case, chain, a0, **kw)), f"{case}:{chain}")


#: The chains the contract is checked on here (the registry's run covers the default one).
CONTRACT = {
    "three_phase": (names.EPLL_THREE_PHASE, {}),
    "line_to_line": (names.EPLL_SINGLE_PHASE, {"input": "line_to_line"}),
    "ll_op_three_phase": (
        names.EPLL_THREE_PHASE,
        {"input": "line_to_line", "normalization": "operating_point"},
    ),
}


@pytest.fixture(
    scope="module",
    params=[(c, k) for c in ("paper_case1", "paper_case1_coupling") for k in CONTRACT],
    ids=str,
)
def built(request):
    case, key = request.param
    chain, kw = CONTRACT[key]
    config = _config(case, chain, **kw)
    system = system_from_config(config)
    return LEVEL, case, config, system, build_level(LEVEL, config, system)


def test_three_phase_level_has_no_ripple_states(built):
    _, _, config, _, model = built
    ripple = any("@cos" in s or "@sin" in s for s in model.state_names)
    assert ripple == (config.model.epll.chain == names.EPLL_SINGLE_PHASE)


def test_three_phase_update_is_the_average_of_the_single_phase_one():
    # balanced abc input: the three-phase E-PLL's derivatives at any instant equal the mean of
    # the single-phase E-PLL's over one ripple period (a second formulation of the average)
    g = EpllGains(200.0, 200.0**2 / A0_PHASE, 2 * 0.85 * 200.0 / A0_PHASE)
    amp, phase, a_hat, dw, psi = 280.0, 0.3, 270.0, 1.5, 0.25
    for th in np.linspace(0.0, 2.0, 7):
        xs = tuple(
            np.sqrt(2.0) * amp * np.cos(th + phase - s) for s in (0.0, 2 * np.pi / 3, 4 * np.pi / 3)
        )
        three = epll_chain_rhs(xs, a_hat, dw, psi, th, g)
        taus = th + np.pi * np.arange(64) / 64  # one period of the 2ω ripple
        one = epll_rhs(np.sqrt(2.0) * amp * np.cos(taus + phase), a_hat, dw, psi, taus, g)
        np.testing.assert_allclose(three, [np.mean(v) for v in one], rtol=1e-12, atol=1e-9)


def _emt(config, events=(), t_end=0.1):
    system = system_from_config(config)
    op = operating_point(system)
    sc = SimulationSpec(
        backend="emt",
        measurement=names.EPLL,
        epll=config.model.epll,
        t_end_s=t_end,
        dt_s=2e-4,
        rtol=1e-10,
        atol=1e-8,
        events=events,
    )
    res = get_simulator("emt", "cvodes").run(config, system, op, sc)
    assert res.status == "ok", res.message
    return res, system, op


def _measured(config, system, res) -> tuple[np.ndarray, np.ndarray]:
    """The E-PLL chain's P_m, Q_m (W, var; shape (N, n)) from the EMT states."""
    st = list(EmtSimulator.state_names(config, system, names.EPLL))
    x = np.asarray(res.states)
    out = []
    for inv in system.network.inverter_names:
        av, pv, ai, pi_ = (
            x[:, st.index(f"{inv}.epll_{s}")] for s in ("v_amp", "v_psi", "i_amp", "i_psi")
        )
        out.append(3.0 * av * ai * np.exp(1j * (pv - pi_)))
    s = np.array(out).T
    return s.real, s.imag


def _ripple(t: np.ndarray, y: np.ndarray, omega2: float) -> float:
    """Amplitude of the component at `omega2` (rad/s) of `y`: least squares against a smooth
    part (polynomial of degree 10 in t) plus cos, sin at `omega2`."""
    u = (t - t.mean()) / (t.max() - t.min()) * 2.0
    basis = np.column_stack(
        [np.polynomial.chebyshev.chebvander(u, 10), np.cos(omega2 * t), np.sin(omega2 * t)]
    )
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return float(np.hypot(coef[-2], coef[-1]))


def test_three_phase_chain_measures_constant_power_without_ripple():
    ripple = {}
    for chain in names.EPLL_CHAINS:
        config = _config("paper_case1", chain)
        # a balanced steady state: the measured powers are constant (both chains are locked)
        res, system, op = _emt(config, t_end=0.05)
        p, q = _measured(config, system, res)
        s_min = np.abs(np.asarray(op.p_w) + 1j * np.asarray(op.q_var)).min()
        assert max(np.ptp(p, axis=0).max(), np.ptp(q, axis=0).max()) < 1e-6 * s_min
        np.testing.assert_allclose(p.mean(axis=0), op.p_w, rtol=1e-6)
        # off lock (after a +2 % step of DG1's P0), the single-phase estimates ripple at 2ω
        step = (EventSpec(0.02, "p_step_rel", "DG1", 0.02),)
        res, system, op = _emt(config, step, t_end=0.1)
        p, _ = _measured(config, system, res)
        win = res.t_s > 0.03
        dp = 0.02 * float(op.p_w[0])
        ripple[chain] = _ripple(res.t_s[win], p[win, 0], 2.0 * op.omega_rad_s) / dp
    assert ripple[names.EPLL_THREE_PHASE] < 1e-3, ripple  # 2.5e-4: the smooth fit's leakage
    assert ripple[names.EPLL_SINGLE_PHASE] > 1e-2, ripple


def _least_damped_a(config) -> complex:
    system = system_from_config(config)
    lam = np.linalg.eigvals(build_level(LEVEL, config, system).state_matrix())
    lam = lam[np.abs(lam) > 1e-6]
    return complex(lam[np.argmax(lam.real)])


@pytest.mark.parametrize(
    ("case", "droop", "t_end"),
    [("paper_case1", {}, 0.4), ("paper_case2", {}, 0.4), ("paper_case1", {"kp": 1.0e-3}, 0.15)],
    ids=["case1", "case2", "case1-kp1e-3-grows"],
)
def test_three_phase_level_predicts_the_emt_mode(case, droop, t_end):
    config = _config(case, names.EPLL_THREE_PHASE, **droop)
    lam = _least_damped_a(config)
    assert (lam.real > 0) == bool(droop)  # the kp = 1e-3 case grows (+35.4 1/s)
    events = (
        EventSpec(0.02, "p_step_rel", "DG1", 1e-4),
        EventSpec(0.02, "q_step_rel", "DG3", 1e-4),
    )
    res, _, _ = _emt(config, events, t_end=t_end)  # linear: the growing run stops early
    i0 = int(np.searchsorted(res.t_s, 0.02)) + 5
    keys = [k for k in res.outputs if k.startswith("DG") and k.endswith((".p_w", ".q_var"))]
    x = np.array([res.outputs[k] for k in keys])[:, i0::5]
    ident = matrix_pencil(np.diff(x, axis=1), 1e-3, order=12)
    near = ident.eigenvalues[np.argmin(np.abs(ident.eigenvalues - lam))]
    assert abs(near - lam) < 0.02 * abs(lam), (near, lam)
    assert abs(near.real - lam.real) < 0.02 * abs(lam), (near, lam)  # the decay/growth rate


def test_chain_key_is_validated():
    doc = _doc("paper_case1", "three_phase")
    doc["model"]["epll"]["chain"] = "two_phase"
    with pytest.raises(ConfigError) as err:
        parse_config(to_toml(copy.deepcopy(doc)), "x.toml")
    assert "chain" in str(err.value) and "three_phase" in str(err.value)


def test_the_main_jobs_epll_validation_uses_the_chain_the_config_names():
    from droopdesign.pipeline import run_analysis
    from droopdesign.pipeline.design import epll_margins, validation_scenarios

    doc = tomllib.loads((CONFIGS / "paper_case1.toml").read_text())
    doc["simulation"]["epll"]["chain"] = "three_phase"
    # the main job validates by EMT with the low-pass only (its design is for that measurement:
    # unstable with the paper's single-phase E-PLLs); asked for, emt_epll runs the named chain
    doc["design"]["validate"] = ["phasor", "emt", "emt_epll"]
    config = parse_config(to_toml(doc), "paper_case1_3ph.toml")
    runs = dict(validation_scenarios(config, config.design))
    sc = runs["emt_epll"].simulation
    assert sc.measurement == names.EPLL and sc.epll.chain == names.EPLL_THREE_PHASE
    assert sc.epll == config.simulation.epll
    # the design's re-check on the E-PLL level is that chain's (−0.53 ± 136.7j at A0 = 480·√2,
    # docs/measurement_finding.md), and its record says which chain
    ep = epll_margins(run_analysis(config), 0.1)
    assert "three-phase chain, phase input" in ep["epll"]
    assert ep["decay_rate_all_1_s"] == pytest.approx(0.53, abs=0.01)


def _matched(lam: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """`lam` reordered to the nearest one-to-one match of `ref` (a sort by real part splits
    conjugate pairs whose real parts differ by rounding)."""
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(np.abs(ref[:, None] - lam[None, :]))
    return lam[cols[np.argsort(rows)]]


def _eigs(config) -> np.ndarray:
    system = system_from_config(config)
    return np.sort_complex(np.linalg.eigvals(build_level(LEVEL, config, system).state_matrix()))


@pytest.mark.parametrize("chain", names.EPLL_CHAINS)
def test_line_to_line_input_with_the_ll_a0_is_the_phase_input_with_the_phase_a0(chain):
    # v_ab is √3·v_a turned by 30° (and i_a − i_b likewise): with A0 scaled by √3 too, the
    # loops are the same, so A's eigenvalues are (the states only scale and turn)
    ll = _eigs(_config("paper_case1", chain, A0_LL, input="line_to_line"))
    ph = _matched(_eigs(_config("paper_case1", chain, A0_PHASE)), ll)
    np.testing.assert_allclose(ll, ph, rtol=0, atol=1e-8 * np.max(np.abs(ph)))
    # normalized at the operating point, the input's scale does not matter at all
    op_ll = _eigs(
        _config("paper_case1", chain, input="line_to_line", normalization="operating_point")
    )
    op_ph = _matched(_eigs(_config("paper_case1", chain, normalization="operating_point")), op_ll)
    np.testing.assert_allclose(op_ll, op_ph, rtol=0, atol=1e-8 * np.max(np.abs(op_ph)))
    # and that is A0 = each inverter's phase-voltage peak (≈ 391.9 V, not exactly): close
    assert np.max(np.abs(_matched(op_ph, ph) - ph)) < 0.02 * np.max(np.abs(ph))


def test_operating_point_normalization_runs_both_loops_at_the_design_gains():
    config = _config(
        "paper_case1",
        names.EPLL_SINGLE_PHASE,
        input="line_to_line",
        normalization="operating_point",
    )
    model = build_level(LEVEL, config, system_from_config(config))
    spec, lp = config.model.epll, model.loop
    x0 = np.asarray(model.x0)[model.n_base : model.n_base + 6 * 3].reshape(3, 6)
    for gains, amp in ((lp.voltage, x0[:, 0]), (lp.current, x0[:, 3])):
        peak = np.sqrt(2.0) * amp  # the E-PLL input's peak at lock
        np.testing.assert_allclose(gains.k2 * peak, spec.wn_rad_s**2, rtol=1e-9)
        np.testing.assert_allclose(gains.k3 * peak, 2 * spec.xi * spec.wn_rad_s, rtol=1e-9)


@pytest.mark.parametrize(
    ("chain", "kw"),
    [
        (names.EPLL_SINGLE_PHASE, {"input": "line_to_line"}),
        (names.EPLL_THREE_PHASE, {"input": "line_to_line", "normalization": "operating_point"}),
    ],
    ids=["single-ll", "three-ll-op"],
)
def test_line_to_line_chains_level_predicts_the_emt_mode(chain, kw):
    config = _config("paper_case1", chain, A0_LL, **kw)
    lam = _least_damped_a(config)
    events = (
        EventSpec(0.02, "p_step_rel", "DG1", 1e-4),
        EventSpec(0.02, "q_step_rel", "DG3", 1e-4),
    )
    res, _, _ = _emt(config, events, t_end=0.4)
    i0 = int(np.searchsorted(res.t_s, 0.02)) + 5
    keys = [k for k in res.outputs if k.startswith("DG") and k.endswith((".p_w", ".q_var"))]
    x = np.array([res.outputs[k] for k in keys])[:, i0::5]
    ident = matrix_pencil(np.diff(x, axis=1), 1e-3, order=12)
    near = ident.eigenvalues[np.argmin(np.abs(ident.eigenvalues - lam))]
    # the single-phase chain's level leaves out the ripple the low-pass passes on (1–2 1/s,
    # docs/epll_model.md): 2 % of |λ| is ≈ 3 1/s
    assert abs(near - lam) < 0.02 * abs(lam), (near, lam)


@pytest.mark.parametrize("key", list(CONTRACT))
def test_phasor_backends_casadi_rhs_is_the_levels_rhs(key):
    # the phasor backend (CVODES) integrates the composition of the level's components: equal
    # to the level's own numpy right-hand side away from the equilibrium too
    from composedref import phasor_rhs_against_level

    chain, kw = CONTRACT[key]
    config = _config("paper_case1", chain, A0_LL, **kw)
    system = system_from_config(config)
    em = build_level(LEVEL, config, system)
    got, want = phasor_rhs_against_level(em, config, system, LEVEL)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.max(np.abs(want)))


def test_three_phase_chain_simulates_in_both_backends_and_passes():
    # a user simulating case I with the three-phase chain (E-PLLs ten times faster than the
    # paper's, stable: −25.6 ± 145.2j): the phasor run of the level and the EMT run agree and
    # both verdicts, judged on the chain's own A, pass
    doc = _doc("paper_case1", names.EPLL_THREE_PHASE)
    doc["model"]["epll"].update(k1=2000.0, wn_rad_s=2000.0)
    config = parse_config(to_toml(doc), "case1_3ph_fast.toml")
    system = system_from_config(config)
    op = operating_point(system)
    runs = {}
    for backend in (names.PHASOR, names.EMT):
        sc = SimulationSpec(
            backend=backend,
            fidelity=LEVEL,
            measurement=names.EPLL,
            epll=config.model.epll,
            t_end_s=0.4,
            dt_s=2e-4,
            rtol=1e-9,
            atol=1e-7,
            events=(EventSpec(0.1, "p_step_rel", "DG2", 0.1),),
        )
        res = get_simulator(backend, "cvodes").run(config, system, op, sc)
        v = validate_run(config, system, op, sc, res)
        assert v.passed and v.model_level == LEVEL and v.growth is None, (backend, v.reasons)
        runs[backend] = res
    p_ph, p_emt = (np.asarray(runs[b].outputs["DG2.p_w"]) for b in (names.PHASOR, names.EMT))
    step = 0.1 * float(op.p_w[1])
    assert np.max(np.abs(p_ph - p_emt)) < 0.05 * step
