"""Inner control: the cascaded voltage and current PI loops with feed-forward and virtual
impedance of Pogaku, Prodanović & Green (2007), the averaged converter v_i = v_i*
(the equations: `droopdesign.model.components.inverter.InnerLoops`). States per inverter: the
integrators [φ_d, φ_q (V·s), γ_d, γ_q (A·s)] in the controller's frame, which turns at Δω
against the common one. It regulates the filter capacitor's voltage (`VOLTAGE_LOOP`): an LC
filter must follow it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from droopdesign.errors import ConfigError
from droopdesign.model.components import base
from droopdesign.model.components.base import Component, Context, Equilibrium, Param, State
from droopdesign.model.components.inverter import INNER_PREFIX, InnerLoops, inner_loops

#: The loops' parameters (the filter's lf, cf are shared with it: the decoupling terms).
LOOP_FIELDS = ("kpv", "kiv", "kpc", "kic", "ff", "rv", "xv")
UNITS = ("A/V", "A/(V·s)", "V/A", "V/(A·s)", "1", "ohm", "ohm")
FILTER_FIELDS = ("lf", "rlf", "cf")
FILTER_UNITS = ("H", "ohm", "F")


def loops_of(config: Any, idx: np.ndarray) -> InnerLoops:
    """The `InnerLoops` of `config`'s inverters `idx`.

    Raises
    ------
    ConfigError
        An inverter of `idx` without ``[inverters.filter]`` and ``[inverters.control]``.
    """
    loops = inner_loops(config)
    pos = {int(k): j for j, k in enumerate(loops.index)}
    missing = [int(k) for k in idx if int(k) not in pos]
    if missing:
        raise ConfigError(
            f"inverters[{missing[0]}].control",
            "the inner voltage and current loops need [inverters.filter] and [inverters.control]",
        )
    sel = np.array([pos[int(k)] for k in idx], dtype=int)
    fields = (*LOOP_FIELDS, *FILTER_FIELDS)
    return replace(loops, index=np.asarray(idx), **{f: getattr(loops, f)[sel] for f in fields})


#: The last few `with_params` results by (loops, params) identity: the numpy right-hand side
#: passes the same parameter mapping at every evaluation (a `dataclasses.replace` costs more
#: than the loops' equations).
_WITH: dict[tuple[int, int], tuple[InnerLoops, Mapping[str, Any], InnerLoops]] = {}


def with_params(loops: InnerLoops, params: Mapping[str, Any]) -> InnerLoops:
    """`loops` with the fields given in `params` (arrays or casadi symbols)."""
    key = (id(loops), id(params))
    hit = _WITH.get(key)
    if hit is not None and hit[0] is loops and hit[1] is params:
        return hit[2]
    out = replace(loops, **{f: params[f] for f in (*LOOP_FIELDS, *FILTER_FIELDS) if f in params})
    if len(_WITH) >= 32:
        _WITH.pop(next(iter(_WITH)))
    _WITH[key] = (loops, params, out)
    return out


@dataclass(frozen=True)
class PiLoops(Component):
    """The voltage and current PI loops (module docstring)."""

    slot = "inner"
    name = "pi_loops"
    prefix = INNER_PREFIX
    params = tuple(Param(f, u) for f, u in zip(LOOP_FIELDS, UNITS, strict=True)) + (
        Param("lf", "H"),
        Param("cf", "F"),
    )
    provides = (base.VI_D, base.VI_Q)
    requires = (base.E_D, base.E_Q, base.DW, base.IO_D, base.IO_Q) + (
        base.IL_D,
        base.IL_Q,
        base.VO_D,
        base.VO_Q,
    )
    facts = (base.VOLTAGE_LOOP,)
    loops: InnerLoops | None = None

    @classmethod
    def from_config(
        cls, config: Any, idx: np.ndarray, inverters: Sequence[Any], options: Mapping[str, Any]
    ) -> PiLoops:
        return cls(loops=loops_of(config, idx))

    @property
    def states(self) -> tuple[State, ...]:
        return (
            State("phi_d", "V·s", base.ROT_D, "inner_loop"),
            State("phi_q", "V·s", base.ROT_Q, "inner_loop"),
            State("gamma_d", "A·s", base.ROT_D, "inner_loop"),
            State("gamma_q", "A·s", base.ROT_Q, "inner_loop"),
        )

    def series_impedance(self, config: Any, idx: np.ndarray) -> np.ndarray:
        return np.asarray(self.loops.rv) + 1j * np.asarray(self.loops.xv)

    def parameters(self, config: Any, idx: np.ndarray, eq: Equilibrium) -> dict[str, Any]:
        return {p.name: np.asarray(getattr(self.loops, p.name), float) for p in self.params}

    def initial(self, idx: np.ndarray, eq: Equilibrium, params: Mapping[str, Any]) -> np.ndarray:
        return self.loops.equilibrium(eq.vs[idx], eq.io[idx], eq.omega)[:, :4]

    def _rates(self, ctx: Context) -> tuple:
        if "rates" not in ctx.memo:  # shared by `outputs` and `rates`
            ctx.memo["rates"] = self._controller(ctx)
        return ctx.memo["rates"]

    def _controller(self, ctx: Context) -> tuple:
        s = ctx.signal
        lp = with_params(self.loops, ctx.params)
        io = (s(base.IO_D), s(base.IO_Q))
        vref = lp.reference(s(base.E_D), s(base.E_Q), *io)
        st = (*ctx.states, s(base.IL_D), s(base.IL_Q), s(base.VO_D), s(base.VO_Q))
        return lp.controller_rates(s(base.DW), vref, io, st)

    def outputs(self, ctx: Context) -> dict[str, Any]:
        *_, vid, viq = self._rates(ctx)
        return {base.VI_D: vid, base.VI_Q: viq}

    def rates(self, ctx: Context) -> list:
        return list(self._rates(ctx)[:4])
