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
        (an.paper.modes, an.trust.least_damped_quasi_static),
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
    assert (
        "dynamic_network" not in an.levels
        and an.trust is None
        and an.primary.modes is an.paper.modes
    )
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


# ---------------------------------------------------------------- exact node elimination


def _resistive_doc(seed: int, mode: str, variant: str) -> dict:
    """`_dynamic_doc` with resistive (L = 0) branches at its load-only buses: ``r_load`` makes
    the load of the first one a resistor (q_var = 0: its KCL is solved for its voltage),
    ``r_inner`` the lines between load-only buses resistors (clusters of several buses),
    ``r_outer`` a line from a load-only bus to an inverter bus a resistor."""
    doc = _dynamic_doc(seed, "droop")
    inv = {i["bus"] for i in doc["inverters"]}
    free = [b["name"] for b in doc["buses"] if b["name"] not in inv]
    if variant == "r_load":
        bus = next(b for b in doc["buses"] if b["name"] == free[0])
        bus.setdefault("load", {"p_w": 3e3})["q_var"] = 0.0
    for ln in doc["lines"]:
        ends = {ln["from"], ln["to"]}
        if (variant == "r_inner" and ends <= set(free)) or (
            variant == "r_outer" and ends & set(free) and ends & inv
        ):
            ln["x_ohm"] = 0.0
            if variant == "r_outer":
                break
    if mode == "dispatch":
        from droopdesign.model import operating_point

        op = operating_point(system_from_config(parse_config(to_toml(doc))))
        doc["operating_point"] = {"mode": "dispatch"}
        for k, inv_doc in enumerate(doc["inverters"]):
            inv_doc.pop("e0_v"), inv_doc.pop("f0_hz")
            inv_doc["p_w"], inv_doc["q_var"] = float(op.p_w[k]), float(op.q_var[k])
    return doc


ELIMINATION_CASES = [
    ("paper_case1", None),
    ("paper_case2", None),
    ("paper_case1_coupling", None),
    ("random0", (0, "droop", "")),
    ("random3", (3, "dispatch", "")),
    ("random5", (5, "droop", "")),
    ("random8", (8, "dispatch", "")),
    ("random10", (10, "droop", "")),
    ("random3_r_load", (3, "droop", "r_load")),
    ("random3_r_inner", (3, "dispatch", "r_inner")),
    ("random6_r_outer", (6, "droop", "r_outer")),
    ("random10_r_inner", (10, "droop", "r_inner")),
]


def _elimination_case(spec) -> tuple:
    name, gen = spec
    if gen is None:
        return _paper(name)
    seed, mode, variant = gen
    doc = _resistive_doc(seed, mode, variant) if variant else _dynamic_doc(seed, mode)
    cfg = parse_config(to_toml(doc))
    return cfg, system_from_config(cfg)


@pytest.mark.parametrize("spec", ELIMINATION_CASES, ids=[c[0] for c in ELIMINATION_CASES])
def test_eliminated_nodes_equal_the_small_capacitance_limit(spec):
    """Independent reference: the capacitance variant (every bus without an inverter a
    capacitor node, every R-L current a state) at C = 1e-8 and 1e-9 F, Richardson-extrapolated
    to C → 0 (its error is O(C)); its fictitious node modes (|λ| ~ 1/√(L·C) ≥ 1e5 1/s, the
    fastest) are left out."""
    cfg, system = _elimination_case(spec)
    dm = build_dynamic_model(cfg, system)
    lam = np.linalg.eigvals(dm.state_matrix())
    caps = [build_dynamic_model(cfg, system, node_capacitance_f=c) for c in (1e-8, 1e-9)]
    ref = []
    for dc in caps:
        lc = np.linalg.eigvals(dc.state_matrix())
        lc = lc[np.argsort(np.abs(lc))][: lam.size]  # the node modes are the fastest
        pair = match(lam, lc)
        ref.append(pair[1][np.argsort(np.abs(pair[0] - 1j))])  # in one order for both C
    limit = (10.0 * ref[1] - ref[0]) / 9.0
    got, want = match(lam, limit)
    # every mode but the structural zero; where the network has pi-section capacitor nodes,
    # the variant's extra C also detunes their own (physical) node modes, by C/C_pi: those
    # (|λ| > 2e4 1/s) converge too slowly for the extrapolation and are left out
    cut = np.inf if dm.network.node_bus.size == 0 else 2e4
    keep = (np.abs(want) > 1e-3) & (np.abs(want) < cut)
    assert keep.sum() >= lam.size // 2
    assert np.max(np.abs(got - want)[keep] / np.abs(want[keep])) < 1e-6
    # the equilibrium is the capacitance variant's limit too
    e_limit = (10.0 * caps[1].op.e - caps[0].op.e) / 9.0
    np.testing.assert_allclose(dm.op.e, e_limit, rtol=1e-9)


