"""The ``phasor`` backend at the ``dynamic_network`` fidelity: the nonlinear model of the
dynamic A (R-L branch currents and node voltages as states, `droopdesign.model.dynamic`).

In the frame rotating at the initial equilibrium frequency ω*, the branch equations
L·di/dt = Δv − (R + j·ω*·L)·i are the exact dynamic-phasor form of the R-L circuit, so this
model follows the three-phase EMT run (low-pass measurement) through transients and frequency
changes. It starts at its own equilibrium (`DynamicModel.x0`); the frame stays at that ω*
for the whole run (after an event the states rotate at the new frequency's offset).

Events
------
Set-point steps change P0, Q0 between integration segments. Load steps (``load_scale``) and
line trips change the network operator: the segment's network is the dynamic network of the
config with the bus's load admittance scaled (R and L of its branch scaled by 1/s) and the
line removed (`event_config`), written in the state layout of the initial network
(`segment_network`): a branch that is gone (a tripped line, a load scaled to 0) keeps its
current state, held at 0, so the state vector and its names are those of the whole run.
Across an event the state is treated as the EMT backend (`droopdesign.simulate.emt`) treats
its own:

- continuous: the droop states [Δω, e_d, e_q], every closed R-L branch current (an inductor
  current; a scaled load keeps its current and changes R, L), every node voltage (a capacitor
  voltage; a tripped line's B/2 leaves its nodes);
- an opened branch's current drops to 0;
- at a bus that EMT treats as an algebraic node (no inverter, no line with shunt B) and that
  is left with R-L branches only, the EMT backend restores Kirchhoff's current law by the
  inductance-weighted least-squares correction of the branch currents (flux conservation
  through the switching). The same correction is applied here, to the dynamic model's
  version of the law: the branch currents leaving the bus sum to the current of its small
  node capacitor just before the event (0 in the limit of no node capacitance, EMT's law),
  and the node voltage is set to EMT's algebraic value (Σ di/dt = 0 over those branches), so
  the fictitious node capacitance does not ring after the switching.

Since the phasor ↔ abc map is real-linear and the same for the three phases, these jumps are
exactly the EMT backend's jumps written for the phasors. Buses where EMT has a resistive
branch keep their node voltage; the node capacitance relaxes in R·C (microseconds).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from droopdesign._arrays import frozen
from droopdesign.config import Config, SimulationSpec
from droopdesign.config.types import LoadSpec
from droopdesign.errors import ConfigError
from droopdesign.model import DroopSystem
from droopdesign.model.dynamic import (
    GROUND,
    DynamicModel,
    DynamicNetwork,
    LinearNetwork,
    build_dynamic_model,
    dynamic_network,
    linear_network,
    network_phasors,
    realify,
    state_to_z,
)
from droopdesign.simulate.base import SimulationResult
from droopdesign.simulate.phasor import (
    DIVERGENCE_PU,
    Segment,
    call_integrator,
    segment_times,
    segments,
)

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
    x = ca.SX.sym("x", m)
    par = ca.SX.sym("p", 2 * n)
    kz = _z_map(dm)
    cur = ca.mtimes(ca.DM(realify(dm.linear.h) @ kz), x)  # currents out of the inverters
    vm = ca.mtimes(ca.DM(realify(dm.linear.m) @ kz), x)  # voltages where P, Q are measured
    i_d, i_q, v_d, v_q = cur[0::2], cur[1::2], vm[0::2], vm[1::2]
    p = v_d * i_d + v_q * i_q
    q = v_q * i_d - v_d * i_q
    inv = casadi_droop_rhs(dm, x, p, q, par)
    return x, par, ca.vertcat(inv, ca.mtimes(ca.DM(realify(dm.linear.f) @ kz), x))


def casadi_droop_rhs(dm: Any, x: ca.SX, p_m: ca.SX, q_m: ca.SX, par: ca.SX) -> ca.SX:
    """The 3n droop rows [dΔω, de_d, de_q] as casadi SX, for the powers the droop law sees.

    Parameters
    ----------
    dm : DynamicModel or EpllModel
        Supplies ``system`` (gains, voltage basis) and ``op`` (ω*, ω0, E0).
    x : SX
        The state; its first 3n entries are [Δω (rad/s), e_d (V), e_q (V)] per inverter.
    p_m, q_m : SX, shape (n,)
        Powers (W, var) the droop law sees: the inverters' P, Q at ``dynamic_network``, the
        E-PLL measurement at ``dynamic_network_epll``.
    par : SX, shape (2n,)
        [P0 (W); Q0 (var)].

    Returns
    -------
    SX, shape (3n,)
        dΔω/dt (rad/s²), de_d/dt, de_q/dt (V/s), interleaved per inverter.
    """
    n = dm.system.n
    g, op = dm.system.gains, dm.op
    dw = x[0 : 3 * n : 3]
    ed, eq = x[1 : 3 * n : 3], x[2 : 3 * n : 3]
    mag = ca.sqrt(ed * ed + eq * eq)
    wf, kp, kv = ca.DM(g.wf), ca.DM(g.kp), ca.DM(g.kv / dm.system.basis_scale)
    ddw = -wf * (dw + ca.DM(op.omega_rad_s - op.omega0)) - kp * wf * (p_m - par[:n])
    dmag = -wf * (mag - ca.DM(op.e0_ll_v)) - kv * wf * (q_m - par[n:])
    ded = ed / mag * dmag - eq * dw
    deq = eq / mag * dmag + ed * dw
    return ca.reshape(ca.horzcat(ddw, ded, deq).T, 3 * n, 1)


def event_config(
    config: Config, load_scale: Mapping[str, float] | None = None, tripped: Sequence[str] = ()
) -> Config:
    """`config` after network events: the loads of the buses in `load_scale` scaled (bus name
    → factor, P and Q alike, i.e. the constant admittance y scaled), the lines named in
    `tripped` removed."""
    scale = dict(load_scale or {})
    buses = tuple(
        replace(b, load=LoadSpec(scale[b.name] * b.load.p_w, scale[b.name] * b.load.q_var))
        if b.name in scale and b.load is not None
        else b
        for b in config.buses
    )
    gone = set(tripped)
    return replace(
        config, buses=buses, lines=tuple(ln for ln in config.lines if ln.name not in gone)
    )


@dataclass(frozen=True)
class SegmentNetwork:
    """The dynamic network of one segment, written in the state layout of the run's model.

    Attributes
    ----------
    network : DynamicNetwork
        The segment's branches and node capacitances (`event_config` of its events).
    linear : LinearNetwork
        Its operator on z = (e, ξ, v_node) of the *initial* network, in the frame ω*: the
        segment's own operator (its own eliminated buses and current states) composed with the
        maps between the two layouts (`jump`); states the segment does not have (a tripped
        line's current, a node that lost its capacitance) have zero rows (held).
    closed : ndarray of bool, shape (n_rl,)
        Which current states of the initial network are branches present in this segment.
    inductance : ndarray, shape (n_rl,)
        Their inductance (H) in this segment (0 where open).
    leaving : ndarray of complex, shape (n_bus, n_z)
        Net branch current leaving every bus (A) as a linear map of z.
    kcl_bus : ndarray of int
        Buses whose branch currents and node voltage are re-initialized at a switching into
        this segment: EMT's algebraic nodes (no inverter, no line with shunt B) with R-L
        branches only, where the network carries a fictitious node capacitance there
        (module docstring).
    jump : ndarray of complex, shape (n_z, n_z)
        z just after a switching into this segment from z just before: the initial layout's
        currents projected onto the segment's (inductance-weighted least squares: flux
        conservation, the EMT backend's jump; an opened branch's current drops to 0), the node
        voltages kept (a node that lost its capacitance takes its algebraic voltage).
    """

    network: DynamicNetwork
    linear: LinearNetwork
    closed: np.ndarray
    inductance: np.ndarray
    leaving: np.ndarray
    kcl_bus: np.ndarray
    jump: np.ndarray


def segment_network(
    config: Config,
    dm: DynamicModel,
    load_scale: Mapping[str, float] | None = None,
    tripped: Sequence[str] = (),
    node_capacitance_f: float | None = None,
    event_key: str = "simulation.events",
) -> SegmentNetwork:
    """The network after the events (`event_config`) in the state layout of `dm`.

    Parameters
    ----------
    config : Config
        The config `dm` was built from.
    dm : DynamicModel
        The run's initial model (its network fixes the state layout; its ω* the frame).
    load_scale, tripped
        As `event_config`.
    node_capacitance_f : float, optional
        The fictitious node capacitance (F) (default: that of ``dm``'s network, None where its
        buses without a source are eliminated).
    event_key : str
        Config key named by an error.

    Raises
    ------
    ConfigError
        Naming `event_key`, for a post-event network the dynamic level cannot model.
    """
    base = dm.network
    n = dm.system.n
    c_node = base.node_capacitance_f if node_capacitance_f is None else node_capacitance_f
    try:
        net = dynamic_network(
            event_config(config, load_scale, tripped), c_node, epsilon=base.epsilon
        )
    except ConfigError as exc:
        raise ConfigError(event_key, f"after this event: {exc.rule}") from None
    if (
        tuple(net.bus_names) != tuple(base.bus_names)
        or not np.array_equal(net.inverter_bus, base.inverter_bus)
        or not set(net.node_bus.tolist()) <= set(base.node_bus.tolist())
    ):
        raise ConfigError(event_key, "after this event the dynamic network has other buses")
    lin = linear_network(net, dm.op.omega_rad_s)
    rl0 = [b.name for b in base.rl]
    if not {b.name for b in net.rl} <= set(rl0):
        raise ConfigError(event_key, "after this event the dynamic network has a new branch")
    back, fwd = _layout_maps(base, net, n, event_key)  # z1 = back·z0, z0 = fwd·z1
    f = fwd[n:, n:] @ lin.f @ back
    bus, branch = lin.bus @ back, lin.branch @ back
    jump = (fwd @ back).astype(complex)
    lost = [j for j, b in enumerate(base.node_bus) if b not in net.node_bus]
    # a node that lost its capacitance takes its algebraic voltage, then is held
    jump[[n + len(base.current_states) + j for j in lost]] = bus[base.node_bus[lost]]
    rl1 = {b.name: b for b in net.rl}
    states0 = base.current_states
    n_x0 = len(states0)
    leaving, kcl = _leaving_and_kcl(config, base, net, branch, n + n_x0, n)
    return SegmentNetwork(
        network=net,
        linear=replace(
            lin,
            f=f,
            h=lin.h @ back,
            m=lin.m @ back,
            n_rl=n_x0,
            n_node=base.node_bus.size,
            bus=bus,
            branch=branch,
        ),
        closed=frozen(np.array([b.name in rl1 for b in states0], bool)),
        inductance=frozen(np.array([rl1[b.name].l_h if b.name in rl1 else 0.0 for b in states0])),
        leaving=frozen(leaving),
        kcl_bus=frozen(np.array(kcl, dtype=int)),
        jump=frozen(jump),
    )


def _leaving_and_kcl(
    config: Config, base: DynamicNetwork, net: DynamicNetwork, branch: np.ndarray, cur1: int, n: int
) -> tuple[np.ndarray, list[int]]:
    """The net branch current leaving every bus (rows over the run's z, from the segment's
    branch currents `branch`) and the buses re-initialized at a switching (`SegmentNetwork`);
    z[n:cur1] are the run's current states."""
    leaving = np.zeros((len(base.bus_names), branch.shape[1]), complex)
    resistive = np.zeros(len(base.bus_names), bool)
    for j, br in enumerate(net.branches):
        leaving[br.a] += branch[j]
        if br.b != GROUND:
            leaving[br.b] -= branch[j]
        if br.l_h <= 0:
            resistive[[b for b in (br.a, br.b) if b != GROUND]] = True
    # EMT's algebraic nodes: no inverter and no line with shunt B (any line of the config)
    index = {name: i for i, name in enumerate(base.bus_names)}
    has_b = np.zeros(len(base.bus_names), bool)
    for ln in config.lines:
        if ln.b_siemens > 0:
            has_b[[index[ln.from_bus], index[ln.to_bus]]] = True
    kcl = [
        int(b)
        for b in base.node_bus
        if not has_b[b] and not resistive[b] and np.any(leaving[b, n:cur1] != 0)
    ]
    return leaving, kcl


