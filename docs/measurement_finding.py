"""The measurement chain on the paper's cases: which chain is stable at the paper's gains,
what makes the E-PLL chain unstable (one change at a time), and which conventions each
reading depends on.

Run from the repository root:  PYTHONPATH=. python3 docs/measurement_finding.py

Prints the Markdown tables of docs/measurement_finding.md. For each case (I, II) and each
variant of the measurement it gives the least-damped (non-structural) mode of the averaged model
(A: ``dynamic_network`` for the low-pass chain, ``dynamic_network_epll`` for the E-PLL chains)
and the least-damped mode identified from an EMT run with the same chain (+0.01 % steps of
DG1's P0 and DG3's Q0 at 20 ms, window cut where the response leaves the linear range, matrix
pencil of order 12 on the derivatives of every inverter's P and Q at 1 ms: the procedure of
docs/fidelity_comparison.py); then the single-phase chain with one convention changed at a
time (the robust part of the finding), and the verdicts of the paper's scenario in EMT.

The conventions a reading of the paper's E-PLL chain must fix (``[model.epll]`` keys;
docs/config.md): the chain (``chain``: two single-phase E-PLLs on phase a, or two three-phase
E-PLLs on abc), the design amplitude A0 (``a0_v``: 480·√2, a line-to-line peak, or 480·√(2/3),
the phase peak the E-PLL reads), what the E-PLLs read (``input``: phase or line-to-line
quantities), how k2, k3 are normalized (``normalization``: by A0, or by each input's
operating-point peak), how a three-phase E-PLL combines its phases' updates (``combine``: mean
or sum), what filters P and Q (``filter``: the low-pass at wf in series, or the E-PLL itself)
and, with the E-PLL as the filter, the phase loop's bandwidth (``phase_loop``: its own
``wn_rad_s``, or ωn = wf). A row's name gives the values that differ from the paper's reading
as the tool takes it: single-phase, A0 LL, phase input, normalization by A0, mean, low-pass,
k1 = 200 1/s, ξ = 0.85, ωn = 200 rad/s.

Variants (each changes one thing against the row it names):

- ``lowpass``: the EMT's instantaneous three-phase p, q (no double-frequency ripple) through
  the low-pass at wf: the paper's A, at the dynamic network.
- ``epll A0 LL``: the paper's E-PLL chain (two single-phase E-PLLs, then the low-pass at wf)
  with A0 = 480·√2 (a line-to-line peak, on the phase voltage).
- ``epll A0 phase``: the same with A0 = 480·√(2/3), the phase peak (the loop at the designed
  ωn = 200 rad/s, ξ = 0.85).
- ``... H = 0`` (A only): the same A without the ripple harmonics (first-order average).
- ``epll line-to-line input, A0 LL``: the E-PLLs read v_a − v_b and i_a − i_b
  (``epll.input = "line_to_line"``), for which the paper's A0 is the input's peak.
- ``epll A0 LL, normalization at the operating point``: k2, k3 of both E-PLLs normalized by
  their input's operating-point peak (``normalization = "operating_point"``, A0 unused).
- ``epll A0 LL, ωn = 100 / 50``: the single-phase chain's phase loop slower (not a
  convention: the bandwidth on which the E-PLL-filter reading's instability hinges).
- ``epll three-phase``: the three-phase E-PLL chain (``epll.chain = "three_phase"``: one
  E-PLL on the abc voltages and one on the abc currents per inverter, no double-frequency
  ripple), the mean of the three phases' updates, then the same low-pass; its averaged model
  has no ripple harmonics (exact). ``... sum``: the updates summed (``combine = "sum"``).
- ``epll fast``: A0 phase with k1 and ωn ×10: the E-PLL loops ten times faster, the series
  low-pass unchanged (isolates the E-PLL loops' lag and ripple from the low-pass).
- ``epll three-phase fast`` / ``epll three-phase filter``: the same two changes on the
  three-phase chain (no ripple).
- ``epll filter``: "the E-PLL is the filter": A0 phase, the series low-pass removed (wf =
  10 000 rad/s, far above every E-PLL bandwidth) and the amplitude loop set to the paper's
  corner, √2·k1 = 75.4 rad/s.
- ``... the E-PLL is the filter``: the chain ``epll.filter = "epll"`` (three-phase E-PLLs, no
  low-pass at all, the droop law reads the E-PLLs' P and Q, wf = 75.4 rad/s sets the amplitude
  loops, k1 = wf/√2), the phase loop at ωn = 200 (``phase_loop = "own"``), 100, 50 rad/s, or
  tied to wf (``phase_loop = "wf"``: ωn = 75.4 rad/s); A: `droopdesign.model.epll_filter`
  (the ``dynamic_network_epll`` level with that key).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tomllib
from pathlib import Path

import numpy as np

from droopdesign.config import EpllSpec, SimulationSpec, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.model import operating_point, system_from_config
from droopdesign.pipeline import run_analysis
from droopdesign.simulate import get_simulator
from droopdesign.validate import matrix_pencil, validate_run

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "docs"))
from fidelity_comparison import EPLL_LINEAR_LIMIT, EPLL_STEP, _least_damped_identified  # noqa: E402
from netgen import to_toml  # noqa: E402

A0_LL = 480.0 * math.sqrt(2.0)
A0_PHASE = 480.0 * math.sqrt(2.0 / 3.0)
WF_PAPER = 75.4


def _spec(a0: float = A0_LL, **kw) -> EpllSpec:
    return EpllSpec(a0_v=a0, **kw)


THREE = {"chain": "three_phase"}
FILTER = {"chain": "three_phase", "filter": "epll"}
#: The single-phase chain, one convention (or the phase loop's bandwidth) changed at a time
#: from the paper's reading as the tool takes it (A0 LL): the robust part of the finding.
SINGLE_PHASE_READINGS = (
    "epll A0 LL",
    "epll A0 phase",
    "epll line-to-line input, A0 LL",
    "epll A0 LL, normalization at the operating point",
    "epll A0 LL, ωn = 100",
    "epll A0 LL, ωn = 50",
    "epll fast (k1, ωn ×10)",
)
#: name → (measurement, E-PLL spec or None, droop overrides, harmonics)
VARIANTS = {
    "lowpass": ("lowpass", None, {}, 1),
    "epll A0 LL": ("epll", _spec(), {}, 1),
    "epll A0 LL, H = 0": ("epll", _spec(), {}, 0),
    "epll A0 phase": ("epll", _spec(A0_PHASE), {}, 1),
    "epll line-to-line input, A0 LL": ("epll", _spec(input="line_to_line"), {}, 1),
    "epll A0 LL, normalization at the operating point": (
        "epll", _spec(normalization="operating_point"), {}, 1,
    ),
    "epll A0 LL, ωn = 100": ("epll", _spec(wn_rad_s=100.0), {}, 1),
    "epll A0 LL, ωn = 50": ("epll", _spec(wn_rad_s=50.0), {}, 1),
    "epll A0 phase, H = 0": ("epll", _spec(A0_PHASE), {}, 0),
    "epll three-phase A0 LL": ("epll", _spec(**THREE), {}, 1),
    "epll three-phase A0 phase": ("epll", _spec(A0_PHASE, **THREE), {}, 1),
    "epll three-phase sum A0 LL": ("epll", _spec(combine="sum", **THREE), {}, 1),
    "epll three-phase sum A0 phase": ("epll", _spec(A0_PHASE, combine="sum", **THREE), {}, 1),
    "epll fast (k1, ωn ×10)": ("epll", _spec(A0_PHASE, k1=2000.0, wn_rad_s=2000.0), {}, 1),
    "epll filter (wf 1e4, √2·k1 = 75.4)": (
        "epll", _spec(A0_PHASE, k1=WF_PAPER / math.sqrt(2.0)), {"wf": 1.0e4}, 1,
    ),
    "epll three-phase fast (k1, ωn ×10)": (
        "epll", _spec(A0_PHASE, k1=2000.0, wn_rad_s=2000.0, **THREE), {}, 1,
    ),
    "epll three-phase filter (wf 1e4, √2·k1 = 75.4)": (
        "epll", _spec(A0_PHASE, k1=WF_PAPER / math.sqrt(2.0), **THREE), {"wf": 1.0e4}, 1,
    ),
    "epll three-phase A0 LL, the E-PLL is the filter (k1 = wf/√2)": (
        "epll", _spec(**FILTER), {}, 1,
    ),
    "epll three-phase A0 phase, the E-PLL is the filter (k1 = wf/√2)": (
        "epll", _spec(A0_PHASE, **FILTER), {}, 1,
    ),
    "epll three-phase A0 LL, the E-PLL is the filter, ωn = 100": (
        "epll", _spec(wn_rad_s=100.0, **FILTER), {}, 1,
    ),
    "epll three-phase A0 LL, the E-PLL is the filter, ωn = 50": (
        "epll", _spec(wn_rad_s=50.0, **FILTER), {}, 1,
    ),
    "epll three-phase A0 LL, the E-PLL is the filter, ωn tied to wf (75.4)": (
        "epll", _spec(phase_loop="wf", **FILTER), {}, 1,
    ),
    "epll three-phase A0 phase, the E-PLL is the filter, ωn tied to wf (75.4)": (
        "epll", _spec(A0_PHASE, phase_loop="wf", **FILTER), {}, 1,
    ),
    "epll three-phase sum A0 LL, the E-PLL is the filter, ωn tied to wf (75.4)": (
        "epll", _spec(phase_loop="wf", combine="sum", **FILTER), {}, 1,
    ),
}  # fmt: skip
#: The paper's own model in the time domain (phasor backend, quasi-static network, low-pass).
QUASI_STATIC_RUN = "the paper's model (phasor, quasi_static)"
#: The variants whose EMT run is made (H only changes A).
EMT_VARIANTS = tuple(v for v in VARIANTS if "H = 0" not in v)


def _config(case: str, spec: EpllSpec | None, droop: dict, harmonics: int):
    doc = tomllib.loads((ROOT / "configs" / f"{case}.toml").read_text())
    doc["droop"].update(droop)
    doc.pop("design", None)
    doc.pop("simulation", None)
    if spec is not None:
        doc["model"] = {
            "fidelity": "dynamic_network_epll",
            "epll_harmonics": harmonics,
            "epll": dataclasses.asdict(spec),
        }
    else:
        doc["model"] = {"fidelity": "dynamic_network"}
    return parse_config(to_toml(doc), f"configs/{case}.toml")


def least_damped_a(case: str, variant: str) -> complex:
    """The least-damped droop/voltage mode (1/s) of the variant's averaged level."""
    meas, spec, droop, h = VARIANTS[variant]
    cfg = _config(case, spec, droop, h)
    return _least_damped(run_analysis(cfg).level(cfg.model.fidelity).modes)


