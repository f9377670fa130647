"""The contract every registered fidelity level must meet (parametrized from the registry, as
optuna's storage tests are from its storages): A equals the Jacobian of the level's own
nonlinear right-hand side, the equilibrium is a fixed point, the structural zero is found,
batched evaluation equals the single one, and renaming buses changes nothing."""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest
from conftest import CONFIGS
from netgen import random_network_doc, to_toml
from refmodel import central_jacobian, match

from droopdesign.analysis.levels import level_analysis, level_evaluator
from droopdesign.config import parse_config
from droopdesign.model import Gains, system_from_config
from droopdesign.model.levels import LEVELS, build_level


def _no_shunt_at_inverters(doc: dict) -> dict:
    """The dynamic levels model pi-section capacitance only away from the inverter buses."""
    at_inv = {inv["bus"] for inv in doc["inverters"]}
    for ln in doc["lines"]:
        if ln["from"] in at_inv or ln["to"] in at_inv:
            ln.pop("b_siemens", None)
    return doc


#: Configs every level is checked on: both paper cases, the coupling case, a random mesh.
DOCS = {
    "paper_case1": tomllib.loads((CONFIGS / "paper_case1.toml").read_text()),
    "paper_case2": tomllib.loads((CONFIGS / "paper_case2.toml").read_text()),
    "paper_case1_coupling": tomllib.loads((CONFIGS / "paper_case1_coupling.toml").read_text()),
    "random4": _no_shunt_at_inverters(
        random_network_doc(np.random.default_rng(11), "dispatch", n_inv=4)
    ),
}


def _config(doc: dict, level: str):
    doc = copy.deepcopy(doc)
    doc.pop("design", None)
    doc.pop("sweep", None)
    doc.setdefault("model", {})["fidelity"] = level
    return parse_config(to_toml(doc), f"contract:{level}")


@pytest.fixture(scope="module", params=[(lv, d) for lv in LEVELS for d in DOCS], ids=str)
def built(request):
    level, doc_name = request.param
    config = _config(DOCS[doc_name], level)
    system = system_from_config(config)
    return level, doc_name, config, system, build_level(level, config, system)


def test_a_is_the_jacobian_of_the_levels_own_rhs(built):
    level, _, _, _, model = built
    a = model.state_matrix()
    x0 = np.asarray(model.x0)
    scale = np.max(np.abs(a @ np.maximum(np.abs(x0), 1.0)))
    assert np.max(np.abs(model.rhs(x0))) < 1e-8 * scale, "the equilibrium is not a fixed point"
    jac = central_jacobian(model.rhs, x0, 1e-4 * np.maximum(np.abs(x0), 1.0))
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-6 * np.max(np.abs(a)))
    lam_a, lam_j = match(np.linalg.eigvals(a), np.linalg.eigvals(jac))
    err = np.abs(lam_a - lam_j) / np.maximum(np.abs(lam_j), 1e-3 * np.max(np.abs(lam_j)))
    assert err.max() < 1e-6
    assert len(model.state_names) == a.shape[0] == x0.size


def test_structural_zero_is_found(built):
    level, _, config, system, model = built
    a = model.state_matrix()
    v = model.structural_vector()
    assert np.max(np.abs(a @ v)) < 1e-9 * np.max(np.abs(a)) * np.max(np.abs(model.x0))
    modes = level_analysis(config, system, level).modes
    structural = np.asarray(modes.structural)
    assert structural.sum() == 1
    lam = np.asarray(modes.eigenvalues)
    assert abs(lam[structural][0]) < 1e-6 * np.max(np.abs(lam))


def test_batched_equals_single(built):
    level, _, config, system, model = built
    g = system.gains
    ev = level_evaluator(config, system, level)
    scale = np.array([[1.0], [0.8], [1.25]])  # three designs: the config's gains and two more
    kp, kv, wf = (scale * np.asarray(x)[None, :] for x in (g.kp, g.kv, g.wf))
    res = ev.evaluate(kp, kv, wf)
    for k in range(3):
        single = model.state_matrix(Gains(kp[k], kv[k], wf[k]))
        np.testing.assert_allclose(res.a[k], single, rtol=0, atol=1e-9 * np.max(np.abs(single)))
        lam_b, lam_s = match(np.asarray(res.eigenvalues[k]), np.linalg.eigvals(single))
        np.testing.assert_allclose(lam_b, lam_s, rtol=0, atol=1e-7 * np.max(np.abs(lam_s)))


def _renamed(doc: dict) -> dict:
    doc = copy.deepcopy(doc)
    names = {b["name"]: f"renamed {k} ⚡" for k, b in enumerate(doc["buses"])}
    for b in doc["buses"]:
        b["name"] = names[b["name"]]
    for ln in doc["lines"]:
        ln["from"], ln["to"] = names[ln["from"]], names[ln["to"]]
    for inv in doc["inverters"]:
        inv["bus"] = names[inv["bus"]]
    for ev in doc.get("simulation", {}).get("events", []):
        if "bus" in ev:
            ev["bus"] = names[ev["bus"]]
    return doc


def test_renaming_buses_changes_nothing(built):
    level, doc_name, config, system, model = built
    other_cfg = _config(_renamed(DOCS[doc_name]), level)
    other = build_level(level, other_cfg, system_from_config(other_cfg))
    lam, lam_o = match(
        np.linalg.eigvals(model.state_matrix()), np.linalg.eigvals(other.state_matrix())
    )
    np.testing.assert_allclose(lam, lam_o, rtol=0, atol=1e-9 * np.max(np.abs(lam)))
