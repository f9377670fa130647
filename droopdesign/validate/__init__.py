"""Validate: the verdict of a design from a nonlinear run, and mode identification."""

from droopdesign.validate.pencil import IdentifiedModes, matrix_pencil
from droopdesign.validate.verdict import Tolerances, Verdict, predicted_equilibrium, validate_run

__all__ = [
    "IdentifiedModes",
    "Tolerances",
    "Verdict",
    "matrix_pencil",
    "predicted_equilibrium",
    "validate_run",
]
