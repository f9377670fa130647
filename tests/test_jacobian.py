"""A equals the Jacobian of the nonlinear model (two formulations), paper cases and random nets."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from netgen import random_network_doc, to_toml
from refmodel import ReferenceModel, central_jacobian, match

from droopdesign.config import parse_config
from droopdesign.model import equilibrium_state, phasor_rhs
from droopdesign.pipeline import run_analysis

ROOT = Path(__file__).resolve().parents[1]
N_RANDOM = 55


def _cases() -> list[tuple[str, dict]]:
    cases = []
    for name in ("paper_case1", "paper_case2"):
        doc = tomllib.loads((ROOT / "configs" / f"{name}.toml").read_text())
        cases.append((name, doc))
        droop = {**doc, "operating_point": {"mode": "droop"}}
        cases.append((f"{name}-droop", droop))
    for k in range(N_RANDOM):  # each random network in both operating-point modes
        for mode in ("dispatch", "droop"):
            rng = np.random.default_rng([20261213, k])
            cases.append((f"random{k}-{mode}", random_network_doc(rng, mode)))
    # coupling impedances (source behind R + jX, powers measured at the bus)
    for name in ("paper_case1", "paper_case2"):
        doc = tomllib.loads((ROOT / "configs" / f"{name}.toml").read_text())
        for inv in doc["inverters"]:
            inv["coupling_r_ohm"], inv["coupling_x_ohm"] = 0.05, 0.4
        # the dynamic level's PCC node capacitance (87 var at 1 µF) would upset case II's ~1 kVA
        doc["model"] = {"node_capacitance_f": 1e-8}
        cases.append((f"{name}-coupled", doc))
        cases.append((f"{name}-coupled-droop", {**doc, "operating_point": {"mode": "droop"}}))
    for k in range(8):  # random networks, every other inverter coupled
        rng = np.random.default_rng([20261214, k])
        doc = random_network_doc(rng, ("dispatch", "droop")[k % 2])
        for j, inv in enumerate(doc["inverters"]):
            if j % 2 == k % 2:
                inv["coupling_r_ohm"] = float(rng.uniform(0.0, 0.2))
                inv["coupling_x_ohm"] = float(rng.uniform(0.05, 1.0))
        cases.append((f"random{k}-coupled", doc))
    return cases


CASES = _cases()


@pytest.fixture(scope="module", params=CASES, ids=[c[0] for c in CASES])
def case(request):
    name, doc = request.param
    return doc, run_analysis(parse_config(to_toml(doc), name))


def test_a_equals_central_difference_jacobian_of_phasor_model(case):
    doc, an = case
    x0 = equilibrium_state(an.op)
    f0 = phasor_rhs(x0, an.system, an.op)
    assert np.max(np.abs(f0)) < 1e-8 * np.max(np.abs(x0))  # the operating point is an equilibrium
    steps = 1e-3 * np.maximum(np.abs(x0), 1.0)
    jac = central_jacobian(lambda x: phasor_rhs(x, an.system, an.op), x0, steps)
    scale = np.max(np.abs(an.paper.a))
    np.testing.assert_allclose(an.paper.a, jac, rtol=0, atol=1e-8 * scale)


def test_eigenvalues_equal_those_of_independent_polar_model(case):
    doc, an = case
    op, sysm = an.op, an.system
    ref = ReferenceModel(
        doc,
        p0=op.p0_w,
        q0=op.q0_var,
        e0_basis=op.e0_ll_v * sysm.basis_scale,
        w0=op.omega0,
        w_star=op.omega_rad_s,
    )
    x0 = ref.state_at(op.e)
    scale_s = max(np.max(np.abs(x0[1::3])), np.max(np.abs(x0[2::3])), 1.0)
    f0 = ref.rhs(x0)
    # the package's operating point is an equilibrium of the reference model (full Ybus, no Kron)
    assert np.max(np.abs(f0[0::3])) < 1e-9 * op.omega_rad_s
    assert np.max(np.abs(f0[1::3]) / ref.wf) < 1e-7 * scale_s
    assert np.max(np.abs(f0[2::3]) / ref.wf) < 1e-7 * scale_s
    steps = np.tile([1e-4, 1e-4 * scale_s, 1e-4 * scale_s], op.e.size)
    jac = central_jacobian(ref.rhs, x0, steps)
    lam_ref = np.linalg.eigvals(jac)
    lam, ref_m = match(np.asarray(an.paper.modes.eigenvalues), lam_ref)
    radius = np.max(np.abs(lam_ref))
    err = np.abs(lam - ref_m) / np.maximum(np.abs(ref_m), 1e-3 * radius)
    assert np.max(err) < 1e-6, (lam, ref_m)
