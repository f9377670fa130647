"""The ``inverter_dynamics`` level (the real inverter: inner loops, LC filter, virtual impedance).

The contract of every level (tests/contract/test_levels.py) run on configs whose inverters have
inner loops (the contract's own configs have none, where this level is the dynamic network),
the singular-perturbation limit (loops made fast → the ideal-source dynamic level), the
no-loops identity, mode labels and the config rules of the new tables.
"""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest
from conftest import CONFIGS
from contract import test_levels as contract
from netgen import random_network_doc, to_toml
from refmodel import central_jacobian

from droopdesign import names
from droopdesign.analysis.levels import level_analysis, model_modes
from droopdesign.config import load_config, parse_config
from droopdesign.errors import ConfigError
from droopdesign.model import system_from_config
from droopdesign.model.components.inverter import inner_loops
from droopdesign.model.inverter_level import build_inverter_model
from droopdesign.model.levels import build_level

LEVEL = names.INVERTER_DYNAMICS
#: Pogaku et al. (2007) Table I filter and the DG3–4 loop gains of the GridKit example.
FILTER = {"lf_h": 1.35e-3, "rlf_ohm": 0.1, "cf_f": 50e-6}
CONTROL = {"kpv": 0.05, "kiv": 390.0, "kpc": 10.5, "kic": 16e3, "feedforward": 0.75}


def with_loops(doc: dict, coupling: bool = True, **control: float) -> dict:
    """`doc` with Pogaku's filter and loops (and output inductor Lc, rLc) at every inverter."""
    doc = copy.deepcopy(doc)
    for inv in doc["inverters"]:
        inv["filter"] = dict(FILTER)
        inv["control"] = {**CONTROL, **control}
        if coupling and not inv.get("coupling_x_ohm"):
            inv["coupling_r_ohm"], inv["coupling_x_ohm"] = 0.03, 0.35e-3 * 2 * np.pi * 60
    return doc


def _doc(name: str) -> dict:
    return tomllib.loads((CONFIGS / f"{name}.toml").read_text())


def _random(seed: int) -> dict:
    doc = random_network_doc(np.random.default_rng(seed), "dispatch", n_inv=4)
    for bus in doc["buses"]:  # the dynamic levels model inductive loads only
        if "load" in bus:
            bus["load"]["q_var"] = abs(bus["load"]["q_var"])
    return with_loops(contract._no_shunt_at_inverters(doc))


def _loops_at_first(doc: dict) -> dict:
    """Inner loops at the first inverter only: the others stay ideal sources."""
    doc = with_loops(doc)
    for inv in doc["inverters"][1:]:
        inv.pop("filter"), inv.pop("control")
    return doc


def _droop_virtual(doc: dict) -> dict:
    doc = with_loops(doc, rv_ohm=0.2, lv_h=1e-3)
    doc["operating_point"] = {"mode": "droop"}
    return doc


DOCS = {
    "case1+loops": with_loops(_doc("paper_case1"), coupling=False),
    "case2+loops+Lc": with_loops(_doc("paper_case2")),
    "case1_coupling+loops": with_loops(_doc("paper_case1_coupling")),
    "case1+loops+Zv,droop": _droop_virtual(_doc("paper_case1")),
    "random4+loops": _random(11),
    "random4b+loops": _random(5),
    "case1_coupling, loops at DG1 only": _loops_at_first(_doc("paper_case1_coupling")),
}


@pytest.fixture(scope="module", params=list(DOCS), ids=str)
def built(request):
    config = contract._config(DOCS[request.param], LEVEL)
    system = system_from_config(config)
    return LEVEL, request.param, config, system, build_level(LEVEL, config, system)


# the contract of every level, on these configs (`built` above replaces the contract's)
test_a_is_the_jacobian_of_the_levels_own_rhs = contract.test_a_is_the_jacobian_of_the_levels_own_rhs
test_structural_zero_is_found = contract.test_structural_zero_is_found


def test_renaming_buses_changes_nothing(built):
    level, doc_name, _, _, model = built
    other_cfg = contract._config(contract._renamed(DOCS[doc_name]), level)
    other = build_level(level, other_cfg, system_from_config(other_cfg))
    lam, lam_o = contract.match(
        np.linalg.eigvals(model.state_matrix()), np.linalg.eigvals(other.state_matrix())
    )
    np.testing.assert_allclose(lam, lam_o, rtol=0, atol=1e-9 * np.max(np.abs(lam)))


def test_batched_equals_single(built):
    level, doc_name, config, system, model = built
    if system.mode != "dispatch":  # the level's batch needs dispatch mode (LevelInfo)
        with pytest.raises(ConfigError, match="dispatch mode"):
            contract.test_batched_equals_single(built)
        return
    contract.test_batched_equals_single(built)


