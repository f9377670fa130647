"""The result of a time-domain run, whichever backend and level produced it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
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
        The backend's states: ``phasor`` the state vector of its composition
        (`droopdesign.model.compose.ComposedModel.state_names`: for the standard layout
        [Δω, e_d, e_q] per inverter, Δω = ω − ω*; then the branch currents and node voltages,
        then the measurements', inner controls' and filters' states); ``emt`` see
        `droopdesign.simulate.emt.EmtSimulator.state_names`.
    state_names : tuple of str
        The name of every state column (empty where the backend gives none); `states_of`
        picks columns by name.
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
    state_names: tuple[str, ...] = ()
    solver_steps: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", frozen(self.t_s))
        object.__setattr__(self, "states", frozen(self.states))
        object.__setattr__(
            self, "outputs", MappingProxyType({k: frozen(v) for k, v in self.outputs.items()})
        )

    def states_of(self, names: Sequence[str]) -> np.ndarray:
        """The state columns named `names` (N, len(names)), in that order.

        Raises
        ------
        KeyError
            A name the run has no state of.
        """
        pos = {nm: j for j, nm in enumerate(self.state_names)}
        return self.states[:, [pos[nm] for nm in names]]
