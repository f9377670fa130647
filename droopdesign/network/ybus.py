"""Bus admittance matrix and its Kron reduction onto the inverter buses.

Conventions (SPEC §2): per-phase impedances in ohm; single-phase equivalent on the line-to-line
rms voltage, so S = V·conj(I) with I = Y·V is the three-phase total power. Reactances are taken
at the nominal frequency (the quasi-static network is frequency independent).

Coupling impedances are expanded first (`droopdesign.network.coupling`): a coupled inverter's
source sits at an internal bus, its bus (the PCC) is eliminated like any bus without an
inverter, and `Network.measure` maps the source voltages to the voltages at the measurement
points.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as splinalg

from droopdesign._arrays import frozen
from droopdesign.config import Config
from droopdesign.config.types import LineSpec
from droopdesign.errors import ConfigError
from droopdesign.network.coupling import expand_coupling


@dataclass(frozen=True)
class Network:
    """A network reduced to the inverter buses.

    Attributes
    ----------
    bus_names : tuple of str
        Buses in config order.
    inverter_names : tuple of str
        Inverters in config order (this is the order of every per-inverter array).
    inverter_bus : ndarray of int, shape (n,)
        Index into `bus_names` of each inverter's bus.
    other_bus : ndarray of int, shape (n_other,)
        Indices of the buses without an inverter (eliminated by Kron reduction).
    ybus : ndarray of complex, shape (n_bus, n_bus)
        Bus admittance matrix (S), loads included as constant admittances.
    y_reduced : ndarray of complex, shape (n, n)
        Kron-reduced admittance seen by the inverters: I_inv = y_reduced @ V_inv.
    recover : ndarray of complex, shape (n_other, n)
        Voltages of the eliminated buses: V_other = recover @ V_inv.
    voltage_v : float
        Nominal line-to-line rms voltage (V).
    load_admittance : ndarray of complex, shape (n_bus,)
        Constant-impedance load admittance of each bus (S); a load draws |V|²·conj(y).
    measure_bus : ndarray of int, shape (n,)
        Index into `bus_names` of the bus where each inverter's power is measured: its own bus,
        or the PCC behind a coupling impedance.
    measure : ndarray of complex, shape (n, n), or None
        Voltages at the measurement points, V_m = measure @ V_inv; None when every inverter is
        measured at its own bus (V_m = V_inv). The measured power is S_m = V_m·conj(I_inv).
    """

    bus_names: tuple[str, ...]
    inverter_names: tuple[str, ...]
    inverter_bus: np.ndarray
    other_bus: np.ndarray
    ybus: np.ndarray
    y_reduced: np.ndarray
    recover: np.ndarray
    voltage_v: float
    load_admittance: np.ndarray
    measure_bus: np.ndarray
    measure: np.ndarray | None = None

    @property
    def n_inverters(self) -> int:
        return len(self.inverter_names)

    def bus_voltages(self, v_inv: np.ndarray) -> np.ndarray:
        """All bus voltages (V, LL rms phasors) from the inverter-bus voltages `v_inv`."""
        v = np.zeros(len(self.bus_names), dtype=complex)
        v[self.inverter_bus] = v_inv
        v[self.other_bus] = self.recover @ v_inv
        return v


def build_ybus(
    config: Config,
    *,
    load_scale: Mapping[str, float] | None = None,
    tripped: Collection[str] = (),
) -> np.ndarray:
    """Bus admittance matrix (S) of `config`: pi-section lines (behind their ideal
    transformer's ratio at the from end) and constant-impedance loads.

    Parameters
    ----------
    load_scale : mapping of bus name to float, optional
        Scale factor of each named bus's load (simulation events).
    tripped : collection of str
        Names of open lines.
    """
    config = expand_coupling(config)
    index = {b.name: k for k, b in enumerate(config.buses)}
    y = np.zeros((len(index), len(index)), dtype=complex)
    for ln in config.lines:
        if ln.name in tripped:
            continue
        a, b = index[ln.from_bus], index[ln.to_bus]
        y[np.ix_([a, b], [a, b])] += line_admittance(ln)
    y[np.diag_indices(len(index))] += load_admittances(config, load_scale)
    return y


def line_admittance(line: LineSpec) -> np.ndarray:
    """The 2 × 2 admittance (S) of a line from its from to its to bus: [i_from, i_to] =
    Y·[v_from, v_to], the currents into the line; the pi section behind the ideal
    transformer of `line.ratio` t at the from end (v_from = t·v, i_from = i/t)."""
    ys = 1.0 / complex(line.r_ohm, line.x_ohm)
    ysh = 0.5j * line.b_siemens
    t = line.ratio
    return np.array([[(ys + ysh) / t**2, -ys / t], [-ys / t, ys + ysh]])


def build_network(
    config: Config,
    *,
    load_scale: Mapping[str, float] | None = None,
    tripped: Collection[str] = (),
) -> Network:
    """Build the Kron-reduced network of a validated config (see `build_ybus` for the options).

    Raises
    ------
    ConfigError
        If the load-only part of the network is singular (cannot be eliminated).
    """
    config = expand_coupling(config)
    ybus = build_ybus(config, load_scale=load_scale, tripped=tripped)
    index = {b.name: k for k, b in enumerate(config.buses)}
    return reduce_network(
        ybus,
        bus_names=tuple(b.name for b in config.buses),
        inverter_names=tuple(i.name for i in config.inverters),
        inverter_bus=np.array([index[i.bus] for i in config.inverters], dtype=int),
        voltage_v=config.system.voltage_v,
        load_admittance=load_admittances(config, load_scale),
        measure_bus=measure_buses(config),
    )


def measure_buses(config: Config) -> np.ndarray:
    """Index (into the expanded config's buses) of each inverter's measurement bus."""
    config = expand_coupling(config)
    index = {b.name: k for k, b in enumerate(config.buses)}
    return np.array([index[i.measure_bus or i.bus] for i in config.inverters], dtype=int)


def reduce_network(
    ybus: np.ndarray,
    *,
    bus_names: tuple[str, ...],
    inverter_names: tuple[str, ...],
    inverter_bus: np.ndarray,
    voltage_v: float,
    load_admittance: np.ndarray,
    measure_bus: np.ndarray | None = None,
) -> Network:
    """Kron-reduce a bus admittance matrix (S) onto the inverter buses.

    `measure_bus` (default: `inverter_bus`) names each inverter's measurement bus (see
    `Network`).

    Raises
    ------
    ConfigError
        If the buses without an inverter form a singular network.
    """
    inv = np.asarray(inverter_bus, dtype=int)
    other = np.setdiff1d(np.arange(ybus.shape[0]), inv).astype(int)
    yaa = ybus[np.ix_(inv, inv)]
    if other.size:
        recover = -_eliminate(ybus[np.ix_(other, other)], ybus[np.ix_(other, inv)])
        yred = yaa + ybus[np.ix_(inv, other)] @ recover
    else:
        recover = np.zeros((0, inv.size), dtype=complex)
        yred = yaa
    mbus = inv if measure_bus is None else np.asarray(measure_bus, dtype=int)
    measure = None
    if not np.array_equal(mbus, inv):
        rows = {int(b): np.eye(inv.size)[j] for j, b in enumerate(inv)}
        rows.update({int(b): recover[j] for j, b in enumerate(other)})
        measure = frozen(np.array([rows[int(b)] for b in mbus], dtype=complex))
    return Network(
        bus_names=bus_names,
        inverter_names=inverter_names,
        inverter_bus=frozen(inv),
        other_bus=frozen(other),
        ybus=frozen(ybus),
        y_reduced=frozen(yred),
        recover=frozen(recover),
        voltage_v=voltage_v,
        load_admittance=frozen(load_admittance),
        measure_bus=frozen(mbus),
        measure=measure,
    )


#: Largest accepted (1-norm) condition number of the admittances among the buses without an
#: inverter; above it they form a singular network that Kron reduction cannot eliminate.
MAX_CONDITION = 1e12


def _eliminate(ybb: np.ndarray, yba: np.ndarray) -> np.ndarray:
    """``ybb⁻¹ · yba`` by a sparse LU of `ybb` (a network's Y is sparse: O(n) for a chain).

    The 1-norm condition number of `ybb` is estimated from the same LU (Higham's
    `onenormest` of ``ybb⁻¹``, a few solves) instead of a dense SVD, O(n³).

    Raises
    ------
    ConfigError
        `ybb` is singular or its condition number exceeds `MAX_CONDITION`.
    """
    singular = ConfigError(
        "buses",
        "the buses without an inverter form a singular network (resonance or floating "
        "part) and cannot be eliminated by Kron reduction",
    )
    a = sparse.csc_matrix(ybb)
    try:
        lu = splinalg.splu(a)
    except RuntimeError:  # "Factor is exactly singular"
        raise singular from None
    n = ybb.shape[0]
    inverse = splinalg.LinearOperator(
        (n, n), matvec=lu.solve, rmatvec=lambda x: lu.solve(x, trans="H"), dtype=complex
    )
    norm_inv = splinalg.onenormest(inverse) if n > 1 else abs(1.0 / ybb[0, 0])
    cond = splinalg.norm(a, 1) * norm_inv
    out = lu.solve(np.ascontiguousarray(yba, dtype=complex))
    if not (np.isfinite(cond) and cond <= MAX_CONDITION and np.all(np.isfinite(out))):
        raise singular
    return out


def load_admittances(config: Config, load_scale: Mapping[str, float] | None = None) -> np.ndarray:
    """y = s·conj(S_load)/V_load² of every bus (S): the one admittance of a load at every
    level, S_load its P + jQ at its voltage basis V_load (``load.v_v``; default the nominal
    voltage), s the bus's load scale (default 1).

    The buses are those of the expanded config (`expand_coupling`: internal buses last, no load).
    """
    config = expand_coupling(config)
    scale = load_scale or {}
    v_nom = config.system.voltage_v
    return np.array(
        [
            scale.get(b.name, 1.0)
            * complex(b.load.p_w, -b.load.q_var)
            / (b.load.v_v if b.load.v_v is not None else v_nom) ** 2
            if b.load
            else 0j
            for b in config.buses
        ]
    )


def sparse_incidence(
    n_bus: int, a: np.ndarray, b: np.ndarray, wa: np.ndarray | None = None
) -> sparse.csr_matrix:
    """The (n_bus × branches) incidence of branches from bus a[j] to bus b[j] (b[j] = −1: to
    ground), sparse: wa[j] at (a[j], j) (default 1; 1/ratio of an ideal transformer at the a
    end), −1 at (b[j], j). Inc·i is the net current leaving every bus (i: the current at the
    b end); Incᵀ·v the voltage across every branch (wa·v_a − v_b, ground at 0)."""
    a, b = np.asarray(a, dtype=int), np.asarray(b, dtype=int)
    cols = np.arange(a.size)
    to = b >= 0
    rows = np.concatenate([a, b[to]])
    head = np.ones(a.size) if wa is None else np.asarray(wa, dtype=float)
    vals = np.concatenate([head, -np.ones(int(to.sum()))])
    shape = (n_bus, a.size)
    return sparse.csr_matrix((vals, (rows, np.concatenate([cols, cols[to]]))), shape=shape)
