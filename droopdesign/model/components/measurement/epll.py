"""Measurement: two E-PLLs per inverter (voltage and current, paper eqs. 25–28) in series with
the outer control's low-pass of corner wf, by generalized averaging over the 2ω* ripple
(derivation: `droopdesign.model.dynamic_epll`, docs/epll_model.md).

Per inverter the states [Â_v, Δω̂_v, ψ̂_v, Â_i, Δω̂_i, ψ̂_i] are truncated Fourier series in
2hω*·t, h ≤ H (``[model] epll_harmonics``; 0 for the three-phase chain, whose average is
exact); their coefficients are the states, laid out component-major: the means of every
inverter, then the cos 2ω* coefficients, …, then the sines (`RippleQuadrature` order). The
rates are the Fourier projections over the quadrature angles θ_k of the instantaneous E-PLL
(`droopdesign.model.components.epll.epll_rhs`) on the samples of √2·Re(X·e^{jθ}), plus the
±2hω* shifts; the outer control reads the mean ⟨s·Â_v·Â_i·e^{j(ψ̂_v − ψ̂_i)}⟩_0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from droopdesign import names
from droopdesign.config import EpllSpec
from droopdesign.errors import ConfigError
from droopdesign.model.components import base
from droopdesign.model.components.base import (
    ArrayModule,
    CasadiModule,
    Component,
    Context,
    Equilibrium,
    Param,
    State,
)
from droopdesign.model.components.epll import EpllGains, epll_rhs, input_gain, power_scale
from droopdesign.model.dynamic_epll import (
    EPLL_STATES,
    MAX_EPLL_HARMONICS,
    MEASUREMENT_PREFIX,
    EpllLoopGains,
    RippleQuadrature,
    epll_spec,
)

SQRT2, SQRT3 = math.sqrt(2.0), math.sqrt(3.0)
#: The E-PLL loop gains, per inverter (the current loop's normalized at the equilibrium): the
#: averaged chain's with the low-pass (`EpllSeries`), the per-update ones as the filter.
LOOP_PARAMS = (
    Param("epll_k1", "1/s"),
    Param("epll_k2_v", "rad/s² per V"),
    Param("epll_k3_v", "rad/s per V"),
    Param("epll_k2_i", "rad/s² per A"),
    Param("epll_k3_i", "rad/s per A"),
)
STATES = tuple(
    State(s, u, base.ROT_ANGLE if s.endswith("psi") else base.ROT_NONE, "measurement")
    for s, u in zip(EPLL_STATES, ("V", "rad/s", "rad", "A", "rad/s", "rad"), strict=True)
)


def loop_gains(
    spec: EpllSpec, idx: np.ndarray, eq: Equilibrium, options: Mapping[str, Any]
) -> EpllLoopGains:
    """The E-PLLs' gains at the equilibrium's phase-a peaks √2·|x|/√3 (or the options'
    ``epll_current_peak_a``, ``epll_voltage_peak_v``, kept from a run's initial equilibrium).

    Raises
    ------
    ConfigError
        An inverter without current at the equilibrium (its current E-PLL cannot lock).
    """
    xi = eq.io[idx] / SQRT3
    a_i = np.abs(xi)
    dead = np.flatnonzero(a_i <= 1e-9 * max(float(np.max(a_i, initial=0.0)), 1e-300))
    if dead.size:
        raise ConfigError(
            "model.fidelity",
            f"inverter {eq.inverter_names[int(idx[dead[0]])]!r} carries no current at the "
            "equilibrium, so its current E-PLL cannot lock (give it a nonzero dispatch or "
            "measure with the low-pass)",
        )
    i_peak = options.get("epll_current_peak_a")
    v_peak = options.get("epll_voltage_peak_v")
    return EpllLoopGains.at(
        spec,
        SQRT2 * a_i if i_peak is None else np.asarray(i_peak, float)[idx],
        SQRT2 * np.abs(eq.vm[idx] / SQRT3) if v_peak is None else np.asarray(v_peak, float)[idx],
    )


def loop_parameters(loop: EpllLoopGains) -> dict[str, np.ndarray]:
    """The `LOOP_PARAMS` values of `loop`."""
    vals = (loop.k1, loop.k2_v, loop.k3_v, loop.k2_i, loop.k3_i)
    return {p.name: np.asarray(v, float) for p, v in zip(LOOP_PARAMS, vals, strict=True)}


def epll_inputs(ctx: Context, c: complex) -> tuple[Any, Any, Any, Any]:
    """(Re, Im) of X_v = c·v_m/√3 and X_i = c·i_o/√3 (the phasors the E-PLLs read)."""
    out = []
    for d, q in ((base.VM_D, base.VM_Q), (base.IO_D, base.IO_Q)):
        xd, xq = ctx.signal(d), ctx.signal(q)
        out += [(c.real * xd - c.imag * xq) / SQRT3, (c.imag * xd + c.real * xq) / SQRT3]
    return tuple(out)  # type: ignore[return-value]


@dataclass(frozen=True)
class EpllSeries(Component):
    """The averaged E-PLL chain with the low-pass in series (module docstring)."""

    slot = "measurement"
    name = "epll"
    prefix = MEASUREMENT_PREFIX
    params = LOOP_PARAMS
    provides = (base.P_M, base.Q_M)
    requires = (base.VM_D, base.VM_Q, base.IO_D, base.IO_Q)
    lowpass = True
    reads_options = ("epll", "epll_harmonics", "epll_current_peak_a", "epll_voltage_peak_v")
    spec: EpllSpec = EpllSpec()
    harmonics: int = 0
    options: Mapping[str, Any] | None = None
    quadrature: RippleQuadrature | None = None

    @classmethod
    def from_config(
        cls, config: Any, idx: np.ndarray, inverters: Sequence[Any], options: Mapping[str, Any]
    ) -> EpllSeries:
        spec = options.get("epll") or epll_spec(config)
        h_max = int(options.get("epll_harmonics", config.model.epll_harmonics))
        if not 0 <= h_max <= MAX_EPLL_HARMONICS:
            raise ValueError(f"harmonics must be in 0..{MAX_EPLL_HARMONICS}, got {h_max}")
        if spec.chain == names.EPLL_THREE_PHASE:
            h_max = 0  # the three-phase E-PLL has no ripple: its first-order average is exact
        return cls(spec=spec, harmonics=h_max, options=dict(options))

    @property
    def states(self) -> tuple[State, ...]:
        return STATES

    @property
    def n_components(self) -> int:
        return 2 * self.harmonics + 1

    def bind(self, eq: Equilibrium) -> EpllSeries:
        return replace(self, quadrature=RippleQuadrature.at(self.harmonics, eq.omega))

    def parameters(self, config: Any, idx: np.ndarray, eq: Equilibrium) -> dict[str, Any]:
        """The gains of the chain's first-order average (`EpllLoopGains.averaged`: × 3 for a
        three-phase chain that sums its phases' updates)."""
        loop = loop_gains(self.spec, idx, eq, self.options or {})
        return loop_parameters(loop.averaged(self.spec))

    def initial(self, idx: np.ndarray, eq: Equilibrium, params: Mapping[str, Any]) -> np.ndarray:
        c = input_gain(self.spec)
        xv, xi = c * eq.vm[idx] / SQRT3, c * eq.io[idx] / SQRT3
        zero = np.zeros(idx.size)
        return np.stack([np.abs(xv), zero, np.angle(xv), np.abs(xi), zero, np.angle(xi)], axis=1)

    def block_size(self, r: int) -> int:
        return 6 * r * self.n_components

    def unpack(self, xp: ArrayModule, block: Any, r: int) -> list:
        k = self.n_components
        if isinstance(block, np.ndarray):  # views of the component-major block: (r, …, k)
            cube = block.reshape((k, r, 6) + block.shape[1:])
            if block.ndim == 1:
                return list(cube.T)  # 6 × (r, k)
            return [np.moveaxis(cube[:, :, s], 0, -1) for s in range(6)]
        return [
            xp.hcat([xp.take(block, slice(q * 6 * r + s, (q + 1) * 6 * r, 6)) for q in range(k)])
            for s in range(6)
        ]

    def pack(self, xp: ArrayModule, rates: Sequence[Any], r: int) -> Any:
        k = self.n_components
        if not isinstance(xp, CasadiModule) and np.ndim(rates[0]) == 2:  # one transpose
            return np.asarray(rates).transpose(2, 1, 0).reshape(-1)
        return xp.cat([xp.interleave([f[:, q] for f in rates]) for q in range(k)])

    def pack_values(self, values: np.ndarray) -> np.ndarray:
        means = np.asarray(values, float).reshape(-1)
        return np.concatenate([means, np.zeros(means.size * (self.n_components - 1))])

    def block_states(self, inverter_names: Sequence[str]) -> list[tuple[str, State]]:
        means = super().block_states(inverter_names)
        out = list(means)
        for kind in ("cos", "sin"):
            for h in range(1, self.harmonics + 1):
                out += [
                    (f"{nm}@{kind}{2 * h}", replace(s, rotation=base.ROT_NONE)) for nm, s in means
                ]
        return out

    def _samples(self, xp: ArrayModule, ctx: Context) -> list:
        if "samples" not in ctx.memo:  # shared by `outputs` and `rates`
            ctx.memo["samples"] = xp.mm_each(ctx.states, self.quadrature.basis)
        return ctx.memo["samples"]

    def outputs(self, ctx: Context) -> dict[str, Any]:
        xp, qd = ctx.xp, self.quadrature
        av, _, pv, ai, _, pi_ = self._samples(xp, ctx)
        s = power_scale(self.spec) * av * ai
        mean = np.full(qd.theta.size, 1.0 / qd.theta.size)
        return {
            base.P_M: xp.mm(s * xp.cos(pv - pi_), mean),
            base.Q_M: xp.mm(s * xp.sin(pv - pi_), mean),
        }

    def rates(self, ctx: Context) -> list:
        xp, qd, p = ctx.xp, self.quadrature, ctx.params
        av, wv, pv, ai, wi, pi_ = self._samples(xp, ctx)
        vr, vi, ir, ii = epll_inputs(ctx, input_gain(self.spec))
        n_pts = qd.theta.size
        theta = xp.outer(xp.param(np.ones(_rows(ctx))), qd.theta)

        def instant(xr: Any, xi: Any, amp: Any, dw: Any, psi: Any, k2: str, k3: str) -> tuple:
            sig = SQRT2 * (xp.outer(xr, np.cos(qd.theta)) - xp.outer(xi, np.sin(qd.theta)))
            gains = EpllGains(*(xp.spread(p[k], n_pts) for k in ("epll_k1", k2, k3)))
            return epll_rhs(sig, amp, dw, psi, theta, gains, xp)

        fv = instant(vr, vi, av, wv, pv, "epll_k2_v", "epll_k3_v")
        fi = instant(ir, ii, ai, wi, pi_, "epll_k2_i", "epll_k3_i")
        proj = xp.mm_each((*fv, *fi), qd.weight.T)
        shift = xp.mm_each(ctx.states, qd.shift.T)
        return [f + c for f, c in zip(proj, shift, strict=True)]

    def report(
        self, rows: np.ndarray, t_s: np.ndarray, params: Mapping[str, Any], omega: float
    ) -> dict[str, np.ndarray]:
        k = self.n_components
        h = np.arange(1, self.harmonics + 1)
        ang = 2.0 * omega * np.outer(np.asarray(t_s, float), h)
        basis = np.hstack([np.ones((ang.shape[0], 1)), np.cos(ang), np.sin(ang)])  # (N, K)
        coeff = np.asarray(rows).reshape(rows.shape[0], k, -1, 6)
        inst = np.einsum("tqns,tq->tns", coeff, basis)
        return {
            "epll_f_hz": (inst[:, :, 1] + omega) / (2 * np.pi),
            "epll_v_amp_v": SQRT2 * inst[:, :, 0],
        }


def _rows(ctx: Context) -> int:
    """The number of inverters of the group."""
    return int(ctx.states[0].shape[0])
