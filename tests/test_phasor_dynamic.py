"""The phasor backend at the dynamic_network fidelity: two solvers, expm, and EMT agreement."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from droopdesign.config import SimulationSpec, load_config, parse_config
from droopdesign.config.types import EventSpec, LoadSpec
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.dynamic import build_dynamic_model
from droopdesign.network import build_network
from droopdesign.simulate import get_simulator

sys.path.insert(0, str(Path(__file__).resolve().parent))
from netgen import to_toml  # noqa: E402
from twosolvers import assert_solvers_agree  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STEPS = (EventSpec(0.5, "p_step_rel", "DG2", 0.10), EventSpec(0.5, "q_step_rel", "DG3", 0.10))


@pytest.fixture(scope="module")
def paper():
    cfg = load_config(ROOT / "configs" / "paper_case1.toml")
    system = system_from_config(cfg)
    return cfg, system, operating_point(system)


def _run(paper, backend, solver, **kw):
    cfg, system, op = paper
    sc = SimulationSpec(
        backend=backend,
        solver=solver,
        fidelity="dynamic_network",
        t_end_s=1.0,
        dt_s=2e-4,
        events=STEPS,
        **kw,
    )
    res = get_simulator(backend, solver).run(cfg, system, op, sc)
    assert res.status == "ok", res.message
    return res


def test_cvodes_and_scipy_agree(paper):
    # within each solver's own error estimate (tests/twosolvers.py), at tolerances where a
    # load's Q, which moves by under 1 var out of 6 kvar, still moves 100x that estimate
    cfg, system, op = paper
    sc = SimulationSpec(
        fidelity="dynamic_network", t_end_s=1.0, dt_s=2e-4, events=STEPS, rtol=1e-10, atol=1e-8
    )
    a, _ = assert_solvers_agree(
        lambda solver, spec: get_simulator("phasor", solver).run(cfg, system, op, spec), sc
    )
    assert a.backend.endswith("(dynamic_network)")


def test_follows_the_emt_run_through_the_transient(paper):
    """The dynamic phasor model is the exact dynamic-phasor form of the EMT circuit (low-pass)."""
    dyn = _run(paper, "phasor", "cvodes", rtol=1e-10, atol=1e-8)
    emt = _run(paper, "emt", "cvodes", rtol=1e-10, atol=1e-8, measurement="lowpass")
    qs_sc = SimulationSpec(
        fidelity="quasi_static", t_end_s=1.0, dt_s=2e-4, events=STEPS, rtol=1e-10, atol=1e-8
    )
    qs = get_simulator("phasor", "cvodes").run(*paper, qs_sc)
    worst_dyn = worst_qs = 0.0
    for name in dyn.outputs:
        if "epll" in name:
            continue
        step = abs(dyn.outputs[name][-1] - dyn.outputs[name][0])
        if step < 1e-6 * max(abs(dyn.outputs[name][0]), 1.0):
            continue
        worst_dyn = max(worst_dyn, np.max(np.abs(dyn.outputs[name] - emt.outputs[name])) / step)
        worst_qs = max(worst_qs, np.max(np.abs(qs.outputs[name] - emt.outputs[name])) / step)
    assert worst_dyn < 1e-3  # envelope and settled values within 0.1 % of every step
    assert worst_qs > 0.1  # the quasi-static model misses the transient by > 10 % of a step


def test_small_perturbation_follows_expm(paper):
    cfg, system, op = paper
    dm = build_dynamic_model(cfg, system)
    a = dm.state_matrix()
    x0 = np.asarray(dm.x0)
    rng = np.random.default_rng(2)
    dx0 = 1e-5 * rng.standard_normal(x0.size) * np.maximum(np.abs(x0), 1.0)
    sc = SimulationSpec(fidelity="dynamic_network", t_end_s=0.3, dt_s=1e-3, rtol=1e-11, atol=1e-10)
    res = get_simulator("phasor", "cvodes").run(cfg, system, op, sc, initial_state=x0 + dx0)
    lin = np.stack([expm(a * t) @ dx0 for t in res.t_s[::15]])
    dev = res.states[::15] - x0
    scale = np.max(np.abs(lin), axis=0)
    assert np.max(np.abs(dev - lin) / scale) < 1e-3


def test_cvodes_and_scipy_agree_on_a_stiff_network():
    """Load-only buses with small node capacitance make the dynamic network stiff (scipy: Radau)."""
    from test_dynamic import _dynamic_doc

    cfg = parse_config(to_toml(_dynamic_doc(3, "dispatch")))
    system = system_from_config(cfg)
    op = operating_point(system)
    sc = SimulationSpec(
        fidelity="dynamic_network",
        t_end_s=0.3,
        dt_s=1e-3,
        rtol=1e-10,
        atol=1e-9,
        events=(EventSpec(0.05, "p_step_rel", "G0", 0.1),),
    )
    a = get_simulator("phasor", "cvodes").run(cfg, system, op, sc)
    b = get_simulator("phasor", "scipy").run(cfg, system, op, sc)
    assert a.status == b.status == "ok"
    for name in a.outputs:
        if name.endswith(("p_w", "q_var", "v_ll_v")) and not name.startswith("load"):
            span = np.ptp(b.outputs[name])
            assert np.max(np.abs(a.outputs[name] - b.outputs[name])) <= 1e-4 * span, name


# a load step at bus 2, then the trip of line 1-2 (3.2 A; the triangle stays connected)
NET_EVENTS = (
    EventSpec(0.1, "load_scale", "2", 1.3),
    EventSpec(0.3, "trip", "1-2", 1.0),
)


def post_event_config(cfg, scale: dict, tripped: set):
    """The config after the events, written out here (loads scaled, lines removed)."""
    buses = tuple(
        replace(b, load=LoadSpec(scale[b.name] * b.load.p_w, scale[b.name] * b.load.q_var))
        if b.name in scale
        else b
        for b in cfg.buses
    )
    lines = tuple(ln for ln in cfg.lines if ln.name not in tripped)
    return replace(cfg, buses=buses, lines=lines)


def post_event_system(system, op0, new_cfg):
    """The droop system after the events: the set-points of the run's initial equilibrium
    `op0` on the post-event network (its equilibrium is the droop power flow)."""
    return replace(
        system,
        mode="droop",
        network=build_network(new_cfg),
        p_set_w=np.asarray(op0.p0_w),
        q_set_var=np.asarray(op0.q0_var),
        e0_basis_v=np.asarray(op0.e0_ll_v) * system.basis_scale,
        omega0=np.asarray(op0.omega0),
    )


def test_cvodes_and_scipy_agree_through_a_load_step_and_a_trip(paper):
    events = (EventSpec(0.05, "p_step_rel", "DG2", 0.1), *NET_EVENTS)
    sc = SimulationSpec(
        fidelity="dynamic_network", t_end_s=0.4, dt_s=5e-4, rtol=1e-12, atol=1e-10, events=events
    )
    a, b = assert_solvers_agree(
        lambda solver, spec: get_simulator("phasor", solver).run(*paper, spec), sc
    )
    assert set(a.outputs) == set(b.outputs)
    # the tripped line carries no current after the trip, and did before
    dm = build_dynamic_model(paper[0], paper[1])
    k = dm.state_names.index("1-2.i_d")
    t = a.t_s
    assert np.all(a.states[t > 0.3, k : k + 2] == 0.0)
    before = (t > 0.25) & (t < 0.3)
    assert np.min(np.hypot(a.states[before, k], a.states[before, k + 1])) > 2.0


def test_settles_to_the_equilibrium_of_the_post_event_network(paper):
    cfg, system, op = paper
    sc = SimulationSpec(
        fidelity="dynamic_network", t_end_s=1.0, dt_s=1e-3, rtol=1e-11, atol=1e-9, events=NET_EVENTS
    )
    res = get_simulator("phasor", "cvodes").run(cfg, system, op, sc)
    assert res.status == "ok", res.message
    dm0 = build_dynamic_model(cfg, system)
    new_cfg = post_event_config(cfg, {"2": 1.3}, {"1-2"})
    new = build_dynamic_model(new_cfg, post_event_system(system, dm0.op, new_cfg))
    inv = system.network.inverter_names
    step = {}
    for i, name in enumerate(inv):
        want = {
            "p_w": new.op.p_w[i],
            "q_var": new.op.q_var[i],
            "v_ll_v": abs(new.op.e[i]),
            "f_hz": new.op.omega_rad_s / (2 * np.pi),
        }
        for q, value in want.items():
            y = res.outputs[f"{name}.{q}"]
            step[q] = abs(value - y[0])
            assert step[q] > 1e-5 * abs(value)  # the events move every output
            assert abs(y[-1] - value) <= 1e-6 * step[q] + 1e-12 * abs(value), (name, q)
    # every branch current and node voltage, by magnitude (the run's frame stays at ω*)
    x_end = res.states[-1]
    for j, sname in enumerate(new.state_names):
        if sname.endswith((".i_d", ".v_d")):
            k = dm0.state_names.index(sname)
            got = abs(complex(x_end[k], x_end[k + 1]))
            want = abs(complex(new.x0[j], new.x0[j + 1]))
            assert abs(got - want) <= 1e-6 * want, sname
    assert "1-2.i_d" not in new.state_names


def test_follows_the_emt_run_through_a_load_step_and_a_trip(paper):
    """The paper's network has no node capacitance: the dynamic phasor model is then the exact
    phasor form of the EMT circuit (low-pass), and the state jump at the trip (the line's
    current to 0, the rest continuous) is the EMT backend's, so only the integrators' errors
    (rtol 1e-10) separate the two runs."""
    kw = {"t_end_s": 0.6, "dt_s": 2e-4, "rtol": 1e-10, "atol": 1e-8, "events": NET_EVENTS}
    dyn = get_simulator("phasor", "cvodes").run(
        *paper, SimulationSpec(fidelity="dynamic_network", **kw)
    )
    emt = get_simulator("emt", "cvodes").run(
        *paper, SimulationSpec(backend="emt", measurement="lowpass", **kw)
    )
    qs = get_simulator("phasor", "cvodes").run(
        *paper, SimulationSpec(fidelity="quasi_static", **kw)
    )
    assert dyn.status == emt.status == qs.status == "ok"
    worst_dyn = worst_qs = 0.0
    for name in emt.outputs:
        span = np.ptp(emt.outputs[name])
        worst_dyn = max(worst_dyn, np.max(np.abs(dyn.outputs[name] - emt.outputs[name])) / span)
        if not name.startswith("load"):
            worst_qs = max(worst_qs, np.max(np.abs(qs.outputs[name] - emt.outputs[name])) / span)
    assert worst_dyn < 1e-4  # measured 2.2e-5 (a load's Q, a few var of range), 1.1e-6 on inverters
    assert worst_qs > 0.05  # the quasi-static model misses the switching transients


def _algebraic_node_case(node_c: float):
    """Random network (tests/test_dynamic.py seed 2): 3 inverters and a load bus b1 without
    shunt B, fed by two parallel lines from b2 (EMT treats b1 as an algebraic node)."""
    from test_dynamic import _dynamic_doc

    doc = _dynamic_doc(2, "dispatch")
    doc["model"]["node_capacitance_f"] = node_c
    cfg = parse_config(to_toml(doc))
    system = system_from_config(cfg)
    return cfg, system, operating_point(system)


def test_a_trip_at_an_algebraic_node_follows_emt_as_the_node_capacitance_vanishes():
    """At a bus EMT solves algebraically, the trip of one of its lines is followed by the
    flux-conserving current correction and EMT's algebraic node voltage (phasor_dynamic's
    docstring); what is left between the runs is the effect of the dynamic level's
    fictitious node capacitance, of order C: the deviation falls in proportion to C. Without
    the correction the tiny node capacitor rings with the opened current and the runs differ
    by about a whole step whatever C (measured 1.1–1.4)."""
    events = (EventSpec(0.05, "load_scale", "b1", 1.5), EventSpec(0.15, "trip", "b2-b1", 1.0))
    kw = {"t_end_s": 0.3, "dt_s": 1e-4, "rtol": 1e-10, "atol": 1e-8, "events": events}
    worst = {}
    for c in (1e-6, 1e-8):
        cfg, system, op = _algebraic_node_case(c)
        assert [b.name for b in cfg.buses if b.name not in {i.bus for i in cfg.inverters}] == ["b1"]
        emt = get_simulator("emt", "cvodes").run(
            cfg, system, op, SimulationSpec(backend="emt", measurement="lowpass", **kw)
        )
        dyn = get_simulator("phasor", "cvodes").run(
            cfg, system, op, SimulationSpec(fidelity="dynamic_network", **kw)
        )
        assert dyn.status == emt.status == "ok"
        dev = 0.0
        for name in emt.outputs:
            if name.startswith("load"):
                continue
            # deviations from each run's own start (the equilibria differ by O(C) too)
            a = dyn.outputs[name] - dyn.outputs[name][0]
            b = emt.outputs[name] - emt.outputs[name][0]
            dev = max(dev, np.max(np.abs(a - b)) / np.ptp(b))
        worst[c] = dev
    assert worst[1e-6] < 0.03  # measured 8.2e-3
    assert worst[1e-8] < 3e-4  # measured 7.8e-5
    assert worst[1e-8] < worst[1e-6] / 30


def test_a_load_scaled_to_zero_opens_its_branch_and_power_balances(paper):
    """Scaling a load to 0 opens its R-L branch: its current state and outputs are 0 after,
    and in the settled state the inverters supply exactly the loads plus the lines' I²·R."""
    cfg, system, op = paper
    sc = SimulationSpec(
        fidelity="dynamic_network",
        t_end_s=0.7,
        dt_s=1e-3,
        rtol=1e-11,
        atol=1e-9,
        events=(EventSpec(0.05, "load_scale", "1", 0.0), EventSpec(0.1, "trip", "2-3", 1.0)),
    )
    res = get_simulator("phasor", "cvodes").run(cfg, system, op, sc)
    assert res.status == "ok", res.message
    dm = build_dynamic_model(cfg, system)
    after = res.t_s > 0.05
    k = dm.state_names.index("load@1.i_d")
    assert np.all(res.states[after, k : k + 2] == 0.0)
    assert np.all(res.outputs["load@1.p_w"][after] == 0.0)
    assert res.outputs["load@1.p_w"][0] > 1e4
    x = res.states[-1]
    supplied = sum(res.outputs[f"{i}.p_w"][-1] for i in system.network.inverter_names)
    drawn = sum(res.outputs[f"load@{b}.p_w"][-1] for b in ("2", "3"))
    for ln in cfg.lines:
        if ln.name != "2-3":
            j = dm.state_names.index(f"{ln.name}.i_d")
            drawn += ln.r_ohm * (x[j] ** 2 + x[j + 1] ** 2)
    assert abs(supplied - drawn) <= 1e-7 * supplied
