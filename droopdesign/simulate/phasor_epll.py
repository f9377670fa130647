"""The ``phasor`` backend at the ``dynamic_network_epll`` fidelity: the nonlinear
(generalized-averaged) model of the E-PLL level's A (`droopdesign.model.dynamic_epll`).

The state is the ``dynamic_network`` state followed by the E-PLL states (means and ripple
coefficients, `EpllModel.state_names`); the run starts at the level's equilibrium
(`EpllModel.x0`: the network's equilibrium with the E-PLLs locked), in the frame rotating at
its ω*, with the carrier angle ω*·t of the E-PLL equations starting at 0 at t = 0 (as the
EMT backend's phase-a voltage cos(ω*·t + δ)). The E-PLLs are those of the scenario
(``scenario.epll``, as the EMT backend's ``measurement = "epll"``; the current E-PLLs
normalized by the initial equilibrium's current peak for the whole run, also as EMT), with
``[model] epll_harmonics`` ripple harmonics (none for the ``three_phase`` chain, whose
three-phase E-PLLs the level's first-order average models exactly).

Events as at ``dynamic_network`` (`droopdesign.simulate.schedule`: set-point steps, with the
droop law's jump of Δω and |E| under ``[droop] setpoint = "step"``, load steps and line trips
with the EMT backend's treatment of the state at the switching); the E-PLL states are
continuous through every event (the current E-PLL sees the jump of its input). With
``epll.filter = "epll"`` (`filter_problem`) the droop law is algebraic in the E-PLLs' P, Q
(ω = ω0 − kp·(P_E-PLL − P0)): a set-point step moves ω and |E| at once by construction, the
paper's law; ``setpoint = "filtered"`` has no meaning there and is refused. Two independent right-hand sides: ``cvodes`` integrates the casadi SX expression of
`casadi_epll_rhs`, ``scipy`` the numpy `EpllModel.rhs`.

Outputs: those of the ``dynamic_network`` level (`dynamic_outputs`: the inverters' actual P
and Q, not the measured ones, as the EMT backend outputs its instantaneous p and q) and, with
the EMT backend's names, ``<inverter>.epll_f_hz`` (the voltage E-PLL's frequency estimate,
Hz) and ``<inverter>.epll_v_amp_v`` (its amplitude estimate √2·Â_v, phase peak, V), each
the truncated Fourier series y_0 + Σ_h (y_ch·cos 2hω*t + y_sh·sin 2hω*t) of its state, i.e.
with the double-frequency ripple the EMT estimate carries.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import partial

import casadi as ca
import numpy as np

from droopdesign import names
from droopdesign.config import Config, SimulationSpec
from droopdesign.errors import ConfigError
from droopdesign.model import DroopSystem, OperatingPoint
from droopdesign.model.components.droop import DroopLaw
from droopdesign.model.components.epll import (
    THREE_PHASE_SHIFTS,
    EpllGains,
    algebraic_droop,
    epll_chain_rhs,
    epll_rhs,
    input_gain,
    power_scale,
)
from droopdesign.model.dynamic import realify, state_to_z
from droopdesign.model.dynamic_epll import SQRT2, SQRT3, EpllModel, build_epll_model
from droopdesign.model.epll_filter import EpllFilterModel, base_states, build_epll_level
from droopdesign.simulate.integrate import Problem, Trajectory
from droopdesign.simulate.phasor_dynamic import casadi_droop_rhs, dynamic_outputs, level_problem
from droopdesign.simulate.schedule import (
    Segment,
    SegmentNetwork,
    check_algebraic_setpoints,
    segments,
)


def casadi_epll_rhs(em: EpllModel) -> tuple[ca.SX, ca.SX, ca.SX]:
    """(x, p, dx/dt) of the E-PLL level as casadi SX, p = [P0 (n); Q0 (n)].

    The same model as `EpllModel.rhs` (its module docstring), assembled independently
    from the same component equations (`droopdesign.model.components.epll.epll_rhs`): every
    E-PLL state sampled at the quadrature angles θ_k, the instantaneous E-PLL equations at
    those samples, their Fourier projections plus the ±2hω* shifts.
    """
    n, nb, m = em.system.n, em.n_base, em.x0.size
    qd, lp = em.quadrature, em.loop
    kc, n_pts = qd.n_components, qd.theta.size
    x = ca.SX.sym("x", m)
    par = ca.SX.sym("p", 2 * n)
    kz = state_to_z(n, nb)
    xb = x[:nb]
    cur = ca.mtimes(ca.DM(realify(em.linear.h) @ kz), xb)  # interleaved (i_d, i_q)
    vm = ca.mtimes(ca.DM(realify(em.linear.m) @ kz), xb)  # the voltage E-PLLs' input (× √3)
    c_in = em.input_gain  # the E-PLLs read c × the phase-a phasor
    cr, ci = float(c_in.real), float(c_in.imag)
    i_d, i_q = cr * cur[0::2] - ci * cur[1::2], ci * cur[0::2] + cr * cur[1::2]
    v_d, v_q = cr * vm[0::2] - ci * vm[1::2], ci * vm[0::2] + cr * vm[1::2]
    # E-PLL coefficients: c[s] is (n × K), entry (i, q) = x[nb + q·6n + 6i + s]
    c = [
        ca.horzcat(*[x[nb + q * 6 * n + s : nb + (q + 1) * 6 * n : 6] for q in range(kc)])
        for s in range(6)
    ]
    basis = ca.DM(qd.basis)  # (K, N)
    av, wv, pv, ai, wi, pi_ = (ca.mtimes(cs, basis) for cs in c)  # samples, (n × N) each
    mean = ca.DM(np.full((n_pts, 1), 1.0 / n_pts))
    dpsi = pv - pi_
    scale = power_scale(em.spec)
    p_m = ca.mtimes(scale * av * ai * ca.cos(dpsi), mean)
    q_m = ca.mtimes(scale * av * ai * ca.sin(dpsi), mean)
    droop = casadi_droop_rhs(em, x, p_m, q_m, par)
    net = ca.mtimes(ca.DM(realify(em.linear.f) @ kz), xb)
    cos_t = ca.DM(np.cos(qd.theta)[None, :])
    sin_t = ca.DM(np.sin(qd.theta)[None, :])
    theta = ca.repmat(ca.DM(qd.theta[None, :]), n, 1)

    def instant(xr: ca.SX, xi: ca.SX, amp: ca.SX, dw: ca.SX, psi: ca.SX, k1, k2, k3):
        # the component's E-PLL on the samples (n × N) of the signal √2·Re(X·e^{jθ})
        sig = SQRT2 * (ca.mtimes(xr, cos_t) - ca.mtimes(xi, sin_t))
        gains = EpllGains(*(ca.repmat(ca.DM(np.asarray(k, float)), 1, n_pts) for k in (k1, k2, k3)))
        return epll_rhs(sig, amp, dw, psi, theta, gains, xp=ca)

    fv = instant(v_d / SQRT3, v_q / SQRT3, av, wv, pv, lp.k1, lp.k2_v, lp.k3_v)
    fi = instant(i_d / SQRT3, i_q / SQRT3, ai, wi, pi_, lp.k1, lp.k2_i, lp.k3_i)
    weight_t = ca.DM(qd.weight.T)  # (N, K)
    shift_t = ca.DM(qd.shift.T)  # (K, K)
    proj = [ca.mtimes(f, weight_t) + ca.mtimes(c[s], shift_t) for s, f in enumerate((*fv, *fi))]
    blocks = [ca.reshape(ca.horzcat(*[pr[:, q] for pr in proj]).T, 6 * n, 1) for q in range(kc)]
    return x, par, ca.vertcat(droop, net, *blocks)


def epll_problem(
    config: Config,
    system: DroopSystem,
    op: OperatingPoint,
    scenario: SimulationSpec,
    initial_state: np.ndarray | None = None,
) -> Problem:
    """The E-PLL level's run of `scenario` (module docstring) from the level's equilibrium
    (`op` is not used), or from `initial_state` (the model's state vector).

    Raises
    ------
    ConfigError
        For a network the level cannot model (as `build_epll_model`), or a post-event network
        the dynamic level cannot model, naming the event.
    """
    if scenario.epll.filter == names.EPLL:
        return filter_problem(config, system, scenario, initial_state)
    em = build_epll_model(
        config,
        system,
        node_capacitance_f=config.model.node_capacitance_f,
        epll=scenario.epll,
        harmonics=config.model.epll_harmonics,
    )
    return level_problem(
        config,
        system,
        em,
        em.base,
        scenario,
        initial_state,
        casadi_epll_rhs,
        _outputs,
        "phasor_epll",
    )


def casadi_filter_rhs(fm: EpllFilterModel) -> tuple[ca.SX, ca.SX, ca.SX]:
    """(x, p, dx/dt) of the E-PLL-filter model (`droopdesign.model.epll_filter`) as casadi
    SX, p = [P0 (n); Q0 (n)]: the same model as `EpllFilterModel.rhs`, its E-PLLs the
    component's three-phase E-PLL (`epll_chain_rhs`) on the balanced abc samples of the
    inputs at carrier angle 0 (where `EpllFilterModel.rhs` writes their closed-form average)."""
    n, base, m = fm.system.n, fm.base, fm.x0.size
    nn = base.x0.size - 3 * n
    x, par = ca.SX.sym("x", m), ca.SX.sym("p", 2 * n)
    g, op = fm.system.gains, fm.op
    xm = [x[n + nn + j :: 6] for j in range(6)]
    s = power_scale(fm.spec) * xm[0] * xm[3]
    law = DroopLaw(
        ca.DM(g.kp),
        ca.DM(g.kv / fm.system.basis_scale),
        ca.DM(g.wf),
        ca.DM(op.omega_rad_s - op.omega0),
        par[:n],
        par[n:],
        ca.DM(op.e0_ll_v),
    )
    dw, mag = algebraic_droop(law, s * ca.cos(xm[2] - xm[5]), s * ca.sin(xm[2] - xm[5]))
    e = ca.horzcat(mag * ca.cos(x[:n]), mag * ca.sin(x[:n]))
    zr = ca.vertcat(ca.reshape(e.T, 2 * n, 1), x[n : n + nn])
    lin = base.linear
    rates = [dw, ca.mtimes(ca.DM(realify(lin.f)), zr)]
    c = input_gain(fm.spec)
    lp = fm.loop.as_filter(np.asarray(g.wf, float), fm.spec)  # the per-update gains
    d = []
    for j, (mat, gn) in enumerate(((lin.m, lp.voltage), (lin.h, lp.current))):
        sig = ca.mtimes(ca.DM(realify(c * mat / SQRT3)), zr)  # (re, im) of X, interleaved
        xs = tuple(  # phase k: √2·Re(X·e^{−j2πk/3}) at carrier angle 0
            SQRT2 * (sig[0::2] * math.cos(sh) + sig[1::2] * math.sin(sh))
            for sh in THREE_PHASE_SHIFTS
        )
        gains = EpllGains(*(ca.DM(np.asarray(k, float)) for k in (gn.k1, gn.k2, gn.k3)))
        d.append(
            epll_chain_rhs(
                xs, xm[3 * j], xm[3 * j + 1], xm[3 * j + 2], 0.0, gains, ca, fm.spec.combine
            )
        )
    meas = ca.horzcat(*d[0], *d[1])  # (n, 6)
    return x, par, ca.vertcat(*rates, ca.reshape(meas.T, 6 * n, 1))


def filter_problem(
    config: Config,
    system: DroopSystem,
    scenario: SimulationSpec,
    initial_state: np.ndarray | None = None,
) -> Problem:
    """The run of the E-PLL-filter chain (``epll.filter = "epll"``) from its equilibrium.

    Raises
    ------
    ConfigError
        A load step or line trip (the state jump at a switching is written for the
        ``dynamic_network`` state layout only).
    """
    switching = [ev.kind for ev in scenario.events if ev.kind in ("load_scale", "trip")]
    if switching:
        raise ConfigError(
            "simulation.events",
            f"a {switching[0]!r} event is not simulated by the phasor backend with "
            "epll.filter = 'epll' (use backend = 'emt')",
        )
    check_algebraic_setpoints(config, scenario)
    fm = build_epll_level(
        config, system, node_capacitance_f=config.model.node_capacitance_f, epll=scenario.epll
    )
    segs = segments(config, system, fm.op, scenario)
    return level_problem(
        config,
        system,
        fm,
        fm.base,
        scenario,
        initial_state,
        casadi_filter_rhs,
        partial(_filter_outputs, segs),
        "phasor_epll_filter",
        droop_states=False,  # algebraic: Δω, |E| follow P0, Q0 at once (the paper's law)
    )


def _filter_outputs(
    segs: list[Segment], fm: EpllFilterModel, nets: list[SegmentNetwork], run: Trajectory
) -> dict:
    """The ``dynamic_network`` outputs of the run in that level's layout (`base_states`), and
    the voltage E-PLL's frequency and amplitude estimates."""
    seg = np.asarray(run.segment, int)
    p0 = np.stack([s.p0_w for s in segs])[seg]
    q0 = np.stack([s.q0_var for s in segs])[seg]
    out = dynamic_outputs(fm.base, base_states(fm, run.states, p0, q0), nets, run.segment)
    n, nn = fm.system.n, fm.base.x0.size - 3 * fm.system.n
    xe = np.asarray(run.states)[:, n + nn :]
    for i, name in enumerate(fm.base.network.inverter_names):
        out[f"{name}.epll_f_hz"] = (xe[:, 6 * i + 1] + fm.op.omega_rad_s) / (2 * np.pi)
        out[f"{name}.epll_v_amp_v"] = SQRT2 * xe[:, 6 * i]
    return out


def _outputs(em: EpllModel, nets: list[SegmentNetwork], run: Trajectory) -> dict:
    return epll_outputs(em, run.t_s, run.states, nets, run.segment)


def epll_outputs(
    em: EpllModel,
    t_s: np.ndarray,
    states: np.ndarray,
    networks: Sequence[SegmentNetwork] = (),
    segment: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Named outputs of an E-PLL-level run (module docstring).

    Parameters
    ----------
    em : EpllModel
        The run's initial model.
    t_s : ndarray, shape (N,)
        Times (s) of the rows (the ripple's carrier angle is ω*·t).
    states : ndarray, shape (N, m)
    networks, segment : optional
        The network of every segment and the segment of every row; without them every row is
        on ``em``'s network.
    """
    out = dynamic_outputs(em.base, states, networks, segment)
    n, nb, qd = em.system.n, em.n_base, em.quadrature
    h = np.arange(1, qd.harmonics + 1)
    ang = 2.0 * em.op.omega_rad_s * np.outer(np.asarray(t_s, float), h)
    basis = np.hstack([np.ones((ang.shape[0], 1)), np.cos(ang), np.sin(ang)])  # (N, K)
    coeff = np.asarray(states)[:, nb:].reshape(-1, qd.n_components, n, 6)
    inst = np.einsum("tqns,tq->tns", coeff, basis)  # (N, n, 6)
    for i, name in enumerate(em.network.inverter_names):
        out[f"{name}.epll_f_hz"] = (inst[:, i, 1] + em.op.omega_rad_s) / (2 * np.pi)
        out[f"{name}.epll_v_amp_v"] = SQRT2 * inst[:, i, 0]
    return out