def _least_damped(m) -> complex:
    """The least-damped non-structural mode (every mode counts for stability)."""
    lam = np.asarray(m.eigenvalues)
    sel = np.flatnonzero(~np.asarray(m.structural))
    return complex(lam[sel[np.argmax(lam.real[sel])]])


def emt_mode(case: str, variant: str) -> tuple[complex, float]:
    """The least-damped mode identified from the variant's EMT run and the window end (s)."""
    meas, spec, droop, h = VARIANTS[variant]
    cfg = _config(case, spec, droop, h)
    system = system_from_config(cfg)
    op = operating_point(system)
    events = (
        EventSpec(0.02, "p_step_rel", "DG1", EPLL_STEP),
        EventSpec(0.02, "q_step_rel", "DG3", EPLL_STEP),
    )
    sc = SimulationSpec(
        backend="emt",
        measurement=meas,
        epll=spec or EpllSpec(),
        t_end_s=0.4,
        dt_s=2e-4,
        rtol=1e-9,
        atol=1e-7,
        events=events,
    )
    res = get_simulator("emt", "cvodes").run(cfg, system, op, sc)
    i0 = int(np.searchsorted(res.t_s, 0.02)) + 5
    if res.t_s.size < i0 + 60:
        return complex("nan"), float("nan")
    keys = [k for k in res.outputs if k.endswith((".p_w", ".q_var")) and not k.startswith("load")]
    x = np.array([res.outputs[k] for k in keys])
    dev = np.abs(x - x[:, [i0 - 6]]).max(axis=0) / np.abs(op.p_w + 1j * op.q_var).min()
    over = np.flatnonzero(dev[i0:] > EPLL_LINEAR_LIMIT)
    i1 = i0 + int(over[0]) if over.size else x.shape[1]
    ident = matrix_pencil(np.diff(x[:, i0:i1:5], axis=1), 1e-3, order=12)
    return _least_damped_identified(ident, meas == "epll"), float(res.t_s[i1 - 1])


