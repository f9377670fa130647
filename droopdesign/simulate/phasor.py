"""The ``phasor`` backend: the nonlinear droop model whose linearization is A, in time.

States per inverter [Δω = ω − ω* (rad/s), e_d (V), e_q (V)] in the frame rotating at the
initial equilibrium frequency ω*; the network is algebraic (quasi-static), re-reduced whenever an event
changes it. The run starts at t = 0 from the computed equilibrium; events are applied between
integration segments. Two independent implementations of the right-hand side and integrator:
``cvodes`` (a casadi SX expression integrated by SUNDIALS CVODES, BDF) and ``scipy``
(`droopdesign.model.phasor_rhs` in numpy, integrated by `scipy.integrate.solve_ivp`, DOP853).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from droopdesign.config import Config, SimulationSpec
from droopdesign.errors import ConfigError
from droopdesign.model import DroopSystem, OperatingPoint, equilibrium_state, injections, phasor_rhs
from droopdesign.network import Network, build_network
from droopdesign.simulate.base import SimulationResult

#: A run whose voltage leaves this band (× nominal) is stopped and marked ``diverged``.
DIVERGENCE_PU = 3.0


@dataclass(frozen=True)
class Segment:
    """An interval with constant set-points and network."""

    t0: float
    t1: float
    p0_w: np.ndarray
    q0_var: np.ndarray
    network: Network


def segments(
    config: Config, system: DroopSystem, op: OperatingPoint, scenario: SimulationSpec
) -> list[Segment]:
    """Split the run at the event times; each segment carries its set-points and network."""
    p0, q0 = np.array(op.p0_w), np.array(op.q0_var)
    names = system.network.inverter_names
    scale: dict[str, float] = {}
    tripped: set[str] = set()
    out = []
    t = 0.0
    net = system.network
    times = sorted({ev.t_s for ev in scenario.events if ev.t_s > 0.0})
    pending = list(scenario.events)
    for t_next in [*times, scenario.t_end_s]:
        changed = False
        last = None
        for ev in [e for e in pending if e.t_s <= t]:
            last = scenario.events.index(ev)
            pending.remove(ev)
            if ev.kind in ("p_step_rel", "q_step_rel", "p_step_w", "q_step_var"):
                i = names.index(ev.target)
                arr = p0 if ev.kind.startswith("p_") else q0
                base = (op.p0_w if ev.kind.startswith("p_") else op.q0_var)[i]
                arr[i] += ev.value * abs(base) if ev.kind.endswith("_rel") else ev.value
            elif ev.kind == "load_scale":
                scale[ev.target] = ev.value
                changed = True
            else:
                tripped.add(ev.target)
                changed = True
        if changed:
            try:
                net = build_network(config, load_scale=scale, tripped=tripped)
            except ConfigError as exc:
                raise ConfigError(
                    f"simulation.events[{last}]",
                    f"after this event the network cannot be reduced: {exc.rule}",
                ) from None
        out.append(Segment(t, t_next, p0.copy(), q0.copy(), net))
        t = t_next
    return out


def segment_times(grid: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """The output times in (t0, t1], ending exactly on t1 (an event time need not be on the grid)."""
    tout = grid[(grid > t0 + 1e-12) & (grid <= t1 + 1e-12)]
    if tout.size == 0 or tout[-1] < t1 - 1e-12:
        tout = np.append(tout, t1)
    return tout


def _casadi_rhs(
    system: DroopSystem, op: OperatingPoint, y: np.ndarray
) -> tuple[ca.SX, ca.SX, ca.SX]:
    n = system.n
    g = system.gains
    x = ca.SX.sym("x", 3 * n)
    par = ca.SX.sym("p", 2 * n)
    w, ed, eq = x[0::3], x[1::3], x[2::3]
    gm, bm = ca.DM(y.real), ca.DM(y.imag)
    i_d = ca.mtimes(gm, ed) - ca.mtimes(bm, eq)
    i_q = ca.mtimes(bm, ed) + ca.mtimes(gm, eq)
    p = ed * i_d + eq * i_q
    q = eq * i_d - ed * i_q
    mag = ca.sqrt(ed * ed + eq * eq)
    wf, kp, kv = ca.DM(g.wf), ca.DM(g.kp), ca.DM(g.kv / system.basis_scale)
    dw = -wf * (w + ca.DM(op.omega_rad_s - op.omega0)) - kp * wf * (p - par[:n])
    dmag = -wf * (mag - ca.DM(op.e0_ll_v)) - kv * wf * (q - par[n:])
    ded = ed / mag * dmag - eq * w
    deq = eq / mag * dmag + ed * w
    rhs = ca.reshape(ca.horzcat(dw, ded, deq).T, 3 * n, 1)
    return x, par, rhs


def call_integrator(f: ca.Function, x0: np.ndarray, p: np.ndarray, n_out: int) -> np.ndarray:
    """Evaluate a casadi integrator into numpy memory (no DM conversion): shape (n_out, n_x).

    Raises
    ------
    RuntimeError
        If the integrator fails (casadi's message).
    """
    x0 = np.ascontiguousarray(x0, dtype=float)
    p = np.ascontiguousarray(p, dtype=float)
    out = np.zeros((n_out, x0.size))  # row-major (n_out, n_x) is casadi's column-major (n_x, n_out)
    buf, evaluate = f.buffer()
    buf.set_arg(f.name_in().index("x0"), memoryview(x0))
    buf.set_arg(f.name_in().index("p"), memoryview(p))
    buf.set_res(f.name_out().index("xf"), memoryview(out))
    evaluate()  # raises RuntimeError when CVODES fails
    return out


class PhasorSimulator:
    """The ``phasor`` backend (see the module docstring); `solver` is ``cvodes`` or ``scipy``."""

    name = "phasor"

    def __init__(self, solver: str = "cvodes") -> None:
        if solver not in ("cvodes", "scipy"):
            raise ValueError(f"phasor solver must be 'cvodes' or 'scipy', got {solver!r}")
        self.solver = solver

    def run(
        self,
        config: Config,
        system: DroopSystem,
        op: OperatingPoint,
        scenario: SimulationSpec,
        initial_state: np.ndarray | None = None,
    ) -> SimulationResult:
        """Simulate `scenario` from the equilibrium `op` (or from `initial_state`, shape (3n,)).

        At ``scenario.fidelity = "dynamic_network"`` the dynamic-network model is integrated
        instead, from its own equilibrium (see `droopdesign.simulate.phasor_dynamic`).
        """
        if scenario.fidelity == "dynamic_network":
            from droopdesign.simulate.phasor_dynamic import dynamic_outputs, run_dynamic_phasor

            dm, t, states, status, message = run_dynamic_phasor(
                config, system, scenario, self.solver, initial_state
            )
            return SimulationResult(
                backend=f"phasor/{self.solver} (dynamic_network)",
                status=status,
                t_s=t,
                outputs=dynamic_outputs(dm, states),
                states=states,
                message=message,
            )
        grid = np.arange(0.0, scenario.t_end_s + 0.5 * scenario.dt_s, scenario.dt_s)
        x = equilibrium_state(op) if initial_state is None else np.asarray(initial_state, float)
        ts, xs, segs = [np.array([0.0])], [x[None, :]], [0]
        status, message = "ok", ""
        vmax = DIVERGENCE_PU * system.network.voltage_v
        segs_list = segments(config, system, op, scenario)
        cache: dict = {}  # casadi integrators of this run, by (network, relative output grid)
        for k, seg in enumerate(segs_list):
            tout = segment_times(grid, seg.t0, seg.t1)
            try:
                xk = self._integrate(system, op, seg, x, tout, scenario, cache)
            except RuntimeError as exc:
                status, message = (
                    "failed",
                    f"{self.solver} failed in [{seg.t0:g}, {seg.t1:g}] s: {str(exc).splitlines()[0]}",
                )
                break
            bad = ~np.isfinite(xk).all(axis=1) | (
                np.abs(xk[:, 1::3] + 1j * xk[:, 2::3]).max(axis=1) > vmax
            )
            if bad.any():
                j = int(np.argmax(bad))
                ts.append(tout[:j])
                xs.append(xk[:j])
                segs += [k] * j
                status, message = (
                    "diverged",
                    f"voltage left {DIVERGENCE_PU:g} pu at t = {tout[j]:.4g} s",
                )
                break
            ts.append(tout)
            xs.append(xk)
            segs += [k] * tout.size
            x = xk[-1]
        t = np.concatenate(ts)
        states = np.concatenate(xs)
        keep = np.isin(t, grid)  # drop the extra points that only landed on event times
        outputs = _outputs(config, system, segs_list, np.array(segs), states, op.omega_rad_s)
        return SimulationResult(
            backend=f"phasor/{self.solver}",
            status=status,
            t_s=t[keep],
            outputs={k: v[keep] for k, v in outputs.items()},
            states=states[keep],
            message=message,
        )

    def _integrate(
        self,
        system: DroopSystem,
        op: OperatingPoint,
        seg: Segment,
        x0: np.ndarray,
        tout: np.ndarray,
        scenario: SimulationSpec,
        cache: dict,
    ) -> np.ndarray:
        y = seg.network.y_reduced
        if self.solver == "cvodes":
            # the model is autonomous: integrate on the grid relative to the segment start, and
            # reuse the integrator for segments with the same network and relative grid
            rel = np.round(tout - seg.t0, 12)
            key = (id(seg.network), rel.tobytes())
            f = cache.get(key)
            if f is None:
                x, par, rhs = _casadi_rhs(system, op, y)
                opts = {
                    "abstol": scenario.atol,
                    "reltol": scenario.rtol,
                    "max_num_steps": 1_000_000,
                }
                f = ca.integrator(
                    "phasor", "cvodes", {"x": x, "p": par, "ode": rhs}, 0.0, list(rel), opts
                )
                cache[key] = f
            return call_integrator(f, x0, np.concatenate([seg.p0_w, seg.q0_var]), rel.size)
        s = replace(system, network=seg.network)
        o = replace(op, p0_w=seg.p0_w, q0_var=seg.q0_var)
        sol = solve_ivp(
            lambda _t, xx: phasor_rhs(xx, s, o),
            (seg.t0, seg.t1),
            x0,
            method="DOP853",
            t_eval=tout,
            rtol=scenario.rtol,
            atol=scenario.atol,
        )
        if sol.status != 0:
            raise RuntimeError(sol.message)
        return sol.y.T


def _outputs(
    config: Config,
    system: DroopSystem,
    segs: list[Segment],
    seg_idx: np.ndarray,
    states: np.ndarray,
    omega_frame: float,
) -> dict[str, np.ndarray]:
    e = states[:, 1::3] + 1j * states[:, 2::3]
    s = np.empty_like(e)
    v_bus = np.empty((e.shape[0], len(system.network.bus_names)), complex)
    y_load = np.empty_like(v_bus)
    for k, seg in enumerate(segs):
        rows = seg_idx == k
        s[rows] = injections(e[rows], seg.network.y_reduced)
        vb = np.zeros((rows.sum(), v_bus.shape[1]), complex)
        vb[:, seg.network.inverter_bus] = e[rows]
        vb[:, seg.network.other_bus] = e[rows] @ seg.network.recover.T
        v_bus[rows] = vb
        y_load[rows] = seg.network.load_admittance
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(system.network.inverter_names):
        out[f"{name}.f_hz"] = (states[:, 3 * i] + omega_frame) / (2 * np.pi)
        out[f"{name}.v_ll_v"] = np.abs(e[:, i])
        out[f"{name}.p_w"] = s[:, i].real
        out[f"{name}.q_var"] = s[:, i].imag
    s_load = np.abs(v_bus) ** 2 * np.conj(y_load)
    for k, bus in enumerate(config.buses):
        if bus.load is not None:
            out[f"load@{bus.name}.p_w"] = s_load[:, k].real
            out[f"load@{bus.name}.q_var"] = s_load[:, k].imag
    return out
