"""The grid-following unit (`droopdesign.model.components.outer.grid_following`): its PLL
against the hand formula, its phasor run against EMT, the refusals of a network it cannot
form, and the import's mapping of pandapower's sgens onto it.

(Its A against the central-difference Jacobian of the composed right-hand side, at both
network treatments: `tests/contract/test_compositions.py`.)"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from clirun import run_cli
from conftest import CONFIGS
from netgen import to_toml

from droopdesign import names
from droopdesign.config import parse_config
from droopdesign.errors import ConfigError
from droopdesign.model import system_from_config
from droopdesign.model.levels import build_level

GFL = "paper_case1_grid_following"


def _doc(stem: str = GFL) -> dict:
    return tomllib.loads((CONFIGS / f"{stem}.toml").read_text())


def _parse(doc: dict, name: str = "gfl"):
    return parse_config(to_toml(doc), name)


def _pll_roots(kp: float, ki: float, wl: float, v: float) -> np.ndarray:
    """The SRF-PLL with its voltage low-pass on a stiff grid of |v| (V), linearized by hand:
    δθ' = kp·δv_fq + δξ, δξ' = ki·δv_fq, δv_fq' = ω_lp·(−|v|·δθ − δv_fq), so
    s³ + ω_lp·s² + ω_lp·kp·|v|·s + ω_lp·ki·|v| = 0 (→ s² + kp·|v|·s + ki·|v| as ω_lp → ∞)."""
    return np.roots([1.0, wl, wl * kp * v, wl * ki * v])


def _two_bus(p_w: float = 0.0, q_var: float = 0.0) -> dict:
    """DG1 (droop, at bus 1 with its load: a dispatch it meets exactly at 480 V) and DG3
    grid-following at the unloaded bus 3, dispatched at (p_w, q_var)."""
    doc = _doc()
    doc["buses"] = [
        {"name": "1", "load": {"p_w": 1.0e4, "q_var": 5.0e3, "v_v": 480.0}},
        {"name": "3"},
    ]
    doc["lines"] = [{"from": "1", "to": "3", "r_ohm": 0.25, "x_ohm": 1.0}]
    dg1, dg3 = doc["inverters"][0], doc["inverters"][2]
    dg1.update(p_w=1.0e4, q_var=5.0e3, coupling_r_ohm=0.0, coupling_x_ohm=0.0)
    dg3.update(p_w=p_w, q_var=q_var)
    doc["inverters"] = [dg1, dg3]
    doc.pop("simulation")
    return doc


def test_the_pll_modes_are_the_hand_formulas_roots():
    """With P0 = Q0 = 0 the unit injects nothing on the algebraic network (a settled current
    loop): its PCC is the grid former's voltage whatever its PLL does, so A's PLL modes are
    exactly the stiff-grid roots at the equilibrium's |v_m| (A block-triangular)."""
    cfg = _parse(_two_bus())
    level = build_level(names.QUASI_STATIC, cfg, system_from_config(cfg))
    model = level.model
    assert np.max(np.abs(model.op.residual_p_w)) < 1e-6  # the dispatch is met exactly
    g = cfg.inverters[1].outer
    v = float(np.abs(model.eq.vm[1]))
    want = _pll_roots(g.kp_pll, g.ki_pll, g.wlp_rad_s, v)
    lam = np.linalg.eigvals(level.state_matrix())
    for r in want:
        k = int(np.argmin(np.abs(lam - r)))
        assert abs(lam[k] - r) < 1e-9 * abs(r), (r, lam[k])
    # dispatched at 5 kW the unit's current couples its PLL to the network: a change the
    # check can see (the roots above are not what any unit's A gives)
    doc = _two_bus(p_w=5.0e3)
    doc["operating_point"]["max_residual_rel"] = 1.0  # the fit's powers are the set-points
    cfg = _parse(doc)
    lam = np.linalg.eigvals(
        build_level(names.QUASI_STATIC, cfg, system_from_config(cfg)).state_matrix()
    )
    assert max(np.min(np.abs(lam - r)) / abs(r) for r in want) > 1e-4


def test_phasor_and_emt_agree_through_set_point_steps():
    """The dynamic-network phasor model and the EMT circuit of case I with DG3 grid-following
    (+10 % P at DG2 and at DG3): the dynamic network's phasors are EMT's balanced circuit
    exactly, and the unit's equations are the same function on EMT's Park dq parts, so the
    runs differ only by the two integrators' errors (rtol 1e-8 each)."""
    from droopdesign.simulate import emt, phasor

    cfg = parse_config((CONFIGS / f"{GFL}.toml").read_text(), GFL)
    system = system_from_config(cfg)
    op = build_level(names.DYNAMIC_NETWORK, cfg, system).op
    sc = cfg.simulation
    ph = phasor.PhasorSimulator().run(cfg, system, op, sc)
    em = emt.EmtSimulator().run(cfg, system, op, sc)
    assert ph.status == em.status == "ok"
    np.testing.assert_array_equal(ph.t_s, em.t_s)
    for key in ("DG3.p_w", "DG3.q_var", "DG1.p_w", "DG2.q_var", "DG3.f_hz", "DG3.v_ll_v"):
        a, b = ph.outputs[key], em.outputs[key]
        assert np.ptp(a) > 0
        # EMT integrates the ω* carrier: a relative error rtol per step accumulates to about
        # rtol·ω*·t of phase over the run, times the signal's size (a tenfold margin); the
        # phasor run's own error is rtol of the signal. Measured: ≤ 3.3e-5 of the excursion.
        bound = 10 * sc.rtol * op.omega_rad_s * sc.t_end_s * np.max(np.abs(a))
        assert np.max(np.abs(a - b)) < min(bound, 1e-3 * np.ptp(a)), key