def paper_scenario(case: str, variant: str) -> str:
    """The verdict of the paper's scenario (+10 % P0 of DG2 and +10 % Q0 of DG3 at 0.5 s, EMT
    to 1.0 s, case I's [simulation] table on both cases) with the variant's chain: the slowest
    settling time after the steps (docs/metrics.md: P, Q in ±2 % of the commanded step, f in
    ±10 mHz), or the verdict's first reason."""
    quasi_static = variant == QUASI_STATIC_RUN
    meas, spec, droop, h = VARIANTS["lowpass" if quasi_static else variant]
    cfg = _config(case, spec, droop, h)
    base = _config("paper_case1", None, {}, 1)
    system = system_from_config(cfg)
    op = operating_point(system)
    sc = SimulationSpec(
        backend="phasor" if quasi_static else "emt",
        fidelity="quasi_static" if quasi_static else cfg.model.fidelity,
        measurement=meas,
        epll=spec or EpllSpec(),
        t_end_s=1.0,
        dt_s=1e-4,
        rtol=1e-8,
        atol=1e-6,
        events=tomllib_events(base),
    )
    res = get_simulator(sc.backend, "cvodes").run(cfg, system, op, sc)
    v = validate_run(cfg, system, op, sc, res)
    if v.passed:
        return f"pass, settles in {max(v.settling_time_s.values()) * 1e3:.0f} ms"
    return "fail: " + v.reasons[0]


