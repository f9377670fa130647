"""Network treatment: dynamic R-L branches (the ``dynamic_network`` level's network,
`droopdesign.model.dynamic`, with the exact elimination of the buses without a source or
capacitance, `droopdesign.model.elimination`). In the frame rotating at ω*, over z = (v_s, ξ,
v_node) (source voltages, the R-L currents that are states, the capacitor nodes' voltages):
d(ξ, v_node)/dt = F·z, i_o = H·z, v_m = M·z (`LinearNetwork`). States: [re, im] of ξ and
v_node. Its equilibrium: the droop power flow on the network at ω* (a fixed point on ω*),
seen from the outer controls' voltages behind the inner controls' series impedances
(`droopdesign.model.inverter_level.inverter_operating_point`) where there are any."""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.model.array_ops import realify
from droopdesign.model.components import base
from droopdesign.model.components.base import NUMPY, ArrayModule, Equilibrium, State
from droopdesign.model.components.inverter import InnerLoops
from droopdesign.model.components.network.algebraic import frozen_mask
from droopdesign.model.dynamic import (
    GROUND,
    DynamicNetwork,
    LinearNetwork,
    branch_phasors,
    dynamic_network,
    dynamic_operating_point,
    linear_network,
)
from droopdesign.model.inverter_level import inverter_operating_point
from droopdesign.model.operating_point import OperatingPoint


@dataclass(frozen=True)
class DynamicRLNetwork:
    """The dynamic network of one segment (module docstring).

    Attributes
    ----------
    network : DynamicNetwork
        The run's network (its state layout).
    linear : LinearNetwork
        This segment's operators in that layout; the rows of `at_source` inverters in ``m``
        are their own source nodes.
    at_source : ndarray of bool, shape (n,)
    f, h, m : ndarray
        The real (interleaved re, im) forms of the operators.
    segment : DynamicNetwork or None
        The segment's own network (its branches, for the reported load powers); None: the
        run's.
    """

    network: DynamicNetwork
    linear: LinearNetwork
    at_source: np.ndarray
    f: np.ndarray
    h: np.ndarray
    m: np.ndarray
    segment: DynamicNetwork | None = None

    name = "dynamic"
    facts: tuple[str, ...] = (base.NETWORK_DYNAMICS,)
    #: No current-source units: the filter inductor's current is a state here.
    current_rows = None

    @classmethod
    def of(cls, network: DynamicNetwork, lin: LinearNetwork, at_source: np.ndarray) -> Any:
        """The treatment of `lin` with the `at_source` rows of ``lin.m`` made unit rows."""
        m = np.array(lin.m)
        k = np.flatnonzero(at_source)
        if k.size:
            m[k] = 0.0
            m[k, k] = 1.0
            lin = replace(lin, m=m)
        return cls(network, lin, frozen_mask(at_source), realify(lin.f), realify(lin.h), realify(m))

    def with_linear(
        self, lin: LinearNetwork, segment: DynamicNetwork | None = None
    ) -> DynamicRLNetwork:
        """The same treatment on another segment's operators (`SegmentNetwork.linear`, in
        the run's layout) and network (`SegmentNetwork.network`)."""
        return replace(DynamicRLNetwork.of(self.network, lin, self.at_source), segment=segment)

    @property
    def n_states(self) -> int:
        return 2 * (self.linear.n_rl + self.linear.n_node)

    def block_states(self) -> list[tuple[str, State]]:
        net = self.network
        out = [(f"{b.name}.{s}", s) for b in net.current_states for s in ("i_d", "i_q")]
        out += [(f"bus:{net.bus_names[b]}.{s}", s) for b in net.node_bus for s in ("v_d", "v_q")]
        units = {"i": "A", "v": "V"}
        return [
            (name, State(s, units[s[0]], base.ROT_D if s.endswith("d") else base.ROT_Q, "network"))
            for name, s in out
        ]

    def _z(self, xp: ArrayModule, vs: tuple[Any, Any], block: Any) -> Any:
        return xp.cat([xp.interleave(list(vs)), block])

    def outputs(self, xp: ArrayModule, vs: tuple[Any, Any], block: Any) -> dict[str, Any]:
        """i_o = H·z and v_m = M·z (d, q parts)."""
        z = self._z(xp, vs, block)
        cur, vm = xp.mm(self.h, z), xp.mm(self.m, z)
        return {
            base.IO_D: xp.take(cur, slice(0, None, 2)),
            base.IO_Q: xp.take(cur, slice(1, None, 2)),
            base.VM_D: xp.take(vm, slice(0, None, 2)),
            base.VM_Q: xp.take(vm, slice(1, None, 2)),
            base.VN_D: vs[0],
            base.VN_Q: vs[1],
        }

    def rates(self, xp: ArrayModule, vs: tuple[Any, Any], block: Any) -> Any:
        return xp.mm(self.f, self._z(xp, vs, block))

    @cached_property
    def state_current_rows(self) -> np.ndarray:
        """The inverters whose current i_o is a function of the network's states alone (no
        column of H on any source voltage: an R-L branch, e.g. a coupling inductor, carries
        it), bool (n,)."""
        hv = self.h[:, : 2 * self.linear.n].reshape(-1, 2, 2 * self.linear.n)
        return frozen_mask(~np.any(hv != 0, axis=(1, 2)))

    def state_currents(self, xp: ArrayModule, block: Any) -> dict[str, Any]:
        """i_o = H_x·ξ of every inverter (d, q parts) from the network's states alone: the
        current at the `state_current_rows` inverters, without asking for the sources."""
        cur = xp.mm(self._h_states, block)
        return {
            base.IO_D: xp.take(cur, slice(0, None, 2)),
            base.IO_Q: xp.take(cur, slice(1, None, 2)),
        }

    @cached_property
    def _h_states(self) -> np.ndarray:
        return np.ascontiguousarray(self.h[:, 2 * self.linear.n :])

    def joint(self, vs: tuple[Any, Any], block: np.ndarray) -> tuple[dict[str, Any], Any]:
        """(`outputs`, `rates`) in numpy from one product with [H; M; F] (the numpy
        right-hand side's one network step, `droopdesign.model.compose`)."""
        z = np.concatenate([NUMPY.interleave(list(vs)), block])
        out = self._hmf @ z
        k = self.h.shape[0]
        cur, vm = out[:k], out[k : 2 * k]
        return {
            base.IO_D: cur[0::2],
            base.IO_Q: cur[1::2],
            base.VM_D: vm[0::2],
            base.VM_Q: vm[1::2],
            base.VN_D: vs[0],
            base.VN_Q: vs[1],
        }, out[2 * k :]

    @cached_property
    def _hmf(self) -> np.ndarray:
        return np.vstack([self.h, self.m, self.f])

    def report(self, vs: np.ndarray, block: np.ndarray) -> dict[str, np.ndarray]:
        """The loads' P, Q (W, var) of rows of source voltages `vs` (N, n, complex) and network
        states `block` (N, n_states) on this segment (a load it no longer has draws 0)."""
        z = np.concatenate([vs, block[:, 0::2] + 1j * block[:, 1::2]], axis=1)
        own = self.network if self.segment is None else self.segment
        v_bus = z @ self.linear.bus.T  # eliminated buses included
        out = {}
        for br in self.network.branches:
            if not br.name.startswith("load@") or br.b != GROUND:
                continue
            now = next((j for j, b in enumerate(own.branches) if b.name == br.name), None)
            i_load = np.zeros(z.shape[0], complex) if now is None else z @ self.linear.branch[now]
            s = v_bus[:, br.a] * np.conj(i_load)
            out[f"{br.name}.p_w"], out[f"{br.name}.q_var"] = s.real, s.imag
        return out


