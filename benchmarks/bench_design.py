"""Benchmark: time to a design, per method, and its growth with the number of inverters.

Run by hand (not in CI):  python3 benchmarks/bench_design.py [--quick]

1. The paper's case I, the paper's slopes fixed, per-inverter wf ∈ [20, 300] rad/s, maximum
   damping on the dynamic-network model (d = 3). The reference optimum is the best of a dense
   grid (41³ points, in one batch) and of every method; for each method the time until its
   best loss is within 1e-3 of it (from its trajectory: time × evaluations-to-reach / total),
   as ratios against IPOPT, all in this one process.
2. End to end: the paper case designed and validated (phasor), as `droopdesign design` does
   it without figures (target: under 10 s).
3. Growth: random dispatch networks with 3, 10 and 30 inverters, per-inverter wf and kp bands,
   maximum damping on the quasi-static model (random networks may hold capacitive loads, which
   the dynamic level does not model yet), IPOPT with two starts.
"""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from netgen import random_network_doc, to_toml  # noqa: E402

from droopdesign.config.loader import parse_config  # noqa: E402
from droopdesign.design.base import get_method  # noqa: E402
from droopdesign.design.problem import design_problem  # noqa: E402
from droopdesign.pipeline.design import run_design  # noqa: E402

CASE = (ROOT / "configs" / "paper_case1.toml").read_text().split("[design]")[0]
DESIGN = """[design]
objective = "max_damping"
kp = 0.0005
kv = 0.0005
wf = [20.0, 300.0]
per_inverter = ["wf"]
"""


def time_to_reach(res, elapsed: float, target: float, tol: float = 1e-3) -> float:
    """Seconds until the trajectory's best loss is within `tol` of `target` (inf if never)."""
    h = np.asarray(res.history)
    hit = np.flatnonzero(h[:, 1] <= target + tol)
    if hit.size == 0:
        return float("inf")
    return elapsed * h[hit[0], 0] / max(h[-1, 0], 1.0)


def methods(quick: bool) -> None:
    cfg = parse_config(CASE + DESIGN, "paper_case1")
    problem = design_problem(cfg)
    n = 21 if quick else 41
    g = np.linspace(0, 1, n)
    z = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    t0 = time.perf_counter()
    grid = float(np.min(problem.evaluate(z).loss))
    t_grid = time.perf_counter() - t0
    runs = {}
    for name, spec in (
        ("ipopt", {}),
        ("scipy", {}),
        ("optuna tpe", {"sampler": "tpe", "trials": 400}),
        ("optuna cmaes", {"sampler": "cmaes", "trials": 400}),
    ):
        p = replace(problem, spec=replace(problem.spec, **spec))
        method = get_method(name.split()[0], "max_damping")
        t0 = time.perf_counter()
        res = method.solve(p)
        runs[name] = (res, time.perf_counter() - t0)
    ref = min(grid, *(r.loss for r, _ in runs.values()))
    print(f"paper case I, per-inverter wf, max damping (dynamic network), d = {problem.d}")
    print(f"  grid {n}^3 = {n**3} points: best ζ {-grid:.5f} in {t_grid:.2f} s")
    print(f"  reference optimum ζ {-ref:.5f}")
    base = time_to_reach(*runs["ipopt"], ref)
    print(
        f"  {'method':14} {'best ζ':>9} {'evals':>7} {'total s':>8} {'to 1e-3 s':>10} {'ratio':>7}"
    )
    for name, (res, el) in runs.items():
        t = time_to_reach(res, el, ref)
        print(
            f"  {name:14} {-res.loss:9.5f} {res.evaluations:7d} {el:8.2f} {t:10.3f} {t / base:7.2f}"
        )


def end_to_end() -> None:
    cfg = parse_config(CASE + DESIGN + 'validate = ["phasor"]\n', "paper_case1")
    best = float("inf")
    for _ in range(2):
        t0 = time.perf_counter()
        run = run_design(cfg)
        best = min(best, time.perf_counter() - t0)
    print(
        f"end to end (design + re-check + phasor validation): {best:.2f} s, status "
        f"{run.status}, ζ {-run.result.loss:.4f} (target < 10 s)"
    )


def growth(quick: bool) -> None:
    print("growth: per-inverter kp ∈ [2e-4, 1e-3] and wf ∈ [20, 300], quasi-static, IPOPT 2 starts")
    sizes = (3, 10) if quick else (3, 10, 30)
    base = None
    for n_inv in sizes:
        rng = np.random.default_rng(7 + n_inv)
        doc = random_network_doc(rng, "dispatch", n_inv)
        text = to_toml(doc) + (
            '\n[design]\nkp = [0.0002, 0.001]\nwf = [20.0, 300.0]\nper_inverter = ["kp", "wf"]\n'
            'fidelity = "quasi_static"\nstarts = 2\n'
        )
        cfg = parse_config(text, f"random{n_inv}")
        problem = design_problem(cfg)
        t0 = time.perf_counter()
        res = get_method("ipopt", "max_damping").solve(problem)
        el = time.perf_counter() - t0
        base = base or el
        print(
            f"  n = {n_inv:3d}: d = {problem.d:3d}, m = {problem.m:4d}, {el:7.2f} s "
            f"({el / base:6.1f}x), {res.evaluations} evaluations, ζ {-res.loss:.4f}"
        )


def main() -> None:
    quick = "--quick" in sys.argv
    warnings.simplefilter("ignore", RuntimeWarning)
    methods(quick)
    end_to_end()
    growth(quick)


if __name__ == "__main__":
    main()
