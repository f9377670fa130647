"""The validation verdict of a design: does the nonlinear run do what the linear model promised?

From one simulated scenario:
(a) the run finished and settled (every output flat over the final window);
(b) the settled outputs equal the equilibrium the model predicts for the final set-points and
    network (a droop power flow from the same E0, ω0 with the new P0, Q0);
(c) the response metrics after the last event (`droopdesign.validate.metrics`, docs/metrics.md:
    P and Q settling in a strict 2 % band, overshoot and ISE against the event's commanded
    step; the frequency's peak deviation, RoCoF and settling; the voltage's deviation);
(d) the modes identified from the response after the last event (matrix pencil) agree with the
    eigenvalues of A at the new equilibrium, for the well-excited modes;
(e) pass or fail, with every number behind it. A failed or diverging run is a ``fail``.

A response that grows is always a fail with the reason ``unstable: grows at … 1/s``, read from
its envelope (`droopdesign.validate.growth`), whatever the identification finds; an identified
pole is never a dominant (``strong``) mode when it lies outside the band the sampling resolves
or has no counterpart in the response (alone it explains less than half of ``mode_energy`` of
the response, `droopdesign.validate.pencil.explained_shares`). An identified mode's
``order_consistent`` says only that a higher model order finds it again: it says nothing about
its stability (its ``re``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from droopdesign import names
from droopdesign.analysis.levels import model_modes
from droopdesign.config import Config, SimulationSpec
from droopdesign.errors import InputError
from droopdesign.model import DroopSystem, OperatingPoint, operating_point
from droopdesign.model.dynamic import (
    build_dynamic_model,
    dynamic_network,
    dynamic_operating_point,
)
from droopdesign.model.dynamic_epll import (
    current_peaks,
    operating_point_current_peaks,
    operating_point_voltage_peaks,
    voltage_peaks,
)
from droopdesign.model.epll_filter import build_epll_level
from droopdesign.model.levels import build_level, build_quasi_static_model
from droopdesign.model.presets import build_preset, composed_law, level_preset
from droopdesign.names import EPLL, PHASOR, level_info
from droopdesign.simulate import SimulationResult
from droopdesign.simulate.schedule import Segment, event_config, segments
from droopdesign.validate.growth import Growth, envelope_growth
from droopdesign.validate.metrics import ResponseMetrics, reference_steps, response_metrics
from droopdesign.validate.pencil import explained_shares, matrix_pencil_orders

#: An identified pole is "order consistent" when the identification at a higher model order has
#: one within this fraction of its magnitude (a stabilization check, as in modal analysis).
ORDER_REL = 0.02

#: The most outputs the matrix pencil identifies from: the ones that move most relative to
#: their step. The Hankel matrix stacks one block per output, so its QR grows with their
#: number (400 outputs of a 100-inverter run: 6.8 s of a 10 s verdict); every shipped config
#: has no more (cigre_lv: 32), so its verdict is unchanged.
PENCIL_MAX_OUTPUTS = 32


@dataclass(frozen=True)
class Tolerances:
    """Thresholds of the verdict (fractions of each output's step unless said otherwise).

    Attributes
    ----------
    settle_band : float
        Band for "settled" and for the settling time (0.02 = 2 % of the step).
    equilibrium : float
        Largest accepted |final − predicted| (0.01 = 1 % of the step).
    mode_rel : float
        Largest accepted |λ_identified − λ_A| / |λ_A| for a well-excited mode.
    mode_energy : float
        Share of the response energy that makes a mode "well excited".
    floor_rel : float
        Absolute floor of every tolerance, relative to the output's scale (nominal |S|, V, f).
    final_window_s : float
        Length of the final window that must be flat (s).
    """

    settle_band: float = 0.02
    equilibrium: float = 0.01
    mode_rel: float = 0.05
    mode_energy: float = 0.05
    floor_rel: float = 1e-5
    final_window_s: float = 0.05


@dataclass(frozen=True)
class Verdict:
    """Pass or fail, with every number behind it (see the module docstring)."""

    passed: bool
    reasons: tuple[str, ...]
    simulation_status: str
    settled: bool
    equilibrium_error: dict[str, float]
    settling_time_s: dict[str, float]
    overshoot_pct: dict[str, float]
    predicted: dict[str, float]
    final: dict[str, float]
    identified_modes: list[dict[str, Any]]
    model_eigenvalues: list[complex]
    tolerances: Tolerances = field(default_factory=Tolerances)
    model_level: str = names.PAPER_LEVEL
    notes: tuple[str, ...] = ()
    growth: Growth | None = None
    metrics: ResponseMetrics | None = None

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "verdict": "pass" if self.passed else "fail",
            "reasons": list(self.reasons),
            "simulation_status": self.simulation_status,
            "settled": self.settled,
            "equilibrium_error_rel_step": self.equilibrium_error,
            "settling_time_s": self.settling_time_s,
            "overshoot_pct": self.overshoot_pct,
            "predicted_final": self.predicted,
            "simulated_final": self.final,
            "identified_modes": self.identified_modes,
            "model_level": self.model_level,
            "model_eigenvalues": [{"re": z.real, "im": z.imag} for z in self.model_eigenvalues],
            "tolerances": asdict(self.tolerances),
            "notes": list(self.notes),
            "growth": None if self.growth is None else self.growth.to_dict(),
            "response_metrics": None if self.metrics is None else self.metrics.to_dict(),
        }


def _scales(system: DroopSystem, names: list[str]) -> dict[str, float]:
    s_scale = float(max(np.max(np.abs(system.p_set_w + 1j * system.q_set_var)), 1.0))
    out = {}
    for name in names:
        if name.endswith(".f_hz"):
            out[name] = system.omega_nom / (2 * np.pi)
        elif name.endswith("_v"):
            out[name] = system.network.voltage_v
        else:
            out[name] = s_scale
    return out


def predicted_equilibrium(
    config: Config, system: DroopSystem, op: OperatingPoint, scenario: SimulationSpec
) -> tuple[DroopSystem, OperatingPoint]:
    """The equilibrium after every event: droop power flow with the final set-points/network."""
    last = segments(config, system, op, scenario)[-1]
    new = replace(
        system,
        mode=names.DROOP,
        network=last.network,
        p_set_w=last.p0_w,
        q_set_var=last.q0_var,
        e0_basis_v=np.asarray(op.e0_ll_v) * system.basis_scale,
        omega0=op.omega0,
    )
    return new, operating_point(new)


def final_config(config: Config, last: Segment) -> Config:
    """`config` with the network of the run's last segment `last` (its loads scaled and lines
    tripped, as the simulation applied them)."""
    if not (last.load_scale or last.tripped):
        return config
    return event_config(config, dict(last.load_scale), last.tripped)


def inverter_islands(config: Config, scenario: SimulationSpec) -> list[list[str]]:
    """The groups of inverters still connected to each other after every line trip."""
    tripped = {
        ev.target
        for ev in scenario.events
        if names.event_kind(ev.kind).network and names.event_kind(ev.kind).target == "line"
    }
    parent = {b.name: b.name for b in config.buses}

    def find(x: str) -> str:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for ln in config.lines:
        if ln.name not in tripped:
            parent[find(ln.from_bus)] = find(ln.to_bus)
    groups: dict[str, list[str]] = {}
    for inv in config.inverters:
        groups.setdefault(find(inv.bus), []).append(inv.name)
    return list(groups.values())


def _fail(
    status: str, reasons: list[str], tol: Tolerances, growth: Growth | None = None
) -> Verdict:
    if growth is not None:
        reasons = [growth.reason(), *reasons]
    return Verdict(
        False, tuple(reasons), status, False, {}, {}, {}, {}, {}, [], [], tol, growth=growth
    )


def _run_growth(
    system: DroopSystem,
    result: SimulationResult,
    outputs: list[str],
    t_event: float,
    floors: dict[str, float],
) -> Growth | None:
    """The envelope growth of the judged outputs after the last event (None: none grows);
    rates below the inverse of the record's length are not told apart from a slow transient."""
    t = result.t_s
    if t.size < 2 or t[-1] <= t_event:
        return None
    min_rate = 1.0 / max(float(t[-1] - t_event), 1e-9)
    return envelope_growth(t, {k: result.outputs[k] for k in outputs}, t_event, floors, min_rate)


