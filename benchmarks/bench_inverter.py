"""Benchmark and figures of the ``inverter_dynamics`` level on the Pogaku microgrid.

Run by hand (not in CI):  python3 benchmarks/bench_inverter.py [--quick]

1. Batched A + eigenvalues at batch 10 000 on configs/pogaku_microgrid.toml at this level
   (dispatch mode at the case's droop equilibrium: the level's batch keeps its affine A), against
   numpy's `eigvals` alone on the same pre-built stack, in the same process (target ≤ 1.5×).
2. EMT with the averaged converter: wall time of 1 s of the Pogaku case (cvodes, the default
   tolerances; target < 5 s), and of the phasor run of this level for comparison.
3. The mp stability limit at each level (quasi-static, dynamic network, inner loops): every
   inverter's kp scaled by one factor s (droop mode: the equilibrium moves with it), the
   least-damped non-structural mode found by bisection on s; with EMT runs (averaged converter)
   at 0.8 and 1.25 times the inverter level's limit. Every level measures P, Q at the same
   point, the filter capacitor (the ideal-source levels: their source, behind Lc).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from droopdesign import names
from droopdesign.analysis.levels import level_evaluator, model_modes
from droopdesign.config import EventSpec, SimulationSpec, load_config, parse_config
from droopdesign.errors import InputError
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.levels import build_level
from droopdesign.simulate import get_simulator

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from netgen import to_toml  # noqa: E402

CASE = ROOT / "configs" / "pogaku_microgrid.toml"
LEVEL = names.INVERTER_DYNAMICS


def dispatch_case():
    """The Pogaku case in dispatch mode at its droop equilibrium (P, Q of the inverter level)."""
    cfg = load_config(CASE)
    model = build_level(LEVEL, cfg, system_from_config(cfg))
    doc = tomllib.loads(CASE.read_text())
    doc["operating_point"] = {"mode": "dispatch"}
    for k, inv in enumerate(doc["inverters"]):
        inv.pop("e0_v"), inv.pop("f0_hz")
        inv["p_w"], inv["q_var"] = float(model.op.p_w[k]), float(model.op.q_var[k])
    return parse_config(to_toml(doc), "pogaku-dispatch")


def bench_batch(batch: int) -> None:
    cfg = dispatch_case()
    system = system_from_config(cfg)
    ev = level_evaluator(cfg, system, LEVEL)
    rng = np.random.default_rng(0)
    g = system.gains
    kp, kv, wf = (np.asarray(x)[None, :] * rng.uniform(0.5, 2.0, (batch, system.n))
                  for x in (g.kp, g.kv, g.wf))  # fmt: skip
    ev.evaluate(kp[:10], kv[:10], wf[:10])
    t0 = time.perf_counter()
    res = ev.evaluate(kp, kv, wf)
    t_eval = time.perf_counter() - t0
    a = np.asarray(res.a)
    t0 = time.perf_counter()
    np.linalg.eigvals(a)
    t_floor = time.perf_counter() - t0
    t0 = time.perf_counter()
    ev.evaluate(kp, kv, wf, return_a=False)
    t_noa = time.perf_counter() - t0
    m = a.shape[-1]
    print(
        f"{LEVEL} level, Pogaku case ({m}x{m}), batch {batch}: {t_eval / batch * 1e6:.1f} us/design, "
        f"{t_eval / t_floor:.2f}x the eigvals floor ({t_floor / batch * 1e6:.1f} us) on the same "
        f"stack (no A: {t_noa / batch * 1e6:.1f} us, {t_noa / t_floor:.2f}x)"
    )


def bench_emt() -> None:
    cfg = load_config(CASE)
    system = system_from_config(cfg)
    op = operating_point(system)
    for backend in (names.EMT, names.PHASOR):
        sc = SimulationSpec(
            backend=backend,
            fidelity=LEVEL,
            t_end_s=1.0,
            dt_s=1e-4,
            events=(EventSpec(0.1, "p_step_w", "DG1", 2000.0),),
        )
        sim = get_simulator(backend, names.CVODES)
        t0 = time.perf_counter()
        res = sim.run(cfg, system, op, sc)
        wall = time.perf_counter() - t0
        print(
            f"{backend} at {LEVEL}, Pogaku case, 1 s (cvodes, rtol 1e-8): {wall:.2f} s, {res.status}"
        )


def critical(cfg, system, level: str, s: float) -> tuple[complex, str] | None:
    """The rightmost non-structural mode at kp × s and its label; None without equilibrium."""
    g = system.gains
    sys_s = system.with_gains(dataclasses.replace(g, kp=np.asarray(g.kp) * s))
    try:
        modes = model_modes(build_level(level, cfg, sys_s))
    except InputError:
        return None
    lam = np.where(np.asarray(modes.structural), -np.inf, np.asarray(modes.eigenvalues).real)
    k = int(np.argmax(lam))
    return complex(modes.eigenvalues[k]), str(modes.labels[k])


def decay(cfg, system, level: str, s: float) -> float:
    """Largest real part of the non-structural modes at kp × s (1/s); inf without equilibrium."""
    found = critical(cfg, system, level, s)
    return float("inf") if found is None else found[0].real


def limit(cfg, system, level: str, lo: float = 0.1, hi: float = 200.0) -> float:
    """The kp factor where the least-damped mode crosses into the right half plane."""
    if decay(cfg, system, level, hi) < 0:
        return float("inf")
    for _ in range(40):
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if decay(cfg, system, level, mid) < 0 else (lo, mid)
    return float(np.sqrt(lo * hi))


def emt_point(cfg, system, s: float) -> str:
    """Grows or decays: the EMT run's DG1 power swing in its last 0.2 s against 0.2–0.4 s."""
    g = system.gains
    sys_s = system.with_gains(dataclasses.replace(g, kp=np.asarray(g.kp) * s))
    sc = SimulationSpec(
        backend=names.EMT,
        fidelity=LEVEL,
        t_end_s=1.5,
        dt_s=2e-4,
        events=(EventSpec(0.05, "p_step_w", "DG1", 500.0),),
    )
    res = get_simulator(names.EMT, names.CVODES).run(cfg, sys_s, operating_point(sys_s), sc)
    if res.status != "ok":
        return f"{res.status} ({res.message[:60]})"
    p, t = res.outputs["DG1.p_w"], res.t_s
    early = np.ptp(p[(t > 0.2) & (t < 0.4)])
    late = np.ptp(p[t > 1.3])
    return f"swing {early:.4g} W at 0.2–0.4 s, {late:.4g} W at 1.3–1.5 s: " + (
        "grows" if late > early else "decays"
    )


