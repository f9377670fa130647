"""The ``dynamic_network_epll`` fidelity level: the dynamic network with the E-PLL measurement.

The EMT backend with ``measurement = "epll"`` (`droopdesign.simulate.emt`) measures each
inverter's power with two single-phase enhanced PLLs (paper eqs. 25–28 with the error factor
that eqs. 26–27 omit), one on the phase-a source voltage, one on the phase-a inverter current,
and forms P_m + j·Q_m = 3·Â_v·Â_i·exp(j·(φ̂_v − φ̂_i)); the droop law low-passes P_m, Q_m with
its corner wf exactly as at the ``dynamic_network`` level. This module is that chain in the
frame rotating at the equilibrium frequency ω*, by generalized averaging (derivation and the
comparison with EMT: docs/epll_model.md).

One E-PLL, input x(t) = √2·Re(X·e^{jω*t}) (X: rms phasor of the phase signal, from the network
states), states Â (rms, signal unit), Δω̂ = ω̂ − ω* (rad/s), ψ̂ = φ̂ − ω*·t (rad)::

    e = x − √2·Â·cos φ̂,   dÂ/dt = 2·k1·e·cos φ̂,   dΔω̂/dt = −2·k2·e·sin φ̂,
    dψ̂/dt = Δω̂ − 2·k3·e·sin φ̂,                    φ̂ = ω*·t + ψ̂

Its right-hand side has, for slowly varying X, Â, ψ̂, a mean and a ripple at 2ω*. Averaged over
the ripple period (first order; `epll_averaged_rhs`)::

    w = X·e^{−jψ̂},   dÂ/dt = √2·k1·(Re w − Â),   dΔω̂/dt = √2·k2·Im w,
    dψ̂/dt = Δω̂ + √2·k3·Im w

The ripple is not small for the paper's gains (loop bandwidths of 100–300 rad/s against
2ω* = 754 rad/s), and it acts back on the mean: a single-phase E-PLL is a periodically
time-varying system. With ``harmonics = H ≥ 1`` every E-PLL state is therefore a truncated
Fourier series y(t) = y_0 + Σ_{h=1..H} (y_ch·cos 2hω*t + y_sh·sin 2hω*t) whose coefficients are
states (generalized averaging, the dynamic phasors of index 2h):

    dy_0/dt  = ⟨f⟩_0,   dy_ch/dt = ⟨f⟩_ch − 2hω*·y_sh,   dy_sh/dt = ⟨f⟩_sh + 2hω*·y_ch

with ⟨f⟩ the Fourier coefficients of the E-PLL right-hand side over one ripple period, evaluated
by an N-point quadrature (N = 4·(H + 1), exact for the linearization). The inputs X are the
network's (mean) phasors, and the droop law sees the mean of P_m + j·Q_m: the ripple that P_m,
Q_m pass on through the low-pass to the droop and the network, and back into the current E-PLL,
is not modelled (docs/epll_model.md gives its size: the dominant mode of the paper's case
comes out 1–4 1/s better damped than in EMT). ``harmonics = 0`` is the first-order average.

The ``three_phase`` chain (``epll.chain``, `droopdesign.names.EPLL_CHAINS`) replaces each
single-phase E-PLL by a three-phase one on the abc quantities, the mean (``epll.combine =
"average"``) or the sum (``"sum"``) of the three phases' updates
(`droopdesign.model.components.epll.epll_chain_rhs`): for balanced inputs its right-hand side
*is* the first-order average above at every instant, with every gain times `combination_gain`
(1 or 3), so the level models it exactly with ``harmonics = 0`` (forced for that chain), with
no ripple anywhere in the loop.

Inputs: X_v = e/√3 (the phase-a voltage of the ideal source; e is the line-to-line rms phasor of
the single-phase equivalent; behind a coupling impedance the PCC voltage v_pcc/√3 instead) and
X_i = i_inv/√3 (the phase-a current; S = e·conj(i_inv) is the three-phase total, behind a
coupling impedance S = v_pcc·conj(i_inv); an inverter with an LC filter is measured at its
source, `droopdesign.network.coupling`). Gains as in the EMT backend: the voltage E-PLL k2 = ωn²/A0, k3 = 2ξωn/A0
(`EpllSpec`), the current E-PLL the same k1, ξ, ωn with A0 replaced by the equilibrium
phase-current peak √2·|i_inv|/√3, so its loop runs at the design ωn, ξ at the operating point; the
voltage loop runs at ωn·√(x̂/A0), ξ·√(x̂/A0) for the phase-voltage peak x̂ = √2·|e|/√3.

The droop law of inverter i is that of the ``dynamic_network`` level with the measured powers::

    dΔω/dt  = −wf·(Δω + ω* − ω0) − kp·wf·(⟨P_m⟩_0 − P0)
    d|e|/dt = −wf·(|e| − E0) − (kv/c)·wf·(⟨Q_m⟩_0 − Q0),  P_m + jQ_m = 3·Â_v·Â_i·e^{j(ψ̂_v − ψ̂_i)}

so wf remains the corner of the power low-pass that follows the E-PLLs: the measurement is the
cascade of the E-PLL loops and that low-pass. For a slow input the amplitude loop adds the lag
1/(√2·k1) to the low-pass's 1/wf (first-order equivalent corner 1/(1/wf + 1/(√2·k1))), while
the phase/frequency loop, of type 2, adds no first-order lag; with k1, ωn → ∞ the level tends
to ``dynamic_network`` with the same wf.

State vector: the ``dynamic_network`` states ([Δω, e_d, e_q] per inverter, [i_d, i_q] per R-L
branch whose current is a state, [v_d, v_q] per capacitor node), then the E-PLL means per inverter [Â_v (V), Δω̂_v, ψ̂_v,
Â_i (A), Δω̂_i, ψ̂_i] named ``epll:<inverter>.<state>``, then for h = 1..H the cosine and the sine
coefficients of the same 6n states, named ``epll:<inverter>.<state>@cos<2h>`` and ``@sin<2h>``
(the prefix `MEASUREMENT_PREFIX` marks measurement states for the mode labels). The equilibrium
is that of the ``dynamic_network`` level with the E-PLLs locked (Â = |X|, Δω̂ = 0, ψ̂ = arg X, no
ripple). The E-PLL gains are fixed numbers and the ripple lives on the E-PLL rows only, so A has
the affine structure of `DynamicModel`, A = a0 + rows(wf)·w + rows(kp·wf)·p + rows(kv'·wf)·v
with only the first 3n (inverter) rows depending on the droop gains; the measured powers enter
the p and v parts through the E-PLL columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.config import Config, EpllSpec
from droopdesign.errors import ConfigError
from droopdesign.model.components.droop import droop_law, droop_linear_parts
from droopdesign.model.components.epll import (
    EpllGains,
    averaged_gains,
    epll_rhs,
    filter_gains,
    input_gain,
    power_scale,
)
from droopdesign.model.dynamic import (
    DynamicModel,
    DynamicNetwork,
    LinearNetwork,
    build_dynamic_model,
    network_phasors,
    realify,
    state_to_z,
)
from droopdesign.model.operating_point import OperatingPoint
from droopdesign.model.state_matrix import AffineStateMatrix
from droopdesign.model.system import DroopSystem, Gains

SQRT2 = math.sqrt(2.0)
SQRT3 = math.sqrt(3.0)
#: Name prefix of the measurement (E-PLL) states; `droopdesign.analysis.modes` labels the modes
#: they dominate ``measurement``.
MEASUREMENT_PREFIX = "epll:"
#: The E-PLL states of one inverter, in order.
EPLL_STATES = ("v_amp", "v_dw", "v_psi", "i_amp", "i_dw", "i_psi")
#: Default number of ripple harmonics (of 2ω*) per E-PLL state.
EPLL_HARMONICS = 1
#: Largest supported number of ripple harmonics.
MAX_EPLL_HARMONICS = 3


@dataclass(frozen=True)
class EpllLoopGains:
    """Per-inverter gains of the two E-PLLs (the EMT backend's, see the module docstring): the
    voltage E-PLL at the configured A0, the current E-PLL normalized to the equilibrium
    phase-current peak, each an `EpllGains` of arrays of shape (n,).

    Attributes
    ----------
    voltage : EpllGains
        k1 (1/s), k2 = ωn²/A0 (rad/s² per V), k3 = 2ξωn/A0 (rad/s per V).
    current : EpllGains
        The same with A0 → the equilibrium phase-current peak (per A).
    """

    voltage: EpllGains
    current: EpllGains

    @classmethod
    def at(
        cls,
        spec: EpllSpec,
        current_peak_a: np.ndarray,
        voltage_peak_v: np.ndarray | None = None,
    ) -> EpllLoopGains:
        """Gains of `spec`, the current E-PLLs normalized by the peak of their input at the
        phase-current peaks `current_peak_a` (A, shape (n,)); with ``normalization =
        "operating_point"`` the voltage E-PLLs likewise at the phase-voltage peaks
        `voltage_peak_v` (V, shape (n,)), else by A0. The input's peak is |c| times the phase
        peak (`input_gain`: √3 for a line-to-line input)."""
        scale = abs(input_gain(spec))
        i_peak = scale * np.asarray(current_peak_a, float)
        one = np.ones_like(i_peak)
        v_norm = spec.a0_v * one
        if spec.normalization == names.EPLL_OP_NORMALIZATION:
            if voltage_peak_v is None:
                raise ValueError("operating-point normalization needs the voltage peaks")
            v_norm = scale * np.asarray(voltage_peak_v, float) * one
        unit = EpllGains.from_spec(spec, 1.0)
        return cls(
            voltage=EpllGains(
                frozen(unit.k1 * one), frozen(unit.k2 / v_norm), frozen(unit.k3 / v_norm)
            ),
            current=EpllGains(
                frozen(unit.k1 * one), frozen(unit.k2 / i_peak), frozen(unit.k3 / i_peak)
            ),
        )

    def averaged(self, spec: EpllSpec) -> EpllLoopGains:
        """The gains of the first-order average of `spec`'s chain (`averaged_gains`: × 3 for
        the three-phase chain that sums its phases' updates)."""
        return EpllLoopGains(*(_frozen_gains(averaged_gains(g, spec)) for g in self._pair))

    def as_filter(self, wf: Any, spec: EpllSpec) -> EpllLoopGains:
        """The per-update gains of the E-PLLs that are the power filter of corners `wf` (rad/s,
        shape (n,); `filter_gains`: k1 from wf, the phase loop's ωn tied to wf with
        ``phase_loop = "wf"``)."""
        return EpllLoopGains(*(filter_gains(g, wf, spec) for g in self._pair))

    @property
    def _pair(self) -> tuple[EpllGains, EpllGains]:
        return self.voltage, self.current

    @property
    def k1(self) -> np.ndarray:
        return self.voltage.k1

    @property
    def k2_v(self) -> np.ndarray:
        return self.voltage.k2

    @property
    def k3_v(self) -> np.ndarray:
        return self.voltage.k3

    @property
    def k2_i(self) -> np.ndarray:
        return self.current.k2

    @property
    def k3_i(self) -> np.ndarray:
        return self.current.k3


def _frozen_gains(g: EpllGains) -> EpllGains:
    return EpllGains(frozen(np.asarray(g.k1)), frozen(np.asarray(g.k2)), frozen(np.asarray(g.k3)))


def current_peaks(model: DynamicModel) -> np.ndarray:
    """Phase-current peaks √2·|i_inv|/√3 (A, shape (n,)) at the equilibrium of a
    ``dynamic_network`` model: the normalization of its current E-PLLs."""
    z0 = network_phasors(np.asarray(model.x0), model.system.n)
    return SQRT2 * np.abs(model.linear.h @ z0) / SQRT3


def voltage_peaks(model: DynamicModel) -> np.ndarray:
    """Phase-voltage peaks √2·|v_meas|/√3 (V, shape (n,)) at the equilibrium of a
    ``dynamic_network`` model: the normalization of its voltage E-PLLs with ``normalization
    = "operating_point"``."""
    z0 = network_phasors(np.asarray(model.x0), model.system.n)
    return SQRT2 * np.abs(model.linear.m @ z0) / SQRT3


def operating_point_voltage_peaks(op: OperatingPoint, measure_bus: np.ndarray) -> np.ndarray:
    """Phase-voltage peaks √(2/3)·|V_m| (V, shape (n,)) where the power is measured at an
    operating point (the EMT backend's normalization with ``normalization =
    "operating_point"``)."""
    return SQRT2 / SQRT3 * np.abs(np.asarray(op.bus_voltages)[np.asarray(measure_bus)])


def operating_point_current_peaks(op: OperatingPoint, measure_bus: np.ndarray) -> np.ndarray:
    """Phase-current peaks √(2/3)·|S|/|V_m| (A, shape (n,)) at an operating point, with S the
    measured power and V_m the voltage where it is measured (the EMT backend's normalization
    of its current E-PLLs)."""
    s = np.abs(np.asarray(op.p_w) + 1j * np.asarray(op.q_var))
    return SQRT2 / SQRT3 * s / np.abs(np.asarray(op.bus_voltages)[np.asarray(measure_bus)])


def epll_spec(config: Config) -> EpllSpec:
    """The E-PLL of the ``dynamic_network_epll`` level of `config`: ``[model] epll``, else
    ``[simulation] epll``, else the `EpllSpec` defaults (the paper's)."""
    if config.model.epll is not None:
        return config.model.epll
    if config.simulation is not None:
        return config.simulation.epll
    return EpllSpec()


def epll_averaged_rhs(
    x: np.ndarray,
    a_hat: np.ndarray,
    dw_hat: np.ndarray,
    psi_hat: np.ndarray,
    k1: Any,
    k2: Any,
    k3: Any,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First-order averaged E-PLL derivatives (module docstring), elementwise.

    Parameters
    ----------
    x : ndarray of complex
        Input rms phasor X (signal unit) in the frame rotating at ω*.
    a_hat, dw_hat, psi_hat : ndarray
        Â (rms, signal unit), Δω̂ (rad/s), ψ̂ (rad).
    k1, k2, k3 : float or ndarray
        Gains (1/s; rad/s² and rad/s per signal unit).

    Returns
    -------
    dÂ/dt (unit/s), dΔω̂/dt (rad/s²), dψ̂/dt (rad/s)
    """
    w = x * np.exp(-1j * psi_hat)
    return (
        SQRT2 * k1 * (w.real - a_hat),
        SQRT2 * k2 * w.imag,
        dw_hat + SQRT2 * k3 * w.imag,
    )


def epll_instant_rhs(
    x: np.ndarray,
    theta: np.ndarray,
    a_hat: np.ndarray,
    dw_hat: np.ndarray,
    psi_hat: np.ndarray,
    k1: Any,
    k2: Any,
    k3: Any,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Instantaneous E-PLL derivatives at carrier angle `theta` = ω*·t (rad), elementwise.

    The input signal is √2·Re(x·e^{jθ}); the E-PLL states as in `epll_averaged_rhs`.
    """
    signal = SQRT2 * np.real(x * np.exp(1j * theta))
    return epll_rhs(signal, a_hat, dw_hat, psi_hat, theta, EpllGains(k1, k2, k3))


@dataclass(frozen=True)
class RippleQuadrature:
    """Fourier coefficients over one ripple period (π/ω*) by an N-point quadrature.

    A state y(τ) = Σ_q y_q·b_q(τ) with b = [1, cos 2hω*τ (h = 1..H), sin 2hω*τ (h = 1..H)];
    its projection ⟨f⟩_p = (1/N)·Σ_k wgt_p(τ_k)·f(τ_k) with wgt = [1, 2·cos, 2·sin].

    Attributes
    ----------
    harmonics : int
        H.
    theta : ndarray, shape (N,)
        Carrier angles ω*·τ_k (rad), N = 4·(H + 1).
    basis : ndarray, shape (2H + 1, N)
        b_q(τ_k).
    weight : ndarray, shape (2H + 1, N)
        wgt_p(τ_k) / N.
    shift : ndarray, shape (2H + 1, 2H + 1)
        The −2hω*·y_sh, +2hω*·y_ch terms (rad/s).
    """

    harmonics: int
    theta: np.ndarray
    basis: np.ndarray
    weight: np.ndarray
    shift: np.ndarray

    @classmethod
    def at(cls, harmonics: int, omega: float) -> RippleQuadrature:
        """The quadrature for `harmonics` ripple harmonics at equilibrium frequency `omega`."""
        h_max = int(harmonics)
        n_pts = 4 * (h_max + 1)
        theta = np.pi * np.arange(n_pts) / n_pts
        hs = np.arange(1, h_max + 1)
        cos, sin = np.cos(2 * np.outer(hs, theta)), np.sin(2 * np.outer(hs, theta))
        basis = np.vstack([np.ones((1, n_pts)), cos, sin])
        weight = np.vstack([np.ones((1, n_pts)), 2 * cos, 2 * sin]) / n_pts
        k = 2 * h_max + 1
        shift = np.zeros((k, k))
        for j, h in enumerate(hs):
            shift[1 + j, 1 + h_max + j] = -2.0 * h * omega
            shift[1 + h_max + j, 1 + j] = 2.0 * h * omega
        return cls(h_max, frozen(theta), frozen(basis), frozen(weight), frozen(shift))

    @property
    def n_components(self) -> int:
        """2H + 1."""
        return 2 * self.harmonics + 1


@dataclass(frozen=True)
class EpllModel:
    """The ``dynamic_network_epll`` model at its equilibrium (the `DynamicModel` interface).

    Attributes
    ----------
    base : DynamicModel
        The ``dynamic_network`` level it extends (its states come first).
    spec : EpllSpec
    loop : EpllLoopGains
    quadrature : RippleQuadrature
    system : DroopSystem
    op : OperatingPoint
    x0 : ndarray, shape (m,)
        Equilibrium state, m = m_base + 6n·(2H + 1).
    parts : tuple of 4 ndarrays, shape (m, m)
        (a0, w, p, v), A = a0 + rows(wf)·w + rows(kp·wf)·p + rows(kv'·wf)·v (as `DynamicModel`).
    state_names : tuple of str
    """

    base: DynamicModel
    spec: EpllSpec
    loop: EpllLoopGains  # the gains of the chain's average (`EpllLoopGains.averaged`)
    quadrature: RippleQuadrature
    system: DroopSystem
    op: OperatingPoint
    x0: np.ndarray
    parts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    state_names: tuple[str, ...]

    @property
    def input_gain(self) -> complex:
        """c: the E-PLLs read c × the phase-a phasor (`input_gain`)."""
        return input_gain(self.spec)

    @property
    def network(self) -> DynamicNetwork:
        """The branches and nodes (of the base level)."""
        return self.base.network

    @property
    def linear(self) -> LinearNetwork:
        """The linear network operator (of the base level)."""
        return self.base.linear

    @property
    def harmonics(self) -> int:
        """Ripple harmonics H per E-PLL state (0: the first-order average)."""
        return self.quadrature.harmonics

    @property
    def n_base(self) -> int:
        """Number of ``dynamic_network`` states (the E-PLL states follow)."""
        return self.base.x0.size

    def state_matrix(self, gains: Gains | None = None) -> np.ndarray:
        """A at `gains` (default: the system's), shape (m, m)."""
        return DynamicModel.state_matrix(self, gains)  # type: ignore[arg-type]

    def affine(self) -> AffineStateMatrix:
        """The per-inverter affine basis (1 + 3n, m, m) for batched evaluation."""
        return DynamicModel.affine(self)  # type: ignore[arg-type]

    def structural_vector(self) -> np.ndarray:
        """Right null vector of A: every phasor, and every mean E-PLL phase ψ̂, rotated alike."""
        v = np.zeros_like(self.x0)
        v[: self.n_base] = self.base.structural_vector()
        v[self.n_base + 2 : self.n_base + 6 * self.system.n : 3] = 1.0  # ψ̂_v, ψ̂_i
        return v

    def _epll_samples(self, x: np.ndarray) -> np.ndarray:
        """The E-PLL states at the quadrature points, shape (6, n, N)."""
        n, k = self.system.n, self.quadrature.n_components
        coeff = np.asarray(x)[self.n_base :].reshape(k, n, 6)
        return np.einsum("qni,qk->ink", coeff, self.quadrature.basis)

    def measured_power(self, x: np.ndarray) -> np.ndarray:
        """The mean ⟨P_m + j·Q_m⟩_0 (W, var; shape (n,)) the droop law sees at state `x`."""
        av, _, pv, ai, _, pi_ = self._epll_samples(x)
        return np.mean(power_scale(self.spec) * av * ai * np.exp(1j * (pv - pi_)), axis=-1)

    def rhs(self, x: np.ndarray) -> np.ndarray:
        """The nonlinear (generalized-averaged) model dx/dt whose Jacobian at `x0` is A."""
        x = np.asarray(x, float)
        n, nb = self.system.n, self.n_base
        lp, qd, c = self.loop, self.quadrature, self.input_gain
        z = network_phasors(x, n, nb)
        cur = self.linear.h @ z
        s_m = self.measured_power(x)
        dnet = self.linear.f @ z
        out = np.empty_like(x)
        out[0 : 3 * n : 3], out[1 : 3 * n : 3], out[2 : 3 * n : 3] = droop_law(
            self.system, self.op
        ).cartesian_rates(x[0 : 3 * n : 3], z[:n].real, z[:n].imag, s_m.real, s_m.imag)
        out[3 * n : nb : 2], out[3 * n + 1 : nb : 2] = dnet.real, dnet.imag
        av, wv, pv, ai, wi, pi_ = self._epll_samples(x)
        th = qd.theta[None, :]
        col = (slice(None), None)
        fv = epll_instant_rhs(
            (c * (self.linear.m @ z) / SQRT3)[col],
            th,
            av,
            wv,
            pv,
            lp.k1[col],
            lp.k2_v[col],
            lp.k3_v[col],
        )
        fi = epll_instant_rhs(
            (c * cur / SQRT3)[col], th, ai, wi, pi_, lp.k1[col], lp.k2_i[col], lp.k3_i[col]
        )
        f = np.stack([*fv, *fi], axis=-1)  # (n, N, 6)
        proj = np.einsum("pk,nki->pni", qd.weight, f)  # (2H + 1, n, 6)
        coeff = x[nb:].reshape(qd.n_components, n, 6)
        proj += np.einsum("pq,qni->pni", qd.shift, coeff)
        out[nb:] = proj.reshape(-1)
        return out


def _epll_jacobian_rows(
    theta: float,
    rows_v: np.ndarray,
    rows_i: np.ndarray,
    xe0: np.ndarray,
    loop: EpllLoopGains,
    m: int,
    off: int,
) -> np.ndarray:
    """Jacobian (6n × m) of the instantaneous E-PLL right-hand side at lock, carrier angle
    `theta`: columns over the base states and the 6n (instantaneous) E-PLL states at `off`.

    `rows_v`, `rows_i` (n, 2, off) give (Re, Im) of the inputs X_v, X_i over the base states.
    """
    n = xe0.shape[0]
    jac = np.zeros((6 * n, m))
    ct, st = math.cos(theta), math.sin(theta)
    for i in range(n):
        for j, (rows, k2, k3) in enumerate(
            ((rows_v, loop.k2_v[i], loop.k3_v[i]), (rows_i, loop.k2_i[i], loop.k3_i[i]))
        ):
            amp, phase = xe0[i, 3 * j], xe0[i, 3 * j + 2]
            ca, sa = math.cos(theta + phase), math.sin(theta + phase)
            ra, rw, rp = 6 * i + 3 * j, 6 * i + 3 * j + 1, 6 * i + 3 * j + 2
            ca_, cw, cp = off + ra, off + rw, off + rp
            # δe = √2·(cos θ·δX_r − sin θ·δX_i) − √2·cos φ̂·δÂ + √2·Â·sin φ̂·δψ̂ (e = 0 at lock)
            de = np.zeros(m)
            de[:off] = SQRT2 * (ct * rows[i, 0] - st * rows[i, 1])
            de[ca_] -= SQRT2 * ca
            de[cp] += SQRT2 * amp * sa
            jac[ra] = 2.0 * loop.k1[i] * ca * de
            jac[rw] = -2.0 * k2 * sa * de
            jac[rp] = -2.0 * k3 * sa * de
            jac[rp, cw] += 1.0
    return jac


def _epll_inputs(base: DynamicModel) -> tuple[np.ndarray, np.ndarray]:
    """The rms phasors X_v = v_meas/√3 and X_i = i_inv/√3 the two E-PLLs lock onto at the
    equilibrium of `base`.

    Raises
    ------
    ConfigError
        An inverter that carries no current (its current E-PLL has no phase to lock onto).
    """
    n = base.system.n
    z0 = network_phasors(np.asarray(base.x0), n)
    xv, xi = base.linear.m @ z0 / SQRT3, base.linear.h @ z0 / SQRT3
    a_i = np.abs(xi)
    dead = np.flatnonzero(a_i <= 1e-9 * max(float(np.max(a_i)), 1e-300))
    if dead.size:
        name = base.network.inverter_names[int(dead[0])]
        raise ConfigError(
            "model.fidelity",
            f"dynamic_network_epll: inverter {name!r} carries no current at the equilibrium, "
            "so its current E-PLL cannot lock (give it a nonzero dispatch or use "
            "'dynamic_network')",
        )
    return xv, xi


def _scaled_rows(rows: np.ndarray, c: complex) -> np.ndarray:
    """(Re, Im) rows (n, 2, m) of c·X from those of X."""
    out = np.empty_like(rows)
    out[:, 0] = c.real * rows[:, 0] - c.imag * rows[:, 1]
    out[:, 1] = c.imag * rows[:, 0] + c.real * rows[:, 1]
    return out


def _epll_network_parts(
    base: DynamicModel,
    qd: RippleQuadrature,
    xe0: np.ndarray,
    loop: EpllLoopGains,
    m: int,
    c: complex = 1.0 + 0.0j,
) -> tuple[np.ndarray, np.ndarray]:
    """(a0, w) of A: the base level's, and the E-PLL rows as the Fourier coefficients of the
    instantaneous Jacobian (block q of the columns is the E-PLL states' component q, which
    enters the samples through basis[q])."""
    n, m0, lin = base.system.n, base.x0.size, base.linear
    # the inputs (Re, Im) of X_v = v_meas/√3 and X_i = i_inv/√3 as rows over the state
    h_real = realify(lin.h) @ state_to_z(n, m0)  # (2n, m0): currents out of the inverters
    m_real = realify(lin.m) @ state_to_z(n, m0)  # (2n, m0): voltages at the measurement points
    rows_v = _scaled_rows((m_real / SQRT3).reshape(n, 2, m0), c)
    rows_i = _scaled_rows((h_real / SQRT3).reshape(n, 2, m0), c)
    a0, w_part = np.zeros((m, m)), np.zeros((m, m))
    b0, bw, _, _ = (np.asarray(x) for x in base.parts)
    a0[:m0, :m0] = b0
    w_part[:m0, :m0] = bw
    ne, k = 6 * n, qd.n_components
    for t, th in enumerate(qd.theta):
        jac = _epll_jacobian_rows(float(th), rows_v, rows_i, xe0, loop, m0 + ne, m0)
        for p in range(k):
            rows = slice(m0 + p * ne, m0 + (p + 1) * ne)
            a0[rows, :m0] += qd.weight[p, t] * jac[:, :m0]
            for q in range(k):
                cols = slice(m0 + q * ne, m0 + (q + 1) * ne)
                a0[rows, cols] += qd.weight[p, t] * qd.basis[q, t] * jac[:, m0:]
    a0[m0:, m0:] += np.kron(qd.shift, np.eye(ne))
    return a0, w_part


def _measured_power_parts(
    base: DynamicModel, xe0: np.ndarray, m: int, scale: float = 3.0
) -> tuple[np.ndarray, np.ndarray]:
    """(p, v) of A: the droop law sees the mean ⟨P_m + jQ_m⟩_0, so its rows are
    ∂/∂[Â_v, ψ̂_v, Â_i, ψ̂_i] of 3·Â_v·Â_i·e^{jΔψ̂}."""
    n, m0 = base.system.n, base.x0.size
    a_v, a_i = xe0[:, 0], xe0[:, 3]
    s_m = scale * a_v * a_i * np.exp(1j * (xe0[:, 2] - xe0[:, 5]))
    ds = np.zeros((n, m), complex)
    for i in range(n):
        off = m0 + 6 * i
        ds[i, off], ds[i, off + 2] = s_m[i] / a_v[i], 1j * s_m[i]
        ds[i, off + 3], ds[i, off + 5] = s_m[i] / a_i[i], -1j * s_m[i]
    e = base.op.e
    _, _, p_part, v_part = droop_linear_parts(e.real, e.imag, ds.real, ds.imag)
    pad = ((0, m - 3 * n), (0, 0))
    return np.pad(p_part, pad), np.pad(v_part, pad)


def _epll_state_names(base: DynamicModel, h_max: int) -> list[str]:
    """The base level's state names, then the E-PLL means, then their ripple components in
    the order of `RippleQuadrature`: cos h = 1..H, then sin h = 1..H."""
    names = list(base.state_names)
    epll_names = [
        f"{MEASUREMENT_PREFIX}{inv}.{s}" for inv in base.network.inverter_names for s in EPLL_STATES
    ]
    names += epll_names
    for kind in ("cos", "sin"):
        for h in range(1, h_max + 1):
            names += [f"{s}@{kind}{2 * h}" for s in epll_names]
    return names


def build_epll_model(
    config: Config,
    system: DroopSystem,
    node_capacitance_f: float | None = None,
    epll: EpllSpec | None = None,
    harmonics: int | None = None,
    epsilon: float = 1.0,
    current_peak_a: np.ndarray | None = None,
    voltage_peak_v: np.ndarray | None = None,
) -> EpllModel:
    """The ``dynamic_network_epll`` model of `config` at its equilibrium.

    Parameters
    ----------
    config : Config
    system : DroopSystem
    node_capacitance_f : float, optional
        Shunt capacitance (F) at every bus without an inverter (as ``dynamic_network``); None
        (default): the buses without a source and without capacitance are eliminated.
    epll : EpllSpec, optional
        The E-PLL (default `epll_spec(config)`).
    harmonics : int, optional
        Ripple harmonics H of 2ω* per E-PLL state, 0 … `MAX_EPLL_HARMONICS` (default
        ``[model] epll_harmonics``); 0 is the first-order average. Always 0 for the
        ``three_phase`` chain, whose E-PLLs have no ripple.
    epsilon : float
        Scale of the network's L·di/dt and C·dv/dt terms (as ``dynamic_network``).
    current_peak_a : ndarray, shape (n,), optional
        Phase-current peaks (A) that normalize the current E-PLLs' k2, k3 (default: this
        equilibrium's). A simulation keeps the normalization of its initial equilibrium after
        an event, so the A that judges it (at the post-event equilibrium) must be built with
        the initial peaks.
    voltage_peak_v : ndarray, shape (n,), optional
        Phase-voltage peaks (V) that normalize the voltage E-PLLs with ``normalization =
        "operating_point"`` (default: this equilibrium's; kept through events likewise).

    Raises
    ------
    ConfigError
        For a network the dynamic level cannot model, or an inverter that carries no current
        at the equilibrium (its current E-PLL has no phase to lock onto).
    """
    spec = epll_spec(config) if epll is None else epll
    h_max = config.model.epll_harmonics if harmonics is None else int(harmonics)
    if not 0 <= h_max <= MAX_EPLL_HARMONICS:
        raise ValueError(f"harmonics must be in 0..{MAX_EPLL_HARMONICS}, got {h_max}")
    if spec.filter != names.LOWPASS:
        raise ConfigError(
            "epll.filter",
            "'epll' (the E-PLL is the filter) has its own model "
            "(droopdesign.model.epll_filter.build_epll_level)",
        )
    if spec.chain == names.EPLL_THREE_PHASE:
        h_max = 0  # the three-phase E-PLL has no ripple: its first-order average is exact
    base = build_dynamic_model(config, system, node_capacitance_f, epsilon)
    n, m0 = base.system.n, base.x0.size
    op = base.op
    qd = RippleQuadrature.at(h_max, op.omega_rad_s)
    m = m0 + 6 * n * qd.n_components
    xa_v, xa_i = _epll_inputs(base)  # phase a
    c = input_gain(spec)
    xv, xi = c * xa_v, c * xa_i  # what the E-PLLs read
    a_v, a_i = np.abs(xv), np.abs(xi)
    loop = EpllLoopGains.at(
        spec,
        SQRT2 * np.abs(xa_i) if current_peak_a is None else current_peak_a,
        SQRT2 * np.abs(xa_v) if voltage_peak_v is None else voltage_peak_v,
    ).averaged(spec)  # the chain's first-order average (× 3 for a summing three-phase chain)
    xe0 = np.stack([a_v, 0 * a_v, np.angle(xv), a_i, 0 * a_i, np.angle(xi)], axis=1)
    x0 = np.zeros(m)
    x0[:m0] = np.asarray(base.x0)
    x0[m0 : m0 + 6 * n] = xe0.reshape(-1)
    a0, w_part = _epll_network_parts(base, qd, xe0, loop, m, c)
    p_part, v_part = _measured_power_parts(base, xe0, m, power_scale(spec))
    state_names = _epll_state_names(base, h_max)
    return EpllModel(
        base=base,
        spec=spec,
        loop=loop,
        quadrature=qd,
        system=base.system,
        op=op,
        x0=frozen(x0),
        parts=tuple(frozen(x) for x in (a0, w_part, p_part, v_part)),
        state_names=tuple(state_names),
    )