def judged_level(scenario: SimulationSpec, result: SimulationResult) -> str:
    """The level a run is judged against: a run measured by E-PLLs (EMT with them, or the
    phasor model of a level that models them) on the level of its run; any other on the
    low-pass level with the scenario's network treatment."""
    if level_info(result.level).measurement == EPLL or level_info(result.level).inner_loops:
        return result.level
    return names.judged_level(level_info(scenario.fidelity).network_dynamics, names.LOWPASS)


@dataclass(frozen=True)
class _Judged:
    """The model a run is judged against: its level, the predicted equilibrium for the final
    set-points on the network after every event, and that level's model there."""

    level: str
    op: OperatingPoint
    model: Any


def _judged_model(
    config: Config,
    system: DroopSystem,
    op: OperatingPoint,
    scenario: SimulationSpec,
    result: SimulationResult,
) -> _Judged:
    """The predicted end of `result` (raises InputError when there is none)."""
    level = judged_level(scenario, result)
    info = level_info(level)
    if any(i.outer is not None for i in config.inverters):
        return _judged_composed(config, system, op, scenario, result, level)
    if info.inner_loops:  # both backends start at the level's own equilibrium
        start = build_level(level, config, system)
        post = final_config(config, segments(config, system, start.op, scenario)[-1])
        model = build_level(
            level, post, predicted_equilibrium(config, system, start.op, scenario)[0]
        )
        return _Judged(level, model.op, model)
    post = final_config(config, segments(config, system, op, scenario)[-1])
    c_model = config.model.node_capacitance_f
    if scenario.backend == PHASOR and level_info(result.level).network_dynamics:
        # a dynamic phasor run starts at its own equilibrium: its set-points are the base of
        # the steps, and the same network predicts the end
        c_node = c_model
        start = build_dynamic_model(config, system, node_capacitance_f=c_node)
        base, peaks, v_peaks = start.op, current_peaks(start), voltage_peaks(start)
    else:
        # EMT (or quasi-static) runs start at `op`; EMT has no fictitious node capacitance
        c_node, base = 0.0, op
        peaks = operating_point_current_peaks(op, system.network.measure_bus)
        v_peaks = operating_point_voltage_peaks(op, system.network.measure_bus)
    new_sys, new_op = predicted_equilibrium(config, system, base, scenario)
    composed = composed_law(config)  # an outer control only its composition models
    ends = (peaks, v_peaks)
    if not info.network_dynamics:
        if composed:
            model = _composed_end(level, post, new_sys, new_op, scenario, ends)
            return _Judged(level, new_op, model)
        return _Judged(level, new_op, build_quasi_static_model(post, new_sys, new_op))
    new_op = dynamic_operating_point(new_sys, dynamic_network(post, node_capacitance_f=c_node))[1]
    if composed:
        return _Judged(level, new_op, _composed_end(level, post, new_sys, new_op, scenario, ends))
    if info.measurement == EPLL:
        # the E-PLLs keep the run's initial normalization through the events
        model = build_epll_level(
            post,
            new_sys,
            node_capacitance_f=c_model,
            epll=scenario.epll,
            current_peak_a=peaks,
            voltage_peak_v=v_peaks,
        )
    else:
        model = build_dynamic_model(post, new_sys, node_capacitance_f=c_model)
    return _Judged(level, new_op, model)


