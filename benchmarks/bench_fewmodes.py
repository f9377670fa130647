"""Benchmark: the few-modes search against its floor, and where dense LAPACK stops being faster.

Run by hand (not in CI):
    python3 benchmarks/bench_fewmodes.py [--floor] [--crossover] [--sizes 300,1000,3000]
                                         [--kp 1e-4] [--kerber]

1. ``--floor``: on the dynamic_network level of `tests/scalegen.py`'s radial feeders, A as the
   analysis builds it (above ``[model] dense_max_states``: the descriptor pencil), the
   certified search (`droopdesign.analysis.fewmodes.rightmost_modes`: right and left vectors,
   the certificate) against `scipy.sparse.linalg.eigs` in shift-invert mode on the same
   operator in this process (the same shifted solve, at σ₀ = 0.5 1/s, the same number of
   modes, right vectors only, no certificate): CPU seconds, solves, and their ratio.
2. ``--crossover``: the level's modes by the few-modes path and by the dense decomposition
   (`droopdesign.analysis.levels.model_modes` both ways) at sizes around the default
   ``dense_max_states``, with one BLAS thread and with two: CPU and wall seconds.
3. ``--kerber``: the same for pandapower's Kerber Vorstadtnetz Kabel 1 (imported through
   droopdesign's importer, its external grid the one inverter): a stiff network.

Each table starts with the machine's load average (``os.getloadavg``): compare ratios, not
seconds, across runs.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests"), str(ROOT / "benchmarks")]

from scalegen import radial_feeder  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from droopdesign import names  # noqa: E402
from droopdesign.analysis.fewmodes import rightmost_modes  # noqa: E402
from droopdesign.analysis.levels import FewModesSpec, model_modes  # noqa: E402
from droopdesign.config.loader import parse_config  # noqa: E402
from droopdesign.model import system_from_config  # noqa: E402
from droopdesign.model.descriptor import Descriptor  # noqa: E402
from droopdesign.model.levels import build_level  # noqa: E402

SIGMA = 0.5


def load() -> str:
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def feeder(n: int, kp: float | None):
    """(model, A) of the dynamic_network level of the n-inverter feeder, built as the
    analysis builds it above the dense threshold."""
    text = radial_feeder(n)
    if kp is not None:
        text = text.replace("kp = 0.0005", f"kp = {kp!r}")
    config = parse_config(text)
    config = replace(config, model=replace(config.model, dense_max_states=10))
    model = build_level(names.DYNAMIC_NETWORK, config, system_from_config(config), sparse=True)
    return model, model.state_matrix()


def eigs_floor(a, k: int) -> tuple[float, int]:
    """(CPU s, solves) of `eigs` in shift-invert mode at σ₀ on A's own shifted solve."""
    m = a.shape[0]
    c0 = time.process_time()
    if isinstance(a, Descriptor):
        solve = a.shifted(SIGMA)
    else:
        lu = scipy.sparse.linalg.splu(
            scipy.sparse.csc_matrix(a - SIGMA * scipy.sparse.identity(m, format="csc"))
        )
        solve = lu.solve
    count = [0]

    def matvec(x: np.ndarray) -> np.ndarray:
        count[0] += 1
        return solve(x)

    op = scipy.sparse.linalg.LinearOperator((m, m), matvec=matvec, dtype=float)
    v0 = np.random.default_rng(0).standard_normal(m)
    scipy.sparse.linalg.eigs(op, k=min(k, m - 2), which="LM", v0=v0)
    return time.process_time() - c0, count[0]


