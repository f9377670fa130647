"""The contract of every registered component combination (generated from the registry,
`droopdesign.model.components.registry`): one network treatment and, per inverter, one
component per slot. A combination that fits together must

- give the same right-hand side from numpy and from casadi (SX and MX) — one definition of
  each component's equations over the array module;
- have its equilibrium as a fixed point;
- have the derived A (casadi's exact Jacobian, its gain polynomial certified) equal to the
  central-difference Jacobian of its numpy right-hand side, an independent differentiation;
- have the structural vector (every phasor rotated alike) in A's null space;
- name every state once;

and one that does not fit (a component lacking a signal or a fact it needs) is refused with a
`ConfigError` naming the slot. The hand linearizations that stay for speed are held to the
derived A on today's levels by `tests/test_presets.py`.
"""

from __future__ import annotations

import itertools
import tomllib
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from conftest import CONFIGS
from netgen import to_toml
from refmodel import central_jacobian

from droopdesign import names
from droopdesign.config import EpllSpec, parse_config
from droopdesign.errors import ConfigError
from droopdesign.model import system_from_config
from droopdesign.model.components.base import SLOTS
from droopdesign.model.components.registry import COMPONENTS, NETWORKS
from droopdesign.model.compose import Composition, Slots, check
from droopdesign.model.presets import build_composed

#: Configs with and without inner loops, with coupling impedances, droop and dispatch modes.
CONFIG_FILES = ("paper_case1_coupling", "pogaku_design")
SINGLE = EpllSpec()  # the paper's single-phase chain (one ripple harmonic)
THREE = EpllSpec(a0_v=480.0 * np.sqrt(2.0 / 3.0), chain=names.EPLL_THREE_PHASE, filter=names.EPLL)


def _config(stem: str, transient: bool = True):
    """The config with the transient droop's derivative gains given per inverter (read by the
    ``transient_droop`` outer control only): kpd·wf = 0.3·kp, kvd·wf = 0.2·kv, so that its
    derivative terms weigh in A as much as the droop's slopes (`transient`: under
    ``[droop] law = "transient_droop"``, which grid-following units do not sit beside yet)."""
    doc = tomllib.loads((CONFIGS / f"{stem}.toml").read_text())
    doc.pop("design", None)
    doc.pop("sweep", None)
    if transient:
        doc["droop"]["law"] = "transient_droop"
    for inv in doc["inverters"] if transient else ():
        kp = inv.get("kp", doc["droop"].get("kp"))
        kv = inv.get("kv", doc["droop"].get("kv"))
        wf = inv.get("wf", doc["droop"].get("wf"))
        inv["kpd"], inv["kvd"] = 0.3 * kp / wf, 0.2 * kv / wf
    return parse_config(to_toml(doc), stem)


def _combinations():
    slot_names = [tuple(COMPONENTS[s]) for s in SLOTS]
    for network in NETWORKS:
        for combo in itertools.product(*slot_names):
            yield network, Slots(**dict(zip(SLOTS, combo, strict=True)))


def _composition(network: str, slots: Slots, n: int) -> Composition:
    spec = THREE if slots.measurement == "epll_filter" else SINGLE
    return Composition.uniform(network, n, slots, epll=spec)


def _fits(network: str, slots: Slots, inverter_names) -> bool:
    try:
        check(_composition(network, slots, len(inverter_names)), inverter_names)
    except ConfigError:
        return False
    return True


@pytest.fixture(scope="module", params=CONFIG_FILES)
def config(request):
    cfg = _config(request.param)
    return cfg, system_from_config(cfg)


COMBOS = list(_combinations())


def test_the_registry_has_the_expected_fitting_combinations():
    names_ = ("a", "b")
    fits = [(net, s) for net, s in COMBOS if _fits(net, s, names_)]
    # the PI loops and the LC filter only together, and only on the dynamic network; the
    # transient droop only after a measurement with the low-pass (not the E-PLL filter)
    droop = {(net, replace(s, outer="")) for net, s in fits if s.outer == "droop"}
    transient = {(net, replace(s, outer="")) for net, s in fits if s.outer == "transient_droop"}
    assert len(droop) == 9
    assert transient == {(net, s) for net, s in droop if s.measurement != "epll_filter"}
    assert len(fits) == len(droop) + len(transient)
    assert all((s.inner == "pi_loops") == (s.filter == "lc") for _, s in fits)
    assert all(net == "dynamic" for net, s in fits if s.filter == "lc")


