"""The phasor backend at the dynamic_network fidelity: two solvers, expm, and EMT agreement."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from droopdesign.config import SimulationSpec, load_config
from droopdesign.config.types import EventSpec
from droopdesign.errors import ConfigError
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.dynamic import build_dynamic_model
from droopdesign.simulate import get_simulator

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
    # tight tolerances: a load's Q moves by under 1 var out of 6 kvar
    a = _run(paper, "phasor", "cvodes", rtol=1e-13, atol=1e-11)
    b = _run(paper, "phasor", "scipy", rtol=1e-13, atol=1e-11)
    assert a.backend.endswith("(dynamic_network)")
    for name in a.outputs:
        dev = np.max(np.abs(a.outputs[name] - b.outputs[name])) / np.ptp(b.outputs[name])
        assert dev <= 1e-6, (name, dev)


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


def test_network_events_not_supported_yet(paper):
    cfg, system, op = paper
    sc = SimulationSpec(
        fidelity="dynamic_network", t_end_s=0.2, events=(EventSpec(0.1, "load_scale", "1", 1.2),)
    )
    with pytest.raises(ConfigError, match=r"simulation.events\[0\]"):
        get_simulator("phasor", "cvodes").run(cfg, system, op, sc)


def test_cvodes_and_scipy_agree_on_a_stiff_network():
    """Load-only buses with small node capacitance make the dynamic network stiff (scipy: Radau)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from netgen import to_toml
    from test_dynamic import _dynamic_doc

    from droopdesign.config import parse_config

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
