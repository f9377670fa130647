"""The ``simulate`` job: config → operating point → nonlinear run → validation verdict."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace

from droopdesign import names
from droopdesign._interrupt import native_stderr
from droopdesign.config import Config, SimulationSpec
from droopdesign.config.loader import check_simulation
from droopdesign.errors import ConfigError, InputError
from droopdesign.model import DroopSystem, OperatingPoint, operating_point, system_from_config
from droopdesign.model.dynamic_epll import epll_spec
from droopdesign.simulate import SimulationResult, get_simulator
from droopdesign.validate import Verdict, validate_run

_progress = logging.getLogger("droopdesign.progress")


@dataclass(frozen=True)
class SimulationRun:
    """A simulated scenario with its verdict; `wall_s` is the simulator's wall time (s)."""

    config: Config
    system: DroopSystem
    op: OperatingPoint
    scenario: SimulationSpec
    result: SimulationResult
    verdict: Verdict
    wall_s: float
    notes: tuple[str, ...] = ()


def scenario_for(
    config: Config, backend: str | None = None, solver: str | None = None
) -> tuple[SimulationSpec, tuple[str, ...]]:
    """The config's scenario with command-line overrides applied, and notes on what changed."""
    if config.simulation is None:
        raise ConfigError(
            "simulation",
            "required table [simulation] is missing (simulate needs a scenario)",
            config.source,
        )
    # a scenario set in Python passes the rules of a file's [simulation] table
    sc = check_simulation(config, config.simulation)
    notes: list[str] = []
    if backend is not None and backend != sc.backend:
        sc = replace(sc, backend=backend)
        notes.append(f"backend {backend!r} (command line) instead of the config's")
    if sc.backend == names.PHASOR:
        # the phasor backend's measurement is its level's (the E-PLLs only at a level that
        # models them), and it integrates that level's E-PLLs
        want = names.level_info(sc.fidelity).measurement
        if sc.measurement != want:
            sc = replace(sc, measurement=want)
            epll_levels = ", ".join(names.levels_where(measurement=names.EPLL))
            notes.append(
                "the phasor backend models the measurement as "
                + (
                    f"the E-PLLs at fidelity {sc.fidelity}"
                    if names.measures_with_epll(want)
                    else f"the first-order low-pass (the E-PLLs only at {epll_levels})"
                )
            )
        if names.measures_with_epll(want) and epll_spec(config) != sc.epll:
            sc = replace(sc, epll=epll_spec(config))
            notes.append("the phasor backend integrates the E-PLLs of [model] epll (the level's)")
    if solver is not None and solver != sc.solver:
        sc = replace(sc, solver=solver)
        notes.append(f"solver {solver!r} (command line) instead of the config's")
    return sc, tuple(notes)


def run_simulation(
    config: Config, backend: str | None = None, solver: str | None = None
) -> SimulationRun:
    """Simulate the config's scenario and judge it.

    Raises
    ------
    InputError
        No ``[simulation]`` table, no operating point, or a network the backend cannot model.
    """
    scenario, notes = scenario_for(config, backend, solver)
    try:
        system = system_from_config(config)
        op = operating_point(system)
        sim = get_simulator(scenario.backend, scenario.solver)
        t0 = time.perf_counter()
        _progress.info(
            "simulate: %s/%s to t = %g s", scenario.backend, scenario.solver, scenario.t_end_s
        )
        with native_stderr():  # CVODES' own lines: the result's message says it, once
            result = sim.run(config, system, op, scenario)
        wall = time.perf_counter() - t0
        _progress.info(
            "simulate: %s in %.2f s (%d solver steps); judging",
            result.status,
            wall,
            result.solver_steps,
        )
    except InputError as exc:
        raise exc.with_file(config.source) from None
    verdict = validate_run(config, system, op, scenario, result)
    return SimulationRun(config, system, op, scenario, result, verdict, wall, notes)