def test_an_island_without_a_grid_former_is_refused(tmp_path):
    doc = _doc()
    gfl = doc["inverters"][2]["grid_following"]
    for inv in doc["inverters"]:
        inv["grid_following"] = dict(gfl)
    with pytest.raises(ConfigError, match="no grid-forming inverter: 'DG1', 'DG2', 'DG3'"):
        _parse(doc)
    path = tmp_path / "all_gfl.toml"
    path.write_text(to_toml(doc))
    out = run_cli("analyze", str(path), "--out", str(tmp_path / "out"))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "inverters" in lines[0] and "form no grid" in lines[0]
    assert "Traceback" not in out.stderr


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"coupling_x_ohm": 0.0, "coupling_r_ohm": 0.0}, "needs coupling_x_ohm > 0"),
        ({"grid_following": {"kp_pll": 0.3, "ki_pll": 30.0, "wlp_rad_s": 1e3, "kic": 1.0}}, "kpc"),
        ({"grid_following": {"kp_pll": 0.3, "ki_pll": 30.0, "wlp_rad_s": 1e3, "kpc": 1.0,
                             "kic": 1.0, "kpll": 1.0}}, "kpll"),
    ],
)  # fmt: skip
def test_a_bad_grid_following_entry_is_refused(change, match):
    doc = _doc()
    doc["inverters"][2].update(change)
    with pytest.raises(ConfigError, match=match):
        _parse(doc)


def test_droop_mode_with_a_grid_following_unit_is_refused():
    doc = _doc()
    doc["operating_point"]["mode"] = "droop"
    with pytest.raises(ConfigError, match="forms no grid: operating_point.mode = 'droop'"):
        _parse(doc)


def _pandapower_net():
    """A real pandapower net: a slack gen at bus 0, an sgen (PV) and a load at bus 1, a
    storage unit at bus 2, 0.4 kV cables."""
    pp = pytest.importorskip("pandapower")
    net = pp.create_empty_network(f_hz=50.0)
    b = [pp.create_bus(net, vn_kv=0.4, name=f"b{k}") for k in range(3)]
    for x, y in ((0, 1), (1, 2)):
        pp.create_line_from_parameters(
            net, b[x], b[y], length_km=0.2, r_ohm_per_km=0.2, x_ohm_per_km=0.08,
            c_nf_per_km=0.0, max_i_ka=0.4,
        )  # fmt: skip
    pp.create_gen(net, b[0], p_mw=0.05, vm_pu=1.0, sn_mva=0.1, slack=True, name="G")
    pp.create_sgen(net, b[1], p_mw=0.03, q_mvar=0.0, sn_mva=0.04, name="PV")
    pp.create_storage(net, b[2], p_mw=-0.02, max_e_mwh=0.1, sn_mva=0.05, name="BAT")
    pp.create_load(net, b[1], p_mw=0.09, q_mvar=0.02)
    pp.create_load(net, b[2], p_mw=0.01, q_mvar=0.005)
    return net


def test_import_maps_sgens_to_grid_following_units_by_default():
    from droopdesign.io.netimport import ImportOptions
    from droopdesign.io.pandapower_net import net_to_document

    net = _pandapower_net()
    doc = net_to_document(net, ImportOptions(), "t").document
    by = {i["name"]: i for i in doc["inverters"]}
    assert "grid_following" in by["PV"] and by["PV"]["coupling_x_ohm"] > 0
    assert "grid_following" not in by["G"] and "grid_following" not in by["BAT"]
    gfl = by["PV"]["grid_following"]
    wn = 2 * np.pi * 20.0
    assert gfl["ki_pll"] == pytest.approx(wn**2 / 400.0)  # ωn² / V at the 400 V level
    cfg = _parse(doc, "imported")
    assert [i.forms_grid for i in cfg.inverters] == [True, False, True]
    # the imported dispatch is pandapower's power flow, the unit held at its sgen's P there
    level = build_level(names.DYNAMIC_NETWORK, cfg, system_from_config(cfg))
    k = [i.name for i in cfg.inverters].index("PV")
    assert level.model.op.p_w[k] == pytest.approx(0.03e6, rel=1e-6)
    assert np.max(np.abs(level.model.rhs(np.asarray(level.model.x0)))) < 1e-6

    kept = net_to_document(net, ImportOptions(sgen_as="grid_forming"), "t").document
    assert all("grid_following" not in i for i in kept["inverters"])


def test_import_refuses_a_net_of_sgens_only():
    from droopdesign.io.netimport import ImportOptions
    from droopdesign.io.pandapower_net import net_to_document

    net = _pandapower_net()
    net.gen.drop(net.gen.index, inplace=True)
    net.storage.drop(net.storage.index, inplace=True)
    with pytest.raises(ConfigError, match="--sgen-as grid_forming"):
        net_to_document(net, ImportOptions(), "t")