@pytest.mark.parametrize(("network", "slots"), COMBOS, ids=str)
def test_a_combination_meets_the_contract_or_is_refused(config, network, slots):
    cfg, system = config
    comp = _composition(network, slots, system.n)
    if not _fits(network, slots, system.network.inverter_names):
        with pytest.raises(ConfigError, match="model.components"):
            build_composed(comp, cfg, system)
        return
    if slots.inner == "pi_loops" and not all(i.has_inner_loops for i in cfg.inverters):
        with pytest.raises(ConfigError, match=r"inverters\[\d+\]\.control"):
            build_composed(comp, cfg, system)
        return
    _contract(build_composed(comp, cfg, system))


def test_a_mixed_composition_meets_the_contract():
    """Per inverter: the E-PLL as the filter on one, the E-PLL chain in series on another, the
    low-pass on the rest; the PI loops and LC filter on two (the outer controls then form two
    groups, the state layout is no longer the standard one)."""
    cfg = _config("pogaku_design")
    system = system_from_config(cfg)
    slots = (
        Slots(measurement="epll_filter"),
        Slots(measurement="epll", inner="pi_loops", filter="lc"),
        Slots(inner="pi_loops", filter="lc"),
        Slots(),
    )
    comp = Composition("dynamic", slots, {"epll": THREE})
    _contract(build_composed(comp, cfg, system))


@pytest.mark.parametrize("network", tuple(NETWORKS))
def test_a_composition_with_a_grid_following_unit_meets_the_contract(network):
    """DG3 grid-following (its current loop through the coupling inductor on the dynamic
    network, a current source on the algebraic one), DG1 and DG2 droop inverters: the
    registry's grid-following component with every network treatment; an all-grid-following
    composition is refused (it forms no grid)."""
    cfg = _config("paper_case1_grid_following", transient=False)
    system = system_from_config(cfg)
    slots = (Slots(), Slots(), Slots(outer="grid_following"))
    level = build_composed(Composition(network, slots), cfg, system)
    assert [s.group for s in level.model.states].count("pll") == 4
    _contract(level)
    with pytest.raises(ConfigError, match="forms the grid"):
        build_composed(Composition(network, (Slots(outer="grid_following"),) * 3), cfg, system)


def _contract(level) -> None:
    model = level.model
    x0 = np.asarray(model.x0)
    m = x0.size
    assert len(set(model.state_names)) == m == len(model.states)
    a = level.state_matrix()
    scale = np.max(np.abs(a @ np.maximum(np.abs(x0), 1.0)))
    # the equilibrium: to rounding in dispatch mode, to the power flow's tolerance in droop mode
    assert np.max(np.abs(model.rhs(x0))) < 1e-8 * scale, "the equilibrium is not a fixed point"
    rng = np.random.default_rng(7)
    x = x0 + 1e-3 * np.maximum(np.abs(x0), 1.0) * rng.standard_normal(m)
    f_np = model.rhs(x)
    for sym in (ca.SX, ca.MX):
        xs, p, ode = model.casadi_rhs(sym)
        f_ca = np.array(ca.Function("f", [xs, p], [ode])(x, model.param_vector())).ravel()
        np.testing.assert_allclose(f_ca, f_np, rtol=0, atol=1e-12 * np.max(np.abs(f_np)))
    jac = central_jacobian(model.rhs, x0, 1e-4 * np.maximum(np.abs(x0), 1.0))
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-6 * np.max(np.abs(a)))
    assert level.structure.remainder < 1e-12
    v = level.structural_vector()
    assert np.max(np.abs(a @ v)) < 1e-9 * np.max(np.abs(a)) * np.max(np.abs(x0))