def limits() -> None:
    cfg = load_config(CASE)
    system = system_from_config(cfg)
    kp = np.asarray(system.gains.kp)
    print("mp stability limit (every kp scaled by s; DG1-2 mp = 9.4e-5 × s, DG3-4 12.5e-5 × s)")
    found = {}
    for level in (names.QUASI_STATIC, names.DYNAMIC_NETWORK, LEVEL):
        s = limit(cfg, system, level)
        found[level] = s
        lam = model_modes(build_level(level, cfg, system)).margins()
        z, label = critical(cfg, system, level, s)
        print(
            f"  {level:<20} s* = {s:8.4f}  (mp DG1 = {kp[0] * s:.4g} rad/s/W; critical: "
            f"{label}, {abs(z.imag) / (2 * np.pi):.1f} Hz); at s = 1: "
            f"least-damped droop/voltage decay {lam[1]:.3f} 1/s, ζ {lam[0]:.4f}"
        )
    s_inv = found[LEVEL]
    for f in (0.8, 1.25):
        s = f * s_inv
        lam = decay(cfg, system, LEVEL, s)
        print(
            f"  EMT (averaged converter) at s = {f} × {s_inv:.4f} = {s:.4f} (level: max Re λ "
            f"{lam:+.3f} 1/s): {emt_point(cfg, system, s)}"
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    bench_batch(1000 if args.quick else 10000)
    bench_emt()
    limits()


if __name__ == "__main__":
    main()
