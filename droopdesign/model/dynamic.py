"""The ``dynamic_network`` fidelity level: lines and loads as R-L branches with their own dynamics.

Where the quasi-static model (the paper's) treats the network as algebraic, I = Y·V, this level
keeps the branch currents as states, in the frame rotating at the equilibrium frequency ω*:

    L_b·di_b/dt = v_a − v_b − (R_b + j·ω*·L_b)·i_b          (branch b from node a to node b)
    C_k·dv_k/dt = Σ_b inc(k, b)·i_b − j·ω*·C_k·v_k          (bus k with a shunt capacitance)

with L = X/ω_nom (reactances are given at the nominal frequency). Lines are R-L branches (a
line with x_ohm = 0 is a resistor, an algebraic current); a load y = conj(S)/V_nom² is the series
branch Z = 1/y = R + jX to the neutral (R-L for q_var > 0, a resistor for q_var = 0). A bus
without an inverter carries the pi sections' B/2 of its lines as a shunt capacitance (a
capacitor node, its voltage a state). A bus without an inverter and without capacitance is
eliminated exactly (`droopdesign.model.elimination`, as the EMT backend treats it): its voltage
is an algebraic function of the states and sources, and where its branches are all R-L,
Kirchhoff's current law makes one branch current dependent, which is then no state. With
``node_capacitance_f`` given (``[model] node_capacitance_f``), every bus without an inverter
instead carries that extra capacitance (the earlier treatment: it adds fast node–branch
resonances, far above the droop modes; `tests/test_dynamic.py` shows that the eliminated model
is their limit as it shrinks). The inverters are ideal voltage sources at their buses,
with the controller of the quasi-static model, their P and Q now computed from the branch
currents: S_i = e_i·conj(i_inv,i). An inverter behind a coupling impedance
(`droopdesign.network.coupling`) is a source at an internal bus whose coupling branch is an R-L
branch like a line; its bus (the PCC) is then a load-only bus, and the powers are measured
there: S_i = v_pcc,i·conj(i_inv,i), or at the source for an inverter with an LC filter (the
coupling impedance its output inductor; `droopdesign.network.coupling`).

A capacitive load (q_var < 0, y = G + jB) is a shunt capacitor C = B/ω_nom at its bus beside
a resistor 1/G (none for p_w = 0), as the EMT backend models it. A line's ideal transformer
(``ratio`` t at its from end) weights its from end: L·di/dt = v_from/t − v_to − (R + jω*L)·i,
the current i/t leaving the from bus, its from-end B/2 seen as B/(2t²) there.

A shunt capacitance at an inverter bus (pi sections' B/2, a capacitive load) sits directly
across the ideal source: its voltage is the source's, so it has no state, and its current
C·(de/dt + jω*·e) is algebraic in the source's derivative. This level draws j·ω0·C·e from the
source, the capacitor's current at the nominal frequency (into its measured power and the
network's operating point, as the quasi-static level's B and, in ``dispatch`` mode where
ω* = ω0, the EMT's steady state), and leaves out C·de/dt and, in ``droop`` mode, the
(ω* − ω0)/ω0 part of the capacitor's reactive power (so that H stays independent of the frame
frequency, which `droopdesign.model.dynamic_batch` needs). In the measured power C·de/dt is
C·|e|·d|e|/dt (the rate of the capacitor's stored energy) in P and −C·|e|²·Δω in Q. Kept, the
first makes A non-affine in the gains (the P rows would carry kp·wf·kv·wf); relative to the
network's ΔP both are of order B·X·|λ|/ω0 for a mode λ (X: the reactance the capacitor sits
behind), 2e-4 for case14's droop modes. `tests/test_transmission.py` holds A to its rhs's
Jacobian and its modes to an EMT run, where the capacitor's full current C·dv/dt is in the
inverter's.

The equilibrium of this level is the droop power flow on the network *at ω** (reactances ω*·L,
node shunts j·ω*·C), so it is exact for the dynamic model; in ``droop`` mode ω* is found by a
fixed-point iteration. In ``dispatch`` mode ω* = ω_nom and, without node capacitances, the
operating point is the quasi-static one.

State vector: [Δω, e_d, e_q] per inverter (as the quasi-static A), then [i_d, i_q] per R-L
branch whose current is a state (`DynamicNetwork.current_states`), then [v_d, v_q] per
capacitor node. A is affine in (wf, kp·wf, kv·wf) exactly as the quasi-static A: the gains only
scale the inverters' rows.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.sparse

from droopdesign._arrays import frozen
from droopdesign.config import Config
from droopdesign.errors import ConfigError, OperatingPointError
from droopdesign.model.array_ops import DENSE, GROUND, SPARSE, ArrayOps
from droopdesign.model.array_ops import realify as realify  # re-exported: its users import it here
from droopdesign.model.components.droop import droop_law, power_linearization
from droopdesign.model.descriptor import Descriptor, algebraic_part
from droopdesign.model.elimination import (
    Elimination,
    algebraic_voltages,
    cluster_offsets,
    eliminate,
)
from droopdesign.model.operating_point import OperatingPoint, operating_point
from droopdesign.model.state_matrix import AffineStateMatrix, combine_parts
from droopdesign.model.system import DroopSystem, Gains
from droopdesign.network import Network, expand_coupling, reduce_network
from droopdesign.network.ybus import load_admittances, measure_buses

#: The shunt capacitance (F) the dynamic levels added at every bus without an inverter before
#: the exact elimination of those buses (the capacitance variant, ``node_capacitance_f``).
NODE_CAPACITANCE_F = 1e-6


@dataclass(frozen=True)
class Branch:
    """A series R-L (or R, when l_h = 0) element from bus `a` to bus `b` (GROUND = −1), behind
    an ideal transformer of turns ratio `ratio` at its a end: L·di/dt = v_a/ratio − v_b − R·i,
    with i the current at the b end and i/ratio the current leaving bus a."""

    name: str
    a: int
    b: int
    r_ohm: float
    l_h: float
    ratio: float = 1.0


@dataclass(frozen=True)
class DynamicNetwork:
    """Branches and node capacitances of the dynamic-network level (see the module docstring).

    Attributes
    ----------
    inverter_bus : ndarray of int, shape (n,)
    node_bus : ndarray of int, shape (k,)
        Buses without an inverter with a shunt capacitance (capacitor nodes), in bus order.
    node_c_f : ndarray, shape (k,)
        Their shunt capacitance (F).
    branches : tuple of Branch
    epsilon : float
        Scale of every L·di/dt and C·dv/dt term (1 is physical; ε → 0 gives the quasi-static
        limit with the same impedances).
    measure_bus : ndarray of int, shape (n,) or None
        Bus where each inverter's power is measured (its PCC behind a coupling impedance);
        None: every inverter at its own bus.
    elimination : Elimination or None
        The buses without an inverter and without capacitance and the independent R-L
        currents (`droopdesign.model.elimination`); None: no such bus.
    node_capacitance_f : float or None
        The fictitious capacitance (F) added at every bus without an inverter; None: none.
    source_c_f : ndarray, shape (n,), or None
        The shunt capacitance (F) at each inverter's bus (pi sections' B/2, capacitive loads),
        across the ideal source: it draws j·ω0·C·e, its current at the nominal frequency (the
        module docstring says what is left out); None or 0: none.
    """

    bus_names: tuple[str, ...]
    inverter_names: tuple[str, ...]
    inverter_bus: np.ndarray
    node_bus: np.ndarray
    node_c_f: np.ndarray
    branches: tuple[Branch, ...]
    voltage_v: float
    omega_nom: float
    epsilon: float = 1.0
    measure_bus: np.ndarray | None = None
    elimination: Elimination | None = None
    node_capacitance_f: float | None = None
    source_c_f: np.ndarray | None = None

    @property
    def rl(self) -> tuple[Branch, ...]:
        """Branches with inductance."""
        return tuple(b for b in self.branches if b.l_h > 0)

    @property
    def current_basis(self) -> np.ndarray:
        """T (n_rl × n_x) with i_RL = T·ξ, ξ the R-L currents that are states (dense; the
        elimination holds it sparse, `current_basis_sparse`)."""
        return DENSE.mat(self.current_basis_sparse)

    @property
    def current_basis_sparse(self) -> Any:
        """`current_basis` as CSR."""
        if self.elimination is None:
            return scipy.sparse.identity(len(self.rl), format="csr")
        return self.elimination.basis

    @property
    def current_states(self) -> tuple[Branch, ...]:
        """The R-L branches whose current is a state, in branch order."""
        rl = self.rl
        if self.elimination is None:
            return rl
        return tuple(rl[int(j)] for j in self.elimination.independent)

    @property
    def n_states(self) -> int:
        """Number of network states: 2·(current states + capacitor nodes)."""
        return 2 * (len(self.current_states) + int(self.node_bus.size))

    def ybus(self, omega: float) -> np.ndarray:
        """Bus admittance matrix (S) of the same elements at angular frequency `omega` (rad/s)."""
        nb = len(self.bus_names)
        y = np.zeros((nb, nb), complex)
        for br in self.branches:
            g = 1.0 / complex(br.r_ohm, omega * br.l_h)
            y[br.a, br.a] += g / br.ratio**2
            if br.b != GROUND:
                y[br.b, br.b] += g
                y[br.a, br.b] -= g / br.ratio
                y[br.b, br.a] -= g / br.ratio
        y[self.node_bus, self.node_bus] += 1j * omega * self.node_c_f
        if self.source_c_f is not None:  # at the nominal frequency (module docstring)
            y[self.inverter_bus, self.inverter_bus] += 1j * self.omega_nom * self.source_c_f
        return y


def dynamic_network(
    config: Config, node_capacitance_f: float | None = None, epsilon: float = 1.0
) -> DynamicNetwork:
    """The branches of `config` for the dynamic-network level.

    `node_capacitance_f` (F): None eliminates the buses without an inverter and without
    pi-section capacitance exactly; a value adds that capacitance at every bus without an
    inverter (module docstring).

    Raises
    ------
    ConfigError
        For an ideal transformer in a line without reactance.
    """
    config = expand_coupling(config)
    index = {b.name: k for k, b in enumerate(config.buses)}
    inv_bus = np.array([index[i.bus] for i in config.inverters], dtype=int)
    mbus = measure_buses(config)
    w_nom = config.system.omega_rad_s
    is_inv = np.zeros(len(index), bool)
    is_inv[inv_bus] = True
    cap = np.zeros(len(index))
    branches = []
    for k, ln in enumerate(config.lines):
        a, b = index[ln.from_bus], index[ln.to_bus]
        if ln.ratio != 1.0 and ln.x_ohm == 0:
            raise ConfigError(
                f"lines[{k}].ratio",
                "dynamic_network models an ideal transformer only in a line with x_ohm > 0",
            )
        cap[a] += 0.5 * ln.b_siemens / w_nom / ln.ratio**2  # behind the transformer
        cap[b] += 0.5 * ln.b_siemens / w_nom
        branches.append(Branch(ln.name, a, b, ln.r_ohm, ln.x_ohm / w_nom, ln.ratio))
    y_load = load_admittances(config)
    for k, bus in enumerate(config.buses):
        y = y_load[k]
        if y == 0:
            continue
        if y.imag > 0:  # q < 0: a shunt capacitor, beside a resistor where p > 0
            cap[k] += y.imag / w_nom
            if y.real > 0:
                branches.append(Branch(f"load@{bus.name}", k, GROUND, 1.0 / y.real, 0.0))
            continue
        z = 1.0 / y
        branches.append(Branch(f"load@{bus.name}", k, GROUND, z.real, z.imag / w_nom))
    if node_capacitance_f is not None:
        cap[~is_inv] += node_capacitance_f
    node_bus = np.flatnonzero(~is_inv & (cap > 0))
    algebraic = np.flatnonzero(~is_inv & (cap <= 0))
    return DynamicNetwork(
        source_c_f=frozen(cap[inv_bus]),
        bus_names=tuple(b.name for b in config.buses),
        inverter_names=tuple(i.name for i in config.inverters),
        inverter_bus=frozen(inv_bus),
        node_bus=frozen(node_bus),
        node_c_f=frozen(cap[node_bus]),
        branches=tuple(branches),
        voltage_v=config.system.voltage_v,
        omega_nom=w_nom,
        epsilon=epsilon,
        measure_bus=None if np.array_equal(mbus, inv_bus) else frozen(mbus),
        elimination=eliminate(len(index), algebraic, branches) if algebraic.size else None,
        node_capacitance_f=node_capacitance_f,
    )


@dataclass(frozen=True)
class LinearNetwork:
    """Complex linear maps of the network part, with z = (e, ξ, v_node) (ξ: the R-L currents
    that are states, `DynamicNetwork.current_states`; v_node: the capacitor nodes' voltages):

    d(ξ, v_node)/dt = F·z, i_inv = H·z (currents out of the inverters, A) and
    v_meas = M·z (voltages where the inverters' powers are measured, V: e itself, or the PCC
    voltage behind a coupling impedance); S_i = v_meas,i·conj(i_inv,i). The bus voltages
    (eliminated buses included) are V_bus = `bus`·z and the branch currents (in
    `DynamicNetwork.branches` order, from bus a to bus b) `branch`·z.

    Attributes
    ----------
    n_rl : int
        Number of current states ξ (the R-L branches less those eliminated).
    n_node : int
        Number of capacitor nodes.
    constraint : CSR or None
        The descriptor build's (`droopdesign.model.dynamic_sparse`): every operator then acts
        on (z, y), y the eliminated buses' unknowns kept, with G·(z, y) = 0 (complex CSR,
        q × (size + q)); None: y solved out.
    """

    f: np.ndarray
    h: np.ndarray
    n: int
    n_rl: int
    n_node: int
    m: np.ndarray
    bus: np.ndarray
    branch: np.ndarray
    constraint: Any = None

    def augment(self, z: np.ndarray) -> np.ndarray:
        """z with the descriptor build's algebraic unknowns y appended (z itself without a
        constraint): the vector the operators act on."""
        if self.constraint is None:
            return z
        return np.concatenate([z, algebraic_part(self.constraint, z)], axis=0)


def linear_network(net: DynamicNetwork, omega: float, ops: ArrayOps = DENSE) -> LinearNetwork:
    """The linear network operator in the frame rotating at `omega` (rad/s), with the buses
    without a source and without capacitance eliminated (`droopdesign.model.elimination`).

    `ops`: the arrays' kind (`droopdesign.model.array_ops`): `DENSE` (ndarrays) or `SPARSE`
    (the same equations with complex CSR operators: the sparse build above ``[model]
    dense_max_states``, `droopdesign.model.dynamic_sparse`)."""
    n, k = net.inverter_bus.size, net.node_bus.size
    rl, nb = net.rl, len(net.bus_names)
    t = ops.mat(net.current_basis_sparse)
    n_x = t.shape[1]
    width = ops.columns(n + n_x + k)  # z, and the descriptor kind's algebraic unknowns
    i_rl = ops.place_cols([(ops.mat(t, complex), slice(n, n + n_x))], width)  # A per unit of z
    # the rows (V per unit of z) of the buses whose voltage is e or a state
    src = np.concatenate([net.inverter_bus, net.node_bus]).astype(int)
    cols = np.concatenate([np.arange(n), n + n_x + np.arange(k)])
    known = ops.entries((nb, width), src, cols, 1.0 + 0j)
    v_bus = known
    elim = net.elimination
    if elim is not None:
        leaving_rl = ops.leaving(i_rl, rl, nb)
        v_bus = algebraic_voltages(elim, net.branches, known, leaving_rl, ops)
    # the R-L branches: ε·L·di/dt = drive·z + offsets (the clusters' voltage offsets) − jωL·i
    r_rl = np.array([br.r_ohm for br in rl], dtype=float)
    drive = ops.ends(v_bus, rl, nb) - ops.scale_rows(r_rl, i_rl)  # V per unit of z
    inv_l = np.array([1.0 / br.l_h for br in rl])
    if elim is not None and elim.constraint.shape[0]:
        w = ops.mat(elim.cluster)
        offsets = cluster_offsets(elim, inv_l, drive, ops.ends(w, rl, nb), ops)
        v_bus = v_bus + w @ offsets
        drive = ops.ends(v_bus, rl, nb) - ops.scale_rows(r_rl, i_rl)
    cur = _branch_currents(net, i_rl, v_bus, ops)
    eps = net.epsilon
    sel = np.arange(n_x) if elim is None else np.asarray(elim.independent)
    leaving = ops.leaving(cur, net.branches, nb)
    f_v = ops.divide_rows(-leaving[np.asarray(net.node_bus)], eps * np.asarray(net.node_c_f))
    rot = np.arange(n_x + k)  # −jω/ε on every state's own column (the rotating frame)
    f_x = ops.scale_rows(inv_l, drive)[sel] / eps
    f = ops.place_rows([(f_x, slice(0, n_x)), (f_v, slice(n_x, n_x + k))], n_x + k)
    f = ops.minus_entries(f, rot, n + rot, 1j * omega / eps)  # a fresh f: in place
    mbus = net.inverter_bus if net.measure_bus is None else net.measure_bus
    h = leaving[np.asarray(net.inverter_bus)]
    if net.source_c_f is not None and np.any(net.source_c_f):  # the capacitor at the source
        y_c = 1j * net.omega_nom * net.source_c_f  # at ω0, so H is independent of ω
        h = h + ops.entries((n, width), np.arange(n), np.arange(n), y_c)
    return LinearNetwork(
        f=f,
        h=h,
        n=n,
        n_rl=n_x,
        n_node=k,
        m=v_bus[np.asarray(mbus)],
        bus=v_bus,
        branch=cur,
        constraint=ops.constraint(),
    )


def _branch_currents(net: DynamicNetwork, i_rl: Any, v_bus: Any, ops: ArrayOps) -> Any:
    """Every branch's current over z (A per unit of z, branch order): the R-L ones from
    `i_rl`, the resistive ones by Ohm's law on the voltage across."""
    has_l = np.array([br.l_h > 0 for br in net.branches], dtype=bool)
    blocks = [(i_rl, np.flatnonzero(has_l))]
    resistive = tuple(br for br in net.branches if br.l_h <= 0)
    if resistive:
        r_res = np.array([br.r_ohm for br in resistive], dtype=float)
        across = ops.ends(v_bus, resistive, len(net.bus_names))
        blocks.append((ops.divide_rows(across, r_res), np.flatnonzero(~has_l)))
    cur = ops.place_rows(blocks, has_l.size)
    return cur


