"""Design that scales: the shared-gain warm start, the best iterate of a stalled IPOPT run,
and the main job's design unchanged by them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from netgen import random_network_doc, to_toml

from droopdesign.config import load_config
from droopdesign.config.loader import parse_config
from droopdesign.design.base import get_method
from droopdesign.design.ipopt import IpoptMethod
from droopdesign.design.polish import slp_maximize
from droopdesign.design.problem import design_problem, with_objective
from droopdesign.design.warm import shared_problem, warm_start

ROOT = Path(__file__).resolve().parents[1]
DESIGN = (
    '\n[design]\nkp = [0.0002, 0.001]\nwf = [20.0, 300.0]\nper_inverter = ["kp", "wf"]\n'
    'fidelity = "quasi_static"\nstarts = 2\n'
)


def _random(seed: int, n_inv: int):
    doc = random_network_doc(np.random.default_rng(seed), "dispatch", n_inv)
    return design_problem(parse_config(to_toml(doc) + DESIGN, "random"))


def test_shared_problem_is_the_per_inverter_problem_on_its_diagonal():
    """A shared design and the per-inverter design it maps to are the same gains, so the
    same state matrix and the same loss."""
    problem = _random(5, 4)
    small = shared_problem(problem)
    assert small is not None and small.d == 2 and problem.d == 8
    assert shared_problem(small) is None  # nothing smaller
    rng = np.random.default_rng(0)
    for z_small in rng.uniform(0, 1, (5, 2)):
        kp, kv, wf = small.variables.gains(z_small[None])[:, 0]
        z = problem.variables.z_of(kp, kv, wf)
        assert np.allclose(problem.state_matrices(z[None]), small.state_matrices(z_small[None]))
        assert problem.evaluate(z).loss[0] == pytest.approx(small.evaluate(z_small).loss[0])
    # the warm start is the shared optimum: no shared design on a fine grid is better
    z_warm = warm_start(problem, lambda p: get_method("ipopt", "max_damping").solve(p).z)
    g = np.linspace(0, 1, 41)
    grid = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    assert problem.evaluate(z_warm).loss[0] <= np.min(small.evaluate(grid).loss) + 1e-9


@pytest.mark.parametrize(("seed", "n_inv"), [(17, 6), (19, 5)])
def test_best_iterate_and_slp_polish_never_worsen_a_start(seed, n_inv):
    """The same starts (no warm start, the same screen), IPOPT's own result per start against
    the best iterate plus SLP polish: never worse, start by start; the reported loss is the
    recomputed one, and the analytic and forward-difference gradients agree on the result
    where IPOPT converges."""
    problem = _random(seed, n_inv)
    plain = IpoptMethod(warm_start=False, keep_best=False, slp=False).solve(problem)
    new = IpoptMethod(warm_start=False).solve(problem)
    before = np.array(plain.info["start_losses"])
    after = np.array(new.info["start_losses"])
    assert np.all(after <= before + 1e-9)
    assert new.loss <= plain.loss + 1e-9
    assert problem.evaluate(new.z).loss[0] == pytest.approx(new.loss, abs=1e-9)
    fd = IpoptMethod(warm_start=False).solve(replace(problem, finite_difference_guard=True))
    for a, b, status in zip(fd.info["start_losses"], after, new.info["statuses"], strict=True):
        if status.startswith("Solve_Succeeded"):
            assert a == pytest.approx(b, abs=1e-6)


def test_main_job_design_is_unchanged():
    """configs/paper_case1.toml's problem posed for max_damping (the main job before its
    objective became ``response``): wf = 76.885/139.38/20 rad/s, ζ 0.23709."""
    config = load_config(ROOT / "configs" / "paper_case1.toml")
    problem = with_objective(design_problem(config), "max_damping")
    res = get_method("ipopt", "max_damping").solve(problem)
    wf = problem.variables.gains(res.z[None])[2, 0]
    assert wf == pytest.approx([76.885, 139.38, 20.0], rel=2e-4)
    assert -res.loss == pytest.approx(0.237095, abs=2e-6)


def test_slp_polish_finds_the_minimax_centre():
    """max_z min_k −|z − c_k|² over an acute triangle of centres is attained at the
    circumcentre (analytic), a kink where all three pieces are active."""
    c = np.array([[0.2, 0.3], [0.8, 0.25], [0.45, 0.85]])
    a, b, d = c
    m = 2 * np.array([b - a, d - a])
    centre = np.linalg.solve(m, [b @ b - a @ a, d @ d - a @ a])

    def slots(z):
        return -np.sum((z - c) ** 2, axis=1), -2 * (z - c)

    res = slp_maximize(slots, np.array([0.9, 0.9]))
    z, value, count = res.z, res.value, res.evaluations
    assert np.allclose(z, centre, atol=1e-5)
    assert value == pytest.approx(-np.sum((centre - a) ** 2), abs=1e-9)
    assert count < 100


def test_slp_polish_never_worsens_a_design():
    problem = _random(17, 6)
    z0 = np.full(problem.d, 0.5)
    res = slp_maximize(problem.slots, z0)
    z, value = res.z, res.value
    assert value >= problem.slots(z0)[0].min()
    assert value == pytest.approx(-problem.evaluate(z).loss[0], abs=1e-12)
