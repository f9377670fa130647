"""The ``emt`` backend: three-phase instantaneous (abc) simulation of the droop-controlled network.

Circuit (SPEC §2 conventions: the network data is per phase in ohm, on a line-to-line rms base)
------------------------------------------------------------------------------------------------
- Inverter k is an ideal three-phase voltage source at its bus (behind a coupling impedance:
  at an internal bus joined to its bus, the PCC, by an R-L branch; `droopdesign.network.coupling`),
  v_k,ph = √(2/3)·E_k·cos(ω*·t + δ_k − ph·2π/3), ph = 0, 1, 2 for phases a, b, c; E_k (V) is the
  line-to-line rms magnitude commanded by the droop law. A phasor X of the single-phase
  equivalent maps to x_a(t) = √2·Re(X/√3·e^{jω*t}) (voltages) and the phase current to
  i_a(t) = √2·Re(I_eq/√3·e^{jω*t}) with I_eq = Y·V_LL, phases b and c lagging by 2π/3.
- Lines: series R-L per phase (L = X/ω_nom, ω_nom = 2π·system.frequency_hz); with b_siemens > 0
  a pi section, C = B/ω_nom in total, half at each end. A line with x_ohm = 0 is a resistor.
  A line's ideal transformer (``ratio`` τ at its from end) weights its from-end incidence by
  1/τ (v_from/τ − v_to across, i/τ leaving the from bus) and its from-end C by 1/τ².
- Loads: constant impedances sized at the nominal voltage, y = conj(S)/V_nom² (as the phasor
  model); Z = 1/y = R + jX is an R-L branch to the neutral when q_var > 0 (L = X/ω_nom), a
  resistor when q_var = 0, and y = G + jB with q_var < 0 a shunt capacitor C = B/ω_nom in
  parallel with a resistor 1/G (none when p_w = 0), as the dynamic levels model it.
  Load-scale events scale y; a line trip opens the line and its shunt capacitors.
- Buses with shunt capacitance and no inverter carry their node voltage as a state. At an
  inverter bus the capacitance sits across the ideal source: its current C·dv/dt is computed
  exactly from the source's analytic derivative (with dE/dt from the droop law) and is part of
  the inverter's current. Other buses have algebraic node voltages, solved from KCL: at a bus
  with a resistive branch from Σ i = 0, otherwise from Σ di/dt = 0 over its inductive branches
  (one precomputed linear solve per network). Σ i = 0 at the latter buses is a linear invariant
  of the ODE; at a line trip the inductive currents are projected back onto it with the
  inductance-weighted least-squares correction (flux conservation through the switching).

A grid-following unit (``[inverters.grid_following]``) is a source too, its converter voltage
behind its filter (coupling) inductor given by its component's equations
(`droopdesign.model.components.outer.grid_following`, the same function as the phasor
models') on the instantaneous dq parts, frame at ω*, of its PCC voltage and its inductor's
current, X = √(2/3)·Σ_ph x_ph·e^{−j(ω*t − ph·2π/3)} (`_park`); its source phase voltages
u_ph = √(2/3)·Re(e·e^{j(ω*t − ph·2π/3)}); its Δω, E, δ slots are held. Its node must carry no
capacitance or load (its current is its inductor's).

The three phases share one per-phase linear network, assembled once per segment as
dz/dt = A·z + B·u, i_inv = C·z + D·u + C_src·du/dt, with z the per-phase network state
[inductive branch currents (A), capacitor-node voltages (V), series-load-capacitor voltages (V)]
and u the source phase voltages.

Controller (the phasor model's, `droopdesign.model.phasor`)
-----------------------------------------------------------
Per inverter Δω = ω − ω* (rad/s), E (V, line-to-line rms) and δ (rad)::

    dΔω/dt = −wf·(Δω + ω* − ω0) − kp·wf·(P − P0)        dδ/dt = Δω
    dE/dt  = −wf·(E − E0)       − (kv/c)·wf·(Q − Q0)

This is ω = ω0 − kp·(P_m − P0), E = E0 − (kv/c)·(Q_m − Q0) with P_m, Q_m the first-order
low-pass (corner wf) of P, Q, so the low-pass needs no extra states
(`droopdesign.model.components.droop`). At a set-point step, under ``[droop] setpoint =
"step"`` (the paper's law: P0, Q0 added after the low-pass) Δω and E jump by kp·ΔP0 and
(kv/c)·ΔQ0 at the switching (P_m, Q_m are continuous); under ``"filtered"`` they are continuous
(the step passes the low-pass). With ``epll.filter = "epll"`` the law is algebraic in the
E-PLLs' P, Q (the set-points act at once by construction; ``"filtered"`` is refused there).
P and Q are, per ``scenario.measurement``:

- ``lowpass``: the instantaneous three-phase powers p = Σ v_ph·i_ph and
  q = (1/√3)·[(v_b − v_c)·i_a + (v_c − v_a)·i_b + (v_a − v_b)·i_c]; for a balanced set with the
  current lagging the voltage by φ, q = 3·V·I·sin φ > 0 (an inverter supplying an inductive load),
  the sign of the phasor model's Q = Im(V·conj(I)). The dE/dt part of a source-bus capacitor's
  current contributes exactly nothing to q (Σ sin θ_ph·cos θ_ph = 0 for a balanced source), so q
  is evaluated without it and dE/dt has no algebraic loop.
- ``epll``: two E-PLLs per inverter (`droopdesign.simulate.epll`, paper eqs. 25–28 with the
  error factor), one on the phase-a voltage at the inverter bus with the gains of
  ``scenario.epll`` (k2 = ωn²/A0, k3 = 2ξωn/A0), one on the phase-a inverter current with the
  same k1, ξ, ωn but k2, k3 normalized by the operating point's phase-current peak
  √(2/3)·|S|/|E| (A) instead of A0, so that its loop has the design ωn at the operating point.
  Â is an rms amplitude (the E-PLL's model is √2·Â·cos φ̂), so
  P = 3·Â_v·Â_i·cos(φ̂_v − φ̂_i) and Q = 3·Â_v·Â_i·sin(φ̂_v − φ̂_i). With ``epll.chain =
  "three_phase"`` each of the two is a three-phase E-PLL on the abc voltages (currents), the
  mean (``epll.combine = "average"``) or the sum (``"sum"``) of the three phases' updates on
  one set of states (`epll_chain_rhs`): no double-frequency ripple. With ``epll.filter =
  "epll"`` the gains are `filter_gains`' (k1 from wf; ωn = wf with ``phase_loop = "wf"``).

Initialization
--------------
The run starts at t = 0 from the computed equilibrium `op` (not, as in the paper, after 500 ms
from zero): Δω = 0, E and δ from `op.e`; the network state is the exact periodic steady state of
the abc circuit driven by the equilibrium source voltages at ω* (the phasor solution
(jω*·I − A)⁻¹·B·U), and the E-PLLs are locked onto the resulting phase-a voltage and current
(Â = rms amplitude, Δω̂ = 0, ψ̂ = phase). In ``dispatch`` mode ω* = ω_nom and this is an exact
equilibrium of the EMT model; in ``droop`` mode the reactances at ω* ≠ ω_nom differ slightly
from the quasi-static network's, and the run drifts to the EMT model's own nearby equilibrium.

State vector (``SimulationResult.states``)
------------------------------------------
[Δω, E, δ] per inverter (3n), then z for phase a, b, c (3·n_z), then for ``epll`` per inverter
[Â_v (V rms), Δω̂_v, ψ̂_v, Â_i (A rms), Δω̂_i, ψ̂_i] (6n), with Δω̂ = ω̂ − ω* and ψ̂ = φ̂ − ω*·t;
see `EmtSimulator.state_names`.

Solvers: ``cvodes`` (a casadi SX right-hand side integrated by SUNDIALS CVODES, BDF) and
``scipy`` (an independent numpy right-hand side: DOP853, or Radau when the network is stiff,
see `STIFF_RAD_S`), both on the one integration loop of every backend
(`droopdesign.simulate.integrate`): scipy checks for divergence every 50 ms, CVODES at the end
of each segment (`CVODES_PIECE_S`); a run is stopped and marked ``diverged`` when an inverter
voltage leaves ``DIVERGENCE_PU`` × nominal or its frequency deviation exceeds
``DIVERGENCE_FREQ_REL`` × nominal; a solver failure is ``failed``, with the trajectory up to
the failed piece. The run is judged on the level with network dynamics that models its
measurement (``SimulationResult.level``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from functools import partial
from types import MappingProxyType, ModuleType
from typing import Any

import casadi as ca
import numpy as np

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.config import Config, EpllSpec, SimulationSpec
from droopdesign.errors import ConfigError
from droopdesign.model import DroopSystem, OperatingPoint
from droopdesign.model.components import base
from droopdesign.model.components.base import (
    Context,
    Equilibrium,
    casadi_module,
    numpy_columns,
)
from droopdesign.model.components.droop import DroopLaw, droop_law
from droopdesign.model.components.epll import (
    EpllGains,
    algebraic_droop,
    chain_signals,
    epll_chain_rhs,
    input_gain,
    power_scale,
)
from droopdesign.model.components.outer.droop import Droop
from droopdesign.model.components.registry import component_class
from droopdesign.model.dynamic_epll import (
    EpllLoopGains,
    operating_point_current_peaks,
    operating_point_voltage_peaks,
)
from droopdesign.network import expand_coupling
from droopdesign.simulate.integrate import (
    MX_MIN_INVERTERS,
    STIFF_RAD_S,
    CasadiRhs,
    IntegratorCache,
    Problem,
    SegmentModel,
    Trajectory,
    content_digest,
    integrate,
)
from droopdesign.simulate.result import SimulationResult
from droopdesign.simulate.schedule import (
    Segment,
    check_algebraic_setpoints,
    segment_entries,
    segments,
)

SQ23 = math.sqrt(2.0 / 3.0)
SQ3 = math.sqrt(3.0)
SQ2 = math.sqrt(2.0)
#: Phase shifts of phases a, b, c (rad).
PHASE_SHIFT = np.array([0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0])
#: CVODES integrates an EMT segment in one piece: a CVODES restart within a segment leaves an
#: offset of the order of the tolerances in the settled signals (at rtol 1e-8, atol 1e-6 on
#: the paper's case 1.5e-3 var of 5.5 kvar; tests/test_emt.py holds the run before a step
#: to 2e-5 of the step, 5.2e-3 var), so a CVODES divergence is seen at the segment's end
#: (scipy checks every 50 ms: it does not restart).
CVODES_PIECE_S = math.inf


@dataclass(frozen=True)
class _Branch:
    """A per-phase branch from bus `a` to bus `b` (−1: the neutral)."""

    kind: str  # "line" or "load"
    index: int  # line index, or bus index of a load
    a: int
    b: int
    state: int  # index of its current in z (inductive) or −1 (resistive)
    series_cap: int  # index of its series-capacitor voltage in z, or −1


@dataclass(frozen=True)
class _Topology:
    """What stays fixed over a run: buses, branch types and the layout of z."""

    n_bus: int
    src_bus: np.ndarray  # (n,) bus of each inverter
    meas_bus: np.ndarray  # (n,) bus where each inverter's power is measured (network.coupling)
    cap_bus: np.ndarray  # buses whose voltage is a state (no inverter, shunt capacitance)
    branches: tuple[_Branch, ...]
    shunt_load_bus: tuple[int, ...]  # buses whose load is a pure shunt capacitor
    load_bus: tuple[int, ...]  # buses with a load (output order)
    n_ind: int
    n_sc: int

    @property
    def n_z(self) -> int:
        return self.n_ind + self.cap_bus.size + self.n_sc


@dataclass(frozen=True)
class EmtNetwork:
    """The per-phase linear network of one segment.

    dz/dt = a·z + b·u; inverter currents i = c·z + d·u + diag(c_src)·du/dt (A, flowing out of the
    source into the network); bus voltages v = ez·z + eu·u (V, phase), and at the measurement
    points (the PCCs) v_m = mz·z + mu·u (mu = I, mz = 0 without coupling); load currents
    i_load = hz·z + hu·u + hd·du/dt (A). ``kcl`` (rows over z) are the current invariants
    Σ i = 0 of the buses whose voltage follows from Σ di/dt = 0; ``inductance`` (H, 0 where z is
    not the current of a closed branch) weights their projection; ``current`` marks the entries
    of z that are inductive branch currents, ``active`` those of closed branches.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    c_src: np.ndarray
    ez: np.ndarray
    eu: np.ndarray
    hz: np.ndarray
    hu: np.ndarray
    hd: np.ndarray
    kcl: np.ndarray
    inductance: np.ndarray
    current: np.ndarray
    active: np.ndarray
    mz: np.ndarray
    mu: np.ndarray

    def steady_state(self, omega: float, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Phasors (phase-a, rms) of z and of the inverter currents driven by source phasors `u`
        (V, phase-a rms) at `omega` (rad/s)."""
        z = np.linalg.solve(1j * omega * np.eye(self.a.shape[0]) - self.a, self.b @ u)
        return z, self.c @ z + self.d @ u + self.c_src * (1j * omega * u)

    def project(self, z: np.ndarray) -> np.ndarray:
        """z (n_z, 3) with open branches' currents zeroed and the KCL invariants restored."""
        z = np.where((self.current & ~self.active)[:, None], 0.0, z)
        if self.kcl.shape[0] == 0:
            return z
        w = np.divide(1.0, self.inductance, out=np.zeros_like(self.inductance), where=self.active)
        kw = self.kcl * w[None, :]
        return z - kw.T @ np.linalg.solve(kw @ self.kcl.T, self.kcl @ z)


def _topology(config: Config, system: DroopSystem) -> _Topology:
    config = expand_coupling(config)
    net = system.network
    n_bus = len(net.bus_names)
    index = {b: k for k, b in enumerate(net.bus_names)}
    src = np.asarray(net.inverter_bus, int)
    y_load = np.asarray(net.load_admittance)
    cap = np.zeros(n_bus)  # > 0 where a bus has shunt capacitance (only the sign is used)
    for ln in config.lines:
        cap[index[ln.from_bus]] += ln.b_siemens
        cap[index[ln.to_bus]] += ln.b_siemens
    branches: list[_Branch] = []
    n_ind = 0
    rc_loads: list[int] = []
    shunt: list[int] = []
    for i, ln in enumerate(config.lines):
        a, b = index[ln.from_bus], index[ln.to_bus]
        if ln.x_ohm > 0:
            branches.append(_Branch("line", i, a, b, n_ind, -1))
            n_ind += 1
        else:
            branches.append(_Branch("line", i, a, b, -1, -1))
    for k, y in enumerate(y_load):
        if y == 0:
            continue
        if y.imag < 0:  # q > 0: R-L
            branches.append(_Branch("load", k, k, -1, n_ind, -1))
            n_ind += 1
        elif y.imag == 0:  # resistor
            branches.append(_Branch("load", k, k, -1, -1, -1))
        else:  # q < 0: a shunt capacitor, in parallel with a resistor where p > 0
            shunt.append(k)
            cap[k] += y.imag
            if y.real > 0:
                branches.append(_Branch("load", k, k, -1, -1, -1))
    cap_bus = np.array([k for k in range(n_bus) if cap[k] > 0 and k not in set(src.tolist())])
    cap_bus = cap_bus.astype(int)
    n_cap = cap_bus.size
    for j, ib in enumerate(rc_loads):  # series capacitors come after the capacitor nodes
        br = branches[ib]
        branches[ib] = _Branch(br.kind, br.index, br.a, br.b, -1, n_ind + n_cap + j)
    return _Topology(
        n_bus=n_bus,
        src_bus=src,
        meas_bus=np.asarray(net.measure_bus, int),
        cap_bus=cap_bus,
        branches=tuple(branches),
        shunt_load_bus=tuple(shunt),
        load_bus=tuple(k for k, b in enumerate(config.buses) if b.load is not None),
        n_ind=n_ind,
        n_sc=len(rc_loads),
    )


@dataclass(frozen=True)
class _Nodes:
    """Where every bus voltage lives in w = [z, u, v_float] (z: network state, u: source phase
    voltages, v_float: the algebraic node voltages)."""

    src_of: dict[int, int]  # bus → inverter
    cap_of: dict[int, int]  # bus → its capacitor-node voltage's index among the nodes
    flt: tuple[int, ...]  # buses with an algebraic voltage
    flt_of: dict[int, int]  # bus → its index in `flt`
    nw: int  # size of w
    vw: np.ndarray  # (n_bus, nw) bus voltages over w


def _nodes(topo: _Topology) -> _Nodes:
    n = topo.src_bus.size
    nb, nz, n_ind = topo.n_bus, topo.n_z, topo.n_ind
    src_of = {int(s): k for k, s in enumerate(topo.src_bus)}
    cap_of = {int(s): k for k, s in enumerate(topo.cap_bus)}
    flt = [k for k in range(nb) if k not in src_of and k not in cap_of]
    flt_of = {k: j for j, k in enumerate(flt)}
    nf = len(flt)
    nw = nz + n + nf
    # node voltages over w = [z, u, v_float]
    vw = np.zeros((nb, nw))
    for k in range(nb):
        if k in src_of:
            vw[k, nz + src_of[k]] = 1.0
        elif k in cap_of:
            vw[k, n_ind + cap_of[k]] = 1.0
        else:
            vw[k, nz + n + flt_of[k]] = 1.0
    return _Nodes(src_of, cap_of, tuple(flt), flt_of, nw, vw)


def _node_capacitance(
    config: Config,
    topo: _Topology,
    load_y: np.ndarray,
    tripped: set[str],
    omega_nom: float,
    event_key: str,
) -> np.ndarray:
    """The node capacitances (F) of every bus in this segment.

    Raises
    ------
    ConfigError
        Naming `event_key`, when a capacitor node loses all its capacitance.
    """
    index = {b.name: k for k, b in enumerate(config.buses)}
    cap = np.zeros(topo.n_bus)
    for ln in config.lines:
        if ln.name not in tripped:  # the from end's B/2 sits behind the line's transformer
            cap[index[ln.from_bus]] += 0.5 * ln.b_siemens / omega_nom / ln.ratio**2
            cap[index[ln.to_bus]] += 0.5 * ln.b_siemens / omega_nom
    for k in topo.shunt_load_bus:
        cap[k] += load_y[k].imag / omega_nom
    for k in topo.cap_bus:
        if cap[k] <= 0:
            raise ConfigError(
                event_key,
                f"emt: bus {config.buses[k].name!r} loses all its shunt capacitance "
                "(a trip or load scale to 0 changes the circuit's state set; not supported)",
            )
    return cap


@dataclass(frozen=True)
class _BranchRows:
    """Every branch's current and, for an inductive one, its di/dt, as rows over w."""

    inductance: np.ndarray  # (nz,) H, where z is the current of a closed branch
    current: np.ndarray  # (nz,) bool: z is an inductive branch current
    active: np.ndarray  # (nz,) bool: ... of a closed branch
    cur_rows: tuple[np.ndarray | None, ...]  # per branch: its current over w (None: open)
    ddt_rows: dict[int, np.ndarray]  # state index → di/dt over w
    has_res: np.ndarray  # (n_bus,) bool: the bus has a resistive branch
    incs: tuple[np.ndarray, ...]  # per branch: its incidence over the buses


def _branch_rows(
    config: Config,
    topo: _Topology,
    load_y: np.ndarray,
    tripped: set[str],
    omega_nom: float,
    nodes: _Nodes,
) -> _BranchRows:
    nb, nz, nw = topo.n_bus, topo.n_z, nodes.nw
    inductance = np.zeros(nz)
    current = np.zeros(nz, bool)
    active = np.zeros(nz, bool)
    cur_rows: list[np.ndarray | None] = []
    ddt_rows: dict[int, np.ndarray] = {}
    has_res = np.zeros(nb, bool)
    incs: list[np.ndarray] = []
    for br in topo.branches:
        inc = np.zeros(nb)
        inc[br.a] = 1.0
        if br.b >= 0:
            inc[br.b] = -1.0
        if br.kind == "line":
            ln = config.lines[br.index]
            on = ln.name not in tripped
            r, x = ln.r_ohm, ln.x_ohm
            inc[br.a] = 1.0 / ln.ratio  # v_a/ratio − v_b across; i/ratio leaves bus a
        else:
            y = load_y[br.index]
            on = y != 0
            zl = 1.0 / y if on else 0j
            r, x = zl.real, zl.imag
            if y.imag > 0:  # the resistor beside a capacitive load's shunt capacitor
                r, x = 1.0 / y.real, 0.0
        incs.append(inc)
        if br.state >= 0:
            current[br.state] = True
            inductance[br.state] = x / omega_nom if on else 0.0
        if not on:
            cur_rows.append(None)
            continue
        drop = inc @ nodes.vw
        if br.state >= 0:
            active[br.state] = True
            row = np.zeros(nw)
            row[br.state] = 1.0
            cur_rows.append(row)
            ddt = drop.copy()
            ddt[br.state] -= r
            ddt_rows[br.state] = ddt / (x / omega_nom)
        else:
            row = drop.copy()
            if br.series_cap >= 0:
                row[br.series_cap] -= 1.0
            cur_rows.append(row / r)
            has_res[br.a] = True
            if br.b >= 0:
                has_res[br.b] = True
    return _BranchRows(inductance, current, active, tuple(cur_rows), ddt_rows, has_res, tuple(incs))


def _leaving(rows: _BranchRows, k: int, nw: int) -> np.ndarray:
    """Net branch current leaving bus k (row over w)."""
    out = np.zeros(nw)
    for inc, row in zip(rows.incs, rows.cur_rows, strict=True):
        if row is not None and inc[k] != 0:
            out += inc[k] * row
    return out


def _eliminate_floating(
    topo: _Topology, nodes: _Nodes, rows: _BranchRows
) -> tuple[np.ndarray, np.ndarray]:
    """The algebraic node voltages as a map of [z, u] (KCL: Σ i = 0 at a bus with a resistive
    branch, Σ di/dt = 0 otherwise), and the KCL invariants (rows over z) of the latter.

    Raises
    ------
    ConfigError
        When those voltages are not determined.
    """
    n, nz, nw = topo.src_bus.size, topo.n_z, nodes.nw
    kcl_rows = []
    m = np.zeros((len(nodes.flt), nw))
    for k in nodes.flt:
        if rows.has_res[k]:
            m[nodes.flt_of[k]] = _leaving(rows, k, nw)
        else:
            row = np.zeros(nw)
            kc = np.zeros(nz)
            for inc, br in zip(rows.incs, topo.branches, strict=True):
                if br.state >= 0 and rows.active[br.state] and inc[k] != 0:
                    row += inc[k] * rows.ddt_rows[br.state]
                    kc[br.state] = inc[k]
            m[nodes.flt_of[k]] = row
            if kc.any():
                kcl_rows.append(kc)
    if nodes.flt:
        mf = m[:, nz + n :]
        if not np.all(np.isfinite(mf)) or np.linalg.cond(mf) > 1e12:
            raise ConfigError(
                "buses",
                "emt: the buses without inverter or capacitance have no determined voltage "
                "(a bus left without branches, or a floating part of the network)",
            )
        f = -np.linalg.solve(mf, m[:, : nz + n])
    else:
        f = np.zeros((0, nz + n))
    return f, np.array(kcl_rows).reshape(-1, nz)


def _emt_network(
    config: Config,
    topo: _Topology,
    load_y: np.ndarray,
    tripped: set[str],
    omega_nom: float,
    event_key: str = "simulation.events",
) -> EmtNetwork:
    """Assemble the per-phase matrices of one segment (see `EmtNetwork`)."""
    config = expand_coupling(config)
    n = topo.src_bus.size
    nb, nz, n_ind = topo.n_bus, topo.n_z, topo.n_ind
    nodes = _nodes(topo)
    cap = _node_capacitance(config, topo, load_y, tripped, omega_nom, event_key)
    rows = _branch_rows(config, topo, load_y, tripped, omega_nom, nodes)
    f, kcl = _eliminate_floating(topo, nodes, rows)

    def sub(row: np.ndarray) -> np.ndarray:
        return row[: nz + n] + row[nz + n :] @ f

    full = np.zeros((nz, nz + n))
    for state, ddt in rows.ddt_rows.items():
        full[state] = sub(ddt)
    for j, k in enumerate(topo.cap_bus):
        full[n_ind + j] = -sub(_leaving(rows, int(k), nodes.nw)) / cap[k]
    for br, row in zip(topo.branches, rows.cur_rows, strict=True):
        if br.series_cap >= 0 and row is not None:
            zl = 1.0 / load_y[br.index]
            c_s = 1.0 / (omega_nom * -zl.imag)
            full[br.series_cap] = sub(row) / c_s
    inv = np.array([sub(_leaving(rows, int(s), nodes.nw)) for s in topo.src_bus])
    vbus = np.array([sub(nodes.vw[k]) for k in range(nb)])
    hl, hd = _load_rows(topo, nodes, rows, full, sub, load_y, omega_nom)
    return EmtNetwork(
        a=full[:, :nz],
        b=full[:, nz:],
        c=inv[:, :nz],
        d=inv[:, nz:],
        c_src=cap[topo.src_bus],
        ez=vbus[:, :nz],
        eu=vbus[:, nz:],
        hz=hl[:, :nz],
        hu=hl[:, nz:],
        hd=hd,
        kcl=kcl,
        inductance=rows.inductance,
        current=rows.current,
        active=rows.active,
        mz=vbus[topo.meas_bus, :nz],
        mu=vbus[topo.meas_bus, nz:],
    )


def _load_rows(
    topo: _Topology,
    nodes: _Nodes,
    rows: _BranchRows,
    full: np.ndarray,
    sub: Callable[[np.ndarray], np.ndarray],
    load_y: np.ndarray,
    omega_nom: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The load currents i_load = hl·[z, u] + hd·du/dt (A), as (hl, hd)."""
    n, nz = topo.src_bus.size, topo.n_z
    nl = len(topo.load_bus)
    hl = np.zeros((nl, nz + n))
    hd = np.zeros((nl, n))
    for j, k in enumerate(topo.load_bus):
        if k in topo.shunt_load_bus:  # the capacitor (a resistor beside it follows)
            c_load = load_y[k].imag / omega_nom
            if k in nodes.src_of:
                hd[j, nodes.src_of[k]] = c_load
            else:
                hl[j] = c_load * full[topo.n_ind + nodes.cap_of[k]]
        for br, row in zip(topo.branches, rows.cur_rows, strict=True):
            if br.kind == "load" and br.index == k and row is not None:
                hl[j] += sub(row)
    return hl, hd


@dataclass(frozen=True)
class _Model:
    """Constants of one run."""

    n: int
    n_z: int
    coupled: bool  # some inverter is measured at a PCC behind a coupling impedance
    epll: bool
    omega_star: float
    omega0: np.ndarray
    e0: np.ndarray
    kp: np.ndarray
    kv: np.ndarray  # against the line-to-line rms magnitude
    wf: np.ndarray
    gains_v: EpllGains
    gains_i: EpllGains
    spec: EpllSpec = EpllSpec()  # the chain: which signals the E-PLLs read (chain_signals)
    epll_filter: bool = False  # epll.filter = "epll": no low-pass, the droop law is algebraic
    following: _Following | None = None  # the grid-following units, if any
    outer: Droop = Droop()  # the outer control ([droop] law): its law in the polar states
    outer_params: tuple[tuple[str, np.ndarray], ...] = ()  # its parameters (Droop.parameters)

    @property
    def n_outer(self) -> int:
        """The outer control's states beyond Δω, E, δ per inverter (`Droop.polar_states`)."""
        return len(self.outer.polar_states)

    @property
    def outer_offset(self) -> int:
        """Where the outer control's own states start (after the E-PLLs')."""
        return 3 * self.n + 3 * self.n_z + (6 * self.n if self.epll else 0)

    @property
    def gfl_offset(self) -> int:
        """Where the grid-following units' states start (after the outer control's own)."""
        return self.outer_offset + self.n_outer * self.n

    @property
    def n_x(self) -> int:
        return self.gfl_offset + (0 if self.following is None else self.following.size)

    def outer_extra(self, x: Any, rows: bool) -> list:
        """The outer control's own states of `x` ((N, n_x) numpy rows, or a casadi column),
        each per inverter."""
        k, off = self.n_outer, self.outer_offset
        if rows:
            return [x[:, off + j : off + k * self.n : k] for j in range(k)]
        return [x[off + j : off + k * self.n : k] for j in range(k)]


@dataclass(frozen=True)
class _Following:
    """The grid-following units of a run: their component's equations
    (`droopdesign.model.components.outer.grid_following`) on the instantaneous dq parts
    (Park, frame at ω*) of their PCC voltages and currents, their converter voltages the
    sources' (their own Δω, E, δ slots are held). `params`: name → (g,) values (P0, Q0 from
    each segment's set-points)."""

    idx: np.ndarray
    comp: Any
    params: Mapping[str, np.ndarray]

    @property
    def size(self) -> int:
        """The number of its states."""
        return self.idx.size * len(self.comp.states)


def _park(xph: Any, th: Any, xp: Any) -> tuple[Any, Any]:
    """(d, q) of the frame-ω* phasor (LL rms scale) of phase quantities: X = √(2/3)·Σ_ph
    x_ph·e^{−j(θ* − ph·2π/3)} (`xph`: a list of the three phases' arrays)."""
    cs = [xp.cos(th - float(sh)) for sh in PHASE_SHIFT]
    sn = [xp.sin(th - float(sh)) for sh in PHASE_SHIFT]
    d = SQ23 * sum(x * c for x, c in zip(xph, cs, strict=True))
    q = -SQ23 * sum(x * c for x, c in zip(xph, sn, strict=True))
    return d, q


def _following_outputs(
    fol: _Following, xp: Any, block: Any, p0: Any, q0: Any, io: tuple, omega: float
) -> tuple[dict[str, Any], Context]:
    """The units' outputs (Δω, e) from their state block and their currents (d, q)."""
    comp, r = fol.comp, fol.idx.size
    params = {k: xp.param(v) for k, v in fol.params.items()} | {"p0": p0, "q0": q0}
    sig: dict[str, Any] = {base.IO_D: io[0], base.IO_Q: io[1]}
    ctx = Context(xp, comp.unpack(xp, block, r), params, omega, sig.__getitem__, {})
    return comp.outputs(ctx), ctx


def _np_eval(
    mdl: _Model, net: EmtNetwork, t: np.ndarray, x: np.ndarray, par: np.ndarray
) -> dict[str, np.ndarray]:
    """Right-hand side and signals, numpy, vectorized over the rows of `x` (N, n_x) at `t` (N,)."""
    n, nz = mdl.n, mdl.n_z
    dw, e, dl = x[:, 0 : 3 * n : 3], x[:, 1 : 3 * n : 3], x[:, 2 : 3 * n : 3]
    law = _np_law(mdl, par)
    if mdl.epll_filter:
        dw, e = algebraic_droop(law, *_epll_power(mdl, x, np))
    th = mdl.omega_star * t[:, None, None] + dl[:, :, None] - PHASE_SHIFT
    cs, sn = np.cos(th), np.sin(th)
    u = SQ23 * e[:, :, None] * cs  # (N, n, 3)
    ud0 = -SQ23 * (e * (mdl.omega_star + dw))[:, :, None] * sn
    z = x[:, 3 * n : 3 * n + 3 * nz].reshape(-1, 3, nz).transpose(0, 2, 1)  # (N, nz, 3)
    fol = mdl.following
    if fol is not None:  # their converter voltages from their currents (network states)
        p0, q0 = par[:, :n], par[:, n:]
        fctx, dw, e = _np_following_sources(mdl, net, t, x, z, p0, q0, u, ud0, dw, e)
    dz = net.a @ z + net.b @ u
    iq = net.c @ z + net.d @ u + net.c_src[:, None] * ud0
    vm = net.mz @ z + net.mu @ u if mdl.coupled else u  # voltages at the measurement points
    q = _inst_q(vm, iq)  # exact: the dE/dt part of a source capacitor's current adds nothing
    if mdl.epll:
        xe = x[:, 3 * n + 3 * nz : 3 * n + 3 * nz + 6 * n]
        av, wv, pv, ai, wi, pi_ = (xe[:, j::6] for j in range(6))
        pm, qm = _epll_power(mdl, x, np)
    else:
        qm = q
    extra, par_o = mdl.outer_extra(x, True), dict(mdl.outer_params)
    de = mdl.outer.polar_magnitude(law, par_o, e, qm, extra) if not mdl.epll_filter else 0.0 * e
    if fol is not None:
        de[:, fol.idx] = 0.0
    ud = ud0 + SQ23 * de[:, :, None] * cs
    cur = iq + net.c_src[:, None] * SQ23 * de[:, :, None] * cs
    p = np.sum(vm * cur, axis=2)
    if not mdl.epll:
        pm = p
    ddw = mdl.outer.polar_frequency(law, par_o, dw, pm, extra) if not mdl.epll_filter else 0.0 * dw
    out = np.empty_like(x)
    out[:, 0 : 3 * n : 3] = ddw  # with the E-PLL filter the Δω, E slots are unused (held)
    out[:, 1 : 3 * n : 3] = de
    out[:, 2 : 3 * n : 3] = dw
    out[:, 3 * n : 3 * n + 3 * nz] = dz.transpose(0, 2, 1).reshape(-1, 3 * nz)
    if mdl.epll:
        ref = mdl.omega_star * t[:, None]
        xv = chain_signals([vm[:, :, k] for k in range(3)], mdl.spec)
        xi = chain_signals([cur[:, :, k] for k in range(3)], mdl.spec)
        dv = epll_chain_rhs(xv, av, wv, pv, ref, mdl.gains_v, np, mdl.spec.combine)
        di = epll_chain_rhs(xi, ai, wi, pi_, ref, mdl.gains_i, np, mdl.spec.combine)
        for j, d in enumerate((*dv, *di)):
            out[:, 3 * n + 3 * nz + j : 3 * n + 3 * nz + 6 * n : 6] = d
    k_o = mdl.n_outer
    for j, d in enumerate(mdl.outer.polar_extra_rates(law, pm, qm, extra)):
        out[:, mdl.outer_offset + j : mdl.gfl_offset : k_o] = d
    if fol is not None:
        _np_following_rates(mdl, fctx, t, vm, out)
    vb = net.ez @ z + net.eu @ u  # (N, n_bus, 3)
    il = net.hz @ z + net.hu @ u + net.hd @ ud  # (N, n_load, 3)
    return {"dx": out, "p": p, "q": q, "v_bus": vb, "i_load": il, "dw": dw, "e": e}


def _np_following_sources(
    mdl: _Model,
    net: EmtNetwork,
    t: np.ndarray,
    x: np.ndarray,
    z: np.ndarray,
    p0: np.ndarray,
    q0: np.ndarray,
    u: np.ndarray,
    ud0: np.ndarray,
    dw: np.ndarray,
    e: np.ndarray,
) -> tuple[Context, np.ndarray, np.ndarray]:
    """The grid-following units' converter voltages written into the sources `u` (and 0 into
    `ud0`: no capacitance at their nodes, checked) from their states and their inductors'
    currents C_g·z (numpy rows); (their context, Δω and |e| with theirs)."""
    fol = mdl.following
    g, ts = fol.idx, mdl.omega_star * t[None, :]
    ig = net.c[g] @ z  # (N, g, 3)
    io = _park([ig[:, :, k].T for k in range(3)], ts, np)
    blk = x[:, mdl.gfl_offset :].T
    fo, fctx = _following_outputs(
        fol, numpy_columns(), blk, p0[:, g].T, q0[:, g].T, io, mdl.omega_star
    )
    ed, eq_ = fo[base.E_D], fo[base.E_Q]  # (g, N)
    for k in range(3):
        ph = ts - float(PHASE_SHIFT[k])
        u[:, g, k] = (SQ23 * (ed * np.cos(ph) - eq_ * np.sin(ph))).T
    ud0[:, g, :] = 0.0
    dw, e = dw.copy(), e.copy()
    dw[:, g], e[:, g] = fo[base.DW].T, np.hypot(ed, eq_).T
    return fctx, dw, e


def _np_following_rates(
    mdl: _Model, fctx: Context, t: np.ndarray, vm: np.ndarray, out: np.ndarray
) -> None:
    """The grid-following units' rates into `out` (their droop slots held) from their PCC
    voltages `vm` (N, n, 3)."""
    fol, n = mdl.following, mdl.n
    g = fol.idx
    for j in range(3):
        out[:, j : 3 * n : 3][:, g] = 0.0
    vmd, vmq = _park([vm[:, g, k].T for k in range(3)], mdl.omega_star * t[None, :], np)
    sig = {base.VM_D: vmd, base.VM_Q: vmq}
    sig |= {k: fctx.signal(k) for k in (base.IO_D, base.IO_Q)}
    rates = fol.comp.rates(fctx._replace(signal=sig.__getitem__))
    out[:, mdl.gfl_offset :] = fol.comp.pack(numpy_columns(), rates, g.size).T


def _np_law(mdl: _Model, par: np.ndarray) -> DroopLaw:
    """The droop law of the run (numpy) at the set-points `par` = [P0 (W); Q0 (var)] (rows)."""
    n = mdl.n
    p0, q0 = par[:, :n], par[:, n:]
    return DroopLaw(mdl.kp, mdl.kv, mdl.wf, mdl.omega_star - mdl.omega0, p0, q0, mdl.e0)


def _filter_watch(mdl: _Model, par: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(|E| (V), Δω (rad/s)) of state rows `x` (N, n_x), each (N, n), with the E-PLL as the
    filter: the algebraic droop law of the E-PLLs' powers at the segment's set-points `par`
    (the Δω and E slots of the state are held, so the divergence check must not read them)."""
    dw, e = algebraic_droop(_np_law(mdl, par), *_epll_power(mdl, x, np))
    return np.abs(e), dw


def _epll_power(mdl: _Model, x: Any, xp: ModuleType) -> tuple[Any, Any]:
    """(P_m, Q_m) of the E-PLL states of `x` (rows of a numpy (N, n_x) array, or casadi SX)."""
    off = 3 * mdl.n + 3 * mdl.n_z
    if xp is np:
        xe = [x[:, off + j : off + 6 * mdl.n : 6] for j in range(6)]
    else:
        xe = [x[off + j : off + 6 * mdl.n : 6] for j in range(6)]
    s = power_scale(mdl.spec) * xe[0] * xe[3]
    return s * xp.cos(xe[2] - xe[5]), s * xp.sin(xe[2] - xe[5])


def _inst_q(v: np.ndarray, i: np.ndarray) -> np.ndarray:
    """Instantaneous three-phase q (var) of phase arrays (..., 3)."""
    return np.sum((np.roll(v, -1, axis=-1) - np.roll(v, -2, axis=-1)) * i, axis=-1) / SQ3


def _casadi_rhs(mdl: _Model, net: EmtNetwork) -> CasadiRhs:
    """dx/dt(t, x, p) as casadi SX (MX from `MX_MIN_INVERTERS` inverters on), p = [P0 (W);
    Q0 (var)]."""
    n, nz = mdl.n, mdl.n_z
    sym = ca.MX if n >= MX_MIN_INVERTERS else ca.SX
    t = sym.sym("t")
    x = sym.sym("x", mdl.n_x)
    par = sym.sym("p", 2 * n)
    dw, e, dl = x[0 : 3 * n : 3], x[1 : 3 * n : 3], x[2 : 3 * n : 3]
    ws = mdl.omega_star
    p0, q0 = par[:n], par[n:]
    wf, kp, kv = ca.DM(mdl.wf), ca.DM(mdl.kp), ca.DM(mdl.kv)
    law = DroopLaw(kp, kv, wf, ca.DM(ws - mdl.omega0), p0, q0, ca.DM(mdl.e0))
    if mdl.epll_filter:
        dw, e = algebraic_droop(law, *_epll_power(mdl, x, ca))
    th = [ws * t + dl - float(s) for s in PHASE_SHIFT]
    cs = [ca.cos(a) for a in th]
    z = ca.reshape(x[3 * n : 3 * n + 3 * nz], nz, 3)
    fol = mdl.following
    hold = lambda v: v  # noqa: E731 - the droop slots' rates, held at grid-following units
    if fol is not None:  # their converter voltages from their currents (network states)
        fctx, keep, u, ud0 = _casadi_following(mdl, net, sym, x, z, par, t, e, dw, th)
        hold = lambda v: keep * v  # noqa: E731
    else:
        u = ca.horzcat(*[SQ23 * e * c for c in cs])
        ud0 = ca.horzcat(*[-SQ23 * e * (ws + dw) * ca.sin(a) for a in th])
    dz = ca.mtimes(ca.DM(net.a), z) + ca.mtimes(ca.DM(net.b), u)
    csrc = ca.DM(np.diag(net.c_src))
    iq = ca.mtimes(ca.DM(net.c), z) + ca.mtimes(ca.DM(net.d), u) + ca.mtimes(csrc, ud0)
    vm = ca.mtimes(ca.DM(net.mz), z) + ca.mtimes(ca.DM(net.mu), u) if mdl.coupled else u
    q = sum((vm[:, (k + 1) % 3] - vm[:, (k + 2) % 3]) * iq[:, k] for k in range(3)) / SQ3
    if mdl.epll:
        xe = x[3 * n + 3 * nz : 3 * n + 3 * nz + 6 * n]
        av, wv, pv, ai, wi, pi_ = (xe[j::6] for j in range(6))
        pm, qm = _epll_power(mdl, x, ca)
    else:
        qm = q
    extra = mdl.outer_extra(x, False)
    par_o = {k: ca.DM(v) for k, v in mdl.outer_params}
    de = mdl.outer.polar_magnitude(law, par_o, e, qm, extra) if not mdl.epll_filter else 0 * e
    de = hold(de)
    cur = iq + ca.mtimes(csrc, ca.horzcat(*[SQ23 * de * c for c in cs]))
    p = sum(vm[:, k] * cur[:, k] for k in range(3))
    if not mdl.epll:
        pm = p
    ddw = mdl.outer.polar_frequency(law, par_o, dw, pm, extra) if not mdl.epll_filter else 0 * dw
    ddw = hold(ddw)
    parts = [ca.reshape(ca.horzcat(ddw, de, hold(dw)).T, 3 * n, 1), ca.reshape(dz, 3 * nz, 1)]
    if mdl.epll:
        gv = EpllGains(ca.DM(mdl.gains_v.k1), ca.DM(mdl.gains_v.k2), ca.DM(mdl.gains_v.k3))
        gi = EpllGains(ca.DM(mdl.gains_i.k1), ca.DM(mdl.gains_i.k2), ca.DM(mdl.gains_i.k3))
        xv = chain_signals([vm[:, k] for k in range(3)], mdl.spec)
        xi = chain_signals([cur[:, k] for k in range(3)], mdl.spec)
        dv = epll_chain_rhs(xv, av, wv, pv, ws * t, gv, ca, mdl.spec.combine)
        di = epll_chain_rhs(xi, ai, wi, pi_, ws * t, gi, ca, mdl.spec.combine)
        parts.append(ca.reshape(ca.horzcat(*dv, *di).T, 6 * n, 1))
    rates = mdl.outer.polar_extra_rates(law, pm, qm, extra)
    if rates:
        parts.append(ca.reshape(ca.horzcat(*rates).T, mdl.n_outer * n, 1))
    if fol is not None:
        parts.append(_casadi_following_rates(fol, fctx, vm, ws * t))
    return CasadiRhs(x, par, ca.vertcat(*parts), t)


def _casadi_following_rates(fol: _Following, fctx: Context, vm: Any, ts: Any) -> Any:
    """The grid-following units' rates (casadi) from their PCC voltages (rows of `vm`)."""
    g = [int(k) for k in fol.idx]
    vmd, vmq = _park([vm[g, k] for k in range(3)], ts, ca)
    sig = {base.VM_D: vmd, base.VM_Q: vmq}
    sig |= {k: fctx.signal(k) for k in (base.IO_D, base.IO_Q)}
    rates = fol.comp.rates(fctx._replace(signal=sig.__getitem__))
    return fol.comp.pack(fctx.xp, rates, len(g))


def _spread(fol: _Following, n: int, vals: Any) -> Any:
    """The (n × 1) column with the units' `vals` at their rows, zeros elsewhere."""
    g = [int(k) for k in fol.idx]
    sel = ca.DM.triplet(g, list(range(len(g))), [1.0] * len(g), n, len(g))
    return ca.mtimes(sel, vals)


def _casadi_following(
    mdl: _Model,
    net: EmtNetwork,
    sym: Any,
    x: Any,
    z: Any,
    par: Any,
    t: Any,
    e: Any,
    dw: Any,
    th: list,
) -> tuple[Context, Any, Any, Any]:
    """(the grid-following units' context, the (n × 1) mask of the other inverters, the
    sources u (n × 3) with their converter voltages, du/dt without theirs) in casadi."""
    fol, n, ws = mdl.following, mdl.n, mdl.omega_star
    g = [int(k) for k in fol.idx]
    ig = ca.mtimes(ca.DM(net.c[g]), z)  # (g × 3)
    io = _park([ig[:, k] for k in range(3)], ws * t, ca)
    block = x[mdl.gfl_offset : mdl.gfl_offset + fol.size]
    pg, qg = ca.vertcat(*[par[k] for k in g]), ca.vertcat(*[par[n + k] for k in g])
    fo, ctx = _following_outputs(fol, casadi_module(sym), block, pg, qg, io, ws)
    keep = np.ones(n)
    keep[g] = 0.0
    keep = ca.DM(keep)
    ed, eq_ = fo[base.E_D], fo[base.E_Q]
    u = ca.horzcat(*[
        keep * (SQ23 * e * ca.cos(a))
        + _spread(fol, n, SQ23 * (ed * ca.cos(ws * t - sh) - eq_ * ca.sin(ws * t - sh)))
        for a, sh in zip(th, (float(v) for v in PHASE_SHIFT), strict=True)
    ])  # fmt: skip
    ud0 = ca.horzcat(*[keep * (-SQ23 * e * (ws + dw) * ca.sin(a)) for a in th])
    return ctx, keep, u, ud0


class EmtSimulator:
    """The ``emt`` backend (see the module docstring); `solver` is ``cvodes`` or ``scipy``."""

    name = names.EMT
    #: The levels its runs are judged on, one per measurement (`names.judged_level`).
    levels = tuple(dict.fromkeys(names.judged_level(True, m) for m in names.MEASUREMENTS))

    def __init__(self, solver: str = names.CVODES, cache: IntegratorCache | None = None) -> None:
        if solver not in names.SIMULATION_SOLVERS:
            raise ValueError(f"emt solver must be 'cvodes' or 'scipy', got {solver!r}")
        self.solver = solver
        self.cache = cache

    @staticmethod
    def state_names(config: Config, system: DroopSystem, measurement: str) -> tuple[str, ...]:
        """Names of the entries of the state vector (see the module docstring)."""
        config = expand_coupling(config)
        topo = _topology(config, system)
        out = [f"{inv}.{s}" for inv in system.network.inverter_names for s in ("dw", "E", "delta")]
        z = [""] * topo.n_z
        for br in topo.branches:
            label = (
                config.lines[br.index].name
                if br.kind == "line"
                else f"load@{config.buses[br.index].name}"
            )
            if br.state >= 0:
                z[br.state] = f"i[{label}]"
            if br.series_cap >= 0:
                z[br.series_cap] = f"v_series_cap[{label}]"
        for j, k in enumerate(topo.cap_bus):
            z[topo.n_ind + j] = f"v[{config.buses[int(k)].name}]"
        out += [f"{ph}.{s}" for ph in "abc" for s in z]
        if measurement == names.EPLL:
            out += [
                f"{inv}.epll_{s}"
                for inv in system.network.inverter_names
                for s in ("v_amp", "v_dw", "v_psi", "i_amp", "i_dw", "i_psi")
            ]
        outer = component_class("outer", config.droop_law)
        out += [
            f"{inv}.{s.name}" for inv in system.network.inverter_names for s in outer.polar_states
        ]
        return tuple(out)

    def run(
        self,
        config: Config,
        system: DroopSystem,
        op: OperatingPoint,
        scenario: SimulationSpec,
        initial_state: np.ndarray | None = None,
    ) -> SimulationResult:
        """Simulate `scenario` from the equilibrium `op` (or from `initial_state`, shape (n_x,)).

        Raises
        ------
        ConfigError
            For a circuit the EMT model cannot represent (see the module docstring).
        """
        problem = emt_problem(config, system, op, scenario, initial_state)
        run = integrate(problem, scenario, self.solver, self.cache)
        return SimulationResult(
            backend=f"{self.name}/{self.solver}",
            level=names.judged_level(True, scenario.measurement),
            status=run.status,
            t_s=run.t_s,
            outputs=problem.outputs(run),
            states=run.states,
            message=run.message,
            solver_steps=run.steps,
        )


def emt_problem(
    config: Config,
    system: DroopSystem,
    op: OperatingPoint,
    scenario: SimulationSpec,
    initial_state: np.ndarray | None = None,
) -> Problem:
    """The EMT run of `scenario` from `op` (or `initial_state`) as a `Problem` of the loop.

    Raises
    ------
    ConfigError
        For a circuit the EMT model cannot represent (see the module docstring).
    ValueError
        For an `initial_state` of the wrong shape.
    """
    given = config
    config = expand_coupling(config)
    topo = _topology(config, system)
    w_nom = config.system.omega_rad_s
    mdl = _model(config, system, op, scenario, topo)
    base = _emt_network(config, topo, np.asarray(system.network.load_admittance), set(), w_nom)
    segs = segments(config, system, op, scenario)
    nets: list[EmtNetwork] = []
    for k, seg in enumerate(segs):
        same = k > 0 and seg.network is segs[k - 1].network
        load_y = np.asarray(seg.network.load_admittance)
        nets.append(
            nets[-1] if same else _emt_network(config, topo, load_y, set(seg.tripped), w_nom)
        )
    mdl = replace(mdl, following=_following(given, op, scenario, base, nets))
    x = _initial_state(mdl, base, op) if initial_state is None else np.array(initial_state)
    if x.shape != (mdl.n_x,):
        raise ValueError(f"initial_state must have shape ({mdl.n_x},), got {x.shape}")
    if mdl.epll_filter and any(np.any(net.c_src != 0.0) for net in nets):
        raise ConfigError(
            "simulation.epll.filter",
            "'epll' with capacitance at an inverter's bus is not simulated (the source "
            "capacitor's current needs d|E|/dt, which the algebraic droop law does not give)",
        )
    if mdl.epll_filter:
        check_algebraic_setpoints(config, scenario)
    model_key = content_digest(mdl)
    models = [_segment_model(mdl, net, seg, model_key) for seg, net in zip(segs, nets, strict=True)]
    if not mdl.epll_filter:  # with the E-PLL filter Δω, E are algebraic: nothing to jump
        law = droop_law(system, op, config.setpoint)
        entries = segment_entries(law, segs, [m.enter for m in models], polar=True)
        models = [replace(m, enter=e) for m, e in zip(models, entries, strict=True)]
    return Problem(
        name=names.EMT,
        segments=segs,
        models=models,
        x0=x,
        n=system.n,
        polar=True,
        v_nom_v=system.network.voltage_v,
        omega_nom=w_nom,
        outputs=partial(_trajectory_outputs, config, system, mdl, segs, nets, topo),
        cvodes_piece_s=CVODES_PIECE_S,
    )


def _segment_model(mdl: _Model, net: EmtNetwork, seg: Segment, model_key: bytes) -> SegmentModel:
    """The EMT model on one segment: every segment start re-applies its circuit (`_reinit`)."""
    par = np.concatenate([seg.p0_w, seg.q0_var])
    return SegmentModel(
        key=model_key + content_digest(net),
        casadi=partial(_casadi_rhs, mdl, net),
        numpy=partial(_numpy_rhs, mdl, net, par[None, :]),
        params=par,
        enter=partial(_reinit, mdl, net),
        stiff=bool(net.a.size and np.max(np.abs(np.linalg.eigvals(net.a))) > STIFF_RAD_S),
        watch=partial(_filter_watch, mdl, par[None, :]) if mdl.epll_filter else None,
    )


def _numpy_rhs(
    mdl: _Model, net: EmtNetwork, par: np.ndarray, t: float, y: np.ndarray
) -> np.ndarray:
    return _np_eval(mdl, net, np.array([t]), y[None, :], par)["dx"][0]


def _trajectory_outputs(
    config: Config,
    system: DroopSystem,
    mdl: _Model,
    segs: list[Segment],
    nets: list[EmtNetwork],
    topo: _Topology,
    run: Trajectory,
) -> dict[str, np.ndarray]:
    return _outputs(config, system, mdl, segs, nets, topo, run.segment, run.t_s, run.states)


def _model(
    config: Config,
    system: DroopSystem,
    op: OperatingPoint,
    scenario: SimulationSpec,
    topo: _Topology,
) -> _Model:
    g = system.gains
    spec = scenario.epll
    i_peak = operating_point_current_peaks(op, topo.meas_bus)
    floor = np.max(i_peak) if np.max(i_peak) > 0 else 1.0
    i_peak = np.where(i_peak > 1e-9 * floor, i_peak, floor)
    v_peak = operating_point_voltage_peaks(op, topo.meas_bus)
    loop = EpllLoopGains.at(spec, i_peak, v_peak)  # normalized to the operating point's peaks
    filt = scenario.measurement == names.EPLL and spec.filter == names.EPLL
    if filt:  # the E-PLL is the filter: wf sets both amplitude loops (and ωn, if tied to wf)
        loop = loop.as_filter(np.asarray(g.wf, float), spec)
    return _Model(
        n=system.n,
        n_z=topo.n_z,
        coupled=not np.array_equal(topo.meas_bus, topo.src_bus),
        epll=scenario.measurement == names.EPLL,
        omega_star=float(op.omega_rad_s),
        omega0=np.asarray(op.omega0, float),
        e0=np.asarray(op.e0_ll_v, float),
        kp=np.asarray(g.kp, float),
        kv=np.asarray(g.kv, float) / system.basis_scale,
        wf=np.asarray(g.wf, float),
        gains_v=loop.voltage,
        gains_i=loop.current,
        spec=spec,
        epll_filter=filt,
        **_outer(config, system, op, filt),
    )


def _following(
    config: Config,
    op: OperatingPoint,
    scenario: SimulationSpec,
    net: EmtNetwork,
    nets: list[EmtNetwork],
) -> _Following | None:
    """The grid-following units of `config` (None: none), their parameters at `op` on the
    circuit `net` (`_Following`).

    Raises
    ------
    ConfigError
        With E-PLL measurement (the units measure with their own PLL; not combined yet), or a
        segment's circuit where a unit's current is not its inductor's (`_check_following`).
    """
    idx = np.array([k for k, i in enumerate(config.inverters) if i.outer is not None], int)
    if not idx.size:
        return None
    if scenario.measurement == names.EPLL:
        raise ConfigError(
            "simulation.measurement",
            "'epll' with grid-following units is not simulated (they measure with their own "
            "PLL; use measurement = 'lowpass')",
        )
    comp = component_class("outer", config.inverters[int(idx[0])].outer_component)()
    eq = _emt_equilibrium(op, net)
    fol = _Following(idx, comp, MappingProxyType(comp.parameters(config, idx, eq)))
    _check_following(fol, nets)
    return fol


def _emt_equilibrium(op: OperatingPoint, net: EmtNetwork) -> Equilibrium:
    """The components' `Equilibrium` of the circuit in periodic steady state at `op` (LL rms
    phasors of the sources, the PCCs and the inverter currents, frame at ω*; what a
    grid-following unit reads of it)."""
    e = np.asarray(op.e, complex)
    zph, iph = net.steady_state(float(op.omega_rad_s), e / SQ3)
    vm = SQ3 * (net.mz @ zph + net.mu @ (e / SQ3))
    return Equilibrium(
        omega=float(op.omega_rad_s),
        op=op,
        e=e,
        vs=e,
        io=SQ3 * iph,
        vm=vm,
        basis_scale=1.0,
        gains=None,
        network_facts=(base.NETWORK_DYNAMICS,),
    )


def _check_following(fol: _Following, nets: list[EmtNetwork]) -> None:
    """Refuse a circuit where a grid-following unit's current is not an inductor's alone (its
    current loop would be algebraic) or its node has capacitance or a load."""
    g = fol.idx
    for net in nets:
        if np.any(net.d[g] != 0) or np.any(net.c_src[g] != 0) or np.any(net.hd[:, g] != 0):
            raise ConfigError(
                "inverters",
                "a grid-following unit's node carries capacitance or a load in the EMT "
                "circuit: its current is not its filter inductor's alone",
            )


def _outer(config: Config, system: DroopSystem, op: OperatingPoint, filt: bool) -> dict:
    """The `_Model` fields of the outer control ``[droop] law`` names (the registered outer
    component, its polar form and its parameters at `op`).

    Raises
    ------
    ConfigError
        A law with states of its own after the E-PLL as the filter (it differentiates the
        low-pass measurement, which that chain does not have).
    """
    cls = component_class("outer", config.droop_law)
    outer = cls(setpoint=config.setpoint)
    if filt and outer.polar_states:
        raise ConfigError(
            "droop.law",
            f"{config.droop_law!r} needs the low-pass measurement, not epll.filter = 'epll'",
        )
    e = np.asarray(op.e, complex)
    eq = Equilibrium(
        omega=float(op.omega_rad_s),
        op=op,
        e=e,
        vs=e,
        io=np.zeros_like(e),  # not read by the parameters: EMT measures its own powers
        vm=e,
        basis_scale=system.basis_scale,
        gains=system.gains,
        inverter_names=system.network.inverter_names,
    )
    params = outer.parameters(config, np.arange(system.n), eq)
    return {"outer": outer, "outer_params": tuple((k, frozen(v)) for k, v in params.items())}


def _initial_state(mdl: _Model, net: EmtNetwork, op: OperatingPoint) -> np.ndarray:
    """The equilibrium `op` with the circuit in periodic steady state and the E-PLLs locked."""
    n = mdl.n
    e = np.asarray(op.e)
    u = e / SQ3  # phase-a rms phasors
    zph, iph = net.steady_state(mdl.omega_star, u)
    x = np.empty(mdl.n_x)
    x[0 : 3 * n : 3] = 0.0
    x[1 : 3 * n : 3] = np.abs(e)
    x[2 : 3 * n : 3] = np.angle(e)
    z = SQ2 * np.real(zph[:, None] * np.exp(-1j * PHASE_SHIFT)[None, :])  # (nz, 3)
    x[3 * n : 3 * n + 3 * mdl.n_z] = z.T.reshape(-1)
    if mdl.epll:
        c = input_gain(mdl.spec)  # the E-PLLs read c × the phase-a rms phasors
        vm = c * (net.mz @ zph + net.mu @ u)
        ic = c * iph
        xe = np.empty((n, 6))
        xe[:, 0], xe[:, 1], xe[:, 2] = np.abs(vm), 0.0, np.angle(vm)
        xe[:, 3], xe[:, 4], xe[:, 5] = np.abs(ic), 0.0, np.angle(ic)
        x[3 * n + 3 * mdl.n_z : mdl.outer_offset] = xe.reshape(-1)
    fol = mdl.following
    if fol is not None:
        eq = _emt_equilibrium(op, net)
        x[mdl.gfl_offset :] = fol.comp.pack_values(fol.comp.initial(fol.idx, eq, fol.params))
    if mdl.n_outer:  # at the instantaneous powers of the periodic steady state
        x[mdl.outer_offset : mdl.gfl_offset] = 0.0
        par = np.concatenate([op.p0_w, op.q0_var])[None, :]
        ev = _np_eval(mdl, net, np.zeros(1), x[None, :], par)
        x[mdl.outer_offset : mdl.gfl_offset] = mdl.outer.polar_initial(
            ev["p"][0], ev["q"][0]
        ).reshape(-1)
    return x


def _reinit(mdl: _Model, net: EmtNetwork, x: np.ndarray) -> np.ndarray:
    """Apply a segment's circuit to the state: open branches carry no current, KCL holds."""
    n, nz = mdl.n, mdl.n_z
    x = x.copy()
    z = x[3 * n : 3 * n + 3 * nz].reshape(3, nz).T
    x[3 * n : 3 * n + 3 * nz] = net.project(z).T.reshape(-1)
    return x


def _outputs(
    config: Config,
    system: DroopSystem,
    mdl: _Model,
    segs: list[Segment],
    nets: list[EmtNetwork],
    topo: _Topology,
    seg_idx: np.ndarray,
    t: np.ndarray,
    states: np.ndarray,
) -> dict[str, np.ndarray]:
    n, nl = mdl.n, len(topo.load_bus)
    p = np.empty((t.size, n))
    q = np.empty((t.size, n))
    pl = np.empty((t.size, nl))
    ql = np.empty((t.size, nl))
    dw, mag = states[:, 0 : 3 * n : 3].copy(), states[:, 1 : 3 * n : 3].copy()
    for k, (seg, net) in enumerate(zip(segs, nets, strict=True)):
        rows = seg_idx == k
        if not rows.any():
            continue
        par = np.broadcast_to(np.concatenate([seg.p0_w, seg.q0_var]), (int(rows.sum()), 2 * n))
        with np.errstate(all="ignore"):
            ev = _np_eval(mdl, net, t[rows], states[rows], par)
            v = ev["v_bus"][:, list(topo.load_bus), :]
            il = ev["i_load"]
            p[rows] = ev["p"]
            q[rows] = ev["q"]
            pl[rows] = np.sum(v * il, axis=-1)
            ql[rows] = _inst_q(v, il)
            dw[rows], mag[rows] = ev["dw"], ev["e"]
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(system.network.inverter_names):
        out[f"{name}.f_hz"] = (dw[:, i] + mdl.omega_star) / (2 * np.pi)
        out[f"{name}.v_ll_v"] = mag[:, i].copy()
        out[f"{name}.p_w"] = p[:, i]
        out[f"{name}.q_var"] = q[:, i]
        if mdl.epll:
            off = 3 * n + 3 * mdl.n_z + 6 * i
            out[f"{name}.epll_f_hz"] = (states[:, off + 1] + mdl.omega_star) / (2 * np.pi)
            out[f"{name}.epll_v_amp_v"] = SQ2 * states[:, off]
    for j, k in enumerate(topo.load_bus):
        bus = config.buses[k].name
        out[f"load@{bus}.p_w"] = pl[:, j]
        out[f"load@{bus}.q_var"] = ql[:, j]
    return out