def _judged_composed(
    config: Config,
    system: DroopSystem,
    op: OperatingPoint,
    scenario: SimulationSpec,
    result: SimulationResult,
    level: str,
) -> _Judged:
    """The judged model of a config with an outer control other than the droop law (a
    grid-following unit): the level's composition (`build_level`) at the predicted
    equilibrium, whose droop power flow holds each such unit at its own steady state
    (`DroopSystem.flow_gains`). A dynamic phasor run starts at the level's own equilibrium,
    EMT and quasi-static runs at `op`."""
    dynamic = level_info(level).network_dynamics
    base = op
    if scenario.backend == PHASOR and level_info(result.level).network_dynamics:
        base = build_level(level, config, system).op
    post = final_config(config, segments(config, system, base, scenario)[-1])
    new_sys, new_op = predicted_equilibrium(config, system, base, scenario)
    model = build_level(level, post, new_sys, None if dynamic else new_op)
    return _Judged(level, model.op, model)


def _composed_end(
    level: str,
    post: Config,
    system: DroopSystem,
    op: OperatingPoint,
    scenario: SimulationSpec,
    peaks: tuple[np.ndarray, np.ndarray],
) -> Any:
    """The post-event model of a config whose outer control only a composition models: the
    level's preset (its E-PLLs at the run's initial normalization `peaks`, current and
    voltage), at the quasi-static level on `op`, else at its own equilibrium."""
    quasi = not level_info(level).network_dynamics
    opts = {}
    if level_info(level).measurement == EPLL:
        opts = {
            "epll": scenario.epll,
            "epll_harmonics": post.model.epll_harmonics,
            "epll_current_peak_a": peaks[0],
            "epll_voltage_peak_v": peaks[1],
        }
    preset = level_preset(level, post, scenario.epll)
    return build_preset(preset, post, system, op if quasi else None, **opts)


