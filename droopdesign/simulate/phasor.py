"""The ``phasor`` backend: the nonlinear phasor model of a fidelity level, in time.

`PhasorSimulator` integrates the composition of ``scenario.fidelity`` (its preset,
`droopdesign.model.presets`; the one phasor simulator over any composition,
`droopdesign.simulate.composed_phasor`) on the one integration loop
(`droopdesign.simulate.integrate`): every level's model is the composed right-hand side of
its components, whose Jacobian at the equilibrium is the level's A. The quasi-static run
starts from the computed equilibrium, the dynamic levels' from their own; events are applied
between integration segments (a set-point step moves the droop law as ``[droop] setpoint``
says, a network event switches the network with the network states' jump). Two independent
integrators of every right-hand side: ``cvodes`` (the casadi SX or MX expression integrated by
SUNDIALS CVODES, BDF) and ``scipy`` (the numpy right-hand side, `scipy.integrate.solve_ivp`).
An `IntegratorCache` handed to `PhasorSimulator` keeps the CVODES integrators across runs
(every component parameter is a casadi parameter, so one integrator serves every run on the
same network and composition).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType

import numpy as np

from droopdesign import names
from droopdesign.config import Config, SimulationSpec
from droopdesign.model import DroopSystem, OperatingPoint
from droopdesign.simulate.composed_phasor import composed_problem
from droopdesign.simulate.integrate import IntegratorCache, Problem, integrate
from droopdesign.simulate.result import SimulationResult

#: The phasor model of every level: level name → (config, system, op, scenario,
#: initial_state) → the `Problem` of its run (the composition of the level's preset).
PHASOR_MODELS: Mapping[str, Callable[..., Problem]] = MappingProxyType(
    {level: composed_problem for level in names.LEVEL_NAMES}
)


class PhasorSimulator:
    """The ``phasor`` backend (see the module docstring); `solver` is ``cvodes`` or ``scipy``.

    `cache` (optional) keeps the CVODES integrators across runs.
    """

    name = names.PHASOR
    #: The levels it integrates (`PHASOR_MODELS`).
    levels = tuple(PHASOR_MODELS)

    def __init__(self, solver: str = names.CVODES, cache: IntegratorCache | None = None) -> None:
        if solver not in names.SIMULATION_SOLVERS:
            raise ValueError(f"phasor solver must be 'cvodes' or 'scipy', got {solver!r}")
        self.solver = solver
        self.cache = cache

    def run(
        self,
        config: Config,
        system: DroopSystem,
        op: OperatingPoint,
        scenario: SimulationSpec,
        initial_state: np.ndarray | None = None,
    ) -> SimulationResult:
        """Simulate `scenario` with the phasor model of ``scenario.fidelity``.

        The quasi-static run starts from the equilibrium `op`, a dynamic level's from its own
        equilibrium; or from `initial_state` (the level's state vector) when given.
        """
        level = scenario.fidelity
        problem = PHASOR_MODELS[level](config, system, op, scenario, initial_state)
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
            solver_steps=run.steps,
        )
