"""Inverters behind a coupling impedance, measured at their bus (the PCC), at every model level;
an inverter with an LC filter (``[inverters.filter]``), whose coupling impedance is the output
inductor Lc, measured at its source (the filter capacitor of the inverter level) at every level.

References: Ohm's law on the solved bus voltages (the measured power is V_pcc·conj(I) with
I = (E − V_pcc)/Z_c, and equals the source's power less Z_c·|I|²); the numerical Jacobians of
each level's nonlinear model; the singular-perturbation limit of the dynamic level against the
quasi-static A (two formulations of the PCC measurement: the Kron map `Network.measure` and the
PCC node state); the three-phase EMT backend (its own circuit assembly), whose identified modes
must be eigenvalues of the dynamic A and whose equilibrium must hold. The independent polar
model of `tests/refmodel.py` checks the quasi-static eigenvalues with coupling in
`tests/test_jacobian.py`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from netgen import to_toml
from refmodel import central_jacobian, match

from droopdesign.config import EventSpec, SimulationSpec, parse_config
from droopdesign.errors import ConfigError
from droopdesign.model import operating_point, state_matrix, system_from_config
from droopdesign.model.dynamic import build_dynamic_model
from droopdesign.model.dynamic_epll import build_epll_model
from droopdesign.network import build_network, expand_coupling
from droopdesign.simulate import get_simulator
from droopdesign.validate import matrix_pencil

ROOT = Path(__file__).resolve().parents[1]
ZC = complex(0.05, 0.4)  # ohm per phase: a 3 % output reactance on the paper's 480 V, ~15 kVA


def _doc(mode: str = "dispatch", zc: complex = ZC) -> dict:
    doc = tomllib.loads((ROOT / "configs" / "paper_case1.toml").read_text())
    doc["operating_point"] = {"mode": mode}
    for inv in doc["inverters"]:
        inv["coupling_r_ohm"], inv["coupling_x_ohm"] = zc.real, zc.imag
    return doc


#: Pogaku et al. (2007) Table I filter and the DG3–4 loop gains (as tests/test_inverter_level.py).
FILTER = {"lf_h": 1.35e-3, "rlf_ohm": 0.1, "cf_f": 50e-6}
CONTROL = {"kpv": 0.05, "kiv": 390.0, "kpc": 10.5, "kic": 16e3, "feedforward": 0.75}


def _filtered_doc(mode: str = "dispatch") -> dict:
    """`_doc` with an LC filter and inner loops at DG1 only (DG2, DG3 plain coupling)."""
    doc = _doc(mode)
    doc["inverters"][0]["filter"], doc["inverters"][0]["control"] = dict(FILTER), dict(CONTROL)
    return doc


def _load(doc: dict):
    cfg = parse_config(to_toml(doc))
    system = system_from_config(cfg)
    return cfg, system, operating_point(system)


def test_expansion_is_idempotent_and_the_identity_without_coupling():
    plain = parse_config((ROOT / "configs" / "paper_case1.toml").read_text())
    assert expand_coupling(plain) is plain
    cfg = parse_config(to_toml(_doc()))
    once = expand_coupling(cfg)
    assert expand_coupling(once) == once
    assert len(once.buses) == len(plain.buses) + 3 and len(once.lines) == len(plain.lines) + 3
    assert [i.measure_bus for i in once.inverters] == ["1", "2", "3"]
    net = build_network(cfg)
    assert net.measure is not None and net.measure_bus.tolist() == [0, 1, 2]
    assert build_network(plain).measure is None


def test_an_inverter_with_a_filter_is_measured_at_its_source():
    cfg = parse_config(to_toml(_filtered_doc()))
    once = expand_coupling(cfg)
    assert [i.measure_bus for i in once.inverters] == [None, "2", "3"]
    net = build_network(cfg)
    index = {b: k for k, b in enumerate(net.bus_names)}
    assert net.measure_bus.tolist() == [index["DG1:internal"], 1, 2]
    np.testing.assert_array_equal(net.measure[0], np.eye(3)[0])  # v_m = e for DG1


@pytest.mark.parametrize("mode", ["dispatch", "droop"])
def test_measured_power_with_a_filter_is_the_source_power_by_ohms_law(mode):
    """DG1 (filter, Lc) measures S = E·conj(I); DG2, DG3 (plain coupling) V_pcc·conj(I), with I
    = (E − V_pcc)/Z_c from the solved bus voltages, at the quasi-static level (X at the nominal
    frequency) and the dynamic level (its equilibrium at ω*, X = ω*·L)."""
    cfg, system, op = _load(_filtered_doc(mode))
    w_nom = cfg.system.omega_rad_s
    dyn = build_dynamic_model(cfg, system).op
    for o, w in ((op, w_nom), (dyn, dyn.omega_rad_s)):
        v = np.asarray(o.bus_voltages)
        e = np.asarray(o.e)
        v_pcc = v[[0, 1, 2]]  # buses "1", "2", "3"
        cur = (e - v_pcc) / complex(ZC.real, ZC.imag * w / w_nom)
        want = np.where(np.arange(3) == 0, e, v_pcc) * np.conj(cur)
        np.testing.assert_allclose(o.p_w + 1j * o.q_var, want, rtol=1e-9)
        if mode == "dispatch":  # DG1's dispatch is met at its source, the others' at the PCC
            dispatched = np.array([complex(i.p_w, i.q_var) for i in cfg.inverters])
            assert np.max(np.abs(want - dispatched)) < 0.01 * np.max(np.abs(want))


@pytest.mark.parametrize("mode", ["dispatch", "droop"])
def test_measured_power_is_the_pcc_power_by_ohms_law(mode):
    cfg, system, op = _load(_doc(mode))
    v = np.asarray(op.bus_voltages)
    v_pcc = v[np.asarray(system.network.measure_bus)]
    e = np.asarray(op.e)
    cur = (e - v_pcc) / ZC
    s_meas = v_pcc * np.conj(cur)
    s = np.asarray(op.p_w) + 1j * np.asarray(op.q_var)
    np.testing.assert_allclose(s, s_meas, rtol=1e-9)
    np.testing.assert_allclose(s, e * np.conj(cur) - ZC * np.abs(cur) ** 2, rtol=1e-9)
    if mode == "dispatch":  # the dispatch is met at the PCC (the paper's data is rounded)
        want = np.array([[i.p_w, i.q_var] for i in cfg.inverters])
        assert np.max(np.abs(s - (want[:, 0] + 1j * want[:, 1]))) < 0.01 * np.max(np.abs(s))
    # the sources supply the coupling losses on top
    assert np.all((e * np.conj(cur)).real > s.real)


def test_coupling_changes_the_model():
    _, sys_plain, op_plain = _load(_doc(zc=0j))
    _, sys_c, op_c = _load(_doc())
    assert sys_plain.network.measure is None
    np.testing.assert_allclose(op_c.p_w, op_plain.p_w, rtol=1e-9)  # same dispatch at the bus
    assert np.min(np.abs(op_c.e)) > np.max(np.abs(op_plain.e))  # sources sit above their bus
    g = sys_c.gains
    lam_p = np.linalg.eigvals(
        state_matrix(op_plain.e, sys_plain.network.y_reduced, g.kp, g.kv, g.wf)
    )
    lam_c = np.linalg.eigvals(
        state_matrix(op_c.e, sys_c.network.y_reduced, g.kp, g.kv, g.wf, sys_c.network.measure)
    )
    assert np.max(np.abs(match(lam_p, lam_c)[0] - match(lam_p, lam_c)[1])) > 1.0


@pytest.mark.parametrize("filtered", [False, True], ids=["plain", "DG1 filtered"])
@pytest.mark.parametrize("node_c", [None, 1e-6])
@pytest.mark.parametrize("level", ["dynamic_network", "dynamic_network_epll"])
def test_dynamic_levels_equal_the_jacobian_of_their_nonlinear_model(level, node_c, filtered):
    doc = _filtered_doc() if filtered else _doc()
    doc["lines"][0]["b_siemens"] = 2e-4  # a pi section at a PCC (not allowed at a source)
    cfg, system, _ = _load(doc)
    build = build_dynamic_model if level == "dynamic_network" else build_epll_model
    dm = build(cfg, system, node_capacitance_f=node_c)
    a, x0 = dm.state_matrix(), np.asarray(dm.x0)
    assert np.max(np.abs(dm.rhs(x0))) < 1e-8 * np.max(np.abs(a @ np.maximum(np.abs(x0), 1.0)))
    jac = central_jacobian(dm.rhs, x0, 1e-4 * np.maximum(np.abs(x0), 1.0))
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-7 * np.max(np.abs(a)))
    assert np.max(np.abs(a @ dm.structural_vector())) < 1e-9 * np.max(np.abs(a)) * np.max(
        np.abs(x0)
    )


@pytest.mark.parametrize("filtered", [False, True], ids=["plain", "DG1 filtered"])
def test_singular_perturbation_limit_recovers_the_quasi_static_pcc_measurement(filtered):
    """ε → 0 on the dynamic level's branches gives the quasi-static A, each inverter measured
    at the same point in both (the PCC, or the source of DG1 with its filter)."""
    cfg, system, _ = _load(_filtered_doc() if filtered else _doc())
    errs = []
    for eps in (1e-2, 1e-3, 1e-4):
        dm = build_dynamic_model(cfg, system, epsilon=eps)
        net, g = dm.system.network, dm.system.gains
        a_qs = state_matrix(dm.op.e, net.y_reduced, g.kp, g.kv, g.wf, net.measure)
        lam = np.linalg.eigvals(dm.state_matrix())
        got, want = match(lam[np.abs(lam) < 1000.0], np.linalg.eigvals(a_qs))
        errs.append(np.max(np.abs(got - want)))
    assert errs[-1] < 0.01 and errs[0] > errs[1] > errs[2]


@pytest.mark.parametrize("filtered", [False, True], ids=["plain", "DG1 filtered"])
@pytest.mark.parametrize("measurement", ["lowpass", "epll"])
def test_emt_holds_the_coupled_equilibrium(measurement, filtered):
    """The ideal-source EMT (its own circuit assembly) rests at the equilibrium with the powers
    measured where the level measures; its voltage E-PLL locks onto the PCC voltage of a plain
    coupling and onto the source voltage of an inverter with a filter."""
    cfg, system, op = _load(_filtered_doc() if filtered else _doc())
    sc = SimulationSpec(backend="emt", measurement=measurement, t_end_s=0.1, dt_s=1e-4)
    res = get_simulator("emt", "cvodes").run(cfg, system, op, sc)
    assert res.status == "ok"
    for k, m in enumerate(system.network.inverter_names):
        s = abs(complex(op.p_w[k], op.q_var[k]))
        assert np.max(np.abs(res.outputs[f"{m}.p_w"] - op.p_w[k])) < 1e-6 * s
        assert np.max(np.abs(res.outputs[f"{m}.q_var"] - op.q_var[k])) < 1e-6 * s
        if measurement == "epll":  # the voltage E-PLL locks onto the measurement point's voltage
            v_pcc = abs(op.bus_voltages[k])  # buses "1", "2", "3": the PCCs
            at_source = filtered and k == 0
            amp = res.outputs[f"{m}.epll_v_amp_v"] * np.sqrt(3 / 2)
            np.testing.assert_allclose(amp, abs(op.e[k]) if at_source else v_pcc, rtol=1e-6)
            assert abs(v_pcc - abs(op.e[k])) > 1.0


def test_emt_identified_modes_are_eigenvalues_of_the_coupled_dynamic_a():
    cfg, system, op = _load(_doc())
    sc = SimulationSpec(
        backend="emt",
        measurement="lowpass",
        t_end_s=0.4,
        dt_s=2e-4,
        rtol=1e-9,
        atol=1e-7,
        events=(EventSpec(0.02, "p_step_rel", "DG1", 0.02),),
    )
    res = get_simulator("emt", "cvodes").run(cfg, system, op, sc)
    assert res.status == "ok"
    i0 = int(np.searchsorted(res.t_s, 0.02)) + 5
    names = [k for k in res.outputs if k.endswith((".p_w", ".q_var")) and not k.startswith("load")]
    sig = np.array([res.outputs[k][i0::5] - res.outputs[k][-1] for k in names])
    ident = matrix_pencil(sig, 1e-3, order=12)
    lam = np.linalg.eigvals(build_dynamic_model(cfg, system).state_matrix())
    plain_cfg = parse_config(to_toml(_doc(zc=0j)))
    lam_plain = np.linalg.eigvals(
        build_dynamic_model(plain_cfg, system_from_config(plain_cfg)).state_matrix()
    )
    strong = [z for z, en in zip(ident.eigenvalues, ident.energy, strict=True) if en > 0.05]
    assert len(strong) >= 4
    for z in strong:  # every well-excited EMT mode is an eigenvalue of the coupled dynamic A
        assert np.min(np.abs(lam - z)) < 0.01 * abs(z), z
    # and the coupling moved at least one of them measurably away from the uncoupled model
    assert max(np.min(np.abs(lam_plain - z)) / abs(z) for z in strong) > 0.02


@pytest.mark.parametrize("key", ["coupling_r_ohm", "coupling_x_ohm"])
def test_negative_coupling_is_rejected_naming_the_key(key):
    doc = _doc()
    doc["inverters"][1][key] = -0.1
    with pytest.raises(ConfigError, match=rf"inverters\[1\]\.{key}: must be ≥ 0"):
        parse_config(to_toml(doc))


def test_cli_analyze_of_a_coupled_config(tmp_path):
    path = tmp_path / "coupled.toml"
    path.write_text(to_toml(_doc()))
    out = subprocess.run(
        [sys.executable, "-m", "droopdesign", "analyze", str(path), "--json"],
        capture_output=True,
        text=True,
        check=True,
        cwd=tmp_path,  # its default results/ folder goes under tmp_path
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
    )
    data = json.loads(out.stdout)
    _, system, op = _load(_doc())
    g = system.gains
    lam = np.linalg.eigvals(
        state_matrix(op.e, system.network.y_reduced, g.kp, g.kv, g.wf, system.network.measure)
    )
    qs = data["levels"]["quasi_static"]["eigenvalues"]
    got = np.array([complex(x["re"], x["im"]) for x in qs])
    a, b = match(got, lam)
    assert np.max(np.abs(a - b)) < 1e-6 * np.max(np.abs(lam))


@pytest.mark.parametrize("mode", ["dispatch", "droop"])
def test_batched_evaluator_equals_the_analysis_with_coupling(mode):
    from droopdesign.analysis import evaluate_batch

    cfg, system, op = _load(_doc(mode))
    g = system.gains
    rng = np.random.default_rng(5)
    kp = g.kp[None, :] * rng.uniform(0.5, 1.5, (6, 3))
    wf = g.wf[None, :] * rng.uniform(0.5, 2.0, (6, 3))
    kv = np.broadcast_to(g.kv, kp.shape)
    res = evaluate_batch(system, kp, kv, wf)
    assert np.all(res.ok)
    for k in range(kp.shape[0]):
        s = system.with_gains(dataclasses.replace(g, kp=kp[k], kv=kv[k], wf=wf[k]))
        o = operating_point(s)
        a = state_matrix(o.e, s.network.y_reduced, kp[k], kv[k], wf[k], s.network.measure)
        got, want = match(np.asarray(res.eigenvalues[k]), np.linalg.eigvals(a))
        assert np.max(np.abs(got - want)) < 1e-8 * np.max(np.abs(want))


def test_case_ii_with_coupling_dispatches_at_the_dynamic_levels():
    """Case II's small inverters (about 1 kVA) could not be dispatched behind a coupling
    impedance with the former 1 µF per PCC (about 45 var each); with the PCCs eliminated the
    dynamic levels' equilibrium is the quasi-static dispatch."""
    from droopdesign.errors import OperatingPointError

    doc = tomllib.loads((ROOT / "configs" / "paper_case2.toml").read_text())
    for inv in doc["inverters"]:
        inv["coupling_r_ohm"], inv["coupling_x_ohm"] = ZC.real, ZC.imag
    cfg, system, op = _load(doc)
    with pytest.raises(OperatingPointError):
        build_dynamic_model(cfg, system, node_capacitance_f=1e-6)
    for build in (build_dynamic_model, build_epll_model):
        dm = build(cfg, system)
        np.testing.assert_allclose(dm.op.e, op.e, rtol=1e-9)
        np.testing.assert_allclose(dm.op.p_w + 1j * dm.op.q_var, op.p_w + 1j * op.q_var, rtol=1e-9)
        assert np.max(np.linalg.eigvals(dm.state_matrix()).real) < 1e-6


