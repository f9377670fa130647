"""The dynamic-network fidelity level: Jacobian, limits, the issue's reference points, EMT."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest
from netgen import random_network_doc, to_toml
from refmodel import central_jacobian, match

from droopdesign.config import SimulationSpec, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.model import Gains, state_matrix, system_from_config
from droopdesign.model.dynamic import build_dynamic_model
from droopdesign.simulate import get_simulator
from droopdesign.validate import matrix_pencil

ROOT = Path(__file__).resolve().parents[1]


def _paper(case: str = "paper_case1", **droop) -> tuple:
    doc = tomllib.loads((ROOT / "configs" / f"{case}.toml").read_text())
    doc["droop"].update(droop)
    cfg = parse_config(to_toml(doc))
    return cfg, system_from_config(cfg)


def _dynamic_doc(seed: int, mode: str) -> dict:
    """A random network the dynamic level models: inductive loads, shunt B only away from inverters.

    ``dispatch`` mode takes the dispatch from the droop power flow of the same network, so that
    it has an exact solution.
    """
    doc = random_network_doc(np.random.default_rng([77, seed]), "droop")
    doc["model"] = {"fidelity": "dynamic_network"}
    inv_buses = {i["bus"] for i in doc["inverters"]}
    for b in doc["buses"]:
        if "load" in b:
            b["load"]["q_var"] = abs(b["load"]["q_var"])
    for ln in doc["lines"]:
        if ln["from"] in inv_buses or ln["to"] in inv_buses:
            ln.pop("b_siemens", None)
    if mode == "dispatch":
        from droopdesign.model import operating_point

        op = operating_point(system_from_config(parse_config(to_toml(doc))))
        doc["operating_point"] = {"mode": "dispatch"}
        for k, inv in enumerate(doc["inverters"]):
            inv.pop("e0_v"), inv.pop("f0_hz")
            inv["p_w"], inv["q_var"] = float(op.p_w[k]), float(op.q_var[k])
    return doc


def _slow(lam: np.ndarray, limit: float = 1000.0) -> np.ndarray:
    return lam[np.abs(lam) < limit]


CASES = [("paper_case1", None), ("paper_case2", None)] + [(f"random{k}", k) for k in range(12)]


@pytest.mark.parametrize(("name", "seed"), CASES, ids=[c[0] for c in CASES])
def test_dynamic_a_equals_jacobian_of_its_nonlinear_model(name, seed):
    if seed is None:
        cfg, system = _paper(name)
    else:
        cfg = parse_config(to_toml(_dynamic_doc(seed, ("dispatch", "droop")[seed % 2])))
        system = system_from_config(cfg)
    dm = build_dynamic_model(cfg, system)
    a = dm.state_matrix()
    x0 = np.asarray(dm.x0)
    assert np.max(np.abs(dm.rhs(x0))) < 1e-8 * np.max(np.abs(a @ np.maximum(np.abs(x0), 1.0)))
    steps = 1e-4 * np.maximum(np.abs(x0), 1.0)
    jac = central_jacobian(dm.rhs, x0, steps)
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-7 * np.max(np.abs(a)))
    lam_a, lam_j = match(np.linalg.eigvals(a), np.linalg.eigvals(jac))
    err = np.abs(lam_a - lam_j) / np.maximum(np.abs(lam_j), 1e-3 * np.max(np.abs(lam_j)))
    assert err.max() < 1e-6
    assert np.max(np.abs(a @ dm.structural_vector())) < 1e-9 * np.max(np.abs(a)) * np.max(
        np.abs(x0)
    )


@pytest.mark.parametrize(
    ("gains", "expected"),
    [
        ({}, -28.7 + 145.8j),  # the paper's gains
        ({"wf": 200.0}, -2.9 + 324.8j),
        ({"kp": 0.001}, 3.1 + 226.5j),  # unstable
    ],
)
def test_paper_case_reference_points(gains, expected):
    """The issue's independent check of case I with R-L lines and loads in the rotating frame."""
    cfg, system = _paper(**gains)
    lam = np.linalg.eigvals(build_dynamic_model(cfg, system).state_matrix())
    assert np.min(np.abs(lam - expected)) < 0.06