def network_phasors(x: np.ndarray, n: int, m: int | None = None) -> np.ndarray:
    """z = (e, i_RL, v_node), complex, of the first `m` entries of a state x (default all): the
    inverter voltages at [e_d, e_q] of each [Δω, e_d, e_q] block, then the (re, im) pairs."""
    m = x.shape[-1] if m is None else m
    return np.concatenate(
        [x[1 : 3 * n : 3] + 1j * x[2 : 3 * n : 3], x[3 * n : m : 2] + 1j * x[3 * n + 1 : m : 2]]
    )


def state_to_z(n: int, m: int) -> np.ndarray:
    """Real map (2·(n + n_rl + k) × m) from the state x to z = (e, i_RL, v_node), interleaved
    (re, im): the inverter voltages sit at [e_d, e_q] of each [Δω, e_d, e_q] block."""
    kz = np.zeros((m - n, m))
    for i in range(n):
        kz[2 * i, 3 * i + 1] = kz[2 * i + 1, 3 * i + 2] = 1.0
    kz[2 * n :, 3 * n :] = np.eye(m - 3 * n)
    return kz


def z_columns(mat: Any, n: int, m: int, ops: ArrayOps = DENSE) -> Any:
    """``mat @ state_to_z(n, m)`` (bit for bit: each column of the map holds one 1) by column
    placement, O(rows·m) instead of a dense product (`ops`: dense or CSR `mat`)."""
    moves = [
        (slice(0, 2 * n, 2), slice(1, 3 * n, 3)),
        (slice(1, 2 * n, 2), slice(2, 3 * n, 3)),
        (slice(2 * n, None), slice(3 * n, m)),
    ]
    return ops.move_cols(mat, moves, m)


