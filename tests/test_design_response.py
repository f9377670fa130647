"""Designs judged by their response: before/after, performance limits, the time-domain objective.

References: the verdict's own settling time and overshoot (a second implementation, in
`validate.verdict._responses`) for the metrics of real runs; the paper's gains' run of the same
scenario for the before/after claims; the analytic minimum of a quadratic for the search.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from droopdesign.config import load_config, parse_config
from droopdesign.errors import ConfigError
from droopdesign.pipeline.design import run_design
from droopdesign.pipeline.response import response_loss, response_search

ROOT = Path(__file__).resolve().parents[1]
MAIN = ROOT / "configs" / "paper_case1.toml"
CASE1 = MAIN.read_text().split("[design]")[0]
FAST = (
    'objective = "max_damping"\nkp = 0.0005\nkv = 0.0005\nwf = [20.0, 300.0]\n'
    'per_inverter = ["wf"]\nstarts = 1\nvalidate = ["phasor"]\n'
)


@pytest.fixture(scope="module")
def main_job():
    return run_design(load_config(MAIN))


def test_main_job_beats_the_paper_gains_in_emt(main_job):
    """The README's main job: a validated design better than the paper's gains (the config's)
    on worst settling, summed ISE and largest overshoot in the EMT validation."""
    run = main_job
    assert run.passed, run.reasons
    emt = run.before_after["runs"]["emt"]
    assert emt["before_verdict"] == "pass" and emt["after_verdict"] == "pass"
    for key in ("worst_settling_time_s", "ise_sum_s", "max_overshoot_pct"):
        assert emt["after"][key] < emt["before"][key], key
        assert emt["trade"][key]["better"]
    # the before runs use the config's gains: wf = 75.4 rad/s everywhere
    for r in run.validations_before:
        assert [i.wf for i in r.config.inverters] == [75.4] * 3
    assert run.before_after["steady_state"]["q_sharing_error"]["before"] == pytest.approx(
        abs(run.sharing_before["q_sharing_error"])
    )


def test_metrics_agree_with_the_verdict_s_own_settling_and_overshoot(main_job):
    """Two implementations of the 2 % settling time and the overshoot on the same runs."""
    for r in (*main_job.validations, *main_job.validations_before):
        v = r.verdict
        dt = float(r.result.t_s[1] - r.result.t_s[0])
        for k, ts in v.settling_time_s.items():
            assert v.metrics.settling_time_s[k] == pytest.approx(ts, abs=1.01 * dt), k
            assert v.metrics.overshoot_pct[k] == pytest.approx(v.overshoot_pct[k], rel=1e-9)


def test_the_response_claim_is_rechecked(main_job):
    run = main_job
    check = next(c for c in run.checks if c.name.startswith("response loss"))
    assert check.passed
    rec = run.before_after["runs"][run.result.info["response_scenario"]]
    assert check.value == pytest.approx(response_loss(rec["after"], rec["before"]))
    # below 1 + 0.05: better than the config's gains on all three figures
    assert check.value < 1.05


def _fast(design: str = FAST):
    return parse_config(CASE1 + "[design]\n" + design, "case1-fast")


def test_a_broken_performance_limit_fails_validation_naming_metric_and_limit():
    cfg = _fast(FAST + "performance = { overshoot_pct = 10.0, settling_time_s = 10.0 }\n")
    run = run_design(cfg)
    assert run.status == "validation_failed"
    assert run.validations[0].verdict.passed  # agreement with A is a separate check
    ov = run.validations[0].verdict.metrics.summary()["max_overshoot_pct"]
    assert ov > 10.0
    (reason,) = run.reasons
    assert reason.startswith("phasor response: max_overshoot_pct = ")
    assert "breaks design.performance.overshoot_pct ≤ 10 %" in reason
    assert f"{ov:.6g} %" in reason


def test_limits_the_response_meets_pass():
    run = run_design(_fast(FAST + "performance = { f_nadir_hz = 59.0, f_zenith_hz = 61.0 }\n"))
    assert run.passed, run.reasons
    s = run.validations[0].verdict.metrics.summary()
    assert 59.0 < s["f_nadir_hz"] <= 60.0 <= s["f_zenith_hz"] < 61.0


@pytest.mark.parametrize(
    "extra, key, rule",
    [
        ("performance = { f_nadir_hz = 60.5, f_zenith_hz = 60.1 }", "f_zenith_hz", "> f_nadir"),
        ("performance = { overshoot = 5.0 }", "overshoot", "unknown key"),
        ("performance = { ise_s = 0.0 }", "ise_s", "> 0"),
        ('response_surrogate = "max_decay"', "response_surrogate", "only used with"),
    ],
)
def test_bad_response_keys_are_refused(extra, key, rule):
    with pytest.raises(ConfigError) as exc:
        _fast(FAST + extra + "\n")
    assert exc.value.key.endswith(key)
    assert rule in exc.value.rule


def test_response_search_finds_the_minimum_of_a_quadratic():
    """The search on an analytic loss: minimum at z* (inside the box), from the better start."""
    target = np.array([0.3, 0.7, 0.55])

    def loss(z):
        return float(np.sum((z - target) ** 2))

    starts = {"surrogate": np.array([0.9, 0.1, 0.5]), "config": np.array([0.4, 0.6, 0.5])}
    s = response_search(loss, starts, {}, 200)
    assert s.start == "config"
    assert s.evaluations <= 200
    np.testing.assert_allclose(s.z, target, atol=2e-3)
    assert s.loss == pytest.approx(loss(np.asarray(s.z)))
    assert np.all(np.diff(s.history[:, 1]) <= 0)  # the best so far never gets worse


def test_response_loss_is_below_one_only_when_better_on_all_three():
    ref = {"worst_settling_time_s": 0.1, "max_overshoot_pct": 80.0, "ise_sum_s": 0.2}
    better = {"worst_settling_time_s": 0.09, "max_overshoot_pct": 70.0, "ise_sum_s": 0.19}
    worse_one = {**better, "max_overshoot_pct": 81.0}
    assert response_loss(better, ref) < 1.0
    assert response_loss(worse_one, ref) > 1.0
    assert response_loss(ref, ref) == pytest.approx(1.05)
    assert response_loss(None, ref) >= 1e3


MAX_REGION = FAST.replace('"max_damping"', '"max_region"').replace("starts = 1", "starts = 2")


def test_max_region_slots_match_central_differences():
    """The smooth pieces of the D-region objective and their analytic Jacobian (eigenvalue
    sensitivities) against central differences of the same pieces."""
    from droopdesign.design.problem import design_problem

    problem = design_problem(_fast(MAX_REGION))
    z = np.array([0.45, 0.6, 0.35])
    vals, jac = problem.slots(z)
    h = 1e-6
    for j in range(problem.d):
        e = np.zeros(problem.d)
        e[j] = h
        num = (problem.slots(z + e)[0] - problem.slots(z - e)[0]) / (2 * h)
        np.testing.assert_allclose(jac[:, j], num, rtol=1e-4, atol=1e-6)
    # the slots are the decay rates over σ_ref and the damping ratios over ζ_ref
    assert vals.size == 12


def test_max_region_design_widens_decay_and_damping_together():
    """A max_region design recomputed from scratch: every counted mode has decay ≥ t·σ0 and
    ζ ≥ t·ζ0 with the claimed t > 1, σ0, ζ0 the paper's gains' margins (recomputed too)."""
    from droopdesign.pipeline.analyze import run_analysis

    cfg = _fast(MAX_REGION)
    run = run_design(cfg)
    assert run.passed, run.reasons
    zeta0, decay0 = run_analysis(cfg).level("dynamic_network").modes.margins(min_share=0.1)
    assert run.problem.sigma_ref == pytest.approx(decay0, rel=1e-6)
    assert run.problem.zeta_ref == pytest.approx(zeta0, rel=1e-6)
    fresh = run_analysis(run.designed).level("dynamic_network").modes
    zeta, decay = fresh.margins(min_share=0.1)
    claim = -run.result.loss
    assert claim > 1.15
    assert decay >= claim * decay0 - 1e-6 and zeta >= claim * zeta0 - 1e-6
    assert any(c.name.startswith("D-region scale") and c.passed for c in run.checks)


def test_max_region_takes_its_shape_from_sigma_and_zeta_min():
    from droopdesign.design.problem import design_problem

    p = design_problem(_fast(MAX_REGION + "sigma_min = 40.0\nzeta_min = 0.25\n"))
    assert (p.sigma_ref, p.zeta_ref) == (40.0, 0.25)


def test_summaries_and_report_show_the_response(main_job, tmp_path):
    """The `design` and `simulate` summaries, design.json, verdict.json and the report."""
    import json

    from clirun import run_cli

    from droopdesign.report.design import design_text, write_design
    from droopdesign.report.simulation import simulation_text

    emt = main_job.before_after["runs"]["emt"]["trade"]["worst_settling_time_s"]
    text = design_text(main_job)
    assert (
        f"response emt (before -> after): settling {emt['before'] * 1e3:.1f} -> "
        f"{emt['after'] * 1e3:.1f} ms" in text
    )
    s = main_job.validations[1].verdict.metrics.summary()
    assert f"response: worst settling {s['worst_settling_time_s'] * 1e3:.1f} ms" in (
        simulation_text(main_job.validations[1])
    )
    out = tmp_path / "design"
    paths = write_design(main_job, out)
    assert {p.name for p in paths} >= {"before_after_emt.png", "eigenvalues_before_after.png"}
    rec = json.loads((out / "design.json").read_text())
    assert rec["before_after"]["runs"]["emt"]["after"]["ise_sum_s"] == pytest.approx(s["ise_sum_s"])
    verdict = json.loads((out / "validate_emt" / "verdict.json").read_text())
    assert verdict["response_metrics"]["worst_settling_time_s"] == s["worst_settling_time_s"]
    r = run_cli("report", str(out), "--format", "md", "--out", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "### Before and after" in md and "### Response metrics" in md
    assert "could not be laid out" not in md


def test_response_design_validated_with_the_e_plls_keeps_to_designs_stable_with_them():
    """With ``emt_epll`` asked for, the search counts a design with a decay rate under
    ln 50 / 1.5 s on the E-PLL level as failed: the result, recomputed from scratch on that
    level, decays at least that fast (the paper's gains do not: −8.15 1/s)."""
    from droopdesign.analysis.levels import level_analysis
    from droopdesign.model import system_from_config
    from droopdesign.pipeline.design import EPLL_LEVEL, EPLL_MIN_DECAY

    design = (
        'objective = "response"\nresponse_evaluations = 8\nkp = 0.0005\nkv = 0.0005\n'
        'wf = [20.0, 300.0]\nper_inverter = ["wf"]\nstarts = 2\nvalidate = ["phasor", "emt_epll"]\n'
    )
    cfg = _fast(design)
    run = run_design(cfg, simulate=False)
    fresh = level_analysis(run.designed, system_from_config(run.designed), EPLL_LEVEL).modes
    paper = level_analysis(cfg, system_from_config(cfg), EPLL_LEVEL).modes
    assert paper.decay_rate < 0
    assert fresh.decay_rate >= EPLL_MIN_DECAY
    assert run.result.info["response_start"] == "surrogate"
    assert run.result.info["response_start_losses"]["config"] >= 1e3
