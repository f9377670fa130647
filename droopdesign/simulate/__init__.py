"""Simulate: nonlinear time-domain backends behind one `Simulator` protocol, on one
integration loop (`droopdesign.simulate.integrate`)."""

from droopdesign.simulate.base import REGISTRY, Simulator, get_simulator
from droopdesign.simulate.result import SimulationResult

__all__ = ["REGISTRY", "SimulationResult", "Simulator", "get_simulator"]