@dataclass(frozen=True)
class DynamicModel:
    """The dynamic-network model at its equilibrium.

    Attributes
    ----------
    system : DroopSystem
        With the network at ω* (Kron-reduced; used for the operating point).
    op : OperatingPoint
        The equilibrium of this level.
    x0 : ndarray, shape (m,)
        The equilibrium state.
    parts : tuple of 4 read-only ndarrays (CSR from the sparse build), shape (m, m)
        (a0, w, p, v) with A = a0 + rows(wf)·w + rows(kp·wf)·p + rows(kv'·wf)·v (1/s, and
        1/s per unit of gain), where rows(g) scales inverter i's three rows by g_i (w, p, v
        are zero on the network rows; `gain_parts`). The descriptor build's are m × (m + q),
        their last q columns on the algebraic unknowns of `constraint`.
    state_names : tuple of str
    constraint : CSR or None
        The descriptor build's constraint rows [G_x, G_y] (q × (m + q), real; the gains do not
        enter them), `droopdesign.model.descriptor`; None: A itself is held.
    """

    network: DynamicNetwork
    linear: LinearNetwork
    system: DroopSystem
    op: OperatingPoint
    x0: np.ndarray
    parts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    state_names: tuple[str, ...]
    constraint: Any = None

    def state_matrix(self, gains: Gains | None = None) -> Any:
        """A (1/s) at `gains` (default: the system's), shape (m, m); CSR from the sparse build,
        a `Descriptor` from the descriptor build (`droopdesign.model.dynamic_sparse`)."""
        g = gains or self.system.gains
        a = combine_parts(self.parts, g.kp, np.asarray(g.kv) / self.system.basis_scale, g.wf)
        constraint = getattr(self, "constraint", None)  # the E-PLL and inverter levels borrow
        return a if constraint is None else Descriptor(SPARSE.seal(a), constraint)  # this

    def affine(self) -> AffineStateMatrix:
        """The per-inverter affine basis (1 + 3n, m, m) for batched evaluation.

        Its size grows as n·m²: meant for small networks (a few inverters).
        """
        n = self.system.n
        a0, w, p, v = self.parts
        m = a0.shape[0]
        basis = np.zeros((1 + 3 * n, m, m))
        basis[0] = a0
        for i in range(n):
            rows = slice(3 * i, 3 * i + 3)
            for t, part in enumerate((w, p, v)):
                block = part[rows]
                basis[1 + t * n + i, rows] = (
                    block.toarray() if scipy.sparse.issparse(block) else block
                )
        return AffineStateMatrix(basis=frozen(basis))

    def structural_vector(self) -> np.ndarray:
        """Right null vector of A: every phasor rotated by the same angle."""
        v = np.zeros_like(self.x0)
        n = self.system.n
        v[1 : 3 * n : 3], v[2 : 3 * n : 3] = -self.x0[2 : 3 * n : 3], self.x0[1 : 3 * n : 3]
        v[3 * n :: 2], v[3 * n + 1 :: 2] = -self.x0[3 * n + 1 :: 2], self.x0[3 * n :: 2]
        return v

    def rhs(self, x: np.ndarray) -> np.ndarray:
        """The nonlinear model dx/dt whose Jacobian at `x0` is A (numpy, complex arithmetic)."""
        n = self.system.n
        z = self.linear.augment(network_phasors(x, n))
        s = (self.linear.m @ z) * np.conj(self.linear.h @ z)
        dnet = self.linear.f @ z
        out = np.empty_like(x)
        out[0 : 3 * n : 3], out[1 : 3 * n : 3], out[2 : 3 * n : 3] = droop_law(
            self.system, self.op
        ).cartesian_rates(x[0 : 3 * n : 3], z[:n].real, z[:n].imag, s.real, s.imag)
        out[3 * n :: 2], out[3 * n + 1 :: 2] = dnet.real, dnet.imag
        return out


