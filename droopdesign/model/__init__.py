"""Model: operating point, nonlinear phasor model and its linearization A(kp, kv, wf)."""

from droopdesign.model.operating_point import (
    DroopBatch,
    OperatingPoint,
    injections,
    operating_point,
    polar_jacobian,
    solve_droop_batch,
)
from droopdesign.model.phasor import equilibrium_state, phasor_rhs
from droopdesign.model.state_matrix import (
    AffineStateMatrix,
    combine_parts,
    state_matrix,
    state_matrix_parts,
    structural_vector,
)
from droopdesign.model.system import DroopSystem, Gains, system_from_config
from droopdesign.model.uncertainty import droop_equivalent, perturbed

__all__ = [
    "AffineStateMatrix",
    "combine_parts",
    "droop_equivalent",
    "DroopBatch",
    "DroopSystem",
    "Gains",
    "OperatingPoint",
    "equilibrium_state",
    "injections",
    "operating_point",
    "perturbed",
    "phasor_rhs",
    "polar_jacobian",
    "solve_droop_batch",
    "state_matrix",
    "state_matrix_parts",
    "structural_vector",
    "system_from_config",
]
