"""Benchmark: the batched evaluator on the derived parts of every preset (A from the exact
Jacobian of the composed right-hand side, `droopdesign.model.linear`) against the same
evaluator on the level's hand-built parts and against the LAPACK floor (numpy's `eigvals` on
the same-size stack of A), batch 10 000, same process; and the one-time cost of composing a
preset and recovering its gain structure.

Run by hand (not in CI):  python3 benchmarks/bench_compose.py [--batch N] [--repeats R]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from droopdesign import names
from droopdesign.analysis import BatchEvaluator
from droopdesign.config import load_config, parse_config
from droopdesign.model import system_from_config
from droopdesign.model.levels import build_level
from droopdesign.model.presets import build_preset, level_preset


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _filter_config():
    """Case I with the E-PLL as the filter (three-phase chain, A0 the phase-voltage peak)."""
    text = open("configs/paper_case1.toml").read().split("[design]")[0]
    text += (
        '\n[model]\nfidelity = "dynamic_network_epll"\n'
        f'epll = {{ a0_v = {float(480 * np.sqrt(2 / 3))!r}, chain = "three_phase", filter = "epll" }}\n'
    )
    return parse_config(text, "paper_case1:filter")


def bench(batch: int, repeats: int) -> None:
    cfg1 = load_config("configs/paper_case1.toml")
    cases = [(level, cfg1) for level in names.LEVEL_NAMES]
    cases.insert(3, (names.DYNAMIC_NETWORK_EPLL, _filter_config()))
    rng = np.random.default_rng(0)
    print(f"paper case I, dispatch, batch {batch}: us/design and ratio to the eigvals floor")
    print(
        f"{'preset':30} {'m':>4} {'hand':>8} {'ratio':>6} {'derived':>8} {'ratio':>6} "
        f"{'floor':>8} {'no-A derived':>12} {'ratio':>6} {'compose+derive':>15}"
    )
    for level, cfg in cases:
        system = system_from_config(cfg)
        preset = level_preset(level, cfg)
        t0 = time.perf_counter()
        composed = build_preset(preset, cfg, system)
        t_build = time.perf_counter() - t0
        hand = build_level(level, cfg, system)
        ev_h = BatchEvaluator.prepare(hand.system, dynamic=hand)
        ev_d = BatchEvaluator.prepare(composed.system, dynamic=composed)
        n = system.n
        kp = 10 ** rng.uniform(-4, -3, (batch, n))
        kv = 10 ** rng.uniform(-4, -3, (batch, n))
        wf = rng.uniform(20, 200, (batch, n))
        stack = np.array(ev_d.evaluate(kp, kv, wf).a)
        t_h = best_of(lambda: ev_h.evaluate(kp, kv, wf), repeats)  # noqa: B023
        t_d = best_of(lambda: ev_d.evaluate(kp, kv, wf), repeats)  # noqa: B023
        t_dn = best_of(lambda: ev_d.evaluate(kp, kv, wf, return_a=False), repeats)  # noqa: B023
        t_f = best_of(lambda: np.linalg.eigvals(stack), repeats)  # noqa: B023
        us = 1e6 / batch
        print(
            f"{preset:30} {stack.shape[-1]:>4} {t_h * us:>8.2f} {t_h / t_f:>6.2f} "
            f"{t_d * us:>8.2f} {t_d / t_f:>6.2f} {t_f * us:>8.2f} {t_dn * us:>12.2f} "
            f"{t_dn / t_f:>6.2f} {t_build:>13.3f} s"
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    bench(args.batch, args.repeats)


if __name__ == "__main__":
    main()