def _same_network(a: Network, b: Network) -> bool:
    """The two Kron-reduced networks agree to rounding (relative 1e-12)."""
    if (a.measure is None) != (b.measure is None):
        return False
    pairs = [(a.y_reduced, b.y_reduced)] + ([] if a.measure is None else [(a.measure, b.measure)])
    return all(
        x.shape == y.shape and np.max(np.abs(x - y)) <= 1e-12 * max(np.max(np.abs(y)), 1e-300)
        for x, y in pairs
    )


def _same_ybus(y: np.ndarray, net: DynamicNetwork, network: Network) -> bool:
    """Whether `network` (Kron-reduced) was reduced from the bus admittance `y` of `net`'s
    buses and inverters (to rounding, relative 1e-12): its reduction would be `network` again
    (a dense Kron reduction saved: 5 s at 3000 inverters)."""
    mbus = net.inverter_bus if net.measure_bus is None else net.measure_bus
    return (
        tuple(network.bus_names) == tuple(net.bus_names)
        and np.array_equal(network.inverter_bus, net.inverter_bus)
        and np.array_equal(network.measure_bus, mbus)
        and network.ybus.shape == y.shape
        and np.max(np.abs(network.ybus - y), initial=0.0)
        <= 1e-12 * max(float(np.max(np.abs(y), initial=0.0)), 1e-300)
    )