def _judged_outputs(system: DroopSystem, result: SimulationResult) -> list[str]:
    """The inverter outputs (P, Q, |V|, f) the verdict judges."""
    inverters = set(system.network.inverter_names)
    keys = ("p_w", "q_var", "v_ll_v", "f_hz")
    return [k for k in result.outputs if _split(k)[0] in inverters and _split(k)[1] in keys]


def _visible(outputs: list[str], resp: _Response, tol: Tolerances) -> dict[str, float]:
    """Each output's visible excursion for the growth test: the settling band of the largest
    predicted step of its quantity (P, Q, |V|, f) over the inverters, plus its floor. A remote
    output that barely moves in steady state still has the scale of the disturbance: the slow
    onset of its transient (from 1e-8 W to a few W) is no growth of the run."""
    largest: dict[str, float] = {}
    for k in outputs:
        q = _split(k)[1]
        largest[q] = max(largest.get(q, 0.0), resp.refs[k])
    return {k: tol.settle_band * largest[_split(k)[1]] + resp.floors[k] for k in outputs}


def _split(key: str) -> tuple[str, str]:
    """(element, quantity) of an output key ``<element>.<quantity>`` (the element's name may
    itself hold dots)."""
    element, _, quantity = key.rpartition(".")
    return element, quantity


def _predicted(system: DroopSystem, new_op: OperatingPoint, outputs: list[str]) -> dict[str, float]:
    inv = {n: i for i, n in enumerate(system.network.inverter_names)}
    out = {}
    for key in outputs:
        name, q = _split(key)
        i = inv[name]
        out[key] = float(
            {
                "p_w": new_op.p_w[i],
                "q_var": new_op.q_var[i],
                "v_ll_v": abs(new_op.e[i]),
                "f_hz": new_op.omega_rad_s / (2 * np.pi),
            }[q]
        )
    return out


@dataclass
class _Response:
    """What the responses after the last event show, per output (local to one verdict)."""

    reasons: list[str] = field(default_factory=list)
    settled: bool = True
    final: dict[str, float] = field(default_factory=dict)
    eq_err: dict[str, float] = field(default_factory=dict)
    refs: dict[str, float] = field(default_factory=dict)
    floors: dict[str, float] = field(default_factory=dict)


