"""Outer control: the transient droop of Guerrero et al. (2004–2005), the droop law with a
derivative term on each measured power:

    ω = ω0 − kp·(P_m − P0) − kpd·dP̃/dt        |E| = E0 − kv'·(Q_m − Q0) − kvd'·dQ̃/dt

(kpd rad/W, kvd V·s/var, kvd' = kvd / basis scale), P_m, Q_m the measured powers through the
low-pass of corner wf, P̃, Q̃ the derivative's input. The literal dP_m/dt = wf·(P − P_m) feeds
the instantaneous power through to ω and |E|; through |E| that is an algebraic loop with an
ideal source (Q depends on |E| at once) that no state breaks. So, as the paper's droop takes ω
and |E| from the low-pass states, the derivative term passes the same low-pass: P̃ = LPF(P_m)
(Q̃ = LPF(Q_m)), i.e. the whole law, derivative included, is low-passed at wf:

    dΔω/dt  = −wf·(Δω + ω* − ω0) − kp·wf·(P − P0) − kpd·wf²·(P − P_m)        (rad/s²)
    d|E|/dt = −wf·(|E| − E0)     − kv'·wf·(Q − Q0) − kvd'·wf²·(Q − Q_m)       (V/s)
    dP_m/dt = wf·(P − P_m)        dQ_m/dt = wf·(Q − Q_m)

(e = e_d + j·e_q, de/dt = (e/|e|)·d|E|/dt + j·Δω·e). In the steady state P = P_m, Q = Q_m: the
derivative terms vanish and the equilibrium is the droop's. With kpd = kvd = 0 the rows of Δω
and e are the paper's droop law exactly (`DroopLaw.cartesian_rates`) and P_m, Q_m only follow
P, Q: A is block-triangular, its eigenvalues the droop's and −wf twice per inverter.

States per group of r inverters: [Δω, e_d, e_q] per inverter (the droop's, first, so the
analysis's polar frame holds), then [P_m (W), Q_m (var)] per inverter. At a set-point step
(``[droop] setpoint = "step"``) Δω and |E| jump as the droop's (`Droop.jump`); P_m, Q_m are
continuous.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from droopdesign.model.components import base
from droopdesign.model.components.base import ArrayModule, Context, Equilibrium, Param, State
from droopdesign.model.components.droop import DroopLaw
from droopdesign.model.components.outer.droop import LOWPASS_STATES, Droop

#: The measured powers the derivative terms read, after the droop's states.
POWER_STATES = (
    State("p_m", "W", base.ROT_NONE, "droop"),
    State("q_m", "var", base.ROT_NONE, "voltage"),
)


@dataclass(frozen=True)
class TransientDroop(Droop):
    """The transient droop law (module docstring); a low-pass measurement only."""

    name = "transient_droop"
    params = Droop.params + (
        Param("kpd", "rad/W", design=True),
        Param("kvd_ll", "V (LL rms)·s/var", design=True),
    )

    @classmethod
    def misfit(cls, classes: Mapping[str, Any]) -> str | None:
        if cls.variant(classes):
            return None
        return (
            "needs a measurement with the low-pass (its derivative terms differentiate it), "
            f"not {classes['measurement'].name!r}"
        )

    @classmethod
    def from_config(
        cls, config: Any, idx: np.ndarray, inverters: Sequence[Any], options: Mapping[str, Any]
    ) -> TransientDroop:
        return cls(filtered=True, setpoint=config.setpoint)

    @property
    def states(self) -> tuple[State, ...]:
        return LOWPASS_STATES + POWER_STATES

    def parameters(self, config: Any, idx: np.ndarray, eq: Equilibrium) -> dict[str, Any]:
        invs = [config.inverters[int(k)] for k in idx]
        return super().parameters(config, idx, eq) | {
            "kpd": np.array([i.outer_param("kpd") for i in invs], float),
            "kvd_ll": np.array([i.outer_param("kvd") for i in invs], float) / eq.basis_scale,
        }

    def initial(self, idx: np.ndarray, eq: Equilibrium, params: Mapping[str, Any]) -> np.ndarray:
        s = eq.vm[idx] * np.conj(eq.io[idx])  # the measured power at the equilibrium
        return np.hstack([super().initial(idx, eq, params), np.stack([s.real, s.imag], 1)])

    def rates(self, ctx: Context) -> list:
        dw, ed, eq, pm, qm = ctx.states
        p, q = ctx.signal(base.P_M), ctx.signal(base.Q_M)
        law, extra = self.law(ctx), (pm, qm)
        mag = (ed * ed + eq * eq) ** 0.5
        dmag = self.polar_magnitude(law, ctx.params, mag, q, extra)
        ddw = self.polar_frequency(law, ctx.params, dw, p, extra)
        de_d, de_q = ed / mag * dmag - eq * dw, eq / mag * dmag + ed * dw
        return [ddw, de_d, de_q, *self.polar_extra_rates(law, p, q, extra)]

    # --- the law (module docstring), also in EMT's polar states Δω, |E|, δ ---
    polar_states = POWER_STATES

    def polar_initial(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        return np.stack([np.asarray(p, float), np.asarray(q, float)], axis=1)

    def polar_frequency(
        self, law: DroopLaw, params: Mapping[str, Any], dw: Any, p: Any, extra: Sequence
    ) -> Any:
        return law.frequency_rate(dw, p) - params["kpd"] * law.wf * law.wf * (p - extra[0])

    def polar_magnitude(
        self, law: DroopLaw, params: Mapping[str, Any], mag: Any, q: Any, extra: Sequence
    ) -> Any:
        return law.magnitude_rate(mag, q) - params["kvd_ll"] * law.wf * law.wf * (q - extra[1])

    def polar_extra_rates(self, law: DroopLaw, p: Any, q: Any, extra: Sequence) -> list:
        return [law.wf * (p - extra[0]), law.wf * (q - extra[1])]

    def outputs(self, ctx: Context) -> dict[str, Any]:
        dw, ed, eq = ctx.states[:3]
        return {base.DW: dw, base.E_D: ed, base.E_Q: eq}

    # --- layout: the droop's 3 states per inverter, then P_m, Q_m per inverter ---
    def unpack(self, xp: ArrayModule, block: Any, r: int) -> list:
        head = xp.take(block, slice(0, 3 * r))
        tail = xp.take(block, slice(3 * r, 5 * r))
        if isinstance(block, np.ndarray) and block.ndim == 1:
            return list(head.reshape(r, 3).T) + list(tail.reshape(r, 2).T)
        return [xp.take(head, slice(j, 3 * r, 3)) for j in range(3)] + [
            xp.take(tail, slice(j, 2 * r, 2)) for j in range(2)
        ]

    def pack(self, xp: ArrayModule, rates: Sequence[Any], r: int) -> Any:
        return xp.cat([xp.interleave(list(rates[:3])), xp.interleave(list(rates[3:]))])

    def pack_values(self, values: np.ndarray) -> np.ndarray:
        v = np.asarray(values, float)
        return np.concatenate([v[:, :3].reshape(-1), v[:, 3:].reshape(-1)])

    def block_states(self, inverter_names: Sequence[str]) -> list[tuple[str, State]]:
        head = [(f"{inv}.{s.name}", s) for inv in inverter_names for s in LOWPASS_STATES]
        return head + [(f"{inv}.{s.name}", s) for inv in inverter_names for s in POWER_STATES]
