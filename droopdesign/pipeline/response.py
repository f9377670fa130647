"""Response of a design against the config's gains: performance limits, before and after.

A design run simulates every validation scenario twice, with the config's gains (*before*) and
with the designed ones (*after*), on the same scenario and backend; `trade` lists what the
design gains and gives up, every figure of the metrics (`droopdesign.validate.metrics`,
docs/metrics.md) with the output it is worst at: the worst P and Q settling, overshoot and ISE
(against the event's commanded step), the summed P and Q ISE, the frequency's peak deviation,
RoCoF and settling, the voltage's deviation; and the steady-state frequency and voltage
deviation and sharing errors of the load step (`sharing_figures`). The ``[design.performance]``
limits (`droopdesign.config.performance`) are judged on the *after* runs' metrics, apart from
the verdict (agreement with A).

The ``response`` objective (`response_loss`) improves the worst P and Q settling time and holds
the overshoot, the ISE and the frequency's peak deviation no worse than the config's gains'.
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
from droopdesign.validate.metrics import WORST, response_metrics

#: The response figures a design trades (metric summary keys; smaller is better for each),
#: with the summary key of the output each is worst at (None: a sum or an extreme).
TRADED = (
    *((key, at) for key, at, _, _ in WORST),
    ("p_ise_sum_s", None),
    ("q_ise_sum_s", None),
)
#: The steady-state figures of the load step (`sharing_figures` keys, compared in magnitude).
STEADY = (
    "frequency_deviation_hz",
    "voltage_deviation_v",
    "p_sharing_error",
    "q_sharing_error",
)

#: The output a figure names.
_AT = {key: at for key, at in TRADED if at is not None}


def performance_reasons(perf: PerformanceSpec | None, label: str, verdict: Verdict) -> list[str]:
    """One reason per ``[design.performance]`` limit the run `verdict` breaks (none without
    limits; a run without metrics, failed or diverged, fails the verdict already)."""
    if perf is None or verdict.metrics is None:
        return []
    s = verdict.metrics.summary()
    out = []
    for field, keys, sense, unit in LIMITS:
        limit = getattr(perf, field)
        if limit is None:
            continue
        for key in keys:
            value = s[key]
            if value > limit if sense == "max" else value < limit:
                where = s.get(_AT.get(key, ""))
                at = f" ({where})" if where else ""
                rule = "≤" if sense == "max" else "≥"
                out.append(
                    f"{label} response: {key} = {value:.6g} {unit}{at} breaks "
                    f"design.performance.{field} {rule} {limit:g} {unit}"
                )
    return out


def trade(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """{figure: {before, after, change, better[, before_output, after_output]}} for the metric
    summaries `before`, `after` (`TRADED`, smaller is better; the outputs each is worst at)."""
    out = {}
    for key, at in TRADED:
        b, a = float(before[key]), float(after[key])
        out[key] = {"before": b, "after": a, "change": a - b, "better": a < b}
        if at is not None:
            out[key] |= {"before_output": before.get(at), "after_output": after.get(at)}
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
    """The record's ``before_after``: per validation label the two metric summaries (the worst
    output of each metric), every output's figures of both runs and the trade, then the
    steady-state trade of the load step."""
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
            "before_outputs": vb.metrics.to_dict()["outputs"],
            "after_outputs": va.metrics.to_dict()["outputs"],
            "before_verdict": "pass" if vb.passed else "fail",
            "after_verdict": "pass" if va.passed else "fail",
            "trade": trade(sb, sa),
        }
    return {"runs": runs, "steady_state": steady_trade(sharing_before, sharing_after)}


#: The figures the time-domain objective improves: the worst P and Q settling time, each
#: relative to the config's gains' run.
OBJECTIVE_FIGURES = ("p_settling_s", "q_settling_s")
#: The figures it holds no worse than the config's gains' (a penalty of `GUARD_WEIGHT` per
#: unit of excess ratio): the worst P and Q overshoot, the summed P and Q ISE, the frequency's
#: peak deviation.
GUARDED_FIGURES = ("p_overshoot_pct", "q_overshoot_pct", "p_ise_sum_s", "q_ise_sum_s", "f_peak_mhz")
#: The smallest reference of each figure a ratio divides by (a response that does not settle
#: out of its band or overshoot at all is not a zero to divide by): one output step's worth of
#: settling, 1 % overshoot, 1e-4 s ISE, 1 mHz.
RATIO_FLOORS = {
    "p_settling_s": 1e-3,
    "q_settling_s": 1e-3,
    "p_overshoot_pct": 1.0,
    "q_overshoot_pct": 1.0,
    "p_ise_sum_s": 1e-4,
    "q_ise_sum_s": 1e-4,
    "f_peak_mhz": 1.0,
}
#: Weight of the mean settling ratio added to the largest one (breaks ties of the max).
MEAN_WEIGHT = 0.05
#: Penalty per unit of excess ratio of a guarded figure: a design 0.001 % worse on one costs
#: 0.1 (a 10 % shorter settling does not pay for it): "no worse" is held to the figures'
#: numerical resolution (the backends agree to ~1e-5 of a figure), not traded.
GUARD_WEIGHT = 1e4
#: Loss of a design whose run fails (diverges, or the solver stops).
FAILED_LOSS = 1e3


def figure_ratios(summary: dict[str, Any], reference: dict[str, Any]) -> dict[str, float]:
    """Every objective and guarded figure of `summary` relative to `reference` (the config's
    gains' run), each reference at least its `RATIO_FLOORS`."""
    return {
        k: float(summary[k]) / max(float(reference[k]), RATIO_FLOORS[k])
        for k in (*OBJECTIVE_FIGURES, *GUARDED_FIGURES)
    }


def response_loss(summary: dict[str, Any] | None, reference: dict[str, Any]) -> float:
    """The time-domain objective: the larger of the worst P and Q settling times relative to
    `reference` (the config's gains' run), plus `MEAN_WEIGHT` times their mean, plus
    `GUARD_WEIGHT` times the summed excess over 1 of the `GUARDED_FIGURES`' ratios; below
    1 + `MEAN_WEIGHT` only for a run that settles faster and is no worse on any guarded
    figure."""
    if summary is None:
        return FAILED_LOSS
    r = figure_ratios(summary, reference)
    settle = [r[k] for k in OBJECTIVE_FIGURES]
    excess = sum(max(0.0, r[k] - 1.0) for k in GUARDED_FIGURES)
    return float(max(settle) + MEAN_WEIGHT * np.mean(settle) + GUARD_WEIGHT * excess)


def scenario_summary(config: Config, reference: SimulationRun) -> dict[str, Any] | None:
    """The metric summary of `config`'s run of `reference`'s scenario, judged with the
    reference run's reference steps (one yardstick for every design); None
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
    judged = (*ref.settling_time_s, *ref.f_peak_mhz, *ref.v_deviation_pct)
    outs = {k: res.outputs[k] for k in dict.fromkeys(judged)}
    if not all(np.all(np.isfinite(y)) for y in outs.values()):
        return None
    m = response_metrics(
        t,
        outs,
        steps=ref.steps,
        i_event=i_event,
        i_first=i_first,
        f_nominal_hz=ref.f_nominal_hz,
        v_nominal_v=ref.v_nominal_v,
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
    ratios : dict
        The best design's `figure_ratios` (empty when its run failed).
    fastest : dict
        The `figure_ratios` of the design tried that settled fastest, whatever its guarded
        figures (what faster settling costs: `binding_guards`).
    """

    z: np.ndarray
    loss: float
    start: str
    start_losses: dict[str, float]
    reference: dict[str, Any]
    evaluations: int
    history: np.ndarray
    ratios: dict[str, float]
    fastest: dict[str, float]

    def binding_guards(self) -> dict[str, float]:
        """The guarded figures the fastest-settling design tried made worse (ratio > 1), when
        the search found no design that settles faster with all of them held: what blocks
        it; empty otherwise."""
        r = self.ratios
        improved = bool(r) and max(r[k] for k in OBJECTIVE_FIGURES) < 1.0
        if (improved and all(r[k] <= 1.0 for k in GUARDED_FIGURES)) or not self.fastest:
            return {}
        return {k: v for k, v in self.fastest.items() if k in GUARDED_FIGURES and v > 1.0}


#: Initial step of the search (unit-box units; COBYLA's rhobeg).
SEARCH_STEP = 0.1


def response_search(
    trial_of_z: Callable[[np.ndarray], tuple[dict[str, Any] | None, float]],
    starts: dict[str, np.ndarray],
    reference: dict[str, Any],
    max_evaluations: int,
) -> ResponseSearch:
    """COBYLA on the worst P and Q settling ratio (`response_loss` without its penalty) with
    every `GUARDED_FIGURES` ratio ≤ 1 and the trial's margin ≥ 0 as constraints, from the best
    of `starts`, at most `max_evaluations` simulations in all (a design seen twice is not run
    again). COBYLA's linear models of the constraints follow the thin region where the guarded
    figures hold, where a penalized Nelder–Mead stalls at the config's gains (the paper's
    case I: 1.005 against 0.70 in 40 simulations).

    Parameters
    ----------
    trial_of_z : callable
        z (unit box) → (the run's metric summary or None when it fails, the margin of any
        further requirement: ≥ 0 when met, e.g. the E-PLL level's decay beyond its minimum).
    starts : dict
        Named designs (unit box) to start from.
    reference : dict
        The config's gains' metric summary.
    max_evaluations : int
    """
    seen: dict[bytes, tuple[float, np.ndarray, dict[str, float], float]] = {}
    order: list[float] = []

    def trial(z: np.ndarray) -> tuple[float, dict[str, float], float]:
        z = np.clip(np.asarray(z, float), 0.0, 1.0)
        key = z.tobytes()
        if key not in seen:
            if len(seen) >= max_evaluations:
                return FAILED_LOSS, {}, -1.0
            summary, margin = trial_of_z(z)
            loss = response_loss(summary, reference) if margin >= 0 else FAILED_LOSS - margin
            ratios = {} if summary is None else figure_ratios(summary, reference)
            seen[key] = (loss, z, ratios, margin)
            order.append(loss)
        loss, _, ratios, margin = seen[key]
        return loss, ratios, margin

    start_losses = {k: trial(z)[0] for k, z in starts.items()}
    name = min(start_losses, key=start_losses.get)
    z0 = np.clip(np.asarray(starts[name], float), 0.0, 1.0)
    if max_evaluations > len(seen) + z0.size:
        _cobyla(trial, z0, max_evaluations - len(seen))
    best = min(seen.values(), key=lambda v: v[0])
    tried = [v for v in seen.values() if v[2]]
    fastest = min(tried, key=lambda v: max(v[2][k] for k in OBJECTIVE_FIGURES))[2] if tried else {}
    return ResponseSearch(
        z=frozen(best[1]),
        loss=float(best[0]),
        start=name,
        start_losses=start_losses,
        reference=reference,
        evaluations=len(seen),
        history=frozen(
            np.column_stack([np.arange(1, len(order) + 1), np.minimum.accumulate(order)])
        ),
        ratios=dict(best[2]),
        fastest=dict(fastest),
    )


def _cobyla(trial: Callable, z0: np.ndarray, budget: int) -> None:
    """COBYLA from `z0`: objective the settling part of `response_loss`, constraints the
    guarded figures, the trial's margin and the unit box (every value from one simulation)."""

    def objective(z: np.ndarray) -> float:
        loss, r, _ = trial(z)
        if not r:
            return loss
        settle = [r[k] for k in OBJECTIVE_FIGURES]
        return float(max(settle) + MEAN_WEIGHT * np.mean(settle))

    def guard(k: str) -> Callable[[np.ndarray], float]:
        return lambda z: 1.0 - trial(z)[1].get(k, 2.0)

    cons = [{"type": "ineq", "fun": guard(k)} for k in GUARDED_FIGURES]
    cons.append({"type": "ineq", "fun": lambda z: trial(z)[2]})
    for j in range(z0.size):
        cons.append({"type": "ineq", "fun": lambda z, j=j: z[j]})
        cons.append({"type": "ineq", "fun": lambda z, j=j: 1.0 - z[j]})
    scipy.optimize.minimize(
        objective,
        z0,
        method="COBYLA",
        constraints=cons,
        options={"rhobeg": SEARCH_STEP, "maxiter": budget, "tol": 1e-4},
    )
