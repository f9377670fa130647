"""Quasi-static against dynamic-network model on the paper's cases, checked by EMT.

Run from the repository root:  python3 docs/fidelity_comparison.py

Prints Markdown tables for docs/paper_comparison.md and writes docs/fidelity_decay.png: the
decay rate of the least-damped droop/voltage mode against wf and against kp for both levels,
with the decay rates identified (matrix pencil) from EMT runs with the low-pass measurement.
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np

from droopdesign.config import SimulationSpec, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.model import operating_point, system_from_config
from droopdesign.pipeline import run_analysis
from droopdesign.simulate import get_simulator
from droopdesign.validate import matrix_pencil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from netgen import to_toml  # noqa: E402


def _config(case: str, **droop: float):
    doc = tomllib.loads((ROOT / "configs" / f"{case}.toml").read_text())
    doc["droop"].update(droop)
    return parse_config(to_toml(doc), f"configs/{case}.toml")


def decay_rates(case: str, **droop: float) -> tuple[float, float]:
    """(quasi-static, dynamic) decay rate (1/s) of the least-damped droop/voltage mode."""
    an = run_analysis(_config(case, **droop))
    return an.trust.decay_quasi_static, an.trust.decay_dynamic


def emt_decay(case: str, **droop: float) -> float:
    """Decay rate of the least-damped well-excited mode identified from an EMT run (1/s)."""
    cfg = _config(case, **droop)
    system = system_from_config(cfg)
    op = operating_point(system)
    sc = SimulationSpec(
        backend="emt",
        measurement="lowpass",
        t_end_s=0.5,
        dt_s=2e-4,
        rtol=1e-9,
        atol=1e-7,
        events=(EventSpec(0.02, "p_step_rel", "DG1", 0.02),),
    )
    res = get_simulator("emt", "cvodes").run(cfg, system, op, sc)
    if res.status != "ok" or res.t_s[-1] < 0.3:
        return float("nan")
    i0 = int(np.searchsorted(res.t_s, 0.02)) + 5
    names = [k for k in res.outputs if k.endswith((".p_w", ".q_var")) and not k.startswith("load")]
    sig = np.array([res.outputs[k][i0::5] - res.outputs[k][-1] for k in names])
    ident = matrix_pencil(sig, 1e-3, order=12)
    # the oscillatory well-excited modes (a pole near 0 only fits what is left of the offset)
    strong = [
        z
        for z, e in zip(ident.eigenvalues, ident.energy, strict=True)
        if e > 0.02 and abs(z.imag) > 1
    ]
    return float(-max(z.real for z in strong)) if strong else float("nan")


def tables() -> str:
    out = []
    for case, label in (("paper_case1", "I"), ("paper_case2", "II")):
        an = run_analysis(_config(case))
        out.append(f"### Case {label}: least-damped droop/voltage modes at the paper's gains\n")
        out.append("| level | least-damped mode (1/s) | damping | decay rate (1/s) |")
        out.append("|---|---|---|---|")
        tr = an.trust
        for name, z, zeta, d in (
            (
                "quasi_static",
                tr.least_damped_quasi_static,
                tr.damping_quasi_static,
                tr.decay_quasi_static,
            ),
            ("dynamic_network", tr.least_damped_dynamic, tr.damping_dynamic, tr.decay_dynamic),
        ):
            out.append(f"| {name} | {z.real:.2f} ± {abs(z.imag):.2f}j | {zeta:.3f} | {d:.2f} |")
        out.append(
            f"\nTrust verdict: {'trusted' if tr.trusted else 'NOT trusted'} ({tr.reason}).\n"
        )
        lam = np.asarray(an.dynamic.modes.eigenvalues)
        labels = an.dynamic.modes.labels
        rows = [
            f"{z.real:.2f} ± {z.imag:.2f}j ({labels[k]})"
            for k, z in enumerate(lam)
            if z.imag > 0 and abs(z) < 500
        ]
        out.append("Oscillatory dynamic-network modes below 500 rad/s: " + "; ".join(rows) + ".\n")
    out.append("### Case I: decay rate of the least-damped droop/voltage mode (1/s)\n")
    out.append("| gains | quasi_static | dynamic_network | EMT (identified) |")
    out.append("|---|---|---|---|")
    for label, g in (
        ("paper (kp 5e-4, kv 5e-4, wf 75.4)", {}),
        ("wf = 150", {"wf": 150.0}),
        ("wf = 200", {"wf": 200.0}),
        ("kp = 8e-4", {"kp": 8e-4}),
        ("kp = 1e-3", {"kp": 1e-3}),
    ):
        qs, dy = decay_rates("paper_case1", **g)
        out.append(f"| {label} | {qs:.2f} | {dy:.2f} | {emt_decay('paper_case1', **g):.2f} |")
    return "\n".join(out) + "\n"


def figure(path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    wfs = np.linspace(10, 300, 30)
    kps = np.geomspace(5e-5, 2e-3, 30)
    for axis, xs, key, emt_x in (
        (ax[0], wfs, "wf", [40.0, 75.4, 120.0, 150.0, 200.0]),
        (ax[1], kps, "kp", [1e-4, 2.5e-4, 5e-4, 8e-4, 1e-3, 1.3e-3]),
    ):
        rates = np.array([decay_rates("paper_case1", **{key: float(x)}) for x in xs])
        axis.plot(xs, rates[:, 0], label="quasi_static (paper's model)")
        axis.plot(xs, rates[:, 1], label="dynamic_network")
        axis.plot(
            emt_x,
            [emt_decay("paper_case1", **{key: x}) for x in emt_x],
            "ko",
            label="EMT, identified",
        )
        axis.axhline(0.0, color="gray", lw=0.8)
        axis.set_xlabel({"wf": "wf (rad/s)", "kp": "kp (rad/s/W)"}[key])
        axis.set_ylabel("decay rate, least-damped droop mode (1/s)")
        axis.legend(fontsize=8)
    ax[1].set_xscale("log")
    fig.suptitle(
        "Paper case I: the quasi-static model is optimistic; EMT sides with the dynamic network"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.stdout.write(tables())
    figure(ROOT / "docs" / "fidelity_decay.png")
