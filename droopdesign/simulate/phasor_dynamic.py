"""The ``phasor`` backend at the ``dynamic_network`` fidelity: the nonlinear model of the
dynamic A (R-L branch currents and node voltages as states, `droopdesign.model.dynamic`).

In the frame rotating at the initial equilibrium frequency ω*, the branch equations
L·di/dt = Δv − (R + j·ω*·L)·i are the exact dynamic-phasor form of the R-L circuit, so this
model follows the three-phase EMT run (low-pass measurement) through transients and frequency
changes. It starts at its own equilibrium (`DynamicModel.x0`). Set-point steps only: load steps
and line trips change the state vector and are not supported at this level yet.
"""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from droopdesign.config import Config, SimulationSpec
from droopdesign.errors import ConfigError
from droopdesign.model import DroopSystem
from droopdesign.model.dynamic import (
    GROUND,
    DynamicModel,
    build_dynamic_model,
    realify,
    state_to_z,
)
from droopdesign.simulate.phasor import (
    DIVERGENCE_PU,
    call_integrator,
    segment_times,
    segments,
)

SETPOINT_EVENTS = ("p_step_rel", "q_step_rel", "p_step_w", "q_step_var")
#: Spectral radius of A (1/s) above which the scipy path uses an implicit method.
STIFF_RAD_S = 2e4
#: Longest piece of a segment integrated before the divergence check (s).
CHECK_S = 0.05
#: CVODES step limit per piece (a piece needing more is a failed run, not a long wait).
MAX_STEPS = 100_000


def _z_map(dm: DynamicModel) -> np.ndarray:
    return state_to_z(dm.system.n, dm.x0.size)


def casadi_dynamic_rhs(dm: DynamicModel) -> tuple[ca.SX, ca.SX, ca.SX]:
    """(x, p, dx/dt) of the dynamic model as casadi SX, p = [P0 (n); Q0 (n)]."""
    n, m = dm.system.n, dm.x0.size
    g, op = dm.system.gains, dm.op
    kz = _z_map(dm)
    f_real = ca.DM(realify(dm.linear.f) @ kz)
    h_real = ca.DM(realify(dm.linear.h) @ kz)
    x = ca.SX.sym("x", m)
    par = ca.SX.sym("p", 2 * n)
    cur = ca.mtimes(h_real, x)
    i_d, i_q = cur[0::2], cur[1::2]
    dw = x[0 : 3 * n : 3]
    ed, eq = x[1 : 3 * n : 3], x[2 : 3 * n : 3]
    p = ed * i_d + eq * i_q
    q = eq * i_d - ed * i_q
    mag = ca.sqrt(ed * ed + eq * eq)
    wf, kp, kv = ca.DM(g.wf), ca.DM(g.kp), ca.DM(g.kv / dm.system.basis_scale)
    ddw = -wf * (dw + ca.DM(op.omega_rad_s - op.omega0)) - kp * wf * (p - par[:n])
    dmag = -wf * (mag - ca.DM(op.e0_ll_v)) - kv * wf * (q - par[n:])
    ded = ed / mag * dmag - eq * dw
    deq = eq / mag * dmag + ed * dw
    inv = ca.reshape(ca.horzcat(ddw, ded, deq).T, 3 * n, 1)
    return x, par, ca.vertcat(inv, ca.mtimes(f_real, x))


