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
D = C·J (Δω and |E| jump with the set-point, and the powers with them).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import scipy.sparse

from droopdesign.analysis.levels import LevelAnalysis
from droopdesign.errors import InputError
from droopdesign.model.components.droop import droop_law

#: The input and output quantities per inverter, in the order of the StateSpace's signals.
INPUTS = ("p0_w", "q0_var")
OUTPUTS = ("p_w", "q_var", "omega_rad_s", "e_v")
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


def _dense(x: Any) -> np.ndarray:
    return np.asarray(x.toarray() if scipy.sparse.issparse(x) else x, float)


def _layout_ok(la: LevelAnalysis, inverters: tuple[str, ...]) -> bool:
    """Whether the level's first 3n states are [Δω, e_d, e_q] per inverter (the droop law's
    rows, where its parts hold the measured powers' linearization)."""
    states = tuple(la.model.state_names[: 3 * len(inverters)])
    want = tuple(f"{i}.{s}" for i in inverters for s in ("omega", "e_d", "e_q"))
    return states == want and len(getattr(la.model, "parts", ())) == 4


def input_matrix(la: LevelAnalysis) -> np.ndarray:
    """B (m, 2n): ∂(dx/dt)/∂(P0_i, Q0_i) of the level's right-hand side at its equilibrium."""
    model = la.model
    op = model.op
    x0 = np.asarray(model.x0, float)
    n = len(op.p0_w)
    scale = float(max(np.max(np.abs(np.asarray(op.p0_w) + 1j * np.asarray(op.q0_var))), 1.0))
    h = 1e-3 * scale
    cols = []
    for key in ("p0_w", "q0_var"):
        base = np.asarray(getattr(op, key), float)
        for i in range(n):
            step = np.zeros(n)
            step[i] = h
            up = replace(model, op=replace(op, **{key: base + step})).rhs(x0)
            down = replace(model, op=replace(op, **{key: base - step})).rhs(x0)
            cols.append((np.asarray(up) - np.asarray(down)) / (2 * h))
    b = np.column_stack(cols)
    # columns in the order P0_1, Q0_1, P0_2, Q0_2, …
    return b[:, np.ravel(np.column_stack([np.arange(n), n + np.arange(n)]))]


def jump_matrix(la: LevelAnalysis, setpoint: str) -> np.ndarray:
    """J (m, 2n): the droop states' jump per unit set-point step (columns P0_1, Q0_1, P0_2, …)
    under the set-point form `setpoint` (`DroopLaw.enter_setpoints`, linear in the step)."""
    model = la.model
    op = model.op
    x0 = np.asarray(model.x0, float)
    n = len(op.p0_w)
    law = droop_law(model.system, op, setpoint)
    p0, q0 = np.asarray(op.p0_w, float), np.asarray(op.q0_var, float)
    cols = []
    for i in range(n):
        unit = np.zeros(n)
        unit[i] = 1.0
        cols.append(law.enter_setpoints(x0, p0 + unit, q0) - x0)
        cols.append(law.enter_setpoints(x0, p0, q0 + unit) - x0)
    return np.column_stack(cols)


def output_matrix(la: LevelAnalysis) -> np.ndarray:
    """C (4n, m): ΔP, ΔQ, Δω, Δ|E| of every inverter in the level's states."""
    model = la.model
    x0 = np.asarray(model.x0, float)
    n = len(model.op.p0_w)
    _, _, p_part, v_part = model.parts
    p_part, v_part = _dense(p_part), _dense(v_part)
    m = x0.size
    c = np.zeros((4 * n, m))
    for i in range(n):
        ed, eq = x0[3 * i + 1], x0[3 * i + 2]
        mag = float(np.hypot(ed, eq))
        cs, sn = ed / mag, eq / mag
        c[4 * i] = -p_part[3 * i]
        c[4 * i + 1] = -(cs * v_part[3 * i + 1] + sn * v_part[3 * i + 2])
        c[4 * i + 2, 3 * i] = 1.0
        c[4 * i + 3, 3 * i + 1], c[4 * i + 3, 3 * i + 2] = cs, sn
    return c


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

    if not _layout_ok(la, inverters):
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
    a = _dense(la.a)
    b, c = input_matrix(la), output_matrix(la)
    jump = jump_matrix(la, setpoint)
    b, d = b + a @ jump, c @ jump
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
