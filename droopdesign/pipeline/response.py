"""Response of a design against the config's gains: performance limits, before and after.

A design run simulates every validation scenario twice, with the config's gains (*before*) and
with the designed ones (*after*), on the same scenario and backend; `trade` lists what the
design gains and gives up: worst settling time, largest overshoot, summed ISE, the largest
frequency deviation of the run (its nadir or zenith), the largest voltage excursion, RoCoF, and the steady-state frequency
and voltage deviation and sharing errors of the load step (`sharing_figures`). The
``[design.performance]`` limits (`droopdesign.config.performance`) are judged on the *after*
runs' metrics, apart from the verdict (agreement with A).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize

from droopdesign._arrays import frozen
from droopdesign._interrupt import native_stderr
from droopdesign.config import Config
from droopdesign.config.performance import LIMITS, PerformanceSpec
from droopdesign.model import operating_point, system_from_config
from droopdesign.pipeline.simulate import SimulationRun
from droopdesign.simulate import get_simulator
from droopdesign.validate import Verdict
from droopdesign.validate.metrics import response_metrics

#: The response figures a design trades (metric summary keys), smaller is better for each.
TRADED = (
    "worst_settling_time_s",
    "max_overshoot_pct",
    "ise_sum_s",
    "f_max_deviation_hz",
    "v_max_deviation_v",
    "rocof_max_hz_s",
)
#: The steady-state figures of the load step (`sharing_figures` keys, compared in magnitude).
STEADY = (
    "frequency_deviation_hz",
    "voltage_deviation_v",
    "p_sharing_error",
    "q_sharing_error",
)

#: The output a worst-case figure names.
_AT = {
    "worst_settling_time_s": "worst_settling_output",
    "max_overshoot_pct": "max_overshoot_output",
}


def performance_reasons(perf: PerformanceSpec | None, label: str, verdict: Verdict) -> list[str]:
    """One reason per ``[design.performance]`` limit the run `verdict` breaks (none without
    limits; a run without metrics, failed or diverged, fails the verdict already)."""
    if perf is None or verdict.metrics is None:
        return []
    s = verdict.metrics.summary()
    out = []
    for key, field, sense, unit in LIMITS:
        limit = getattr(perf, field)
        if limit is None:
            continue
        value = s[key]
        broken = value > limit if sense == "max" else value < limit
        if broken:
            where = s.get(_AT.get(key, ""))
            at = f" ({where})" if where else ""
            rule = "≤" if sense == "max" else "≥"
            out.append(
                f"{label} response: {key} = {value:.6g} {unit}{at} breaks "
                f"design.performance.{field} {rule} {limit:g} {unit}"
            )
    return out


def trade(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """{figure: {before, after, change, better}} for the metric summaries `before`, `after`
    (`TRADED`, smaller is better)."""
    out = {}
    for key in TRADED:
        b, a = float(before[key]), float(after[key])
        out[key] = {"before": b, "after": a, "change": a - b, "better": a < b}
    return out


def steady_trade(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """{figure: {before, after, better}} of the load step's steady-state figures (in
    magnitude); empty when either step has no equilibrium."""
    if "error" in before or "error" in after:
        return {}
    out = {}
    for key in STEADY:
        b, a = abs(float(before[key])), abs(float(after[key]))
        out[key] = {"before": b, "after": a, "change": a - b, "better": a < b}
    return out


def before_after(
    labels: tuple[str, ...],
    before: tuple[Verdict, ...],
    after: tuple[Verdict, ...],
    sharing_before: dict[str, Any],
    sharing_after: dict[str, Any],
) -> dict[str, Any]:
    """The record's ``before_after``: per validation label the two metric summaries and the
    trade, then the steady-state trade of the load step."""
    runs = {}
    for label, vb, va in zip(labels, before, after, strict=True):
        if vb.metrics is None or va.metrics is None:
            runs[label] = {
                "before_verdict": "pass" if vb.passed else "fail",
                "after_verdict": "pass" if va.passed else "fail",
                "note": "a run without response metrics (failed): nothing to compare",
            }
            continue
        sb, sa = vb.metrics.summary(), va.metrics.summary()
        runs[label] = {
            "before": sb,
            "after": sa,
            "before_verdict": "pass" if vb.passed else "fail",
            "after_verdict": "pass" if va.passed else "fail",
            "trade": trade(sb, sa),
        }
    return {"runs": runs, "steady_state": steady_trade(sharing_before, sharing_after)}


#: The figures the time-domain objective weighs, each relative to the config's gains' run.
OBJECTIVE_FIGURES = ("worst_settling_time_s", "max_overshoot_pct", "ise_sum_s")
#: Weight of the mean ratio added to the largest one (breaks ties of the max, keeps it moving).
MEAN_WEIGHT = 0.05
#: Loss of a design whose run fails (diverges, or the solver stops).
FAILED_LOSS = 1e3


def response_loss(summary: dict[str, Any] | None, reference: dict[str, Any]) -> float:
    """The time-domain objective: the largest of settling, overshoot and summed ISE, each
    relative to `reference` (the config's gains' run), plus `MEAN_WEIGHT` times their mean;
    below 1 + `MEAN_WEIGHT` only for a run better than the reference on all three."""
    if summary is None:
        return FAILED_LOSS
    ratios = [float(summary[k]) / max(float(reference[k]), 1e-12) for k in OBJECTIVE_FIGURES]
    return float(max(ratios) + MEAN_WEIGHT * np.mean(ratios))


def scenario_summary(config: Config, reference: SimulationRun) -> dict[str, Any] | None:
    """The metric summary of `config`'s run of `reference`'s scenario, judged with the
    reference run's steps, floors and moving outputs (one yardstick for every design); None
    when the run fails. Only the simulator and the metrics: no verdict."""
    ref = reference.verdict.metrics
    if ref is None:
        return None
    sc = reference.scenario
    system = system_from_config(config)
    op = operating_point(system)
    with native_stderr():  # CVODES' own lines: the result's message says it, once
        res = get_simulator(sc.backend, sc.solver).run(config, system, op, sc)
    if res.status != "ok":
        return None
    t = res.t_s
    t_first = min([ev.t_s for ev in sc.events], default=0.0)
    t_last = max([ev.t_s for ev in sc.events], default=0.0)
    i_first = max(int(np.searchsorted(t, t_first, side="right")) - 1, 0)
    i_event = max(int(np.searchsorted(t, t_last, side="right")) - 1, 0)
    outs = {k: res.outputs[k] for k in ref.steps}
    if not all(np.all(np.isfinite(y)) for y in outs.values()):
        return None
    m = response_metrics(
        t,
        outs,
        steps=ref.steps,
        floors=ref.floors,
        scales=ref.steps,
        i_event=i_event,
        i_first=i_first,
        f_nominal_hz=ref.f_nominal_hz,
        moving=ref.moving,
    )
    return m.summary()


@dataclass(frozen=True)
class ResponseSearch:
    """The time-domain search of a ``response`` design.

    Attributes
    ----------
    z : ndarray
        The best design found (unit box).
    loss : float
        Its `response_loss`.
    start : str
        Where the search started (``surrogate`` or ``config``).
    start_losses : dict
        `response_loss` of the surrogate's design and of the config's gains.
    reference : dict
        The config's gains' metric summary (the yardstick).
    evaluations : int
        Simulations run by the search.
    history : ndarray, shape (k, 2)
        [evaluations so far, best loss so far].
    """

    z: np.ndarray
    loss: float
    start: str
    start_losses: dict[str, float]
    reference: dict[str, Any]
    evaluations: int
    history: np.ndarray


def response_search(
    loss_of_z: Callable[[np.ndarray], float],
    starts: dict[str, np.ndarray],
    reference: dict[str, Any],
    max_evaluations: int,
) -> ResponseSearch:
    """Bounded Nelder–Mead on `loss_of_z` (the simulated `response_loss` of a design in the
    unit box) from the best of `starts`, at most `max_evaluations` simulations in all."""
    seen: list[tuple[float, np.ndarray]] = []

    def f(z: np.ndarray) -> float:
        z = np.clip(np.asarray(z, float), 0.0, 1.0)
        val = loss_of_z(z)
        seen.append((val, z))
        return val

    start_losses = {k: f(z) for k, z in starts.items()}
    name = min(start_losses, key=start_losses.get)
    z0 = np.clip(np.asarray(starts[name], float), 0.0, 1.0)
    budget = max_evaluations - len(seen)
    if budget > z0.size:
        simplex = np.vstack([z0] + [_vertex(z0, j) for j in range(z0.size)])
        scipy.optimize.minimize(
            f,
            z0,
            method="Nelder-Mead",
            bounds=[(0.0, 1.0)] * z0.size,
            options={"maxfev": budget, "initial_simplex": simplex, "xatol": 1e-3, "fatol": 1e-4},
        )
    best = np.minimum.accumulate([v for v, _ in seen])
    k = int(np.argmin([v for v, _ in seen]))
    return ResponseSearch(
        z=frozen(seen[k][1]),
        loss=float(seen[k][0]),
        start=name,
        start_losses=start_losses,
        reference=reference,
        evaluations=len(seen),
        history=frozen(np.column_stack([np.arange(1, len(seen) + 1), best])),
    )


#: Initial simplex edge of the search (unit-box units).
SIMPLEX_STEP = 0.1


def _vertex(z0: np.ndarray, j: int) -> np.ndarray:
    v = z0.copy()
    v[j] = v[j] + SIMPLEX_STEP if v[j] + SIMPLEX_STEP <= 1.0 else v[j] - SIMPLEX_STEP
    return v
