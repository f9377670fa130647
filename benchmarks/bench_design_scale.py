"""Benchmark: design with per-inverter kp and wf at 3, 10, 30 and 100 inverters.

Run by hand (not in CI):  python3 benchmarks/bench_design_scale.py [--quick] [--sizes 3,10,30] [--new]
                                 [--baseline DIR]
                          python3 benchmarks/bench_design_scale.py --gradients

Random dispatch networks (tests/netgen.py, seed 7 + n, the networks of bench_design.py's
growth table), per-inverter kp ∈ [2e-4, 1e-3] rad/s/W and wf ∈ [20, 300] rad/s (d = 2n),
maximum damping on the quasi-static model (random networks may hold capacitive loads, which
the dynamic level does not model yet), IPOPT with two starts. Each size runs three code paths
in this one process:

- ``old``: the guard band's gradient by forward differences (d extra eigen-decompositions per
  gradient where a mode is inside the band, `DesignProblem.finite_difference_guard`), no warm
  start, the last iterate of a stalled IPOPT start, Nelder–Mead polish (the previous path);
- ``fd``: the new path with the previous gradient code (forward-difference guard band, dense
  modal products); at ``quasi_static`` every state is a droop state, so the band is empty and
  only the products differ;
- ``new``: the analytic guard-band gradient, the shared-gain warm start, the best iterate of a
  stalled start, trust-region SLP polish (what `droopdesign design` runs).

Printed per size and path: wall time, evaluations (eigen-decompositions of designs, gradient
differences not counted), the minimum damping ratio found (guarded, as the optimizer sees
it), and the time ratio against ``new``; the paths of a size run one after another (old, fd,
new) after a warm-up run of each. ``old`` and ``fd`` run up to `OLD_LIMIT_N`
inverters (``--new``: only ``new``).

``--gradients``: one gradient evaluation (`DesignProblem.eigen_gradients`) with the previous
path (forward-difference guard band, dense modal products) and the analytic one, at
``dynamic_network`` (3, 10, 30 inverters; `min_share` set so that modes lie in the band: at
``quasi_static`` every state is a droop state, every share 1 and the band always empty) and at
``quasi_static`` (10, 30, 100: the modal products alone).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from netgen import random_network_doc, to_toml  # noqa: E402

from droopdesign.config.loader import parse_config  # noqa: E402
from droopdesign.design.ipopt import IpoptMethod  # noqa: E402
from droopdesign.design.problem import design_problem  # noqa: E402

DESIGN = (
    '\n[design]\nkp = [0.0002, 0.001]\nwf = [20.0, 300.0]\nper_inverter = ["kp", "wf"]\n'
    'fidelity = "quasi_static"\nstarts = 2\n'
)
#: The old code path is run up to this many inverters (beyond, it takes many minutes).
OLD_LIMIT_N = 30


def problem_of(n_inv: int):
    rng = np.random.default_rng(7 + n_inv)
    doc = random_network_doc(rng, "dispatch", n_inv)
    return design_problem(parse_config(to_toml(doc) + DESIGN, f"random{n_inv}"))


#: The previous session's optimizer settings (``prev``).
PREVIOUS = {"stall_window": 0, "large_slots": 6, "polish_slots": 6, "warm_screen": 2048}
PATHS = {
    "old": (
        {"warm_start": False, "keep_best": False, "slp": False, "nelder_mead": True} | PREVIOUS,
        True,
    ),
    "fd": (PREVIOUS, True),
    "prev": (PREVIOUS, False),
    "new": ({}, False),
}


def run(problem, path: str) -> tuple[float, object]:
    kw, fd = PATHS[path]
    t0, c0 = time.perf_counter(), time.process_time()
    res = IpoptMethod(**kw).solve(replace(problem, finite_difference_guard=fd))
    CPU[id(res)] = time.process_time() - c0
    return time.perf_counter() - t0, res


#: CPU seconds of each result's solve (by the result's id), printed beside its wall time.
CPU: dict[int, float] = {}


def band_problem(n_inv: int, level: str):
    """A random network at `level` (inductive loads, no line shunts, which the dynamic level
    needs), a design point z, and `min_share` set to three times the smallest share of a
    mode there, so that modes lie inside the guard band."""
    rng = np.random.default_rng(100 + n_inv)
    doc = random_network_doc(rng, "dispatch", n_inv)
    for bus in doc["buses"]:
        if "load" in bus:
            bus["load"]["q_var"] = abs(bus["load"]["q_var"])
    for line in doc["lines"]:
        line.pop("b_siemens", None)
    text = to_toml(doc) + DESIGN.replace("quasi_static", level)
    problem = design_problem(parse_config(text, f"random{n_inv}"))
    z = rng.uniform(0.2, 0.8, problem.d)
    lam, v = np.linalg.eig(problem.state_matrices(z[None])[0])
    t = np.asarray(problem.transform)
    part = np.abs((np.linalg.inv(v) @ np.linalg.inv(t)).T * (t @ v))
    share = part[np.asarray(problem.droop_states)].sum(axis=0) / part.sum(axis=0)
    share = share[np.abs(lam) > 1e-6 * np.max(np.abs(lam))]  # not the structural mode
    s = min(1.0, 3.0 * float(share.min()))
    return replace(problem, spec=replace(problem.spec, min_share=s)), z


def gradients() -> None:
    """One `DesignProblem.eigen_gradients` call, analytic against the previous path."""
    print("gradient: one eigen_gradients call (slots Jacobian), ms, best of 3")
    print(
        f"  {'level':16} {'n':>4} {'d':>4} {'m':>4} {'band':>4} {'old ms':>9} {'new ms':>9} {'old/new':>8}"
    )
    for level, sizes in (("dynamic_network", (3, 10, 30)), ("quasi_static", (10, 30, 100))):
        for n_inv in sizes:
            problem, z = band_problem(n_inv, level)
            times = {}
            for fd in (True, False):
                p = replace(problem, finite_difference_guard=fd)
                best = np.inf
                for _ in range(3):
                    t0 = time.perf_counter()
                    out = p.eigen_gradients(z)
                    best = min(best, time.perf_counter() - t0)
                times[fd] = best * 1e3
            guard = out[3]
            band = int(np.sum((guard > 0) & (guard < 1)))
            print(
                f"  {level:16} {n_inv:4d} {problem.d:4d} {problem.m:4d} {band:4d} "
                f"{times[True]:9.1f} {times[False]:9.1f} {times[True] / times[False]:8.1f}",
                flush=True,
            )


def baseline(root: Path, n_inv: int) -> None:
    """The ``new`` row of the code in `root` at `n_inv` inverters, as its own process."""
    out = subprocess.run(
        [sys.executable, str(root / "benchmarks" / "bench_design_scale.py"), "--sizes",
         str(n_inv), "--new"],
        cwd=root, capture_output=True, text=True, check=True, env=os.environ | {"PYTHONPATH": str(root)},
    ).stdout  # fmt: skip
    for line in out.splitlines()[2:]:
        print(line.replace(" new ", " base", 1), flush=True)


def main() -> None:
    warnings.simplefilter("ignore", RuntimeWarning)
    sizes = (3, 10, 30, 100)
    if "--quick" in sys.argv:
        sizes = (3, 10)
    if "--sizes" in sys.argv:
        sizes = tuple(int(x) for x in sys.argv[sys.argv.index("--sizes") + 1].split(","))
    if "--gradients" in sys.argv:
        gradients()
        return
    from droopdesign._threads import limit_blas_threads

    limit_blas_threads(1)  # as the CLI: BLAS on one thread unless the environment sets more
    print(
        f"design scale: per-inverter kp and wf, quasi-static, IPOPT 2 starts; "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}"
    )
    print(
        f"  {'n':>4} {'d':>4} {'m':>4}  {'path':5} {'s':>8} {'cpu s':>8} {'evals':>6} {'ζ':>7}"
        f" {'/new':>6}"
    )
    for path in PATHS:  # warm-up: imports, casadi's first solver build
        run(problem_of(3), path)
    for n_inv in sizes:
        problem = problem_of(n_inv)
        if "--baseline" in sys.argv:
            baseline(Path(sys.argv[sys.argv.index("--baseline") + 1]), n_inv)
        if "--new" in sys.argv:
            paths: tuple[str, ...] = ("new",)
        else:
            paths = ("old", "fd", "prev", "new") if n_inv <= OLD_LIMIT_N else ("prev", "new")
        rows = {path: run(problem, path) for path in paths}
        t_new = rows["new"][0]
        for path, (el, res) in rows.items():
            print(
                f"  {n_inv:4d} {problem.d:4d} {problem.m:4d}  {path:5} {el:8.2f} "
                f"{CPU[id(res)]:8.2f} {res.evaluations:6d} {-res.loss:7.4f} {el / t_new:6.2f}"
                f"  {res.message}",
                flush=True,
            )


if __name__ == "__main__":
    main()
