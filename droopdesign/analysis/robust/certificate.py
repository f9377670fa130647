"""LMI certificates (cvxpy): a common quadratic Lyapunov function for a set of state matrices.

For a found design, `certify` proves a decay rate σ (and optionally a damping sector ζ) for a
set of state matrices {A_k} (e.g. a `Polytope`'s) with one matrix P ≻ 0:

    A_kᵀP + P·A_k + 2σ·P ≼ 0                      for all k       (decay rate σ, 1/s)
    [[sinθ·H_k, cosθ·D_k], [−cosθ·D_k, sinθ·H_k]] ≺ 0,   θ = arccos ζ   (damping ≥ ζ)

with H_k = A_kᵀP + P·A_k and D_k = A_kᵀP − P·A_k (Chilali–Gahinet's conic sector written for
A_kᵀ, which has the spectrum of A_k, so that the same P serves both LMIs). Both are linear in
A, so the certificate holds for every matrix in the convex hull of the A_k. The largest σ (or ζ)
is found by a safeguarded secant/bisection search, each step a small SDP; every P a solver
returns is re-verified with dense linear algebra, and the reported σ and ζ are exactly what
that P proves (`decay_of`, `zeta_of`), never the solver's claim. The derivation is in
``docs/lmi.md`` (§3, §4).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import NamedTuple

import cvxpy as cp
import numpy as np
import scipy.linalg

from droopdesign._arrays import frozen
from droopdesign.analysis.robust.polytope import Polytope, damping_of
from droopdesign.errors import ConfigError

#: SDP solvers `certify` accepts (those installed with cvxpy are used).
SDP_SOLVERS = ("CLARABEL", "SCS", "MOSEK", "CVXOPT")
#: Default solver options (SCS is first order: it needs tight tolerances for a usable P).
SOLVER_OPTIONS = MappingProxyType(
    {"SCS": MappingProxyType({"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 50_000})}
)
#: Settings tried in turn when a solve fails numerically (Clarabel's equilibration can stall
#: on the sector LMI of the dynamic level).
FALLBACK_OPTIONS = MappingProxyType(
    {
        "CLARABEL": (
            MappingProxyType({"equilibrate_enable": False}),
            MappingProxyType({"static_regularization_constant": 1e-7}),
        ),
    }
)


@dataclass(frozen=True)
class Certificate:
    """A common quadratic Lyapunov function V = xᵀPx for a set of state matrices.

    Attributes
    ----------
    sigma : float
        Decay rate (1/s) that `P` proves for every matrix in the convex hull of the set:
        A_kᵀP + P·A_k + 2σ·P ≼ 0 (so ‖x(t)‖ decays at least like e^{−σt}); recomputed from P by
        `decay_of`. NaN when no P was found.
    zeta : float or None
        Damping ratio ζ the sector LMI proves (every eigenvalue has damping ≥ ζ); with
        ``zeta_min`` it is proved by `P` itself, in ``sector`` mode by `p_sector`. None when no
        sector was asked for.
    P : ndarray, shape (r, r)
        The Lyapunov matrix of `sigma` (trace r), in the coordinates of the matrices.
    p_sector : ndarray or None
        ``sector`` mode: the (separate) matrix proving `zeta`.
    n_vertices : int
        Number of matrices.
    solver : str
    status : str
        ``certified`` (σ > 0 proved, and ζ ≥ zeta_min where asked), ``not_certified`` (no
        common P with σ > 0: not quadratically stable over the set), ``infeasible`` (some
        matrix already misses zeta_min, or no P satisfies it), ``solver_failed``.
    vertices : tuple of str
        Labels of the matrices (e.g. the polytope's vertex labels).
    rule : str
        How the matrix set was chosen (from a `Polytope`), or ``given matrices``.
    upper_sigma : float
        Smallest true decay rate of the matrices (1/s): no certificate can exceed it.
    upper_zeta : float
        Smallest true damping ratio of the matrices.
    n_solves : int
        SDPs solved.
    solve_time_s : float
        Time spent in the solver (s).
    time_s : float
        Wall time of the whole certification (s).
    """

    sigma: float
    zeta: float | None
    P: np.ndarray
    p_sector: np.ndarray | None
    n_vertices: int
    solver: str
    status: str
    vertices: tuple[str, ...]
    rule: str
    upper_sigma: float
    upper_zeta: float
    n_solves: int
    solve_time_s: float
    time_s: float


def decay_of(p: np.ndarray, matrices: np.ndarray | Sequence[np.ndarray]) -> float:
    """The decay rate σ (1/s) that P proves for every matrix: the largest σ with
    A_kᵀP + P·A_k + 2σ·P ≼ 0, i.e. min_k λ_min(−(A_kᵀP + P·A_k), 2P). −inf if P is not ≻ 0."""
    p = 0.5 * (np.asarray(p, float) + np.asarray(p, float).T)
    try:
        scipy.linalg.cholesky(p)
    except np.linalg.LinAlgError:
        return -math.inf
    out = math.inf
    for a in np.asarray(matrices, float):
        h = a.T @ p + p @ a
        lam = scipy.linalg.eigh(-0.5 * (h + h.T), 2.0 * p, eigvals_only=True)
        out = min(out, float(lam[0]))
    return out


def zeta_of(p: np.ndarray, matrices: np.ndarray | Sequence[np.ndarray]) -> float:
    """The damping ratio ζ that P proves through the sector LMI for every matrix.

    With H = AᵀP + P·A ≺ 0, D = AᵀP − P·A and −H = L·Lᵀ, the sector LMI holds exactly for
    cot θ < 1/‖L⁻¹·D·L⁻ᵀ‖₂, so ζ = cos θ = 1/√(1 + ‖L⁻¹·D·L⁻ᵀ‖₂²). 0 if P is not ≻ 0 or
    some H is not ≺ 0.
    """
    p = 0.5 * (np.asarray(p, float) + np.asarray(p, float).T)
    try:
        scipy.linalg.cholesky(p)
    except np.linalg.LinAlgError:
        return 0.0
    out = 1.0
    for a in np.asarray(matrices, float):
        h = a.T @ p + p @ a
        try:
            low = scipy.linalg.cholesky(-0.5 * (h + h.T), lower=True)
        except np.linalg.LinAlgError:
            return 0.0
        d = a.T @ p - p @ a
        x = scipy.linalg.solve_triangular(low, d, lower=True)
        nn = scipy.linalg.solve_triangular(low, x.T, lower=True)
        out = min(out, 1.0 / math.sqrt(1.0 + float(np.linalg.norm(nn, 2)) ** 2))
    return out


class LyapunovSdp:
    """One parametrized SDP: min s s.t. tr P = r, P ≽ 0, LMI_k(P) ≼ s·I (compiled once)."""

    def __init__(
        self, mats: np.ndarray, decay: bool, sector: bool, solver: str, options: dict
    ) -> None:
        r = mats.shape[1]
        self.r = r
        self.p = cp.Variable((r, r), symmetric=True)
        self.s = cp.Variable()
        self.sigma = cp.Parameter()
        self.cot = cp.Parameter(nonneg=True)
        self.solver, self.options = solver, dict(options)
        self.n_solves, self.solve_time = 0, 0.0
        eye = np.eye(r)
        cons = [cp.trace(self.p) == r, self.p >> 0]
        for a in mats:
            h = a.T @ self.p + self.p @ a
            if decay:
                m = h + 2 * self.sigma * self.p
                cons.append(0.5 * (m + m.T) << self.s * eye)
            if sector:
                d = a.T @ self.p - self.p @ a
                blk = cp.bmat([[h, self.cot * d], [-self.cot * d, h]])
                cons.append(0.5 * (blk + blk.T) << self.s * np.eye(2 * r))
        self.problem = cp.Problem(cp.Minimize(self.s), cons)

    def solve(self, sigma: float = 0.0, cot: float = 0.0) -> tuple[np.ndarray | None, float]:
        """(P, margin s) of the SDP at σ and cot θ; (None, nan) when the solver fails.

        P is verified by the caller; σ and s are in the units of the matrices given.
        """
        self.sigma.value, self.cot.value = float(sigma), float(cot)
        self.n_solves += 1
        t0 = time.perf_counter()
        ok = solve_sdp(self.problem, self.solver, self.options)
        self.solve_time += time.perf_counter() - t0
        if not ok or self.p.value is None or self.s.value is None:
            return None, math.nan
        return 0.5 * (self.p.value + self.p.value.T), float(self.s.value)


def solve_sdp(problem: cp.Problem, solver: str, options: dict) -> bool:
    """Solve; on a numerical failure retry with the solver's `FALLBACK_OPTIONS`.

    True when the solver reports an (possibly inaccurate) optimum: callers verify the result.
    The fallback settings that worked are remembered in ``options`` (key ``_fallback``), so
    later solves with the same dict try them first.
    """
    tried = [options.get("_fallback", {})] + [
        x for x in ({}, *FALLBACK_OPTIONS.get(solver, ())) if x != options.get("_fallback", {})
    ]
    base = {k: v for k, v in options.items() if k != "_fallback"}
    for extra in tried:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # "inaccurate": P is verified
                problem.solve(solver=solver, **{**base, **extra})
        except (cp.error.SolverError, ArithmeticError, ValueError):
            continue
        if problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            options["_fallback"] = extra
            return True
    return False


def _maximize(
    attempt: Callable[[float], tuple[float, float]],
    hi: float,
    start: float,
    rel_tol: float,
    *,
    first: float | None = None,
    expand: bool = False,
    max_solves: int = 40,
) -> float:
    """Largest x whose SDP is feasible, by a safeguarded secant search on the SDP margin.

    ``attempt(x)`` solves the SDP at x and returns (v, s): v the value its P *verifies*
    (−inf without a P) and s the SDP optimum (the margin, < 0 when feasible). x counts as
    feasible when v ≥ x. The best verified v is a valid lower bound; infeasible trials and
    `hi` (an upper bound of any certificate) bound the bracket from above. Next trial: the
    root of the margin's secant through the last two feasible trials, pushed by rel_tol/2
    above (so a good prediction closes the bracket from both sides), else the bracket's
    midpoint. Stops when the bracket is narrower than `rel_tol` (relative).

    Parameters
    ----------
    first : float, optional
        A trial before `start` (just below `hi` for a single matrix, where the certificate is
        exact).
    expand : bool
        When `start` is infeasible, step downwards (negative σ) until a trial is feasible.
    """
    best, upper = -math.inf, hi
    left: list[tuple[float, float]] = []

    def run(x: float) -> bool:
        nonlocal best, upper
        v, s = attempt(x)
        best = max(best, v)
        if v >= x and math.isfinite(s):
            left.append((x, s))
            return True
        upper = min(upper, x)
        return False

    if first is not None and run(first):
        return best
    if not run(start):
        if not expand:
            return best
        span = max(abs(hi), 1.0)
        for k in range(8):
            if run(start - span * 2.0**k):
                break
        else:
            return best
    for _ in range(max_solves):
        width = rel_tol * max(abs(best), abs(upper), 1e-12)
        if upper - best <= width:
            break
        x = math.nan
        if len(left) >= 2 and left[-1][1] != left[-2][1]:
            (x1, s1), (x2, s2) = left[-2], left[-1]
            x = x2 - s2 * (x2 - x1) / (s2 - s1) + 0.5 * width
        if not (best + 0.25 * width < x < upper - 0.25 * width):
            x = 0.5 * (best + upper)
        run(x)
    return best


def check_solver(solver: str) -> str:
    """The SDP solver's cvxpy name (upper case).

    Raises
    ------
    ConfigError
        `solver` is not one of `SDP_SOLVERS`, or is not installed.
    """
    name = str(solver).upper()
    if name not in SDP_SOLVERS:
        raise ConfigError("solver", f"must be one of {', '.join(SDP_SOLVERS)}, got {solver!r}")
    if name not in cp.installed_solvers():
        raise ConfigError("solver", f"the SDP solver {name} is not installed")
    return name


def _as_matrices(
    matrices: Polytope | np.ndarray | Sequence[np.ndarray], labels: Sequence[str] | None
) -> tuple[np.ndarray, tuple[str, ...], str]:
    if isinstance(matrices, Polytope):
        return np.asarray(matrices.matrices), matrices.labels, matrices.rule
    mats = np.asarray(matrices, float)
    if mats.ndim == 2:
        mats = mats[None]
    if mats.ndim != 3 or mats.shape[1] != mats.shape[2] or mats.shape[0] == 0:
        raise ConfigError("matrices", f"expected a stack (K, r, r) of matrices, got {mats.shape}")
    if not np.all(np.isfinite(mats)):
        raise ConfigError("matrices", "every entry must be finite")
    names = tuple(labels) if labels is not None else tuple(f"A[{k}]" for k in range(len(mats)))
    if len(names) != len(mats):
        raise ConfigError("labels", f"expected {len(mats)} labels, got {len(names)}")
    return mats, names, "given matrices"


def _check_options(
    solver: str,
    zeta_min: float | None,
    rel_tol: float,
    solver_options: Mapping[str, object] | None,
) -> tuple[str, dict]:
    """The solver's name and its options (`SOLVER_OPTIONS` updated by `solver_options`)."""
    name = check_solver(solver)
    if zeta_min is not None and not (0.0 < zeta_min < 1.0):
        raise ConfigError("zeta_min", f"must lie in (0, 1), got {zeta_min!r}")
    if not (0.0 < rel_tol < 0.5):
        raise ConfigError("rel_tol", f"must lie in (0, 0.5), got {rel_tol!r}")
    options = dict(SOLVER_OPTIONS.get(name, {}))
    options.update(solver_options or {})
    return name, options


class _Found(NamedTuple):
    """What one search found: the best verified value (in the units of the matrices searched),
    its P (None: nothing verified) and the SDP work done."""

    value: float
    p: np.ndarray | None
    n_solves: int
    solve_time: float


def _search_decay(
    scaled: np.ndarray,
    hi: float,
    zeta_min: float | None,
    solver: str,
    options: dict,
    rel_tol: float,
) -> _Found:
    """Largest σ (units of `scaled`) one P proves, jointly with ζ ≥ zeta_min when given.

    `hi` is an upper bound (the smallest true decay rate); the search steps below 0 when even
    σ = 0 is infeasible (an unstable set gets its negative σ).
    """
    cot_min = 0.0 if zeta_min is None else zeta_min / math.sqrt(1.0 - zeta_min**2)
    sdp = LyapunovSdp(
        scaled, decay=True, sector=zeta_min is not None, solver=solver, options=options
    )
    found: dict[str, tuple[float, np.ndarray]] = {}

    def try_sigma(x: float) -> tuple[float, float]:
        p, margin = sdp.solve(sigma=x, cot=cot_min)
        if p is None:
            return -math.inf, math.nan
        v = decay_of(p, scaled)
        if zeta_min is not None and zeta_of(p, scaled) < zeta_min:
            v = -math.inf
        if v > found.get("sigma", (-math.inf, None))[0]:
            found["sigma"] = (v, p)
        return v, margin

    single = len(scaled) == 1
    best = _maximize(
        try_sigma,
        hi,
        0.0 if hi > 0 else hi - max(abs(hi), 1.0),
        rel_tol,
        first=hi - 0.5 * rel_tol * abs(hi) if single else None,
        expand=True,
    )
    if "sigma" not in found or best == -math.inf:
        return _Found(-math.inf, None, sdp.n_solves, sdp.solve_time)
    return _Found(*found["sigma"], sdp.n_solves, sdp.solve_time)


def _search_zeta(
    scaled: np.ndarray, upper_zeta: float, solver: str, options: dict, rel_tol: float
) -> _Found:
    """Largest ζ > 0 the sector LMI proves with a P of its own (p None when none is > 0)."""
    sdp = LyapunovSdp(scaled, decay=False, sector=True, solver=solver, options=options)
    found: dict[str, tuple[float, np.ndarray]] = {}

    def try_zeta(z: float) -> tuple[float, float]:
        z = min(max(z, 0.0), 1.0 - 1e-12)
        q, margin = sdp.solve(cot=z / math.sqrt(1.0 - z * z))
        if q is None:
            return -math.inf, math.nan
        v = zeta_of(q, scaled)
        if v > found.get("zeta", (-math.inf, None))[0]:
            found["zeta"] = (v, q)
        return v, margin

    z_hi = min(upper_zeta, 1.0 - 1e-9)
    single = len(scaled) == 1
    _maximize(try_zeta, z_hi, 0.0, rel_tol, first=z_hi * (1 - 0.5 * rel_tol) if single else None)
    if "zeta" not in found or found["zeta"][0] <= 0:
        return _Found(0.0, None, sdp.n_solves, sdp.solve_time)
    return _Found(*found["zeta"], sdp.n_solves, sdp.solve_time)


@dataclass(frozen=True)
class _Set:
    """The fixed facts of one certification (the `Certificate` fields its searches keep)."""

    mats: np.ndarray
    names: tuple[str, ...]
    rule: str
    solver: str
    upper_sigma: float
    upper_zeta: float
    t_start: float

    def certificate(
        self,
        status: str,
        sigma: float,
        zeta: float | None,
        work: Sequence[_Found] = (),
        p: np.ndarray | None = None,
        p_sector: np.ndarray | None = None,
    ) -> Certificate:
        """The `Certificate` of this set; `work` the searches done (their SDP counts add up)."""
        r = self.mats.shape[1]
        return Certificate(
            sigma=float(sigma),
            zeta=None if zeta is None else float(zeta),
            P=frozen(p) if p is not None else frozen(np.full((r, r), np.nan)),
            p_sector=frozen(p_sector) if p_sector is not None else None,
            n_vertices=len(self.mats),
            solver=self.solver,
            status=status,
            vertices=self.names,
            rule=self.rule,
            upper_sigma=self.upper_sigma,
            upper_zeta=self.upper_zeta,
            n_solves=sum(f.n_solves for f in work),
            solve_time_s=sum((f.solve_time for f in work), 0.0),
            time_s=time.perf_counter() - self.t_start,
        )


def certify(
    matrices: Polytope | np.ndarray | Sequence[np.ndarray],
    *,
    zeta_min: float | None = None,
    sector: bool = False,
    solver: str = "CLARABEL",
    rel_tol: float = 1e-3,
    labels: Sequence[str] | None = None,
    solver_options: Mapping[str, object] | None = None,
) -> Certificate:
    """Largest decay rate σ (and damping ζ) one quadratic Lyapunov function proves for a set.

    One-dimensional search on σ (safeguarded secant on the SDP margin, else bisection), each
    trial the SDP min s s.t. tr P = r, P ≽ 0,
    A_kᵀP + P·A_k + 2σ·P ≼ s·I for all k; a P found is re-verified (`decay_of`) and the
    reported σ is what it proves.

    Parameters
    ----------
    matrices : Polytope or ndarray, shape (K, r, r)
        Reduced (no structural zero) state matrices in common coordinates (1/s).
    zeta_min : float, optional
        Also require the damping sector ζ ≥ zeta_min with the same P (σ is then the largest
        decay rate jointly certifiable with it).
    sector : bool
        Without ``zeta_min``: also find, by a second bisection with its own P (`p_sector`),
        the largest ζ the sector LMI proves.
    solver : {"CLARABEL", "SCS", ...}
        cvxpy SDP solver (Clarabel: interior point, the default; SCS: first order).
    rel_tol : float
        Relative width of the final search bracket.
    labels : sequence of str, optional
        Names of the matrices (taken from a Polytope).
    solver_options : mapping, optional
        Passed to the solver (default `SOLVER_OPTIONS`).

    Returns
    -------
    Certificate

    Raises
    ------
    ConfigError
        For a bad argument (matrix shapes, solver name, zeta_min outside (0, 1)).
    """
    t_start = time.perf_counter()
    mats, names, rule = _as_matrices(matrices, labels)
    name, options = _check_options(solver, zeta_min, rel_tol, solver_options)
    lam = np.concatenate([np.linalg.eigvals(a) for a in mats])
    upper_sigma = float(-np.max(lam.real))
    upper_zeta = float(np.min(damping_of(lam)))
    cset = _Set(mats, names, rule, name, upper_sigma, upper_zeta, t_start)
    if zeta_min is not None and upper_zeta < zeta_min:
        return cset.certificate("infeasible", math.nan, upper_zeta)
    # solve on A/ρ (O(1) numbers); σ scales with ρ, ζ does not
    rho = float(max(np.linalg.norm(a, 2) for a in mats))
    scaled = mats / rho
    dec = _search_decay(scaled, upper_sigma / rho, zeta_min, name, options, rel_tol)
    if dec.p is None:
        status = "infeasible" if zeta_min is not None else "solver_failed"
        return cset.certificate(status, math.nan, None if zeta_min is None else 0.0, [dec])
    sigma = dec.value * rho
    status = "certified" if sigma > 0 else "not_certified"
    if not sector or zeta_min is not None:
        zeta = None if zeta_min is None else zeta_of(dec.p, scaled)
        return cset.certificate(status, sigma, zeta, [dec], dec.p)
    zet = _search_zeta(scaled, upper_zeta, name, options, rel_tol)
    return cset.certificate(status, sigma, zet.value, [dec, zet], dec.p, zet.p)
