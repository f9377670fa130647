"""Network treatment: algebraic (the paper's quasi-static network). The network reduced to the
inverters' source nodes (`droopdesign.network.Network`, Kron reduction): i_o = Y_red·v_s, the
powers measured at v_m = M·v_s (`Network.measure`: the PCC behind a coupling impedance) or
at the sources. No states. Its equilibrium is the droop power flow
(`droopdesign.model.operating_point`)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np

from droopdesign.errors import ConfigError
from droopdesign.model.components import base
from droopdesign.model.components.base import ArrayModule, Equilibrium, State
from droopdesign.model.operating_point import OperatingPoint, operating_point
from droopdesign.network import Network


@dataclass(frozen=True)
class AlgebraicNetwork:
    """The Kron-reduced network of one segment (module docstring).

    Attributes
    ----------
    network : Network
    at_source : ndarray of bool, shape (n,)
        Inverters measured at their source node whatever `Network.measure` says.
    load_buses : tuple of (int, str)
        The config's buses with a load (index, name), for the reported load powers.
    current_rows : ndarray of bool, shape (n,), or None
        The current-source units (`Component.current_source`): their injected current is the
        input, their node's voltage the output (`hybrid`); None: every inverter a voltage.
    """

    network: Network
    at_source: np.ndarray
    load_buses: tuple[tuple[int, str], ...] = ()
    current_rows: np.ndarray | None = None

    name = "algebraic"
    facts: tuple[str, ...] = ()

    @property
    def n_states(self) -> int:
        return 0

    def block_states(self) -> list[tuple[str, State]]:
        return []

    def with_network(self, network: Network) -> AlgebraicNetwork:
        """The same treatment on another (post-event) network."""
        return replace(self, network=network)

    def _measure(self) -> np.ndarray | None:
        m = self.network.measure
        if m is None or not self.at_source.any():
            return m
        m = np.array(m)
        k = np.flatnonzero(self.at_source)
        m[k] = 0.0
        m[k, k] = 1.0
        return m

    @cached_property
    def hybrid(self) -> tuple[np.ndarray, np.ndarray]:
        """(K_v, K_i), complex (n, n): the source nodes' voltages v = K_v·v_s + K_i·i_s from the
        voltage sources' v_s (the columns of the current rows G zero) and the current sources'
        injections i_s (the rows F of the others zero): v_G = Y_GG⁻¹·(i_G − Y_GF·v_F)."""
        y = np.asarray(self.network.y_reduced)
        gr = np.asarray(self.current_rows, bool)
        g, f = np.flatnonzero(gr), np.flatnonzero(~gr)
        kv, ki = np.zeros(y.shape, complex), np.zeros(y.shape, complex)
        kv[f, f] = 1.0
        inv = np.linalg.inv(y[np.ix_(g, g)])
        kv[np.ix_(g, f)] = -inv @ y[np.ix_(g, f)]
        ki[np.ix_(g, g)] = inv
        return kv, ki

    def outputs(
        self,
        xp: ArrayModule,
        vs: tuple[Any, Any],
        block: Any,
        injected: tuple[Any, Any] | None = None,
    ) -> dict[str, Any]:
        """i_o = Y·v and v_m = M·v (d, q parts), v = v_s, or with current-source units v from
        v_s and their `injected` currents (`hybrid`)."""
        y = self.network.y_reduced
        g, b = y.real, y.imag
        vd, vq = vs
        if self.current_rows is not None:
            kv, ki = self.hybrid
            vd, vq = _cmm(xp, kv, vs)
            cd, cq = _cmm(xp, ki, injected)
            vd, vq = vd + cd, vq + cq
        out = {
            base.VN_D: vd,
            base.VN_Q: vq,
            base.IO_D: xp.mm(g, vd) - xp.mm(b, vq),
            base.IO_Q: xp.mm(b, vd) + xp.mm(g, vq),
        }
        m = self._measure_once
        if m is None:
            return out | {base.VM_D: vd, base.VM_Q: vq}
        mr, mi = m.real, m.imag
        return out | {
            base.VM_D: xp.mm(mr, vd) - xp.mm(mi, vq),
            base.VM_Q: xp.mm(mi, vd) + xp.mm(mr, vq),
        }

    def rates(self, xp: ArrayModule, vs: tuple[Any, Any], block: Any) -> Any:
        return xp.cat([])

    @property
    def state_current_rows(self) -> np.ndarray:
        """No inverter's current is a state (i_o = Y·v_s)."""
        return np.zeros(self.at_source.size, bool)

    def joint(self, vs: tuple[Any, Any], block: np.ndarray) -> tuple[dict[str, Any], Any]:
        """(`outputs`, `rates`) in numpy, in complex arithmetic (no states: no rates)."""
        v = vs[0] + 1j * vs[1]
        cur = self.network.y_reduced @ v
        m = self._measure_once
        vm = v if m is None else m @ v
        return {
            base.IO_D: cur.real,
            base.IO_Q: cur.imag,
            base.VM_D: vm.real,
            base.VM_Q: vm.imag,
            base.VN_D: vs[0],
            base.VN_Q: vs[1],
        }, None

    @cached_property
    def _measure_once(self) -> np.ndarray | None:
        return self._measure()

    def report(self, vs: np.ndarray, block: np.ndarray) -> dict[str, np.ndarray]:
        """The loads' P, Q (W, var) of rows of source voltages `vs` (N, n), complex."""
        net = self.network
        vb = np.zeros((vs.shape[0], len(net.bus_names)), complex)
        vb[:, net.inverter_bus] = vs
        vb[:, net.other_bus] = vs @ net.recover.T
        s = (vb.real**2 + vb.imag**2) * np.conj(net.load_admittance)
        out = {}
        for k, name in self.load_buses:
            out[f"load@{name}.p_w"], out[f"load@{name}.q_var"] = s[:, k].real, s[:, k].imag
        return out