def _responses(
    result: SimulationResult,
    outputs: list[str],
    predicted: dict[str, float],
    scales: dict[str, float],
    i_event: int,
    tol: Tolerances,
) -> _Response:
    """Settled and on the predicted equilibrium, each output against its predicted step
    (floored at `Tolerances.floor_rel` of its scale): the verdict's tolerances (the response
    metrics, `metrics_of`, are judged against the event's commanded steps)."""
    t = result.t_s
    out = _Response()
    window = t >= t[-1] - tol.final_window_s
    for name in outputs:
        y = result.outputs[name]
        y_end = float(y[-1])
        out.final[name] = y_end
        step = abs(predicted[name] - float(y[i_event]))
        floor = tol.floor_rel * scales[name]
        ref = max(step, floor)
        out.refs[name], out.floors[name] = ref, floor
        spread = float(np.max(np.abs(y[window] - y_end)))
        flat = spread <= tol.settle_band * ref + floor
        if not flat:
            out.settled = False
            out.reasons.append(
                f"{name} not settled: it still moves by {spread / ref * 100:.3g} % of its step "
                f"in the final {tol.final_window_s:g} s"
            )
        out.eq_err[name] = abs(y_end - predicted[name]) / ref
        if flat and abs(y_end - predicted[name]) > tol.equilibrium * ref + floor:
            out.reasons.append(
                f"{name} settles at {y_end:.6g}, the model predicts {predicted[name]:.6g} "
                f"({out.eq_err[name] * 100:.2f} % of the step)"
            )
    return out


def _mode_findings(
    identified: list[dict[str, Any]], window_s: float, tol: Tolerances
) -> tuple[list[str], list[str], tuple[str, ...]]:
    """(growth reasons, mode-mismatch reasons, notes) from the identified poles. Growth is
    judged on every strong pole (order consistent or not)."""
    growing = [
        m
        for m in identified
        if (m["well_excited"] or m["strong"])
        and m["im"] >= 0
        and m["re"] > max(1.0 / window_s, 1e-3 * abs(complex(m["re"], m["im"])))
    ]
    notes = tuple(
        f"identified pole {m['re']:.2f} ± {m['im']:.2f}j (energy {m['energy']:.2f}) moves with "
        "the model order (dynamics the record does not resolve): not compared with A"
        for m in identified
        if m["strong"] and not m["well_excited"] and m["im"] >= 0
    )
    growth = [
        f"unstable: grows with the identified mode {m['re']:.2f} ± {m['im']:.2f}j "
        f"(1/s; A's nearest eigenvalue {m['nearest_re']:.2f} ± {abs(m['nearest_im']):.2f}j)"
        for m in growing
    ]
    mismatch = [
        f"identified mode {m['re']:.2f}{m['im']:+.2f}j is {m['rel_error'] * 100:.1f} % "
        f"from the nearest eigenvalue of A"
        for m in identified
        if m["well_excited"] and m["rel_error"] > tol.mode_rel
    ]
    return growth, mismatch, notes


def _islanded(config: Config, scenario: SimulationSpec) -> str | None:
    islands = inverter_islands(config, scenario)
    if len(islands) <= 1:
        return None
    return (
        f"the events split the inverters into {len(islands)} islands "
        f"({'; '.join(', '.join(i) for i in islands)}); the verdict does not cover "
        "islanded operation yet (one droop power flow per island)"
    )


def validate_run(
    config: Config,
    system: DroopSystem,
    op: OperatingPoint,
    scenario: SimulationSpec,
    result: SimulationResult,
    tol: Tolerances | None = None,
) -> Verdict:
    """The verdict of `result`, a run of `scenario` from `op` (never raises for a bad design)."""
    tol = tol or Tolerances()
    outputs = _judged_outputs(system, result)
    t_event = max([ev.t_s for ev in scenario.events], default=0.0)
    scales = _scales(system, outputs)
    if result.status != "ok":
        floors = {k: 10 * tol.floor_rel * scales[k] for k in outputs}
        growth = _run_growth(system, result, outputs, t_event, floors)
        msg = f"simulation {result.status}: {result.message}"
        return _fail(result.status, [msg], tol, growth)
    islanded = _islanded(config, scenario)
    if islanded is not None:
        return _fail(result.status, [islanded], tol)
    t = result.t_s
    i_event = int(np.searchsorted(t, t_event, side="right")) - 1
    try:
        judged = _judged_model(config, system, op, scenario, result)
    except InputError as exc:
        return _fail(result.status, [f"no equilibrium for the final set-points: {exc.rule}"], tol)
    predicted = _predicted(system, judged.op, outputs)
    resp = _responses(result, outputs, predicted, scales, i_event, tol)
    growth = _run_growth(system, result, outputs, t_event, _visible(outputs, resp, tol))
    modes = model_modes(judged.model)
    lam_a = np.asarray(modes.eigenvalues)[~np.asarray(modes.structural)]
    window_s = max(float(t[-1] - t_event), 1e-9)
    identified = _identify(
        result, outputs, i_event, predicted, resp.refs, resp.floors, lam_a, tol, window_s
    )
    grows, mismatch, notes = _mode_findings(identified, window_s, tol)
    reasons = ([growth.reason()] if growth is not None else []) + grows + resp.reasons + mismatch
    steps = metric_steps(config, system, op, scenario, outputs, predicted, result, i_event)
    metrics = metrics_of(result, outputs, steps, scenario, i_event, system)
    return Verdict(
        passed=not reasons,
        reasons=tuple(reasons),
        simulation_status=result.status,
        settled=resp.settled,
        equilibrium_error=resp.eq_err,
        settling_time_s=dict(metrics.settling_time_s),
        overshoot_pct=dict(metrics.overshoot_pct),
        predicted=predicted,
        final=resp.final,
        identified_modes=identified,
        model_eigenvalues=[complex(z) for z in lam_a],
        tolerances=tol,
        notes=notes,
        model_level=judged.level,
        growth=growth,
        metrics=metrics,
    )


