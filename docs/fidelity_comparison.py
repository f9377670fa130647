"""The three model fidelity levels on the paper's cases, each checked by its EMT judge.

Run from the repository root:  python3 docs/fidelity_comparison.py

Prints Markdown tables for docs/paper_comparison.md and writes docs/fidelity_decay.png: the
decay rate of the least-damped droop/voltage mode against wf and against kp for the levels
``quasi_static``, ``dynamic_network`` and ``dynamic_network_epll``, with the decay rates
identified (matrix pencil) from EMT runs with the low-pass measurement (the judge of
``dynamic_network``) and with the paper's E-PLL measurement (the judge of
``dynamic_network_epll``).

Which modes count: the modes `analyze` selects for the droop/voltage margins, i.e. every
non-structural mode in which the droop (frequency, angle) and voltage (|E|) states together carry
at least `droopdesign.analysis.modes.DROOP_SHARE` (10 %) of the participation, whatever the
group with the largest participation (its label) is. Where the least-damped such mode is
labelled ``measurement`` (the E-PLL states dominate), the tables say so.
"""

from __future__ import annotations

import functools
import sys
import tomllib
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from droopdesign.analysis.modes import DROOP_SHARE
from droopdesign.config import SimulationSpec, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.model import operating_point, system_from_config
from droopdesign.pipeline import run_analysis
from droopdesign.pipeline.analyze import trust_verdict
from droopdesign.simulate import get_simulator
from droopdesign.validate import matrix_pencil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from netgen import to_toml  # noqa: E402

LEVELS = ("quasi_static", "dynamic_network", "dynamic_network_epll")
#: Relative size of the EMT-epll set-point steps: small enough to stay linear while an unstable
#: mode grows (a check with 1e-5 moved the identified rates by less than 0.8 1/s).
EPLL_STEP = 1e-4
#: The EMT-epll window ends where any inverter's P or Q has moved by this share of the smallest
#: inverter's |S| (an unstable run is cut there, before it leaves the linear range).
EPLL_LINEAR_LIMIT = 0.02


def _config(case: str, fidelity: str | None = None, **droop: float):
    doc = tomllib.loads((ROOT / "configs" / f"{case}.toml").read_text())
    doc["droop"].update(droop)
    if fidelity is not None:
        doc.setdefault("model", {})["fidelity"] = fidelity
    return parse_config(to_toml(doc), f"configs/{case}.toml")


@functools.cache
def _analysis(case: str, droop: tuple[tuple[str, float], ...] = ()):
    """`run_analysis` at the E-PLL fidelity: the three levels of one config (the E-PLL is the
    config's ``[simulation] epll``, the one the EMT-epll runs use)."""
    return run_analysis(_config(case, "dynamic_network_epll", **dict(droop)))


def _modes(an, level: str):
    return {"quasi_static": an.modes, "dynamic_network": an.level("dynamic_network").modes}.get(
        level,
        an.level("dynamic_network_epll").modes if "dynamic_network_epll" in an.levels else None,
    )


def least_damped(case: str, level: str, **droop: float) -> dict:
    """The least-damped droop/voltage mode of one level: eigenvalue, label, damping, decay."""
    m = _modes(_analysis(case, tuple(sorted(droop.items()))), level)
    lam = np.asarray(m.eigenvalues)
    sel = np.flatnonzero(m.selected())
    k = int(sel[np.argmax(lam.real[sel])])
    zeta, decay = m.margins()
    share = float(np.asarray(m.group_participation)[k, :2].sum())
    return {
        "lam": complex(lam[k]),
        "label": m.labels[k],
        "share": share,
        "damping": zeta,
        "decay": decay,
        "modes": m,
    }


def decay_rates(case: str, **droop: float) -> tuple[float, float, float]:
    """(quasi_static, dynamic_network, dynamic_network_epll) decay rates (1/s) of the
    least-damped droop/voltage mode."""
    return tuple(least_damped(case, lv, **droop)["decay"] for lv in LEVELS)


def _emt_run(cfg, measurement: str, events: tuple[EventSpec, ...], t_end: float):
    system = system_from_config(cfg)
    op = operating_point(system)
    sc = SimulationSpec(
        backend="emt",
        measurement=measurement,
        epll=cfg.simulation.epll,
        t_end_s=t_end,
        dt_s=2e-4,
        rtol=1e-9,
        atol=1e-7,
        events=events,
    )
    return get_simulator("emt", "cvodes").run(cfg, system, op, sc), op


