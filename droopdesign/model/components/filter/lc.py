"""Filter: the LC filter (Lf with its resistance rLf, Cf) between the converter and the
inverter's network node, the capacitor the source node (its output inductor is the coupling
impedance, a network branch); P and Q are measured at the capacitor (`measured_at_source`),
where Pogaku (2007) measures them. The equations: `InnerLoops.filter_rates`. States per
inverter [i_ld, i_lq (A), v_od, v_oq (V)]. It needs an inner control that regulates its
capacitor (`VOLTAGE_LOOP`) and network dynamics (an R-L-C circuit beside the network's)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from droopdesign.model.components import base
from droopdesign.model.components.base import Component, Context, Equilibrium, Param, State
from droopdesign.model.components.inner.pi_loops import loops_of, with_params
from droopdesign.model.components.inverter import FILTER_PREFIX, InnerLoops


@dataclass(frozen=True)
class LcFilter(Component):
    """The LC filter (module docstring)."""

    slot = "filter"
    name = "lc"
    prefix = FILTER_PREFIX
    params = (Param("lf", "H"), Param("rlf", "ohm"), Param("cf", "F"))
    provides = (base.VS_D, base.VS_Q, base.IL_D, base.IL_Q, base.VO_D, base.VO_Q)
    requires = (base.VI_D, base.VI_Q, base.IO_D, base.IO_Q)
    needs = (base.VOLTAGE_LOOP, base.NETWORK_DYNAMICS)
    measured_at_source = True
    loops: InnerLoops | None = None

    @classmethod
    def from_config(
        cls, config: Any, idx: np.ndarray, inverters: Sequence[Any], options: Mapping[str, Any]
    ) -> LcFilter:
        return cls(loops=loops_of(config, idx))

    @property
    def states(self) -> tuple[State, ...]:
        return (
            State("il_d", "A", base.ROT_D, "filter"),
            State("il_q", "A", base.ROT_Q, "filter"),
            State("vo_d", "V", base.ROT_D, "filter"),
            State("vo_q", "V", base.ROT_Q, "filter"),
        )

    def parameters(self, config: Any, idx: np.ndarray, eq: Equilibrium) -> dict[str, Any]:
        return {p.name: np.asarray(getattr(self.loops, p.name), float) for p in self.params}

    def initial(self, idx: np.ndarray, eq: Equilibrium, params: Mapping[str, Any]) -> np.ndarray:
        return self.loops.equilibrium(eq.vs[idx], eq.io[idx], eq.omega)[:, 4:]

    def outputs(self, ctx: Context) -> dict[str, Any]:
        ild, ilq, vod, voq = ctx.states
        return {
            base.VS_D: vod,
            base.VS_Q: voq,
            base.IL_D: ild,
            base.IL_Q: ilq,
            base.VO_D: vod,
            base.VO_Q: voq,
        }

    def rates(self, ctx: Context) -> list:
        s = ctx.signal
        lp = with_params(self.loops, ctx.params)
        ild, ilq, vod, voq = ctx.states
        vi, io = (s(base.VI_D), s(base.VI_Q)), (s(base.IO_D), s(base.IO_Q))
        return list(lp.filter_rates(ctx.omega, vi, io, (ild, ilq), (vod, voq)))