def build(
    config: Any,
    system: Any,
    at_source: np.ndarray,
    series_z: np.ndarray | None,
    op: OperatingPoint | None,
    current_rows: np.ndarray | None = None,
) -> tuple[AlgebraicNetwork, Any, Equilibrium, np.ndarray]:
    """(treatment, system, equilibrium without the components' signals, network states);
    `current_rows`: the current-source units (`Component.current_source`), if any.

    Raises
    ------
    ConfigError
        A series (virtual) impedance between the outer control and the source: not modelled on
        the algebraic network.
    """
    if series_z is not None and np.any(series_z != 0):
        raise ConfigError(
            "model.fidelity", "a virtual impedance is not modelled on the algebraic network yet"
        )
    op = op if op is not None else operating_point(system)
    loads = tuple((k, b.name) for k, b in enumerate(config.buses) if b.load is not None)
    rows = None if current_rows is None or not np.any(current_rows) else frozen_mask(current_rows)
    net = AlgebraicNetwork(system.network, frozen_mask(at_source), loads, rows)
    vs = np.asarray(op.e, complex)
    io = net.network.y_reduced @ vs
    m = net._measure()
    vm = vs if m is None else m @ vs
    eq = Equilibrium(
        omega=op.omega_rad_s,
        op=op,
        e=vs,
        vs=vs,
        io=io,
        vm=vm,
        basis_scale=system.basis_scale,
        gains=system.gains,
        inverter_names=system.network.inverter_names,
    )
    return net, system, eq, np.zeros(0)


def frozen_mask(mask: np.ndarray) -> np.ndarray:
    """A read-only boolean copy."""
    out = np.array(mask, bool)
    out.flags.writeable = False
    return out


def _cmm(xp: ArrayModule, mat: np.ndarray, parts: tuple[Any, Any]) -> tuple[Any, Any]:
    """(d, q) parts of mat·(x_d + j·x_q), mat complex."""
    xd, xq = parts
    return (
        xp.mm(mat.real, xd) - xp.mm(mat.imag, xq),
        xp.mm(mat.imag, xd) + xp.mm(mat.real, xq),
    )
