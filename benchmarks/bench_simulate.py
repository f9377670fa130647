"""Benchmark: wall time of the paper's 1 s scenario per simulation backend, in one process.

Run by hand (not in CI):  python3 benchmarks/bench_simulate.py

Ratios are against the scipy phasor run (solve_ivp DOP853) at the same tolerances.
"""

from __future__ import annotations

import dataclasses
import time

from droopdesign.config import load_config
from droopdesign.model import operating_point, system_from_config
from droopdesign.simulate import get_simulator


def best_of(fn, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    cfg = load_config("configs/paper_case1.toml")
    system = system_from_config(cfg)
    op = operating_point(system)
    runs = [  # (backend, solver, measurement, phasor fidelity)
        ("phasor", "scipy", "lowpass", "quasi_static"),
        ("phasor", "cvodes", "lowpass", "quasi_static"),
        ("phasor", "scipy", "lowpass", "dynamic_network"),
        ("phasor", "cvodes", "lowpass", "dynamic_network"),
        ("emt", "cvodes", "lowpass", "dynamic_network"),
        ("emt", "cvodes", "epll", "dynamic_network"),
        ("emt", "scipy", "lowpass", "dynamic_network"),
    ]
    for rtol, atol in ((1e-6, 1e-6), (1e-8, 1e-6), (1e-10, 1e-8)):
        print(
            f"\npaper case I, 1 s, steps at 0.5 s, rtol {rtol:g}, atol {atol:g}, output every 0.1 ms"
        )
        base = None
        for backend, solver, meas, fid in runs:
            sc = dataclasses.replace(
                cfg.simulation,
                backend=backend,
                solver=solver,
                measurement=meas,
                fidelity=fid,
                rtol=rtol,
                atol=atol,
            )
            try:
                sim = get_simulator(backend, solver)
                res = sim.run(cfg, system, op, sc)
            except Exception as exc:  # noqa: BLE001 - a benchmark reports what is missing
                print(f"  {backend}/{solver} ({meas}): not available ({type(exc).__name__}: {exc})")
                continue
            t = best_of(
                lambda sim=sim, sc=sc: sim.run(cfg, system, op, sc), 3 if backend == "phasor" else 1
            )
            base = base or t
            print(
                f"  {backend}/{solver:6s} ({meas:7s}, {fid:15s}): {t:8.3f} s   "
                f"{t / base:7.3f}x quasi-static scipy phasor   status {res.status}"
            )


if __name__ == "__main__":
    main()