def commanded_steps(
    config: Config, system: DroopSystem, op: OperatingPoint, scenario: SimulationSpec
) -> dict[str, float]:
    """The set-point steps the scenario's last event time commands: ``p_w`` → the largest
    |change of P0| (W) of any inverter there, ``q_var`` → of Q0 (var); 0 where it commands
    none (load steps, trips)."""
    segs = segments(config, system, op, scenario)
    t_last = max([ev.t_s for ev in scenario.events], default=0.0)
    k = max((j for j, sg in enumerate(segs) if sg.t0 <= t_last), default=0)
    p_prev, q_prev = (segs[k - 1].p0_w, segs[k - 1].q0_var) if k else (op.p0_w, op.q0_var)
    return {
        "p_w": float(np.max(np.abs(segs[k].p0_w - np.asarray(p_prev)))),
        "q_var": float(np.max(np.abs(segs[k].q0_var - np.asarray(q_prev)))),
    }


def inverter_ratings(config: Config, op: OperatingPoint) -> dict[str, float]:
    """Each inverter's rating (VA): ``rating_va``, else its |S| at the operating point, else
    the largest |S| of any inverter there (an inverter at zero power)."""
    s_op = np.abs(np.asarray(op.p_w) + 1j * np.asarray(op.q_var))
    top = float(max(np.max(s_op), 1.0))
    return {
        inv.name: float(inv.rating_va)
        if inv.rating_va is not None
        else (float(s_op[i]) if s_op[i] > 0 else top)
        for i, inv in enumerate(config.inverters)
    }


def metric_steps(
    config: Config,
    system: DroopSystem,
    op: OperatingPoint,
    scenario: SimulationSpec,
    outputs: list[str],
    predicted: dict[str, float],
    result: SimulationResult,
    i_event: int,
) -> dict[str, float]:
    """The reference step of every P and Q output (`droopdesign.validate.metrics`): the
    commanded step of the last event, else the predicted change floored at the rating's
    fraction."""
    change = {k: predicted[k] - float(result.outputs[k][max(i_event, 0)]) for k in outputs}
    return reference_steps(
        outputs, commanded_steps(config, system, op, scenario), change, inverter_ratings(config, op)
    )


def metrics_of(
    result: SimulationResult,
    outputs: list[str],
    steps: dict[str, float],
    scenario: SimulationSpec,
    i_event: int,
    system: DroopSystem,
) -> ResponseMetrics:
    """The response metrics of `outputs` of `result` with the reference `steps`, judged after
    the sample `i_event` (the last event's)."""
    t = result.t_s
    t_first = min([ev.t_s for ev in scenario.events], default=0.0)
    i_first = max(int(np.searchsorted(t, t_first, side="right")) - 1, 0)
    return response_metrics(
        t,
        {k: result.outputs[k] for k in outputs},
        steps=steps,
        i_event=max(i_event, 0),
        i_first=i_first,
        f_nominal_hz=float(system.omega_nom / (2 * np.pi)),
        v_nominal_v=float(system.network.voltage_v),
    )


