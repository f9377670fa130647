"""The result of a time-domain run, whichever backend and level produced it."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from droopdesign._arrays import frozen


@dataclass(frozen=True)
class SimulationResult:
    """A time-domain run.

    Attributes
    ----------
    backend : str
        Simulator name and solver for display, e.g. ``phasor/cvodes``; never parsed (the level
        is `level`).
    level : str
        The fidelity level (a `droopdesign.names` level constant) the run is judged on: the
        level whose model a ``phasor`` run integrated (``scenario.fidelity``); for ``emt``,
        which has network dynamics, ``names.judged_level(True, scenario.measurement)``.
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
    solver_steps : int
        The solver steps the run took (`droopdesign.simulate.integrate.StepBudget`).
    """

    backend: str
    level: str
    status: str
    t_s: np.ndarray
    outputs: Mapping[str, np.ndarray]
    states: np.ndarray
    message: str = ""
    solver_steps: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", frozen(self.t_s))
        object.__setattr__(self, "states", frozen(self.states))
        object.__setattr__(
            self, "outputs", MappingProxyType({k: frozen(v) for k, v in self.outputs.items()})
        )
