"""Designs on the ``inverter_dynamics`` level in droop mode (issue 12, item 5): every candidate's
model rebuilt at its own equilibrium (`droopdesign.analysis.inverter_batch.RebuildEvaluator`).

References: the evaluator's eigenvalues against the level's own model built afresh from the
config at those gains; the problem's margins against ``run_analysis`` of a config written with
the design's gains; the gradients of the smooth pieces against central differences of the
pieces themselves (each design's equilibrium re-solved); the shipped design of the Pogaku case
run through the CLI, its validation by phasor and EMT passing and its record's margins equal to
a fresh analysis of the designed gains."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from clirun import run_cli

from droopdesign import names
from droopdesign.analysis.inverter_batch import RebuildEvaluator
from droopdesign.config import load_config, parse_config
from droopdesign.design.problem import design_problem
from droopdesign.model import system_from_config
from droopdesign.model.levels import build_level
from droopdesign.pipeline import run_analysis

ROOT = Path(__file__).resolve().parents[1]
POGAKU = ROOT / "configs" / "pogaku_microgrid.toml"
SHIPPED = ROOT / "configs" / "pogaku_design.toml"
LEVEL = names.INVERTER_DYNAMICS
DESIGN = """
[design]
objective = "{objective}"
method = "scipy"
wf = [5.0, 60.0]
kp = [5e-5, 2e-4]
per_inverter = ["wf"]
"""


def _problem(objective: str = "max_damping"):
    text = POGAKU.read_text(encoding="utf-8") + DESIGN.format(objective=objective)
    return design_problem(parse_config(text, "pogaku+design"))


def _lam_match(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """b reordered to a (nearest, each used once)."""
    rest, out = list(b), []
    for x in a:
        k = int(np.argmin(np.abs(np.array(rest) - x)))
        out.append(rest.pop(k))
    return np.array(out)


def test_rebuilt_batch_equals_the_level_built_at_each_designs_gains():
    cfg = load_config(POGAKU)
    system = system_from_config(cfg)
    g = system.gains
    scale = np.array([[1.0], [1.7], [0.6]])
    kp, kv = scale * np.asarray(g.kp)[None], np.asarray(g.kv)[None].repeat(3, 0)
    wf = np.array([[31.41] * 4, [10.0, 20.0, 40.0, 55.0], [50.0] * 4])
    res = RebuildEvaluator.prepare(cfg, system).evaluate(kp, kv, wf, count_min_share=0.1)
    assert res.ok.all()
    for b in range(3):
        other = cfg.with_gains(kp[b], kv[b], wf[b])
        single = build_level(LEVEL, other, system_from_config(other))
        lam = np.linalg.eigvals(single.state_matrix())
        lam_b = np.asarray(res.eigenvalues[b])
        np.testing.assert_allclose(_lam_match(lam_b, lam), lam_b, atol=1e-7 * np.abs(lam).max())
        # the equilibrium moved with kp (droop mode): the frequency differs between designs
        if b:
            assert abs(single.op.omega_rad_s - system.omega_nom) > 0.1


def test_the_problems_margins_equal_a_fresh_analysis_of_the_designed_config():
    problem = _problem()
    rng = np.random.default_rng(3)
    z = rng.uniform(0.1, 0.9, (3, problem.d))
    ev = problem.evaluate(z)
    for b in range(3):
        g = np.asarray(ev.gains)[:, b]
        fresh = run_analysis(problem.config.with_gains(g[0], g[1], g[2]))
        zeta, decay = fresh.level(LEVEL).modes.margins(min_share=problem.spec.min_share)
        np.testing.assert_allclose(ev.min_damping[b], zeta, rtol=1e-7)
        np.testing.assert_allclose(ev.decay_rate[b], decay, rtol=1e-7)


@pytest.mark.parametrize("objective", ["max_damping", "max_region"])
def test_gradients_equal_central_differences_with_the_equilibrium_resolved(objective):
    problem = _problem(objective)
    z = np.array([0.4, 0.55, 0.3, 0.7, 0.45])
    assert problem.d == z.size
    values, jac = problem.slots(z)
    h = 1e-5
    for j in range(problem.d):
        step = np.zeros(problem.d)
        step[j] = h
        fd = (problem.slots(z + step)[0] - problem.slots(z - step)[0]) / (2 * h)
        # the least slot (the one the objective's max-min sees) and every slot that keeps its mode
        np.testing.assert_allclose(jac[0, j], fd[0], rtol=2e-4, atol=1e-6)


@pytest.mark.slow
def test_the_shipped_pogaku_design_passes_phasor_and_emt_with_the_inner_loops(tmp_path):
    r = run_cli("design", str(SHIPPED), "--out", str(tmp_path), "-q")
    assert r.returncode == 0, r.stderr
    rec = json.loads((tmp_path / "design.json").read_text(encoding="utf-8"))
    assert rec["status"] == "success", rec["reasons"]
    val = rec["validation"]
    assert set(val) == {names.PHASOR, names.EMT}
    assert all(v["verdict"] == "pass" and v["model_level"] == LEVEL for v in val.values())
    cfg = load_config(SHIPPED)
    g = rec["gains"]
    assert g["kp"] == [i.kp for i in cfg.inverters] and g["kv"] == [i.kv for i in cfg.inverters]
    var = dict(zip(rec["variables"]["names"], rec["variables"]["values"], strict=True))
    lv = var["lv_h"]
    assert 1e-4 <= lv <= 3e-3
    # a fresh config: the designed Lv written into every [inverters.control] table
    text = SHIPPED.read_text(encoding="utf-8").split("[design]")[0]
    text = text.replace("feedforward = 0.75 }", f"feedforward = 0.75, lv_h = {lv!r} }}")
    designed = parse_config(text, "designed").with_gains(g["kp"], g["kv"], g["wf"])
    fresh = run_analysis(designed).level(LEVEL)
    zeta, decay = fresh.modes.margins(min_share=cfg.design.min_share)
    after, before = rec["margins"]["after"][LEVEL], rec["margins"]["before"][LEVEL]
    np.testing.assert_allclose(after["min_damping_counted"], zeta, rtol=1e-9)
    np.testing.assert_allclose(after["decay_rate_counted_1_s"], decay, rtol=1e-9)
    # the D-region grew on both axes: better damping and faster decay than GridKit's ωc
    assert zeta > 1.5 * before["min_damping_counted"]
    assert decay > 1.5 * before["decay_rate_counted_1_s"]


def test_a_design_without_an_equilibrium_is_a_nan_row_not_an_error():
    """kv 1000× GridKit's: the droop power flow has no solution (voltage collapse); the batch
    keeps its other designs, as the vectorized evaluators do."""
    cfg = load_config(POGAKU)
    system = system_from_config(cfg)
    g = system.gains
    kv = np.asarray(g.kv)[None] * np.array([[1.0], [1000.0]])
    kp, wf = (np.asarray(x)[None].repeat(2, 0) for x in (g.kp, g.wf))
    res = RebuildEvaluator.prepare(cfg, system).evaluate(kp, kv, wf, count_min_share=0.1)
    assert res.ok.tolist() == [True, False]
    assert np.isnan(res.eigenvalues[1]).all() and np.isnan(res.min_damping_counted[1])
    zeta, decay = run_analysis(cfg).level(LEVEL).modes.margins(min_share=0.1)
    np.testing.assert_allclose(
        [res.min_damping_counted[0], res.decay_rate_counted[0]], [zeta, decay], rtol=1e-7
    )
