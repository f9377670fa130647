"""The ``phasor`` backend: the nonlinear phasor model of a fidelity level, in time.

`PhasorSimulator` integrates the model of ``scenario.fidelity``, looked up in `PHASOR_MODELS`
(one module per level: `phasor_quasi_static`, `phasor_dynamic`, `phasor_epll`), on the one
integration loop (`droopdesign.simulate.integrate`). The quasi-static run starts at t = 0 from
the computed equilibrium, the dynamic levels' from their own equilibrium; events are applied
between integration segments. Two independent implementations of every right-hand side and
integrator: ``cvodes`` (a casadi SX expression integrated by SUNDIALS CVODES, BDF) and
``scipy`` (numpy, integrated by `scipy.integrate.solve_ivp`). An `IntegratorCache` handed to
`PhasorSimulator` keeps the CVODES integrators across runs (a caller running many gains on one
network, e.g. a benchmark or a sweep task, then builds one integrator per network and output
grid at the quasi-static level, whose gains are parameters); without one a run builds its own.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType

import numpy as np

from droopdesign import names
from droopdesign.config import Config, SimulationSpec
from droopdesign.model import DroopSystem, OperatingPoint
from droopdesign.simulate.integrate import IntegratorCache, Problem, integrate
from droopdesign.simulate.phasor_dynamic import dynamic_problem
from droopdesign.simulate.phasor_epll import epll_problem
from droopdesign.simulate.phasor_inverter import inverter_problem
from droopdesign.simulate.phasor_quasi_static import quasi_static_problem
from droopdesign.simulate.result import SimulationResult

#: The phasor model of every level: level name → (config, system, op, scenario,
#: initial_state) → the `Problem` of its run.
PHASOR_MODELS: Mapping[str, Callable[..., Problem]] = MappingProxyType(
    {
        names.QUASI_STATIC: quasi_static_problem,
        names.DYNAMIC_NETWORK: dynamic_problem,
        names.DYNAMIC_NETWORK_EPLL: epll_problem,
        names.INVERTER_DYNAMICS: inverter_problem,
    }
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
            message=run.message,
            solver_steps=run.steps,
        )
