"""The run's schedule: segments between events, their output times, and the network switching.

A scenario is cut at its event times into segments of constant set-points and network
(`segments`); each is integrated on the output times `segment_times` of the scenario's grid
(`output_grid`). The network events (load steps, line trips) change the network: the
quasi-static network of a segment is `Segment.network`; the dynamic network, for the levels
with network dynamics, is `segment_network`, and `event_jump` is the state's jump at the
switching. A set-point event moves the droop states as the droop law says
(`droopdesign.model.components.droop.DroopLaw.setpoint_jump`: at once under the paper's law,
``[droop] setpoint = "step"``, not at all under ``"filtered"``); `segment_entries` composes
that jump with a backend's network map into the switching map of every segment.

Dynamic-network events
----------------------
Load steps (``load_scale``) and line trips change the network operator: the segment's network
is the dynamic network of the config with the bus's load admittance scaled (R and L of its
branch scaled by 1/s) and the line removed (`event_config`), written in the state layout of the
initial network (`segment_network`): a branch that is gone (a tripped line, a load scaled to 0)
keeps its current state, held at 0, so the state vector and its names are those of the whole
run. Across an event the state is treated as the EMT backend (`droopdesign.simulate.emt`) treats
its own:

- continuous: the droop states [Δω, e_d, e_q], every closed R-L branch current (an inductor
  current; a scaled load keeps its current and changes R, L), every node voltage (a capacitor
  voltage; a tripped line's B/2 leaves its nodes);
- an opened branch's current drops to 0;
- at a bus without a source or capacitance, which the dynamic levels eliminate exactly
  (`droopdesign.model.elimination`), each segment uses its own eliminated network, mapped into
  the run's state layout, and the branch currents are projected at the switching by the
  inductance-weighted least squares EMT applies (flux conservation through the switching); a
  bus that loses its pi-section capacitance takes its algebraic voltage. With a configured
  ``[model] node_capacitance_f`` the buses keep that capacitor, and the same correction makes
  the currents leaving such a bus sum to the capacitor's current before the event, with the
  node voltage set to EMT's algebraic value, so the capacitance does not ring after it.

Since the phasor ↔ abc map is real-linear and the same for the three phases, these jumps are
exactly the EMT backend's jumps written for the phasors. Buses where EMT has a resistive
branch keep their node voltage; the node capacitance relaxes in R·C (microseconds).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.config import Config, SimulationSpec
from droopdesign.errors import ConfigError
from droopdesign.model import DroopSystem, OperatingPoint
from droopdesign.model.components.droop import DroopLaw
from droopdesign.model.dynamic import (
    GROUND,
    DynamicModel,
    DynamicNetwork,
    LinearNetwork,
    dynamic_network,
    linear_network,
    network_phasors,
)
from droopdesign.names import SETPOINT_AFTER_FILTER
from droopdesign.network import Network, build_network

#: The event kinds that change a set-point P0 or Q0.
SETPOINT_EVENTS = ("p_step_rel", "q_step_rel", "p_step_w", "q_step_var")


def check_algebraic_setpoints(config: Config, scenario: SimulationSpec) -> None:
    """Refuse a run whose droop law has no low-pass (``epll.filter = "epll"``: the E-PLL is the
    filter, the set-points enter after it) under ``[droop] setpoint = "filtered"`` with a
    set-point event: there is no filter ahead of the set-points to pass the step through.

    Raises
    ------
    ConfigError
        Naming ``droop.setpoint``.
    """
    if not SETPOINT_AFTER_FILTER[config.setpoint] and any(
        ev.kind in SETPOINT_EVENTS for ev in scenario.events
    ):
        raise ConfigError(
            "droop.setpoint",
            "'filtered' has no meaning with epll.filter = 'epll' (no low-pass: the E-PLL is the "
            "filter and the set-points enter after it); use setpoint = 'step'",
        )


@dataclass(frozen=True)
class Segment:
    """An interval with constant set-points and network.

    `load_scale` (bus, factor) and `tripped` (line names) are the network events in force,
    `network_event` the index in ``scenario.events`` of the last of them (−1: none).
    """

    t0: float
    t1: float
    p0_w: np.ndarray
    q0_var: np.ndarray
    network: Network
    load_scale: tuple[tuple[str, float], ...] = ()
    tripped: tuple[str, ...] = ()
    network_event: int = -1


def segments(
    config: Config, system: DroopSystem, op: OperatingPoint, scenario: SimulationSpec
) -> list[Segment]:
    """Split the run at the event times; each segment carries its set-points and network."""
    p0, q0 = np.array(op.p0_w), np.array(op.q0_var)
    names = system.network.inverter_names
    scale: dict[str, float] = {}
    tripped: list[str] = []
    net_event = -1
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
            if ev.kind in SETPOINT_EVENTS:
                i = names.index(ev.target)
                arr = p0 if ev.kind.startswith("p_") else q0
                base = (op.p0_w if ev.kind.startswith("p_") else op.q0_var)[i]
                arr[i] += ev.value * abs(base) if ev.kind.endswith("_rel") else ev.value
            elif ev.kind == "load_scale":
                scale[ev.target] = ev.value
                changed, net_event = True, last
            else:
                if ev.target not in tripped:
                    tripped.append(ev.target)
                changed, net_event = True, last
        if changed:
            try:
                net = build_network(config, load_scale=scale, tripped=tripped)
            except ConfigError as exc:
                raise ConfigError(
                    f"simulation.events[{last}]",
                    f"after this event the network cannot be reduced: {exc.rule}",
                ) from None
        out.append(
            Segment(
                t,
                t_next,
                p0.copy(),
                q0.copy(),
                net,
                tuple(scale.items()),
                tuple(tripped),
                net_event,
            )
        )
        t = t_next
    return out


#: A switching map: the state just before a segment's start → the state just after.
Entry = Callable[[np.ndarray], np.ndarray]


def segment_entries(
    law: DroopLaw,
    segs: Sequence[Segment],
    network: Sequence[Entry | None],
    polar: bool = False,
) -> list[Entry | None]:
    """The switching map into every segment of `segs`: the droop law's set-point jump
    (`DroopLaw.enter_setpoints`, where the segment's P0, Q0 differ from the previous
    segment's), then the backend's own map `network` of that segment (None: continuous).

    Parameters
    ----------
    law : DroopLaw
        The run's droop law (numpy) with the set-points its initial state holds (the
        operating point `segments` started from) and its ``setpoint`` form.
    segs : sequence of Segment
    network : sequence of callable or None
        The backend's map of the state at each segment's start (network switching).
    polar : bool
        The droop states are [Δω, |E|, δ] per inverter (EMT) instead of [Δω, e_d, e_q].
    """
    out: list[Entry | None] = []
    p0, q0 = np.asarray(law.p0, float), np.asarray(law.q0, float)
    for seg, net in zip(segs, network, strict=True):
        jump = None
        if not (np.array_equal(seg.p0_w, p0) and np.array_equal(seg.q0_var, q0)):
            moved = replace(law, p0=p0, q0=q0)
            jump = partial(_enter_setpoints, moved, seg.p0_w, seg.q0_var, polar)
        out.append(net if jump is None else (jump if net is None else partial(_then, jump, net)))
        p0, q0 = seg.p0_w, seg.q0_var
    return out


def _enter_setpoints(
    law: DroopLaw, p0: np.ndarray, q0: np.ndarray, polar: bool, x: np.ndarray
) -> np.ndarray:
    return law.enter_setpoints(x, p0, q0, polar)


def _then(first: Entry, second: Entry, x: np.ndarray) -> np.ndarray:
    return second(first(x))


def segment_times(grid: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """The output times in (t0, t1], ending exactly on t1 (an event time need not be on the grid)."""
    tout = grid[(grid > t0 + 1e-12) & (grid <= t1 + 1e-12)]
    if tout.size == 0 or tout[-1] < t1 - 1e-12:
        tout = np.append(tout, t1)
    return tout


def output_grid(scenario: SimulationSpec) -> np.ndarray:
    """The scenario's output times (s): 0, dt, 2·dt, … up to t_end."""
    return np.arange(0.0, scenario.t_end_s + 0.5 * scenario.dt_s, scenario.dt_s)


def event_config(
    config: Config, load_scale: Mapping[str, float] | None = None, tripped: Sequence[str] = ()
) -> Config:
    """`config` after network events: the loads of the buses in `load_scale` scaled (bus name
    → factor, P and Q alike, i.e. the constant admittance y scaled), the lines named in
    `tripped` removed."""
    scale = dict(load_scale or {})
    buses = tuple(
        replace(b, load=b.load.scaled(scale[b.name]))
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