def _layout_maps(
    base: DynamicNetwork, net: DynamicNetwork, n: int, event_key: str
) -> tuple[np.ndarray, np.ndarray]:
    """(back, fwd): z1 = back·z0 and z0 = fwd·z1 between the run's layout z0 = (e, ξ0, v0) and
    the segment's z1 = (e, ξ1, v1).

    Currents: ξ1 is the inductance-weighted least-squares fit of the segment's branch currents
    to those of ξ0 (flux conservation; the segment's current subspace lies in the run's: an
    event only removes branches and capacitance); ξ0 = the run's states among the currents of
    ξ1. Voltages: the capacitor nodes both have, by bus (a node that lost its capacitance has a
    zero row in `fwd`: held).
    """
    rl0 = {b.name: j for j, b in enumerate(base.rl)}
    rl1 = net.rl
    sel = np.zeros((len(rl0), len(rl1)))
    for j, br in enumerate(rl1):
        sel[rl0[br.name], j] = 1.0
    t0, t1 = base.current_basis, net.current_basis
    full1 = sel @ t1  # the run's branch currents from ξ1
    l1 = np.array([br.l_h for br in rl1])
    q_cur = np.linalg.solve(t1.T @ (l1[:, None] * t1), t1.T @ (l1[:, None] * (sel.T @ t0)))
    indep0 = [rl0[b.name] for b in base.current_states]
    p_cur = full1[indep0]
    if not np.allclose(t0 @ p_cur, full1, rtol=0, atol=1e-9):
        raise ConfigError(event_key, "after this event the network's currents leave the run's")
    node0 = {int(b): j for j, b in enumerate(base.node_bus)}
    q_node = np.zeros((net.node_bus.size, base.node_bus.size))
    for j, b in enumerate(net.node_bus):
        q_node[j, node0[int(b)]] = 1.0
    eye = np.eye(n)
    back = _blocks(eye, q_cur, q_node)
    fwd = _blocks(eye, p_cur, q_node.T)
    return back, fwd