def run_dynamic_phasor(
    config: Config,
    system: DroopSystem,
    scenario: SimulationSpec,
    solver: str,
    initial_state: np.ndarray | None = None,
) -> tuple[DynamicModel, np.ndarray, np.ndarray, str, str]:
    """Integrate the dynamic-network model through the scenario's set-point steps.

    Returns (model, t (N,), states (N, m), status, message).

    Raises
    ------
    ConfigError
        For an event this level cannot simulate yet (load step, line trip).
    """
    for k, ev in enumerate(scenario.events):
        if ev.kind not in SETPOINT_EVENTS:
            raise ConfigError(
                f"simulation.events[{k}]",
                f"{ev.kind} events are not supported by the phasor backend at fidelity "
                "'dynamic_network' yet (use [simulation] fidelity = 'quasi_static' or backend 'emt')",
            )
    dm = build_dynamic_model(config, system, node_capacitance_f=config.model.node_capacitance_f)
    grid = np.arange(0.0, scenario.t_end_s + 0.5 * scenario.dt_s, scenario.dt_s)
    x = np.array(dm.x0 if initial_state is None else initial_state, float)
    ts, xs = [np.array([0.0])], [x[None, :]]
    status, message = "ok", ""
    cache: dict = {}  # casadi integrators of this run, by relative output grid
    # an explicit method for non-stiff networks; load-only buses with small node capacitance
    # make the network stiff (fast node-branch modes), for which scipy gets Radau
    radius = float(np.max(np.abs(np.linalg.eigvals(dm.state_matrix()))))
    method = "DOP853" if radius < STIFF_RAD_S else "Radau"
    v_max = DIVERGENCE_PU * system.network.voltage_v
    # set-point steps only, so the segments' networks are never rebuilt; the steps are taken
    # relative to this level's own equilibrium set-points
    stop = False
    for seg in segments(config, system, dm.op, scenario):
        if stop:
            break
        # integrate in pieces of at most CHECK_S, so a diverging run stops early instead of
        # driving the integrator through an exponential blow-up to the segment's end
        a = seg.t0
        while a < seg.t1 - 1e-12 and not stop:
            t0 = a
            t1 = seg.t1 if seg.t1 - a <= CHECK_S * (1 + 1e-9) else a + CHECK_S
            a = t1
            tout = segment_times(grid, t0, t1)
            try:
                if solver == "cvodes":
                    rel = np.round(tout - t0, 12)
                    f = cache.get(rel.tobytes())
                    if f is None:
                        xx, par, rhs = casadi_dynamic_rhs(dm)
                        opts = {
                            "abstol": scenario.atol,
                            "reltol": scenario.rtol,
                            "max_num_steps": MAX_STEPS,
                        }
                        f = ca.integrator(
                            "phasor_dyn",
                            "cvodes",
                            {"x": xx, "p": par, "ode": rhs},
                            0.0,
                            list(rel),
                            opts,
                        )
                        cache[rel.tobytes()] = f
                    xk = call_integrator(f, x, np.concatenate([seg.p0_w, seg.q0_var]), rel.size)
                else:
                    model = replace(dm, op=replace(dm.op, p0_w=seg.p0_w, q0_var=seg.q0_var))
                    sol = solve_ivp(
                        lambda _t, y, m=model: m.rhs(y),
                        (t0, max(t1, float(tout[-1]))),
                        x,
                        method=method,
                        t_eval=tout,
                        rtol=scenario.rtol,
                        atol=scenario.atol,
                    )
                    if sol.status != 0:
                        raise RuntimeError(sol.message)
                    xk = sol.y.T
            except RuntimeError as exc:
                status, message = (
                    "failed",
                    f"{solver} failed in [{t0:g}, {t1:g}] s: {str(exc).splitlines()[0]}",
                )
                stop = True
                break
            mag = np.abs(xk[:, 1 : 3 * system.n : 3] + 1j * xk[:, 2 : 3 * system.n : 3])
            bad = ~np.isfinite(xk).all(axis=1) | (mag.max(axis=1) > v_max)
            if bad.any():
                j = int(np.argmax(bad))
                ts.append(tout[:j])
                xs.append(xk[:j])
                status, message = (
                    "diverged",
                    f"voltage left {DIVERGENCE_PU:g} pu at t = {tout[j]:.4g} s",
                )
                stop = True
                break
            ts.append(tout)
            xs.append(xk)
            x = xk[-1]
    t = np.concatenate(ts)
    states = np.concatenate(xs)
    keep = np.isin(t, grid)
    return dm, t[keep], states[keep], status, message


def dynamic_outputs(dm: DynamicModel, states: np.ndarray) -> dict[str, np.ndarray]:
    """Named outputs (as the quasi-static phasor backend's) from dynamic-model states."""
    n = dm.system.n
    kz = _z_map(dm)
    zr = states @ kz.T
    z = zr[:, 0::2] + 1j * zr[:, 1::2]  # (N, n + n_rl + k)
    e = z[:, :n]
    cur = z @ dm.linear.h.T
    s = e * np.conj(cur)
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(dm.system.network.inverter_names):
        out[f"{name}.f_hz"] = (states[:, 3 * i] + dm.op.omega_rad_s) / (2 * np.pi)
        out[f"{name}.v_ll_v"] = np.abs(e[:, i])
        out[f"{name}.p_w"] = s[:, i].real
        out[f"{name}.q_var"] = s[:, i].imag
    net = dm.network
    v_bus = np.zeros((states.shape[0], len(net.bus_names)), complex)
    v_bus[:, net.inverter_bus] = e
    rl_index = {b.name: j for j, b in enumerate(net.rl)}
    v_bus[:, net.node_bus] = z[:, n + len(net.rl) :]
    for br in net.branches:
        if not br.name.startswith("load@") or br.b != GROUND:
            continue
        v = v_bus[:, br.a]
        i_load = z[:, n + rl_index[br.name]] if br.name in rl_index else v / br.r_ohm
        s_load = v * np.conj(i_load)
        out[f"{br.name}.p_w"] = s_load.real
        out[f"{br.name}.q_var"] = s_load.imag
    return out