def floor(sizes: list[int], kps: list[float | None]) -> None:
    print(f"\nthe certified search against eigs (shift-invert at σ₀ = {SIGMA}), {load()}")
    print(
        f"{'n':>5} {'kp':>7} {'states':>7} {'q':>6} {'modes':>5} {'certified':>10} "
        f"{'ours s':>7} {'solves':>7} {'eigs s':>7} {'solves':>7} {'ratio s':>7} {'ratio n':>7}"
    )
    for n in sizes:
        for kp in kps:
            model, a = feeder(n, kp)
            c0 = time.process_time()
            fm = rightmost_modes(a, 60, structural=model.structural_vector())
            ours = time.process_time() - c0
            k = int(np.asarray(fm.eigenvalues).size)
            t_eigs, n_eigs = eigs_floor(a, k)
            q = a.algebraic if isinstance(a, Descriptor) else 0
            print(
                f"{n:>5} {kp or 5e-4:>7.0e} {a.shape[0]:>7} {q:>6} {k:>5} "
                f"{fm.certified_re:>10.4g} {ours:>7.2f} {fm.solves:>7} {t_eigs:>7.3f} "
                f"{n_eigs:>7} {ours / t_eigs:>7.1f} {fm.solves / n_eigs:>7.1f}",
                flush=True,
            )


def _both_ways(model, a, threads: int) -> tuple[float, float, float, float]:
    """(few CPU, few wall, dense CPU, dense wall) of the level's modes at `threads`."""
    with threadpool_limits(threads, user_api="blas"):
        c0, w0 = time.process_time(), time.perf_counter()
        model_modes(model, a, FewModesSpec(10, 60, 64.0))
        c1, w1 = time.process_time(), time.perf_counter()
        model_modes(model, a, None)
        c2, w2 = time.process_time(), time.perf_counter()
    return c1 - c0, w1 - w0, c2 - c1, w2 - w1


def crossover(sizes: list[int], kps: list[float | None], kerber: bool) -> None:
    print(f"\nfew modes against the dense decomposition (CPU / wall s), {load()}")
    print(
        f"{'network':>16} {'states':>7} {'1 thread: few':>16} {'dense':>13} "
        f"{'2 threads: few':>16} {'dense':>13}"
    )
    cases = [(f"feeder {n} kp {kp or 5e-4:.0e}", *feeder(n, kp)) for n in sizes for kp in kps]
    if kerber:
        cases.append(("kerber v. kabel 1", *kerber_level()))
    for name, model, a in cases:
        row = [*_both_ways(model, a, 1), *_both_ways(model, a, 2)]
        cells = [f"{row[i]:.2f} / {row[i + 1]:.2f}" for i in range(0, 8, 2)]
        print(
            f"{name:>16} {a.shape[0]:>7} {cells[0]:>16} {cells[1]:>13} {cells[2]:>16} "
            f"{cells[3]:>13}",
            flush=True,
        )


def kerber_level():
    """(model, A) of Kerber Vorstadtnetz Kabel 1's dynamic_network level (sparse build)."""
    import pandapower as pp
    import pandapower.networks as pn

    from droopdesign.config import build_config
    from droopdesign.io import toml
    from droopdesign.io.netimport import ImportOptions, import_network, render

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "kerber_v1.json"
        pp.to_json(pn.create_kerber_vorstadtnetz_kabel_1(), str(path))
        result = import_network(str(path), ImportOptions(ext_grid="inverter"))
    config = build_config(toml.loads(render(result, "bench")), "kerber_v1")
    config = replace(config, model=replace(config.model, dense_max_states=10))
    model = build_level(names.DYNAMIC_NETWORK, config, system_from_config(config), sparse=True)
    return model, model.state_matrix()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--floor", action="store_true")
    p.add_argument("--crossover", action="store_true")
    p.add_argument("--kerber", action="store_true")
    p.add_argument("--sizes", default=None)
    p.add_argument("--kp", type=float, default=None, help="only this kp (default: 5e-4 and 1e-4)")
    args = p.parse_args()
    kps = [args.kp] if args.kp is not None else [None, 1e-4]
    if args.floor or not (args.crossover or args.kerber):
        sizes = [int(s) for s in (args.sizes or "300,1000,3000").split(",")]
        floor(sizes, kps)
    if args.crossover or args.kerber:
        sizes = [int(s) for s in (args.sizes or "70,100,130,170,200,260").split(",")]
        crossover(sizes if args.crossover else [], kps, args.kerber)


if __name__ == "__main__":
    main()
