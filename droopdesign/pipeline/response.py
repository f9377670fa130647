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
Its search (`screened_search`) runs COBYLA on the linear step response of the scenario
(`LinearScreen`: the level's linear model in the set-points, judged by the same metric
functions as a simulation, `judged_summary`) and simulates only the designs it proposes; where
the scenario has no linear screen, COBYLA runs on the simulations (`response_search`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.optimize

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign._interrupt import native_stderr
from droopdesign.analysis.linear_response import (
    OUTPUTS,
    LinearForm,
    has_droop_layout,
    linear_form,
    step_responses,
)
from droopdesign.config import Config
from droopdesign.config.performance import LIMITS, PerformanceSpec
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.levels import build_level
from droopdesign.pipeline.simulate import SimulationRun
from droopdesign.simulate import get_simulator
from droopdesign.simulate.schedule import segments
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
    reference run's reference steps (one yardstick for every design, `judged_summary`); None
    when the run fails. Only the simulator and the metrics: no verdict."""
    if reference.verdict.metrics is None:
        return None
    sc = reference.scenario
    system = system_from_config(config)
    op = operating_point(system)
    with native_stderr():  # CVODES' own lines: the result's message says it, once
        res = get_simulator(sc.backend, sc.solver).run(config, system, op, sc)
    if res.status != "ok":
        return None
    return judged_summary(reference, res.t_s, res.outputs)


def judged_outputs(reference: SimulationRun) -> tuple[str, ...]:
    """The outputs the reference run's metrics judge (P, Q, f, |V| of every inverter)."""
    ref = reference.verdict.metrics
    if ref is None:
        return ()
    return tuple(dict.fromkeys((*ref.settling_time_s, *ref.f_peak_mhz, *ref.v_deviation_pct)))


def event_indices(reference: SimulationRun, t: np.ndarray) -> tuple[int, int]:
    """(i_first, i_event): the last samples of `t` at or before the first and the last event
    of the reference run's scenario (docs/metrics.md)."""
    events = reference.scenario.events
    t_first = min([ev.t_s for ev in events], default=0.0)
    t_last = max([ev.t_s for ev in events], default=0.0)
    i_first = max(int(np.searchsorted(t, t_first, side="right")) - 1, 0)
    i_event = max(int(np.searchsorted(t, t_last, side="right")) - 1, 0)
    return i_first, i_event


def judged_summary(
    reference: SimulationRun, t: np.ndarray, outputs: dict[str, np.ndarray]
) -> dict[str, Any] | None:
    """The metric summary (`droopdesign.validate.metrics.response_metrics`) of a response
    `outputs` (output key ↦ samples at `t`, s) of the reference run's scenario, with the
    reference run's reference steps and nominal values: a simulation's and the linear
    screen's (`LinearScreen`) alike. None when a judged output is not finite."""
    ref = reference.verdict.metrics
    if ref is None:
        return None
    outs = {k: outputs[k] for k in judged_outputs(reference)}
    if not all(np.all(np.isfinite(y)) for y in outs.values()):
        return None
    i_first, i_event = event_indices(reference, t)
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
        figures (what faster settling costs: `binding_guards`); of a screened search
        (`screened_search`) the screen's corrected figures of the designs it tried.
    screened : int
        Linear step responses the screen evaluated (0: no screen).
    how : str
        How the search went (the record's ``response_search``).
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
    screened: int = 0
    how: str = "COBYLA on the simulations"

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
#: How far below 1 COBYLA holds each guarded ratio (not the loss's threshold): 10× the
#: backends' own disagreement on a ratio (phasor against EMT: ~1e-8 of the frequency peak's
#: on the paper's case I), so that a design held in the searched scenario holds in the
#: other validations too; COBYLA otherwise ends on the constraint's boundary.
GUARD_MARGIN = 1e-7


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
        return lambda z: 1.0 - GUARD_MARGIN - trial(z)[1].get(k, 2.0)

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


#: The linear outputs (`droopdesign.analysis.linear_response.OUTPUTS`) as a simulation names
#: them, with the factor from the linear output's unit: Δω (rad/s) → Δf (Hz).
SIMULATED = {
    "p_w": ("p_w", 1.0),
    "q_var": ("q_var", 1.0),
    "omega_rad_s": ("f_hz", 1.0 / (2.0 * np.pi)),
    "e_v": ("v_ll_v", 1.0),
}
#: The figures the screen corrects by the simulation's own (`screened_search`).
SCREENED_FIGURES = (*OBJECTIVE_FIGURES, *GUARDED_FIGURES)
#: Most designs a screened search confirms by simulation before it takes the simulations'
#: own COBYLA (`response_search`) for the rest of its budget.
MAX_CONFIRMATIONS = 4
#: Linear step responses per COBYLA stage of the screen.
SCREEN_EVALUATIONS = 60


@dataclass(frozen=True)
class LinearScreen:
    """The linear step response of the reference run's scenario as a function of the design:
    the level's linear model in the set-points (`droopdesign.analysis.linear_response`,
    batched over designs by the level's affine A), on the reference run's output grid, each
    output its value before the first event plus the linear response, judged by the same
    metrics as a simulation (`judged_summary`).

    Attributes
    ----------
    form : LinearForm
        The level's (A, B, C, D) as functions of the gains.
    gains : callable
        z (k, d) (unit box) → gains (3, k, n): kp (rad/s per W), kv (V per var), wf (rad/s).
    basis_scale : float
        kv over the level's kv' (V LL rms per var).
    steps : tuple of (float, ndarray)
        The scenario's set-point steps (t_e (s), ΔP0_1, ΔQ0_1, … (W, var)).
    rows : dict
        Judged output key → (row of C, factor to its unit).
    base : dict
        Judged output key → its value before the first event (the reference run's).
    reference : SimulationRun
        The config's gains' run (its grid, events and reference steps).
    at_config : dict or None
        The screen's summary at the config's gains.
    """

    form: LinearForm
    gains: Callable[[np.ndarray], np.ndarray]
    basis_scale: float
    steps: tuple[tuple[float, np.ndarray], ...]
    rows: dict[str, tuple[int, float]]
    base: dict[str, float]
    reference: SimulationRun
    at_config: dict[str, Any] | None = None

    def summaries(self, z: np.ndarray) -> list[dict[str, Any] | None]:
        """The metric summary of the linear response of every design z (k, d) (None where
        its eigenvectors are too ill-conditioned or its response is not finite)."""
        kp, kv, wf = self.gains(np.atleast_2d(np.asarray(z, float)))
        return self.at_gains(kp, kv, wf)

    def at_gains(
        self, kp: np.ndarray, kv: np.ndarray, wf: np.ndarray
    ) -> list[dict[str, Any] | None]:
        """`summaries` at the gains (k, n): kp (rad/s per W), kv (V per var), wf (rad/s)."""
        a, b, d = self.form.matrices(kp, np.asarray(kv, float) / self.basis_scale, wf)
        t = np.asarray(self.reference.result.t_s, float)
        # from the first event's sample on: all the metrics read (the response is 0 before)
        t = t[event_indices(self.reference, t)[0] :]
        resp = step_responses(a, b, self.form.c, d, t, self.steps)
        out: list[dict[str, Any] | None] = []
        for y, ok in zip(resp.y, resp.ok, strict=True):
            outs = {k: self.base[k] + f * y[row] for k, (row, f) in self.rows.items()}
            out.append(judged_summary(self.reference, t, outs) if ok else None)
        return out


def linear_screen(
    config: Config, reference: SimulationRun, gains: Callable[[np.ndarray], np.ndarray], d: int
) -> LinearScreen | str:
    """The `LinearScreen` of `reference`'s scenario (`config`: the scenario's config with the
    config's gains; `gains`: the map of the `d` design variables to kp, kv, wf), or why there
    is none (a str): the design varies more than kp, kv, wf (a virtual impedance), the
    scenario is not a phasor run, its equilibrium moves with the gains (``droop`` mode), it
    switches the network, its level has no droop states to take the set-points from
    (`has_droop_layout`), a gain is 0, or the screen's response at the config's gains is
    refused."""
    if np.shape(gains(np.zeros((1, d))))[0] != 3:
        return "the design varies more than kp, kv and wf"
    sc = reference.scenario
    if sc.backend != names.PHASOR or reference.verdict.metrics is None:
        return f"the {sc.backend} scenario is judged by its own model only"
    system = system_from_config(config)
    if not system.fixed_equilibrium:
        return "the equilibrium moves with the gains (droop mode)"
    op = operating_point(system)
    segs = segments(config, system, op, sc)
    if any(seg.network_event >= 0 for seg in segs):
        return "the scenario switches the network"
    model = build_level(sc.fidelity, config, system)
    inverters = system.network.inverter_names
    if not has_droop_layout(model, inverters):
        return f"the {sc.fidelity} level has no [Δω, e_d, e_q] states per inverter"
    try:
        form = linear_form(model, config.setpoint)
    except ValueError as exc:
        return str(exc)
    t = np.asarray(reference.result.t_s, float)
    i_first, _ = event_indices(reference, t)
    index = {f"{inv}.{SIMULATED[q][0]}": (4 * i + j, SIMULATED[q][1])
             for i, inv in enumerate(inverters) for j, q in enumerate(OUTPUTS)}  # fmt: skip
    judged = judged_outputs(reference)
    if not set(judged) <= set(index):
        return "the scenario judges outputs the linear model does not have"
    screen = LinearScreen(
        form=form,
        gains=gains,
        basis_scale=float(system.basis_scale),
        steps=_setpoint_steps(op, segs),
        rows={k: index[k] for k in judged},
        base={k: float(reference.result.outputs[k][i_first]) for k in judged},
        reference=reference,
    )
    g = system.gains
    at = screen.at_gains(*(np.asarray(x, float)[None] for x in (g.kp, g.kv, g.wf)))[0]
    if at is None:
        return "the linear response at the config's gains is refused (ill-conditioned)"
    return replace(screen, at_config=at)


def _setpoint_steps(op: Any, segs: list) -> tuple[tuple[float, np.ndarray], ...]:
    """(t_e, Δu) per segment whose set-points differ from the previous one's (the first
    segment against the operating point's), Δu = ΔP0_1, ΔQ0_1, ΔP0_2, … (W, var)."""
    p0, q0 = np.asarray(op.p0_w, float), np.asarray(op.q0_var, float)
    out = []
    for seg in segs:
        dp, dq = np.asarray(seg.p0_w) - p0, np.asarray(seg.q0_var) - q0
        if np.any(dp != 0) or np.any(dq != 0):
            out.append((float(seg.t0), frozen(np.ravel(np.column_stack([dp, dq])))))
        p0, q0 = np.asarray(seg.p0_w, float), np.asarray(seg.q0_var, float)
    return tuple(out)


def screened_search(
    screen: LinearScreen,
    simulate: Callable[[np.ndarray], dict[str, Any] | None],
    margin: Callable[[np.ndarray], float],
    starts: dict[str, np.ndarray],
    reference: dict[str, Any],
    max_evaluations: int,
    known: dict[bytes, dict[str, Any]] | None = None,
) -> ResponseSearch:
    """`response_search` on the linear screen, each design it proposes confirmed by simulation.

    The starts are simulated (as `response_search` does), but for those whose run is `known`
    (the config's gains: the yardstick's own run). Every `SCREENED_FIGURES` figure F of the
    screen is corrected by the simulation's own error at the design z_c last simulated (at
    first the best start): F(z) ≈ F_lin(z) + F_sim(z_c) − F_lin(z_c), exact at z_c. COBYLA
    (`response_search`) on those figures from z_c finds a design; one simulation confirms it
    and it becomes z_c, until the screen's best is z_c itself (the corrected screen agrees
    with the simulation there and finds nothing better nearby) or `MAX_CONFIRMATIONS`
    designs are simulated. The design is the best simulated one. Where the screen does not
    settle on the best design simulated, or finds nothing better than the config's gains,
    the simulations' own COBYLA (`response_search`) goes on from the best of them with the
    rest of `max_evaluations`: the screen proposes, the simulation always decides.

    Parameters
    ----------
    screen : LinearScreen
    simulate : callable
        z → the run's metric summary (None when it fails).
    margin : callable
        z → the margin of any further requirement (≥ 0 when met; a design below it is not
        simulated and counts as failed).
    starts : dict
        Named designs (unit box) to start from.
    reference : dict
        The config's gains' metric summary (the yardstick).
    max_evaluations : int
        Most simulations in all.
    known : dict, optional
        z.tobytes() (a start, clipped to the box) → the metric summary of its run, already
        simulated (not counted).
    """
    scr = _Screened(screen, margin, reference)
    clipped = {k: np.clip(np.asarray(z, float), 0.0, 1.0) for k, z in starts.items()}
    sims = _Simulations(simulate, scr.margin, reference, max_evaluations)
    for key, summary in (known or {}).items():
        sims.know(np.frombuffer(key), summary)
    start_losses = {}
    for name, z in clipped.items():  # the starts simulated, as `response_search` does
        sims.run(z)
        start_losses[name] = sims.runs[z.tobytes()][0]
    name = min(start_losses, key=start_losses.get)
    started = sims.count
    settled = _confirmations(scr, sims, clipped[name])
    confirmed = sims.count - started
    how = (
        f"COBYLA on {len(scr.cache)} linear step responses, {confirmed} "
        f"design{'' if confirmed == 1 else 's'} confirmed by simulation"
    )
    if not settled or sims.runs[sims.best_key()][0] >= response_loss(reference, reference):
        # the screen did not settle, or found nothing better: the simulations decide the rest
        before = sims.count
        response_search(sims.trial, {"screened": sims.runs[sims.best_key()][1]}, reference,
                        max_evaluations)  # fmt: skip
        how += f"; then COBYLA on {sims.count - before} more simulations"
    return sims.result(name, start_losses, scr.tried, how, len(scr.cache))


def _confirmations(scr: _Screened, sims: _Simulations, zc: np.ndarray) -> bool:
    """The screen's proposals from `zc` on, each simulated and the next z_c (the loop of
    `screened_search`); whether it settled on the best design simulated."""
    started = sims.count
    while sims.count - started < MAX_CONFIRMATIONS and sims.count < sims.limit:
        sc, at = sims.runs[zc.tobytes()][2], scr.linear(zc)
        if sc is None or at is None:
            return False
        correction = {k: float(sc[k]) - float(at[k]) for k in SCREENED_FIGURES}
        found = response_search(scr.trial(correction), {"last": zc}, scr.reference,
                                SCREEN_EVALUATIONS)  # fmt: skip
        z = np.asarray(found.z, float)
        if z.tobytes() == zc.tobytes():  # nothing better by the screen corrected here
            return zc.tobytes() == sims.best_key()
        if z.tobytes() in sims.runs:  # back to a design simulated before: no progress
            return False
        sims.run(z)
        zc = z
    return False


class _Screened:
    """The linear screen of a `screened_search`: each design's linear response once, its
    margin once, and the designs tried with their corrected figures."""

    def __init__(self, screen: LinearScreen, margin: Callable, reference: dict[str, Any]):
        self.screen, self._margin, self.reference = screen, margin, reference
        self.cache: dict[bytes, dict[str, Any] | None] = {}
        self.margins: dict[bytes, float] = {}
        self.tried: list[dict[str, float]] = []

    def linear(self, z: np.ndarray) -> dict[str, Any] | None:
        """The screen's metric summary of design z (None: refused), each design on its own
        (a batch's BLAS products may round differently with its size, and COBYLA's path
        follows the last bits: the same design, the same figures, in any run)."""
        key = z.tobytes()
        if key not in self.cache:
            self.cache[key] = self.screen.summaries(z[None])[0]
        return self.cache[key]

    def margin(self, z: np.ndarray) -> float:
        key = z.tobytes()
        if key not in self.margins:
            self.margins[key] = float(self._margin(z))
        return self.margins[key]

    def trial(self, correction: dict[str, float]) -> Callable:
        """`response_search`'s trial on the screen's figures plus `correction`."""

        def trial(z: np.ndarray) -> tuple[dict[str, Any] | None, float]:
            m = self.margin(z)
            s = self.linear(z) if m >= 0 else None
            if s is None:
                return None, m
            s = s | {k: float(s[k]) + correction[k] for k in SCREENED_FIGURES}
            self.tried.append(figure_ratios(s, self.reference))
            return s, m

        return trial


class _Simulations:
    """The simulations of a screened search: each design run once, at most `limit` runs."""

    def __init__(
        self, simulate: Callable, margin: Callable, reference: dict[str, Any], limit: int
    ) -> None:
        self.simulate, self.margin, self.reference, self.limit = simulate, margin, reference, limit
        self.runs: dict[bytes, tuple[float, np.ndarray, dict[str, Any] | None]] = {}
        self.order: list[float] = []

    @property
    def count(self) -> int:
        return len(self.order)

    def best_key(self) -> bytes:
        return min(self.runs, key=lambda k: self.runs[k][0])

    def know(self, z: np.ndarray, summary: dict[str, Any]) -> None:
        """Design z's run, already simulated (not counted), judged as `run` judges."""
        m = self.margin(z)
        loss = response_loss(summary, self.reference) if m >= 0 else FAILED_LOSS - m
        self.runs[z.tobytes()] = (loss, z, summary if m >= 0 else None)

    def run(self, z: np.ndarray) -> tuple[dict[str, Any] | None, float]:
        """The summary and margin of design z: simulated once (not at all below its margin;
        a failed design past `limit` simulations)."""
        key = z.tobytes()
        m = self.margin(z)
        if key not in self.runs:
            if self.count >= self.limit:
                return None, -1.0
            s = self.simulate(z) if m >= 0 else None
            loss = response_loss(s, self.reference) if m >= 0 else FAILED_LOSS - m
            self.runs[key] = (loss, z, s)
            self.order.append(loss)
        return self.runs[key][2], m

    def trial(self, z: np.ndarray) -> tuple[dict[str, Any] | None, float]:
        """`response_search`'s trial (z clipped to the box)."""
        return self.run(np.clip(np.asarray(z, float), 0.0, 1.0))

    def result(
        self,
        start: str,
        start_losses: dict[str, float],
        tried: list[dict[str, float]],
        how: str,
        screened: int,
    ) -> ResponseSearch:
        """The `ResponseSearch` of the best design simulated."""
        loss, z, s = self.runs[self.best_key()]
        ratios = {} if s is None else figure_ratios(s, self.reference)
        seen = tried + [figure_ratios(v[2], self.reference) for v in self.runs.values() if v[2]]
        fastest = min(seen, key=lambda r: max(r[k] for k in OBJECTIVE_FIGURES)) if seen else {}
        order = np.asarray(self.order, float)
        return ResponseSearch(
            z=frozen(z),
            loss=float(loss),
            start=start,
            start_losses=start_losses,
            reference=self.reference,
            evaluations=self.count,
            history=frozen(
                np.column_stack([np.arange(1, order.size + 1), np.minimum.accumulate(order)])
            ),
            ratios=ratios,
            fastest=dict(fastest),
            screened=screened,
            how=how,
        )
