"""Robust stability: a common quadratic Lyapunov function over a polytope of operating points.

Three parts, each its own module: the polytope of uncertain operating points and its state
matrices (`polytope`), the structural reduction into common coordinates (`reduction`) and the
LMI certificate (`certificate`: cvxpy, Clarabel or SCS), which every design run with
``[design] robust`` checks. The derivation is in ``docs/lmi.md``. (Not imported by
`droopdesign.analysis` itself: cvxpy is imported only by who needs a certificate.)
"""

from droopdesign.analysis.robust.certificate import (
    FALLBACK_OPTIONS,
    SDP_SOLVERS,
    SOLVER_OPTIONS,
    Certificate,
    LyapunovSdp,
    certify,
    check_solver,
    decay_of,
    solve_sdp,
    zeta_of,
)
from droopdesign.analysis.robust.polytope import (
    LEVELS,
    Polytope,
    Vertex,
    damping_of,
    gain_arrays,
    polytope_matrices,
    with_gains,
)
from droopdesign.analysis.robust.reduction import (
    phasor_state,
    reduce_structural,
    reduced_state_names,
    reduction_map,
    structural_state,
)

__all__ = [
    "FALLBACK_OPTIONS",
    "LEVELS",
    "SDP_SOLVERS",
    "SOLVER_OPTIONS",
    "Certificate",
    "LyapunovSdp",
    "Polytope",
    "Vertex",
    "certify",
    "check_solver",
    "damping_of",
    "decay_of",
    "gain_arrays",
    "phasor_state",
    "polytope_matrices",
    "reduce_structural",
    "reduced_state_names",
    "reduction_map",
    "solve_sdp",
    "structural_state",
    "with_gains",
    "zeta_of",
]
