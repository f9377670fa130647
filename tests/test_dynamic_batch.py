"""Batched ``dynamic_network`` evaluation and sensitivities in ``droop`` mode.

References: `build_dynamic_model` rebuilt per design (its own fixed point on ω* and Kron
reduction), the Kron reduction of `DynamicNetwork.ybus`, a nonlinear right-hand side written
here, central differences of rebuilt models' eigenvalues.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest
from netgen import random_network_doc, to_toml
from refmodel import central_jacobian, match

from droopdesign.analysis import BatchEvaluator, modal_analysis
from droopdesign.analysis.sensitivity import dynamic_eigen_sensitivities
from droopdesign.config import parse_config
from droopdesign.model import Gains, system_from_config
from droopdesign.model.dynamic import build_dynamic_model, dynamic_network, linear_network, realify
from droopdesign.model.dynamic_batch import DynamicOperators, solve_dynamic_droop_batch
from droopdesign.network import reduce_network

ROOT = Path(__file__).resolve().parents[1]


def _paper_doc(case: str) -> dict:
    doc = tomllib.loads((ROOT / "configs" / f"{case}.toml").read_text())
    doc["operating_point"] = {"mode": "droop"}
    return doc


def _random_doc(seed: int) -> dict:
    """A random droop-mode network the dynamic level models (inductive or resistive loads,
    shunt B only away from the inverters); seed 0 gets a purely resistive load branch."""
    doc = random_network_doc(np.random.default_rng([313, seed]), "droop")
    doc["model"] = {"fidelity": "dynamic_network"}
    inv_buses = {i["bus"] for i in doc["inverters"]}
    for b in doc["buses"]:
        if "load" in b:
            b["load"]["q_var"] = abs(b["load"]["q_var"])
    if seed == 0:
        doc["buses"][0]["load"] = {"p_w": 3000.0, "q_var": 0.0}
    for ln in doc["lines"]:
        if ln["from"] in inv_buses or ln["to"] in inv_buses:
            ln.pop("b_siemens", None)
    return doc


def _setup(doc: dict):
    cfg = parse_config(to_toml(doc))
    return cfg, system_from_config(cfg)


def _gains(rng: np.random.Generator, batch: int, n: int) -> tuple[np.ndarray, ...]:
    kp = 10 ** rng.uniform(-4.0, -3.3, (batch, n))
    kv = 10 ** rng.uniform(-4.0, -3.3, (batch, n))
    wf = rng.uniform(20.0, 200.0, (batch, n))
    return kp, kv, wf


def _rebuilt(cfg, system, kp, kv, wf, node_c=None):
    return build_dynamic_model(
        cfg,
        dataclasses.replace(system, gains=Gains(kp=kp, kv=kv, wf=wf)),
        node_capacitance_f=node_c,
    )


CASES = [("paper_case1", None), ("paper_case2", None), ("paper_case1_coupling", None)] + [
    (f"random{k}", k) for k in range(8)
]


@pytest.mark.parametrize("node_c", [None, 1e-6], ids=["eliminated", "capacitance"])
@pytest.mark.parametrize(("name", "seed"), CASES, ids=[c[0] for c in CASES])
def test_batched_droop_eigenvalues_equal_rebuilt_models(name, seed, node_c):
    doc = _paper_doc(name) if seed is None else _random_doc(seed)
    cfg, system = _setup(doc)
    net = dynamic_network(cfg, node_c)
    ev = BatchEvaluator.prepare(system, dynamic=net)
    rng = np.random.default_rng([5, seed or 0])
    kp, kv, wf = _gains(rng, 3, system.n)
    res = ev.evaluate(kp, kv, wf)
    assert res.ok.all()
    for b in range(3):
        ref = _rebuilt(cfg, system, kp[b], kv[b], wf[b], node_c)
        a_ref = ref.state_matrix()
        np.testing.assert_allclose(res.a[b], a_ref, rtol=0, atol=1e-9 * np.max(np.abs(a_ref)))
        lam = np.linalg.eigvals(a_ref)
        lam = lam[np.argsort(np.abs(lam))]
        assert abs(lam[0]) < 1e-7 * np.max(np.abs(lam))  # the structural zero
        got, want = match(res.eigenvalues[b, 1:], lam[1:])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-8 * np.max(np.abs(want)))
        assert res.eigenvalues[b, 0] == 0
        assert res.decay_rate[b] == pytest.approx(-np.max(lam[1:].real), rel=1e-6, abs=1e-6)


def test_prepare_from_model_equals_prepare_from_network_and_dispatch_is_unchanged():
    cfg, system = _setup(_paper_doc("paper_case1"))
    kp, kv, wf = _gains(np.random.default_rng(2), 4, 3)
    a = BatchEvaluator.prepare(system, dynamic=build_dynamic_model(cfg, system))
    b = BatchEvaluator.prepare(system, dynamic=dynamic_network(cfg))
    np.testing.assert_array_equal(a.evaluate(kp, kv, wf).a, b.evaluate(kp, kv, wf).a)


def test_designs_without_equilibrium_are_not_ok():
    doc = _random_doc(3)
    for inv in doc["inverters"]:
        inv["q_var"] = 0.0
    cfg, system = _setup(doc)
    n = system.n
    ev = BatchEvaluator.prepare(system, dynamic=dynamic_network(cfg))
    kp = np.full((3, n), 5e-4)
    kv = np.array([[5e-4] * n, [5.0] * n, [2e-4] * n])  # kv = 5 V/var collapses the voltage
    wf = np.full((3, n), 75.4)
    res = ev.evaluate(kp, kv, wf)
    assert res.ok.tolist() == [True, False, True]
    assert np.isnan(res.eigenvalues[1]).all() and np.isnan(res.a[1]).all()
    assert np.isnan(res.min_damping[1])
    alone = ev.evaluate(kp[[0, 2]], kv[[0, 2]], wf[[0, 2]])
    np.testing.assert_allclose(res.eigenvalues[[0, 2]], alone.eigenvalues, rtol=1e-12)


@pytest.mark.parametrize("seed", [1, 4, 6])
def test_reduced_network_equals_kron_reduction_of_ybus(seed):
    cfg, system = _setup(_random_doc(seed))
    net = dynamic_network(cfg)
    ops = DynamicOperators.from_network(net)
    direct = dataclasses.replace(ops, resolvent=None)  # a solve per design instead
    omega = net.omega_nom * np.array([0.98, 1.0, 1.003])
    for x_map in (ops, direct):
        y, meas = x_map.reduced(x_map.steady_state(omega))
        assert meas is None
        for k, w in enumerate(omega):
            ref = reduce_network(
                net.ybus(w),
                bus_names=net.bus_names,
                inverter_names=net.inverter_names,
                inverter_bus=net.inverter_bus,
                voltage_v=net.voltage_v,
                load_admittance=system.network.load_admittance,
            ).y_reduced
            np.testing.assert_allclose(y[k], ref, rtol=0, atol=1e-10 * np.max(np.abs(ref)))


def _rhs_with_measurement(x, lin, meas, system, gains, omega_star):
    """Nonlinear dynamic model with P + jQ = (M·z)·conj(H·z) (complex arithmetic)."""
    n = system.n
    z = np.concatenate(
        [x[1 : 3 * n : 3] + 1j * x[2 : 3 * n : 3], x[3 * n :: 2] + 1j * x[3 * n + 1 :: 2]]
    )
    e, dw = z[:n], x[0 : 3 * n : 3]
    s = (meas @ z) * np.conj(lin.h @ z)
    mag = np.abs(e)
    c = system.basis_scale
    ddw = -gains.wf * (dw + omega_star - system.omega0) - gains.kp * gains.wf * (
        s.real - system.p_set_w
    )
    dmag = -gains.wf * (mag - system.e0_basis_v / c) - gains.kv / c * gains.wf * (
        s.imag - system.q_set_var
    )
    de = (e / mag) * dmag + 1j * dw * e
    dnet = lin.f @ z
    out = np.empty_like(x)
    out[0 : 3 * n : 3], out[1 : 3 * n : 3], out[2 : 3 * n : 3] = ddw, de.real, de.imag
    out[3 * n :: 2], out[3 * n + 1 :: 2] = dnet.real, dnet.imag
    return out


def test_measurement_behind_a_coupling_impedance():
    """v_meas = e − Z_c·i_inv (a linear map of z): equilibrium and A against a nonlinear rhs."""
    cfg, system = _setup(_random_doc(2))
    n = system.n
    ops = DynamicOperators.from_network(dynamic_network(cfg))
    lin = linear_network(ops.network, ops.network.omega_nom)
    sel = np.zeros_like(lin.h)
    sel[:, :n] = np.eye(n)
    meas = sel - np.diag(np.full(n, 0.05 + 0.3j)) @ lin.h
    coupled = dataclasses.replace(ops, me=meas[:, :n], mx=meas[:, n:], meas=realify(meas).copy())
    kp, kv, wf = _gains(np.random.default_rng(8), 1, n)
    sol = solve_dynamic_droop_batch(system, coupled, kp, kv)
    plain = solve_dynamic_droop_batch(system, ops, kp, kv)
    assert sol.converged[0]
    assert np.max(np.abs(sol.e[0] - plain.e[0])) > 1e-3  # the measurement point matters
    w = float(sol.omega[0])
    x0 = coupled.state_vector(np.asarray(sol.z[0]))
    g = Gains(kp=kp[0], kv=kv[0], wf=wf[0])
    lin_w = linear_network(ops.network, w)

    def f(x):
        return _rhs_with_measurement(x, lin_w, meas, system, g, w)

    a = coupled.state_matrices(np.array([w]), sol.z, kp, kv / system.basis_scale, wf)[0]
    assert np.max(np.abs(f(x0))) < 1e-7 * np.max(np.abs(a @ np.maximum(np.abs(x0), 1.0)))
    jac = central_jacobian(f, x0, 1e-4 * np.maximum(np.abs(x0), 1.0))
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-7 * np.max(np.abs(a)))
    np.testing.assert_allclose(a @ coupled.structural_vector(sol.z[0]), 0, atol=1e-9 * 480)


def _fd_sensitivities(cfg, system, lam, rel=1e-5, node_c=None):
    base = np.array([system.gains.kp, system.gains.kv, system.gains.wf])
    out = np.empty((lam.size, system.n, 3), complex)
    for i in range(system.n):
        for j in range(3):
            h = rel * base[j, i]
            vals = []
            for sign in (1.0, -1.0):
                b = base.copy()
                b[j, i] += sign * h
                pert = np.linalg.eigvals(_rebuilt(cfg, system, *b, node_c).state_matrix())
                vals.append(pert[np.argmin(np.abs(pert[None, :] - lam[:, None]), axis=1)])
            out[:, i, j] = (vals[0] - vals[1]) / (2 * h)
    return out


@pytest.mark.parametrize(
    ("name", "node_c"),
    [
        ("paper_case1", None),
        ("paper_case1_coupling", None),
        ("random5", None),
        ("paper_case1_coupling", 1e-6),
        ("random5", 1e-6),
    ],
)
def test_droop_dynamic_sensitivities_match_central_differences(name, node_c):
    cfg, system = _setup(_paper_doc(name) if name.startswith("paper") else _random_doc(5))
    dm = build_dynamic_model(cfg, system, node_capacitance_f=node_c)
    n = system.n
    modes = modal_analysis(
        dm.state_matrix(),
        dm.op.e,
        system.network.inverter_names,
        structural=dm.structural_vector(),
        extra_states=dm.state_names[3 * n :],
    )
    sens = np.asarray(dynamic_eigen_sensitivities(system, dm, modes))
    lam = np.asarray(modes.eigenvalues)
    keep = ~np.asarray(modes.structural)
    fd = _fd_sensitivities(cfg, system, lam, node_c=node_c)
    scale = np.max(np.abs(fd[keep]), axis=0)  # per gain (n, 3)
    assert np.max(np.abs(sens[keep] - fd[keep]) / scale) < 1e-6
    assert np.all(sens[~keep] == 0)
    # the equilibrium's motion is what the test sees: without it, kp and kv are visibly off
    direct = np.asarray(
        dynamic_eigen_sensitivities(dataclasses.replace(system, mode="dispatch"), dm, modes)
    )
    np.testing.assert_allclose(direct[keep, :, 2], sens[keep, :, 2], rtol=1e-12, atol=0)
    assert np.max(np.abs(direct[keep, :, :2] - fd[keep, :, :2]) / scale[:, :2]) > 1e-3


def test_dispatch_dynamic_sensitivities_equal_the_analysis_formula():
    from droopdesign.pipeline import run_analysis

    cfg, system = _setup(tomllib.loads((ROOT / "configs" / "paper_case1.toml").read_text()))
    an = run_analysis(cfg)
    sens = dynamic_eigen_sensitivities(
        system, an.level("dynamic_network").model, an.level("dynamic_network").modes
    )
    ref = np.asarray(an.level("dynamic_network").sensitivities)
    np.testing.assert_allclose(sens, ref, rtol=0, atol=1e-9 * np.max(np.abs(ref)))


def test_epll_level_is_refused_in_droop_mode():
    from droopdesign.errors import ConfigError
    from droopdesign.model.dynamic_epll import build_epll_model

    cfg, system = _setup(_paper_doc("paper_case1"))
    with pytest.raises(ConfigError, match="droop mode only the dynamic_network level"):
        BatchEvaluator.prepare(system, dynamic=build_epll_model(cfg, system))


def test_droop_mode_dynamic_sweep_equals_fresh_models(tmp_path):
    """A `dynamic_network` sweep in droop mode (each point with its own equilibrium) stores the
    eigenvalues of the dynamic model built from scratch at that point's gains."""
    from dataclasses import replace as dc_replace
    from pathlib import Path

    from refmodel import match

    from droopdesign.config import parse_config
    from droopdesign.model import system_from_config
    from droopdesign.model.dynamic import build_dynamic_model
    from droopdesign.pipeline import load_results, run_sweep

    root = Path(__file__).resolve().parents[1]
    text = (root / "configs" / "paper_case1.toml").read_text().split("[simulation]")[0]
    text = text.replace('mode = "dispatch"', 'mode = "droop"')
    text += (
        '[sweep]\nfidelity = "dynamic_network"\n'
        '[[sweep.axes]]\nparam = "kp"\nmin = 2e-4\nmax = 1.2e-3\npoints = 3\n'
        '[[sweep.axes]]\nparam = "wf"\ninverter = "DG2"\nmin = 20.0\nmax = 300.0\npoints = 2\n'
    )
    config = parse_config(text, "droop-sweep.toml")
    run = run_sweep(config, tmp_path / "s", workers=1, chunk_size=4)
    rows = load_results(run.plan, tmp_path / "s").to_pylist()
    assert len(rows) == 6 and all(r["status"] == "ok" for r in rows)
    m = run.plan.n_modes
    for row in rows:
        invs = tuple(
            dc_replace(i, kp=row["kp"], wf=row["wf@DG2"] if i.name == "DG2" else i.wf)
            for i in config.inverters
        )
        cfg = dc_replace(config, inverters=invs)
        want = np.linalg.eigvals(build_dynamic_model(cfg, system_from_config(cfg)).state_matrix())
        got = np.array([complex(row[f"re_{k}"], row[f"im_{k}"]) for k in range(m)])
        g, w = match(got, want)
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-8 * np.max(np.abs(want)))
