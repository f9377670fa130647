"""The ``inverter_dynamics`` level: the dynamic network with the real inverters in it.

Every inverter that gives ``[inverters.filter]`` and ``[inverters.control]`` is the inverter of
Pogaku et al. (2007): its droop law sets the reference e of a voltage PI loop with current
feed-forward (and optional virtual impedance), which drives a current PI loop, which drives the
averaged converter into an LC filter (`droopdesign.model.components.inverter`). The filter
capacitor is the inverter's source node in the network of the ``dynamic_network`` level
(`droopdesign.model.dynamic`): its coupling impedance is the output inductor Lc, rLc, and P, Q
are measured where Pogaku measures them, at the filter output (v_o·conj(i_o)), through the
droop law's low-pass; the ideal-source levels measure at the same point, their source E
(`droopdesign.network.coupling`). An inverter without these tables stays the ideal source of
the ``dynamic_network`` level (behind a coupling impedance, measured at its PCC). Without any,
this level is that level.

State vector: [Δω, e_d, e_q] per inverter (e: the droop law's voltage, the loop reference),
the network states of `droopdesign.model.dynamic` (the output currents i_o among them), then
per inverter with inner loops [φ_d, φ_q, γ_d, γ_q, i_ld, i_lq, v_od, v_oq].

The equilibrium: the loops settle on the droop reference (v_o = e − Zv·i_o), so it is the
droop power flow at ω* of the network seen from e (a virtual node behind Zv = Rv + j·ωn·Lv
where there is a virtual impedance), measured at the capacitor nodes; the loop states follow
from `InnerLoops.equilibrium`. A is affine in (wf, kp·wf, kv·wf) as every level: the gains
scale the droop rows only; the network rows are the network's linear operator and the inner
rows the component's own equations evaluated on the unit vectors (they are linear but for the
j·Δω rotation of the integrators, whose column is added at the equilibrium).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.config import Config
from droopdesign.errors import OperatingPointError
from droopdesign.model.components.droop import droop_law, droop_linear_parts, power_linearization
from droopdesign.model.components.inverter import (
    N_INNER,
    InnerLoops,
    inner_loops,
    inner_state_names,
)
from droopdesign.model.dynamic import (
    DynamicModel,
    DynamicNetwork,
    LinearNetwork,
    branch_phasors,
    dynamic_network,
    linear_network,
    realify,
)
from droopdesign.model.operating_point import OperatingPoint, operating_point
from droopdesign.model.state_matrix import AffineStateMatrix
from droopdesign.model.system import DroopSystem, Gains
from droopdesign.network import reduce_network


@dataclass(frozen=True)
class InverterModel:
    """The ``inverter_dynamics`` model at its equilibrium (the `LevelModel` attributes).

    Attributes
    ----------
    network : DynamicNetwork
        The dynamic network, each inverter with inner loops measured at its own (capacitor)
        node.
    linear : LinearNetwork
        Its linear operator; the source voltages z[:n] are e (ideal) or v_o (inner loops).
    loops : InnerLoops
    omega : float
        The frame's (equilibrium) angular frequency ω* (rad/s).
    parts : tuple of 4 ndarrays, shape (m, m)
        (a0, w, p, v) as `DynamicModel.parts`.
    """

    network: DynamicNetwork
    linear: LinearNetwork
    loops: InnerLoops
    omega: float
    system: DroopSystem
    op: OperatingPoint
    x0: np.ndarray
    parts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    state_names: tuple[str, ...]

    @property
    def n_network(self) -> int:
        """The number of network states (after the 3n droop states)."""
        return 2 * (self.linear.n_rl + self.linear.n_node)

    def state_matrix(self, gains: Gains | None = None) -> np.ndarray:
        """A at `gains` (default: the system's), shape (m, m)."""
        return DynamicModel.state_matrix(self, gains)  # type: ignore[arg-type]

    def affine(self) -> AffineStateMatrix:
        """The per-inverter affine basis (1 + 3n, m, m) for batched evaluation."""
        return DynamicModel.affine(self)  # type: ignore[arg-type]

    def structural_vector(self) -> np.ndarray:
        """Right null vector of A: every phasor (the loop integrators too) rotated alike."""
        n3 = 3 * self.system.n
        x = np.asarray(self.x0)
        v = np.zeros_like(x)
        v[1:n3:3], v[2:n3:3] = -x[2:n3:3], x[1:n3:3]
        v[n3::2], v[n3 + 1 :: 2] = -x[n3 + 1 :: 2], x[n3::2]
        return v

    def rhs(self, x: np.ndarray) -> np.ndarray:
        """The nonlinear dx/dt whose Jacobian at `x0` is A (numpy)."""
        n = self.system.n
        n3, nn = 3 * n, self.n_network
        z = source_phasors(x, n, nn, self.loops)
        s = (self.linear.m @ z) * np.conj(self.linear.h @ z)
        out = np.empty_like(x)
        out[0:n3:3], out[1:n3:3], out[2:n3:3] = droop_law(self.system, self.op).cartesian_rates(
            x[0:n3:3], x[1:n3:3], x[2:n3:3], s.real, s.imag
        )
        dnet = self.linear.f @ z
        out[n3 : n3 + nn : 2], out[n3 + 1 : n3 + nn : 2] = dnet.real, dnet.imag
        io = self.linear.h @ z
        out[n3 + nn :] = inner_rates(x, io, n, nn, self.loops, self.omega, with_rotation=True)
        return out


def source_phasors(x: np.ndarray, n: int, nn: int, loops: InnerLoops) -> np.ndarray:
    """z = (source voltages, network phasors) of a state x (m,) or columns x (m, k): the
    source of an ideal inverter is e, that of an inverter with inner loops its v_o."""
    n3 = 3 * n
    src = x[1:n3:3] + 1j * x[2:n3:3]
    if loops.size:
        inner = x[n3 + nn :].reshape((loops.size, N_INNER) + x.shape[1:])
        src = np.array(src, dtype=complex)
        src[loops.index] = inner[:, 6] + 1j * inner[:, 7]
    net = x[n3 : n3 + nn : 2] + 1j * x[n3 + 1 : n3 + nn : 2]
    return np.concatenate([src, net])


def inner_rates(
    x: np.ndarray,
    io: np.ndarray,
    n: int,
    nn: int,
    loops: InnerLoops,
    omega: float,
    *,
    with_rotation: bool,
) -> np.ndarray:
    """The inner rows of dx/dt (8r,) (or (8r, k) for columns x) from the component, given the
    source currents `io` (n,) / (n, k); without rotation: Δω taken as 0 (the linear part)."""
    if not loops.size:
        return np.zeros((0,) + x.shape[1:])
    n3, r = 3 * n, loops.index
    inner = x[n3 + nn :].reshape((loops.size, N_INNER) + x.shape[1:])
    i_o = io[r]
    lp = _broadcast(loops, inner.ndim - 1)
    vref = lp.reference(x[3 * r + 1], x[3 * r + 2], i_o.real, i_o.imag)
    dw = x[3 * r] if with_rotation else 0.0
    rates = lp.rates(dw, omega, vref, (i_o.real, i_o.imag), tuple(inner[:, k] for k in range(8)))
    return np.stack(rates, axis=1).reshape((-1,) + x.shape[1:])


def _broadcast(loops: InnerLoops, extra: int) -> InnerLoops:
    """`loops` with its arrays shaped (r, 1, …) to broadcast over `extra` − 1 trailing axes."""
    if extra <= 1:
        return loops
    shape = (-1,) + (1,) * (extra - 1)
    fields = ("lf", "rlf", "cf", "kpv", "kiv", "kpc", "kic", "ff", "rv", "xv")
    return replace(loops, **{f: np.reshape(getattr(loops, f), shape) for f in fields})


def inverter_network(config: Config, node_capacitance_f: float | None = None) -> DynamicNetwork:
    """The dynamic network of this level: the ``dynamic_network`` level's, in which every
    inverter with inner loops is measured at its source node, the filter capacitor
    (`droopdesign.network.coupling.measures_at_source`, the same point at every level)."""
    return dynamic_network(config, node_capacitance_f)


def _virtual_ybus(
    net: DynamicNetwork, loops: InnerLoops, omega: float
) -> tuple[np.ndarray, np.ndarray]:
    """The bus admittance matrix at `omega` with a virtual node behind each virtual impedance
    (the droop voltage e's node), and each inverter's source bus in it."""
    y = net.ybus(omega)
    src = np.array(net.inverter_bus)
    zv = loops.rv + 1j * loops.xv
    has = np.flatnonzero(np.abs(zv) > 0)
    nb = y.shape[0]
    out = np.zeros((nb + has.size, nb + has.size), complex)
    out[:nb, :nb] = y
    for j, k in enumerate(has):
        b, v, g = src[loops.index[k]], nb + j, 1.0 / zv[k]
        out[b, b] += g
        out[v, v] += g
        out[b, v] -= g
        out[v, b] -= g
        src[loops.index[k]] = v
    return out, src


def inverter_operating_point(
    system: DroopSystem, net: DynamicNetwork, loops: InnerLoops, max_iter: int = 20
) -> tuple[DroopSystem, OperatingPoint, np.ndarray]:
    """The level's equilibrium: the droop power flow at ω* seen from the droop voltages
    (behind the virtual impedances), measured at the capacitor nodes; also the bus voltages
    of `net` (V)."""
    omega = system.omega_nom
    mbus = np.asarray(net.inverter_bus if net.measure_bus is None else net.measure_bus)
    nb = len(net.bus_names)
    for _ in range(max_iter):
        y, src = _virtual_ybus(net, loops, omega)
        extra = y.shape[0] - nb
        red = reduce_network(
            y,
            bus_names=net.bus_names + tuple(f"virtual {k}" for k in range(extra)),
            inverter_names=net.inverter_names,
            inverter_bus=src,
            voltage_v=net.voltage_v,
            load_admittance=_padded(system.network.load_admittance, y.shape[0]),
            measure_bus=mbus,
        )
        sys_w = replace(system, network=red)
        op = operating_point(sys_w)
        if abs(op.omega_rad_s - omega) <= 1e-12 * omega:
            return sys_w, op, red.bus_voltages(op.e)[:nb]
        omega = op.omega_rad_s
    raise OperatingPointError(
        "operating_point", "the inverter_dynamics equilibrium frequency did not converge"
    )


def _padded(values: np.ndarray, size: int) -> np.ndarray:
    """`values` cut or padded with zeros to `size` entries (the virtual nodes carry no load)."""
    out = np.zeros(size, complex)
    v = np.asarray(values)[:size]
    out[: v.size] = v
    return out


def _equilibrium_state(
    net: DynamicNetwork,
    lin: LinearNetwork,
    loops: InnerLoops,
    op: OperatingPoint,
    v_bus: np.ndarray,
) -> np.ndarray:
    """x0: the droop voltages e, the network currents by Ohm, the node voltages and the loop
    states holding each capacitor at its bus voltage."""
    n, w = lin.n, op.omega_rad_s
    src = np.array(op.e, dtype=complex)
    src[loops.index] = v_bus[np.asarray(net.inverter_bus)[loops.index]]
    i_rl = branch_phasors(net.current_states, v_bus, w)
    z0 = np.concatenate([src, i_rl, v_bus[net.node_bus]])
    io = lin.h @ z0
    inner = loops.equilibrium(src[loops.index], io[loops.index], w)
    nn = 2 * (lin.n_rl + lin.n_node)
    x0 = np.zeros(3 * n + nn + inner.size)
    x0[1 : 3 * n : 3], x0[2 : 3 * n : 3] = op.e.real, op.e.imag
    x0[3 * n : 3 * n + nn : 2], x0[3 * n + 1 : 3 * n + nn : 2] = z0[n:].real, z0[n:].imag
    x0[3 * n + nn :] = inner.reshape(-1)
    return x0


def source_map(n: int, nn: int, loops: InnerLoops, m: int) -> np.ndarray:
    """The real map (2·(n + nn/2) × m) from x to z interleaved (re, im) (`source_phasors`)."""
    zc = source_phasors(np.eye(m), n, nn, loops)
    out = np.empty((2 * zc.shape[0], m))
    out[0::2], out[1::2] = zc.real, zc.imag
    return out


def _state_matrix_parts(
    lin: LinearNetwork, loops: InnerLoops, x0: np.ndarray, e: np.ndarray, omega: float
) -> tuple[np.ndarray, ...]:
    """(a0, w, p, v) of A at x0 (module docstring)."""
    n, m = lin.n, x0.size
    nn = 2 * (lin.n_rl + lin.n_node)
    kz = source_map(n, nn, loops, m)
    z0 = source_phasors(x0, n, nn, loops)
    cur, vm = lin.h @ z0, lin.m @ z0
    h_real, m_real = realify(lin.h) @ kz, realify(lin.m) @ kz
    jp, jq = np.zeros((n, m)), np.zeros((n, m))
    for i in range(n):
        hd, hq, md, mq = h_real[2 * i], h_real[2 * i + 1], m_real[2 * i], m_real[2 * i + 1]
        jp[i], jq[i] = power_linearization(
            vm[i].real, vm[i].imag, cur[i].real, cur[i].imag, hd, hq, md, mq
        )
    parts = [np.zeros((m, m)) for _ in range(4)]
    for part, rows in zip(parts, droop_linear_parts(e.real, e.imag, jp, jq), strict=True):
        part[: 3 * n] = rows
    parts[0][3 * n : 3 * n + nn] = realify(lin.f) @ kz
    eye = np.eye(m)
    io_cols = lin.h @ source_phasors(eye, n, nn, loops)
    lin_rows = inner_rates(eye, io_cols, n, nn, loops, omega, with_rotation=False)
    for j, k in enumerate(loops.index):  # the rotation j·Δω·(φ, γ): ∂/∂Δω at Δω = 0 is j·(φ, γ)
        lin_rows[N_INNER * j : N_INNER * (j + 1), 3 * k] += _unit_rotation(x0, n, nn, j)
    parts[0][3 * n + nn :] = lin_rows
    return tuple(parts)


def _unit_rotation(x0: np.ndarray, n: int, nn: int, j: int) -> np.ndarray:
    """∂(rates of inverter j's inner states)/∂Δω at Δω = 0: (−φ_q, φ_d, −γ_q, γ_d, 0, …)."""
    s = x0[3 * n + nn + N_INNER * j : 3 * n + nn + N_INNER * (j + 1)]
    out = np.zeros(N_INNER)
    out[0:4] = -s[1], s[0], -s[3], s[2]
    return out


def build_inverter_model(
    config: Config,
    system: DroopSystem,
    node_capacitance_f: float | None = None,
    loops: InnerLoops | None = None,
) -> InverterModel:
    """The ``inverter_dynamics`` model of `config` at its own equilibrium (module docstring).

    `loops` (default: the config's, `inner_loops`) replaces the inner loops, e.g. made faster
    (`InnerLoops.scaled`).
    """
    net = inverter_network(config, node_capacitance_f)
    loops = inner_loops(config) if loops is None else loops
    return assemble_inverter_model(net, loops, system)


def assemble_inverter_model(
    net: DynamicNetwork, loops: InnerLoops, system: DroopSystem
) -> InverterModel:
    """The model of network `net` (`inverter_network`) with inner loops `loops` for `system`
    (its gains and set-points) at its own equilibrium: what `build_inverter_model` builds, and
    what a change of gains rebuilds (the equilibrium re-solved)."""
    sys_w, op, v_bus = inverter_operating_point(system, net, loops)
    lin = linear_network(net, op.omega_rad_s)
    x0 = _equilibrium_state(net, lin, loops, op, v_bus)
    parts = _state_matrix_parts(lin, loops, x0, op.e, op.omega_rad_s)
    names = [f"{inv}.{s}" for inv in net.inverter_names for s in ("omega", "e_d", "e_q")]
    names += [f"{b.name}.{s}" for b in net.current_states for s in ("i_d", "i_q")]
    names += [f"bus:{net.bus_names[b]}.{s}" for b in net.node_bus for s in ("v_d", "v_q")]
    names += inner_state_names(net.inverter_names, loops)
    return InverterModel(
        network=net,
        linear=lin,
        loops=loops,
        omega=op.omega_rad_s,
        system=sys_w,
        op=op,
        x0=frozen(x0),
        parts=tuple(frozen(p) for p in parts),
        state_names=tuple(names),
    )