def tomllib_events(base) -> tuple[EventSpec, ...]:
    """The paper's steps (case I's ``[simulation.events]``)."""
    doc = tomllib.loads((ROOT / "configs" / "paper_case1.toml").read_text())
    return tuple(
        EventSpec(
            ev["t_s"],
            next(k for k in ev if k.endswith(("_rel", "_w", "_var"))),
            ev["inverter"],
            ev[next(k for k in ev if k.endswith(("_rel", "_w", "_var")))],
        )
        for ev in doc["simulation"]["events"]
    )


def _fmt(z: complex) -> str:
    if not np.isfinite(z):
        return "—"
    return f"{z.real:+.2f} ± {abs(z.imag):.2f}j"


#: The variants whose run of the paper's scenario is reported.
SCENARIO_VARIANTS = (
    QUASI_STATIC_RUN,
    "lowpass",
    "epll A0 LL",
    "epll A0 phase",
    "epll three-phase A0 LL",
    "epll three-phase A0 phase",
    "epll three-phase sum A0 LL",
    "epll three-phase fast (k1, ωn ×10)",
    "epll three-phase A0 LL, the E-PLL is the filter (k1 = wf/√2)",
    "epll three-phase A0 phase, the E-PLL is the filter (k1 = wf/√2)",
    "epll three-phase A0 LL, the E-PLL is the filter, ωn tied to wf (75.4)",
)


def _stable(z: complex) -> str:
    return "—" if not np.isfinite(z) else ("yes" if z.real < 0 else "no")


def case_rows(case: str) -> dict[str, tuple[complex, complex | None, float]]:
    """variant → (A's least-damped mode, EMT's identified one or None (A only), window end)."""
    out = {}
    for v in VARIANTS:
        lam = least_damped_a(case, v)
        out[v] = (lam, *emt_mode(case, v)) if v in EMT_VARIANTS else (lam, None, float("nan"))
    return out


def robustness(rows: dict[str, tuple[complex, complex | None, float]]) -> str:
    """The single-phase chain under every reading tried, one change at a time: does it grow
    in A and in EMT (the second model)?"""
    grows = [rows[v][0].real > 0 and rows[v][1].real > 0 for v in SINGLE_PHASE_READINGS]
    a_min = min(rows[v][0].real for v in SINGLE_PHASE_READINGS)
    e_min = min(rows[v][1].real for v in SINGLE_PHASE_READINGS)
    return (
        f"Single-phase chain, {len(grows)} readings (one change at a time from `epll A0 LL`): "
        f"grows in A and in EMT under {sum(grows)} of {len(grows)}; slowest growth "
        f"{a_min:+.2f} 1/s (A), {e_min:+.2f} 1/s (EMT)."
    )