def test_the_level_has_the_inner_states_and_loops_at_their_reference(built):
    """8 states per inverter with loops; there v_o = e − Zv·i_o (the loops settled on the
    reference); an ideal source's network voltage is e itself."""
    _, _, config, _, model = built
    n, k = len(config.inverters), np.asarray(inner_loops(config).index)
    r = k.size
    assert r >= 1 and len(model.x0) == 3 * n + model.n_network + 8 * r
    x0 = np.asarray(model.x0)
    inner = x0[3 * n + model.n_network :].reshape(r, 8)
    e = x0[1 : 3 * n : 3] + 1j * x0[2 : 3 * n : 3]
    src = e.copy()
    src[k] = inner[:, 6] + 1j * inner[:, 7]
    net = x0[3 * n : 3 * n + model.n_network]
    i_o = model.linear.h @ np.concatenate([src, net[0::2] + 1j * net[1::2]])
    ctl = [config.inverters[int(j)].control for j in k]
    zv = np.array([c.rv_ohm + 1j * config.system.omega_rad_s * c.lv_h for c in ctl])
    np.testing.assert_allclose(src[k], e[k] - zv * i_o[k], rtol=1e-9)


def test_a_is_the_jacobian_with_loops_away_from_the_equilibrium_frequency():
    """droop mode (ω* ≠ ωn) with a virtual impedance: the decoupling terms use ωn, the filter
    ω*; A holds against a finite-difference Jacobian with a second, smaller step."""
    config = contract._config(DOCS["case1+loops+Zv,droop"], LEVEL)
    model = build_level(LEVEL, config, system_from_config(config))
    assert abs(model.omega - config.system.omega_rad_s) > 1e-3
    x0 = np.asarray(model.x0)
    jac = central_jacobian(model.rhs, x0, 1e-5 * np.maximum(np.abs(x0), 1.0))
    a = model.state_matrix()
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-6 * np.max(np.abs(a)))


def test_without_inner_loops_the_level_is_the_dynamic_network():
    for doc in (_doc("paper_case1"), _doc("paper_case1_coupling")):
        config = contract._config(doc, LEVEL)
        system = system_from_config(config)
        a = build_level(LEVEL, config, system).state_matrix()
        b = build_level(names.DYNAMIC_NETWORK, config, system).state_matrix()
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.max(np.abs(b)))


def test_fast_inner_loops_converge_to_the_ideal_source_dynamic_level():
    """Singular perturbation: Lf, Cf, rLf × ε and Kiv, Kic ÷ ε; the droop and voltage modes of
    this level tend to the dynamic_network level's at rate O(ε)."""
    config = contract._config(DOCS["case1+loops"], LEVEL)
    system = system_from_config(config)
    ideal = model_modes(build_level(names.DYNAMIC_NETWORK, config, system))
    keep = np.isin(ideal.labels, ("droop", "voltage")) & ~np.asarray(ideal.structural)
    ref = np.asarray(ideal.eigenvalues)[keep]
    assert ref.size == 8

    def error(eps: float) -> float:
        model = build_inverter_model(config, system, loops=inner_loops(config).scaled(eps))
        lam = np.linalg.eigvals(model.state_matrix())
        return max(np.min(np.abs(lam - r)) / abs(r) for r in ref)

    e1, e2, e3 = error(1.0), error(0.1), error(0.01)
    assert e1 > 0.05  # the real inverter is far from the ideal source here
    assert e3 < 2e-3 and e3 < 0.15 * e2 < 0.15 * e1


def _limit_errors(config, epsilons):
    """Largest relative distance of the ideal-source dynamic_network level's droop and voltage
    modes from this level's eigenvalues with the loops made 1/ε times faster, per ε."""
    system = system_from_config(config)
    ideal = model_modes(build_level(names.DYNAMIC_NETWORK, config, system))
    keep = np.isin(ideal.labels, ("droop", "voltage")) & ~np.asarray(ideal.structural)
    ref = np.asarray(ideal.eigenvalues)[keep]
    out = []
    for eps in epsilons:
        model = build_inverter_model(config, system, loops=inner_loops(config).scaled(eps))
        lam = np.linalg.eigvals(model.state_matrix())
        out.append(max(np.min(np.abs(lam - r)) / abs(r) for r in ref))
    return np.array(out)


@pytest.mark.parametrize(
    "name", ["pogaku_microgrid", "case2+loops+Lc", "case1_coupling+loops"], ids=str
)
def test_fast_loops_behind_an_output_inductor_converge_to_the_dynamic_level_at_rate_eps(name):
    """The singular-perturbation limit *with* an output inductor Lc (the coupling impedance
    after the LC filter; Lc is a network branch and is not scaled). With φ' = φ/ε, γ' = γ/ε the
    scaled loops are ε·dz/dt = g(x, z) (z: the loop and filter states, x: the droop and network
    states), and the fast system is the ε = 1 loops themselves (Hurwitz), so the slow
    eigenvalues are those of the reduced system plus O(ε) (Tikhonov; Kokotović, Khalil &
    O'Reilly 1986, ch. 2). The reduced system holds v_o on the reference e (no virtual
    impedance): an ideal source at the capacitor with Lc a branch to the PCC, measured at the
    capacitor, which is the dynamic_network level where both measure at the same point
    (`droopdesign.network.coupling`). So error/ε tends to a constant: between ε = 1e-2 and
    1e-3 it may change by the O(ε) relative correction (≤ 10 %, a loose bound for the 1e-2
    step); a limit off the dynamic level by δ would instead give error/ε growing 10×."""
    if name == "pogaku_microgrid":
        config = load_config(CONFIGS / "pogaku_microgrid.toml")
    else:
        config = contract._config(DOCS[name], LEVEL)
    assert all(inv.has_coupling and inv.has_inner_loops for inv in config.inverters)
    e2, e3 = _limit_errors(config, (1e-2, 1e-3))
    assert abs(e3 / 1e-3 - e2 / 1e-2) <= 0.1 * (e2 / 1e-2)
    assert e3 < 5e-3  # the bar: within 0.5 % of the limit


