"""The simulator interface: one small protocol, backends chosen by name from a registry."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Protocol

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.config import Config, SimulationSpec
from droopdesign.errors import ConfigError
from droopdesign.model import DroopSystem, OperatingPoint


@dataclass(frozen=True)
class SimulationResult:
    """A time-domain run.

    Attributes
    ----------
    backend : str
        Simulator name and solver, e.g. ``phasor/cvodes``.
    status : {"ok", "failed", "diverged"}
        ``ok``: reached t_end. Otherwise `message` says why and the arrays end where it stopped.
    t_s : ndarray, shape (N,)
        Output times (s).
    outputs : dict of str to ndarray (N,)
        Named signals: ``<inverter>.f_hz`` (Hz), ``<inverter>.v_ll_v`` (|V|, V LL rms),
        ``<inverter>.p_w`` (W), ``<inverter>.q_var`` (var), ``load@<bus>.p_w``, ``load@<bus>.q_var``;
        ``emt`` with ``epll`` and ``phasor`` at ``dynamic_network_epll`` add
        ``<inverter>.epll_f_hz`` (Hz) and ``<inverter>.epll_v_amp_v`` (the voltage E-PLL's
        amplitude, phase-to-neutral peak, V).
    states : ndarray, shape (N, n_states)
        The backend's states: ``phasor`` the state vector of its level's model ([Δω, e_d, e_q]
        per inverter, Δω = ω − ω*; then the branch currents and node voltages, then the E-PLL
        states, see `DynamicModel.state_names` / `EpllModel.state_names`); ``emt`` see
        `droopdesign.simulate.emt.EmtSimulator.state_names`.
    message : str
    """

    backend: str
    status: str
    t_s: np.ndarray
    outputs: Mapping[str, np.ndarray]
    states: np.ndarray
    message: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", frozen(self.t_s))
        object.__setattr__(self, "states", frozen(self.states))
        object.__setattr__(
            self, "outputs", MappingProxyType({k: frozen(v) for k, v in self.outputs.items()})
        )


class Simulator(Protocol):
    """What every simulation backend provides."""

    name: str

    def run(
        self,
        config: Config,
        system: DroopSystem,
        op: OperatingPoint,
        scenario: SimulationSpec,
        initial_state: np.ndarray | None = None,
    ) -> SimulationResult:
        """Simulate `scenario` from the equilibrium `op` of `system` (built from `config`), or
        from `initial_state` (the backend's own state vector) when given."""
        ...


def _phasor(solver: str) -> Simulator:
    from droopdesign.simulate.phasor import PhasorSimulator

    return PhasorSimulator(solver=solver)


def _emt(solver: str) -> Simulator:
    from droopdesign.simulate.emt import EmtSimulator

    return EmtSimulator(solver=solver)


#: name -> factory(solver) of every available backend.
REGISTRY: dict[str, Callable[[str], Simulator]] = {"phasor": _phasor, "emt": _emt}


def get_simulator(backend: str, solver: str) -> Simulator:
    """The simulator registered as `backend` (never a silent substitute).

    Raises
    ------
    ConfigError
        For an unknown backend, naming the available ones.
    """
    if backend not in REGISTRY:
        known = ", ".join(repr(k) for k in REGISTRY)
        raise ConfigError("simulation.backend", f"unknown backend {backend!r} (available: {known})")
    return REGISTRY[backend](solver)
