"""Where a max-min design stopped: its stationarity and the eigenvalue structure there.

A design method on ``max_damping`` (``max_decay``, ``max_region``) stops either at a
stationary point of the max-min (`droopdesign.design.polish.maxmin_stationarity` ≈ 0: no
convex combination of the active pieces' gradients has a part the box does not block) or
where its pieces are not Lipschitz. The latter is typical of the optimum of a damping ratio:
the least-damped modes are driven together until two of them nearly coincide (a near-double
eigenvalue, |λ_i − λ_j| ≪ |λ_i|), where ∂λ grows as 1/√|λ_i − λ_j| and no linearization holds
beyond a tiny step; IPOPT and the SLP polish then stop making progress, not converging.
`stop_diagnosis` says which it is, so a run's message can state why it stopped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from droopdesign.design.polish import maxmin_stationarity
from droopdesign.design.problem import DECAY_SCALE, DesignProblem

#: Two eigenvalues closer than this (relative to |λ|) count as a near-double eigenvalue.
NEAR_DOUBLE = 1e-2


@dataclass(frozen=True)
class StopDiagnosis:
    """The state of a max-min design at its result.

    Attributes
    ----------
    stationarity : float
        `maxmin_stationarity` of the slots (per unit of z; 0 at a stationary point).
    max_gradient : float
        The largest |∂s_k/∂z_j| of the active pieces (large where modes nearly coincide).
    separation : float
        The least |λ_i − λ_j| / |λ_i| between an active mode and any other mode (NaN where
        the problem has cases, whose modes are not at hand here).
    """

    stationarity: float
    max_gradient: float
    separation: float

    @property
    def near_double(self) -> bool:
        """An active mode nearly coincides with another (`NEAR_DOUBLE`)."""
        return bool(self.separation < NEAR_DOUBLE)

    def text(self) -> str:
        """One line for a run's message."""
        line = f"stationarity {self.stationarity:.2g}"
        if self.near_double:
            line += (
                f", a near-double eigenvalue among the least-damped modes (|Δλ|/|λ| = "
                f"{self.separation:.1g}, |∂ζ/∂z| up to {self.max_gradient:.3g}): the max-min "
                "is not Lipschitz there"
            )
        return line


def stop_diagnosis(
    problem: DesignProblem, z: np.ndarray, active_tol: float = 1e-4
) -> StopDiagnosis:
    """`StopDiagnosis` of a max-min `problem` at design z (d,) (one slots evaluation).

    Parameters
    ----------
    problem : DesignProblem
    z : ndarray, shape (d,)
    active_tol : float
        Pieces within this of the minimum are active.
    """
    z = np.asarray(z, float)
    values, jac = problem.slots(z)
    active = values <= values.min() + active_tol
    stationarity = maxmin_stationarity(values, jac, z, active_tol=active_tol)
    max_gradient = float(np.max(np.abs(jac[active]))) if active.any() else 0.0
    separation = float("nan")
    if not problem.cases:
        lam, _, _, guard, _ = problem.eigen_gradients(z)
        separation = _separation(problem, lam, guard, values.min(), active_tol)
    return StopDiagnosis(stationarity, max_gradient, separation)


def _separation(
    problem: DesignProblem, lam: np.ndarray, guard: np.ndarray, low: float, active_tol: float
) -> float:
    """The least relative distance from a mode whose guarded damping or decay piece is within
    `active_tol` of the slots' minimum `low` to any other mode."""
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = -lam.real / np.abs(lam) + guard
    decay = -lam.real / DECAY_SCALE + guard
    live = np.isfinite(guard) & (guard < 1.0)
    pieces = problem.objective.pieces(problem, zeta, decay)  # the slots' own scaling
    active = np.flatnonzero(live & (pieces <= low + active_tol) & (lam.imag >= 0))
    best = np.inf
    for k in active:
        others = np.delete(lam, k)
        best = min(best, float(np.min(np.abs(others - lam[k])) / max(np.abs(lam[k]), 1e-300)))
    return best
