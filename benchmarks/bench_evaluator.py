"""Benchmark: batched A + eigenvalues against the LAPACK floor, and `analyze` on large networks.

Run by hand (not in CI):  python3 benchmarks/bench_evaluator.py [--quick]

Prints, for the paper's case I, the cost per design of `evaluate_batch` (A and its eigenvalues)
at several batch sizes next to numpy's `eigvals` alone on the same pre-built (batch, 9, 9)
stack, measured in the same process, and their ratio; then the wall time of a full `analyze`
(operating point, A, eigenvectors, participation, sensitivities) on synthetic networks.
With ``--counted`` (also part of every run): the cost of the counted-mode margins
(``count_min_share``: eigenvectors, left vectors and participation) against the all-mode
evaluation, batch 10 000 at the dynamic-network level of case I, in the same process.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from droopdesign.analysis import BatchEvaluator, evaluate_batch
from droopdesign.config import load_config, parse_config
from droopdesign.model import operating_point, system_from_config
from droopdesign.pipeline import run_analysis


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def synthetic_config(n_inv: int, seed: int = 0, model: str = "") -> str:
    """A meshed feeder: n_inv inverter buses with loads, n_inv // 3 load-only buses."""
    rng = np.random.default_rng(seed)
    nb = n_inv + n_inv // 3
    lines = [(int(rng.integers(0, k)), k) for k in range(1, nb)]
    lines += [tuple(int(v) for v in rng.choice(nb, 2, replace=False)) for _ in range(nb // 4)]
    out = [
        '[system]\nname = "synthetic"\nfrequency_hz = 60.0\nvoltage_v = 480.0',
        "[droop]\nkp = 0.0005\nkv = 0.0005\nwf = 75.4",
        '[operating_point]\nmode = "dispatch"',
    ]
    if model:
        out.append(f"[model]\n{model}")
    for k in range(nb):
        out.append(
            f'[[buses]]\nname = "b{k}"\nload = {{ p_w = {rng.uniform(2e3, 1.2e4):.1f}, q_var = {rng.uniform(5e2, 5e3):.1f} }}'
        )
    for a, b in lines:
        out.append(
            f'[[lines]]\nfrom = "b{a}"\nto = "b{b}"\nr_ohm = {rng.uniform(0.1, 1.0):.3f}\nx_ohm = {rng.uniform(0.3, 3.0):.3f}'
        )
    # dispatch: each inverter supplies its own load plus a share of the load-only buses
    cfg = parse_config(
        "\n\n".join(out)
        + "\n\n"
        + "\n\n".join(
            f'[[inverters]]\nname = "G{k}"\nbus = "b{k}"\np_w = 0.0\nq_var = 0.0'
            for k in range(n_inv)
        )
    )
    net = system_from_config(cfg).network
    v = 480.0 * np.exp(1j * rng.uniform(-0.01, 0.01, n_inv)) * rng.uniform(0.99, 1.01, n_inv)
    s = v * np.conj(net.y_reduced @ v)
    invs = [
        f'[[inverters]]\nname = "G{k}"\nbus = "b{k}"\np_w = {s[k].real:.6f}\nq_var = {s[k].imag:.6f}'
        for k in range(n_inv)
    ]
    return "\n\n".join(out + invs) + "\n"


def bench_batch(sizes: list[int]) -> None:
    system = system_from_config(load_config("configs/paper_case1.toml"))
    op = operating_point(system)
    rng = np.random.default_rng(0)
    ev = BatchEvaluator.prepare(system, op)
    print("Paper case I (dispatch), A + eigenvalues per design vs LAPACK eigvals floor (9x9)")
    print("(evaluate: a prepared BatchEvaluator; no A: eigenvalues only)")
    print(
        f"{'batch':>8} {'evaluate':>16} {'eigvals floor':>15} {'ratio':>7} {'no A':>9} {'ratio':>7}"
    )
    for b in sizes:
        kp = 10 ** rng.uniform(-4, -3, (b, 3))
        kv = 10 ** rng.uniform(-4, -3, (b, 3))
        wf = rng.uniform(20, 200, (b, 3))
        stack = np.array(evaluate_batch(system, kp, kv, wf, op=op).a)
        reps = max(3, min(50, 200_000 // (b * 10) + 1))
        t_full = best_of(lambda: ev.evaluate(kp, kv, wf), reps)  # noqa: B023
        t_noa = best_of(lambda: ev.evaluate(kp, kv, wf, return_a=False), reps)  # noqa: B023
        t_floor = best_of(lambda: np.linalg.eigvals(stack), reps)  # noqa: B023
        us = 1e6 / b
        print(
            f"{b:>8} {t_full * us:>13.2f} us {t_floor * us:>12.2f} us {t_full / t_floor:>7.2f}"
            f" {t_noa * us:>6.2f} us {t_noa / t_floor:>7.2f}"
        )
    from droopdesign.model.dynamic import build_dynamic_model
    from droopdesign.model.dynamic_epll import build_epll_model

    cfg1 = load_config("configs/paper_case1.toml")
    levels = [
        ("dynamic_network level", build_dynamic_model(cfg1, system)),
        ("dynamic_network_epll level, harmonics 0", build_epll_model(cfg1, system, harmonics=0)),
        ("dynamic_network_epll level, harmonics 1", build_epll_model(cfg1, system, harmonics=1)),
    ]
    for label, model in levels:
        ev_dyn = BatchEvaluator.prepare(system, dynamic=model)
        m = ev_dyn.affine.basis.shape[-1]
        b = 10_000
        kp = 10 ** rng.uniform(-4, -3, (b, 3))
        kv = 10 ** rng.uniform(-4, -3, (b, 3))
        wf = rng.uniform(20, 200, (b, 3))
        stack = np.array(ev_dyn.evaluate(kp, kv, wf).a)
        t_dyn = best_of(lambda: ev_dyn.evaluate(kp, kv, wf), 3)  # noqa: B023
        t_noa = best_of(lambda: ev_dyn.evaluate(kp, kv, wf, return_a=False), 3)  # noqa: B023
        t_floor = best_of(lambda: np.linalg.eigvals(stack), 3)  # noqa: B023
        print(
            f"{label} ({m}x{m}), batch {b}: {t_dyn * 1e6 / b:.2f} us/design, "
            f"{t_dyn / t_floor:.2f}x the eigvals floor on the same {m}x{m} stack "
            f"(no A: {t_noa * 1e6 / b:.2f} us, {t_noa / t_floor:.2f}x)"
        )
    droop_cfg = parse_config(
        open("configs/paper_case1.toml").read().replace('"dispatch"', '"droop"')
    )
    dsys = system_from_config(droop_cfg)
    b = 10_000
    kp = 10 ** rng.uniform(-4, -3, (b, 3))
    kv = 10 ** rng.uniform(-4, -3, (b, 3))
    wf = rng.uniform(20, 200, (b, 3))
    t_droop = best_of(lambda: evaluate_batch(dsys, kp, kv, wf), 3)
    stack = np.array(evaluate_batch(dsys, kp, kv, wf).a)
    t_floor = best_of(lambda: np.linalg.eigvals(stack), 3)
    print(
        f"droop mode (vectorized Newton per design included), batch {b}: "
        f"{t_droop * 1e6 / b:.2f} us/design, {t_droop / t_floor:.2f}x the eigvals floor"
    )
    bench_dynamic_droop(droop_cfg, rng)


def bench_dynamic_droop(droop_cfg, rng: np.random.Generator, b: int = 10_000) -> None:
    """dynamic_network level in droop mode (every design's ω*, network at ω*, power flow, A)
    against the dispatch-mode dynamic batch and the eigvals floor, same process, same gains."""
    from droopdesign.model.dynamic import build_dynamic_model, dynamic_network

    disp_cfg = load_config("configs/paper_case1.toml")
    disp_sys = system_from_config(disp_cfg)
    ev_disp = BatchEvaluator.prepare(disp_sys, dynamic=build_dynamic_model(disp_cfg, disp_sys))
    droop_sys = system_from_config(droop_cfg)
    ev_droop = BatchEvaluator.prepare(droop_sys, dynamic=dynamic_network(droop_cfg))
    kp = 10 ** rng.uniform(-4, -3, (b, 3))
    kv = 10 ** rng.uniform(-4, -3, (b, 3))
    wf = rng.uniform(20, 200, (b, 3))
    res = ev_droop.evaluate(kp, kv, wf)
    stack = np.array(np.where(res.ok[:, None, None], res.a, 0.0))
    m = stack.shape[-1]
    t_droop = best_of(lambda: ev_droop.evaluate(kp, kv, wf, return_a=False), 5)
    t_disp = best_of(lambda: ev_disp.evaluate(kp, kv, wf, return_a=False), 5)
    t_floor = best_of(lambda: np.linalg.eigvals(stack), 3)
    print(
        f"dynamic_network level, droop mode ({m}x{m}, {res.ok.mean():.1%} ok), batch {b}: "
        f"{t_droop * 1e6 / b:.2f} us/design, {t_droop / t_disp:.2f}x the dispatch-mode dynamic "
        f"batch ({t_disp * 1e6 / b:.2f} us), {t_droop / t_floor:.2f}x the eigvals floor "
        f"({t_floor * 1e6 / b:.2f} us), eigenvalues only"
    )


def bench_counted(b: int = 10_000, repeats: int = 5) -> None:
    """Counted-mode margins vs the all-mode evaluation: case I, dynamic_network, dispatch."""
    from droopdesign.model.dynamic import build_dynamic_model

    cfg = load_config("configs/paper_case1.toml")
    system = system_from_config(cfg)
    ev = BatchEvaluator.prepare(system, dynamic=build_dynamic_model(cfg, system))
    m = ev.affine.basis.shape[-1]
    rng = np.random.default_rng(1)
    kp = 10 ** rng.uniform(-4, -3, (b, 3))
    kv = 10 ** rng.uniform(-4, -3, (b, 3))
    wf = rng.uniform(20, 200, (b, 3))
    block = np.array(ev.evaluate(kp, kv, wf).a)[:, 1:, 1:]  # an (m-1)-square stack for LAPACK

    def eig_inv() -> None:
        _, y = np.linalg.eig(block)
        np.linalg.inv(y)

    t_all = best_of(lambda: ev.evaluate(kp, kv, wf, return_a=False), repeats)
    t_cnt = best_of(lambda: ev.evaluate(kp, kv, wf, return_a=False, count_min_share=0.1), repeats)
    t_vals = best_of(lambda: np.linalg.eigvals(block), repeats)
    t_vecs = best_of(eig_inv, repeats)
    us = 1e6 / b
    print(
        f"counted-mode margins, case I dynamic_network ({m}x{m}), batch {b}: all modes "
        f"{t_all * us:.2f} us/design, counted {t_cnt * us:.2f} us/design, ratio "
        f"{t_cnt / t_all:.2f}x; LAPACK on a ({m - 1})-square stack: eigvals {t_vals * us:.2f} us, "
        f"eig + inv {t_vecs * us:.2f} us ({t_vecs / t_vals:.2f}x)"
    )


def bench_analyze(sizes: list[int], dynamic_sizes: list[int]) -> None:
    print("\nanalyze (operating point, A, eigenvectors, participation, sensitivities)")
    print(
        f"{'inverters':>10} {'states':>7} {'quasi_static only':>18} {'both levels':>12} {'dyn states':>11}"
    )
    for n in sizes:
        qs = parse_config(
            synthetic_config(n, model='fidelity = "quasi_static"\ncompare_levels = false')
        )
        reps = 3 if n <= 100 else 1
        t_qs = best_of(lambda: run_analysis(qs), reps)  # noqa: B023
        both, m = "", ""
        if n in dynamic_sizes:
            cfg = parse_config(synthetic_config(n))
            t_both = best_of(lambda: run_analysis(cfg), 1)  # noqa: B023
            an = run_analysis(cfg)
            both, m = (
                f"{t_both:>10.3f} s",
                f"{len(an.level('dynamic_network').model.state_names):>11}",
            )
        print(f"{n:>10} {3 * n:>7} {t_qs:>16.3f} s {both:>12} {m}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller sizes")
    ap.add_argument("--counted", action="store_true", help="only the counted-margin cost")
    args = ap.parse_args()
    if args.counted:
        bench_counted()
        return
    bench_counted()
    if args.quick:
        bench_batch([1, 100, 10_000])
        bench_analyze([3, 10, 30], [3, 10, 30])
    else:
        bench_batch([1, 100, 10_000, 100_000])
        bench_analyze([3, 10, 30, 100, 300], [3, 10, 30, 100])


if __name__ == "__main__":
    main()
