"""Measurement: the E-PLL is the filter (``epll.filter = "epll"``; derivation:
docs/epll_model.md §6c and `droopdesign.model.epll_filter`).

Two three-phase E-PLLs per inverter (`epll_chain_rhs` on the balanced abc samples of the
inputs at carrier angle 0, whose first-order average is exact; their phases' updates combined
as ``epll.combine`` says), their amplitude loops set by the droop law's wf, a shared parameter
(`filter_gains`: k1 = wf/(√2·g_c), and with ``epll.phase_loop = "wf"`` the phase loop's ωn tied
to wf, k2 ∝ wf², k3 ∝ wf), and no low-pass after them: the outer
control reads P_m + jQ_m = s·Â_v·Â_i·e^{j(ψ̂_v − ψ̂_i)} directly. States per inverter
[Â_v, Δω̂_v, ψ̂_v, Â_i, Δω̂_i, ψ̂_i].
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from droopdesign import names
from droopdesign.config import EpllSpec
from droopdesign.errors import ConfigError
from droopdesign.model.components import base
from droopdesign.model.components.base import Component, Context, Equilibrium, Param, State
from droopdesign.model.components.epll import (
    THREE_PHASE_SHIFTS,
    EpllGains,
    epll_chain_rhs,
    filter_gains,
    input_gain,
    power_scale,
)
from droopdesign.model.components.measurement.epll import (
    LOOP_PARAMS,
    STATES,
    epll_inputs,
    loop_gains,
    loop_parameters,
)
from droopdesign.model.dynamic_epll import MEASUREMENT_PREFIX, epll_spec

SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class EpllFilter(Component):
    """The three-phase E-PLLs as the power filter (module docstring)."""

    slot = "measurement"
    name = "epll_filter"
    prefix = MEASUREMENT_PREFIX
    params = (*LOOP_PARAMS[1:], Param("wf", "rad/s", design=True))
    provides = (base.P_M, base.Q_M)
    requires = (base.VM_D, base.VM_Q, base.IO_D, base.IO_Q)
    lowpass = False
    reads_options = ("epll", "epll_current_peak_a", "epll_voltage_peak_v")
    spec: EpllSpec = EpllSpec()
    options: Mapping[str, Any] | None = None

    @classmethod
    def from_config(
        cls, config: Any, idx: np.ndarray, inverters: Sequence[Any], options: Mapping[str, Any]
    ) -> EpllFilter:
        """Raises `ConfigError` for a chain other than ``three_phase``."""
        spec = options.get("epll") or epll_spec(config)
        if spec.chain != names.EPLL_THREE_PHASE:
            raise ConfigError("epll.filter", "'epll' needs chain = 'three_phase'")
        return cls(spec=spec, options=dict(options))

    @property
    def states(self) -> tuple[State, ...]:
        return STATES

    def parameters(self, config: Any, idx: np.ndarray, eq: Equilibrium) -> dict[str, Any]:
        out = loop_parameters(loop_gains(self.spec, idx, eq, self.options or {}))
        out.pop("epll_k1")  # k1 from wf (`filter_gains`)
        return out | {"wf": np.asarray(eq.gains.wf, float)[idx]}

    def initial(self, idx: np.ndarray, eq: Equilibrium, params: Mapping[str, Any]) -> np.ndarray:
        c = input_gain(self.spec)
        xv, xi = c * eq.vm[idx] / math.sqrt(3.0), c * eq.io[idx] / math.sqrt(3.0)
        zero = np.zeros(idx.size)
        return np.stack([np.abs(xv), zero, np.angle(xv), np.abs(xi), zero, np.angle(xi)], axis=1)

    def outputs(self, ctx: Context) -> dict[str, Any]:
        av, _, pv, ai, _, pi_ = ctx.states
        s = power_scale(self.spec) * av * ai
        return {base.P_M: s * ctx.xp.cos(pv - pi_), base.Q_M: s * ctx.xp.sin(pv - pi_)}

    def rates(self, ctx: Context) -> list:
        xp, p = ctx.xp, ctx.params
        vr, vi, ir, ii = epll_inputs(ctx, input_gain(self.spec))
        out = []
        for j, (xr, xi, k2, k3) in enumerate(
            ((vr, vi, "epll_k2_v", "epll_k3_v"), (ir, ii, "epll_k2_i", "epll_k3_i"))
        ):
            xs = tuple(  # phase k: √2·Re(X·e^{−j2πk/3}) at carrier angle 0
                SQRT2 * (xr * math.cos(sh) + xi * math.sin(sh)) for sh in THREE_PHASE_SHIFTS
            )
            amp, dwh, psi = ctx.states[3 * j : 3 * j + 3]
            gains = filter_gains(EpllGains(0.0, p[k2], p[k3]), p["wf"], self.spec)
            out += epll_chain_rhs(xs, amp, dwh, psi, 0.0, gains, xp, self.spec.combine)
        return out

    def report(
        self, rows: np.ndarray, t_s: np.ndarray, params: Mapping[str, Any], omega: float
    ) -> dict[str, np.ndarray]:
        xe = np.asarray(rows)
        return {
            "epll_f_hz": (xe[:, 1::6] + omega) / (2 * np.pi),
            "epll_v_amp_v": SQRT2 * xe[:, 0::6],
        }
