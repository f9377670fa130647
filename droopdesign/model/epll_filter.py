""" "The E-PLL is the filter": the dynamic network with the droop law reading the three-phase
E-PLLs' P and Q directly, no low-pass in series (``epll.filter = "epll"``; derivation:
docs/epll_model.md §6c).

Per inverter the two three-phase E-PLLs (voltage, current; `epll_chain_rhs` with three
phases, whose first-order average is exact for balanced inputs, docs/epll_model.md §6b) give
P_m + j·Q_m = s·Â_v·Â_i·e^{j(ψ̂_v − ψ̂_i)}, and the droop law is the paper's algebraic one::

    ω = ω0 − kp·(P_m − P0),   |E| = E0 − kv'·(Q_m − Q0),   dδ/dt = ω − ω*

With no low-pass, Δω and |E| are outputs, not states: the inverter keeps one state, its angle
δ, and e = |E|·e^{jδ}. **wf is the E-PLLs' amplitude bandwidth**: both E-PLLs' amplitude-loop
gains are set by wf (`droopdesign.model.components.epll.filter_gains`) so that their averaged
amplitude trackers dÂ/dt = √2·g_c·k1·(|X| − Â) are first-order lags of corner wf (g_c·k1 =
wf/√2; g_c = 3 for a chain that sums its phases' updates, else 1), exactly the paper's P, Q
filter when the E-PLL is replaced by a first-order tracker. The phase/frequency loops keep the
configured ωn, ξ, A0 (``epll.phase_loop = "own"``, the default), or their ωn is tied to wf
(``"wf"``: k2 ∝ wf², k3 ∝ wf).

State vector: [δ] per inverter (rad), the ``dynamic_network`` network states (its states after
the 3n droop states), then the E-PLL states [Â_v, Δω̂_v, ψ̂_v, Â_i, Δω̂_i, ψ̂_i] per inverter
(``tracker``: [P_m, Q_m] per inverter instead, the first-order tracker dS_m/dt = wf·(S − S_m)
of the measured power, which is the ``dynamic_network`` level exactly).

Gains: kp enters the δ rows, kv' the rows fed by |E| (network and E-PLLs), wf the amplitude
rows, wf_i·kv'_j the amplitude rows of inverter i through an input that |E_j| moves
algebraically, so A is affine in the coefficients [1, wf_i, kp_i, kv'_i, wf_i·kv'_j] (not in
the low-pass levels' [1, wf, kp·wf, kv'·wf]); with the phase loop tied to wf its k2 adds
[wf_i², wf_i²·kv'_j]: `FilterAffine`. A is the complex-step derivative (exact to rounding) of `rhs`, taken once per
coefficient. `build_epll_level` returns this model for ``epll.filter = "epll"`` (so the
``dynamic_network_epll`` level, the verdict and the analysis use it); its droop block has one
state per inverter, so it gives its modes' groups itself (`state_groups`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.config import Config, EpllSpec
from droopdesign.errors import ConfigError
from droopdesign.model.components.droop import DroopLaw
from droopdesign.model.components.epll import (
    algebraic_droop,
    input_gain,
    power_scale,
)
from droopdesign.model.dynamic import DynamicModel, build_dynamic_model, realify
from droopdesign.model.dynamic_epll import (
    EpllLoopGains,
    _epll_inputs,
    build_epll_model,
    epll_spec,
)
from droopdesign.model.operating_point import OperatingPoint
from droopdesign.model.state_matrix import AffineStateMatrix
from droopdesign.model.system import Gains

SQRT2 = math.sqrt(2.0)
SQRT3 = math.sqrt(3.0)
#: The measurement blocks: the three-phase E-PLLs, or the first-order tracker of S (test).
EPLL_BLOCK, TRACKER_BLOCK = "epll", "tracker"


@dataclass(frozen=True)
class FilterAffine(AffineStateMatrix):
    """A = Σ_k coeff_k·basis_k with the coefficients [1, wf_i, kp_i, kv'_i, wf_i·kv'_j]: an
    inverter's |E| (kv'_j) reaches the amplitude rows (wf_i) of every E-PLL whose input it
    moves algebraically (its own voltage; behind coupling impedances, the PCC voltages). With
    `quadratic` (the phase loop tied to wf, k2 ∝ wf²) also [wf_i², wf_i²·kv'_j].

    Attributes
    ----------
    basis : ndarray, shape (1 + 3n + n², m, m), or (1 + 4n + 2n², m, m) with `quadratic`
    quadratic : bool
    """

    quadratic: bool = False

    def coefficients(self, kp: np.ndarray, kv_ll: np.ndarray, wf: np.ndarray) -> np.ndarray:
        """Coefficients (..., 1 + 3n + n²): [1, wf, kp, kv', wf_i·kv'_j (i-major)]; with
        `quadratic` then [wf², wf_i²·kv'_j] (..., 1 + 4n + 2n²)."""
        kp, kv_ll, wf = np.broadcast_arrays(kp, kv_ll, wf)
        one = np.ones(kp.shape[:-1] + (1,))

        def cross(x: np.ndarray) -> np.ndarray:  # x_i·kv'_j, i-major
            return (x[..., :, None] * kv_ll[..., None, :]).reshape(kp.shape[:-1] + (-1,))

        out = [one, wf, kp, kv_ll, cross(wf)]
        if self.quadratic:
            out += [wf * wf, cross(wf * wf)]
        return np.concatenate(out, axis=-1)

    def gain_derivatives(
        self, kp: np.ndarray, kv_ll: np.ndarray, wf: np.ndarray, basis_scale: float = 1.0
    ) -> np.ndarray:
        """∂A/∂(kp_i, kv_i, wf_i) for gains (..., n), shape (..., n, 3, m, m), kv = basis_scale·kv'.

        From the coefficients: ∂c/∂kp_i picks P_i, ∂c/∂kv'_j picks V_j + Σ_i wf_i·VW_ij
        (+ Σ_i wf_i²·VW2_ij), ∂c/∂wf_i picks W_i + Σ_j kv'_j·VW_ij (+ 2·wf_i·(W2_i +
        Σ_j kv'_j·VW2_ij)) (kv' = kv / basis_scale, so ∂/∂kv = ∂/∂kv' / c).
        """
        kp, kv_ll, wf = np.broadcast_arrays(
            np.asarray(kp, float), np.asarray(kv_ll, float), np.asarray(wf, float)
        )
        b = np.asarray(self.basis)
        lead, n = kp.shape[:-1], kp.shape[-1]
        wf2, kv2 = wf.reshape(-1, n), kv_ll.reshape(-1, n)
        w, p, v = b[1 : 1 + n], b[1 + n : 1 + 2 * n], b[1 + 2 * n : 1 + 3 * n]
        end = 1 + 3 * n + n * n
        vw = b[1 + 3 * n : end].reshape((n, n) + b.shape[1:])  # [i, j]: wf_i·kv'_j
        out = np.empty((wf2.shape[0], n, 3) + b.shape[1:])
        out[:, :, 0] = p
        out[:, :, 1] = v + np.einsum("bi,ijrc->bjrc", wf2, vw)
        out[:, :, 2] = w + np.einsum("bj,ijrc->birc", kv2, vw)
        if self.quadratic:
            w2 = b[end : end + n]
            vw2 = b[end + n :].reshape((n, n) + b.shape[1:])  # [i, j]: wf_i²·kv'_j
            out[:, :, 1] += np.einsum("bi,ijrc->bjrc", wf2 * wf2, vw2)
            d2 = w2[None] + np.einsum("bj,ijrc->birc", kv2, vw2)
            out[:, :, 2] += 2.0 * wf2[:, :, None, None] * d2
        out[:, :, 1] /= basis_scale
        return out.reshape(lead + out.shape[1:])


@dataclass(frozen=True)
class EpllFilterModel:
    """The "E-PLL is the filter" model at its equilibrium (module docstring).

    Attributes
    ----------
    base : DynamicModel
        The ``dynamic_network`` level whose network (and equilibrium) it shares.
    spec : EpllSpec
    block : str
        ``epll`` or ``tracker``.
    loop : EpllLoopGains
        The E-PLLs' configured per-update gains (k1, and with ``phase_loop = "wf"`` k2, k3,
        are then set by wf: `EpllLoopGains.as_filter`).
    x0 : ndarray, shape (m,)
    state_names : tuple of str
    basis : ndarray, shape (1 + 3n + n², m, m)
    op : OperatingPoint
        The base level's (a phasor run replaces it, with the base's, per segment).
    """

    base: DynamicModel
    spec: EpllSpec
    block: str
    loop: EpllLoopGains
    x0: np.ndarray
    state_names: tuple[str, ...]
    basis: np.ndarray
    op: OperatingPoint

    @property
    def system(self) -> Any:
        """The droop system (of the base level)."""
        return self.base.system

    @property
    def state_groups(self) -> tuple[str, ...]:
        """The mode-label group of every state (`droopdesign.analysis.modes.MODE_GROUPS`): the
        angles ``droop``, the network states ``network``, the E-PLLs' ``measurement`` (with no
        low-pass the voltage droop has no state of its own: no state is ``voltage``)."""
        n, nn = self.system.n, self.base.x0.size - 3 * self.system.n
        return ("droop",) * n + ("network",) * nn + ("measurement",) * (self.x0.size - n - nn)

    def gain_derivatives(self, gains: Gains | None = None) -> np.ndarray:
        """∂A/∂(kp_i, kv_i, wf_i) (kv in the config's voltage basis), shape (n, 3, m, m)."""
        g = gains or self.system.gains
        c = self.system.basis_scale
        return self.affine().gain_derivatives(*_gain_arrays(self, g), c)

    def participation_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(T, droop): the map to the states whose participation is judged (here the identity:
        the angles are polar already and there is no |E| state) and the mask of the droop and
        voltage states (`state_groups`), the modes a design counts (as `Modes.selected`)."""
        groups = np.array(self.state_groups)
        return np.eye(groups.size), (groups == "droop") | (groups == "voltage")

    def state_matrix(self, gains: Gains | None = None) -> np.ndarray:
        """A at `gains` (default: the system's), shape (m, m)."""
        g = gains or self.system.gains
        return self.affine().evaluate(
            np.asarray(g.kp, float), np.asarray(g.kv, float) / self.system.basis_scale, g.wf
        )

    def affine(self) -> FilterAffine:
        """The affine basis in [1, wf_i, kp_i, kv'_i, wf_i·kv'_j] (and [wf_i², wf_i²·kv'_j]
        with the phase loop tied to wf)."""
        return FilterAffine(basis=self.basis, quadratic=_tied(self.spec))

    def structural_vector(self) -> np.ndarray:
        """Right null vector of A: every angle and phasor rotated alike."""
        n, m0 = self.system.n, self.base.x0.size
        v = np.zeros_like(self.x0)
        v[:n] = 1.0
        xb = np.asarray(self.base.x0)
        v[n : n + m0 - 3 * n : 2], v[n + 1 : n + m0 - 3 * n : 2] = (
            -xb[3 * n + 1 :: 2],
            xb[3 * n :: 2],
        )
        if self.block == EPLL_BLOCK:
            off = n + m0 - 3 * n
            v[off + 2 :: 3] = 1.0  # ψ̂_v, ψ̂_i
        return v

    def rhs(self, x: np.ndarray, gains: Gains | None = None) -> np.ndarray:
        """dx/dt at state `x` (real, or complex for the complex step)."""
        g = gains or self.system.gains
        return filter_rhs(self, np.asarray(x), *_gain_arrays(self, g))


def _gain_arrays(model: EpllFilterModel, g: Gains) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    kvl = np.asarray(g.kv, float) / model.system.basis_scale
    return np.asarray(g.kp, float), kvl, np.asarray(g.wf, float)


def measured_power(model: EpllFilterModel, x: np.ndarray) -> tuple[Any, Any]:
    """(P_m, Q_m) (W, var; shape (n,)) at state `x`: the E-PLLs' product or the tracker's."""
    n, nn = model.system.n, model.base.x0.size - 3 * model.system.n
    xm = x[n + nn :]
    if model.block == TRACKER_BLOCK:
        return xm[0::2], xm[1::2]
    av, pv, ai, pi_ = xm[0::6], xm[2::6], xm[3::6], xm[5::6]
    s = power_scale(model.spec) * av * ai
    return s * np.cos(pv - pi_), s * np.sin(pv - pi_)


def base_states(model: EpllFilterModel, x: np.ndarray, p0_w: Any, q0_var: Any) -> np.ndarray:
    """The ``dynamic_network`` layout [Δω, e_d, e_q]·n + network of states `x` (N, m) at the
    set-points `p0_w`, `q0_var` ((N, n) or (n,)): Δω and e = |E|·e^{jδ} from the droop law."""
    x = np.atleast_2d(np.asarray(x, float))
    n, op = model.system.n, model.op
    g = model.system.gains
    law = DroopLaw(
        g.kp,
        g.kv / model.system.basis_scale,
        g.wf,
        op.omega_rad_s - op.omega0,
        p0_w,
        q0_var,
        op.e0_ll_v,
    )
    pm, qm = measured_power(model, x.T)
    dw, mag = algebraic_droop(law, pm.T, qm.T)
    nn = model.base.x0.size - 3 * n
    out = np.empty((x.shape[0], 3 * n + nn))
    out[:, 0 : 3 * n : 3] = dw
    out[:, 1 : 3 * n : 3], out[:, 2 : 3 * n : 3] = mag * np.cos(x[:, :n]), mag * np.sin(x[:, :n])
    out[:, 3 * n :] = x[:, n : n + nn]
    return out


def filter_rhs(
    model: EpllFilterModel, x: np.ndarray, kp: np.ndarray, kvl: np.ndarray, wf: np.ndarray
) -> np.ndarray:
    """dx/dt in real arithmetic (so that a complex `x` gives the complex-step derivative)."""
    n, base = model.system.n, model.base
    nn = base.x0.size - 3 * n
    op = base.op
    pm, qm = measured_power(model, x)
    law = DroopLaw(
        kp, kvl, wf, op.omega_rad_s - np.asarray(op.omega0), op.p0_w, op.q0_var, op.e0_ll_v
    )
    dw, mag = algebraic_droop(law, pm, qm)
    zr = np.empty(2 * n + nn, dtype=x.dtype)
    zr[0 : 2 * n : 2], zr[1 : 2 * n : 2] = mag * np.cos(x[:n]), mag * np.sin(x[:n])
    zr[2 * n :] = x[n : n + nn]
    lin = base.linear
    cur, vm = realify(lin.h) @ zr, realify(lin.m) @ zr  # interleaved (re, im)
    out = np.empty_like(x)
    out[:n] = dw
    out[n : n + nn] = realify(lin.f) @ zr
    if model.block == TRACKER_BLOCK:
        p = vm[0::2] * cur[0::2] + vm[1::2] * cur[1::2]
        q = vm[1::2] * cur[0::2] - vm[0::2] * cur[1::2]
        out[n + nn :: 2], out[n + nn + 1 :: 2] = wf * (p - pm), wf * (q - qm)
        return out
    c = input_gain(model.spec)
    lp = model.loop.as_filter(wf, model.spec).averaged(model.spec)  # the chain's average
    k1 = lp.k1
    for j, (sig, k2, k3) in enumerate(((vm, lp.k2_v, lp.k3_v), (cur, lp.k2_i, lp.k3_i))):
        xr = (c.real * sig[0::2] - c.imag * sig[1::2]) / SQRT3
        xi = (c.imag * sig[0::2] + c.real * sig[1::2]) / SQRT3
        off = n + nn + 3 * j
        amp, dwh, psi = x[off::6], x[off + 1 :: 6], x[off + 2 :: 6]
        re_w = xr * np.cos(psi) + xi * np.sin(psi)
        im_w = xi * np.cos(psi) - xr * np.sin(psi)
        out[off::6] = SQRT2 * k1 * (re_w - amp)
        out[off + 1 :: 6] = SQRT2 * k2 * im_w
        out[off + 2 :: 6] = dwh + SQRT2 * k3 * im_w
    return out


def _jacobian(model: EpllFilterModel, kp: Any, kvl: Any, wf: Any) -> np.ndarray:
    """Complex-step Jacobian of `filter_rhs` at x0 (exact to rounding)."""
    x0 = np.asarray(model.x0, float)
    m, h = x0.size, 1e-30
    jac = np.empty((m, m))
    for k in range(m):
        xc = x0.astype(complex)
        xc[k] += 1j * h
        jac[:, k] = filter_rhs(model, xc, kp, kvl, wf).imag / h
    return jac


def _tied(spec: EpllSpec) -> bool:
    """The phase loop's ωn is wf (``epll.phase_loop = "wf"``): A is quadratic in wf."""
    return spec.phase_loop == names.EPLL_WF_PHASE_LOOP


def _basis(model: EpllFilterModel) -> np.ndarray:
    """The affine basis [A0, W_i, P_i, V_i, VW_ij] (and [W2_i, VW2_ij] with the phase loop tied
    to wf; the coefficients of `FilterAffine`). A is a polynomial in wf_i of degree 1 (2 when
    tied) and in kv'_j of degree 1, so the parts follow from its Jacobians at the unit gains
    (and twice the unit wf) exactly, to rounding."""
    n = model.system.n
    zero, unit = np.zeros(n), np.eye(n)
    a0 = _jacobian(model, zero, zero, zero)
    p = [_jacobian(model, unit[i], zero, zero) - a0 for i in range(n)]
    v = [_jacobian(model, zero, unit[i], zero) - a0 for i in range(n)]
    f1 = [_jacobian(model, zero, zero, unit[i]) for i in range(n)]  # a0 + W + W2
    g1 = [[_jacobian(model, zero, unit[j], unit[i]) for j in range(n)] for i in range(n)]
    if not _tied(model.spec):
        w = [f - a0 for f in f1]
        vw = [g1[i][j] - a0 - w[i] - v[j] for i in range(n) for j in range(n)]
        return np.stack([a0, *w, *p, *v, *vw])
    f2 = [_jacobian(model, zero, zero, 2.0 * unit[i]) for i in range(n)]  # a0 + 2W + 4W2
    g2 = [[_jacobian(model, zero, unit[j], 2.0 * unit[i]) for j in range(n)] for i in range(n)]
    w2 = [(f2[i] - 2.0 * f1[i] + a0) / 2.0 for i in range(n)]
    w = [f1[i] - a0 - w2[i] for i in range(n)]
    d1 = [[g1[i][j] - f1[i] - v[j] for j in range(n)] for i in range(n)]  # VW + VW2
    d2 = [[g2[i][j] - f2[i] - v[j] for j in range(n)] for i in range(n)]  # 2VW + 4VW2
    vw2 = [(d2[i][j] - 2.0 * d1[i][j]) / 2.0 for i in range(n) for j in range(n)]
    vw = [d1[i][j] - vw2[i * n + j] for i in range(n) for j in range(n)]
    return np.stack([a0, *w, *p, *v, *vw, *w2, *vw2])


def _names(base: DynamicModel, block: str) -> tuple[str, ...]:
    inv = base.network.inverter_names
    meas = (
        ("p_m", "q_m")
        if block == TRACKER_BLOCK
        else ("v_amp", "v_dw", "v_psi", "i_amp", "i_dw", "i_psi")
    )
    out = [f"{name}.delta" for name in inv]
    out += list(base.state_names[3 * len(inv) :])
    out += [f"epll:{name}.{s}" for name in inv for s in meas]
    return tuple(out)


def build_epll_filter_model(
    config: Config,
    system: Any,
    node_capacitance_f: float | None = None,
    epll: EpllSpec | None = None,
    block: str = EPLL_BLOCK,
    current_peak_a: np.ndarray | None = None,
    voltage_peak_v: np.ndarray | None = None,
) -> EpllFilterModel:
    """The "E-PLL is the filter" model of `config` at the ``dynamic_network`` equilibrium.

    Parameters
    ----------
    config, system
        The config and its droop system (``dispatch`` mode: the equilibrium is gain-free).
    node_capacitance_f : float, optional
        As ``dynamic_network``.
    epll : EpllSpec, optional
        The E-PLLs (default `epll_spec(config)`); must have ``chain = "three_phase"``.
    block : str
        ``epll`` (the model) or ``tracker`` (the E-PLLs replaced by a first-order tracker).
    current_peak_a, voltage_peak_v : ndarray, shape (n,), optional
        The peaks that normalize the E-PLLs' k2, k3 (default: this equilibrium's; a run keeps
        its initial ones through events, as `build_epll_model`).

    Raises
    ------
    ConfigError
        A single-phase chain, or an inverter with no current (its E-PLL cannot lock).
    """
    spec = epll_spec(config) if epll is None else epll
    if block == EPLL_BLOCK and spec.chain != names.EPLL_THREE_PHASE:
        raise ConfigError("epll.filter", "'epll' needs chain = 'three_phase'")
    base = build_dynamic_model(config, system, node_capacitance_f)
    n = system.n
    xa_v, xa_i = _epll_inputs(base)
    c = input_gain(spec)
    xv, xi = c * xa_v, c * xa_i
    loop = EpllLoopGains.at(
        spec,
        SQRT2 * np.abs(xa_i) if current_peak_a is None else current_peak_a,
        SQRT2 * np.abs(xa_v) if voltage_peak_v is None else voltage_peak_v,
    )
    xb = np.asarray(base.x0)
    e0 = xb[1 : 3 * n : 3] + 1j * xb[2 : 3 * n : 3]
    if block == TRACKER_BLOCK:
        s = (base.linear.m @ _z(xb, n)) * np.conj(base.linear.h @ _z(xb, n))
        meas = np.stack([s.real, s.imag], axis=1).reshape(-1)
    else:
        z0 = np.zeros(n)
        meas = np.stack([np.abs(xv), z0, np.angle(xv), np.abs(xi), z0, np.angle(xi)], 1).reshape(-1)
    x0 = np.concatenate([np.angle(e0), xb[3 * n :], meas])
    names_ = _names(base, block)
    model = EpllFilterModel(base, spec, block, loop, frozen(x0), names_, np.zeros(0), base.op)
    return replace(model, basis=frozen(_basis(model)))


def build_epll_level(
    config: Config,
    system: Any,
    node_capacitance_f: float | None = None,
    epll: EpllSpec | None = None,
    harmonics: int | None = None,
    current_peak_a: np.ndarray | None = None,
    voltage_peak_v: np.ndarray | None = None,
) -> Any:
    """The ``dynamic_network_epll`` level's model for its E-PLL: `build_epll_model` (the
    low-pass in series), or with ``epll.filter = "epll"`` the `EpllFilterModel` (`harmonics`
    does not apply); parameters as `build_epll_model`."""
    spec = epll_spec(config) if epll is None else epll
    if spec.is_filter:
        return build_epll_filter_model(
            config, system, node_capacitance_f, spec, EPLL_BLOCK, current_peak_a, voltage_peak_v
        )
    return build_epll_model(
        config,
        system,
        node_capacitance_f,
        spec,
        harmonics,
        current_peak_a=current_peak_a,
        voltage_peak_v=voltage_peak_v,
    )


def _z(xb: np.ndarray, n: int) -> np.ndarray:
    return np.concatenate(
        [xb[1 : 3 * n : 3] + 1j * xb[2 : 3 * n : 3], xb[3 * n :: 2] + 1j * xb[3 * n + 1 :: 2]]
    )


__all__ = [
    "EPLL_BLOCK",
    "TRACKER_BLOCK",
    "EpllFilterModel",
    "FilterAffine",
    "build_epll_filter_model",
    "build_epll_level",
    "filter_rhs",
    "measured_power",
]
