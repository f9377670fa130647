"""Designs judged by their response: before/after, performance limits, the time-domain objective.

References: an independent settling time and overshoot of every P and Q output computed here
from the runs and the event's commanded steps (docs/metrics.md); the paper's gains' run of the
same scenario for the before/after claims; the analytic constrained minimum of a quadratic for
the search.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from droopdesign.config import load_config, parse_config
from droopdesign.errors import ConfigError
from droopdesign.pipeline.design import run_design
from droopdesign.pipeline.response import (
    GUARDED_FIGURES,
    RATIO_FLOORS,
    response_loss,
    response_search,
)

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
    """The README's main job (issue 21's done-when): under the paper's law, in the EMT
    validation, the worst P and the worst Q settling at least 20 % shorter than with the
    paper's gains (the config's), and no worse worst P/Q overshoot, summed P/Q ISE and
    frequency peak deviation."""
    run = main_job
    assert run.passed, run.reasons
    assert run.config.setpoint == "step"
    emt = run.before_after["runs"]["emt"]
    assert emt["before_verdict"] == "pass" and emt["after_verdict"] == "pass"
    for key in ("p_settling_s", "q_settling_s"):
        assert emt["after"][key] <= 0.8 * emt["before"][key], key
    for key in GUARDED_FIGURES:
        assert emt["after"][key] <= emt["before"][key], key
    # the before runs use the config's gains: wf = 75.4 rad/s everywhere
    for r in run.validations_before:
        assert [i.wf for i in r.config.inverters] == [75.4] * 3
    assert run.before_after["steady_state"]["q_sharing_error"]["before"] == pytest.approx(
        abs(run.sharing_before["q_sharing_error"])
    )


def test_main_job_search_is_screened_and_confirmed_by_few_simulations(main_job):
    """The main job's search runs on the linear step response (issue 26): a few simulations
    (the starts and the designs it proposes) instead of ~40, and the design it claims is the
    one a simulation judged: the record's loss is the response loss of the validation run of
    the same scenario (`_response_check`, recomputed from the verdicts)."""
    from droopdesign.pipeline.response import MAX_CONFIRMATIONS

    info = main_job.result.info
    assert "linear step responses" in info["response_search"]
    assert "more simulations" not in info["response_search"]
    assert 1 <= info["response_simulations"] <= 2 + MAX_CONFIRMATIONS
    assert info["response_screened"] > info["response_simulations"]
    check = next(c for c in main_job.checks if c.name.startswith("response loss"))
    assert check.value == pytest.approx(main_job.result.loss, rel=1e-9)


def _independent_figures(run) -> dict[str, tuple[float, float]]:
    """(settling time, overshoot) of every P and Q output of a run of the paper's step
    (+10 % P0 of DG2, +10 % Q0 of DG3 at 0.5 s), against those commanded steps, written here
    from the definitions: the band ±2 % of the step, the overshoot past the end value."""
    cfg, t = run.config, run.result.t_s
    order = [i.name for i in cfg.inverters]
    dp0 = 0.1 * abs(run.op.p0_w[order.index("DG2")])
    dq0 = 0.1 * abs(run.op.q0_var[order.index("DG3")])
    i_e = int(np.flatnonzero(t <= 0.5 + 1e-12)[-1])
    out = {}
    for inv in cfg.inverters:
        for quantity, step in (("p_w", dp0), ("q_var", dq0)):
            y = run.result.outputs[f"{inv.name}.{quantity}"]
            end, start = float(y[-1]), float(y[i_e])
            far = np.abs(y[i_e:] - end) > 0.02 * step
            last = int(np.flatnonzero(far)[-1]) if far.any() else -1
            settle = float(t[i_e + last + 1] - t[i_e]) if last >= 0 else 0.0
            if abs(end - start) <= 0.02 * step:  # no net move: the excursion either way
                peak = float(np.max(np.abs(y[i_e:] - end)))
            else:
                peak = max(0.0, float(np.max((y[i_e:] - end) * np.sign(end - start))))
            out[f"{inv.name}.{quantity}"] = (settle, 100 * peak / step)
    return out


def test_metrics_agree_with_an_independent_reading_of_the_runs(main_job):
    """The verdicts' P and Q settling and overshoot, against the commanded steps (10 % of the
    operating point's set-points P0, Q0: the events are relative to them), equal those
    computed here from the definitions."""
    for r in (*main_job.validations, *main_job.validations_before):
        m = r.verdict.metrics
        dt = float(r.result.t_s[1] - r.result.t_s[0])
        for k, (settle, overshoot) in _independent_figures(r).items():
            assert m.settling_time_s[k] == pytest.approx(settle, abs=1.01 * dt), k
            assert m.overshoot_pct[k] == pytest.approx(overshoot, rel=1e-9, abs=1e-9), k


def test_the_response_claim_is_rechecked(main_job):
    run = main_job
    check = next(c for c in run.checks if c.name.startswith("response loss"))
    assert check.passed
    rec = run.before_after["runs"][run.result.info["response_scenario"]]
    assert check.value == pytest.approx(response_loss(rec["after"], rec["before"]))
    # below 1: settles faster than the config's gains with every guarded figure held
    assert check.value < 1.0


def _fast(design: str = FAST):
    return parse_config(CASE1 + "[design]\n" + design, "case1-fast")


def test_a_broken_performance_limit_fails_validation_naming_metric_output_and_limit():
    cfg = _fast(FAST + "performance = { overshoot_pct = 10.0, settling_time_s = 10.0 }\n")
    run = run_design(cfg)
    assert run.status == "validation_failed"
    assert run.validations[0].verdict.passed  # agreement with A is a separate check
    s = run.validations[0].verdict.metrics.summary()
    broken = [k for k in ("p_overshoot_pct", "q_overshoot_pct") if s[k] > 10.0]
    assert broken
    assert len(run.reasons) == len(broken)
    for key, reason in zip(broken, run.reasons, strict=True):
        at = s[key.replace("_pct", "_output")]
        assert reason.startswith(f"phasor response: {key} = {s[key]:.6g} % ({at}) ")
        assert reason.endswith("breaks design.performance.overshoot_pct ≤ 10 %")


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


#: A yardstick whose figures are all above their ratio floors.
_REF = {
    "p_settling_s": 0.1,
    "q_settling_s": 0.1,
    "p_overshoot_pct": 10.0,
    "q_overshoot_pct": 10.0,
    "p_ise_sum_s": 0.01,
    "q_ise_sum_s": 0.01,
    "f_peak_mhz": 100.0,
}


def test_response_search_finds_the_constrained_minimum_of_a_quadratic():
    """The search on analytic figures: the settling ratios 0.5 + |z − z*|² (z* = (0.6, 0.3,
    0.5)), the frequency peak's ratio 1 + (z₀ − 0.45), the other guards 0.9: the minimum with
    every guard held is at (0.45, 0.3, 0.5), from the better start."""
    target = np.array([0.6, 0.3, 0.5])

    def trial(z):
        settle = 0.5 + float(np.sum((z - target) ** 2))
        s = {k: 0.9 * v for k, v in _REF.items()}
        s["p_settling_s"] = s["q_settling_s"] = 0.1 * settle
        s["f_peak_mhz"] = 100.0 * (1.0 + (z[0] - 0.45))
        return s, 0.0

    starts = {"surrogate": np.array([0.9, 0.1, 0.5]), "config": np.array([0.4, 0.4, 0.45])}
    s = response_search(trial, starts, _REF, 60)
    assert s.start == "config"
    assert s.evaluations <= 60
    np.testing.assert_allclose(s.z, [0.45, 0.3, 0.5], atol=5e-3)
    assert s.ratios["f_peak_mhz"] <= 1.0
    assert s.loss == pytest.approx(response_loss(trial(np.asarray(s.z))[0], _REF))
    assert np.all(np.diff(s.history[:, 1]) <= 0)  # the best so far never gets worse
    assert s.binding_guards() == {}  # it settles faster with the guards held


def test_response_search_names_the_guard_that_blocks_it():
    """Where faster settling always costs frequency peak (its ratio 1 + 0.1·(settling gain)),
    the config's gains stay best and the blocking guard is named."""

    def trial(z):
        gain = float(np.sum(z))
        s = dict(_REF)
        s["p_settling_s"] = s["q_settling_s"] = 0.1 * (1.0 - 0.2 * gain)
        s["f_peak_mhz"] = 100.0 * (1.0 + 0.1 * gain)
        return s, 0.0

    s = response_search(trial, {"config": np.zeros(2)}, _REF, 20)
    assert s.loss == pytest.approx(1.05)
    assert np.allclose(s.z, 0.0, atol=1e-9)
    assert set(s.binding_guards()) == {"f_peak_mhz"}


