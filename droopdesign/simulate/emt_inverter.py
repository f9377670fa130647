"""EMT with the averaged converter: the ``emt`` backend at the ``inverter_dynamics`` level.

Every inverter is the real one of the level (`droopdesign.model.components.inverter`): its
droop law (states Δω, E, δ as the ideal-source EMT, `droopdesign.simulate.emt`) sets the d-axis
reference E of the voltage loop; the voltage and current PI loops run in the controller's own
dq frame, at the angle θ = ω*·t + δ, with the component's equations (`InnerLoops.control`); the
averaged converter applies v_i,ph = √(2/3)·Re(v_i·e^{j(θ − ph·2π/3)}) to the LC filter, which is
simulated in abc with the network (the per-phase circuit of `droopdesign.simulate.emt`, its
sources the filter-capacitor voltages v_o,ph, its output currents i_o,ph through the coupling
inductor Lc):

    Lf·di_l,ph/dt = v_i,ph − v_o,ph − rLf·i_l,ph          (Cf + C_bus)·dv_o,ph/dt = i_l,ph − i_o,ph

(C_bus: a pi section's capacitance at the inverter's bus when it has no coupling inductor). The
dq values of an abc set are X = √(2/3)·Σ_ph x_ph·e^{−j(θ − ph·2π/3)} (the tool's line-to-line
rms phasor scale, as the EMT backend's sources: x_ph = √(2/3)·Re(X·e^{j(θ − ph·2π/3)})). P and Q
are the instantaneous three-phase powers at the filter output (v_o, i_o), through the droop
law's low-pass (`droopdesign.model.components.droop`: at a set-point step Δω and E jump by
kp·ΔP0, kv'·ΔQ0 under ``[droop] setpoint = "step"``, the paper's law; the loops' states are
continuous). The run starts at the level's equilibrium (`InverterModel.x0`), the network in
its periodic steady state at ω*; every inverter must have inner loops.

State vector: [Δω, E, δ] per inverter, the network z for phase a, b, c (as EMT), then per
inverter [φ_d, φ_q, γ_d, γ_q (own frame), i_l,a, i_l,b, i_l,c, v_o,a, v_o,b, v_o,c].
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import casadi as ca
import numpy as np

from droopdesign import names
from droopdesign.config import Config, SimulationSpec
from droopdesign.errors import ConfigError
from droopdesign.model import DroopSystem, OperatingPoint
from droopdesign.model.components.droop import DroopLaw
from droopdesign.model.components.inverter import N_INNER, InnerLoops
from droopdesign.model.components.registry import component_class
from droopdesign.model.inverter_level import InverterModel, build_inverter_model
from droopdesign.network import expand_coupling
from droopdesign.simulate.emt import (
    PHASE_SHIFT,
    SQ2,
    SQ3,
    SQ23,
    STIFF_RAD_S,
    EmtNetwork,
    EmtSimulator,
    _emt_network,
    _inst_q,
    _reinit,
    _topology,
)
from droopdesign.simulate.integrate import (
    CasadiRhs,
    Problem,
    SegmentModel,
    Trajectory,
    content_digest,
    integrate,
)
from droopdesign.simulate.result import SimulationResult
from droopdesign.simulate.schedule import Segment, segment_entries, segments

#: States per inverter after the network: φ (2), γ (2), i_l (3 phases), v_o (3 phases).
N_EMT_INNER = 10


@dataclass(frozen=True)
class _Model:
    """Constants of one run (`n`, `n_z` as `droopdesign.simulate.emt`'s, for `_reinit`)."""

    n: int
    n_z: int
    omega_star: float
    law: DroopLaw  # numpy parameters; p0, q0 replaced per segment
    loops: InnerLoops
    c_total: np.ndarray  # (n,) Cf + the bus capacitance at the source (F)

    @property
    def n_x(self) -> int:
        return 3 * self.n + 3 * self.n_z + N_EMT_INNER * self.n


def _park(x: np.ndarray, cs: np.ndarray, sn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(d, q) of abc arrays (..., 3) at the angles whose cos, sin are `cs`, `sn`."""
    return SQ23 * np.sum(x * cs, axis=-1), -SQ23 * np.sum(x * sn, axis=-1)


def _np_eval(
    mdl: _Model, net: EmtNetwork, t: np.ndarray, x: np.ndarray, par: np.ndarray
) -> dict[str, np.ndarray]:
    """dx/dt and signals (numpy), vectorized over the rows of `x` (N, n_x) at `t` (N,)."""
    n, nz = mdl.n, mdl.n_z
    dw, e, dl = x[:, 0 : 3 * n : 3], x[:, 1 : 3 * n : 3], x[:, 2 : 3 * n : 3]
    z = x[:, 3 * n : 3 * n + 3 * nz].reshape(-1, 3, nz).transpose(0, 2, 1)
    inner = x[:, 3 * n + 3 * nz :].reshape(-1, n, N_EMT_INNER)
    il, vo = inner[:, :, 4:7], inner[:, :, 7:10]
    th = mdl.omega_star * t[:, None, None] + dl[:, :, None] - PHASE_SHIFT
    cs, sn = np.cos(th), np.sin(th)
    io = net.c @ z + net.d @ vo
    iod, ioq = _park(io, cs, sn)
    ild, ilq = _park(il, cs, sn)
    vod, voq = _park(vo, cs, sn)
    lp = mdl.loops
    vref = lp.reference(e, 0.0, iod, ioq)
    s = (inner[:, :, 0], inner[:, :, 1], inner[:, :, 2], inner[:, :, 3], ild, ilq, vod, voq)
    dpd, dpq, dgd, dgq, vid, viq = lp.control(vref, (iod, ioq), s)
    vi = SQ23 * (vid[:, :, None] * cs - viq[:, :, None] * sn)
    dil = (vi - vo - lp.rlf[:, None] * il) / lp.lf[:, None]
    dvo = (il - io) / mdl.c_total[:, None]
    p, q = np.sum(vo * io, axis=-1), _inst_q(vo, io)
    law = replace(mdl.law, p0=par[:, :n], q0=par[:, n:])
    out = np.empty_like(x)
    out[:, 0 : 3 * n : 3] = law.frequency_rate(dw, p)
    out[:, 1 : 3 * n : 3] = law.magnitude_rate(e, q)
    out[:, 2 : 3 * n : 3] = dw
    dz = net.a @ z + net.b @ vo
    out[:, 3 * n : 3 * n + 3 * nz] = dz.transpose(0, 2, 1).reshape(-1, 3 * nz)
    rates = np.concatenate([np.stack([dpd, dpq, dgd, dgq], axis=-1), dil, dvo], axis=-1)
    out[:, 3 * n + 3 * nz :] = rates.reshape(-1, n * N_EMT_INNER)
    i_load = net.hz @ z + net.hu @ vo + net.hd @ dvo
    v_bus = net.ez @ z + net.eu @ vo
    return {"dx": out, "p": p, "q": q, "v": np.hypot(vod, voq), "v_bus": v_bus, "i_load": i_load}


def _casadi_rhs(mdl: _Model, net: EmtNetwork) -> CasadiRhs:
    """dx/dt(t, x, p) as casadi SX, p = [P0 (W); Q0 (var)]: the same equations as `_np_eval`,
    the controller from the component on SX."""
    n, nz = mdl.n, mdl.n_z
    t, x, par = ca.SX.sym("t"), ca.SX.sym("x", mdl.n_x), ca.SX.sym("p", 2 * n)
    dw, e, dl = x[0 : 3 * n : 3], x[1 : 3 * n : 3], x[2 : 3 * n : 3]
    z = ca.reshape(x[3 * n : 3 * n + 3 * nz], nz, 3)
    inner = ca.reshape(x[3 * n + 3 * nz :], N_EMT_INNER, n).T  # (n, 10)
    il, vo = inner[:, 4:7], inner[:, 7:10]
    th = [mdl.omega_star * t + dl - float(s) for s in PHASE_SHIFT]
    cs, sn = ca.horzcat(*[ca.cos(a) for a in th]), ca.horzcat(*[ca.sin(a) for a in th])
    io = ca.mtimes(ca.DM(net.c), z) + ca.mtimes(ca.DM(net.d), vo)

    def park(v: ca.SX) -> tuple[ca.SX, ca.SX]:
        return SQ23 * ca.sum2(v * cs), -SQ23 * ca.sum2(v * sn)

    (iod, ioq), (ild, ilq), (vod, voq) = park(io), park(il), park(vo)
    fields = ("lf", "rlf", "cf", "kpv", "kiv", "kpc", "kic", "ff", "rv", "xv")
    lp = replace(mdl.loops, **{f: ca.DM(np.asarray(getattr(mdl.loops, f))) for f in fields})
    vref = lp.reference(e, 0.0, iod, ioq)
    s = (inner[:, 0], inner[:, 1], inner[:, 2], inner[:, 3], ild, ilq, vod, voq)
    dpd, dpq, dgd, dgq, vid, viq = lp.control(vref, (iod, ioq), s)
    vi = SQ23 * (ca.repmat(vid, 1, 3) * cs - ca.repmat(viq, 1, 3) * sn)
    dil = (vi - vo - ca.repmat(lp.rlf, 1, 3) * il) / ca.repmat(lp.lf, 1, 3)
    dvo = (il - io) / ca.repmat(ca.DM(mdl.c_total), 1, 3)
    p = ca.sum2(vo * io)
    q = sum((vo[:, (k + 1) % 3] - vo[:, (k + 2) % 3]) * io[:, k] for k in range(3)) / SQ3
    m = mdl.law
    law = DroopLaw(*(ca.DM(np.asarray(v, float)) for v in (m.kp, m.kv_ll, m.wf, m.omega_offset)),
                   par[:n], par[n:], ca.DM(np.asarray(m.e0, float)))  # fmt: skip
    droop = ca.horzcat(law.frequency_rate(dw, p), law.magnitude_rate(e, q), dw)
    dz = ca.mtimes(ca.DM(net.a), z) + ca.mtimes(ca.DM(net.b), vo)
    rates = ca.horzcat(dpd, dpq, dgd, dgq, dil, dvo)  # (n, 10)
    ode = ca.vertcat(
        ca.reshape(droop.T, 3 * n, 1), ca.reshape(dz, 3 * nz, 1), ca.reshape(rates.T, -1, 1)
    )
    return CasadiRhs(x, par, ode, t)


def _run_model(
    config: Config, system: DroopSystem, model: InverterModel, topo: Any, net0: EmtNetwork
) -> _Model:
    if model.loops.size != system.n:
        raise ConfigError(
            "simulation.backend",
            "emt at inverter_dynamics needs [inverters.filter] and [inverters.control] at every "
            "inverter (an ideal source there: use fidelity = 'dynamic_network')",
        )
    op, g = model.op, system.gains
    law = DroopLaw(
        kp=np.asarray(g.kp, float),
        kv_ll=np.asarray(g.kv, float) / system.basis_scale,
        wf=np.asarray(g.wf, float),
        omega_offset=op.omega_rad_s - np.asarray(op.omega0, float),
        p0=op.p0_w,
        q0=op.q0_var,
        e0=np.asarray(op.e0_ll_v, float),
    )
    return _Model(
        n=system.n,
        n_z=topo.n_z,
        omega_star=float(op.omega_rad_s),
        law=law,
        loops=model.loops,
        c_total=np.asarray(model.loops.cf) + np.asarray(net0.c_src),
    )


def initial_state(mdl: _Model, net: EmtNetwork, model: InverterModel) -> np.ndarray:
    """The level's equilibrium as an EMT state: the network in periodic steady state at ω*
    driven by the capacitor voltages, the loop integrators turned into each controller's frame."""
    n, nn = mdl.n, model.n_network
    x0 = np.asarray(model.x0)
    inner = x0[3 * n + nn :].reshape(n, N_INNER)
    c = inner[:, 0::2] + 1j * inner[:, 1::2]  # φ, γ, i_l, v_o (common frame)
    e = np.asarray(model.op.e)
    own = np.exp(-1j * np.angle(e))
    zph, _ = net.steady_state(mdl.omega_star, c[:, 3] / SQ3)
    x = np.empty(mdl.n_x)
    x[0 : 3 * n : 3], x[1 : 3 * n : 3], x[2 : 3 * n : 3] = 0.0, np.abs(e), np.angle(e)
    z = SQ2 * np.real(zph[:, None] * np.exp(-1j * PHASE_SHIFT)[None, :])
    x[3 * n : 3 * n + 3 * mdl.n_z] = z.T.reshape(-1)
    abc = SQ23 * np.real(c[:, 2:4, None] * np.exp(-1j * PHASE_SHIFT)[None, None, :])
    rows = np.concatenate(
        [np.stack([(c[:, 0] * own).real, (c[:, 0] * own).imag,
                   (c[:, 1] * own).real, (c[:, 1] * own).imag], axis=1),
         abc[:, 0], abc[:, 1]], axis=1,
    )  # fmt: skip
    x[3 * n + 3 * mdl.n_z :] = rows.reshape(-1)
    return x


def emt_inverter_problem(
    config: Config,
    system: DroopSystem,
    op: OperatingPoint,
    scenario: SimulationSpec,
    initial: np.ndarray | None = None,
) -> Problem:
    """The EMT run of `scenario` with the averaged converter, from the ``inverter_dynamics``
    equilibrium (`op` is not used; set-point steps are relative to that level's set-points).

    Raises
    ------
    ConfigError
        An inverter without inner loops, or a circuit the EMT model cannot represent.
    ValueError
        For an `initial` state of the wrong shape.
    """
    if component_class("outer", config.droop_law).polar_states:
        raise ConfigError(
            "droop.law",
            f"{config.droop_law!r} is not simulated with the averaged converter yet (EMT with "
            "inner loops keeps the paper's droop law); simulate it at an ideal-source level",
        )
    model = build_inverter_model(config, system)
    config = expand_coupling(config)
    topo = _topology(config, system)
    w_nom = config.system.omega_rad_s
    net0 = _emt_network(config, topo, np.asarray(system.network.load_admittance), set(), w_nom)
    mdl = _run_model(config, system, model, topo, net0)
    x = initial_state(mdl, net0, model) if initial is None else np.array(initial, float)
    if x.shape != (mdl.n_x,):
        raise ValueError(f"initial_state must have shape ({mdl.n_x},), got {x.shape}")
    segs = segments(config, system, model.op, scenario)
    nets: list[EmtNetwork] = []
    for k, seg in enumerate(segs):
        same = k > 0 and seg.network is segs[k - 1].network
        load_y = np.asarray(seg.network.load_admittance)
        nets.append(
            nets[-1] if same else _emt_network(config, topo, load_y, set(seg.tripped), w_nom)
        )
    key = content_digest("emt_inv", mdl)
    models = [_segment_model(mdl, net, seg, key) for seg, net in zip(segs, nets, strict=True)]
    law = replace(mdl.law, setpoint=config.setpoint)
    entries = segment_entries(law, segs, [m.enter for m in models], polar=True)
    models = [replace(m, enter=e) for m, e in zip(models, entries, strict=True)]
    return Problem(
        name="emt_inv",
        segments=segs,
        models=models,
        x0=x,
        n=system.n,
        polar=True,
        v_nom_v=system.network.voltage_v,
        omega_nom=w_nom,
        outputs=partial(_outputs, config, system, mdl, segs, nets, topo),
        cvodes_piece_s=float("inf"),
    )


def _segment_model(mdl: _Model, net: EmtNetwork, seg: Segment, key: bytes) -> SegmentModel:
    par = np.concatenate([seg.p0_w, seg.q0_var])
    fast = float(np.max(np.abs(mdl.loops.kpc / mdl.loops.lf)))
    stiff = fast > STIFF_RAD_S or bool(
        net.a.size and np.max(np.abs(np.linalg.eigvals(net.a))) > STIFF_RAD_S
    )
    return SegmentModel(
        key=key + content_digest(net),
        casadi=partial(_casadi_rhs, mdl, net),
        numpy=partial(_numpy_rhs, mdl, net, par[None, :]),
        params=par,
        enter=partial(_reinit, mdl, net),
        stiff=stiff,
    )


def _numpy_rhs(
    mdl: _Model, net: EmtNetwork, par: np.ndarray, t: float, y: np.ndarray
) -> np.ndarray:
    return _np_eval(mdl, net, np.array([t]), y[None, :], par)["dx"][0]


def _outputs(
    config: Config,
    system: DroopSystem,
    mdl: _Model,
    segs: list[Segment],
    nets: list[EmtNetwork],
    topo: Any,
    run: Trajectory,
) -> dict[str, np.ndarray]:
    """``<inverter>.f_hz``, ``.v_ll_v`` (the droop E), ``.vo_ll_v`` (|v_o|), ``.p_w``, ``.q_var``
    (at the filter output) and ``load@<bus>.p_w``, ``.q_var``."""
    n, t, states = mdl.n, run.t_s, np.asarray(run.states)
    res = {k: np.empty((t.size, n)) for k in ("p", "q", "v")}
    nl = len(topo.load_bus)
    pl, ql = np.empty((t.size, nl)), np.empty((t.size, nl))
    for k, (seg, net) in enumerate(zip(segs, nets, strict=True)):
        rows = run.segment == k
        if not rows.any():
            continue
        par = np.broadcast_to(np.concatenate([seg.p0_w, seg.q0_var]), (int(rows.sum()), 2 * n))
        with np.errstate(all="ignore"):
            ev = _np_eval(mdl, net, t[rows], states[rows], par)
        for key in res:
            res[key][rows] = ev[key]
        v = ev["v_bus"][:, list(topo.load_bus), :]
        pl[rows], ql[rows] = np.sum(v * ev["i_load"], axis=-1), _inst_q(v, ev["i_load"])
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(system.network.inverter_names):
        out[f"{name}.f_hz"] = (states[:, 3 * i] + mdl.omega_star) / (2 * np.pi)
        out[f"{name}.v_ll_v"] = states[:, 3 * i + 1].copy()
        out[f"{name}.vo_ll_v"] = res["v"][:, i]
        out[f"{name}.p_w"] = res["p"][:, i]
        out[f"{name}.q_var"] = res["q"][:, i]
    for j, k in enumerate(topo.load_bus):
        bus = config.buses[k].name
        out[f"load@{bus}.p_w"], out[f"load@{bus}.q_var"] = pl[:, j], ql[:, j]
    return out


def uses_inner_loops(config: Config, scenario: SimulationSpec) -> bool:
    """An EMT run of `scenario` is this module's: its level models inner loops and the
    config's inverters have them."""
    return names.level_info(scenario.fidelity).inner_loops and any(
        inv.has_inner_loops for inv in config.inverters
    )


class EmtInverterSimulator(EmtSimulator):
    """The ``emt`` backend (`droopdesign.simulate.base.REGISTRY`): a run at a level with inner
    loops of a config whose inverters have them uses the averaged converter (this module),
    judged on that level; every other run is `EmtSimulator`'s."""

    def run(
        self,
        config: Config,
        system: DroopSystem,
        op: OperatingPoint,
        scenario: SimulationSpec,
        initial_state: np.ndarray | None = None,
    ) -> SimulationResult:
        """Simulate `scenario` (see `EmtSimulator.run` and `emt_inverter_problem`)."""
        if not uses_inner_loops(config, scenario):
            return super().run(config, system, op, scenario, initial_state)
        problem = emt_inverter_problem(config, system, op, scenario, initial_state)
        run = integrate(problem, scenario, self.solver, self.cache)
        return SimulationResult(
            backend=f"{self.name}/{self.solver}",
            level=scenario.fidelity,
            status=run.status,
            t_s=run.t_s,
            outputs=problem.outputs(run),
            states=run.states,
            message=run.message,
            solver_steps=run.steps,
        )
