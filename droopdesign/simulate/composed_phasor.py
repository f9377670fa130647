"""One phasor simulator over any composition (`droopdesign.model.compose`): the composed
right-hand side as casadi SX (MX from `MX_MIN_INVERTERS` inverters) for CVODES and as numpy
for scipy, posed as an `integrate.Problem` through the scenario's segments.

The run starts at the composition's equilibrium (the quasi-static network's from the given
operating point, a dynamic network's from its own) or at `initial_state`. Every parameter of
every component is a casadi parameter, so one integrator serves every run on the same network
and composition; a set-point step changes the segment's p0, q0. A network event (load step,
line trip) switches the segment's network: the algebraic network is re-reduced
(`Segment.network`); the dynamic network's operators are written in the run's state layout
and its states jump as EMT's (`schedule.network_schedule`, `schedule.event_jump`, on the
source voltages the composition gives), every component's states continuous.

`composed_problem` is the `PHASOR_MODELS` signature of every level (the ``phasor`` backend,
`droopdesign.simulate.phasor`); `ComposedPhasorSimulator` takes any composition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Any

import casadi as ca
import numpy as np

from droopdesign import names
from droopdesign.config import Config, SimulationSpec
from droopdesign.model import DroopSystem, OperatingPoint
from droopdesign.model.components import base
from droopdesign.model.components.registry import NETWORK_FACTS
from droopdesign.model.compose import ComposedModel, Composition, compose
from droopdesign.model.linear import state_matrix
from droopdesign.model.presets import composition, level_preset, standard_states
from droopdesign.simulate.integrate import (
    CHECK_S,
    MX_MIN_INVERTERS,
    STIFF_RAD_S,
    CasadiRhs,
    IntegratorCache,
    Problem,
    SegmentModel,
    Trajectory,
    content_digest,
    integrate,
)
from droopdesign.simulate.result import SimulationResult
from droopdesign.simulate.schedule import (
    SegmentNetwork,
    check_algebraic_setpoints,
    event_jump,
    network_schedule,
    segments,
)

#: The name of the integrators (part of their cache key).
NAME = "composed_phasor"


def scenario_composition(config: Config, scenario: SimulationSpec) -> Composition:
    """The composition of ``scenario.fidelity`` for `config`, measuring with the scenario's
    E-PLL (``scenario.epll``, as the EMT run of the scenario)."""
    preset = level_preset(scenario.fidelity, config, scenario.epll)
    return composition(
        preset, config, epll=scenario.epll, epll_harmonics=config.model.epll_harmonics
    )


def composed_problem(
    config: Config,
    system: DroopSystem,
    op: OperatingPoint,
    scenario: SimulationSpec,
    initial_state: np.ndarray | None = None,
    comp: Composition | None = None,
) -> Problem:
    """The run of `scenario` with the composition `comp` (default: that of
    ``scenario.fidelity``, `scenario_composition`) from its equilibrium or `initial_state`.

    Raises
    ------
    ConfigError
        A composition that does not fit, or a post-event network the treatment cannot model,
        naming the event.
    ValueError
        An `initial_state` of the wrong shape.
    """
    comp = scenario_composition(config, scenario) if comp is None else comp
    dynamic = base.NETWORK_DYNAMICS in NETWORK_FACTS[comp.network]
    model = compose(comp, config, system, None if dynamic else op)
    if not all(getattr(g.component, "filtered", True) for g in model.groups):
        check_algebraic_setpoints(config, scenario)  # an algebraic droop law has no low-pass
    segs = segments(config, system, model.op, scenario)
    x0 = np.asarray(model.x0 if initial_state is None else initial_state, float)
    if x0.shape != model.x0.shape:
        raise ValueError(f"initial_state must have shape {model.x0.shape}, got {x0.shape}")
    if dynamic:
        initial, nets = network_schedule(
            config, _Layout.of(model), segs, config.model.node_capacitance_f
        )
        treats = [model.network.with_linear(net.linear, net.network) for net in nets]
    else:
        initial, nets = None, [None] * len(segs)
        treats = [model.network.with_network(seg.network) for seg in segs]
    seg_models = [
        model.with_network(t).with_params(p0=seg.p0_w, q0=seg.q0_var)
        for t, seg in zip(treats, segs, strict=True)
    ]
    stiff = dynamic and _spectral_radius(model, nets) >= STIFF_RAD_S
    models, prev, prev_model = [], initial, model  # the initial state holds op's set-points
    for seg_model, net in zip(seg_models, nets, strict=True):
        network = None if net is prev else partial(_jump, model, prev, net)
        enter = partial(_enter, network, prev_model, seg_model) if model.jumps else network
        models.append(_segment_model(seg_model, enter, stiff))
        prev, prev_model = net, seg_model
    return Problem(
        name=NAME,
        segments=segs,
        models=models,
        x0=x0,
        n=system.n,
        polar=False,
        v_nom_v=system.network.voltage_v,
        omega_nom=config.system.omega_rad_s,
        outputs=partial(_outputs, seg_models),
        cvodes_piece_s=CHECK_S if dynamic else math.inf,
        watch=None if standard_states(model) else partial(_watch, model),
        state_names=model.state_names,
    )


def _watch(model: ComposedModel, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(|e| (V), Δω (rad/s)) of state rows (N, m), each (N, n): the divergence check's view of
    a composition whose first states are not [Δω, e_d, e_q] per inverter."""
    sig = model.signals(rows, (base.DW, base.E_D, base.E_Q))
    return np.hypot(sig[base.E_D], sig[base.E_Q]).T, np.asarray(sig[base.DW]).T


