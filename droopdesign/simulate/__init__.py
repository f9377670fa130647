"""Simulate: nonlinear time-domain backends behind one `Simulator` protocol."""

from droopdesign.simulate.base import REGISTRY, SimulationResult, Simulator, get_simulator

__all__ = ["REGISTRY", "SimulationResult", "Simulator", "get_simulator"]