def _least_damped_identified(ident, images: bool = False) -> complex:
    """The least-damped oscillatory mode with an energy share > 2 %. With `images` (E-PLL runs,
    whose ripple makes the pencil also fit frequency-shifted Floquet images of a mode, with the
    same real part): of the modes within 1 1/s of it, the most energetic."""
    strong = [
        (complex(z), float(e))
        for z, e in zip(ident.eigenvalues, ident.energy, strict=True)
        if e > 0.02 and abs(z.imag) > 1
    ]
    if not strong:
        return complex("nan")
    top = max(z.real for z, _ in strong)
    if not images:
        return max(strong, key=lambda t: t[0].real)[0]
    return max((t for t in strong if t[0].real > top - 1.0), key=lambda t: t[1])[0]


def _windowed_identification(cfg, measurement: str, events) -> tuple[complex, float]:
    """Small steps, window cut where the response leaves the linear range, matrix pencil
    (order 12) on the derivatives (which remove the steps' offset) of every inverter's P and Q
    at 1 ms. Returns the mode and the end of the window (s)."""
    res, op = _emt_run(cfg, measurement, events, 0.4)
    i0 = int(np.searchsorted(res.t_s, 0.02)) + 5
    if res.t_s.size < i0 + 60:
        return complex("nan"), float("nan")
    names = [k for k in res.outputs if k.endswith((".p_w", ".q_var")) and not k.startswith("load")]
    x = np.array([res.outputs[k] for k in names])
    dev = np.abs(x - x[:, [i0 - 6]]).max(axis=0) / np.abs(op.p_w + 1j * op.q_var).min()
    over = np.flatnonzero(dev[i0:] > EPLL_LINEAR_LIMIT)
    i1 = i0 + int(over[0]) if over.size else x.shape[1]
    ident = matrix_pencil(np.diff(x[:, i0:i1:5], axis=1), 1e-3, order=12)
    return _least_damped_identified(ident, measurement == "epll"), float(res.t_s[i1 - 1])


@functools.cache
def _emt_decay(case: str, droop: tuple[tuple[str, float], ...]) -> float:
    cfg = _config(case, **dict(droop))
    res, _ = _emt_run(cfg, "lowpass", (EventSpec(0.02, "p_step_rel", "DG1", 0.02),), 0.5)
    if res.status != "ok" or res.t_s[-1] < 0.3:
        # strongly unstable: the 2 % step diverges; small step, linear window instead
        z, _ = _windowed_identification(
            cfg, "lowpass", (EventSpec(0.02, "p_step_rel", "DG1", EPLL_STEP),)
        )
        return float(-z.real)
    i0 = int(np.searchsorted(res.t_s, 0.02)) + 5
    names = [k for k in res.outputs if k.endswith((".p_w", ".q_var")) and not k.startswith("load")]
    sig = np.array([res.outputs[k][i0::5] - res.outputs[k][-1] for k in names])
    ident = matrix_pencil(sig, 1e-3, order=12)
    # the oscillatory well-excited modes (a pole near 0 only fits what is left of the offset)
    return float(-_least_damped_identified(ident).real)


def emt_decay(case: str, **droop: float) -> float:
    """Decay rate (1/s) of the least-damped well-excited mode identified from an EMT run with
    the low-pass measurement (+2 % step of DG1's P0 at 20 ms, 0.5 s, offset removed; where that
    run diverges, the windowed small-step identification of `emt_epll_mode`)."""
    return _emt_decay(case, tuple(sorted(droop.items())))


@functools.cache
def _emt_epll(case: str, droop: tuple[tuple[str, float], ...]) -> tuple[complex, float]:
    # DG1's P0 and DG3's Q0 together excite both slow droop pairs (a DG2 step alone barely
    # excites one of them)
    events = (
        EventSpec(0.02, "p_step_rel", "DG1", EPLL_STEP),
        EventSpec(0.02, "q_step_rel", "DG3", EPLL_STEP),
    )
    return _windowed_identification(_config(case, **dict(droop)), "epll", events)


def emt_epll_mode(case: str, **droop: float) -> complex:
    """Least-damped well-excited mode (1/s) identified from an EMT run with the E-PLL
    measurement: +0.01 % steps of DG1's P0 and DG3's Q0 at 20 ms, 0.4 s or until the response
    leaves the linear range, matrix pencil (order 12) on the derivatives of every inverter's P
    and Q at 1 ms."""
    return _emt_epll(case, tuple(sorted(droop.items())))[0]


def emt_epll_decay(case: str, **droop: float) -> float:
    return float(-emt_epll_mode(case, **droop).real)


def _fmt(z: complex) -> str:
    return f"{z.real:.2f} ± {abs(z.imag):.2f}j"


def _level_rows(case: str, **droop: float) -> list[str]:
    rows = []
    for lv in LEVELS:
        r = least_damped(case, lv, **droop)
        note = r["label"] + (" (measurement-labelled)" if r["label"] == "measurement" else "")
        rows.append(
            f"| {lv} | {_fmt(r['lam'])} | {note}, {r['share']:.2f} | {r['damping']:.3f} | "
            f"{r['decay']:.2f} |"
        )
    return rows