def dynamic_operating_point(
    system: DroopSystem, net: DynamicNetwork, max_iter: int = 20, op: OperatingPoint | None = None
) -> tuple[DroopSystem, OperatingPoint]:
    """Equilibrium of the dynamic level: the power flow on the network at ω* (fixed point on ω*).

    `op`: the quasi-static operating point of `system` when already solved; it is the dynamic
    level's too, without a second power-flow solve, when the network at its frequency is the
    system's (to rounding): ``dispatch`` mode, where ω* is the nominal frequency.
    """
    omega = system.omega_nom
    for _ in range(max_iter):
        y = net.ybus(omega)
        if op is not None and abs(op.omega_rad_s - omega) <= 1e-12 * omega:
            if _same_ybus(y, net, system.network):  # its reduction is the system's own
                return system, op
        red = reduce_network(
            y,
            bus_names=net.bus_names,
            inverter_names=net.inverter_names,
            inverter_bus=net.inverter_bus,
            voltage_v=net.voltage_v,
            load_admittance=system.network.load_admittance,
            measure_bus=net.measure_bus,
        )
        sys_w = replace(system, network=red)
        if (
            op is not None
            and abs(op.omega_rad_s - omega) <= 1e-12 * omega
            and _same_network(red, system.network)
        ):
            return sys_w, op
        try:
            op = operating_point(sys_w)
        except OperatingPointError as exc:
            if net.node_capacitance_f is None or not net.node_bus.size:
                raise
            q_node = omega * float(np.max(net.node_c_f)) * net.voltage_v**2
            raise OperatingPointError(
                exc.key,
                f"{exc.rule} (at the dynamic_network level: its node capacitance at the "
                f"{net.node_bus.size} bus(es) without an inverter draws up to {q_node:.4g} var "
                "each; a smaller [model] node_capacitance_f, or none, may help)",
            ) from None
        if abs(op.omega_rad_s - omega) <= 1e-12 * omega:
            return sys_w, op
        omega = op.omega_rad_s
    raise OperatingPointError(
        "operating_point", "the dynamic-network equilibrium frequency did not converge"
    )