def _blocks(*parts: np.ndarray) -> np.ndarray:
    rows, cols = sum(p.shape[0] for p in parts), sum(p.shape[1] for p in parts)
    out = np.zeros((rows, cols))
    r = c = 0
    for p in parts:
        out[r : r + p.shape[0], c : c + p.shape[1]] = p
        r, c = r + p.shape[0], c + p.shape[1]
    return out


def event_jump(before: SegmentNetwork, after: SegmentNetwork, x: np.ndarray, n: int) -> np.ndarray:
    """The state just after the switching from network `before` to `after` (module docstring).

    Parameters
    ----------
    before, after : SegmentNetwork
        The networks before and after the event (same layout).
    x : ndarray, shape (m,)
        The state just before: the dynamic-network block first; any further states (E-PLL)
        are continuous and kept.
    n : int
        Number of inverters.

    Returns
    -------
    ndarray, shape (m,)
    """
    x = np.array(x, float)
    lin = after.linear
    n_rl, k = lin.n_rl, lin.n_node
    nb = 3 * n + 2 * (n_rl + k)
    z = network_phasors(x, n, nb)
    cur = slice(n, n + n_rl)
    buses = after.kcl_bus
    # the current of each re-initialized bus's node capacitor just before (kept continuous)
    target = before.leaving[buses] @ z
    z = after.jump @ z  # opened branches carry no current; flux-conserving projection
    if buses.size:
        kcl = after.leaving[buses][:, cur].real  # ±1 over the closed R-L currents
        w = np.divide(1.0, after.inductance, out=np.zeros(n_rl), where=after.closed)
        kw = kcl * w[None, :]
        # flux conservation: the inductance-weighted least-squares correction
        z[cur] -= kw.T @ np.linalg.solve(kw @ kcl.T, kcl @ z[cur] - target)
        # EMT's algebraic node voltage: Σ di/dt = 0 over the bus's branches
        node = {int(b): n + n_rl + j for j, b in enumerate(after.network.node_bus)}
        vpos = np.array([node[int(b)] for b in buses])
        g = kcl @ lin.f[:n_rl]  # d(Σ leaving)/dt as a map of z
        rest = np.ones(z.size, bool)
        rest[vpos] = False
        z[vpos] = np.linalg.solve(g[:, vpos], -(g[:, rest] @ z[rest]))
    out = x.copy()
    out[3 * n : nb : 2], out[3 * n + 1 : nb : 2] = z[n:].real, z[n:].imag
    return out


