"""The quasi-static level's phasor model (the paper's): the nonlinear droop model whose
linearization is A, for `droopdesign.simulate.phasor.PhasorSimulator`.

States per inverter [Δω = ω − ω* (rad/s), e_d (V), e_q (V)] in the frame rotating at the
initial equilibrium frequency ω*; the network is algebraic (quasi-static), re-reduced whenever
an event changes it (`Segment.network`). The run starts at t = 0 from the computed equilibrium.
The droop law is `droopdesign.model.components.droop.DroopLaw`'s, ω = ω0 − kp·(P_m − P0) with
P_m the low-pass of P (``[droop] setpoint = "step"``: a set-point step moves Δω and |E| at
once, `segment_entries`; ``"filtered"``: the set-points enter ahead of the low-pass).
Two independent right-hand sides: a casadi SX expression (``cvodes``) with only the network
built in (the set-points, gains and operating point are its parameters, so one integrator
serves every run on the same network and grid), and `droopdesign.model.phasor_rhs` in numpy
(``scipy``).
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import partial

import casadi as ca
import numpy as np

from droopdesign import names
from droopdesign.config import Config, SimulationSpec
from droopdesign.model import DroopSystem, OperatingPoint, equilibrium_state, injections, phasor_rhs
from droopdesign.model.components.droop import DroopLaw, droop_law
from droopdesign.network import Network
from droopdesign.simulate.integrate import (
    MX_MIN_INVERTERS,
    CasadiRhs,
    Problem,
    SegmentModel,
    Trajectory,
    content_digest,
)
from droopdesign.simulate.schedule import Segment, segment_entries, segments


def quasi_static_problem(
    config: Config,
    system: DroopSystem,
    op: OperatingPoint,
    scenario: SimulationSpec,
    initial_state: np.ndarray | None = None,
) -> Problem:
    """The quasi-static run of `scenario` from `op` (or `initial_state`, shape (3n,))."""
    segs = segments(config, system, op, scenario)
    digests: dict[int, bytes] = {}  # this run's networks by id (segments share them)
    models = []
    law = droop_law(system, op, config.setpoint)
    entries = segment_entries(law, segs, [None] * len(segs))
    for seg, enter in zip(segs, entries, strict=True):
        if id(seg.network) not in digests:
            digests[id(seg.network)] = content_digest(names.QUASI_STATIC, system.n, seg.network)
        models.append(
            SegmentModel(
                key=digests[id(seg.network)],
                casadi=partial(_casadi_rhs, system.n, seg.network),
                numpy=partial(
                    _numpy_rhs,
                    replace(system, network=seg.network),
                    replace(op, p0_w=seg.p0_w, q0_var=seg.q0_var),
                ),
                params=_rhs_params(system, op, seg),
                enter=enter,
            )
        )
    x0 = equilibrium_state(op) if initial_state is None else np.asarray(initial_state, float)
    return Problem(
        name=names.PHASOR,
        segments=segs,
        models=models,
        x0=x0,
        n=system.n,
        polar=False,
        v_nom_v=system.network.voltage_v,
        omega_nom=config.system.omega_rad_s,
        outputs=partial(_trajectory_outputs, config, system, segs, op.omega_rad_s),
        # one CVODES call per segment (a restart per check piece costs this level ~2x its time
        # and accuracy); the outputs are still checked for divergence
        cvodes_piece_s=math.inf,
    )


def _numpy_rhs(system: DroopSystem, op: OperatingPoint, _t: float, x: np.ndarray) -> np.ndarray:
    return phasor_rhs(x, system, op)


def _trajectory_outputs(
    config: Config, system: DroopSystem, segs: list[Segment], omega_frame: float, run: Trajectory
) -> dict[str, np.ndarray]:
    rows = np.bincount(run.segment, minlength=len(segs))
    return _outputs(config, system, segs, rows, run.states, omega_frame)


def _casadi_rhs(n: int, net: Network) -> CasadiRhs:
    """The phasor right-hand side as casadi SX (MX from `MX_MIN_INVERTERS` inverters on):
    states x (3n), parameters p (7n), dx/dt.

    Only the network (`Network.y_reduced`, `Network.measure`) is built into the expression; the
    set-points, the gains and the operating point enter through p (see `_rhs_params`), so one
    integrator serves every run on the same network.
    """
    y, measure = net.y_reduced, net.measure
    sym = ca.MX if n >= MX_MIN_INVERTERS else ca.SX
    x = sym.sym("x", 3 * n)
    par = sym.sym("p", 7 * n)
    w, ed, eq = x[0::3], x[1::3], x[2::3]
    gm, bm = ca.DM(y.real), ca.DM(y.imag)
    i_d = ca.mtimes(gm, ed) - ca.mtimes(bm, eq)
    i_q = ca.mtimes(bm, ed) + ca.mtimes(gm, eq)
    vd, vq = ed, eq  # measured at the sources, or at the PCCs v = M·e (`Network.measure`)
    if measure is not None:
        mr, mi = ca.DM(measure.real), ca.DM(measure.imag)
        vd = ca.mtimes(mr, ed) - ca.mtimes(mi, eq)
        vq = ca.mtimes(mi, ed) + ca.mtimes(mr, eq)
    p = vd * i_d + vq * i_q
    q = vq * i_d - vd * i_q
    wf, kp, kv, w_shift, e0 = (par[k * n : (k + 1) * n] for k in range(2, 7))
    law = DroopLaw(kp, kv, wf, w_shift, par[:n], par[n : 2 * n], e0)
    dw, ded, deq = law.cartesian_rates(w, ed, eq, p, q)
    rhs = ca.reshape(ca.horzcat(dw, ded, deq).T, 3 * n, 1)
    return CasadiRhs(x, par, rhs)


def _rhs_params(system: DroopSystem, op: OperatingPoint, seg: Segment) -> np.ndarray:
    """The parameter vector p of `_casadi_rhs` for segment `seg`, shape (7n,).

    p = [P0 (W), Q0 (var), wf (rad/s), kp (rad/s per W), kv / basis_scale (V LL rms per var),
    ω − ω0 (rad/s, the frame's offset from each inverter's nominal frequency), E0 (V LL rms)].
    """
    n, g = system.n, system.gains
    parts = (
        seg.p0_w,
        seg.q0_var,
        g.wf,
        g.kp,
        g.kv / system.basis_scale,
        op.omega_rad_s - op.omega0,
        op.e0_ll_v,
    )
    return np.concatenate([np.broadcast_to(np.asarray(v, float), (n,)) for v in parts])


def _outputs(
    config: Config,
    system: DroopSystem,
    segs: list[Segment],
    seg_rows: np.ndarray,
    states: np.ndarray,
    omega_frame: float,
) -> dict[str, np.ndarray]:
    """The named output signals of `states` (see `SimulationResult`).

    `seg_rows` (one per segment of `segs`) counts the consecutive rows of `states` that belong to
    each segment; `omega_frame` (rad/s) is the frame's frequency.
    """
    e = states[:, 1::3] + 1j * states[:, 2::3]
    s = np.empty_like(e)
    s_load = np.empty((e.shape[0], len(system.network.bus_names)), complex)
    start = 0
    for seg, count in zip(segs, seg_rows, strict=True):
        rows, start = slice(start, start + count), start + count
        if count == 0:
            continue
        er = e[rows]
        s[rows] = injections(er, seg.network.y_reduced, seg.network.measure)
        vb = np.zeros((count, s_load.shape[1]), complex)
        vb[:, seg.network.inverter_bus] = er
        vb[:, seg.network.other_bus] = er @ seg.network.recover.T
        s_load[rows] = (vb.real**2 + vb.imag**2) * np.conj(seg.network.load_admittance)
    out: dict[str, np.ndarray] = {}
    f_hz = (states[:, 0::3] + omega_frame) / (2 * np.pi)
    v_ll = np.abs(e)
    for i, name in enumerate(system.network.inverter_names):
        out[f"{name}.f_hz"] = f_hz[:, i]
        out[f"{name}.v_ll_v"] = v_ll[:, i]
        out[f"{name}.p_w"] = s[:, i].real
        out[f"{name}.q_var"] = s[:, i].imag
    for k, bus in enumerate(config.buses):
        if bus.load is not None:
            out[f"load@{bus.name}.p_w"] = s_load[:, k].real
            out[f"load@{bus.name}.q_var"] = s_load[:, k].imag
    return out