def test_response_loss_is_below_one_only_when_faster_and_no_worse():
    faster = {**_REF, "p_settling_s": 0.08, "q_settling_s": 0.09}
    assert response_loss(faster, _REF) == pytest.approx(0.9 + 0.05 * 0.85)
    for key in GUARDED_FIGURES:  # 0.1 % worse on one guarded figure: not better
        worse = {**faster, key: _REF[key] * 1.001}
        assert response_loss(worse, _REF) > 1.05, key
    assert response_loss(_REF, _REF) == pytest.approx(1.05)
    assert response_loss(None, _REF) >= 1e3
    # a yardstick below a ratio floor divides by the floor (no overshoot is not a zero)
    flat = {**_REF, "q_overshoot_pct": 0.0}
    assert response_loss({**faster, "q_overshoot_pct": 0.5}, flat) == pytest.approx(
        response_loss(faster, _REF)
    )
    assert RATIO_FLOORS["q_overshoot_pct"] > 0.5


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

    tr = main_job.before_after["runs"]["emt"]["trade"]
    text = design_text(main_job)
    p = tr["p_settling_s"]
    assert (
        f"response emt (before -> after, worst output): P settling {p['before'] * 1e3:.1f} -> "
        f"{p['after'] * 1e3:.1f} ms (DG2 -> {p['after_output'].split('.')[0]})" in text
    )
    assert "  after DG1: P " in text and "  before DG3: P " in text  # every output's figures
    s = main_job.validations[1].verdict.metrics.summary()
    sim = simulation_text(main_job.validations[1])
    assert f"settling P {s['p_settling_s'] * 1e3:.1f} ms ({s['p_settling_output']})" in sim
    assert "  DG2: P " in sim
    out = tmp_path / "design"
    paths = write_design(main_job, out)
    assert {p.name for p in paths} >= {"before_after_emt.png", "eigenvalues_before_after.png"}
    rec = json.loads((out / "design.json").read_text())
    emt = rec["before_after"]["runs"]["emt"]
    assert emt["after"]["q_ise_sum_s"] == pytest.approx(s["q_ise_sum_s"])
    assert set(emt["after_outputs"]) == set(
        main_job.validations[1].verdict.metrics.to_dict()["outputs"]
    )
    verdict = json.loads((out / "validate_emt" / "verdict.json").read_text())
    assert verdict["response_metrics"]["p_settling_s"] == s["p_settling_s"]
    dq0 = 0.1 * main_job.validations[1].op.q0_var[2]
    assert verdict["response_metrics"]["outputs"]["DG3.q_var"]["reference_step"] == pytest.approx(
        dq0
    )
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