def network_schedule(
    config: Config,
    dm: DynamicModel,
    segs: list[Segment],
    node_capacitance_f: float | None = None,
) -> tuple[SegmentNetwork, list[SegmentNetwork]]:
    """The initial network and that of every segment (one object per distinct network), from
    the network events each segment carries (`Segment.load_scale`, `Segment.tripped`)."""
    initial = segment_network(config, dm, node_capacitance_f=node_capacitance_f)
    out: list[SegmentNetwork] = []
    for k, seg in enumerate(segs):
        if k > 0 and seg.network is segs[k - 1].network:
            out.append(out[-1])
        elif seg.network_event < 0:
            out.append(initial)
        else:
            key = f"simulation.events[{seg.network_event}]"
            out.append(
                segment_network(
                    config, dm, dict(seg.load_scale), seg.tripped, node_capacitance_f, key
                )
            )
    return initial, out


def with_network(model: Any, net: SegmentNetwork, seg: Segment) -> Any:
    """`model` (a DynamicModel, or a model with a ``base`` DynamicModel such as `EpllModel`)
    on the segment's network, with its set-points P0, Q0."""
    op = replace(model.op, p0_w=seg.p0_w, q0_var=seg.q0_var)
    if isinstance(model, DynamicModel):
        return replace(model, linear=net.linear, op=op)
    return replace(model, base=replace(model.base, linear=net.linear, op=op), op=op)


