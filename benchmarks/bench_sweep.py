"""Benchmark: sweep throughput, single process vs process pool vs Dask LocalCluster.

Run by hand (not in CI):  python3 benchmarks/bench_sweep.py [--full] [--workers 2]

For the paper's case I (configs/paper_case1.toml, dispatch mode) and a kp × wf grid of 1e4 and
1e5 points (and 1e6 with ``--full``), runs the whole ``sweep`` job (points, chunks, batched
eigenvalues, every eigenvalue written to Parquet, manifest) into a temporary folder, once in
this process, once on a process pool and once on a Dask LocalCluster of ``--workers``
processes, at the quasi-static level (the target: 1e6 points in under 60 s on 2 cores) and at
the dynamic-network level. Prints the wall time (pool or cluster start included), points/s,
and the ratio to the single process measured in the same run; ``compute`` leaves out the
cluster start; ``cpu`` is the CPU time of the sweep's process and its workers, so points per
CPU second measure the work independently of other load on a shared machine. Each measurement
runs in a fresh Python process (so one executor's threads or workers do not affect the next).

The floor, measured in the same run: LAPACK's eigenvalues (``numpy.linalg.eigvals``, one
thread) of the full m×m state matrices of the sweep's own points (a sample of at most
`FLOOR_SAMPLE`, scaled), in CPU seconds; ``cpu/floor`` is the sweep's CPU over it (the
overhead of everything but the eigenvalues, independent of the machine's load), ``wall/floor``
its wall time over the floor divided by the cores it used (1, or the workers): the ratio the
issue's "≤ 1.1× its 2-core floor" means, meaningful only on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from droopdesign import names
from droopdesign.config import parse_config
from droopdesign.pipeline import run_sweep

ROOT = Path(__file__).resolve().parents[1]
CASE = (ROOT / "configs" / "paper_case1.toml").read_text()
GRIDS = {10_000: (100, 100), 100_000: (250, 400), 1_000_000: (1000, 1000)}


def sweep_config(points: int, fidelity: str):
    """The paper case I with a kp × wf grid of `points` points at `fidelity`."""
    n_kp, n_wf = GRIDS[points]
    base = CASE[: CASE.index("[simulation]")]
    text = (
        base
        + f'[sweep]\nfidelity = "{fidelity}"\n\n'
        + f'[[sweep.axes]]\nparam = "kp"\nmin = 1e-4\nmax = 3e-3\npoints = {n_kp}\nspacing = "log"\n\n'
        + f'[[sweep.axes]]\nparam = "wf"\nmin = 10.0\nmax = 500.0\npoints = {n_wf}\nspacing = "log"\n'
    )
    return parse_config(text, f"paper_case1 + {n_kp}x{n_wf} grid")


def _cpu_s() -> float:
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        r = resource.getrusage(who)
        total += r.ru_utime + r.ru_stime
    return total


def run_once(config, how: str, workers: int) -> tuple[float, float, float]:
    """(wall s, compute s, cpu s) of one sweep into a fresh temporary folder."""
    out = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    try:
        kw = {"workers": 1} if how == "single" else {"workers": workers}
        if how == "dask":
            kw = {"dask_local": workers}
        c0, t0 = _cpu_s(), time.perf_counter()
        run = run_sweep(config, out, **kw)
        wall = time.perf_counter() - t0
        assert run.computed_points == config.sweep.total_points
        return wall, run.compute_s, _cpu_s() - c0
    finally:
        shutil.rmtree(out, ignore_errors=True)


def measure(points: int, level: str, how: str, workers: int) -> tuple[float, float, float]:
    """`run_once` in a fresh Python process."""
    cmd = [sys.executable, __file__, "--one", str(points), level, how, str(workers)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    r = json.loads(out.strip().splitlines()[-1])
    return r["wall"], r["compute"], r["cpu"]


#: The most points whose state matrices the floor is measured on (a sample of the sweep's).
FLOOR_SAMPLE = 50_000


def floor_cpu(points: int, level: str) -> tuple[float, int]:
    """(CPU s, matrix size m) of LAPACK's eigenvalues (``numpy.linalg.eigvals``, one thread)
    of the m×m state matrices of the sweep's points: the floor of the sweep's work. Measured on
    every k-th point (at most `FLOOR_SAMPLE`), scaled to all of them."""
    import numpy as np

    from droopdesign._threads import limit_blas_threads
    from droopdesign.pipeline.sweep.plan import plan_sweep
    from droopdesign.pipeline.sweep.points import gains_at, prepare_evaluator
    from droopdesign.pipeline.sweep.sampling import PointSampler

    limit_blas_threads(1)
    plan = plan_sweep(sweep_config(points, level))
    step = max(1, points // FLOOR_SAMPLE)
    vals = PointSampler(plan).values(0, points)[::step]
    ev = prepare_evaluator(plan.config, level)
    cols = list(range(len(plan.axes)))
    stacks = []
    for lo in range(0, vals.shape[0], 10_000):
        kp, kv, wf = gains_at(plan.config, plan.axes, vals[lo : lo + 10_000], cols)
        stacks.append(np.ascontiguousarray(ev.evaluate(kp, kv, wf, return_a=True).a))
    c0 = time.process_time()
    for a in stacks:
        np.linalg.eigvals(a)
    cpu = time.process_time() - c0
    return cpu * points / vals.shape[0], stacks[0].shape[-1]


def main() -> None:
    if len(sys.argv) == 4 and sys.argv[1] == "--floor":
        cpu, m = floor_cpu(int(sys.argv[2]), sys.argv[3])
        print(json.dumps({"cpu": cpu, "m": m}))
        return
    if len(sys.argv) == 6 and sys.argv[1] == "--one":
        points, level, how, workers = sys.argv[2:]
        wall, comp, cpu = run_once(sweep_config(int(points), level), how, int(workers))
        print(json.dumps({"wall": wall, "compute": comp, "cpu": cpu}))
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true", help="also 1e6 points")
    ap.add_argument("--workers", type=int, default=2, help="pool / cluster processes")
    ap.add_argument("--no-dask", action="store_true", help="leave out the Dask LocalCluster")
    ap.add_argument("--sizes", help="comma-separated point counts (10000, 100000, 1000000)")
    ap.add_argument(
        "--fidelity",
        choices=(names.QUASI_STATIC, names.DYNAMIC_NETWORK, "both"),
        default="both",
    )
    args = ap.parse_args()
    sizes = [10_000, 100_000] + ([1_000_000] if args.full else [])
    if args.sizes:
        sizes = [int(x) for x in args.sizes.split(",")]
    both = [names.QUASI_STATIC, names.DYNAMIC_NETWORK]
    levels = both if args.fidelity == "both" else [args.fidelity]
    w = args.workers
    print(
        f"paper case I, kp x wf grid, every eigenvalue stored; {os.cpu_count()} CPUs seen, "
        f"{w} pool / cluster workers; load average {os.getloadavg()[0]:.1f} at start"
    )
    print(
        f"{'level':>16} {'points':>9} {'executor':>18} {'wall':>9} {'points/s':>10}"
        f" {'vs single':>10} {'compute':>9} {'points/s':>10} {'cpu':>9} {'points/cpu-s':>13}"
        f" {'cpu/floor':>10} {'wall/floor':>11}"
    )
    executors = [("single", "single process"), ("pool", f"process pool x{w}")]
    executors += [] if args.no_dask else [("dask", f"dask local x{w}")]
    for level in levels:
        for n in sizes:
            base = None
            out = subprocess.run(
                [sys.executable, __file__, "--floor", str(n), level],
                capture_output=True,
                text=True,
                check=True,
            ).stdout
            floor = json.loads(out.strip().splitlines()[-1])
            print(
                f"{level:>16} {n:>9} {'eigvals floor':>18}  {floor['m']}x{floor['m']} A,"
                f" {floor['cpu']:.2f} CPU s; {w}-core floor {floor['cpu'] / w:.2f} s",
                flush=True,
            )
            for how, label in executors:
                wall, comp, cpu = measure(n, level, how, w)
                base = base or wall
                cores = 1 if how == "single" else w
                print(
                    f"{level:>16} {n:>9} {label:>18} {wall:>7.2f} s {n / wall:>10.0f}"
                    f" {base / wall:>9.2f}x {comp:>7.2f} s {n / comp:>10.0f}"
                    f" {cpu:>7.2f} s {n / cpu:>13.0f} {cpu / floor['cpu']:>9.2f}x"
                    f" {wall / (floor['cpu'] / cores):>10.2f}x",
                    flush=True,
                )
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":  # the pool's and the cluster's workers re-import this file
    main()
