"""A line's ideal transformer (``ratio``) and a load's voltage basis (``v_v``) at every level:
the quasi-static Ybus against the circuit solved with the transformer as a constraint, the
dynamic level's A against the Jacobian of its own nonlinear model, and the dynamic phasor run
against the EMT circuit (an independent implementation of the same incidence)."""

from __future__ import annotations

import numpy as np
import pytest
from netgen import random_network_doc, to_toml
from refmodel import central_jacobian

from droopdesign.config import SimulationSpec, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.dynamic import build_dynamic_model
from droopdesign.network import build_network
from droopdesign.network.ybus import build_ybus
from droopdesign.simulate import get_simulator


def _tapped_doc(seed: int) -> dict:
    """A random droop network the dynamic level models, every other line behind an ideal
    transformer (ratio 0.95–1.05) and every load given at 1.05 × the nominal voltage, dispatched
    by its own droop power flow (an exact dispatch)."""
    rng = np.random.default_rng([91, seed])
    doc = random_network_doc(rng, "droop")
    doc["model"] = {"fidelity": "dynamic_network"}
    inv_buses = {i["bus"] for i in doc["inverters"]}
    v = doc["system"]["voltage_v"]
    for b in doc["buses"]:
        if "load" in b:
            b["load"]["q_var"] = abs(b["load"]["q_var"])
            b["load"]["v_v"] = 1.05 * v
    for k, ln in enumerate(doc["lines"]):
        if ln["from"] in inv_buses or ln["to"] in inv_buses:
            ln.pop("b_siemens", None)
        if k % 2 == 0:
            ln["ratio"] = float(rng.uniform(0.95, 1.05))
    op = operating_point(system_from_config(parse_config(to_toml(doc))))
    doc["operating_point"] = {"mode": "dispatch"}
    for k, inv in enumerate(doc["inverters"]):
        inv.pop("e0_v"), inv.pop("f0_hz")
        inv["p_w"], inv["q_var"] = float(op.p_w[k]), float(op.q_var[k])
    return doc


def _two_port_ybus(r: float, x: float, b: float, t: float) -> np.ndarray:
    """The 2 × 2 admittance of an ideal transformer t:1 followed by a pi section, from the
    circuit's equations with the transformer's internal node v' and current i' unknown:
    v_a = t·v', i_a = i'/t (independent of `build_ybus`'s closed form)."""
    ys, ysh = 1 / complex(r, x), 0.5j * b
    y = np.zeros((2, 2), complex)
    for col, (va, vb) in enumerate(((1.0, 0.0), (0.0, 1.0))):
        # unknowns v', i_a, i_b: t·v' = va; i_a·t = (ys + ysh)·v' − ys·vb; i_b = (ys + ysh)·vb − ys·v'
        m = np.array([[t, 0, 0], [-(ys + ysh), t, 0], [ys, 0, 1]], complex)
        rhs = np.array([va, -ys * vb, (ys + ysh) * vb], complex)
        _, ia, ib = np.linalg.solve(m, rhs)
        y[:, col] = ia, ib
    return y


def test_tapped_line_ybus_is_the_transformer_circuit():
    doc = {
        "system": {"name": "t", "frequency_hz": 50.0, "voltage_v": 400.0},
        "buses": [{"name": "a"}, {"name": "b", "load": {"p_w": 1e3, "q_var": 2e2, "v_v": 380.0}}],
        "lines": [{"from": "a", "to": "b", "r_ohm": 0.1, "x_ohm": 0.3, "b_siemens": 1e-4}],
        "inverters": [
            {"name": "g", "bus": "a", "p_w": 1e3, "q_var": 0.0, "kp": 1e-4, "kv": 1e-3, "wf": 30}
        ],
    }
    doc["lines"][0]["ratio"] = 1.07
    y = build_ybus(parse_config(to_toml(doc)))
    expected = _two_port_ybus(0.1, 0.3, 1e-4, 1.07)
    expected[1, 1] += complex(1e3, -2e2) / 380.0**2  # the load at its own voltage basis
    np.testing.assert_allclose(y, expected, rtol=1e-13, atol=0)


@pytest.mark.parametrize("seed", [0, 1, 2, 4])  # seed 3: its droop flow has no solution
def test_dynamic_a_with_transformers_equals_the_jacobian_of_its_rhs(seed):
    cfg = parse_config(to_toml(_tapped_doc(seed)))
    system = system_from_config(cfg)
    dm = build_dynamic_model(cfg, system)
    # the dynamic network at the nominal frequency is the quasi-static one (two formulations)
    y_dyn = dm.network.ybus(cfg.system.omega_rad_s)
    np.testing.assert_allclose(
        y_dyn, build_network(cfg).ybus, rtol=0, atol=1e-12 * abs(y_dyn).max()
    )
    a = dm.state_matrix()
    x0 = np.asarray(dm.x0)
    assert np.max(np.abs(dm.rhs(x0))) < 1e-8 * np.max(np.abs(a @ np.maximum(np.abs(x0), 1.0)))
    jac = central_jacobian(dm.rhs, x0, 1e-4 * np.maximum(np.abs(x0), 1.0))
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-7 * np.max(np.abs(a)))


def test_dynamic_phasor_run_with_transformers_follows_emt():
    """A set-point step on a network with transformers and loads at their own voltage basis:
    the dynamic phasor run (the model A linearizes) and the EMT circuit agree, from the same
    equilibrium, to 3e-5 of the step's response (as tests/test_dynamic.py's trip case)."""
    cfg = parse_config(to_toml(_tapped_doc(1)))
    system = system_from_config(cfg)
    op = operating_point(system)
    inv = cfg.inverters[0].name
    kw = {
        "t_end_s": 0.15,
        "dt_s": 1e-4,
        "rtol": 1e-10,
        "atol": 1e-8,
        "events": (EventSpec(0.02, "p_step_rel", inv, 0.1),),
    }
    emt = get_simulator("emt", "cvodes").run(
        cfg, system, op, SimulationSpec(backend="emt", measurement="lowpass", **kw)
    )
    dyn = get_simulator("phasor", "cvodes").run(
        cfg, system, op, SimulationSpec(fidelity="dynamic_network", **kw)
    )
    assert dyn.status == emt.status == "ok"
    names = [k for k in emt.outputs if k.endswith((".p_w", ".q_var")) and not k.startswith("load")]
    span = max(np.ptp(emt.outputs[k]) for k in names)  # the step's response
    dev = max(np.max(np.abs(dyn.outputs[k] - emt.outputs[k])) for k in names)
    assert dev < 3e-5 * span, (dev, span)
