"""Local polish of a max-min design objective after a gradient method stalls.

IPOPT on the epigraph form stalls where the objective min_k s_k(z) is not differentiable: where
the least-damped mode changes (several pieces active at once) or eigenvalues coalesce. A
trust-region sequential LP (`slp_maximize`) linearizes every slot (`DesignProblem.slots`, analytic
Jacobians) and moves along all active pieces at once; it needs a few dozen evaluations where
Nelder–Mead, one design per call, needed thousands (10 inverters: 31 against 2,847 from the
same stalled point, ζ 0.7095 against 0.7105; 30 inverters, whole runs: ζ 0.6373 against
0.6338 after 7,702 Nelder–Mead evaluations; benchmarks/bench_design_scale.py). A batched pattern search (2d coordinate probes and a line along their central-difference
slope per round, each one batch) was tried too: per evaluation 1.5× cheaper than Nelder–Mead
but it needed more evaluations for a lower ζ (0.7041 in 3,641 at 10 inverters), so it is not kept.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.optimize


@dataclass(frozen=True)
class SlpResult:
    """What `slp_maximize` found.

    Attributes
    ----------
    z : ndarray, shape (d,)
    value : float
        min_k s_k(z) (never below its value at the start).
    evaluations : int
    reason : str
        Why it stopped: ``stationary`` (the LP predicts no gain: a stationary point of the
        linearized max-min), ``trust region below …`` (no step of the smallest radius
        improves: the pieces are not linear even there, e.g. at a near-double eigenvalue),
        ``iteration limit`` or ``LP failed``.
    """

    z: np.ndarray
    value: float
    evaluations: int
    reason: str


def slp_maximize(
    slots: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    z0: np.ndarray,
    *,
    radius: float = 0.05,
    min_radius: float = 1e-6,
    max_iter: int = 300,
    stall_window: int = 20,
    stall_tol: float = 1e-5,
) -> SlpResult:
    """Maximize min_k s_k(z) over the unit box by trust-region sequential linear programming.

    Each iteration linearizes the smooth pieces (`DesignProblem.slots`: values and Jacobian)
    and solves the LP  max t  s.t.  s_k + J_k·δ ≥ t,  |δ|∞ ≤ r,  0 ≤ z + δ ≤ 1; the step is
    kept if the true minimum improves (r doubles when the LP predicted the gain well at a full
    step), else r shrinks fourfold. Where several pieces are active (a kink of the max-min)
    the LP moves along all of them at once, which a smooth method cannot.

    Parameters
    ----------
    slots : callable
        z (d,) ↦ (values (K,), Jacobian (K, d)), the pieces whose minimum is maximized.
    z0 : ndarray, shape (d,)
    radius, min_radius : float
        First and smallest trust-region radius (unit box).
    max_iter : int
    stall_window, stall_tol : int, float
        Stop when the minimum gained less than `stall_tol` over the last `stall_window`
        evaluations (it creeps at a near-double eigenvalue: 2.6e-5 in 290 evaluations on a
        10-inverter design).

    Returns
    -------
    SlpResult
    """
    z = np.clip(np.asarray(z0, float), 0.0, 1.0)
    d = z.size
    vals, jac = slots(z)
    f, count = float(vals.min()), 1
    cost = np.zeros(d + 1)
    cost[-1] = -1.0
    reason = "iteration limit"
    history = [f]
    for _ in range(max_iter):
        if len(history) > stall_window and history[-1] - history[-stall_window - 1] < stall_tol:
            reason = f"stalled: gain < {stall_tol:g} over {stall_window} evaluations"
            break
        if radius < min_radius:
            reason = f"trust region below {min_radius:g}"
            break
        lp = scipy.optimize.linprog(
            cost,
            A_ub=np.hstack([-jac, np.ones((vals.size, 1))]),
            b_ub=vals,
            bounds=[(max(-radius, -zj), min(radius, 1.0 - zj)) for zj in z] + [(None, None)],
            method="highs",
        )
        if lp.status != 0:
            reason = "LP failed"
            break
        step, predicted = lp.x[:d], float(lp.x[-1]) - f
        if predicted <= 1e-12 * max(1.0, abs(f)):
            reason = "stationary"
            break  # a stationary point of the linearized max-min
        z_new = np.clip(z + step, 0.0, 1.0)
        v_new, j_new = slots(z_new)
        count += 1
        f_new = float(v_new.min())
        if f_new > f:
            full = np.max(np.abs(step)) >= 0.99 * radius
            if f_new - f >= 0.75 * predicted and full:
                radius *= 2.0
            z, vals, jac, f = z_new, v_new, j_new, f_new
        else:
            radius *= 0.25
        history.append(f)
    return SlpResult(z=z, value=f, evaluations=count, reason=reason)


def maxmin_stationarity(
    values: np.ndarray, jac: np.ndarray, z: np.ndarray, *, active_tol: float = 1e-4
) -> float:
    """The stationarity measure of max_z min_k s_k(z) over the unit box at z (0 at a Clarke
    stationary point: a KKT point of the epigraph form).

    The least ∞-norm, over the convex combinations g = Σ μ_k ∇s_k of the active pieces
    (s_k ≤ min s + `active_tol`), of g's part that the box does not block (g_j where
    0 < z_j < 1, max(g_j, 0) at z_j = 0, min(g_j, 0) at z_j = 1): one LP.

    Parameters
    ----------
    values : ndarray, shape (K,)
        The pieces s_k at z.
    jac : ndarray, shape (K, d)
        Their gradients.
    z : ndarray, shape (d,)
    active_tol : float
        Pieces within this of the minimum count as active (the multipliers IPOPT would give).

    Returns
    -------
    float
        min over μ of that ∞-norm (same units as ∇s: per unit of z).
    """
    active = np.flatnonzero(values <= values.min() + active_tol)
    g = np.asarray(jac)[active].T  # (d, active)
    z = np.asarray(z, float)
    lower, upper = z <= 1e-9, z >= 1.0 - 1e-9
    k = active.size
    # variables [μ (k), ε]: min ε s.t. g·μ ≤ ε (unless at z = 0 ... see above), −g·μ ≤ ε
    rows_le = g[~upper]  # g_j·μ − ε ≤ 0 where z_j can increase
    rows_ge = g[~lower]  # −g_j·μ − ε ≤ 0 where z_j can decrease
    a_ub = np.vstack(
        [
            np.hstack([rows_le, -np.ones((rows_le.shape[0], 1))]),
            np.hstack([-rows_ge, -np.ones((rows_ge.shape[0], 1))]),
        ]
    )
    lp = scipy.optimize.linprog(
        np.r_[np.zeros(k), 1.0],
        A_ub=a_ub,
        b_ub=np.zeros(a_ub.shape[0]),
        A_eq=np.r_[np.ones(k), 0.0][None],
        b_eq=[1.0],
        bounds=[(0.0, None)] * k + [(0.0, None)],
        method="highs",
    )
    return float(lp.x[-1]) if lp.status == 0 else float("nan")
