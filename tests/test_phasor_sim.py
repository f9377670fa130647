"""The phasor backend: two implementations agree; small-signal runs follow expm(A·t)."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest
from netgen import random_network_doc, to_toml
from scipy.linalg import expm
from twosolvers import assert_solvers_agree

from droopdesign.config import SimulationSpec, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.model import equilibrium_state, operating_point, state_matrix, system_from_config
from droopdesign.simulate import get_simulator

ROOT = Path(__file__).resolve().parents[1]
TIGHT = {"rtol": 1e-12, "atol": 1e-11}


def _prepare(doc: dict):
    cfg = parse_config(to_toml(doc))
    system = system_from_config(cfg)
    return cfg, system, operating_point(system)


def _paper_doc(case: str) -> dict:
    return tomllib.loads((ROOT / "configs" / f"{case}.toml").read_text())


def _agree(cfg, system, op, scenario):
    """The two solvers' runs agree within their own error estimates (tests/twosolvers.py)."""
    a, b = assert_solvers_agree(
        lambda solver, spec: get_simulator("phasor", solver).run(cfg, system, op, spec), scenario
    )
    np.testing.assert_array_equal(a.t_s, b.t_s)
    return a


@pytest.mark.parametrize(("case", "q_step"), [("paper_case1", 0.10), ("paper_case2", 0.15)])
def test_cvodes_and_scipy_agree_on_paper_scenario(case, q_step):
    cfg, system, op = _prepare(_paper_doc(case))
    scenario = SimulationSpec(
        t_end_s=1.0,
        dt_s=5e-4,
        events=(
            EventSpec(0.5, "p_step_rel", "DG2", 0.10),
            EventSpec(0.5, "q_step_rel", "DG3", q_step),
        ),
        **TIGHT,
    )
    res = _agree(cfg, system, op, scenario)
    # before the step the run sits at the equilibrium; after it, DG2 delivers more power
    before = res.t_s < 0.5
    assert np.ptp(res.outputs["DG2.p_w"][before]) < 1e-6 * op.p_w[1]
    assert res.outputs["DG2.p_w"][-1] > op.p_w[1]


def test_cvodes_and_scipy_agree_with_load_step_and_line_trip():
    rng = np.random.default_rng(5)
    doc = random_network_doc(rng, "droop", n_inv=4)
    doc["lines"].append(
        {
            "from": doc["lines"][0]["from"],
            "to": doc["lines"][0]["to"],
            "r_ohm": 0.7,
            "x_ohm": 1.9,
            "name": "spare",
        }
    )
    bus = next(b["name"] for b in doc["buses"] if "load" in b)
    cfg, system, op = _prepare(doc)
    scenario = SimulationSpec(
        t_end_s=0.6,
        dt_s=1e-3,
        events=(EventSpec(0.1, "load_scale", bus, 1.3), EventSpec(0.3, "trip", "spare", 1.0)),
        **TIGHT,
    )
    _agree(cfg, system, op, scenario)


@pytest.mark.parametrize("mode", ["dispatch", "droop"])
def test_small_perturbation_follows_expm(mode):
    for case in ("paper_case1", "random"):
        doc = (
            _paper_doc("paper_case1")
            if case == "paper_case1"
            else random_network_doc(np.random.default_rng(8), mode, n_inv=3)
        )
        doc = {**doc, "operating_point": {"mode": mode}}
        cfg, system, op = _prepare(doc)
        g = system.gains
        a = state_matrix(op.e, system.network.y_reduced, g.kp, g.kv / system.basis_scale, g.wf)
        x0 = equilibrium_state(op)
        rng = np.random.default_rng(1)
        dx0 = rng.standard_normal(x0.size) * np.where(np.arange(x0.size) % 3 == 0, 1e-4, 1e-3)
        scenario = dataclasses.replace(SimulationSpec(t_end_s=0.3, dt_s=1e-3), **TIGHT)
        res = get_simulator("phasor", "cvodes").run(
            cfg, system, op, scenario, initial_state=x0 + dx0
        )
        assert res.status == "ok"
        lin = np.stack([expm(a * t) @ dx0 for t in res.t_s[::10]])
        dev = res.states[::10] - x0
        scale = np.max(np.abs(lin), axis=0)
        assert np.max(np.abs(dev - lin) / scale) < 1e-3


def test_integrator_cache_reuses_without_changing_results():
    """An `IntegratorCache` kept across runs with other gains and set-points gives the very same
    states as runs that build their own integrators, and holds one per network and grid."""
    from droopdesign.simulate.integrate import IntegratorCache
    from droopdesign.simulate.phasor import PhasorSimulator

    cfg, system, op = _prepare(_paper_doc("paper_case1"))
    scenario = SimulationSpec(
        t_end_s=0.6,
        dt_s=5e-4,
        events=(EventSpec(0.3, "p_step_rel", "DG2", 0.10),),
    )
    cache = IntegratorCache()
    kept, fresh = PhasorSimulator("cvodes", cache=cache), PhasorSimulator("cvodes")
    for scale in (1.0, 1.3, 0.7):
        g = system.gains
        s = system.with_gains(dataclasses.replace(g, kp=g.kp * scale, wf=g.wf / scale))
        o = operating_point(s)
        a, b = kept.run(cfg, s, o, scenario), fresh.run(cfg, s, o, scenario)
        assert a.status == b.status == "ok"
        np.testing.assert_array_equal(a.states, b.states)
    # two segments on one network, with grids of the same length: one integrator for all runs
    assert len(cache) == 1