def test_phasor_run_with_eliminated_pccs_follows_emt_through_a_trip():
    """The PCCs are eliminated buses (no capacitance): the dynamic phasor run is the exact
    phasor form of the EMT circuit through a set-point step and the trip of line 1-2 (measured
    1.0e-6 of every output's range)."""
    from droopdesign.config import SimulationSpec
    from droopdesign.config.types import EventSpec
    from droopdesign.simulate import get_simulator

    cfg = parse_config((ROOT / "configs" / "paper_case1_coupling.toml").read_text())
    system = system_from_config(cfg)
    op = operating_point(system)
    events = (EventSpec(0.05, "p_step_rel", "DG2", 0.1), EventSpec(0.1, "trip", "1-2", 1.0))
    kw = {"t_end_s": 0.3, "dt_s": 1e-4, "rtol": 1e-10, "atol": 1e-8, "events": events}
    dyn = get_simulator("phasor", "cvodes").run(
        cfg, system, op, SimulationSpec(fidelity="dynamic_network", **kw)
    )
    emt = get_simulator("emt", "cvodes").run(
        cfg, system, op, SimulationSpec(backend="emt", measurement="lowpass", **kw)
    )
    assert dyn.status == emt.status == "ok"
    dev = max(
        np.max(np.abs(dyn.outputs[k] - emt.outputs[k])) / np.ptp(emt.outputs[k])
        for k in emt.outputs
        if not k.startswith("load")
    )
    assert dev < 1e-5
