"""Network: admittance matrices and Kron reduction."""

from droopdesign.network.ybus import (
    Network,
    build_network,
    build_ybus,
    load_admittances,
    reduce_network,
)

__all__ = ["Network", "build_network", "build_ybus", "load_admittances", "reduce_network"]