def test_the_pogaku_droop_mode_is_the_limit_of_the_inverter_level():
    """On configs/pogaku_microgrid.toml the least-damped droop mode of the dynamic_network level
    is the ε → 0 limit of the inverter level's (Richardson extrapolation of ε = 1e-3, 1e-4 at
    the O(ε) rate, its error O(ε²) ≈ 1e-7 of the mode): the capacitor-point reduction,
    −9.857 ± 49.975j (it was −9.621 ± 50.144j while the ideal-source levels measured at the
    PCC behind Lc)."""
    config = load_config(CONFIGS / "pogaku_microgrid.toml")
    system = system_from_config(config)
    modes = model_modes(build_level(names.DYNAMIC_NETWORK, config, system))
    keep = np.isin(modes.labels, ("droop", "voltage")) & ~np.asarray(modes.structural)
    lam = np.asarray(modes.eigenvalues)[keep]
    top = lam[np.argmax(np.where(lam.imag > 0, lam.real, -np.inf))]

    def nearest(eps: float) -> complex:
        model = build_inverter_model(config, system, loops=inner_loops(config).scaled(eps))
        mu = np.linalg.eigvals(model.state_matrix())
        return complex(mu[np.argmin(np.abs(mu - top))])

    a, b = nearest(1e-3), nearest(1e-4)
    limit = (b * 1e-3 - a * 1e-4) / (1e-3 - 1e-4)
    assert abs(top - limit) < 1e-5 * abs(top)
    # the capacitor-point reduction, quoted to 3 decimals (±5e-4 in each part)
    assert abs(top.real + 9.857) <= 5e-4 and abs(top.imag - 49.975) <= 5e-4


def test_mode_labels_tell_the_inverter_s_modes_apart():
    config = contract._config(DOCS["case2+loops+Lc"], LEVEL)
    an = level_analysis(config, system_from_config(config), LEVEL)
    labels = set(an.modes.labels)
    assert {"droop", "voltage", "inner_loop", "filter", "network"} <= labels
    lam = np.asarray(an.modes.eigenvalues)
    # the filter modes sit near the LC resonance 1/sqrt(Lf·Cf) (shifted by ±ω*)
    fil = lam[np.asarray(an.modes.labels) == "filter"]
    w_lc = 1 / np.sqrt(FILTER["lf_h"] * FILTER["cf_f"])
    assert np.max(np.abs(fil.imag)) > 0.5 * w_lc


@pytest.mark.parametrize(
    ("edit", "key", "rule"),
    [
        (lambda inv: inv.pop("control"), "inverters[0].filter", "needs [inverters[0].control]"),
        (lambda inv: inv.pop("filter"), "inverters[0].control", "needs [inverters[0].filter]"),
        (lambda inv: inv["filter"].update(lf_h=0.0), "inverters[0].filter.lf_h", "> 0"),
        (lambda inv: inv["control"].update(kiv=-1.0), "inverters[0].control.kiv", "> 0"),
        (lambda inv: inv["control"].update(rv_ohm=-1.0), "inverters[0].control.rv_ohm", "≥ 0"),
        (lambda inv: inv["control"].update(kpvv=1.0), "inverters[0].control.kpvv", "did you"),
    ],
)
def test_bad_inverter_tables_are_refused_naming_the_key(edit, key, rule):
    doc = with_loops(_doc("paper_case1"))
    edit(doc["inverters"][0])
    with pytest.raises(ConfigError) as err:
        parse_config(to_toml(doc), "bad.toml")
    assert err.value.key == key and rule in err.value.rule


def test_droop_table_gives_every_inverter_without_its_own_tables_the_defaults():
    doc = with_loops(_doc("paper_case1"))
    own = doc["inverters"][0]
    own["control"] = {**CONTROL, "kpv": 0.2}
    for inv in doc["inverters"][1:]:
        inv.pop("filter"), inv.pop("control")
    doc["droop"]["filter"], doc["droop"]["control"] = dict(FILTER), dict(CONTROL)
    cfg = parse_config(to_toml(doc), "defaults")
    assert cfg.inverters[0].control.kpv == 0.2
    assert all(inv.control.kpv == CONTROL["kpv"] for inv in cfg.inverters[1:])
    assert all(inv.filter.cf_f == FILTER["cf_f"] for inv in cfg.inverters)
    doc["droop"].pop("control")
    with pytest.raises(ConfigError) as err:
        parse_config(to_toml(doc), "defaults")
    assert err.value.key == "droop.filter" and "needs [droop.control]" in err.value.rule
