"""Outer control: a grid-following inverter, a current-controlled unit behind its filter
inductance (the entry's coupling reactance, a network branch) with a synchronous-reference-frame
PLL. It forms no grid: its converter voltage follows the network's voltage and its current
the set-points (an island needs a grid-forming unit, `droopdesign.config.loader`).

In the PLL's frame (angle θ against the frame at ω*, c the PLL-frame parts):

- the PCC voltage v_m through a first-order low-pass of corner ω_lp: dv_f/dt = ω_lp·(v_m^c − v_f);
- the PLL (a PI on the filtered q part): Δω = kp_pll·v_fq + ξ, dθ/dt = Δω, dξ/dt = ki_pll·v_fq;
- the power references with the optional support droops: P* = P0 − dp·(ω − ω0),
  Q* = Q0 − dq·(|v_f| − V0), i* = conj((P* + jQ*)/v_f);
- the current loop (a PI with the filter reactance decoupled): dγ/dt = i* − i^c,
  v_c = v_f + kpc·(i* − i^c) + kic·γ + j·ω·L·i^c, the converter voltage e = v_c·e^{jθ}.

On a network with dynamics the current i_o is the filter inductor's, a network state, and
the loop above closes through it. On the algebraic network that current would be algebraic in
e, the current loop an algebraic loop: there the loop is taken as settled (its bandwidth far
above the PLL's and the droop's), the unit is the current source i_o = i*·e^{jθ}
(`Component.current_source`; the network gives its node's voltage) and γ is no state. Its
reported voltage there is v_f behind its filter impedance at i*.

States per inverter [θ (rad), ξ (rad/s), v_fd, v_fq (V)] (the ``pll`` mode group), and on a
dynamic network [γ_d, γ_q (A·s)] (``inner_loop``); its Δω is the inverter's reported frequency.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from droopdesign.errors import ConfigError
from droopdesign.model.components import base
from droopdesign.model.components.base import Component, Context, Equilibrium, Param, State

#: Its states: the PLL's and its voltage low-pass's, then the current loop's integrators.
PLL_STATES = (
    State("theta", "rad", base.ROT_ANGLE, "pll"),
    State("xi", "rad/s", base.ROT_NONE, "pll"),
    State("vf_d", "V", base.ROT_NONE, "pll"),
    State("vf_q", "V", base.ROT_NONE, "pll"),
)
CURRENT_STATES = (
    State("gamma_d", "A·s", base.ROT_NONE, "inner_loop"),
    State("gamma_q", "A·s", base.ROT_NONE, "inner_loop"),
)


@dataclass(frozen=True)
class GridFollowing(Component):
    """The grid-following unit (module docstring); its parameters from
    ``[inverters.grid_following]`` (`droopdesign.config.inverter.GridFollowingSpec`);
    `dynamic`: the network has dynamics (its current loop closes through the network)."""

    slot = "outer"
    name = "grid_following"
    params = (
        Param("kp_pll", "rad/s per V", design=True),
        Param("ki_pll", "rad/s² per V", design=True),
        Param("wlp_pll", "rad/s", design=True),
        Param("kpc_gfl", "V/A", design=True),
        Param("kic_gfl", "V/(A·s)", design=True),
        Param("dp_gfl", "W per rad/s", design=True),
        Param("dq_gfl", "var per V", design=True),
        Param("l_gfl", "H"),
        Param("r_gfl", "ohm"),
        Param("p0", "W"),
        Param("q0", "var"),
        Param("v0_gfl", "V (LL rms)"),
        Param("omega_offset", "rad/s"),
    )
    provides = (base.DW, base.E_D, base.E_Q, base.IS_D, base.IS_Q)
    requires = (base.IO_D, base.IO_Q, base.VM_D, base.VM_Q)
    forms_grid = False
    current_source = True
    dynamic: bool = True

    @classmethod
    def from_config(
        cls, config: Any, idx: np.ndarray, inverters: Sequence[Any], options: Mapping[str, Any]
    ) -> GridFollowing:
        """Refuses inverters whose entries have no ``[inverters.grid_following]``."""
        for k in idx:
            if config.inverters[int(k)].outer is None:
                raise ConfigError(
                    f"inverters[{int(k)}].grid_following",
                    f"the composition makes {config.inverters[int(k)].name!r} grid-following, "
                    "but its entry gives no [inverters.grid_following]",
                )
        return cls()

    def bind(self, eq: Equilibrium) -> GridFollowing:
        return replace(self, dynamic=base.NETWORK_DYNAMICS in eq.network_facts)

    @property
    def states(self) -> tuple[State, ...]:
        return PLL_STATES + CURRENT_STATES if self.dynamic else PLL_STATES

    def parameters(self, config: Any, idx: np.ndarray, eq: Equilibrium) -> dict[str, Any]:
        specs = [config.inverters[int(k)] for k in idx]
        g = [s.outer for s in specs]
        op = eq.op
        w_nom = 2 * np.pi * config.system.frequency_hz
        return {
            "kp_pll": np.array([s.kp_pll for s in g]),
            "ki_pll": np.array([s.ki_pll for s in g]),
            "wlp_pll": np.array([s.wlp_rad_s for s in g]),
            "kpc_gfl": np.array([s.kpc for s in g]),
            "kic_gfl": np.array([s.kic for s in g]),
            "dp_gfl": np.array([s.dp_w_per_rad_s for s in g]),
            "dq_gfl": np.array([s.dq_var_per_v for s in g]),
            "l_gfl": np.array([s.coupling_x_ohm / w_nom for s in specs]),
            "r_gfl": np.array([s.coupling_r_ohm for s in specs]),
            "p0": np.asarray(op.p0_w, float)[idx],
            "q0": np.asarray(op.q0_var, float)[idx],
            "v0_gfl": np.abs(eq.vm[idx]),
            "omega_offset": (op.omega_rad_s - np.asarray(op.omega0, float))[idx],
        }

    def initial(self, idx: np.ndarray, eq: Equilibrium, params: Mapping[str, Any]) -> np.ndarray:
        """θ = ∠v_m, ξ = 0, v_f = |v_m|; γ from the converter voltage e = v_s (the current is
        its reference there: the dispatch's P, Q at v_m)."""
        vm, io, e = eq.vm[idx], eq.io[idx], eq.vs[idx]
        zero = np.zeros(vm.size)
        pll = [np.angle(vm), zero, np.abs(vm), zero]
        if not self.dynamic:
            return np.stack(pll, axis=1)
        turn = np.exp(-1j * np.angle(vm))
        ic, vc = io * turn, e * turn
        gamma = (vc - np.abs(vm) - 1j * eq.omega * params["l_gfl"] * ic) / params["kic_gfl"]
        return np.stack([*pll, gamma.real, gamma.imag], axis=1)

    def outputs(self, ctx: Context) -> dict[str, Any]:
        xp, p, m = ctx.xp, ctx.params, ctx.memo
        theta, _xi, vfd, vfq = ctx.states[:4]
        c, s = xp.cos(theta), xp.sin(theta)
        dw = p["kp_pll"] * vfq + ctx.states[1]
        pref = p["p0"] - p["dp_gfl"] * (dw + p["omega_offset"])
        v2 = vfd * vfd + vfq * vfq
        qref = p["q0"] - p["dq_gfl"] * (v2**0.5 - p["v0_gfl"])
        ird, irq = (pref * vfd + qref * vfq) / v2, (pref * vfq - qref * vfd) / v2
        xl = (ctx.omega + dw) * p["l_gfl"]
        m.update(c=c, s=s, dw=dw)
        if self.dynamic:
            gd, gq = ctx.states[4:]
            iod, ioq = ctx.signal(base.IO_D), ctx.signal(base.IO_Q)
            icd, icq = c * iod + s * ioq, c * ioq - s * iod
            m["err"] = (ird - icd, irq - icq)
            vcd = vfd + p["kpc_gfl"] * (ird - icd) + p["kic_gfl"] * gd - xl * icq
            vcq = vfq + p["kpc_gfl"] * (irq - icq) + p["kic_gfl"] * gq + xl * icd
        else:  # the settled current loop: i = i*, e = v_f + (R + jωL)·i* (reported only)
            r = p["r_gfl"]
            vcd, vcq = vfd + r * ird - xl * irq, vfq + r * irq + xl * ird
        return {
            base.DW: dw,
            base.E_D: c * vcd - s * vcq,
            base.E_Q: s * vcd + c * vcq,
            base.IS_D: c * ird - s * irq,
            base.IS_Q: s * ird + c * irq,
        }

    def rates(self, ctx: Context) -> list:
        m = ctx.memo
        if "c" not in m:
            self.outputs(ctx)
        vfd, vfq = ctx.states[2], ctx.states[3]
        c, s, p = m["c"], m["s"], ctx.params
        vmd, vmq = ctx.signal(base.VM_D), ctx.signal(base.VM_Q)
        wl = p["wlp_pll"]
        out = [
            m["dw"],
            p["ki_pll"] * vfq,
            wl * (c * vmd + s * vmq - vfd),
            wl * (c * vmq - s * vmd - vfq),
        ]
        return out + list(m["err"]) if self.dynamic else out
