"""Outer control: the paper's droop law, ω = ω0 − kp·(P_m − P0), |E| = E0 − kv'·(Q_m − Q0)
(the equations: `droopdesign.model.components.droop.DroopLaw`).

After a measurement with the low-pass of corner wf (`Component.lowpass`: the low-pass, the
E-PLL chains in series with it) the low-pass's states are held as the droop law's outputs,
[Δω (rad/s), e_d, e_q (V)] per inverter (`DroopLaw.cartesian_rates`); after a measurement that
is its own filter (the E-PLL as the filter) Δω and |E| are algebraic in P_m, Q_m
(`algebraic_droop`) and the inverter keeps its angle δ (rad), e = |E|·e^{jδ}. At a set-point
step (``[droop] setpoint``) the low-pass form's states jump as the law says (`Droop.jump`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from droopdesign import names
from droopdesign.model.components import base
from droopdesign.model.components.base import Component, Context, Equilibrium, Param, State
from droopdesign.model.components.droop import DroopLaw
from droopdesign.model.components.epll import algebraic_droop

#: The droop law's states after a low-pass measurement, and after an unfiltered one.
LOWPASS_STATES = (
    State("omega", "rad/s", base.ROT_NONE, "droop"),
    State("e_d", "V", base.ROT_D, "voltage"),
    State("e_q", "V", base.ROT_Q, "voltage"),
)
ANGLE_STATES = (State("delta", "rad", base.ROT_ANGLE, "droop"),)


@dataclass(frozen=True)
class Droop(Component):
    """The droop law (module docstring); `filtered`: the measurement has the low-pass."""

    slot = "outer"
    name = "droop"
    params = (
        Param("kp", "rad/s per W", design=True),
        Param("kv_ll", "V (LL rms) per var", design=True),
        Param("wf", "rad/s", design=True),
        Param("p0", "W"),
        Param("q0", "var"),
        Param("e0", "V (LL rms)"),
        Param("omega_offset", "rad/s"),
    )
    provides = (base.DW, base.E_D, base.E_Q)
    requires = (base.P_M, base.Q_M)
    filtered: bool = True
    setpoint: str = names.SETPOINT_STEP
    #: The states the law keeps besides Δω, |E|, δ in a polar controller (EMT's), per
    #: inverter (`polar_initial`, `polar_extra_rates`).
    polar_states: ClassVar[tuple[State, ...]] = ()

    @classmethod
    def variant(cls, classes: Mapping[str, Any]) -> bool:
        """Whether the inverter's measurement has the low-pass (`Component.lowpass`)."""
        return bool(classes["measurement"].lowpass)

    @classmethod
    def from_config(
        cls, config: Any, idx: np.ndarray, inverters: Sequence[Any], options: Mapping[str, Any]
    ) -> Droop:
        return cls(filtered=cls.variant(inverters[0]), setpoint=config.setpoint)

    @property
    def states(self) -> tuple[State, ...]:
        return LOWPASS_STATES if self.filtered else ANGLE_STATES

    def parameters(self, config: Any, idx: np.ndarray, eq: Equilibrium) -> dict[str, Any]:
        g, op = eq.gains, eq.op
        return {
            "kp": np.asarray(g.kp, float)[idx],
            "kv_ll": np.asarray(g.kv, float)[idx] / eq.basis_scale,
            "wf": np.asarray(g.wf, float)[idx],
            "p0": np.asarray(op.p0_w, float)[idx],
            "q0": np.asarray(op.q0_var, float)[idx],
            "e0": np.asarray(op.e0_ll_v, float)[idx],
            "omega_offset": (op.omega_rad_s - np.asarray(op.omega0, float))[idx],
        }

    def initial(self, idx: np.ndarray, eq: Equilibrium, params: Mapping[str, Any]) -> np.ndarray:
        e = eq.e[idx]
        if not self.filtered:
            return np.angle(e)[:, None]
        return np.stack([np.zeros(e.size), e.real, e.imag], axis=1)

    def law(self, ctx: Context) -> DroopLaw:
        """The `DroopLaw` of the group's parameters."""
        return law_of(ctx.params, self.setpoint)

    def jump(
        self, block: np.ndarray, before: Mapping[str, Any], after: Mapping[str, Any]
    ) -> np.ndarray | None:
        """At a set-point change under ``[droop] setpoint = "step"`` (the paper's law: P0, Q0
        after the low-pass) Δω jumps by kp·ΔP0 and |E| by kv'·ΔQ0, e along itself
        (`DroopLaw.enter_setpoints`); the algebraic law (no low-pass) has nothing to jump."""
        moved = any(not np.array_equal(before[k], after[k]) for k in ("p0", "q0"))
        if not (self.filtered and moved and names.SETPOINT_AFTER_FILTER[self.setpoint]):
            return None
        law = law_of(before, self.setpoint)
        return law.enter_setpoints(block, after["p0"], after["q0"])

    # --- the law in the polar states Δω (rad/s), |E| (V), δ (rad) of a controller that
    # measures the instantaneous P, Q itself (EMT, `droopdesign.simulate.emt`); `params` as
    # `parameters`, `extra` its `polar_states` (local order); arithmetic only ---
    def polar_initial(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The `polar_states` (r, k) at the equilibrium powers p (W), q (var), each (r,)."""
        return np.zeros((np.size(p), 0))

    def polar_frequency(
        self, law: DroopLaw, params: Mapping[str, Any], dw: Any, p: Any, extra: Sequence
    ) -> Any:
        """dΔω/dt (rad/s²) at the power `p` (W) the law's low-pass reads."""
        return law.frequency_rate(dw, p)

    def polar_magnitude(
        self, law: DroopLaw, params: Mapping[str, Any], mag: Any, q: Any, extra: Sequence
    ) -> Any:
        """d|E|/dt (V/s) at the reactive power `q` (var) the law's low-pass reads."""
        return law.magnitude_rate(mag, q)

    def polar_extra_rates(self, law: DroopLaw, p: Any, q: Any, extra: Sequence) -> list:
        """d/dt of the `polar_states` `extra`."""
        return []

    def outputs(self, ctx: Context) -> dict[str, Any]:
        if self.filtered:
            dw, ed, eq = ctx.states
            return {base.DW: dw, base.E_D: ed, base.E_Q: eq}
        dw, mag = algebraic_droop(self.law(ctx), ctx.signal(base.P_M), ctx.signal(base.Q_M))
        (delta,) = ctx.states
        return {base.DW: dw, base.E_D: mag * ctx.xp.cos(delta), base.E_Q: mag * ctx.xp.sin(delta)}

    def rates(self, ctx: Context) -> list:
        if not self.filtered:
            return [ctx.signal(base.DW)]
        dw, ed, eq = ctx.states
        law = self.law(ctx)
        return list(law.cartesian_rates(dw, ed, eq, ctx.signal(base.P_M), ctx.signal(base.Q_M)))


def law_of(params: Mapping[str, Any], setpoint: str = names.SETPOINT_STEP) -> DroopLaw:
    """The `DroopLaw` of a group's parameters (kp, kv_ll, wf, omega_offset, p0, q0, e0)."""
    p = params
    return DroopLaw(
        p["kp"], p["kv_ll"], p["wf"], p["omega_offset"], p["p0"], p["q0"], p["e0"], setpoint
    )