def build_dynamic_model(
    config: Config,
    system: DroopSystem,
    node_capacitance_f: float | None = None,
    epsilon: float = 1.0,
    op: OperatingPoint | None = None,
) -> DynamicModel:
    """The dynamic-network model of `config` at its own equilibrium (see the module docstring).

    `node_capacitance_f` (F): None (default) eliminates the buses without a source and without
    capacitance exactly; a value adds that capacitance at every bus without an inverter. `op`:
    the quasi-static operating point of `system` when already solved (`dynamic_operating_point`).
    """
    net = dynamic_network(config, node_capacitance_f, epsilon)
    sys_w, op = dynamic_operating_point(system, net, op=op)
    lin = linear_network(net, op.omega_rad_s)
    return assemble_dynamic_model(net, sys_w, op, lin, dense_parts)


def branch_phasors(branches: tuple[Branch, ...], v_bus: np.ndarray, omega: float) -> np.ndarray:
    """The steady-state currents (A, at the b end) of R-L `branches` at the bus voltages
    `v_bus` (V) and angular frequency `omega` (rad/s): (v_a/ratio − v_b)/(R + jωL)."""
    return np.array(
        [
            (v_bus[b.a] / b.ratio - (v_bus[b.b] if b.b != GROUND else 0))
            / complex(b.r_ohm, omega * b.l_h)
            for b in branches
        ],
        complex,
    )


