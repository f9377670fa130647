"""The ``phasor`` backend at the ``inverter_dynamics`` fidelity: the nonlinear model of the
level's A (`droopdesign.model.inverter_level`), the dynamic network with every inverter's
inner voltage and current loops and LC filter (`droopdesign.model.components.inverter`).

The run starts at the level's own equilibrium (`InverterModel.x0`, the loops settled on the
droop reference) in the frame rotating at its ω*. Events as at ``dynamic_network``
(`droopdesign.simulate.schedule`): set-point steps change P0, Q0 (the droop states jump by
kp·ΔP0, kv'·ΔQ0 under ``[droop] setpoint = "step"``, the paper's law; the loops' states are
continuous and follow the jumped reference); load steps and line trips
switch the network, each inverter with inner loops still measured at its filter capacitor, the
branch currents jumping as the EMT backend's (`event_jump`, on the network seen from the
capacitor voltages); the loop and filter states are continuous. Two independent right-hand
sides: ``cvodes`` integrates the casadi SX expression `casadi_inverter_rhs` (the component's
equations on SX), ``scipy`` the numpy `InverterModel.rhs`.

Outputs: those of the ``dynamic_network`` level (`dynamic_outputs`) with each inverter with
inner loops seen at its filter output: ``.p_w``, ``.q_var`` are v_o·conj(i_o), what its droop
law measures; ``<inverter>.v_ll_v`` is its droop voltage |e| (the loops' reference, as the
ideal source's) and ``.vo_ll_v`` the capacitor voltage |v_o|.
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial

import casadi as ca
import numpy as np

from droopdesign.config import Config, SimulationSpec
from droopdesign.model import DroopSystem, OperatingPoint
from droopdesign.model.components.droop import droop_law
from droopdesign.model.components.inverter import N_INNER
from droopdesign.model.dynamic import DynamicModel, realify
from droopdesign.model.inverter_level import (
    InverterModel,
    build_inverter_model,
    source_map,
)
from droopdesign.simulate.integrate import (
    CasadiRhs,
    Problem,
    SegmentModel,
    Trajectory,
    content_digest,
)
from droopdesign.simulate.phasor_dynamic import STIFF_RAD_S, casadi_droop_rhs, dynamic_outputs
from droopdesign.simulate.schedule import (
    SegmentNetwork,
    event_jump,
    network_schedule,
    segment_entries,
    segments,
)


def casadi_inverter_rhs(model: InverterModel) -> tuple[ca.SX, ca.SX, ca.SX]:
    """(x, p, dx/dt) of the level as casadi SX, p = [P0 (n); Q0 (n)]: the same equations as
    `InverterModel.rhs`, the inner rows from the component (`InnerLoops.rates`) on SX."""
    n, m, nn, lp = model.system.n, model.x0.size, model.n_network, model.loops
    x = ca.SX.sym("x", m)
    par = ca.SX.sym("p", 2 * n)
    kz = source_map(n, nn, lp, m)
    cur = ca.mtimes(ca.DM(realify(model.linear.h) @ kz), x)
    vm = ca.mtimes(ca.DM(realify(model.linear.m) @ kz), x)
    i_d, i_q, v_d, v_q = cur[0::2], cur[1::2], vm[0::2], vm[1::2]
    droop = casadi_droop_rhs(model, x, v_d * i_d + v_q * i_q, v_q * i_d - v_d * i_q, par)
    net = ca.mtimes(ca.DM(realify(model.linear.f) @ kz), x)
    if not lp.size:
        return x, par, ca.vertcat(droop, net)
    r = [int(k) for k in lp.index]
    dm_loops = replace(
        lp,
        **{
            f: ca.DM(np.asarray(getattr(lp, f), float))
            for f in ("lf", "rlf", "cf", "kpv", "kiv", "kpc", "kic", "ff", "rv", "xv")
        },
    )
    base = 3 * n + nn
    s = tuple(ca.vertcat(*[x[base + N_INNER * j + k] for j in range(lp.size)]) for k in range(8))
    io_d = ca.vertcat(*[cur[2 * k] for k in r])
    io_q = ca.vertcat(*[cur[2 * k + 1] for k in r])
    e_d = ca.vertcat(*[x[3 * k + 1] for k in r])
    e_q = ca.vertcat(*[x[3 * k + 2] for k in r])
    dw = ca.vertcat(*[x[3 * k] for k in r])
    vref = dm_loops.reference(e_d, e_q, io_d, io_q)
    rates = dm_loops.rates(dw, model.omega, vref, (io_d, io_q), s)
    inner = ca.reshape(ca.horzcat(*rates).T, N_INNER * lp.size, 1)
    return x, par, ca.vertcat(droop, net, inner)


def with_segment(
    model: InverterModel, net: SegmentNetwork, p0: np.ndarray, q0: np.ndarray
) -> InverterModel:
    """`model` on a segment's network (its inverters with inner loops measured at their
    capacitor, as the level) with set-points P0, Q0."""
    m = np.array(net.linear.m)
    k = np.asarray(model.loops.index, int)
    m[k] = 0.0
    m[k, k] = 1.0
    op = replace(model.op, p0_w=p0, q0_var=q0)
    return replace(model, linear=replace(net.linear, m=m), op=op)


def _jump(model: InverterModel, before: SegmentNetwork, after: SegmentNetwork, x: np.ndarray):
    """`event_jump` on the network seen from the sources (v_o at an inverter with loops)."""
    n, nn = model.system.n, model.n_network
    y = np.array(x, float)
    inner = y[3 * n + nn :].reshape(-1, N_INNER)
    k = np.asarray(model.loops.index, int)
    y[3 * k + 1], y[3 * k + 2] = inner[:, 6], inner[:, 7]
    jumped = event_jump(before, after, y[: 3 * n + nn], n=n)
    out = np.array(x, float)
    out[3 * n : 3 * n + nn] = jumped[3 * n :]
    return out


def _numpy_rhs(model: InverterModel, _t: float, x: np.ndarray) -> np.ndarray:
    return model.rhs(x)


def _as_casadi(model: InverterModel) -> CasadiRhs:
    return CasadiRhs(*casadi_inverter_rhs(model))


def inverter_problem(
    config: Config,
    system: DroopSystem,
    op: OperatingPoint,
    scenario: SimulationSpec,
    initial_state: np.ndarray | None = None,
) -> Problem:
    """The ``inverter_dynamics`` run of `scenario` from the level's own equilibrium (`op` is
    not used: set-point steps are relative to this level's set-points), or from
    `initial_state` (the model's state vector).

    Raises
    ------
    ConfigError
        For a post-event network the dynamic level cannot model, naming the event.
    ValueError
        For an `initial_state` of the wrong shape.
    """
    model = build_inverter_model(config, system, config.model.node_capacitance_f)
    segs = segments(config, system, model.op, scenario)
    initial, nets = network_schedule(config, model, segs, config.model.node_capacitance_f)
    x0 = np.asarray(model.x0 if initial_state is None else initial_state, float)
    if x0.shape != model.x0.shape:
        raise ValueError(f"initial_state must have shape {model.x0.shape}, got {x0.shape}")
    stiff = float(np.max(np.abs(np.linalg.eigvals(model.state_matrix())))) >= STIFF_RAD_S
    key = content_digest("phasor_inv", model)
    law = droop_law(model.system, model.op, config.setpoint)
    jumps = [None if net is prev else partial(_jump, model, prev, net)
             for prev, net in zip([initial, *nets[:-1]], nets, strict=True)]  # fmt: skip
    entries = segment_entries(law, segs, jumps)
    models = []
    for seg, net, enter in zip(segs, nets, entries, strict=True):
        seg_model = with_segment(model, net, seg.p0_w, seg.q0_var)
        models.append(
            SegmentModel(
                key=key + content_digest(net.linear),
                casadi=partial(_as_casadi, seg_model),
                numpy=partial(_numpy_rhs, seg_model),
                params=np.concatenate([seg.p0_w, seg.q0_var]),
                enter=enter,
                stiff=stiff,
            )
        )
    return Problem(
        name="phasor_inv",
        segments=segs,
        models=models,
        x0=x0,
        n=system.n,
        polar=False,
        v_nom_v=system.network.voltage_v,
        omega_nom=config.system.omega_rad_s,
        outputs=partial(inverter_outputs, model, nets),
    )


def inverter_outputs(
    model: InverterModel, nets: list[SegmentNetwork], run: Trajectory
) -> dict[str, np.ndarray]:
    """The run's named outputs (module docstring)."""
    n, nn = model.system.n, model.n_network
    states = np.array(run.states[:, : 3 * n + nn], float)
    k = np.asarray(model.loops.index, int)
    if k.size:
        inner = np.asarray(run.states)[:, 3 * n + nn :].reshape(states.shape[0], -1, N_INNER)
        states[:, 3 * k + 1], states[:, 3 * k + 2] = inner[:, :, 6], inner[:, :, 7]
    seen = [
        replace(net, linear=with_segment(model, net, model.op.p0_w, model.op.q0_var).linear)
        for net in nets
    ]
    view = DynamicModel(
        network=model.network,
        linear=model.linear,
        system=model.system,
        op=model.op,
        x0=np.asarray(model.x0)[: 3 * n + nn],
        parts=model.parts,
        state_names=model.state_names[: 3 * n + nn],
    )
    out = dynamic_outputs(view, states, seen, run.segment)
    x = np.asarray(run.states)
    for i, name in enumerate(model.system.network.inverter_names):
        out[f"{name}.vo_ll_v"] = out[f"{name}.v_ll_v"]
        out[f"{name}.v_ll_v"] = np.hypot(x[:, 3 * i + 1], x[:, 3 * i + 2])
    return out