def test_singular_perturbation_limit_recovers_quasi_static():
    cfg, system = _paper()
    errs = []
    for eps in (1e-2, 1e-3, 1e-4):
        dm = build_dynamic_model(cfg, system, epsilon=eps)
        g = dm.system.gains
        a_qs = state_matrix(dm.op.e, dm.system.network.y_reduced, g.kp, g.kv, g.wf)
        slow = _slow(np.linalg.eigvals(dm.state_matrix()), 1000.0)
        got, want = match(slow, np.linalg.eigvals(a_qs))
        errs.append(np.max(np.abs(got - want)))
    assert errs[-1] < 0.01 and errs[0] > errs[1] > errs[2]  # converges as ε → 0


def test_node_capacitance_effect_vanishes():
    doc = _dynamic_doc(3, "droop")
    assert any(b["name"] not in {i["bus"] for i in doc["inverters"]} for b in doc["buses"])
    cfg = parse_config(to_toml(doc))
    system = system_from_config(cfg)
    lams = [
        np.sort_complex(
            _slow(
                np.linalg.eigvals(
                    build_dynamic_model(cfg, system, node_capacitance_f=c).state_matrix()
                ),
                500.0,
            )
        )
        for c in (1e-5, 1e-6, 1e-7, 1e-8)
    ]
    diffs = [
        np.max(np.abs(match(a, b)[0] - match(a, b)[1]))
        for a, b in zip(lams, lams[1:], strict=False)
    ]
    assert diffs[0] > diffs[1] > diffs[2] and diffs[2] < 0.05


def _emt_modes(cfg, system, t_end: float, inverter: str = "DG1"):
    sc = SimulationSpec(
        backend="emt",
        measurement="lowpass",
        t_end_s=t_end,
        dt_s=2e-4,
        rtol=1e-9,
        atol=1e-7,
        events=(EventSpec(0.02, "p_step_rel", inverter, 0.02),),
    )
    from droopdesign.model import operating_point

    op = operating_point(system)
    res = get_simulator("emt", "cvodes").run(cfg, system, op, sc)
    return res


def test_emt_identified_modes_match_dynamic_a_at_paper_gains():
    cfg, system = _paper()
    res = _emt_modes(cfg, system, 0.4)
    assert res.status == "ok"
    i0 = int(np.searchsorted(res.t_s, 0.02)) + 5
    names = [k for k in res.outputs if k.endswith((".p_w", ".q_var")) and not k.startswith("load")]
    sig = np.array([res.outputs[k][i0::5] - res.outputs[k][-1] for k in names])
    ident = matrix_pencil(sig, 1e-3, order=12)
    lam = np.linalg.eigvals(build_dynamic_model(cfg, system).state_matrix())
    lam_qs = np.linalg.eigvals(state_matrix(*_qs(system)))
    strong = [z for z, en in zip(ident.eigenvalues, ident.energy, strict=True) if en > 0.05]
    assert len(strong) >= 4
    for z in strong:  # every well-excited EMT mode is an eigenvalue of the dynamic A, to 1 %
        assert np.min(np.abs(lam - z)) < 0.01 * abs(z), z
        if abs(z.imag) > 1:  # and the quasi-static model misses the oscillatory ones by > 5 %
            assert np.min(np.abs(lam_qs - z)) > 0.05 * abs(z), z
    assert any(abs(z - (-28.72 + 145.83j)) < 1.0 for z in strong)


def test_emt_confirms_instability_the_dynamic_model_predicts():
    cfg, system = _paper(kp=0.001)  # quasi-static: stable (−36.4); dynamic: +3.1 ± 226.5j
    a_qs = state_matrix(*_qs(system))
    assert np.max(np.linalg.eigvals(a_qs).real) < 1e-6  # the paper's model says stable
    res = _emt_modes(cfg, system, 1.5)
    p = res.outputs["DG1.p_w"]
    t = res.t_s
    early = np.ptp(p[(t > 0.1) & (t < 0.3)])
    late = np.ptp(p[(t > 1.2)]) if res.status == "ok" else np.inf
    assert late > 5 * early or res.status == "diverged"