def dynamic_state_count(net: DynamicNetwork) -> int:
    """m, the number of states of the dynamic-network level of `net`."""
    return 3 * net.inverter_bus.size + 2 * (net.current_basis_sparse.shape[1] + net.node_bus.size)


def gain_parts(
    lin: LinearNetwork, e: np.ndarray, z0: np.ndarray, m: int, ops: ArrayOps = DENSE
) -> tuple[Any, Any, Any, Any]:
    """A's gain parts (a0, w, p, v), m × m, read-only, of the linear network `lin` at the
    equilibrium phasors z0 (V and A; `e`: the inverters' voltages, V): dense, or CSR with
    ``ops=SPARSE`` from the sparse `lin` (`droopdesign.model.dynamic_sparse`)."""
    n = lin.n
    cols = _real_columns(lin, m)  # m, and the descriptor build's algebraic unknowns
    f_real = z_columns(ops.realify(lin.f), n, cols, ops)  # network rows
    h_real = z_columns(ops.realify(lin.h), n, cols, ops)  # inverter currents (2n × cols)
    m_real = z_columns(ops.realify(lin.m), n, cols, ops)  # measured voltages (2n × cols)
    z0 = lin.augment(z0)
    cur = lin.h @ z0
    vm = lin.m @ z0
    hd, hq, md, mq = h_real[0::2], h_real[1::2], m_real[0::2], m_real[1::2]
    vr, vi, cr, ci = ops.row_scales(vm.real, vm.imag, cur.real, cur.imag)  # "x * mat": diag(x)·mat
    jp, jq = power_linearization(vr, vi, cr, ci, hd, hq, md, mq)
    a0, w_part, p_part, v_part = ops.droop_rows(e.real, e.imag, jp, jq)
    inv, net_rows = slice(0, 3 * n), slice(3 * n, m)
    return (
        ops.seal(ops.place_rows([(a0, inv), (f_real, net_rows)], m)),
        *(ops.seal(ops.place_rows([(x, inv)], m)) for x in (w_part, p_part, v_part)),
    )  # type: ignore[return-value]