@dataclass(frozen=True)
class _Layout:
    """What `schedule.network_schedule` reads of the run's model: its dynamic network (the
    state layout), system and equilibrium frequency."""

    network: Any
    system: Any
    op: Any

    @classmethod
    def of(cls, model: ComposedModel) -> _Layout:
        return cls(model.network.network, model.system, model.op)


def _segment_model(model: ComposedModel, enter: Any, stiff: bool) -> SegmentModel:
    """The `SegmentModel` of `model` (its network and set-points those of the segment)."""
    key = content_digest(NAME, model.composition, model.network, model.groups, model.omega)
    return SegmentModel(
        key=key,
        casadi=partial(_casadi, model),
        numpy=partial(_numpy_rhs, model),
        params=model.param_vector(),
        enter=enter,
        stiff=stiff,
    )


def _casadi(model: ComposedModel) -> CasadiRhs:
    sym = ca.MX if model.n >= MX_MIN_INVERTERS else ca.SX
    return CasadiRhs(*model.casadi_rhs(sym))


def _numpy_rhs(model: ComposedModel, _t: float, x: np.ndarray) -> np.ndarray:
    return model.rhs(x)


def _jump(
    model: ComposedModel, before: SegmentNetwork, after: SegmentNetwork, x: np.ndarray
) -> np.ndarray:
    """`event_jump` of the network states, on the source voltages of the state `x` (the
    droop voltage of an ideal source, the capacitor's behind an LC filter)."""
    n, off, size = model.n, model.net_offset, model.network.n_states
    sig = model.signals(np.asarray(x, float)[None, :], (base.VS_D, base.VS_Q))
    y = np.zeros(3 * n + size)
    y[1 : 3 * n : 3], y[2 : 3 * n : 3] = sig[base.VS_D][:, 0], sig[base.VS_Q][:, 0]
    y[3 * n :] = x[off : off + size]
    out = np.array(x, float)
    out[off : off + size] = event_jump(before, after, y, n=n)[3 * n :]
    return out


def _enter(network: Any, before: ComposedModel, after: ComposedModel, x: np.ndarray) -> np.ndarray:
    """The state just after a switching into a segment: the network states' jump (`_jump`,
    None: the same network), then the components' at a change of their parameters
    (`ComposedModel.parameter_jump`: the droop law's at a set-point step, `Droop.jump`)."""
    y = np.asarray(x, float) if network is None else network(x)
    jumped = after.parameter_jump(y, before)
    return y if jumped is None else jumped


def _spectral_radius(model: ComposedModel, nets: list[SegmentNetwork]) -> float:
    """Largest |λ| (1/s) of A and of every segment's network block."""
    radius = float(np.max(np.abs(np.linalg.eigvals(state_matrix(model)))))
    for net in {id(s): s for s in nets}.values():
        f = net.linear.f[:, net.linear.n :]
        if f.size:
            radius = max(radius, float(np.max(np.abs(np.linalg.eigvals(f)))))
    return radius


def _outputs(seg_models: list[ComposedModel], run: Trajectory) -> dict[str, np.ndarray]:
    """Every segment's rows reported on its own network and set-points
    (`ComposedModel.report`), joined in time order."""
    seg = np.asarray(run.segment, int)
    parts = [
        m.report(run.states[seg == k], run.t_s[seg == k])
        for k, m in enumerate(seg_models)
        if np.any(seg == k)
    ]
    if not parts:
        parts = [seg_models[0].report(run.states[:0], run.t_s[:0])]
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


class ComposedPhasorSimulator:
    """The ``phasor`` backend on `composed_problem` (`solver`: ``cvodes`` or ``scipy``;
    `cache`: CVODES integrators kept across runs; `comp`: a composition other than the
    scenario level's)."""

    name = names.PHASOR
    levels = names.LEVEL_NAMES

    def __init__(
        self,
        solver: str = names.CVODES,
        cache: IntegratorCache | None = None,
        comp: Composition | None = None,
    ) -> None:
        if solver not in names.SIMULATION_SOLVERS:
            raise ValueError(f"phasor solver must be 'cvodes' or 'scipy', got {solver!r}")
        self.solver, self.cache, self.comp = solver, cache, comp

    def run(
        self,
        config: Config,
        system: DroopSystem,
        op: OperatingPoint,
        scenario: SimulationSpec,
        initial_state: np.ndarray | None = None,
    ) -> SimulationResult:
        """Simulate `scenario` (as `PhasorSimulator.run`)."""
        level = scenario.fidelity
        problem = composed_problem(config, system, op, scenario, initial_state, self.comp)
        run = integrate(problem, scenario, self.solver, self.cache)
        suffix = f" ({level})" if names.level_info(level).network_dynamics else ""
        return SimulationResult(
            backend=f"{self.name}/{self.solver}{suffix}",
            level=level,
            status=run.status,
            t_s=run.t_s,
            outputs=problem.outputs(run),
            states=run.states,
            state_names=problem.state_names,
            message=run.message,
        )


__all__ = ["ComposedPhasorSimulator", "composed_problem", "scenario_composition"]
