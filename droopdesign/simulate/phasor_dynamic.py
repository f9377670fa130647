"""The ``dynamic_network`` level's phasor model: the nonlinear model of the dynamic A (R-L
branch currents and node voltages as states, `droopdesign.model.dynamic`), and the run of a
level with network dynamics (`level_problem`, also the E-PLL level's, `phasor_epll`).

In the frame rotating at the initial equilibrium frequency ω*, the branch equations
L·di/dt = Δv − (R + j·ω*·L)·i are the exact dynamic-phasor form of the R-L circuit, so this
model follows the three-phase EMT run (low-pass measurement) through transients and frequency
changes. It starts at its own equilibrium (`DynamicModel.x0`); the frame stays at that ω*
for the whole run (after an event the states rotate at the new frequency's offset).

The droop law is `droopdesign.model.components.droop.DroopLaw`'s, ω = ω0 − kp·(P_m − P0) with
P_m the low-pass of P. Events: set-point steps change P0, Q0 between segments (under
``[droop] setpoint = "step"``, the paper's law, Δω and |E| jump by kp·ΔP0 and kv'·ΔQ0 at the
switching; under ``"filtered"`` they are continuous); load steps and line trips switch the
network with the EMT backend's treatment of the state (`droopdesign.simulate.schedule`:
`segment_network`, `event_jump`, `segment_entries`). Two independent right-hand sides: ``cvodes`` integrates the
casadi SX expression (`casadi_dynamic_rhs`), ``scipy`` the numpy `DynamicModel.rhs` (DOP853,
Radau when the network is stiff, `STIFF_RAD_S`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from functools import partial
from typing import Any

import casadi as ca
import numpy as np

from droopdesign.config import Config, SimulationSpec
from droopdesign.model import DroopSystem, OperatingPoint
from droopdesign.model.components.droop import DroopLaw, droop_law
from droopdesign.model.dynamic import (
    GROUND,
    DynamicModel,
    build_dynamic_model,
    realify,
    state_to_z,
)
from droopdesign.simulate.integrate import (
    MX_MIN_INVERTERS,
    CasadiRhs,
    Problem,
    SegmentModel,
    Trajectory,
    content_digest,
)
from droopdesign.simulate.schedule import (
    Segment,
    SegmentNetwork,
    event_jump,
    network_schedule,
    segment_entries,
    segments,
)

#: Spectral radius of A (1/s) above which the scipy path uses an implicit method.
STIFF_RAD_S = 2e4


def dynamic_problem(
    config: Config,
    system: DroopSystem,
    op: OperatingPoint,
    scenario: SimulationSpec,
    initial_state: np.ndarray | None = None,
) -> Problem:
    """The ``dynamic_network`` run of `scenario` from the level's own equilibrium (`op` is
    not used: set-point steps are taken relative to this level's equilibrium set-points), or
    from `initial_state` (the model's state vector)."""
    dm = build_dynamic_model(config, system, node_capacitance_f=config.model.node_capacitance_f)
    return level_problem(
        config, system, dm, dm, scenario, initial_state, casadi_dynamic_rhs, _outputs, "phasor_dyn"
    )


def level_problem(
    config: Config,
    system: DroopSystem,
    model: Any,
    base: DynamicModel,
    scenario: SimulationSpec,
    initial_state: np.ndarray | None,
    casadi_rhs: Callable[[Any], tuple[ca.SX, ca.SX, ca.SX]],
    outputs: Callable[[Any, list[SegmentNetwork], Trajectory], dict[str, np.ndarray]],
    name: str,
    droop_states: bool = True,
) -> Problem:
    """The run of a level with network dynamics through the scenario's events.

    Parameters
    ----------
    config, system
        The config and its system.
    model : DynamicModel or EpllModel
        The level's initial model (``x0``, ``rhs(x)``, ``state_matrix()``, ``system``, ``op``).
    base : DynamicModel
        Its dynamic-network part (`model` itself, or ``EpllModel.base``): the state layout of
        the network switching.
    scenario : SimulationSpec
    initial_state : ndarray, optional
        The state at t = 0 (default ``model.x0``).
    casadi_rhs : callable
        Model → (x, p, dx/dt) as casadi SX, p = [P0 (n); Q0 (n)].
    outputs : callable
        (model, networks of the segments, trajectory) → named outputs.
    name : str
        Name of the casadi integrators.
    droop_states : bool
        The state starts with the droop states [Δω, e_d, e_q] per inverter, which a set-point
        step moves (`segment_entries`); False for a model whose droop law is algebraic (the
        E-PLL-filter chain: its set-points enter after the E-PLL by construction).

    Raises
    ------
    ConfigError
        For a post-event network the dynamic level cannot model, naming the event.
    ValueError
        For an `initial_state` of the wrong shape.
    """
    segs = segments(config, system, model.op, scenario)
    initial, nets = network_schedule(config, base, segs, config.model.node_capacitance_f)
    x0 = np.asarray(model.x0 if initial_state is None else initial_state, float)
    if x0.shape != model.x0.shape:
        raise ValueError(f"initial_state must have shape {model.x0.shape}, got {x0.shape}")
    models = _segment_models(model, segs, initial, nets, casadi_rhs, name)
    if droop_states:
        law = droop_law(model.system, model.op, config.setpoint)
        entries = segment_entries(law, segs, [m.enter for m in models])
        models = [replace(m, enter=e) for m, e in zip(models, entries, strict=True)]
    return Problem(
        name=name,
        segments=segs,
        models=models,
        x0=x0,
        n=system.n,
        polar=False,
        v_nom_v=system.network.voltage_v,
        omega_nom=config.system.omega_rad_s,
        outputs=partial(outputs, model, nets),
    )


def _segment_models(
    model: Any,
    segs: list[Segment],
    initial: SegmentNetwork,
    nets: list[SegmentNetwork],
    casadi_rhs: Callable[[Any], tuple[ca.SX, ca.SX, ca.SX]],
    name: str,
) -> list[SegmentModel]:
    """`model` on every segment's network with its set-points; a switching of the network
    into a segment is `event_jump`."""
    # an explicit method for non-stiff networks; load-only buses with small node capacitance
    # make the network stiff (fast node-branch modes), for which scipy gets Radau
    stiff = _spectral_radius(model, nets) >= STIFF_RAD_S
    model_key = content_digest(name, model)
    net_keys = {id(net): content_digest(net.linear) for net in nets}
    models, prev = [], initial
    for seg, net in zip(segs, nets, strict=True):
        seg_model = with_network(model, net, seg)
        models.append(
            SegmentModel(
                key=model_key + net_keys[id(net)],
                casadi=partial(_as_casadi_rhs, casadi_rhs, seg_model),
                numpy=partial(_numpy_rhs, seg_model),
                params=np.concatenate([seg.p0_w, seg.q0_var]),
                enter=None if net is prev else partial(event_jump, prev, net, n=model.system.n),
                stiff=stiff,
            )
        )
        prev = net
    return models


def _as_casadi_rhs(casadi_rhs: Callable[[Any], tuple], model: Any) -> CasadiRhs:
    return CasadiRhs(*casadi_rhs(model))


def _numpy_rhs(model: Any, _t: float, x: np.ndarray) -> np.ndarray:
    return model.rhs(x)


def _outputs(dm: DynamicModel, nets: list[SegmentNetwork], run: Trajectory) -> dict:
    return dynamic_outputs(dm, run.states, nets, run.segment)


def _z_map(dm: DynamicModel) -> np.ndarray:
    return state_to_z(dm.system.n, dm.x0.size)


def casadi_dynamic_rhs(dm: DynamicModel) -> tuple[ca.SX, ca.SX, ca.SX]:
    """(x, p, dx/dt) of the dynamic model as casadi SX (MX from
    `droopdesign.simulate.integrate.MX_MIN_INVERTERS` inverters on: the dense network
    products kept as matrix products), p = [P0 (n); Q0 (n)]."""
    n, m = dm.system.n, dm.x0.size
    sym = ca.MX if n >= MX_MIN_INVERTERS else ca.SX
    x = sym.sym("x", m)
    par = sym.sym("p", 2 * n)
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
    law = DroopLaw(
        kp=ca.DM(g.kp),
        kv_ll=ca.DM(g.kv / dm.system.basis_scale),
        wf=ca.DM(g.wf),
        omega_offset=ca.DM(op.omega_rad_s - op.omega0),
        p0=par[:n],
        q0=par[n:],
        e0=ca.DM(op.e0_ll_v),
    )
    ddw, ded, deq = law.cartesian_rates(dw, ed, eq, p_m, q_m)
    return ca.reshape(ca.horzcat(ddw, ded, deq).T, 3 * n, 1)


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