def _identify(
    result: SimulationResult,
    names: list[str],
    i_event: int,
    predicted: dict[str, float],
    refs: dict[str, float],
    floors: dict[str, float],
    lam_a: np.ndarray,
    tol: Tolerances,
    window_s: float,
) -> list[dict[str, Any]]:
    """Matrix pencil on the post-event responses about the predicted equilibrium, each mode
    matched to the nearest λ of A. A pole slower than the window only fits an offset, one
    beyond the resolved band (a quarter of the sampling's Nyquist rate) a jump, one that moves
    when the model order grows (by more than `ORDER_REL`) unresolved dynamics, one that alone
    explains less than half of `Tolerances.mode_energy` of the response (no counterpart in it)
    a fit artefact: none of them is ever "well excited", and only the last
    two can be "strong". Strong modes come first, then by energy."""
    t = result.t_s
    if t.size - i_event < 40:
        return []
    dt = float(t[i_event + 1] - t[i_event])
    stride = max(1, (t.size - i_event) // 600)
    start = i_event + 1
    sig = np.array([result.outputs[n][start::stride] - predicted[n] for n in names])
    ref = np.array([refs[n] for n in names])
    moving = np.max(np.abs(sig), axis=1) > tol.settle_band * ref + 10 * np.array(
        [floors[n] for n in names]
    )
    sig, ref = sig[moving], ref[moving]  # an output that barely moves carries only solver noise
    if sig.size == 0:
        return []
    if sig.shape[0] > PENCIL_MAX_OUTPUTS:  # the common poles from the outputs that move most
        energy = np.linalg.norm(sig / ref[:, None], axis=1)
        keep = np.sort(np.argsort(-energy, kind="stable")[:PENCIL_MAX_OUTPUTS])
        sig, ref = sig[keep], ref[keep]
    # model order: the modes of A that the sampling resolves (below a quarter of the sample rate)
    band = 0.25 * np.pi / (dt * stride)
    resolvable = int(np.sum(np.abs(lam_a) < band))
    order = max(2, min(resolvable, sig.shape[1] // 4))
    scales = ref * np.sqrt(sig.shape[1])
    # a stabilization check: the same identification at a higher model order (from the same
    # factorization). A pole that moves with the order is the fit of dynamics the record does
    # not resolve (e.g. a cluster of heavily damped modes seen in a few samples), not a mode;
    # it is never "well excited"
    alt_order = min(order + max(2, order // 4), sig.shape[1] // 3)
    ident, alt_ident = matrix_pencil_orders(sig, dt * stride, (order, alt_order), scales=scales)
    alt = alt_ident.eigenvalues
    share = explained_shares(sig, dt * stride, ident.eigenvalues, scales=scales)
    out = []
    for lam, energy, sh in zip(ident.eigenvalues, ident.energy, share, strict=True):
        k = int(np.argmin(np.abs(lam_a - lam)))
        consistent = bool(np.min(np.abs(alt - lam)) <= ORDER_REL * abs(lam))
        in_band = bool(1.0 / window_s <= abs(lam) < band)
        counterpart = bool(sh >= 0.5 * tol.mode_energy)
        strong = bool(energy >= tol.mode_energy and in_band and counterpart)
        out.append(
            {
                "re": float(lam.real),
                "im": float(lam.imag),
                "energy": float(energy),
                "nearest_re": float(lam_a[k].real),
                "nearest_im": float(lam_a[k].imag),
                "rel_error": float(abs(lam - lam_a[k]) / abs(lam_a[k])),
                # a pole beyond the resolved band only fits a jump the sampling cannot follow
                # (e.g. the fast network transient of a line trip): never "well excited"
                "in_band": in_band,
                # the share of the response it alone explains (its counterpart)
                "explained_share": float(sh),
                # found again at a higher model order (says nothing of its stability)
                "order_consistent": consistent,
                # strong: a large share of the response, in the resolved band, with a counterpart
                "strong": strong,
                "well_excited": bool(strong and consistent),
            }
        )
    return sorted(out, key=lambda m: (not m["strong"], -m["energy"]))
