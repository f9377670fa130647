"""Benchmark: wall time and accuracy of the paper's 1 s scenario per simulation backend.

Run by hand (not in CI):  OPENBLAS_NUM_THREADS=1 python3 benchmarks/bench_simulate.py

The scenario is configs/paper_case1.toml [simulation] (1 s, set-point steps at 0.5 s, output every
0.1 ms, 10 001 points). For every tolerance level each backend runs with the same rtol/atol; the
baseline is the scipy phasor run (solve_ivp DOP853), and "speed-up" is its time over the run's.
Every run is also compared with a very tight reference run of the same model ("error": the largest
|y − y_ref| over all outputs and times, over that output's range), so equal tolerance and equal
accuracy can both be read off the table. All runs of a level are timed in one process, best of
several repeats, the repeats of the phasor runs interleaved so that a load spike on the shared
machine hits all of them alike.

``phasor/cvodes built`` is a simulator without an `IntegratorCache` (every run builds the casadi
expression and the CVODES integrator, as a single `droopdesign simulate` does);
``phasor/cvodes cached`` one with a cache kept across runs (every later run on that network,
other gains and set-points included, as in a sweep).

The table is printed and written to results/benchmarks/simulate.md.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

import casadi
import numpy as np
import scipy

import droopdesign.simulate.composed_phasor as qs_mod
import droopdesign.simulate.integrate as integrate_mod
import droopdesign.simulate.phasor as phasor_mod
from droopdesign.config import load_config
from droopdesign.model import operating_point, system_from_config
from droopdesign.simulate import get_simulator

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "benchmarks" / "simulate.md"

#: (rtol, atol) levels; the middle one is the paper config's.
LEVELS = ((1e-6, 1e-6), (1e-8, 1e-6), (1e-10, 1e-8), (1e-12, 1e-11))
#: The slow EMT runs are left out at the tightest level.
EMT_LEVELS = LEVELS[:3]
#: The reference runs: (backend, solver, measurement, fidelity) -> (rtol, atol).
REFERENCES = {
    ("phasor", "lowpass", "quasi_static"): ("scipy", 1e-13, 1e-12),
    ("phasor", "lowpass", "dynamic_network"): ("cvodes", 1e-13, 1e-12),
    ("emt", "lowpass", "dynamic_network"): ("cvodes", 1e-12, 1e-10),
    ("emt", "epll", "dynamic_network"): ("cvodes", 1e-12, 1e-10),
}
#: (label, backend, solver, measurement, fidelity, repeats)
RUNS = (
    ("phasor/scipy", "phasor", "scipy", "lowpass", "quasi_static", 11),
    ("phasor/cvodes built", "phasor", "cvodes", "lowpass", "quasi_static", 11),
    ("phasor/cvodes cached", "phasor", "cvodes", "lowpass", "quasi_static", 11),
    ("phasor-dyn/scipy", "phasor", "scipy", "lowpass", "dynamic_network", 3),
    ("phasor-dyn/cvodes", "phasor", "cvodes", "lowpass", "dynamic_network", 3),
    ("emt/cvodes lowpass", "emt", "cvodes", "lowpass", "dynamic_network", 1),
    ("emt/cvodes epll", "emt", "cvodes", "epll", "dynamic_network", 1),
    ("emt/scipy lowpass", "emt", "scipy", "lowpass", "dynamic_network", 1),
)


def rel_error(res, ref) -> float:
    """Largest |y − y_ref| / range(y_ref) over the outputs both runs have (the test's measure)."""
    worst = 0.0
    for name, r in ref.outputs.items():
        if name not in res.outputs or res.t_s.shape != ref.t_s.shape:
            continue
        span = max(np.ptp(r), 1e-9 * np.max(np.abs(r)))
        worst = max(worst, float(np.max(np.abs(res.outputs[name] - r)) / span))
    return worst


@contextmanager
def phasor_probe(cvodes_stats: bool = False):
    """Time the integration loop's solver calls (CVODES pieces, scipy segment steppers) and
    count the scipy RHS
    calls of the quasi-static model; with `cvodes_stats`, also count the CVODES steps (each
    call's own statistics)."""
    stats = {"t_integrate": 0.0, "rhs_calls": 0, "cv_steps": 0, "cv_rhs": 0, "cv_lsetups": 0}
    orig_piece, orig_advance = integrate_mod._cvodes_piece, integrate_mod._ScipySegment.advance
    orig_rhs, orig_call = qs_mod._numpy_rhs, integrate_mod.call_integrator

    def timing(fn):
        def wrapped(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                stats["t_integrate"] += time.perf_counter() - t0

        return wrapped

    def rhs(*args, **kwargs):
        stats["rhs_calls"] += 1
        return orig_rhs(*args, **kwargs)

    def call(f, x0, p, n_out, counts=None):
        st = {} if counts is None else counts
        out = orig_call(f, x0, p, n_out, st)  # the call's own statistics
        if cvodes_stats:
            stats["cv_steps"] += st["nsteps"]
            stats["cv_rhs"] += st["nfevals"]
            stats["cv_lsetups"] += st["nlinsetups"]
        return out

    integrate_mod._cvodes_piece = timing(orig_piece)
    integrate_mod._ScipySegment.advance = timing(orig_advance)
    qs_mod._numpy_rhs, integrate_mod.call_integrator = rhs, call
    try:
        yield stats
    finally:
        integrate_mod._cvodes_piece, integrate_mod._ScipySegment.advance = orig_piece, orig_advance
        qs_mod._numpy_rhs, integrate_mod.call_integrator = orig_rhs, orig_call


def cvodes_output_cost(system, op, cfg, sc) -> float:
    """Seconds CVODES spends on the output grid: the integrators of the run's pieces on their
    grid minus the same integration with only the piece's end point as output."""
    grid = integrate_mod.output_grid(sc)
    problem = qs_mod.composed_problem(cfg, system, op, sc)
    total, x = 0.0, np.asarray(problem.x0)
    for seg, model in zip(problem.segments, problem.models, strict=True):
        for t0, t1 in integrate_mod._pieces(seg, problem.cvodes_piece_s):
            rel = np.round(integrate_mod.segment_times(grid, t0, t1) - t0, 12)
            cost = []
            for r in (rel, rel[-1:]):
                f, _ = integrate_mod._cvodes(
                    problem.name, model, r, sc, integrate_mod.IntegratorCache()
                )
                best = np.inf
                for _ in range(7):
                    t_start = time.perf_counter()
                    xs = integrate_mod.call_integrator(f, x, model.params, r.size)
                    best = min(best, time.perf_counter() - t_start)
                cost.append(best)
            total += cost[0] - cost[1]
            x = xs[-1]
    return total


def timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    cfg = load_config(ROOT / "configs" / "paper_case1.toml")
    system = system_from_config(cfg)
    op = operating_point(system)

    def scenario(backend, solver, meas, fid, rtol, atol):
        return dataclasses.replace(
            cfg.simulation,
            backend=backend,
            solver=solver,
            measurement=meas,
            fidelity=fid,
            rtol=rtol,
            atol=atol,
        )

    kept = integrate_mod.IntegratorCache()  # the "cached" runs' integrators, across runs

    def run(backend, solver, meas, fid, rtol, atol, cache=None):
        if cache is not None:
            sim = phasor_mod.PhasorSimulator(solver, cache=cache)
        else:
            sim = get_simulator(backend, solver)
        return sim.run(cfg, system, op, scenario(backend, solver, meas, fid, rtol, atol))

    refs, ref_t = {}, {}
    for (backend, meas, fid), (solver, rtol, atol) in REFERENCES.items():
        t0 = time.perf_counter()
        refs[backend, meas, fid] = run(backend, solver, meas, fid, rtol, atol)
        ref_t[backend, meas, fid] = time.perf_counter() - t0
    ref_check = rel_error(
        run("phasor", "cvodes", "lowpass", "quasi_static", 1e-13, 1e-12),
        refs["phasor", "lowpass", "quasi_static"],
    )

    lines = []
    for rtol, atol in LEVELS:
        rows = []
        times: dict[str, float] = {}
        results = {}
        # the phasor runs: repeats interleaved round-robin, best of each
        ph_runs = [r for r in RUNS if r[1] == "phasor"]

        def cache_of(label):
            return kept if label.endswith("cached") else None

        for label, backend, solver, meas, fid, _ in ph_runs:
            # warm-up, and the result
            results[label] = run(backend, solver, meas, fid, rtol, atol, cache_of(label))
        for rep in range(max(r[5] for r in ph_runs)):
            for label, backend, solver, meas, fid, repeats in ph_runs:
                if rep >= repeats:
                    continue
                args = (backend, solver, meas, fid, rtol, atol, cache_of(label))
                t = timed(lambda a=args: run(*a))
                times[label] = min(times.get(label, np.inf), t)
        if (rtol, atol) in EMT_LEVELS:
            for label, backend, solver, meas, fid, _ in RUNS:
                if backend != "emt":
                    continue
                try:
                    t0 = time.perf_counter()
                    results[label] = run(backend, solver, meas, fid, rtol, atol)
                    times[label] = time.perf_counter() - t0
                except Exception as exc:  # noqa: BLE001 - a benchmark reports what is missing
                    print(f"  {label}: not available ({type(exc).__name__}: {exc})")
        base = times["phasor/scipy"]
        for label, backend, _solver, meas, fid, _ in RUNS:
            if label not in times:
                continue
            res = results[label]
            err = rel_error(res, refs[backend, meas, fid])
            rows.append((label, times[label], base / times[label], err, res.status))
        # where the phasor time goes (separate runs with probes, integrator cached)
        probe = {}
        for solver in ("scipy", "cvodes"):
            for _ in range(5):
                with phasor_probe() as st:
                    t0 = time.perf_counter()
                    run("phasor", solver, "lowpass", "quasi_static", rtol, atol, kept)
                    st["t_total"] = time.perf_counter() - t0
                if solver not in probe or st["t_total"] < probe[solver]["t_total"]:
                    probe[solver] = st
        with phasor_probe(cvodes_stats=True) as cv_counts:
            run("phasor", "cvodes", "lowpass", "quasi_static", rtol, atol, kept)
        t_points = cvodes_output_cost(
            system, op, cfg, scenario("phasor", "cvodes", "lowpass", "quasi_static", rtol, atol)
        )
        head = (
            f"rtol {rtol:g}, atol {atol:g}  (baseline phasor/scipy: {base * 1e3:.1f} ms)\n"
            f"  {'run':22s} {'time':>10s} {'speed-up':>9s} {'error/range':>12s}  status"
        )
        body = [
            f"  {label:22s} {t * 1e3:8.1f} ms {x:8.2f}x {e:12.1e}  {status}"
            for label, t, x, e, status in rows
        ]
        sp, cv = probe["scipy"], probe["cvodes"]
        t_sp, t_cv = sp["t_integrate"] * 1e3, cv["t_integrate"] * 1e3
        body.append(
            f"  phasor/scipy : {t_sp:.1f} of {sp['t_total'] * 1e3:.1f} ms integrating: "
            f"{sp['rhs_calls']} RHS calls (≈{sp['rhs_calls'] / 15:.0f} DOP853 steps at 12 + 3 "
            f"dense-output calls), {t_sp * 1e3 / max(sp['rhs_calls'], 1):.0f} µs per call"
        )
        body.append(
            f"  phasor/cvodes: {t_cv:.1f} of {cv['t_total'] * 1e3:.1f} ms integrating: "
            f"{cv_counts['cv_steps']} steps, {cv_counts['cv_rhs']} RHS calls, "
            f"{cv_counts['cv_lsetups']} Jacobian setups; {t_points * 1e3:.1f} ms of it "
            f"the 10 001 output points ({t_points * 1e9 / 10001:.0f} ns each)"
        )
        block = head + "\n" + "\n".join(body)
        print(block, flush=True)
        lines.append(block)

    md = [
        "# Simulation benchmark (benchmarks/bench_simulate.py)",
        "",
        f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()} with {os.cpu_count()} cores "
        "shared with other jobs (OPENBLAS_NUM_THREADS="
        f"{os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}); python {platform.python_version()}, "
        f"casadi {casadi.__version__}, scipy {scipy.__version__}, numpy {np.__version__}. "
        "One process; absolute times are noisy, the ratios within a level less so.",
        "",
        "Paper case I (configs/paper_case1.toml): 1 s, +10 % P of DG2 and +10 % Q of DG3 at 0.5 s,",
        "output every 0.1 ms (10 001 points), started from the computed equilibrium.",
        "Same rtol/atol for every run of a level; speed-up = time of phasor/scipy (DOP853) / time.",
        "error/range: max over outputs and times of |y − y_ref| / range(y_ref) against a tight",
        "reference of the same model: "
        + "; ".join(
            f"{b} {m} {f}: {s} rtol {r:g} atol {a:g} ({ref_t[b, m, f]:.2f} s)"
            for (b, m, f), (s, r, a) in REFERENCES.items()
        )
        + f". The quasi-static reference and cvodes at the same tolerance differ by {ref_check:.1e}.",
        "",
        "```",
        *lines,
        "```",
        "",
        "- `phasor/cvodes built`: the first run on a network (casadi SX expression, CVODES",
        "  integrator and its memory, then the run); `cached`: every later run on that network in the",
        "  process, whatever the gains, set-points and operating point (they are CVODES parameters).",
        "- Why the quasi-static casadi run is not 10x the scipy one at rtol >= 1e-10 (the two probe",
        "  lines of each level): the response is smooth, so DOP853 (8th order) needs only a few dozen",
        "  steps, and the scipy run's cost is its RHS calls, each a numpy evaluation of tens of µs.",
        "  CVODES needs 2-3x fewer RHS calls, in C, but its run has a floor that does not shrink with",
        "  the tolerance: CVODES returns the 10 001 output points one CVode call each (interpolated",
        "  from its Nordsieck history, ~150 ns each, ~1.5 ms), plus ~150-300 steps (~5-8 µs each with",
        "  the Newton/Jacobian work), plus ~1.5 ms of Python that both runs share (outputs, the frozen",
        "  result arrays, bookkeeping). 10x would need the whole cached casadi run in about 2 ms at",
        "  rtol 1e-8, less than the output interpolation and the shared Python together. The gap",
        "  closes as the tolerance tightens (DOP853's RHS calls grow faster than CVODES' steps).",
        "- error/range divides by each output's range over the run, so signals that barely move",
        "  dominate it (DG1's voltage moves by 0.07 V; in the dynamic-network runs the loads' Q moves",
        "  by under 1 var out of 6 kvar, which is why phasor-dyn/scipy at rtol 1e-6 shows errors",
        "  above 1: a few var of noise before the step). Equal tolerance is not equal accuracy: at",
        "  the paper's rtol 1e-8, atol 1e-6 casadi EMT is 30x less accurate than scipy EMT.",
        "",
    ]
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("\n".join(md), encoding="utf-8")
    print(f"\nwritten {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
