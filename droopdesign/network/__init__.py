"""Network: admittance matrices and Kron reduction."""

from droopdesign.network.coupling import expand_coupling
from droopdesign.network.ybus import (
    Network,
    build_network,
    build_ybus,
    load_admittances,
    reduce_network,
)

__all__ = [
    "Network",
    "build_network",
    "build_ybus",
    "expand_coupling",
    "load_admittances",
    "reduce_network",
]
