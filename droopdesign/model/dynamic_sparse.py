"""The quasi-static and ``dynamic_network`` levels built sparse, above ``[model] dense_max_states``.

The same equations as the dense build, written once: `droopdesign.model.dynamic.linear_network`
(with the elimination of `droopdesign.model.elimination`), `droopdesign.model.dynamic.gain_parts`
and `droopdesign.model.state_matrix.state_matrix_parts` run here over
`droopdesign.model.array_ops.SPARSE`, so every network operator is a `scipy.sparse` CSR matrix:
the incidence products, the algebraic buses' Kirchhoff solve and the clusters' offsets by
sparse LU, the realification and the state placement by sparse products, and A's four gain
parts (a0, w, p, v; 1/s and 1/s per unit of gain) as read-only CSR matrices.

Memory: the dense build holds four m × m float arrays (470 MB each at 1000 inverters, 7664
states) and dense incidence products. This one holds the parts in O(nnz), except for the
elimination's two sparse LU solves, whose right-hand sides are solved densely: one complex
block of (algebraic buses + clusters) × (n + current states + capacitor nodes) entries and
one of clusters × the same columns, both freed when the network operators are built. The
two builds agree to rounding (`tests/test_sparse_level.py`: parts within 1e-12 of the
largest entry); networks at or below the threshold keep the dense build itself.

Only the analysis builds it (`droopdesign.model.levels.build_level` with ``sparse=True``): its
`DynamicModel.state_matrix` is then a CSR matrix, which the few-modes search
(`droopdesign.analysis.fewmodes`) factors as it is.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse

from droopdesign.config import Config
from droopdesign.model.array_ops import SPARSE, DescriptorOps
from droopdesign.model.dynamic import (
    DynamicModel,
    DynamicNetwork,
    LinearNetwork,
    assemble_dynamic_model,
    dense_parts,
    dynamic_network,
    dynamic_operating_point,
    dynamic_state_count,
    gain_parts,
    linear_network,
)
from droopdesign.model.elimination import solve_sizes
from droopdesign.model.operating_point import OperatingPoint
from droopdesign.model.state_matrix import state_matrix_parts
from droopdesign.model.system import DroopSystem

Sparse = scipy.sparse.csr_matrix

__all__ = [
    "build_dynamic_model_sparse",
    "linear_network_descriptor",
    "linear_network_sparse",
    "quasi_static_parts_sparse",
    "sparse_parts",
]


def linear_network_sparse(net: DynamicNetwork, omega: float) -> LinearNetwork:
    """`droopdesign.model.dynamic.linear_network` at `omega` (rad/s) with sparse operators
    (its ``f`` in 1/s, ``h`` in A, ``m`` and ``bus`` in V, ``branch`` in A per unit of z:
    complex CSR matrices)."""
    return linear_network(net, omega, SPARSE)


def sparse_parts(
    lin: LinearNetwork, e: np.ndarray, z0: np.ndarray, m: int
) -> tuple[Sparse, Sparse, Sparse, Sparse]:
    """A's gain parts (a0, w, p, v), m × m read-only CSR (1/s and 1/s per unit of gain), of
    the sparse linear network `lin` at the equilibrium phasors z0 (V and A; `e`: the
    inverters' voltages, V): `droopdesign.model.dynamic.gain_parts` over sparse arrays."""
    return gain_parts(lin, e, z0, m, SPARSE)


def build_dynamic_model_sparse(
    config: Config,
    system: DroopSystem,
    node_capacitance_f: float | None = None,
    op: OperatingPoint | None = None,
) -> DynamicModel:
    """The dynamic-network model of `config` (as `droopdesign.model.dynamic.build_dynamic_model`;
    `node_capacitance_f` in F), built sparse when it has more than ``[model]
    dense_max_states`` states, else densely (the same code path as the dense build, bit for
    bit)."""
    net = dynamic_network(config, node_capacitance_f)
    sys_w, op = dynamic_operating_point(system, net, op=op)
    w = op.omega_rad_s
    if dynamic_state_count(net) <= config.model.dense_max_states:
        return assemble_dynamic_model(net, sys_w, op, linear_network(net, w), dense_parts)
    return assemble_dynamic_model(net, sys_w, op, linear_network_descriptor(net, w), sparse_parts)


def linear_network_descriptor(net: DynamicNetwork, omega: float) -> LinearNetwork:
    """`linear_network_sparse` with the elimination's solves kept as unknowns
    (`droopdesign.model.array_ops.DescriptorOps`): its operators act on (z, y) with the
    constraint G·(z, y) = 0 (`LinearNetwork.constraint`), none of them filled in by a dense
    inverse; without algebraic buses it is `linear_network_sparse` itself."""
    reserved = solve_sizes(net.elimination)
    if not reserved:
        return linear_network_sparse(net, omega)
    return linear_network(net, omega, DescriptorOps(reserved=reserved))


def quasi_static_parts_sparse(
    e: np.ndarray, y: np.ndarray, measure: np.ndarray | None = None
) -> tuple[Sparse, Sparse, Sparse, Sparse]:
    """`droopdesign.model.state_matrix.state_matrix_parts` at one operating point (`e`: the
    inverters' voltages, V, LL rms) with the Kron-reduced admittance `y` (S) and `measure`
    held sparse (their exact zeros dropped): (a0, w, p, v), (3n × 3n) read-only CSR matrices
    (1/s and 1/s per unit of gain)."""
    parts = state_matrix_parts(np.real(e), np.imag(e), y, measure, SPARSE)
    return tuple(SPARSE.seal(p) for p in parts)  # type: ignore[return-value]