_LEVEL_HEAD = [
    "| level | least-damped droop/voltage mode (1/s) | label, droop+voltage share | damping | "
    "decay rate (1/s) |",
    "|---|---|---|---|---|",
]


def _oscillatory(modes, below: float = 500.0) -> str:
    lam = np.asarray(modes.eigenvalues)
    sel = modes.selected()
    return "; ".join(
        f"{z.real:.2f} ± {z.imag:.2f}j ({modes.labels[k]}{'' if sel[k] else ', not counted'})"
        for k, z in enumerate(lam)
        if z.imag > 0 and abs(z) < below
    )


def _verdict(tr) -> str:
    return f"{'trusted' if tr.trusted else 'NOT trusted'} ({tr.reason})"


def _boundary(f, lo: float, hi: float, log: bool = False) -> float:
    if not (np.isfinite(f(lo)) and np.isfinite(f(hi))) or f(lo) * f(hi) > 0:
        return float("nan")
    if log:
        return float(
            np.exp(brentq(lambda u: f(float(np.exp(u))), np.log(lo), np.log(hi), xtol=1e-4))
        )
    return float(brentq(f, lo, hi, xtol=1e-3))


WF_ROWS = (
    ("paper (kp 5e-4, kv 5e-4, wf 75.4)", {}),
    ("wf = 20", {"wf": 20.0}),
    ("wf = 40", {"wf": 40.0}),
    ("wf = 150", {"wf": 150.0}),
    ("wf = 200", {"wf": 200.0}),
    ("wf = 300", {"wf": 300.0}),
    ("kp = 1e-4", {"kp": 1e-4}),
    ("kp = 2.5e-4", {"kp": 2.5e-4}),
    ("kp = 8e-4", {"kp": 8e-4}),
    ("kp = 1e-3", {"kp": 1e-3}),
)


def tables() -> str:
    out = [
        f"Modes counted: droop + voltage participation ≥ {DROOP_SHARE:.0%} (as `analyze` "
        "selects them for the margins); the label is the group with the largest participation.\n"
    ]
    for case, label in (("paper_case1", "I"), ("paper_case2", "II")):
        an = _analysis(case)
        out.append(f"### Case {label}: least-damped droop/voltage modes at the paper's gains\n")
        out += _LEVEL_HEAD + _level_rows(case)
        tr_dyn = trust_verdict(
            an.modes, an.level("dynamic_network").modes, an.config.model.trust_threshold
        )
        out.append(f"\nTrust verdict against dynamic_network: {_verdict(tr_dyn)}.")
        out.append(f"Trust verdict against dynamic_network_epll: {_verdict(an.trust)}.\n")
        z, t1 = _emt_epll(case, ())
        out.append(
            f"EMT with the E-PLL measurement (identified, window to {t1:.3f} s): {_fmt(z)}; "
            f"EMT with the low-pass: decay rate {emt_decay(case):.2f} 1/s.\n"
        )
        out.append(
            "Oscillatory dynamic_network modes below 500 rad/s: "
            + _oscillatory(an.level("dynamic_network").modes)
            + ".\n"
        )
        out.append(
            "Oscillatory dynamic_network_epll modes below 300 rad/s: "
            + _oscillatory(an.level("dynamic_network_epll").modes, 300.0)
            + ".\n"
        )
    out.append("### Case I: decay rate of the least-damped droop/voltage mode (1/s)\n")
    out.append(
        "Negative = unstable. EMT columns: the least-damped well-excited mode identified by the "
        "matrix pencil; `(m)`: the level's least-damped droop/voltage mode is labelled "
        "`measurement`.\n"
    )
    out.append(
        "| gains | quasi_static | dynamic_network | EMT low-pass | dynamic_network_epll | "
        "EMT E-PLL | epll level vs EMT E-PLL (mode; EMT window end) |"
    )
    out.append("|---|---|---|---|---|---|---|")
    for name, g in WF_ROWS:
        qs, dy, ep = (least_damped("paper_case1", lv, **g) for lv in LEVELS)
        z, t1 = _emt_epll("paper_case1", tuple(sorted(g.items())))
        mark = " (m)" if ep["label"] == "measurement" else ""
        out.append(
            f"| {name} | {qs['decay']:.2f} | {dy['decay']:.2f} | "
            f"{emt_decay('paper_case1', **g):.2f} | {ep['decay']:.2f}{mark} | {-z.real:.2f} | "
            f"{_fmt(ep['lam'])} vs {_fmt(z)}; {t1:.2f} s |"
        )
    out.append("\nStability boundaries and the best wf on case I (other gains at the paper's):\n")
    out.append("| | quasi_static | dynamic_network | dynamic_network_epll | EMT E-PLL |")
    out.append("|---|---|---|---|---|")
    wfs = np.linspace(10.0, 300.0, 291)
    best = []
    for i in range(3):
        d = np.array([decay_rates("paper_case1", wf=float(w))[i] for w in wfs])
        best.append(f"{d.max():.1f} 1/s at wf ≈ {wfs[int(np.argmax(d))]:.0f}")
    out.append("| best decay rate over wf ∈ [10, 300] | " + " | ".join(best) + " | — |")

    def lvl(i, key):
        return lambda x: decay_rates("paper_case1", **{key: x})[i]

    def emt(key):
        return lambda x: emt_epll_decay("paper_case1", **{key: x})

    wf_b = [_boundary(lvl(i, "wf"), 40.0, 300.0) for i in range(3)]
    wf_b.append(_boundary(emt("wf"), 40.0, 75.4))
    kp_b = [_boundary(lvl(i, "kp"), 2.5e-4, 2e-3, log=True) for i in range(3)]
    kp_b.append(_boundary(emt("kp"), 2.5e-4, 5e-4, log=True))
    out.append(
        "| unstable above wf (rad/s) | "
        + " | ".join("none ≤ 300" if np.isnan(b) else f"{b:.1f}" for b in wf_b)
        + " |"
    )
    out.append(
        "| unstable above kp (rad/s/W) | "
        + " | ".join("none ≤ 2e-3" if np.isnan(b) else f"{b:.3g}" for b in kp_b)
        + " |"
    )
    out.append("")
    out.append("### Case I with coupling impedances (configs/paper_case1_coupling.toml)\n")
    out += _LEVEL_HEAD + _level_rows("paper_case1_coupling")
    an = _analysis("paper_case1_coupling")
    tr_dyn = trust_verdict(
        an.modes, an.level("dynamic_network").modes, an.config.model.trust_threshold
    )
    z, t1 = _emt_epll("paper_case1_coupling", ())
    out.append(f"\nTrust verdict against dynamic_network: {_verdict(tr_dyn)}.")
    out.append(f"Trust verdict against dynamic_network_epll: {_verdict(an.trust)}.\n")
    out.append(
        f"EMT at the paper's gains: low-pass, decay rate "
        f"{emt_decay('paper_case1_coupling'):.2f} 1/s; E-PLL, {_fmt(z)} (window to {t1:.3f} s).\n"
    )
    return "\n".join(out) + "\n"