def test_node_modes_are_gone():
    """No node–branch resonance (40 krad/s with the former 1 µF) on the paper's cases; the
    coupling case had one per PCC."""
    for case in ("paper_case1", "paper_case2", "paper_case1_coupling"):
        cfg, system = _paper(case)
        dm = build_dynamic_model(cfg, system)
        assert np.max(np.abs(np.linalg.eigvals(dm.state_matrix()))) < 2e4
        assert not any(s.startswith("bus:") for s in dm.state_names)
    cfg, system = _paper("paper_case1_coupling")
    lam = np.linalg.eigvals(
        build_dynamic_model(cfg, system, node_capacitance_f=1e-6).state_matrix()
    )
    assert np.max(np.abs(lam)) > 3e4  # the capacitance variant keeps them


@pytest.mark.parametrize("spec", ELIMINATION_CASES[2:], ids=[c[0] for c in ELIMINATION_CASES[2:]])
@pytest.mark.parametrize("node_c", [None, 1e-6])
def test_both_variants_equal_the_jacobian_of_their_rhs(spec, node_c):
    cfg, system = _elimination_case(spec)
    dm = build_dynamic_model(cfg, system, node_capacitance_f=node_c)
    a, x0 = dm.state_matrix(), np.asarray(dm.x0)
    assert np.max(np.abs(dm.rhs(x0))) < 1e-8 * np.max(np.abs(a @ np.maximum(np.abs(x0), 1.0)))
    jac = central_jacobian(dm.rhs, x0, 1e-4 * np.maximum(np.abs(x0), 1.0))
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-7 * np.max(np.abs(a)))
    assert np.max(np.abs(a @ dm.structural_vector())) < 1e-9 * np.max(np.abs(a)) * np.max(
        np.abs(x0)
    )


def test_eliminated_state_names_are_the_remaining_branch_currents():
    """At a load-only bus with R-L branches only, KCL makes one current dependent: the last
    branch of the bus (its load) is no state; the others keep their names."""
    cfg, system = _elimination_case(("random3", (3, "dispatch", "")))
    dm = build_dynamic_model(cfg, system)
    dc = build_dynamic_model(cfg, system, node_capacitance_f=1e-6)
    net = dm.network
    assert net.elimination is not None and net.node_bus.size == 0
    kept = [b.name for b in net.current_states]
    assert len(kept) == len(net.rl) - net.elimination.constraint.shape[0]
    names = [f"{b}.{s}" for b in kept for s in ("i_d", "i_q")]
    assert list(dm.state_names[3 * system.n :]) == names
    assert set(dm.state_names) < set(dc.state_names)
    # the equilibrium currents are those of the capacitance variant's limit
    idx = [dc.state_names.index(s) for s in dm.state_names]
    x0c = np.asarray(build_dynamic_model(cfg, system, node_capacitance_f=1e-10).x0)
    np.testing.assert_allclose(dm.x0, x0c[idx], rtol=0, atol=1e-6 * np.max(np.abs(dm.x0)))


def test_an_operating_point_exists_where_a_large_capacitance_had_none():
    """At 1e-5 F per load-only bus the coupling case has no operating point (its PCCs draw
    ~450 var each); the exact elimination needs no capacitance: in dispatch mode its
    equilibrium is the quasi-static one."""
    from droopdesign.errors import OperatingPointError

    cfg, system = _paper("paper_case1_coupling")
    with pytest.raises(OperatingPointError, match="node_capacitance_f"):
        build_dynamic_model(cfg, system, node_capacitance_f=1e-5)
    from droopdesign.model import operating_point

    dm = build_dynamic_model(cfg, system)
    op = operating_point(system)  # dispatch: the quasi-static fit, now the dynamic one too
    np.testing.assert_allclose(dm.op.e, op.e, rtol=1e-9)
    np.testing.assert_allclose(dm.op.p_w, op.p_w, rtol=1e-9)


