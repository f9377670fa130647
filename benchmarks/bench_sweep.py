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


def main() -> None:
    if len(sys.argv) == 6 and sys.argv[1] == "--one":
        points, level, how, workers = sys.argv[2:]
        wall, comp, cpu = run_once(sweep_config(int(points), level), how, int(workers))
        print(json.dumps({"wall": wall, "compute": comp, "cpu": cpu}))
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true", help="also 1e6 points")
    ap.add_argument("--workers", type=int, default=2, help="pool / cluster processes")
    ap.add_argument(
        "--fidelity",
        choices=(names.QUASI_STATIC, names.DYNAMIC_NETWORK, "both"),
        default="both",
    )
    args = ap.parse_args()
    sizes = [10_000, 100_000] + ([1_000_000] if args.full else [])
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
    )
    for level in levels:
        for n in sizes:
            base = None
            for how, label in (
                ("single", "single process"),
                ("pool", f"process pool x{w}"),
                ("dask", f"dask local x{w}"),
            ):
                wall, comp, cpu = measure(n, level, how, w)
                base = base or wall
                print(
                    f"{level:>16} {n:>9} {label:>18} {wall:>7.2f} s {n / wall:>10.0f}"
                    f" {base / wall:>9.2f}x {comp:>7.2f} s {n / comp:>10.0f}"
                    f" {cpu:>7.2f} s {n / cpu:>13.0f}",
                    flush=True,
                )
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":  # the pool's and the cluster's workers re-import this file
    main()
