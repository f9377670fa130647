"""Design at the ``dynamic_network_epll`` level: two methods agree on the optimum, the claimed
margin is the margin of a fresh E-PLL model at the designed gains, the design beats the paper's
(unstable on that level), the E-PLL states are measurement states the objective does not count,
the analytic gradients hold on the level, the run re-checks every level, and the combinations
the level does not support are configuration errors naming the key."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from refmodel import match

from droopdesign.analysis import modal_analysis
from droopdesign.config.loader import parse_config
from droopdesign.design.base import get_method
from droopdesign.design.problem import design_problem
from droopdesign.design.scipy_method import ScipyMethod
from droopdesign.errors import ConfigError
from droopdesign.model import system_from_config
from droopdesign.model.dynamic_epll import MEASUREMENT_PREFIX, build_epll_model, epll_spec
from droopdesign.pipeline.design import run_design, validation_scenarios

ROOT = Path(__file__).resolve().parents[1]
CASE1 = (ROOT / "configs" / "paper_case1.toml").read_text().split("[design]")[0]
#: The design of configs/paper_case1.toml (the paper's slopes fixed, wf per inverter in the
#: E-PLL's band) at the E-PLL level, one IPOPT start (the config's gains).
DESIGN = (
    'fidelity = "dynamic_network_epll"\nobjective = "max_damping"\nkp = 0.0005\nkv = 0.0005\n'
    'wf = [20.0, 300.0]\nper_inverter = ["wf"]\nstarts = 1\n'
)
MIN_SHARE = 0.1  # the [design] default count_min_share


def _config(design: str = DESIGN, base: str = CASE1):
    return parse_config(base + "[design]\n" + design, "case1+epll-design")


def _fresh_modes(config, kp, kv, wf):
    """Modes of a freshly built E-PLL model at the given gains (not the problem's affine A)."""
    cfg = config.with_gains(kp, kv, wf)
    system = system_from_config(cfg)
    em = build_epll_model(cfg, system, node_capacitance_f=cfg.model.node_capacitance_f)
    a = em.state_matrix()
    modes = modal_analysis(
        a,
        em.op.e,
        system.network.inverter_names,
        structural=em.structural_vector(),
        extra_states=em.state_names[3 * system.n :],
    )
    return em, a, modes


def _counted_margin(lam: np.ndarray, counted: np.ndarray) -> tuple[float, float]:
    """(min ζ, −max Re λ) over the counted eigenvalues, from their definitions."""
    sel = lam[counted]
    return float(np.min(-sel.real / np.abs(sel))), float(-np.max(sel.real))


@pytest.fixture(scope="module")
def designed():
    """The design run (IPOPT, validated) and a scipy DE solve of the same problem."""
    config = _config()
    run = run_design(config)
    # a small DE population (5·d) run long enough to converge: the same optimum, cheaply
    de = ScipyMethod(popsize=5).solve(design_problem(_config(DESIGN + "trials = 60\n")))
    return config, run, de


@pytest.mark.slow
def test_two_methods_agree_on_the_epll_optimum(designed):
    config, run, de = designed
    problem = run.problem
    assert problem.m == 75 and problem.level == "dynamic_network_epll"
    z_ip, z_de = np.asarray(run.result.z), np.asarray(de.z)
    zeta_ip, zeta_de = -run.result.loss, -de.loss
    assert zeta_ip == pytest.approx(zeta_de, abs=1e-4)
    wf_ip = problem.variables.values(z_ip)
    wf_de = problem.variables.values(z_de)
    np.testing.assert_allclose(wf_de, wf_ip, rtol=1e-2)
    # the optimum trades the three corners: DG1 at the band's floor, DG2 at its ceiling
    assert wf_ip[0] == pytest.approx(20.0, rel=1e-6) and wf_ip[1] == pytest.approx(300.0, rel=1e-6)
    assert 20.0 < wf_ip[2] < 300.0


def test_claimed_margin_is_the_margin_of_a_fresh_epll_model(designed):
    config, run, _ = designed
    kp, kv, wf = run.gains
    em, a, modes = _fresh_modes(config, kp, kv, wf)
    lam = np.asarray(modes.eigenvalues)
    counted = modes.selected(min_share=MIN_SHARE)
    zeta, decay = _counted_margin(np.asarray(modes.eigenvalues), counted)
    claim = -run.result.loss
    assert zeta == pytest.approx(claim, abs=1e-7)
    assert run.evaluation.min_damping[0] == pytest.approx(zeta, abs=1e-9)
    assert run.evaluation.decay_rate[0] == pytest.approx(decay, rel=1e-7)
    # the problem counts the same modes as the fresh modal analysis
    ev = run.problem.evaluate(run.result.z)
    lam_p = np.asarray(ev.eigenvalues)[0]
    cnt_p = np.asarray(ev.counted)[0]
    assert cnt_p.sum() == counted.sum()
    g, w = match(lam_p[cnt_p], np.asarray(modes.eigenvalues)[counted])
    np.testing.assert_allclose(g, w, atol=1e-7 * np.max(np.abs(lam)))


def test_epll_design_beats_the_papers_gains_which_are_unstable_there(designed):
    config, run, _ = designed
    g = system_from_config(config).gains
    _, a0, paper = _fresh_modes(config, g.kp, g.kv, g.wf)
    lam0 = np.linalg.eigvals(a0)
    structural = np.abs(lam0) < 1e-6 * np.max(np.abs(lam0))
    assert structural.sum() == 1
    paper_decay = -np.max(lam0[~structural].real)
    assert paper_decay == pytest.approx(-8.15, abs=0.05)  # the paper's design grows at +8.15 1/s
    _, a1, after = _fresh_modes(config, *run.gains)
    lam1 = np.linalg.eigvals(a1)
    after_decay = -np.max(lam1[np.abs(lam1) > 1e-6 * np.max(np.abs(lam1))].real)
    assert after_decay > 15.0  # stable over every mode, the measurement modes included
    z0, _ = paper.margins(min_share=MIN_SHARE)
    z1, _ = after.margins(min_share=MIN_SHARE)
    assert z0 < 0 < z1


def test_epll_states_are_measurement_states_the_objective_does_not_count(designed):
    config, run, _ = designed
    _, _, modes = _fresh_modes(config, *run.gains)
    names = modes.participation_states
    part = np.asarray(modes.participation)
    is_epll = np.array([s.startswith(MEASUREMENT_PREFIX) for s in names])
    assert is_epll.sum() == 54  # 6 E-PLL states × 3 inverters × (1 mean + 2 ripple terms)
    assert all(s.startswith(MEASUREMENT_PREFIX) for s in run.problem.state_names[21:])
    grp = np.asarray(modes.group_participation)
    # the measurement group is exactly the E-PLL states' participation, droop+voltage the
    # first 3n states (the problem's droop_states)
    from droopdesign.analysis.modes import MODE_GROUPS

    np.testing.assert_allclose(grp[:, MODE_GROUPS.index("measurement")], part[is_epll].sum(axis=0))
    droop = np.asarray(run.problem.droop_states)
    assert droop.sum() == 9 and droop[:9].all()
    dv = grp[:, MODE_GROUPS.index("droop")] + grp[:, MODE_GROUPS.index("voltage")]
    np.testing.assert_allclose(dv, part[droop].sum(axis=0))
    labels = np.array(modes.labels)
    counted = modes.selected(min_share=MIN_SHARE)
    # modes carried by the E-PLLs alone are reported, not counted
    pure = (labels == "measurement") & (dv < MIN_SHARE)
    assert pure.sum() >= 30 and not counted[pure].any()
    assert np.all(dv[counted] >= MIN_SHARE)


def test_eigen_gradients_match_finite_differences_on_the_epll_level(designed):
    _, run, _ = designed
    problem = run.problem
    z = np.array([0.3, 0.6, 0.45])
    lam, counted, dlam, _, _ = problem.eigen_gradients(z)
    h = 1e-6
    for j in range(problem.d):
        step = np.zeros(problem.d)
        step[j] = h
        lp = np.asarray(problem.evaluate(z + step).eigenvalues)[0]
        lm = np.asarray(problem.evaluate(z - step).eigenvalues)[0]
        for k in np.flatnonzero(counted):
            ip, im = np.argmin(np.abs(lp - lam[k])), np.argmin(np.abs(lm - lam[k]))
            fd = (lp[ip] - lm[im]) / (2 * h)
            assert abs(fd - dlam[k, j]) <= 1e-4 * max(abs(dlam[k, j]), 1.0), (j, lam[k])


def test_epll_design_run_rechecks_every_level_and_forces_the_epll_validation(designed):
    config, run, _ = designed
    spec = run.spec
    assert spec.validate == ("phasor", "emt_epll")
    assert all(c.passed for c in run.checks)
    assert not any("unstable" in r or "check failed" in r for r in run.reasons)
    # the validations: the phasor run of the E-PLL level and EMT with the E-PLLs, both judged
    # against the E-PLL level's A (74 non-structural eigenvalues), which the designed gains keep
    # stable where the paper's grow (docs/epll_model.md: +9.27 1/s in EMT)
    assert run.validation_labels == ("phasor", "emt_epll")
    phasor, emt_run = run.validations
    assert phasor.scenario.fidelity == "dynamic_network_epll"
    assert phasor.scenario.epll == emt_run.scenario.epll
    assert phasor.verdict.model_level == "dynamic_network_epll"
    assert phasor.verdict.passed, phasor.verdict.reasons
    for run_v in (phasor.verdict, emt_run.verdict):  # every strong pole left out is reported
        left_out = [
            m
            for m in run_v.identified_modes
            if m["strong"] and not m["order_consistent"] and m["im"] >= 0
        ]
        assert len(run_v.notes) == len(left_out)
    v = emt_run.verdict
    assert v.model_level == "dynamic_network_epll" and len(v.model_eigenvalues) == 74
    assert emt_run.scenario.measurement == "epll" and v.settled
    assert v.simulation_status == "ok"
    assert not any(m["well_excited"] and m["re"] > 0 for m in v.identified_modes)
    # every level recomputed at the designed gains; the claim is the E-PLL level's
    for an in (run.before, run.after):
        assert "dynamic_network" in an.levels and "dynamic_network_epll" in an.levels
    assert run.epll_after["min_damping_counted"] == pytest.approx(-run.result.loss, abs=1e-7)
    from droopdesign.report.design import design_dict, design_text

    rec = design_dict(run)
    assert set(rec["margins"]["after"]) == {
        "quasi_static",
        "dynamic_network",
        "dynamic_network_epll",
    }
    assert set(rec["margins"]["before"]) == set(rec["margins"]["after"])
    assert rec["margins"]["before"]["dynamic_network_epll"]["decay_rate_all_1_s"] < 0
    assert rec["required_validation"] == ["phasor", "emt_epll"]
    assert len(rec["eigenvalues"]) == 75
    assert {e["label"] for e in rec["eigenvalues"]} >= {"droop", "measurement"}
    assert "dynamic_network_epll min damping -0.0537 -> " in design_text(run)
    # the forced validation: EMT with the level's E-PLLs, run ≥ 1.5 s past the steps
    scen = dict(validation_scenarios(run.designed, spec))
    emt = scen["emt_epll"].simulation
    assert (emt.backend, emt.measurement) == ("emt", "epll")
    assert emt.epll == epll_spec(config) and emt.t_end_s >= 0.5 + 1.5
    ph = scen["phasor"].simulation
    assert (ph.fidelity, ph.epll, ph.t_end_s) == ("dynamic_network_epll", emt.epll, emt.t_end_s)
    # the record as design.json holds it (write_design's figures are covered by test_design)
    from droopdesign.report.files import dumps

    written = json.loads(dumps(rec))
    assert written["validation"]["emt_epll"]["model_level"] == "dynamic_network_epll"
    assert written["validation"]["emt_epll"]["measurement"] == "epll"


def test_emt_epll_is_added_to_an_epll_design_and_uses_the_model_epll():
    cfg = _config(DESIGN + 'validate = ["emt"]\n')
    assert cfg.design.validate == ("phasor", "emt", "emt_epll")
    # [model] epll (the level's E-PLLs) wins over [simulation] epll in the validation run
    base = CASE1.replace(
        "[operating_point]",
        '[model]\nfidelity = "dynamic_network_epll"\n'
        "epll = { a0_v = 392.0, k1 = 300.0, xi = 0.9, wn_rad_s = 250.0 }\n\n[operating_point]",
    )
    cfg = _config(DESIGN, base)
    assert cfg.design.fidelity == "dynamic_network_epll"
    scen = dict(validation_scenarios(cfg, cfg.design))
    assert scen["emt_epll"].simulation.epll == cfg.model.epll != cfg.simulation.epll


@pytest.mark.parametrize(
    ("extra", "key"),
    [
        ('method = "lmi"\n', "design.method"),
        ("[design.robust]\nload_pct = 10.0\n", "design.robust"),
    ],
)
def test_epll_design_combinations_not_available_name_the_key(extra, key):
    with pytest.raises(ConfigError) as exc:
        _config(DESIGN + extra)
    assert exc.value.key == key and "dynamic_network_epll" in exc.value.rule


def test_epll_design_needs_dispatch_mode():
    base = CASE1.replace('mode = "dispatch"', 'mode = "droop"')
    with pytest.raises(ConfigError) as exc:
        design_problem(_config(DESIGN, base))
    assert exc.value.key == "operating_point.mode"


def test_shared_wf_epll_design_reaches_the_grid_optimum():
    # one shared wf: IPOPT's optimum is at least the best of a dense grid of the same problem
    problem = design_problem(_config(DESIGN.replace('per_inverter = ["wf"]\n', "")))
    assert problem.d == 1
    one = get_method("ipopt", "max_damping").solve(problem)
    g = np.linspace(0.0, 1.0, 81)
    loss = np.asarray(problem.evaluate(g[:, None]).loss)
    # (the best shared corner is the band's floor, which an interior-point method approaches
    # to ~1e-7 in z)
    assert one.loss <= loss.min() + 1e-7
    assert np.argmin(loss) == 0 and one.z[0] < 1e-4
