"""The droop controller with its measurement low-pass, written once.

With P_m, Q_m the measured powers through the first-order low-pass of corner wf (rad/s), the
paper's laws ω = ω0 − kp·(P_m − P0), |E| = E0 − kv·(Q_m − Q0) become, in the states
Δω = ω − ω* (ω* the frame's frequency) and |E| (V, LL rms):

    dΔω/dt = −wf·(Δω + ω* − ω0) − kp·wf·(P − P0)                       (rad/s²)
    d|E|/dt = −wf·(|E| − E0) − kv'·wf·(Q − Q0)                          (V/s)

(kv' = kv / basis scale, in V LL rms per var). In Cartesian voltage states e = e_d + j·e_q of
the rotating frame, de/dt = (e/|e|)·d|E|/dt + j·Δω·e.

Where the set-points enter (``[droop] setpoint``, `droopdesign.names.SETPOINT_FORMS`): between
set-point changes both forms are the ODE above (so they share every A); they differ at a change
of P0, Q0 (`DroopLaw.setpoint_jump`):

- ``step`` (the paper's law, the default): P0, Q0 are added *after* the low-pass, so P_m, Q_m are
  continuous and a step ΔP0, ΔQ0 moves Δω by kp·ΔP0 and |E| by kv'·ΔQ0 at once, whatever wf
  (a controller that filters the measured P, Q and adds the dispatch to the filtered value);
- ``filtered``: P0, Q0 are added *before* it (the low-pass filters P − P0 and Q − Q0: Δω and |E|
  are continuous and the step reaches them with the measurement's lag; a controller that
  filters the power error).

The functions use arithmetic only, so their arguments may all be numpy arrays (float) or all
casadi SX; the signs and units are those of `droopdesign.model.state_matrix`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from droopdesign import names
from droopdesign.model.operating_point import OperatingPoint
from droopdesign.model.system import DroopSystem


@dataclass(frozen=True)
class DroopLaw:
    """The droop law's parameters, per inverter (numpy arrays or casadi SX/DM of shape (n,)).

    Attributes
    ----------
    kp : frequency droop (rad/s per W)
    kv_ll : voltage droop against the LL rms magnitude (V per var), kv / basis scale
    wf : measurement corner (rad/s)
    omega_offset : ω* − ω0 (rad/s), the frame's offset from each inverter's nominal frequency
    p0, q0 : set-points (W, var)
    e0 : no-load voltage E0 (V, LL rms)
    setpoint : where P0, Q0 enter (module docstring; `droopdesign.names.SETPOINT_FORMS`)
    """

    kp: Any
    kv_ll: Any
    wf: Any
    omega_offset: Any
    p0: Any
    q0: Any
    e0: Any
    setpoint: str = names.SETPOINT_STEP

    def frequency_rate(self, dw: Any, p: Any) -> Any:
        """dΔω/dt (rad/s²) at frequency deviation `dw` (rad/s) and power `p` (W)."""
        return -self.wf * (dw + self.omega_offset) - self.kp * self.wf * (p - self.p0)

    def magnitude_rate(self, mag: Any, q: Any) -> Any:
        """d|E|/dt (V/s) at magnitude `mag` (V, LL rms) and reactive power `q` (var)."""
        return -self.wf * (mag - self.e0) - self.kv_ll * self.wf * (q - self.q0)

    def setpoint_jump(self, p0: Any, q0: Any) -> tuple[Any, Any]:
        """(jump of Δω (rad/s), jump of |E| (V, LL rms)) when the set-points switch from
        (``self.p0``, ``self.q0``) to (`p0`, `q0`) (W, var): kp·ΔP0 and kv'·ΔQ0 under ``step``,
        none under ``filtered`` (module docstring)."""
        if not names.SETPOINT_AFTER_FILTER[self.setpoint]:
            return 0.0 * (p0 - self.p0), 0.0 * (q0 - self.q0)
        return self.kp * (p0 - self.p0), self.kv_ll * (q0 - self.q0)

    def enter_setpoints(self, x: np.ndarray, p0: Any, q0: Any, polar: bool = False) -> np.ndarray:
        """The state `x` just after the set-points switch to (`p0`, `q0`) (`setpoint_jump`).

        Parameters
        ----------
        x : ndarray, shape (m,)
            Its first 3n entries are the droop states per inverter: [Δω (rad/s), e_d, e_q (V)]
            in the rotating frame (e scaled along itself to the jumped |E|), or with `polar`
            [Δω, |E| (V), δ (rad)]; the other entries are continuous.
        p0, q0 : ndarray, shape (n,)
            The new set-points (W, var).
        """
        dw, dmag = (np.broadcast_to(np.asarray(v, float), np.shape(self.kp)) for v in
                    self.setpoint_jump(np.asarray(p0, float), np.asarray(q0, float)))  # fmt: skip
        out = np.array(x, float)
        n = dw.size
        out[0 : 3 * n : 3] += dw
        if polar:
            out[1 : 3 * n : 3] += dmag
            return out
        mag = np.hypot(out[1 : 3 * n : 3], out[2 : 3 * n : 3])
        scale = (mag + dmag) / mag
        out[1 : 3 * n : 3] *= scale
        out[2 : 3 * n : 3] *= scale
        return out

    def cartesian_rates(self, dw: Any, ed: Any, eq: Any, p: Any, q: Any) -> tuple[Any, Any, Any]:
        """(dΔω/dt, de_d/dt, de_q/dt) in the rotating frame's Cartesian voltage states."""
        mag = (ed * ed + eq * eq) ** 0.5
        dmag = self.magnitude_rate(mag, q)
        return self.frequency_rate(dw, p), ed / mag * dmag - eq * dw, eq / mag * dmag + ed * dw


