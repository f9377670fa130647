"""The design optimizer: methods against a brute-force grid and each other, constraints and
specifications recomputed from the returned gains, infeasibility, the quasi-static trap, optuna
resume, and the design record the CLI writes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from droopdesign.config import load_config
from droopdesign.config.loader import parse_config
from droopdesign.design.base import get_method, method_names
from droopdesign.design.problem import design_problem
from droopdesign.errors import ConfigError
from droopdesign.pipeline import run_analysis
from droopdesign.pipeline.design import run_design

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
CASES = {c: (ROOT / "configs" / f"{c}.toml").read_text() for c in ("paper_case1", "paper_case2")}


def _config(case: str, design: str):
    base = CASES[case].split("[design]")[0]
    return parse_config(base + "[design]\n" + design, f"{case}+design")


def _grid(problem, n: int) -> tuple[float, np.ndarray, float]:
    """(best loss, best z, resolution δ) of a dense grid: the true optimum lies in
    [best − δ, best], δ the largest loss change to a grid neighbour of the best point."""
    g = np.linspace(0.0, 1.0, n)
    mesh = np.stack(np.meshgrid(*([g] * problem.d), indexing="ij"), axis=-1)
    z = mesh.reshape(-1, problem.d)
    loss = np.asarray(problem.evaluate(z).loss).reshape((n,) * problem.d)
    k = np.unravel_index(np.argmin(loss), loss.shape)
    delta = 0.0
    for axis in range(problem.d):
        for step in (-1, 1):
            j = list(k)
            j[axis] += step
            if 0 <= j[axis] < n:
                delta = max(delta, abs(loss[tuple(j)] - loss[k]))
    return float(loss[k]), mesh[k], delta


PROBLEMS = {
    # the paper's slopes fixed, one shared wf, damping on the dynamic-network model
    "case1-wf-damping": ("paper_case1", "kp = 0.0005\nkv = 0.0005\nwf = [20.0, 300.0]\n", 801),
    "case2-wf-damping": ("paper_case2", "kp = 0.0005\nkv = 0.0005\nwf = [20.0, 300.0]\n", 801),
    # two variables (kp band × wf) on the quasi-static model, decay rate
    "case1-kp-wf-decay": (
        "paper_case1",
        'fidelity = "quasi_static"\nobjective = "max_decay"\nkp = [0.0003, 0.002]\n'
        "kv = 0.0005\nwf = [20.0, 300.0]\n",
        121,
    ),
}


@pytest.fixture(scope="module", params=sorted(PROBLEMS))
def graded(request):
    case, design, n = PROBLEMS[request.param]
    problem = design_problem(_config(case, design))
    return problem, _grid(problem, n)


@pytest.mark.parametrize("method", ["ipopt", "scipy"])
def test_gradient_and_evolution_methods_hit_the_grid_optimum(graded, method):
    problem, (best, z_best, delta) = graded
    res = get_method(method, problem.spec.objective).solve(problem)
    assert best - delta - 1e-9 <= res.loss <= best + 1e-9
    # the same optimum: within two grid cells of the grid's best point
    assert np.max(np.abs(res.z - z_best)) <= 2.0 / (801 if problem.d == 1 else 121) + 1e-9


def test_methods_agree_with_each_other(graded):
    problem, (best, _, delta) = graded
    losses = {
        m: get_method(m, problem.spec.objective).solve(problem).loss
        for m in method_names()
        if m not in ("lmi",)
    }
    assert abs(losses["ipopt"] - losses["scipy"]) <= 1e-6
    # optuna samples: with its default 200 trials it lands within 1 % of the optimum's margin
    assert losses["optuna"] >= losses["ipopt"] - 1e-9
    assert losses["optuna"] <= best + 0.01 * abs(best) + delta


def test_gradients_match_finite_differences():
    problem = design_problem(
        _config(
            "paper_case1",
            'kp = [0.0003, 0.001]\nkv = 0.0005\nwf = [20.0, 300.0]\nper_inverter = ["wf"]\n',
        )
    )
    z = np.array([0.4, 0.3, 0.55, 0.7])
    lam, counted, dlam, _, _ = problem.eigen_gradients(z)
    h = 1e-6
    for j in range(problem.d):
        zh = z.copy()
        zh[j] += h
        lam_h = problem.eigen_gradients(zh)[0]
        for k in np.flatnonzero(counted):
            near = lam_h[np.argmin(np.abs(lam_h - lam[k]))]
            fd = (near - lam[k]) / h
            assert abs(fd - dlam[k, j]) <= 1e-3 * max(1.0, abs(dlam[k, j]))


def test_problem_eigenvalues_equal_analyze_at_the_returned_gains():
    problem = design_problem(
        _config(
            "paper_case1", 'kp = 0.0005\nkv = 0.0005\nwf = [20.0, 300.0]\nper_inverter = ["wf"]\n'
        )
    )
    z = np.array([0.2, 0.8, 0.5])
    ev = problem.evaluate(z)
    g = np.asarray(ev.gains)[:, 0]
    an = run_analysis(_config("paper_case1", "wf = [20.0, 300.0]\n").with_gains(*g))
    ref = np.sort_complex(np.asarray(an.level("dynamic_network").modes.eigenvalues))
    got = np.sort_complex(np.asarray(ev.eigenvalues[0]))
    assert np.allclose(got, ref, rtol=1e-8, atol=1e-6)
    # counted modes have ≥ 10 % droop/voltage participation in analyze's own modal analysis
    zeta, _ = an.level("dynamic_network").modes.margins()
    assert zeta >= -float(ev.loss[0]) - 1e-9  # the guarded objective is a lower bound


@pytest.mark.parametrize("method", ["ipopt", "scipy", "optuna"])
def test_region_design_meets_its_region_when_recomputed(method):
    cfg = _config(
        "paper_case1",
        'objective = "region"\nsigma_min = 20.0\nzeta_min = 0.22\nkp = 0.0005\nkv = 0.0005\n'
        'wf = [20.0, 300.0]\nper_inverter = ["wf"]\ntrials = 300\n'
        f'method = "{method}"\n',
    )
    run = run_design(cfg, simulate=False)
    assert run.result.violation <= 1e-6
    modes = run.after.level("dynamic_network").modes
    sel = modes.selected()
    lam = np.asarray(modes.eigenvalues)[sel]
    assert np.all(lam.real <= -20.0 + 1e-6)
    assert np.all(np.asarray(modes.damping)[sel] >= 0.22 - 1e-6)
    assert all(c.passed for c in run.checks)
    # least change: the config's own design (wf = 75.4 everywhere) is outside the region
    assert run.before.level("dynamic_network").modes.margins()[0] < 0.22


def test_place_design_reaches_its_targets_when_recomputed():
    # targets: the modes of a known design, so the optimum places them exactly
    wf_true = [50.0, 120.0, 90.0]
    truth = run_analysis(
        load_config(ROOT / "configs" / "paper_case1.toml").with_gains(
            [5e-4] * 3, [5e-4] * 3, wf_true
        )
    )
    m = truth.level("dynamic_network").modes
    sel = m.selected() & (np.asarray(m.eigenvalues).imag > 1.0)
    targets = np.asarray(m.eigenvalues)[sel][:2]
    tt = ", ".join(f"[{float(t.real)!r}, {float(t.imag)!r}]" for t in targets)
    cfg = _config(
        "paper_case1",
        f'objective = "place"\ntargets = [{tt}]\nkp = 0.0005\nkv = 0.0005\n'
        'wf = [20.0, 300.0]\nper_inverter = ["wf"]\nstarts = 8\n',
    )
    run = run_design(cfg, simulate=False)
    lam = np.asarray(run.after.level("dynamic_network").modes.eigenvalues)
    for t in targets:
        assert np.min(np.abs(lam - t)) <= 1e-3 * abs(t)
    assert all(c.passed for c in run.checks)


def test_infeasible_region_is_reported_infeasible_with_the_best_margin(tmp_path):
    text = CASES["paper_case1"].split("[design]")[0] + (
        '[design]\nobjective = "region"\nzeta_min = 0.9\nkp = 0.0005\nkv = 0.0005\n'
        'wf = [20.0, 300.0]\nper_inverter = ["wf"]\nvalidate = ["phasor"]\n'
    )
    path = tmp_path / "infeasible.toml"
    path.write_text(text)
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "droopdesign", "design", str(path), "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=600,
        env=ENV,
    )
    assert proc.returncode == 3, proc.stderr
    rec = json.loads((out / "design.json").read_text())
    assert rec["status"] == "infeasible"
    assert rec["objective"]["violation"] > 0
    best = rec["margins"]["after"]["dynamic_network"]["min_damping_counted"]
    assert 0.2 < best < 0.9  # the best margin found is reported
    assert "validation" in rec and rec["validation"]["phasor"]["verdict"] in ("pass", "fail")


def test_quasi_static_design_unstable_with_line_dynamics_is_flagged():
    # the quasi-static model rewards a fast measurement without limit; line dynamics do not
    cfg = _config(
        "paper_case1",
        'fidelity = "quasi_static"\nobjective = "max_decay"\nkp = 0.0005\nkv = 0.0005\n'
        "wf = [50.0, 2000.0]\n",
    )
    run = run_design(cfg, simulate=False)
    # the quasi-static optimum sits beyond the dynamic-network stability limit (wf ≈ 205 rad/s)
    assert run.gains[2][0] > 250.0
    assert run.status == "unstable_dynamic"
    assert run.after.level("dynamic_network").modes.decay_rate < 0
    assert "emt" in run.spec.validate  # and it would be re-checked by EMT


def test_returned_designs_respect_bounds_and_fixed_slopes():
    cfg = _config(
        "paper_case1",
        'objective = "max_damping"\nkp = [0.0003, 0.0008]\nkv = 0.0005\nwf = [20.0, 300.0]\n'
        'per_inverter = ["kp", "wf"]\ntrials = 40\nstarts = 3\n',
    )
    for method in ("ipopt", "scipy", "optuna"):
        run = run_design(replace(cfg, design=replace(cfg.design, method=method)), simulate=False)
        kp, kv, wf = run.gains
        assert np.all((kp >= 0.0003 * (1 - 1e-9)) & (kp <= 0.0008 * (1 + 1e-9)))
        assert np.all(kv == 0.0005)
        assert np.all((wf >= 20.0 * (1 - 1e-9)) & (wf <= 300.0 * (1 + 1e-9)))
        assert all(c.passed for c in run.checks)


def test_sharing_by_rating_gives_equal_kp_times_rating():
    text = CASES["paper_case1"].split("[design]")[0]
    for name, r in (("DG1", 15000.0), ("DG2", 20000.0), ("DG3", 10000.0)):
        text = text.replace(f'name = "{name}"\n', f'name = "{name}"\nrating_va = {r}\n', 1)
    cfg = parse_config(
        text + "[design]\nfrequency_droop_hz = [0.5, 2.0]\nvoltage_droop_v = 4.0\n"
        "wf = [20.0, 300.0]\n"
    )
    run = run_design(cfg, simulate=False)
    kp, kv, _ = run.gains
    ratings = np.array([15000.0, 20000.0, 10000.0])
    df = kp * ratings / (2 * np.pi)
    assert np.allclose(df, df[0], rtol=1e-12) and 0.5 <= df[0] <= 2.0
    assert np.allclose(kv * ratings, 4.0, rtol=1e-12)
    # equal droop per rating shares a load step by rating (the network's lines aside, P exactly)
    sh = run.sharing_after
    share = np.asarray(sh["delta_p_w"]) / np.sum(sh["delta_p_w"])
    assert np.allclose(share, ratings / ratings.sum(), atol=1e-6)


def test_optuna_study_resumes_from_its_storage(tmp_path):
    storage = tmp_path / "study.journal"
    design = (
        'method = "optuna"\nkp = 0.0005\nkv = 0.0005\nwf = [20.0, 300.0]\n'
        f'per_inverter = ["wf"]\nstorage = "{storage.as_posix()}"\n'
    )
    first = design_problem(_config("paper_case1", design + "trials = 24\n"))
    r1 = get_method("optuna", "max_damping").solve(first)
    assert r1.info["resumed_from"] == 0 and r1.info["trials"] == 24
    again = design_problem(_config("paper_case1", design + "trials = 40\n"))
    r2 = get_method("optuna", "max_damping").solve(again)
    assert r2.info["resumed_from"] == 24
    assert r2.info["trials"] == 40 and r2.evaluations == 16
    assert r2.loss <= r1.loss


def test_pareto_front_is_non_dominated():
    cfg = _config(
        "paper_case1",
        'objective = "pareto"\nmethod = "optuna"\nsampler = "nsga2"\ntrials = 96\n'
        'pareto = ["min_damping", "kp"]\nkp = [0.0002, 0.001]\nkv = 0.0005\nwf = [20.0, 300.0]\n',
    )
    problem = design_problem(cfg)
    res = get_method("optuna", "pareto").solve(problem)
    v = np.asarray(res.pareto_values)
    assert v.shape[0] >= 3
    for a in v:
        dominated = np.all(v <= a, axis=1) & np.any(v < a, axis=1)
        assert not dominated.any()
    # the figures recomputed from the front's designs match what the study stored
    assert np.allclose(np.asarray(res.info["pareto_stored"]), v, rtol=1e-9, atol=1e-12)


def test_unknown_or_unfit_method_is_a_clear_error():
    with pytest.raises(ConfigError, match="design.method"):
        get_method("gradient-descent", "max_damping")
    with pytest.raises(ConfigError, match="cannot handle objective 'pareto'"):
        get_method("ipopt", "pareto")


@pytest.mark.parametrize(
    ("design", "match"),
    [
        (
            "objectve = 'max_damping'\nwf = [20.0, 300.0]\n",
            "design.objectve: unknown key; did you mean 'objective'",
        ),
        ("wf = [300.0, 20.0]\n", "design.wf: a band needs lo < hi"),
        ("kp = 0.0005\n", "design.wf: no design variable"),
        (
            "wf = [20.0, 300.0]\nper_inverter = ['wf', 'kq']\n",
            "design.per_inverter: unknown gain 'kq'",
        ),
        ("frequency_droop_hz = 1.0\nwf = [20.0, 300.0]\n", r"inverters\[0\].rating_va: required"),
        (
            "objective = 'region'\nwf = [20.0, 300.0]\n",
            "design.sigma_min: objective 'region' needs",
        ),
        ("objective = 'pareto'\nwf = [20.0, 300.0]\n", "design.method: objective 'pareto' needs"),
        (
            "sigma_min = 20.0\nwf = [20.0, 300.0]\n",
            "design.sigma_min: only used with objective = 'region'",
        ),
        (
            "objective = 'place'\ntargets = [[nan, 3.0]]\nwf = [20.0, 300.0]\n",
            r"design.targets\[0\]: must be finite",
        ),
        ("wf = [20.0, 1e300]\n", "design.wf: a band wider than"),
        (
            "wf = [20.0, 300.0]\nper_inverter = ['wf', 'wf']\n",
            "design.per_inverter: lists a gain twice",
        ),
    ],
)
def test_design_table_errors_name_the_key(design, match):
    with pytest.raises(ConfigError, match=match):
        _config("paper_case1", design)


#: The [design] table the README's main job had before the time-domain objective (issue 13):
#: the best damping of case I at the paper's slopes, validated with the E-PLLs too.
MAX_DAMPING_CASE1 = (
    'objective = "max_damping"\nmethod = "ipopt"\nkp = 0.0005\nkv = 0.0005\n'
    'wf = [20.0, 300.0]\nper_inverter = ["wf"]\nstarts = 6\nseed = 0\n'
    'validate = ["phasor", "emt", "emt_epll"]\n'
)


def test_cli_design_record_carries_a_validation_verdict(tmp_path):
    out = tmp_path / "design"
    config = tmp_path / "paper_case1.toml"
    config.write_text(CASES["paper_case1"].split("[design]")[0] + "[design]\n" + MAX_DAMPING_CASE1)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "droopdesign",
            "design",
            str(config),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    rec = json.loads((out / "design.json").read_text())
    assert rec["status"] == "success"
    assert set(rec["validation"]) == {"phasor", "emt", "emt_epll"}
    assert all(v["verdict"] == "pass" for v in rec["validation"].values())
    # done-when: at the paper's slopes, better damped than the paper's design on the
    # dynamic-network model, confirmed by EMT
    after = rec["margins"]["after"]["dynamic_network"]["min_damping_counted"]
    before = rec["margins"]["before"]["dynamic_network"]["min_damping_counted"]
    assert after > before + 0.02
    assert rec["gains"]["kp"] == [0.0005] * 3 and rec["gains"]["kv"] == [0.0005] * 3
    # with the paper's own E-PLLs the paper's design is unstable (analyze) and this one is not
    assert rec["margins"]["after"]["dynamic_network_epll"]["decay_rate_all_1_s"] > 0
    assert rec["validation"]["emt_epll"]["measurement"] == "epll"
    for f in (
        "eigenvalues_before_after.png",
        "validate_emt/verdict.json",
        "validate_phasor/verdict.json",
    ):
        assert (out / f).stat().st_size > 0
    assert rec["config"]["sha256"] and rec["version"]


def test_lmi_method_raises_the_certified_decay_rate_over_the_polytope():
    cfg = _config(
        "paper_case1",
        'fidelity = "quasi_static"\nobjective = "max_decay"\nmethod = "lmi"\nkp = 0.0005\n'
        'kv = 0.0005\nwf = [40.0, 150.0]\nper_inverter = ["wf"]\nlmi_iterations = 3\n'
        "robust = { load_pct = 10.0, impedance_pct = 10.0, max_vertices = 8 }\n",
    )
    run = run_design(cfg, simulate=False)
    sig = np.asarray(run.result.info["certified_sigma_history_1_s"])
    assert np.all(np.diff(sig) >= -1e-9) and sig[-1] > sig[0] * 1.02
    # the run's own certificate (recomputed at the returned gains over the same polytope)
    cert = run.certificate
    assert cert.status == "certified"
    assert cert.sigma == pytest.approx(sig[-1], rel=2e-2)
    # a certificate never exceeds the true decay rate at the nominal point
    assert cert.sigma <= run.after.modes.decay_rate + 1e-9
    assert np.all(run.gains[2] >= 40.0 * (1 - 1e-9)) and np.all(run.gains[2] <= 150.0 * (1 + 1e-9))
    assert np.all(run.gains[0] == 0.0005)


def test_lmi_method_refuses_slopes_stated_at_rated_power():
    text = CASES["paper_case1"].split("[design]")[0]
    for name in ("DG1", "DG2", "DG3"):
        text = text.replace(f'name = "{name}"\n', f'name = "{name}"\nrating_va = 15000.0\n', 1)
    cfg = parse_config(
        text
        + '[design]\nobjective = "max_decay"\nmethod = "lmi"\nfrequency_droop_hz = [0.5, 2.0]\n'
        'fidelity = "quasi_static"\n'
    )
    with pytest.raises(ConfigError, match="design.frequency_droop_hz: method 'lmi' needs"):
        run_design(cfg, simulate=False)


def test_claim_is_checked_on_the_design_level_whatever_model_says():
    text = (
        CASES["paper_case1"]
        .split("[design]")[0]
        .replace(
            "[operating_point]",
            '[model]\nfidelity = "quasi_static"\ncompare_levels = false\n\n[operating_point]',
            1,
        )
    )
    cfg = parse_config(
        text + '[design]\nfidelity = "dynamic_network"\nkp = 0.0005\nkv = 0.0005\n'
        'wf = [20.0, 300.0]\nper_inverter = ["wf"]\n'
    )
    run = run_design(cfg, simulate=False)
    assert "dynamic_network" in run.after.levels
    claim = next(c for c in run.checks if c.name.startswith("min damping"))
    assert claim.value == pytest.approx(
        run.after.level("dynamic_network").modes.margins()[0], rel=1e-12
    )
    assert claim.passed


def test_slot_cache_reevaluates_after_the_caller_changes_its_array_in_place():
    """SciPy 1.17's SLSQP updates its iterate in place: a cache keyed on a view of it would
    return the first point's slots for every later point (the polish then never moves)."""
    from droopdesign.design.base import SlotCache

    problem = design_problem(
        _config(
            "paper_case1", 'kp = 0.0005\nkv = 0.0005\nwf = [20.0, 300.0]\nper_inverter = ["wf"]\n'
        )
    )
    cache = SlotCache(problem)
    z = np.full(problem.d, 0.2)
    first = cache.at(z)[0].copy()
    z[:] = 0.7  # the caller's array changed in place
    values, jac = cache.at(z)
    expected, expected_jac = problem.slots(np.full(problem.d, 0.7))
    assert cache.count == 2
    assert np.array_equal(values, expected) and np.array_equal(jac, expected_jac)
    assert not np.allclose(values, first)


def test_scipy_polish_moves_from_its_start():
    """The SLSQP polish of the `scipy` method, started away from the optimum of a 3-variable
    max-min problem, reaches the IPOPT optimum (a second solver) instead of stalling at its start."""
    from droopdesign.design.scipy_method import ScipyMethod

    problem = design_problem(
        _config(
            "paper_case1", 'kp = 0.0005\nkv = 0.0005\nwf = [20.0, 300.0]\nper_inverter = ["wf"]\n'
        )
    )
    z0 = np.full(problem.d, 0.5)
    start = float(problem.evaluate(z0[None, :]).loss[0])
    z = ScipyMethod._polish(problem, z0)
    polished = float(problem.evaluate(z[None, :]).loss[0])
    best = get_method("ipopt", problem.spec.objective).solve(problem).loss
    assert polished < start - 1e-3
    assert polished <= best + 1e-4
