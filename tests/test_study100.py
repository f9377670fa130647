"""The 100-inverter study's feeder (benchmarks/feeder100_net.py): its import reproduces
pandapower's own power flow bus by bus at 100 inverters, with the coupling impedances the
study gives; the designed config (benchmarks/feeder100.py) carries the design record's gains."""

from __future__ import annotations

import math
import sys

import pytest
from clirun import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))


@pytest.mark.slow
def test_feeder100_import_matches_pandapower_power_flow(tmp_path):
    pp = pytest.importorskip("pandapower")
    from feeder100_net import feeder_net
    from importnets import compare_voltages, user_flow

    from droopdesign.io.netimport import ImportOptions, import_network

    net = feeder_net(100)
    opts = ImportOptions(coupling_x_pu=0.06, coupling_r_pu=0.015)
    path = tmp_path / "feeder100.json"
    pp.to_json(net, str(path))
    result = import_network(str(path), opts)
    doc = result.document
    assert len(doc["inverters"]) == 100 and len(doc["buses"]) == 133
    dv, dang, op = compare_voltages(result, user_flow(net))
    assert dv < 1e-7  # pu, pandapower solved to 1e-9 MVA
    assert dang < 1e-5  # deg
    # the coupling impedance of each site, per unit of its own rating at 20 kV
    for inv in doc["inverters"]:
        z_base = 20e3**2 / inv["rating_va"]
        assert inv["coupling_x_ohm"] == pytest.approx(0.06 * z_base, rel=1e-12)
        assert inv["coupling_r_ohm"] == pytest.approx(0.015 * z_base, rel=1e-12)
        assert inv["kp"] == pytest.approx(2 * math.pi * 0.5 / inv["rating_va"], rel=1e-12)
    # the dispatch: every site the same share of its rating, the slack battery the rest
    shares = [
        inv["p_w"] / inv["rating_va"] for inv in doc["inverters"] if inv["name"].startswith("PV")
    ]
    assert max(shares) - min(shares) < 1e-9
    ref = user_flow(net)
    total_p = sum(inv["p_w"] for inv in doc["inverters"])
    assert total_p == pytest.approx((ref.res_sgen.p_mw.sum() + ref.res_gen.p_mw.sum()) * 1e6)
    total_load = sum(b["load"]["p_w"] for b in doc["buses"] if "load" in b)
    assert abs(total_p / total_load - 1) < 0.02  # loads at nominal voltage, plus the losses


def test_quasi_static_mx_rhs_equals_numpy_rhs_and_sx_run():
    """From `MX_MIN_INVERTERS` inverters on, the quasi-static phasor model's casadi form is MX:
    its dx/dt equals the level's numpy model's (`phasor_rhs`, written separately) at random
    states, and a short CVODES run of it equals the SX form's run (the form below the
    threshold)."""
    import casadi as ca
    import numpy as np
    from scalegen import radial_feeder

    from droopdesign import names
    from droopdesign.config import SimulationSpec
    from droopdesign.config.loader import parse_config
    from droopdesign.model import operating_point, phasor_rhs, system_from_config
    from droopdesign.simulate.composed_phasor import composed_problem
    from droopdesign.simulate.integrate import MX_MIN_INVERTERS

    n = MX_MIN_INVERTERS
    cfg = parse_config(radial_feeder(n, seed=3))
    system = system_from_config(cfg)
    op = operating_point(system)
    scenario = cfg.simulation or SimulationSpec(fidelity=names.QUASI_STATIC)
    seg_model = composed_problem(cfg, system, op, scenario).models[0]
    rhs = seg_model.casadi()
    assert isinstance(rhs.ode, ca.MX)
    p = seg_model.params
    f = ca.Function("f", [rhs.x, rhs.p], [rhs.ode])
    rng = np.random.default_rng(0)
    x0 = np.zeros(3 * n)
    x0[1::3], x0[2::3] = op.e.real, op.e.imag
    for _ in range(3):
        x = x0 * (1 + 0.01 * rng.standard_normal(3 * n)) + 0.1 * rng.standard_normal(3 * n)
        ref = phasor_rhs(x, system, op)
        got = np.asarray(f(x, p)).ravel()
        assert np.max(np.abs(got - ref)) <= 1e-9 * np.max(np.abs(ref))
    # the SX form of the same expression (what fewer inverters get), integrated alike
    xs, ps = ca.SX.sym("x", rhs.x.shape[0]), ca.SX.sym("p", rhs.p.shape[0])
    sx_ode = ca.Function("g", [rhs.x, rhs.p], [rhs.ode]).expand()(xs, ps)
    kick = x0.copy()
    kick[0::3] += 0.5  # rad/s off the equilibrium
    grid = [0.01, 0.02]
    runs = [
        np.asarray(
            ca.integrator("i", "cvodes", {"x": xx, "p": pp, "ode": ode}, 0.0, grid)(x0=kick, p=p)[
                "xf"
            ]
        )
        for xx, pp, ode in ((rhs.x, rhs.p, rhs.ode), (xs, ps, sx_ode))
    ]
    assert np.max(np.abs(runs[0] - runs[1])) <= 1e-6 * np.max(np.abs(runs[1]))