def _qs(system):
    from droopdesign.model import operating_point

    op = operating_point(system)
    g = system.gains
    return op.e, system.network.y_reduced, g.kp, g.kv / system.basis_scale, g.wf


def test_affine_basis_matches_rebuild_with_other_gains():
    cfg, system = _paper()
    dm = build_dynamic_model(cfg, system)
    gains = Gains(kp=[4e-4, 6e-4, 5e-4], kv=[3e-4, 7e-4, 5e-4], wf=[60.0, 90.0, 75.4])
    rebuilt = build_dynamic_model(cfg, dataclasses.replace(system, gains=gains))
    a = dm.affine().evaluate(np.asarray(gains.kp), np.asarray(gains.kv), np.asarray(gains.wf))
    np.testing.assert_allclose(a, rebuilt.state_matrix(), rtol=0, atol=1e-9 * np.max(np.abs(a)))


@pytest.mark.parametrize(
    ("gains", "trusted", "dynamic_unstable"),
    [
        ({}, False, False),  # the paper's gains: 36.5 vs 28.7 1/s
        ({"wf": 200.0}, False, False),  # quasi-static 97.6 1/s, dynamic 2.9 1/s
        ({"kp": 0.001}, False, True),  # quasi-static stable, dynamic unstable
        ({"kp": 0.0001, "wf": 20.0}, True, False),  # weak droop, slow measurement: agree
    ],
)
def test_trust_verdict(gains, trusted, dynamic_unstable):
    from droopdesign.pipeline import run_analysis

    cfg, _ = _paper(**gains)
    an = run_analysis(cfg)
    assert an.fidelity == "dynamic_network"
    assert an.trust.trusted is trusted, an.trust.reason
    assert (an.trust.decay_dynamic < 0) is dynamic_unstable
    # the compared mode is one the droop states take part in, at both levels
    for modes, lam in (
        (an.modes, an.trust.least_damped_quasi_static),
        (an.level("dynamic_network").modes, an.trust.least_damped_dynamic),
    ):
        k = int(np.argmin(np.abs(np.asarray(modes.eigenvalues) - lam)))
        assert modes.group_participation[k][:2].sum() >= 0.1


def test_mode_labels_at_paper_gains():
    from droopdesign.pipeline import run_analysis

    cfg, _ = _paper()
    modes = run_analysis(cfg).level("dynamic_network").modes
    lam = np.asarray(modes.eigenvalues)
    label = {round(z.real, 1): modes.labels[k] for k, z in enumerate(lam) if z.imag >= 0}
    assert label[-28.7] == "droop" and label[-33.6] == "droop"  # the two droop pairs
    assert label[-117.8] == "voltage"
    assert label[-680.3] == "network"  # a load branch's own mode
    np.testing.assert_allclose(np.asarray(modes.group_participation).sum(axis=1), 1.0)


def test_batched_dynamic_evaluation_equals_rebuilds():
    from droopdesign.analysis import BatchEvaluator

    cfg, system = _paper()
    dm = build_dynamic_model(cfg, system)
    ev = BatchEvaluator.prepare(system, dynamic=dm)
    rng = np.random.default_rng(4)
    kp = 10 ** rng.uniform(-4, -3, (6, 3))
    kv = 10 ** rng.uniform(-4, -3, (6, 3))
    wf = rng.uniform(20, 250, (6, 3))
    res = ev.evaluate(kp, kv, wf)
    assert res.eigenvalues.shape == (6, 21)
    for b in range(6):
        ref = build_dynamic_model(
            cfg, dataclasses.replace(system, gains=Gains(kp=kp[b], kv=kv[b], wf=wf[b]))
        )
        lam = np.linalg.eigvals(ref.state_matrix())
        lam = lam[np.argsort(np.abs(lam))][1:]  # drop the structural zero
        got, want = match(res.eigenvalues[b, 1:], lam)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-8 * np.max(np.abs(want)))


