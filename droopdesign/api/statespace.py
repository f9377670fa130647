"""A level's linear model as a python-control `StateSpace`: dx̃/dt = A·x̃ + B·u, y = C·x̃ + D·u.

Inputs u: each inverter's set-points ΔP0 (W) and ΔQ0 (var). Outputs y: each inverter's
measured ΔP (W), ΔQ (var) — the powers its droop law reads —, Δω (rad/s) and Δ|E| (V, line to
line rms). x: the level's states, deviations from its equilibrium.

Nothing is written twice: A is the level's own; B is the derivative of the level's own
nonlinear right-hand side with respect to the set-points (linear in them, so a central
difference is exact to rounding); the rows of ΔP and ΔQ are the level's own linearization of
the measured powers (the droop law's parts of A, `droopdesign.model.components.droop.
droop_linear_parts`: the ``p`` part's Δω row is −∂P/∂x, the ``v`` part's e rows are
−(c, s)·∂Q/∂x); Δω is a state, and Δ|E| = c·Δe_d + s·Δe_q at the equilibrium e = |E|·(c + js).

The droop law's set-point form (``[droop] setpoint``) decides B and D. Under ``filtered`` a
set-point moves only the states' rates: x̃ = x, B = B_f (the right-hand side's derivative in
the set-points), D = 0. Under ``step`` (the paper's law, the default) a set-point step also
moves the droop states at once, x → x + J·Δu (`DroopLaw.enter_setpoints`, J its derivative):
the StateSpace's states are then the continuous x̃ = x − J·u, with B = A·J + B_f and
D = C·J (Δω and |E| jump with the set-point, and the powers with them). A, B, C, D are
`droopdesign.analysis.linear_response.state_space`'s (the response search's screen uses the
same matrices).
"""

from __future__ import annotations

from typing import Any

from droopdesign.analysis.levels import LevelAnalysis
from droopdesign.analysis.linear_response import OUTPUTS, has_droop_layout, state_space
from droopdesign.errors import InputError

#: The input quantities per inverter, in the order of the StateSpace's signals (its outputs:
#: `OUTPUTS` per inverter).
INPUTS = ("p0_w", "q0_var")
__all__ = ["INPUTS", "MAX_STATES", "OUTPUTS", "signal_name", "state_signal", "to_statespace"]
#: The most states a StateSpace is built for (A is dense in it).
MAX_STATES = 5000


def signal_name(element: str, quantity: str) -> str:
    """``quantity@element`` (python-control reserves ``.`` in signal names: an element's own
    dots become ``_``)."""
    return f"{quantity}@{element.replace('.', '_')}"


def state_signal(state: str) -> str:
    """The signal name of a level's state ``element.quantity``."""
    element, _, quantity = state.rpartition(".")
    return signal_name(element, quantity) if element else state.replace(".", "_")


def to_statespace(la: LevelAnalysis, inverters: tuple[str, ...], name: str, setpoint: str) -> Any:
    """The python-control `StateSpace` of level `la` under the set-point form `setpoint`
    (``[droop] setpoint``; module docstring), its signals named
    ``p0_w@DG1``, ``q0_var@DG1`` (inputs) and ``p_w@DG1``, ``q_var@DG1``, ``omega_rad_s@DG1``,
    ``e_v@DG1`` (outputs), its states ``omega@DG1``, ``e_d@DG1`` … (`state_signal`).

    Raises
    ------
    InputError
        The level's states are not laid out as the droop law's (the E-PLL-as-filter level has
        no Δω and |E| states), or it has more than `MAX_STATES` states.
    """
    import control

    if not has_droop_layout(la.model, inverters):
        raise InputError(
            "to_statespace",
            f"the {la.level} level has no [Δω, e_d, e_q] states per inverter to take the "
            "set-points and outputs from; use another level",
        )
    m = len(la.model.state_names)
    if m > MAX_STATES:
        raise InputError(
            "to_statespace", f"the {la.level} level has {m} states (at most {MAX_STATES})"
        )
    a, b, c, d = state_space(la.model, la.a, setpoint)
    return control.ss(
        a,
        b,
        c,
        d,
        inputs=[signal_name(i, q) for i in inverters for q in INPUTS],
        outputs=[signal_name(i, q) for i in inverters for q in OUTPUTS],
        states=[state_signal(s) for s in la.model.state_names],
        name=name,
    )