def _spectral_radius(model: Any, nets: Sequence[SegmentNetwork]) -> float:
    """Largest |λ| (1/s) of A and of every segment's network block."""
    radius = float(np.max(np.abs(np.linalg.eigvals(model.state_matrix()))))
    for net in {id(s): s for s in nets}.values():
        f = net.linear.f[:, net.linear.n :]
        if f.size:
            radius = max(radius, float(np.max(np.abs(np.linalg.eigvals(f)))))
    return radius


@dataclass(frozen=True)
class PieceRun:
    """A run integrated segment by segment (`integrate_segments`).

    Attributes
    ----------
    t_s : ndarray, shape (N,)
        Output times (s), the scenario's grid.
    states : ndarray, shape (N, m)
    segment : ndarray of int, shape (N,)
        The segment of each row (an event time belongs to the segment it ends).
    status : {"ok", "failed", "diverged"}
    message : str
    """

    t_s: np.ndarray
    states: np.ndarray
    segment: np.ndarray
    status: str
    message: str


def integrate_segments(
    model: Any,
    segs: list[Segment],
    initial: SegmentNetwork,
    nets: list[SegmentNetwork],
    scenario: SimulationSpec,
    solver: str,
    x0: np.ndarray,
    casadi_rhs: Callable[[Any], tuple[ca.SX, ca.SX, ca.SX]],
    name: str = "phasor_dyn",
) -> PieceRun:
    """Integrate `model` through the segments, switching the network with `event_jump`.

    Parameters
    ----------
    model : DynamicModel or EpllModel
        The initial model (``rhs(x)``, ``state_matrix()``, ``system``, ``op``).
    segs : list of Segment
        `droopdesign.simulate.phasor.segments` of the scenario (set-points per segment).
    initial, nets : SegmentNetwork
        `network_schedule`: the initial network and that of every segment.
    scenario : SimulationSpec
        Output grid and tolerances.
    solver : {"cvodes", "scipy"}
        ``scipy``: solve_ivp on ``with_network(model, net, seg).rhs`` (DOP853, Radau when stiff);
        ``cvodes``: the SX expression ``casadi_rhs(with_network(...))`` with p = [P0; Q0].
    x0 : ndarray, shape (m,)
        The state at t = 0.
    casadi_rhs : callable
        Model → (x, p, dx/dt) as casadi SX.
    name : str
        Name of the casadi integrators.

    Each segment is cut into pieces of at most `CHECK_S` (s) with a divergence check (an
    inverter voltage above `DIVERGENCE_PU` × nominal) between them.
    """
    n = model.system.n
    grid = np.arange(0.0, scenario.t_end_s + 0.5 * scenario.dt_s, scenario.dt_s)
    x = np.array(x0, float)
    ts, xs, idx = [np.array([0.0])], [x[None, :]], [np.zeros(1, int)]
    status, message = "ok", ""
    cache: dict = {}  # casadi integrators of this run, by (network, relative output grid)
    # an explicit method for non-stiff networks; load-only buses with small node capacitance
    # make the network stiff (fast node-branch modes), for which scipy gets Radau
    method = "DOP853" if _spectral_radius(model, nets) < STIFF_RAD_S else "Radau"
    v_max = DIVERGENCE_PU * model.system.network.voltage_v
    prev = initial
    stop = False
    for k, (seg, net) in enumerate(zip(segs, nets, strict=True)):
        if stop:
            break
        if net is not prev:
            x = event_jump(prev, net, x, n)
            prev = net
        seg_model = with_network(model, net, seg)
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
                    key = (id(net), rel.tobytes())
                    f = cache.get(key)
                    if f is None:
                        xx, par, rhs = casadi_rhs(seg_model)
                        opts = {
                            "abstol": scenario.atol,
                            "reltol": scenario.rtol,
                            "max_num_steps": MAX_STEPS,
                        }
                        dae = {"x": xx, "p": par, "ode": rhs}
                        f = ca.integrator(name, "cvodes", dae, 0.0, list(rel), opts)
                        cache[key] = f
                    xk = call_integrator(f, x, np.concatenate([seg.p0_w, seg.q0_var]), rel.size)
                else:
                    sol = solve_ivp(
                        lambda _t, y, m=seg_model: m.rhs(y),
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
            mag = np.abs(xk[:, 1 : 3 * n : 3] + 1j * xk[:, 2 : 3 * n : 3])
            bad = ~np.isfinite(xk).all(axis=1) | (mag.max(axis=1) > v_max)
            if bad.any():
                j = int(np.argmax(bad))
                ts.append(tout[:j])
                xs.append(xk[:j])
                idx.append(np.full(j, k))
                status, message = (
                    "diverged",
                    f"voltage left {DIVERGENCE_PU:g} pu at t = {tout[j]:.4g} s",
                )
                stop = True
                break
            ts.append(tout)
            xs.append(xk)
            idx.append(np.full(tout.size, k))
            x = xk[-1]
    t = np.concatenate(ts)
    keep = np.isin(t, grid)  # drop the extra points that only landed on event times
    return PieceRun(
        t_s=t[keep],
        states=np.concatenate(xs)[keep],
        segment=np.concatenate(idx)[keep],
        status=status,
        message=message,
    )


@dataclass(frozen=True)
class DynamicRun:
    """A phasor run at a dynamic level: the model, its networks and the trajectory.

    Attributes
    ----------
    model : DynamicModel or EpllModel
        The initial model (its x0 is the run's default start).
    networks : list of SegmentNetwork
        The network of every segment.
    run : PieceRun
    """

    model: Any
    networks: list[SegmentNetwork]
    run: PieceRun


def run_dynamic_phasor(
    config: Config,
    system: DroopSystem,
    scenario: SimulationSpec,
    solver: str,
    initial_state: np.ndarray | None = None,
) -> DynamicRun:
    """Integrate the dynamic-network model through the scenario's events.

    Set-point steps are taken relative to this level's own equilibrium set-points; load steps
    and line trips switch the network (module docstring).

    Raises
    ------
    ConfigError
        For a post-event network the dynamic level cannot model, naming the event.
    """
    c_node = config.model.node_capacitance_f
    dm = build_dynamic_model(config, system, node_capacitance_f=c_node)
    segs = segments(config, system, dm.op, scenario)
    initial, nets = network_schedule(config, dm, segs, c_node)
    x0 = dm.x0 if initial_state is None else initial_state
    run = integrate_segments(
        dm, segs, initial, nets, scenario, solver, np.asarray(x0, float), casadi_dynamic_rhs
    )
    return DynamicRun(model=dm, networks=nets, run=run)


def dynamic_outputs(
    dm: DynamicModel,
    states: np.ndarray,
    networks: Sequence[SegmentNetwork] = (),
    segment: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Named outputs (as the quasi-static phasor backend's) from dynamic-model states.

    Parameters
    ----------
    dm : DynamicModel
        The run's initial model (state layout and frame).
    states : ndarray, shape (N, m)
        The dynamic-network block of the states first (further columns are ignored).
    networks, segment : optional
        The network of every segment and the segment of every row (`DynamicRun`); without
        them every row is on ``dm``'s network.

    Returns
    -------
    dict
        ``<inverter>.f_hz`` (Hz), ``.v_ll_v`` (V), ``.p_w`` (W), ``.q_var`` (var) and
        ``load@<bus>.p_w``, ``.q_var`` of every load of the initial network (0 once scaled to 0).
    """
    n = dm.system.n
    m = dm.x0.size
    states = np.asarray(states)
    kz = _z_map(dm)
    zr = states[:, :m] @ kz.T
    z = zr[:, 0::2] + 1j * zr[:, 1::2]  # (N, n + n_x + k)
    e = z[:, :n]
    if networks:
        seg = np.asarray(segment, int)
        pieces = [(net.network, net.linear, seg == j) for j, net in enumerate(networks)]
    else:
        pieces = [(dm.network, dm.linear, np.ones(states.shape[0], bool))]
    s = np.empty_like(e)
    for _, lin, rows in pieces:
        # S = v_meas·conj(i_inv): at the source, or at the PCC behind a coupling impedance
        s[rows] = (z[rows] @ lin.m.T) * np.conj(z[rows] @ lin.h.T)
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(dm.system.network.inverter_names):
        out[f"{name}.f_hz"] = (states[:, 3 * i] + dm.op.omega_rad_s) / (2 * np.pi)
        out[f"{name}.v_ll_v"] = np.abs(e[:, i])
        out[f"{name}.p_w"] = s[:, i].real
        out[f"{name}.q_var"] = s[:, i].imag
    base = dm.network
    v_bus = np.zeros((states.shape[0], len(base.bus_names)), complex)
    for _, lin, rows in pieces:
        v_bus[rows] = z[rows] @ lin.bus.T  # eliminated buses included
    for br in base.branches:
        if not br.name.startswith("load@") or br.b != GROUND:
            continue
        v = v_bus[:, br.a]
        i_load = np.zeros_like(v)
        for net, lin, rows in pieces:
            now = next((j for j, b in enumerate(net.branches) if b.name == br.name), None)
            if not rows.any() or now is None:
                continue  # a load scaled to 0 draws nothing
            i_load[rows] = z[rows] @ lin.branch[now]
        s_load = v * np.conj(i_load)
        out[f"{br.name}.p_w"] = s_load.real
        out[f"{br.name}.q_var"] = s_load.imag
    return out


def simulate_dynamic(
    config: Config,
    system: DroopSystem,
    scenario: SimulationSpec,
    solver: str,
    initial_state: np.ndarray | None = None,
) -> SimulationResult:
    """The phasor backend's result at ``dynamic_network`` (`run_dynamic_phasor`)."""
    dr = run_dynamic_phasor(config, system, scenario, solver, initial_state)
    r = dr.run
    return SimulationResult(
        backend=f"phasor/{solver} (dynamic_network)",
        status=r.status,
        t_s=r.t_s,
        outputs=dynamic_outputs(dr.model, r.states, dr.networks, r.segment),
        states=r.states,
        message=r.message,
    )
