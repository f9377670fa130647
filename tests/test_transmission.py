"""Transmission-style elements at the dynamic levels: line charging and capacitive loads at
inverter buses (the capacitor across the ideal source draws its frame-frequency current,
`droopdesign.model.dynamic`), checked against the Jacobian of the level's own nonlinear model
and, on pandapower's case14, against the project's EMT circuit, where the capacitor's whole
current C·dv/dt flows: the dynamic level sees the unstable transformer mode the quasi-static
level misses, and EMT grows at its rate."""

from __future__ import annotations

import numpy as np
import pytest
from netgen import random_network_doc, to_toml
from refmodel import central_jacobian

from droopdesign.config import SimulationSpec, build_config, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.model import operating_point, state_matrix, system_from_config
from droopdesign.model.dynamic import build_dynamic_model
from droopdesign.network import build_network
from droopdesign.simulate import get_simulator
from droopdesign.validate import matrix_pencil


def _charged_doc(seed: int) -> dict:
    """A random network with every line's charging kept (at inverter buses too) and every
    other load capacitive, dispatched by its own droop power flow."""
    rng = np.random.default_rng([93, seed])
    doc = random_network_doc(rng, "droop")
    doc["model"] = {"fidelity": "dynamic_network"}
    for k, b in enumerate(doc["buses"]):
        if "load" in b and k % 2:
            b["load"]["q_var"] = -abs(b["load"]["q_var"])
    for ln in doc["lines"]:
        ln.setdefault("b_siemens", 2e-4)
    op = operating_point(system_from_config(parse_config(to_toml(doc))))
    doc["operating_point"] = {"mode": "dispatch"}
    for k, inv in enumerate(doc["inverters"]):
        inv.pop("e0_v"), inv.pop("f0_hz")
        inv["p_w"], inv["q_var"] = float(op.p_w[k]), float(op.q_var[k])
    return doc


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_capacitance_at_inverter_buses_a_equals_jacobian(seed):
    cfg = parse_config(to_toml(_charged_doc(seed)))
    system = system_from_config(cfg)
    dm = build_dynamic_model(cfg, system)
    assert dm.network.source_c_f is not None and np.any(dm.network.source_c_f > 0)
    # at the nominal frequency its network is the quasi-static one (two formulations)
    y = dm.network.ybus(cfg.system.omega_rad_s)
    np.testing.assert_allclose(y, build_network(cfg).ybus, rtol=0, atol=1e-12 * abs(y).max())
    a = dm.state_matrix()
    x0 = np.asarray(dm.x0)
    assert np.max(np.abs(dm.rhs(x0))) < 1e-8 * np.max(np.abs(a @ np.maximum(np.abs(x0), 1.0)))
    jac = central_jacobian(dm.rhs, x0, 1e-4 * np.maximum(np.abs(x0), 1.0))
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-7 * np.max(np.abs(a)))


@pytest.mark.parametrize("seed", [0, 1])
def test_capacitance_at_inverter_buses_epll_level_equals_jacobian(seed):
    """The E-PLL level reads the same source current (the capacitor's included)."""
    from droopdesign.model.dynamic_epll import build_epll_model

    doc = _charged_doc(seed)
    doc["model"] = {"fidelity": "dynamic_network_epll"}
    cfg = parse_config(to_toml(doc))
    em = build_epll_model(cfg, system_from_config(cfg), harmonics=0)
    a, x0 = em.state_matrix(), np.asarray(em.x0)
    assert np.max(np.abs(em.rhs(x0))) < 1e-8 * np.max(np.abs(a @ np.maximum(np.abs(x0), 1.0)))
    jac = central_jacobian(em.rhs, x0, 1e-4 * np.maximum(np.abs(x0), 1.0))
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-6 * np.max(np.abs(a)))