def build(
    config: Any,
    system: Any,
    at_source: np.ndarray,
    series_z: np.ndarray | None,
    op: OperatingPoint | None,
    current_rows: np.ndarray | None = None,
) -> tuple[DynamicRLNetwork, Any, Equilibrium, np.ndarray]:
    """(treatment, the system on the network at ω*, equilibrium, network states).

    `current_rows`: the current-source units (`Component.current_source`), voltage-driven
    here (the currents of their filter inductors are network states).

    `series_z` (ohm, complex (n,)): the inner controls' series impedances (None: ideal
    sources, the ``dynamic_network`` equilibrium); `op`: the quasi-static operating point when
    already solved (reused where the network at ω* is the system's)."""
    net = dynamic_network(config, config.model.node_capacitance_f)
    if np.any(at_source):
        mbus = np.array(net.inverter_bus if net.measure_bus is None else net.measure_bus)
        mbus[at_source] = np.asarray(net.inverter_bus)[at_source]
        same = np.array_equal(mbus, net.inverter_bus)
        net = replace(net, measure_bus=None if same else frozen(mbus))
    if series_z is None:
        sys_w, op = dynamic_operating_point(system, net, op=op)
        v_bus = sys_w.network.bus_voltages(op.e)
    else:
        sys_w, op, v_bus = inverter_operating_point(system, net, _impedances(series_z))
    omega = op.omega_rad_s
    lin = linear_network(net, omega)
    vs = v_bus[np.asarray(net.inverter_bus)]
    i_rl = branch_phasors(net.current_states, v_bus, omega)  # an a-end transformer's ratio too
    z0 = np.concatenate([vs, i_rl, v_bus[net.node_bus]])
    treat = DynamicRLNetwork.of(net, lin, at_source)
    eq = Equilibrium(
        omega=omega,
        op=op,
        e=np.asarray(op.e, complex),
        vs=vs,
        io=treat.linear.h @ z0,
        vm=treat.linear.m @ z0,
        basis_scale=system.basis_scale,
        gains=system.gains,
        inverter_names=system.network.inverter_names,
    )
    block = np.stack([z0[vs.size :].real, z0[vs.size :].imag], axis=1).reshape(-1)
    return treat, sys_w, eq, block


def _impedances(series_z: np.ndarray) -> InnerLoops:
    """The series impedances as the `InnerLoops` fields the equilibrium reads (index, rv,
    xv; the loop gains are not read there)."""
    n = series_z.size
    zero = np.zeros(n)
    z = np.asarray(series_z, complex)
    return InnerLoops(
        np.arange(n), zero, zero, zero, zero, zero, zero, zero, zero, z.real, z.imag, 0.0
    )
