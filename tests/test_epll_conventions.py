"""E-PLL conventions as options (issue 21, item 4): ``epll.combine`` (the three-phase chain's
three updates averaged or summed) and ``epll.phase_loop`` (with ``filter = "epll"``, the phase
loop's ωn its own ``wn_rad_s`` or tied to wf).

References: the component's summed update against three times its mean and against the
single-phase E-PLL averaged over one ripple period (a second formulation); each new key's A
against the central-difference Jacobian of its own right-hand side (the level contract, and
with the tie at other gains, where A is quadratic in wf) and its sensitivities against finite
differences of the eigenvalues; A's least-damped mode against the mode identified from an EMT
run with the same chain (EMT sums or averages the three phases' updates literally and sets ωn
from wf in its own gains); the key rules.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from conftest import CONFIGS
from contract.test_levels import test_a_is_the_jacobian_of_the_levels_own_rhs as test_level_a
from contract.test_levels import test_batched_equals_single as test_level_batched
from contract.test_levels import test_structural_zero_is_found as test_level_structural
from netgen import to_toml
from refmodel import central_jacobian

from droopdesign import names
from droopdesign.analysis.levels import level_analysis
from droopdesign.config import SimulationSpec, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.errors import ConfigError
from droopdesign.model import Gains, operating_point, system_from_config
from droopdesign.model.components.epll import EpllGains, epll_chain_rhs, epll_rhs
from droopdesign.model.levels import build_level
from droopdesign.simulate import get_simulator
from droopdesign.validate import matrix_pencil

__all__ = ["test_level_a", "test_level_batched", "test_level_structural"]  # the contract

LEVEL = names.DYNAMIC_NETWORK_EPLL
A0_LL = 480.0 * np.sqrt(2.0)
#: The chains checked here: the summing three-phase chain with the series low-pass, and the
#: E-PLL as the filter with its phase loop tied to wf (with the mean, and with the sum).
CHAINS = {
    "sum": {"chain": "three_phase", "combine": "sum"},
    "filter, tied": {"chain": "three_phase", "filter": "epll", "phase_loop": "wf"},
    "filter, tied, sum": {
        "chain": "three_phase", "filter": "epll", "phase_loop": "wf", "combine": "sum",
    },
}  # fmt: skip


def _doc(case: str, **epll) -> dict:
    doc = tomllib.loads((CONFIGS / f"{case}.toml").read_text())
    doc.pop("design", None)
    doc["model"] = {"fidelity": LEVEL, "epll": {"a0_v": A0_LL, **epll}}
    return doc


def _config(case: str, **epll):
    return parse_config(to_toml(_doc(case, **epll)), f"{case}:{epll}")


@pytest.fixture(
    scope="module",
    params=[(c, k) for c in ("paper_case1", "paper_case1_coupling") for k in CHAINS],
    ids=str,
)
def built(request):
    case, key = request.param
    config = _config(case, **CHAINS[key])
    system = system_from_config(config)
    return LEVEL, case, config, system, build_level(LEVEL, config, system)


def test_the_summed_updates_are_three_times_the_mean_and_the_average_at_three_times_the_gains():
    g = EpllGains(200.0, 200.0**2 / A0_LL, 2 * 0.85 * 200.0 / A0_LL)
    g3 = EpllGains(3 * g.k1, 3 * g.k2, 3 * g.k3)
    amp, phase, a_hat, dw, psi = 280.0, 0.3, 270.0, 1.5, 0.25
    for th in np.linspace(0.0, 2.0, 5):
        xs = tuple(
            np.sqrt(2.0) * amp * np.cos(th + phase - s) for s in (0.0, 2 * np.pi / 3, 4 * np.pi / 3)
        )
        summed = epll_chain_rhs(xs, a_hat, dw, psi, th, g, combine=names.EPLL_SUM)
        mean = epll_chain_rhs(xs, a_hat, dw, psi, th, g)
        # the error-driven updates add up; the phase integrates ω̂ once
        np.testing.assert_allclose(summed[:2], 3 * np.asarray(mean[:2]), rtol=1e-13)
        np.testing.assert_allclose(summed[2] - dw, 3 * (mean[2] - dw), rtol=1e-12)
        taus = th + np.pi * np.arange(64) / 64  # one period of the 2ω ripple
        one = epll_rhs(np.sqrt(2.0) * amp * np.cos(taus + phase), a_hat, dw, psi, taus, g3)
        np.testing.assert_allclose(summed, [np.mean(v) for v in one], rtol=1e-12, atol=1e-9)
    with pytest.raises(ValueError, match="combine"):
        epll_chain_rhs(xs, a_hat, dw, psi, 0.0, g, combine="median")


@pytest.mark.parametrize("case", ["paper_case1", "paper_case1_coupling"])
def test_the_tied_filter_model_is_its_jacobian_at_other_gains_and_its_sensitivities(case):
    """With ωn = wf the E-PLL rows are quadratic in wf (k2 ∝ wf²): the basis's wf² parts are
    checked against the Jacobian of the rhs at gains away from the configured ones, and
    ∂λ/∂(kp, kv, wf) against central differences of the eigenvalue."""
    config = _config(case, **CHAINS["filter, tied"])
    system = system_from_config(config)
    an = level_analysis(config, system, LEVEL)
    model, g = an.model, system.gains
    rng = np.random.default_rng(7)
    for _ in range(2):
        s = rng.uniform(0.5, 2.0, (3, system.n))
        gains = Gains(g.kp * s[0], g.kv * s[1], g.wf * s[2])
        x0 = np.asarray(model.x0)
        jac = central_jacobian(lambda x, gg=gains: model.rhs(x, gg), x0, 1e-4 * np.maximum(x0, 1))
        single = model.state_matrix(gains)
        np.testing.assert_allclose(single, jac, rtol=0, atol=1e-6 * np.max(np.abs(single)))
    lam = np.asarray(an.modes.eigenvalues)
    k = int(np.argmax(np.where(np.asarray(an.modes.structural), -np.inf, lam.real)))
    for j, (name, h) in enumerate((("kp", 1e-8), ("kv", 1e-8), ("wf", 1e-3))):
        out = []
        for sign in (1.0, -1.0):
            v = {x: np.array(getattr(g, x), float) for x in ("kp", "kv", "wf")}
            v[name][1] += sign * h  # DG2's gain
            mu = np.linalg.eigvals(model.state_matrix(Gains(v["kp"], v["kv"], v["wf"])))
            out.append(mu[np.argmin(np.abs(mu - lam[k]))])
        fd = (out[0] - out[1]) / (2 * h)
        sens = np.asarray(an.sensitivities)[k, 1, j]
        assert abs(sens - fd) < 1e-5 * abs(fd) + 1e-9, (name, sens, fd)


def _identified(config, t_end: float):
    """The modes identified (matrix pencil) from an EMT run with `config`'s chain after
    +0.01 % steps of DG1's P0 and DG3's Q0 (the linear range)."""
    system = system_from_config(config)
    sc = SimulationSpec(
        backend="emt",
        measurement=names.EPLL,
        epll=config.model.epll,
        t_end_s=t_end,
        dt_s=2e-4,
        rtol=1e-10,
        atol=1e-8,
        events=(
            EventSpec(0.02, "p_step_rel", "DG1", 1e-4),
            EventSpec(0.02, "q_step_rel", "DG3", 1e-4),
        ),
    )
    res = get_simulator("emt", "cvodes").run(config, system, operating_point(system), sc)
    assert res.status == "ok", res.message
    i0 = int(np.searchsorted(res.t_s, 0.02)) + 5
    keys = [k for k in res.outputs if k.startswith("DG") and k.endswith((".p_w", ".q_var"))]
    x = np.array([res.outputs[k] for k in keys])[:, i0::5]
    return matrix_pencil(np.diff(x, axis=1), 1e-3, order=12)


def _eigenvalues(config) -> np.ndarray:
    return np.linalg.eigvals(build_level(LEVEL, config, system_from_config(config)).state_matrix())


@pytest.mark.parametrize(
    ("key", "default", "t_end"),
    [
        ("sum", {"chain": "three_phase"}, 0.4),
        ("filter, tied", {**CHAINS["filter, tied"], "phase_loop": "own"}, 0.3),
    ],
    ids=["sum", "filter-tied"],
)
def test_each_keys_a_predicts_the_emt_modes_of_its_chain(key, default, t_end):
    """Case I, EMT with the same chain (EMT sums the three phases' updates literally and sets
    ωn from wf in its own gains): every well-excited identified mode is an eigenvalue of the
    key's A to 2 % (the tolerance of the E-PLL levels' EMT checks), and not every one is an
    eigenvalue of the default convention's A. The summing chain's least-damped mode (−16.72 ±
    145.57j; averaged −0.53 ± 136.67j) is identified itself; the tied filter's least-damped
    modes are a cluster of three near −37 ± 43.8j (one per inverter) that a 0.3 s pencil of
    order 12 does not resolve, so there its four well-excited modes (−57 ± 339j, −41 ± 366j,
    −48 ± 168j, −43 ± 89j; ωn = 200 grows at +22.96 ± 377.81j) are checked."""
    config = _config("paper_case1", **CHAINS[key])
    lam, lam_default = _eigenvalues(config), _eigenvalues(_config("paper_case1", **default))
    ident = _identified(config, t_end)
    strong = [z for z, en in zip(ident.eigenvalues, ident.energy, strict=True) if en > 0.05]
    assert len(strong) >= 3
    for z in strong:
        assert np.min(np.abs(lam - z)) < 0.02 * abs(z), z
    assert max(np.min(np.abs(lam_default - z)) / abs(z) for z in strong) > 0.05
    if key == "sum":
        top = complex(lam[np.argmax(np.where(np.abs(lam) > 1e-6, lam.real, -np.inf))])
        near = ident.eigenvalues[np.argmin(np.abs(ident.eigenvalues - top))]
        assert abs(near - top) < 0.02 * abs(top), (near, top)
        assert abs(near.real - top.real) < 0.02 * abs(top), (near, top)  # the decay rate


@pytest.mark.parametrize("key", ["filter, tied", "filter, tied, sum"])
def test_phasor_backends_casadi_rhs_is_the_models_rhs(key):
    """The phasor backend's casadi E-PLLs (the E-PLL-filter component's chain on balanced
    samples, combined as the key says, gains from `filter_gains`) against the model's
    closed-form average."""
    from composedref import phasor_rhs_against_level

    config = _config("paper_case1", **CHAINS[key])
    system = system_from_config(config)
    model = build_level(LEVEL, config, system)
    for seed in (2, 3):
        got, ref = phasor_rhs_against_level(model, config, system, LEVEL, seed=seed)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize(
    ("epll", "key", "rule"),
    [
        ({"chain": "three_phase", "combine": "median"}, "combine", "average"),
        ({"combine": "sum"}, "combine", "three_phase"),
        ({"chain": "three_phase", "filter": "epll", "phase_loop": "tied"}, "phase_loop", "own"),
        ({"chain": "three_phase", "phase_loop": "wf"}, "phase_loop", "filter = 'epll'"),
    ],
    ids=["unknown-combine", "sum-single-phase", "unknown-phase-loop", "tied-without-filter"],
)
@pytest.mark.parametrize("table", ["model", "simulation"])
def test_bad_values_are_refused_naming_the_key(epll, key, rule, table):
    doc = _doc("paper_case1")
    if table == "model":
        doc["model"]["epll"] = epll
    else:
        doc.pop("model")
        doc["simulation"]["epll"] = epll
    with pytest.raises(ConfigError) as err:
        parse_config(to_toml(doc), "x.toml")
    assert f"{table}.epll.{key}" in str(err.value) and rule in str(err.value), str(err.value)