def test_capacitance_at_inverter_buses_batched_droop_equals_rebuilt_models():
    """``droop`` mode, where ω* moves with the gains: the batched dynamic level
    (`droopdesign.model.dynamic_batch`) and a model rebuilt per design agree."""
    import dataclasses

    from droopdesign.analysis import BatchEvaluator
    from droopdesign.model import Gains
    from droopdesign.model.dynamic import dynamic_network

    doc = random_network_doc(np.random.default_rng([93, 0]), "droop")
    doc["model"] = {"fidelity": "dynamic_network"}
    for ln in doc["lines"]:
        ln.setdefault("b_siemens", 2e-4)
    cfg = parse_config(to_toml(doc))
    system = system_from_config(cfg)
    ev = BatchEvaluator.prepare(system, dynamic=dynamic_network(cfg))
    rng = np.random.default_rng(7)
    kp, kv = 10 ** rng.uniform(-4.0, -3.3, (2, 2, system.n))
    wf = rng.uniform(20.0, 200.0, (2, system.n))
    res = ev.evaluate(kp, kv, wf)
    assert res.ok.all()
    for b in range(2):
        g = Gains(kp=kp[b], kv=kv[b], wf=wf[b])
        a_ref = build_dynamic_model(cfg, dataclasses.replace(system, gains=g)).state_matrix()
        np.testing.assert_allclose(res.a[b], a_ref, rtol=0, atol=1e-9 * np.max(np.abs(a_ref)))


@pytest.fixture(scope="module")
def case14():
    pn = pytest.importorskip("pandapower.networks")
    from droopdesign.io import toml
    from droopdesign.io.netimport import ImportOptions, render
    from droopdesign.io.pandapower_net import net_to_document

    res = net_to_document(pn.case14(), ImportOptions(ext_grid="inverter"), "case14")
    cfg = build_config(toml.loads(render(res, "test")), "case14")
    return cfg, system_from_config(cfg)


def test_case14_dynamic_a_equals_jacobian(case14):
    cfg, system = case14
    dm = build_dynamic_model(cfg, system)
    a, x0 = dm.state_matrix(), np.asarray(dm.x0)
    jac = central_jacobian(dm.rhs, x0, 1e-4 * np.maximum(np.abs(x0), 1.0))
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-7 * np.max(np.abs(a)))


@pytest.mark.slow
def test_case14_emt_grows_where_the_dynamic_level_says(case14):
    """case14 as imported (line charging at four of its five inverter buses): the quasi-static
    level calls it stable; the dynamic level has a transformer mode at +0.98 ± 373.2j 1/s
    (measured), and EMT grows at that rate (pencil of its last 2 s: 0.987 ± 373.22j, measured).
    Its droop modes match EMT's from the step (−10.69 ± 91.05j against −10.61 ± 91.09j)."""
    cfg, system = case14
    op = operating_point(system)
    g = system.gains
    a_qs = state_matrix(op.e, system.network.y_reduced, g.kp, g.kv / system.basis_scale, g.wf)
    assert np.sort(np.linalg.eigvals(a_qs).real)[-2] < 0  # quasi-static: stable
    lam = np.linalg.eigvals(build_dynamic_model(cfg, system).state_matrix())
    top = lam[np.argmax(lam.real)]
    assert 0.5 < top.real < 1.5  # dynamic: unstable
    sc = SimulationSpec(
        backend="emt",
        measurement="lowpass",
        t_end_s=3.0,
        dt_s=2e-4,
        rtol=1e-8,
        atol=1e-6,
        events=(EventSpec(0.02, "p_step_rel", cfg.inverters[1].name, 0.02),),
    )
    r = get_simulator("emt", "cvodes").run(cfg, system, op, sc)
    assert r.status == "ok"
    names = [k for k in r.outputs if k.endswith((".p_w", ".q_var")) and not k.startswith("load")]

    def modes(mask, step):
        sig = np.array([r.outputs[k][mask][::step] - np.mean(r.outputs[k][mask]) for k in names])
        sig /= np.maximum(np.ptp(sig, axis=1, keepdims=True), 1e-30)
        ident = matrix_pencil(sig, float(r.t_s[1] - r.t_s[0]) * step, order=20)
        return ident.eigenvalues[np.argmax(ident.energy)]

    late = modes(r.t_s > 1.0, 10)  # every 2 ms: 1570 rad/s Nyquist
    assert abs(abs(late.imag) - abs(top.imag)) < 1e-3 * abs(top)  # the same oscillation
    assert abs(late.real - top.real) < 0.05  # growing at the dynamic level's rate (1/s)
    early = modes((r.t_s > 0.03) & (r.t_s < 0.5), 10)
    droop = lam[np.argmin(np.abs(lam - early))]
    assert abs(early - droop) < 0.01 * abs(droop)