def test_dynamic_sensitivities_match_central_differences():
    from droopdesign.pipeline import run_analysis

    cfg, system = _paper()
    an = run_analysis(cfg)
    lam = np.asarray(an.level("dynamic_network").modes.eigenvalues)
    keep = ~np.asarray(an.level("dynamic_network").modes.structural)
    base = np.array([system.gains.kp, system.gains.kv, system.gains.wf])
    for i in range(system.n):
        for j in range(3):
            h = 1e-5 * base[j, i]
            vals = []
            for sign in (1.0, -1.0):
                b = base.copy()
                b[j, i] += sign * h
                rebuilt = build_dynamic_model(cfg, dataclasses.replace(system, gains=Gains(*b)))
                pert = np.linalg.eigvals(rebuilt.state_matrix())
                vals.append(pert[np.argmin(np.abs(pert[None, :] - lam[:, None]), axis=1)])
            fd = (vals[0] - vals[1]) / (2 * h)
            got = an.level("dynamic_network").sensitivities[:, i, j]
            np.testing.assert_allclose(
                got[keep], fd[keep], rtol=0, atol=1e-6 * np.max(np.abs(fd[keep]))
            )


def test_compare_levels_switch():
    from droopdesign.errors import ConfigError
    from droopdesign.pipeline import run_analysis

    doc = tomllib.loads((ROOT / "configs" / "paper_case1.toml").read_text())
    doc["model"] = {"fidelity": "quasi_static", "compare_levels": False}
    an = run_analysis(parse_config(to_toml(doc)))
    assert "dynamic_network" not in an.levels and an.trust is None and an.primary.modes is an.modes
    doc["model"] = {"fidelity": "dynamic_network", "compare_levels": False}
    with pytest.raises(ConfigError, match="model.compare_levels"):
        parse_config(to_toml(doc))


@pytest.mark.parametrize("backend", ["phasor", "emt"])
def test_verdict_on_network_with_load_only_buses(backend):
    """Both backends are judged against the matching equilibrium (node capacitance or none)."""
    from droopdesign.model import operating_point
    from droopdesign.validate import validate_run

    doc = _dynamic_doc(3, "dispatch")
    assert any(b["name"] not in {i["bus"] for i in doc["inverters"]} for b in doc["buses"])
    cfg = parse_config(to_toml(doc))
    system = system_from_config(cfg)
    op = operating_point(system)
    sc = SimulationSpec(
        backend=backend,
        fidelity="dynamic_network",
        t_end_s=0.6,
        dt_s=5e-4,
        rtol=1e-9,
        atol=1e-7,
        events=(EventSpec(0.1, "p_step_rel", "G0", 0.1),),
    )
    res = get_simulator(backend, "cvodes").run(cfg, system, op, sc)
    v = validate_run(cfg, system, op, sc, res)
    assert v.model_level == "dynamic_network"
    assert v.passed, v.reasons
    assert max(v.equilibrium_error.values()) < 1e-3


def test_trust_verdict_sees_a_slow_network_mode():
    """One inverter feeding a purely inductive load through a resistor: a barely damped network
    mode that the quasi-static model cannot have."""
    from droopdesign.pipeline import run_analysis

    doc = {
        "system": {"name": "one", "frequency_hz": 60.0, "voltage_v": 480.0},
        "droop": {"kp": 5e-4, "kv": 5e-4, "wf": 75.4},
        "operating_point": {"mode": "droop"},
        "buses": [{"name": "a"}, {"name": "b", "load": {"p_w": 0.0, "q_var": 5000.0}}],
        "lines": [{"from": "a", "to": "b", "r_ohm": 0.05, "x_ohm": 0.0}],
        "inverters": [{"name": "G", "bus": "a", "p_w": 0.0, "q_var": 5000.0}],
    }
    an = run_analysis(parse_config(to_toml(doc)))
    assert an.trust.trusted is False and "network mode" in an.trust.reason