def test_a_trip_at_an_eliminated_node_follows_emt():
    """tests/test_phasor_dynamic.py's algebraic-node case (a load bus b1 without shunt B,
    fed by two parallel lines from b2; a load step at b1, then the trip of one line) without
    node capacitance: the phasor run at the eliminated level is the exact phasor form of the
    EMT circuit, the trip's jump EMT's flux-conserving projection. With 1e-6 and 1e-8 F the
    deviation is 8.2e-3 and 7.8e-5 (that test); eliminated: measured 4.7e-6 (cvodes)."""
    events = (EventSpec(0.05, "load_scale", "b1", 1.5), EventSpec(0.15, "trip", "b2-b1", 1.0))
    kw = {"t_end_s": 0.3, "dt_s": 1e-4, "rtol": 1e-10, "atol": 1e-8, "events": events}
    from droopdesign.model import operating_point

    cfg = parse_config(to_toml(_dynamic_doc(2, "dispatch")))
    system = system_from_config(cfg)
    op = operating_point(system)
    assert build_dynamic_model(cfg, system).network.elimination is not None
    emt = get_simulator("emt", "cvodes").run(
        cfg, system, op, SimulationSpec(backend="emt", measurement="lowpass", **kw)
    )
    dyn = get_simulator("phasor", "cvodes").run(
        cfg, system, op, SimulationSpec(fidelity="dynamic_network", **kw)
    )
    assert dyn.status == emt.status == "ok"
    # scipy (DOP853: the eliminated network is not stiff) agrees; it needs a tighter rtol
    # (at 1e-10 its error is 7e-4 of a span, at 1e-12 4.5e-6)
    tight = {**kw, "rtol": 1e-12, "atol": 1e-10}
    sp = get_simulator("phasor", "scipy").run(
        cfg, system, op, SimulationSpec(fidelity="dynamic_network", **tight)
    )
    assert sp.status == "ok"
    dev = 0.0
    for name in emt.outputs:
        if not name.startswith("load"):
            span = np.ptp(emt.outputs[name])
            assert np.max(np.abs(sp.outputs[name] - dyn.outputs[name])) <= 2e-5 * span, name
    for name in emt.outputs:
        if not name.startswith("load"):  # both from the same equilibrium now
            dev = max(
                dev,
                np.max(np.abs(dyn.outputs[name] - emt.outputs[name])) / np.ptp(emt.outputs[name]),
            )
    assert dev < 3e-5


def test_events_that_remove_a_pi_capacitance_and_open_a_load_settle_exactly():
    """random0: b1 and b2 are capacitor nodes (the pi section b2–b1), b3 a dangling load-free
    bus (its line's current is dependent: 0). Halving b2's load, then tripping b2–b1 leaves b1
    and b2 without capacitance (they become eliminated buses mid-run: held states); opening
    b2's load at last leaves b2 with R-L lines only. The run settles to the equilibrium of the
    post-event network built afresh."""
    from dataclasses import replace

    from droopdesign.config.types import LoadSpec
    from droopdesign.model import operating_point
    from droopdesign.network import build_network

    cfg = parse_config(to_toml(_dynamic_doc(0, "dispatch")))
    system = system_from_config(cfg)
    op = operating_point(system)
    events = (
        EventSpec(0.05, "load_scale", "b2", 0.5),
        EventSpec(0.1, "trip", "b2-b1", 1.0),
        EventSpec(0.2, "load_scale", "b2", 0.0),
    )
    sc = SimulationSpec(
        fidelity="dynamic_network", t_end_s=0.8, dt_s=1e-3, rtol=1e-11, atol=1e-9, events=events
    )
    a = get_simulator("phasor", "cvodes").run(cfg, system, op, sc)
    assert a.status == "ok", a.message
    dm0 = build_dynamic_model(cfg, system)
    buses = tuple(
        replace(bus, load=LoadSpec(0.0, 0.0)) if bus.name == "b2" else bus for bus in cfg.buses
    )
    new_cfg = replace(cfg, buses=buses, lines=tuple(ln for ln in cfg.lines if ln.name != "b2-b1"))
    new_sys = replace(
        system,
        mode="droop",
        network=build_network(new_cfg),
        p_set_w=np.asarray(dm0.op.p0_w),
        q_set_var=np.asarray(dm0.op.q0_var),
        e0_basis_v=np.asarray(dm0.op.e0_ll_v) * system.basis_scale,
        omega0=np.asarray(dm0.op.omega0),
    )
    new = build_dynamic_model(new_cfg, new_sys)
    assert new.network.node_bus.size == 0
    for i, name in enumerate(system.network.inverter_names):
        for q, value in (("p_w", new.op.p_w[i]), ("q_var", new.op.q_var[i])):
            y = a.outputs[f"{name}.{q}"]
            assert abs(y[-1] - value) <= 1e-6 * abs(value - y[0]), (name, q)


def test_node_capacitance_key_is_optional():
    """``[model] node_capacitance_f``: absent → None (exact elimination), given → that C."""
    from droopdesign.analysis.levels import level_analysis
    from droopdesign.errors import ConfigError

    doc = _dynamic_doc(3, "droop")
    cfg = parse_config(to_toml(doc))
    assert cfg.model.node_capacitance_f is None
    net = level_analysis(cfg, system_from_config(cfg), "dynamic_network").model.network
    assert net.node_capacitance_f is None and net.elimination is not None
    doc["model"]["node_capacitance_f"] = 2e-7
    cfg = parse_config(to_toml(doc))
    assert cfg.model.node_capacitance_f == 2e-7
    net = level_analysis(cfg, system_from_config(cfg), "dynamic_network").model.network
    assert net.elimination is None and np.allclose(net.node_c_f, 2e-7)
    doc["model"]["node_capacitance_f"] = 0.0
    with pytest.raises(ConfigError, match="node_capacitance_f"):
        parse_config(to_toml(doc))