def test_dynamic_mx_rhs_equals_numpy_rhs():
    """The dynamic phasor model's casadi form from `MX_MIN_INVERTERS` inverters on (MX) equals
    the level's own numpy right-hand side (written separately) at random states."""
    import casadi as ca
    import numpy as np
    from composedref import phasor_rhs_against_level
    from scalegen import radial_feeder

    from droopdesign import names
    from droopdesign.config.loader import parse_config
    from droopdesign.model import system_from_config
    from droopdesign.model.dynamic import build_dynamic_model
    from droopdesign.simulate.integrate import MX_MIN_INVERTERS

    cfg = parse_config(radial_feeder(MX_MIN_INVERTERS, seed=3))
    system = system_from_config(cfg)
    dm = build_dynamic_model(cfg, system)
    for seed in (1, 2):
        got, ref = phasor_rhs_against_level(
            dm, cfg, system, names.DYNAMIC_NETWORK, seed=seed, sym=ca.MX
        )
        assert np.max(np.abs(got - ref)) <= 1e-9 * np.max(np.abs(ref))


def test_emt_mx_rhs_equals_numpy_rhs():
    """EMT's casadi right-hand side from `MX_MIN_INVERTERS` inverters on (MX, with the time
    symbol) equals its independent numpy right-hand side (the scipy solver's)."""
    import casadi as ca
    import numpy as np
    from scalegen import radial_feeder

    from droopdesign.config import SimulationSpec
    from droopdesign.config.loader import parse_config
    from droopdesign.model import operating_point, system_from_config
    from droopdesign.simulate.emt import emt_problem
    from droopdesign.simulate.integrate import MX_MIN_INVERTERS

    cfg = parse_config(radial_feeder(MX_MIN_INVERTERS, seed=3))
    system = system_from_config(cfg)
    problem = emt_problem(cfg, system, operating_point(system), SimulationSpec(backend="emt"))
    model = problem.models[0]
    rhs = model.casadi()
    assert isinstance(rhs.ode, ca.MX)
    f = ca.Function("f", [rhs.t, rhs.x, rhs.p], [rhs.ode])
    rng = np.random.default_rng(2)
    for t in (0.0, 0.0131):
        x = np.asarray(problem.x0) * (1 + 0.01 * rng.standard_normal(problem.x0.size))
        ref = model.numpy(t, x)
        got = np.asarray(f(t, x, model.params)).ravel()
        assert np.max(np.abs(got - ref)) <= 1e-9 * np.max(np.abs(ref))


def test_mx_form_under_cvodes_agrees_with_scipy():
    """The MX form's CVODES run (LAPACK's LU, `MX_LINEAR_SOLVER`) through the simulator equals
    the independent scipy backend's run of the same scenario (its numpy right-hand side)."""
    import dataclasses

    import numpy as np
    from scalegen import radial_feeder

    from droopdesign.config import SimulationSpec
    from droopdesign.config.loader import parse_config
    from droopdesign.config.types import EventSpec
    from droopdesign.model import operating_point, system_from_config
    from droopdesign.simulate import get_simulator
    from droopdesign.simulate.integrate import MX_MIN_INVERTERS

    cfg = parse_config(radial_feeder(MX_MIN_INVERTERS, seed=3))
    system = system_from_config(cfg)
    op = operating_point(system)
    name = cfg.inverters[0].name
    sc = dataclasses.replace(
        cfg.simulation or SimulationSpec(),
        t_end_s=0.3,
        dt_s=1e-3,
        rtol=1e-9,
        atol=1e-8,
        events=(EventSpec(0.05, "p_step_rel", name, 0.1),),
    )
    runs = [get_simulator("phasor", s).run(cfg, system, op, sc) for s in ("cvodes", "scipy")]
    assert all(r.status == "ok" for r in runs), [r.message for r in runs]
    key = f"{name}.p_w"
    a, b = (np.asarray(r.outputs[key]) for r in runs)
    step = abs(b[-1] - b[0])
    assert step > 0 and np.max(np.abs(a - b)) <= 1e-4 * step + 1e-6 * np.max(np.abs(b))
