"""The real inverter behind the droop law, written once: the cascaded voltage and current PI
loops, the LC filter and the virtual impedance of Pogaku, Prodanović & Green (IEEE Trans. Power
Electron. 22(2), 2007, eqs. 8–13; the averaged converter: v_i = v_i*).

In the frame rotating at ω* (the level's common frame), with e the droop law's voltage (the
reference of the voltage loop, V LL rms as the network), i_o the output current into the
coupling inductor, φ and γ the voltage- and current-loop integrators (kept in the controller's
own frame, which turns at Δω = ω − ω* against the common one), i_l the filter-inductor current
and v_o the filter-capacitor voltage, all complex (d + j·q):

    v*   = e − (Rv + j·ωn·Lv)·i_o                                    (virtual impedance)
    dφ/dt = v* − v_o + j·Δω·φ
    i_l* = F·i_o + j·ωn·Cf·v_o + Kpv·(v* − v_o) + Kiv·φ               (voltage loop)
    dγ/dt = i_l* − i_l + j·Δω·γ
    v_i  = j·ωn·Lf·i_l + Kpc·(i_l* − i_l) + Kic·γ                     (current loop)
    Lf·di_l/dt = v_i − v_o − (rLf + j·ω*·Lf)·i_l
    Cf·dv_o/dt = i_l − i_o − j·ω*·Cf·v_o

ωn is the controller's nominal frequency (its decoupling terms), ω* the physical frequency of
the frame. Voltages and currents may share any common scale (the tool's LL-rms phasors with
S = v·conj(i)): the gains are ratios of a current to a voltage and are unchanged by it.

The functions use real arithmetic on the d and q parts only, so the arguments may be numpy
arrays of any common shape (a batch of columns included) or casadi SX.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.config import Config

#: The per-inverter states of the inner loops and of the filter, in this order
#: (each a d, q pair).
INNER_STATES = ("phi_d", "phi_q", "gamma_d", "gamma_q")
FILTER_STATES = ("il_d", "il_q", "vo_d", "vo_q")
#: Prefixes of the state names the mode labels group as ``inner_loop`` and ``filter`` modes.
INNER_PREFIX = "inner:"
FILTER_PREFIX = "filter:"
#: The number of states per inverter with inner loops.
N_INNER = len(INNER_STATES) + len(FILTER_STATES)


@dataclass(frozen=True)
class InnerLoops:
    """The inner loops and filters of the inverters that have them (arrays of shape (r,)).

    Attributes
    ----------
    index : ndarray of int
        Which inverters (positions in the config) they are.
    lf, rlf, cf : filter inductance (H), its resistance (ohm), capacitance (F)
    kpv, kiv, kpc, kic, ff : the PI gains (A/V, A/(V·s), V/A, V/(A·s)) and the feed-forward F
    rv, xv : virtual resistance (ohm) and reactance ωn·Lv (ohm)
    omega_n : the controller's nominal angular frequency ωn (rad/s)
    """

    index: np.ndarray
    lf: np.ndarray
    rlf: np.ndarray
    cf: np.ndarray
    kpv: np.ndarray
    kiv: np.ndarray
    kpc: np.ndarray
    kic: np.ndarray
    ff: np.ndarray
    rv: np.ndarray
    xv: np.ndarray
    omega_n: float

    @property
    def size(self) -> int:
        """The number of inverters with inner loops."""
        return int(self.index.size)

    def scaled(self, epsilon: float) -> InnerLoops:
        """The loops made 1/ε times faster: Lf, Cf, rLf × ε, Kiv, Kic ÷ ε (the loops' poles
        scale by 1/ε; ε → 0 is the ideal source, the singular-perturbation limit)."""
        e = float(epsilon)
        return replace(
            self,
            lf=frozen(self.lf * e),
            cf=frozen(self.cf * e),
            rlf=frozen(self.rlf * e),
            kiv=frozen(self.kiv / e),
            kic=frozen(self.kic / e),
        )

    def reference(self, ed: Any, eq: Any, iod: Any, ioq: Any) -> tuple[Any, Any]:
        """v* = e − (Rv + j·Xv)·i_o (V): the voltage loop's reference."""
        return ed - self.rv * iod + self.xv * ioq, eq - self.rv * ioq - self.xv * iod

    def control(
        self, vref: tuple[Any, Any], io: tuple[Any, Any], s: tuple
    ) -> tuple[Any, Any, Any, Any, Any, Any]:
        """The controller in its own frame: (dφ_d, dφ_q, dγ_d, dγ_q, v_id, v_iq) without the
        frame's rotation, from the reference, the output current and the eight states `s`
        (`rates`); v_i (V) is the averaged converter's output voltage."""
        phd, phq, gmd, gmq, ild, ilq, vod, voq = s
        wn = self.omega_n
        evd, evq = vref[0] - vod, vref[1] - voq
        ird = self.ff * io[0] - wn * self.cf * voq + self.kpv * evd + self.kiv * phd
        irq = self.ff * io[1] + wn * self.cf * vod + self.kpv * evq + self.kiv * phq
        ecd, ecq = ird - ild, irq - ilq
        vid = -wn * self.lf * ilq + self.kpc * ecd + self.kic * gmd
        viq = wn * self.lf * ild + self.kpc * ecq + self.kic * gmq
        return evd, evq, ecd, ecq, vid, viq

    def rates(
        self, dw: Any, omega: Any, vref: tuple[Any, Any], io: tuple[Any, Any], s: tuple
    ) -> tuple[Any, ...]:
        """The eight rates (d/dt of `INNER_STATES` + `FILTER_STATES`, in that order).

        Parameters
        ----------
        dw : the controller frame's speed against the common frame Δω (rad/s)
        omega : the common frame's angular frequency ω* (rad/s)
        vref : (v*_d, v*_q) (V), from `reference`
        io : (i_od, i_oq), the output current (A)
        s : the eight states (φ_d, φ_q, γ_d, γ_q, i_ld, i_lq, v_od, v_oq)
        """
        *loop, vid, viq = self.controller_rates(dw, vref, io, s)
        return (*loop, *self.filter_rates(omega, (vid, viq), io, s[4:6], s[6:8]))

    def controller_rates(
        self, dw: Any, vref: tuple[Any, Any], io: tuple[Any, Any], s: tuple
    ) -> tuple[Any, ...]:
        """(dφ_d, dφ_q, dγ_d, dγ_q, v_id, v_iq): the integrators' rates with the rotation of the
        controller's frame at Δω = `dw` (rad/s) against the common one, and the converter's
        output voltage v_i (V); arguments as `rates`."""
        phd, phq, gmd, gmq = s[:4]
        dpd, dpq, dgd, dgq, vid, viq = self.control(vref, io, s)
        return dpd - dw * phq, dpq + dw * phd, dgd - dw * gmq, dgq + dw * gmd, vid, viq

    def filter_rates(
        self, omega: Any, vi: tuple[Any, Any], io: tuple[Any, Any], il: tuple, vo: tuple
    ) -> tuple[Any, Any, Any, Any]:
        """(di_ld, di_lq, dv_od, dv_oq)/dt of the LC filter in the frame at `omega` (rad/s), driven
        by the converter's v_i (V), loaded by the output current i_o (A)."""
        (ild, ilq), (vod, voq) = il, vo
        return (
            (vi[0] - vod - self.rlf * ild) / self.lf + omega * ilq,
            (vi[1] - voq - self.rlf * ilq) / self.lf - omega * ild,
            (ild - io[0]) / self.cf + omega * voq,
            (ilq - io[1]) / self.cf - omega * vod,
        )

    def equilibrium(self, vo: np.ndarray, io: np.ndarray, omega: float) -> np.ndarray:
        """The eight states (r, 8) at which the loops hold v_o with output current i_o (both
        complex, (r,)) in a frame at `omega` (rad/s): every rate is zero with Δω = 0."""
        il = io + 1j * omega * self.cf * vo
        phi = (il - self.ff * io - 1j * self.omega_n * self.cf * vo) / self.kiv
        vi = vo + (self.rlf + 1j * omega * self.lf) * il
        gam = (vi - 1j * self.omega_n * self.lf * il) / self.kic
        out = np.stack([phi, gam, il, vo], axis=1)
        return np.stack([out.real, out.imag], axis=2).reshape(-1, N_INNER)