def _real_columns(lin: LinearNetwork, m: int) -> int:
    """The real columns of the parts of `lin` for m states: m, plus 2 per algebraic unknown
    of a descriptor build."""
    return m + 2 * (lin.f.shape[1] - (lin.n + lin.n_rl + lin.n_node))


def constraint_rows(lin: LinearNetwork, m: int) -> Any:
    """The descriptor build's constraint rows, real (2q × (m + 2q)) read-only CSR in the
    state columns of the parts (`gain_parts`); None without a constraint."""
    if lin.constraint is None:
        return None
    return SPARSE.seal(
        z_columns(SPARSE.realify(lin.constraint), lin.n, _real_columns(lin, m), SPARSE)
    )


def dense_parts(
    lin: LinearNetwork, e: np.ndarray, z0: np.ndarray, m: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`gain_parts`, dense m × m."""
    return gain_parts(lin, e, z0, m, DENSE)


def assemble_dynamic_model(
    net: DynamicNetwork,
    sys_w: DroopSystem,
    op: OperatingPoint,
    lin: LinearNetwork,
    parts_of: Callable[[LinearNetwork, np.ndarray, np.ndarray, int], tuple],
) -> DynamicModel:
    """The `DynamicModel` of `net` at its equilibrium `op` (`sys_w`: the system on the network
    at ω*), its linear network `lin` (dense or sparse) and A's parts from `parts_of`
    (`dense_parts`, or the sparse build's: both `gain_parts`)."""
    w = op.omega_rad_s
    n = lin.n
    m = dynamic_state_count(net)
    # equilibrium: e from the power flow, node voltages by Kron recovery, branch currents by Ohm
    v_bus = sys_w.network.bus_voltages(op.e)
    i_rl = branch_phasors(net.current_states, v_bus, w)
    z0 = np.concatenate([op.e, i_rl, v_bus[net.node_bus]])
    x0 = np.zeros(m)
    x0[1 : 3 * n : 3], x0[2 : 3 * n : 3] = op.e.real, op.e.imag
    x0[3 * n :: 2], x0[3 * n + 1 :: 2] = z0[n:].real, z0[n:].imag
    names = [f"{inv}.{s}" for inv in net.inverter_names for s in ("omega", "e_d", "e_q")]
    names += [f"{b.name}.{s}" for b in net.current_states for s in ("i_d", "i_q")]
    names += [f"bus:{net.bus_names[b]}.{s}" for b in net.node_bus for s in ("v_d", "v_q")]
    return DynamicModel(
        network=net,
        linear=lin,
        system=sys_w,
        op=op,
        x0=frozen(x0),
        parts=parts_of(lin, op.e, z0, m),
        state_names=tuple(names),
        constraint=constraint_rows(lin, m),
    )