WF_EMT = [20.0, 40.0, 75.4, 120.0, 150.0, 200.0, 300.0]
KP_EMT = [1e-4, 2.5e-4, 5e-4, 8e-4, 1e-3, 1.3e-3]


def figure(path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 5.0))
    wfs = np.linspace(10, 300, 30)
    kps = np.geomspace(5e-5, 2e-3, 30)
    colors = {"quasi_static": "C0", "dynamic_network": "C1", "dynamic_network_epll": "C2"}
    names = {
        "quasi_static": "quasi_static (paper's model)",
        "dynamic_network": "dynamic_network",
        "dynamic_network_epll": "dynamic_network_epll",
    }
    for axis, xs, key, emt_x in ((ax[0], wfs, "wf", WF_EMT), (ax[1], kps, "kp", KP_EMT)):
        for lv in LEVELS:
            rs = [least_damped("paper_case1", lv, **{key: float(x)}) for x in xs]
            d = np.array([r["decay"] for r in rs])
            axis.plot(xs, d, color=colors[lv], label=names[lv])
            meas = np.array([r["label"] == "measurement" for r in rs])
            if meas.any():
                axis.plot(
                    xs[meas],
                    d[meas],
                    "x",
                    color=colors[lv],
                    ms=5,
                    label=f"{lv}: least-damped mode measurement-labelled",
                )
        axis.plot(
            emt_x,
            [emt_decay("paper_case1", **{key: x}) for x in emt_x],
            "o",
            color=colors["dynamic_network"],
            mec="k",
            ms=6,
            ls="none",
            label="EMT, low-pass measurement",
        )
        axis.plot(
            emt_x,
            [emt_epll_decay("paper_case1", **{key: x}) for x in emt_x],
            "s",
            mfc="none",
            mec=colors["dynamic_network_epll"],
            mew=1.6,
            ms=7,
            ls="none",
            label="EMT, E-PLL measurement",
        )
        axis.axhline(0.0, color="gray", lw=0.8)
        axis.set_xlabel({"wf": "wf (rad/s)", "kp": "kp (rad/s/W)"}[key])
        axis.set_ylabel("decay rate, least-damped droop/voltage mode (1/s)")
        axis.grid(alpha=0.3)
    ax[1].set_xscale("log")
    handles, labels = ax[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(
        "Paper case I (other gains at the paper's; below 0 = unstable): each EMT judge sides "
        "with its own dynamic level",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.stdout.write(tables())
    figure(ROOT / "docs" / "fidelity_decay.png")
