"""Network: admittance matrices and Kron reduction."""

from droopdesign.network.ybus import Network, build_network, build_ybus

__all__ = ["Network", "build_network", "build_ybus"]