def inner_loops(config: Config) -> InnerLoops:
    """The `InnerLoops` of `config`'s inverters that give ``[inverters.filter]`` and
    ``[inverters.control]`` (none: an empty set)."""
    invs = [(k, i) for k, i in enumerate(config.inverters) if i.has_inner_loops]
    wn = config.system.omega_rad_s

    def arr(get: Any) -> np.ndarray:
        return frozen(np.array([float(get(i)) for _, i in invs]))

    return InnerLoops(
        index=frozen(np.array([k for k, _ in invs], dtype=int)),
        lf=arr(lambda i: i.filter.lf_h),
        rlf=arr(lambda i: i.filter.rlf_ohm),
        cf=arr(lambda i: i.filter.cf_f),
        kpv=arr(lambda i: i.control.kpv),
        kiv=arr(lambda i: i.control.kiv),
        kpc=arr(lambda i: i.control.kpc),
        kic=arr(lambda i: i.control.kic),
        ff=arr(lambda i: i.control.feedforward),
        rv=arr(lambda i: i.control.rv_ohm),
        xv=arr(lambda i: wn * i.control.lv_h),
        omega_n=wn,
    )


def inner_state_names(inverter_names: tuple[str, ...], loops: InnerLoops) -> tuple[str, ...]:
    """The names of the inner states, prefixed for the mode labels."""
    out = []
    for k in loops.index:
        inv = inverter_names[int(k)]
        out += [f"{INNER_PREFIX}{inv}.{s}" for s in INNER_STATES]
        out += [f"{FILTER_PREFIX}{inv}.{s}" for s in FILTER_STATES]
    return tuple(out)