def tables() -> str:
    out = []
    for case, label in (("paper_case1", "I"), ("paper_case2", "II")):
        out.append(f"### Case {label} (kp, kv, wf of the paper unless the row says otherwise)\n")
        out.append(
            "| chain | A: least-damped mode (1/s) | EMT, same chain: identified "
            "(window end) | stable (A / EMT) |"
        )
        out.append("|---|---|---|---|")
        rows = case_rows(case)
        for v, (lam, z, t1) in rows.items():
            if z is None:
                out.append(f"| {v} | {_fmt(lam)} | (A only) | {_stable(lam)} / — |")
            else:
                out.append(
                    f"| {v} | {_fmt(lam)} | {_fmt(z)} ({t1:.3f} s) | "
                    f"{_stable(lam)} / {_stable(z)} |"
                )
        out.append("\n" + robustness(rows) + "\n")
        out.append(f"The paper's scenario in EMT (case I's steps at 0.5 s, to 1.0 s), {label}:\n")
        for v in SCENARIO_VARIANTS:
            out.append(f"- {v}: {paper_scenario(case, v)}")
        z = _least_damped(run_analysis(_config(case, None, {}, 1)).paper.modes)
        out.append(f"\nThe paper's A (quasi_static, low-pass): {_fmt(z)}.\n")
    return "\n".join(out) + "\n"


#: Designs of case I with the E-PLL-filter chain (A0 phase, three-phase E-PLLs whose k1 = 200
#: only sets the band of ``wf = "epll"``, [√2·k1/10, √2·k1] = [28.3, 282.8] rad/s).
DESIGN_MODEL = {
    "fidelity": "dynamic_network_epll",
    "epll": {"a0_v": A0_PHASE, "k1": 200.0, "chain": "three_phase", "filter": "epll"},
}
DESIGNS = {
    "max_damping, the paper's kp = kv = 5e-4 fixed, wf per inverter": {
        "objective": "max_damping", "kp": 5e-4, "kv": 5e-4, "per_inverter": ["wf"],
    },
    "max_damping, kp ∈ [1e-4, 2e-3], kv ∈ [1e-5, 2e-3], wf per inverter": {
        "objective": "max_damping", "kp": [1e-4, 2e-3], "kv": [1e-5, 2e-3],
        "per_inverter": ["kp", "kv", "wf"],
    },
    "max_decay, kp ∈ [1e-4, 2e-3], kv ∈ [1e-5, 2e-3], wf per inverter": {
        "objective": "max_decay", "kp": [1e-4, 2e-3], "kv": [1e-5, 2e-3],
        "per_inverter": ["kp", "kv", "wf"],
    },
}  # fmt: skip


def design_rows() -> str:
    """The designs of case I with the E-PLL-filter chain (``[design] fidelity =
    "dynamic_network_epll"``, ``wf = "epll"``, ipopt, 8 starts, seed 1): the status, the designed
    gains' margins on the level (counted modes, and every mode) and the main job's EMT
    validation with the chain (``emt_epll``)."""
    from droopdesign.pipeline.design import run_design

    out = [
        "| design | status | designed kp, kv, wf (DG1, DG2, DG3) | A: min ζ / decay 1/s "
        "(counted) | A: least-damped mode, every mode | EMT with the chain |",
        "|---|---|---|---|---|---|",
    ]
    for label, keys in DESIGNS.items():
        doc = tomllib.loads((ROOT / "configs" / "paper_case1.toml").read_text())
        doc["model"] = DESIGN_MODEL
        doc["design"] = {"fidelity": "dynamic_network_epll", "wf": "epll", "starts": 8}
        doc["design"].update(keys, seed=1)
        config = parse_config(to_toml(doc), "case1-filter-design")
        run = run_design(config)
        modes = run_analysis(run.designed).level("dynamic_network_epll").modes
        zeta, decay = modes.margins(min_share=config.design.min_share)
        gains = "; ".join(f"{i.kp:.3g}, {i.kv:.3g}, {i.wf:.1f}" for i in run.designed.inverters)
        emt = dict(zip(run.validation_labels, run.validations, strict=True))["emt_epll"].verdict
        settle = max(emt.settling_time_s.values()) if emt.settling_time_s else float("nan")
        said = "pass" if emt.passed else "fail: " + emt.reasons[0]
        said += f" (slowest settling {1e3 * settle:.0f} ms)" if emt.passed else ""
        out.append(
            f"| {label} | {run.status} | {gains} | {zeta:.3f} / {decay:.2f} | "
            f"{_fmt(_least_damped(modes))} | {said} |"
        )
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(design_rows() if sys.argv[1:] == ["--design"] else tables())