def droop_law(
    system: DroopSystem, op: OperatingPoint, setpoint: str = names.SETPOINT_STEP
) -> DroopLaw:
    """The numpy `DroopLaw` of `system`'s gains with `op`'s set-points and frame frequency, its
    set-points entering as `setpoint` says (``[droop] setpoint``)."""
    g = system.gains
    return DroopLaw(
        kp=g.kp,
        kv_ll=g.kv / system.basis_scale,
        wf=g.wf,
        omega_offset=op.omega_rad_s - op.omega0,
        p0=op.p0_w,
        q0=op.q0_var,
        e0=op.e0_ll_v,
        setpoint=setpoint,
    )


def power_linearization(
    vd: Any, vq: Any, cd: Any, cq: Any, dcd: Any, dcq: Any, dvd: Any, dvq: Any
) -> tuple[Any, Any]:
    """(∂P/∂x, ∂Q/∂x) of the power an inverter measures, S = v·conj(c): P = v_d·c_d + v_q·c_q,
    Q = v_q·c_d − v_d·c_q (W, var), linearized at its voltage (vd, vq; V) and current (cd, cq;
    A), from the rows of the current (dcd, dcq; A per state unit) and voltage (dvd, dvq; V per
    state unit) in the states. Any operands with ``*`` and ``+`` (arrays broadcasting per
    inverter, sparse row scalings)."""
    dp = vd * dcd + vq * dcq + cd * dvd + cq * dvq
    dq = vq * dcd - vd * dcq + cd * dvq - cq * dvd
    return dp, dq


def droop_linear_parts(
    ed: np.ndarray, eq: np.ndarray, jp: np.ndarray, jq: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The linearization of `DroopLaw.cartesian_rates`: the inverters' rows of A's gain parts.

    With the inverter states first ([Δω, e_d, e_q] of inverter i at columns 3i, 3i+1, 3i+2)
    and the measured powers' rows ∂P/∂x, ∂Q/∂x over the level's m states, the droop rows of A
    at an equilibrium are a0 + rows(wf)·w + rows(kp·wf)·p + rows(kv'·wf)·v, rows(g) scaling
    inverter i's three rows by g_i:

        a0: ∂(j·Δω·e)/∂Δω = (−e_q, e_d)              w: −1 on Δω; −u·uᵀ on e (u = e/|e|)
        p:  −∂P/∂x on the Δω row                      v: −u·∂Q/∂x on the e rows

    Parameters
    ----------
    ed, eq : ndarray, shape (..., n)
        The equilibrium voltages (V, LL rms). Real arithmetic and sqrt only (complex-step safe).
    jp, jq : ndarray, shape (..., n, m)
        ∂P_i/∂x and ∂Q_i/∂x (W and var per state unit) of the power each droop law sees.

    Returns
    -------
    a0, w, p, v : ndarray, shape (..., 3n, m)
    """
    n, m = jp.shape[-2], jp.shape[-1]
    lead = jp.shape[:-2]
    dtype = np.result_type(ed, eq, jp, jq, float)
    mag = np.sqrt(ed * ed + eq * eq)
    cs, sn = ed / mag, eq / mag
    a0, w, p, v = (np.zeros(lead + (n, 3, m), dtype) for _ in range(4))
    k = np.arange(n)
    om, d, q = 3 * k, 3 * k + 1, 3 * k + 2
    a0[..., k, 1, om] = -eq
    a0[..., k, 2, om] = ed
    w[..., k, 0, om] = -1.0
    w[..., k, 1, d] = -cs * cs
    w[..., k, 1, q] = -cs * sn
    w[..., k, 2, d] = -sn * cs
    w[..., k, 2, q] = -sn * sn
    p[..., 0, :] = -jp
    v[..., 1, :] = -cs[..., :, None] * jq
    v[..., 2, :] = -sn[..., :, None] * jq
    return tuple(x.reshape(lead + (3 * n, m)) for x in (a0, w, p, v))  # type: ignore[return-value]
