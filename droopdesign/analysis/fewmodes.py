"""The few modes that matter of a large state matrix: the rightmost ones, with a certificate.

A dense eigen-decomposition costs O(m³); for a network of hundreds of inverters only the
rightmost modes (the least-damped, and every unstable one) decide the margins. They are found
by Arnoldi (ARPACK, `scipy.sparse.linalg.eigs`) on the **Cayley transform** of A about the
vertical line Re λ = −α:

    C = (A − σ₁I)⁻¹(A − σ₂I) = I + 2h·(A − σ₁I)⁻¹,   σ₁ = −α + h,  σ₂ = −α − h  (h > 0),

one sparse LU of the real matrix A − σ₁I (shift-invert; for an A held as its descriptor
pencil, `droopdesign.model.descriptor.Descriptor`, the LU of the bordered pencil, which keeps
the network's sparsity). An eigenvalue λ of A is one of C, c = (λ − σ₂)/(λ − σ₁), and
|c| > 1 exactly when Re λ > −α. ARPACK returns the k eigenvalues of C of largest modulus;
with ρ the smallest modulus among them, *every* eigenvalue of A with |c| > ρ is among the k.
When ρ ≤ 1 that region holds the half-plane Re λ > x_ρ with x_ρ = (σ₂ + ρσ₁)/(1 + ρ) ≤ −α
(the rightmost point of the Apollonius circle |c| = ρ): no mode right of x_ρ is missed
(`FewModes.certified_re`).

A certificate is **accepted only when a mode other than the structural one lies right of
it** (else the margins of the modes found would not be A's: a network whose fast modes crowd
at |c| ≈ 1 fills the k with them, the droop modes left of the line; Kerber's Vorstadtnetz
reported a decay rate of 479 665 1/s so, against 31.3 1/s): the line is then moved left and
the search repeated, and a search that never holds one raises (the caller's dense fallback).

The first line and its h come from a cheap **probe** (`_first_line`): the k eigenvalues
nearest σ₀ = window/2 by plain shift-invert. The line moves to hold about `PROBE_SHARE` of
them (right, where the slow modes crowd at the axis, with h = `PROBE_SCALE`·α, which spreads
the crowd in |c|; or left, where they all lie left of −window). When ρ > 1 (more than k
modes right of −α) the line is moved right and the search repeated; when every mode found
is unstable (the line stays at or left of the imaginary axis: every unstable mode is
wanted), the spectrum is **sliced in |c|** (`_unstable_batches`): the modes found are locked
(deflated: an orthonormal basis of their invariant subspace, real) and the next k sought
outside them with the same factorization, batch after batch, until a batch reaches |c| ≤ 1;
its smallest |c| certifies the line for all of them, each batch costing ARPACK m·k² instead
of one search of every mode at m·(total)². After `MAX_TRIES`, or when the line cannot move,
the number of modes is doubled.

The left eigenvectors come, for a sparse A, from transposed shift-invert searches (the
eigenvectors of Aᵀ nearest σ₀, the probe's factorization; then nearest complex shifts amid
the complex modes still unmatched, a dozen a shift) matched to the modes by eigenvalue, and
from inverse iteration on (A − λI)ᴴ for the others (one sparse LU per complex-conjugate pair, A
being real: the left vector of λ̄ is w̄); for a dense A from the same search on Cᵀ (the same
factorization, transposed). Each eigenvalue is refined by the two-sided Rayleigh quotient
wᴴAv / wᴴv.

**Residuals.** Every pair's normwise backward error ‖Av − λv‖/(‖A‖‖v‖) (and the left one's)
is held to a bound derived from ARPACK's own tolerance τ through the transform it ran on
(`_Search.bound`): a Ritz pair of (A − σI)⁻¹ with residual ≤ τ·|θ| is an eigenpair of A with
‖Av − λv‖ ≤ τ·‖A − σI‖ (and of C: times |λ − σ₂|/(2h)), plus the rounding of the
products, `RESIDUAL_SAFETY` times over. A pair above it (a Ritz vector ARPACK let pass at a
near-double eigenvalue, at one BLAS thread and not at two) is refined by two steps of
inverse iteration at its own eigenvalue; one still above it fails the search. The start
vectors are fixed (seeded), so one machine and thread count give one answer.

**Work.** The Arnoldi steps of one call are bounded up front (`_Work`, `work_limit`): a
search that has taken the time of the dense decomposition it stands in for (`DENSE_NS`·m³,
counted in steps, never measured: the same on a loaded machine) stops, and the caller's dense
fallback runs (a stiff network whose search crowds: Kerber's Vorstadtnetz, 18 105 solves in
8.0 s against 1.25 s densely), or refuses, by its memory bound.

The certificate holds as far as ARPACK's converged Ritz values are the k largest of C: a
Krylov method started from one vector may miss a second copy of an eigenvalue of geometric
multiplicity above one (exactly symmetric networks); the dense path has no such caveat. It is
checked against an **independent count** (`_parity_check`): A being real, the sign of
det(A − xI) at the certified line x, from one sparse LU, is (−1) to the number of real
eigenvalues left of x, so it gives the parity of those right of x; the real modes found there
must have that parity (a missed real
mode, or a missed copy of one, fails the search; a missed complex pair cannot be seen so).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from droopdesign._arrays import frozen
from droopdesign.model.descriptor import Descriptor, lu_det_sign

#: Smallest accepted |wᴴv| / (‖w‖‖v‖) of a mode's left and right vectors (below it the left
#: vector is recomputed by inverse iteration: a neighbour's, at a near-double eigenvalue).
PAIRED_COS = 1e-8
#: Default number of modes computed on the few-modes path.
DEFAULT_COUNT = 60
#: Default line of the first search, Re λ = −DEFAULT_WINDOW (1/s): near the imaginary axis,
#: where the modes that matter are. (A line far left, 100 1/s, holds far more than `count`
#: modes of a large network, and ARPACK's search there, its wanted |c| crowded near 1, was the
#: slowest of all: 13–19 s of 48 at 1000 inverters; the certified line comes from the k-th
#: |c| whatever the first line.)
DEFAULT_WINDOW = 1.0
#: Default h of the Cayley transform (1/s), about ω₀ of a 60 Hz network.
DEFAULT_SCALE = 400.0
#: Fill (nnz / m²) above which the shift is factored densely by LAPACK rather than by SuperLU.
DENSE_FILL = 0.1
#: ARPACK's relative accuracy of the Ritz values of C (0, machine precision, took 1.5–1.7×
#: the time of one 60-mode search at 1000 inverters); each eigenvalue is then refined by the
#: two-sided Rayleigh quotient, and every pair's residual checked (module docstring).
ARPACK_TOL = 1e-12
#: The residual bound is this many times the one derived from ARPACK's tolerance.
RESIDUAL_SAFETY = 100.0
#: Searches with the line moved right before the number of modes is doubled.
MAX_TRIES = 4
#: `_Work`, in nanoseconds of one core of the reference machine (the 2-core machine of
#: results/benchmarks/scale.md, one BLAS thread): the dense decomposition of an m-state A
#: takes about `DENSE_NS`·m³ (with both eigenvector sets and the participation: 0.21 s at
#: 534 states, 0.90–1.03 s at 994, 2.84–3.00 s at 1530, 6.29 s at 1990), one Arnoldi step
#: `STEP_NS` + `ORTHO_NS`·m·ncv + `SOLVE_NS`·(entries of A, or of its pencil, + m)
#: (0.44 ms at 1035 states, 1.6 ms at 7664, ncv = 140).
DENSE_NS = 1.0
STEP_NS = 5e4
ORTHO_NS = 1.0
SOLVE_NS = 20.0
#: `_Work`: a search may always take this long (ns of the reference machine, one second: a
#: small matrix's search, whose dense decomposition is cheaper still, is left to finish).
MIN_SEARCH_NS = 1e9
#: `_Work`: and at least this many solves.
MIN_SOLVES = 100
#: `_unstable_batches`: a batch after one whose smallest |c| is below 1 + LAST_BATCH_GAP
#: takes h = LAST_BATCH_SCALE (1000 inverters at the paper's gains, 180 modes in three
#: batches of 60: 17.1 s with h = 150 in the last, 26.1 s with 400, 27.6 s with 60; with
#: h = 150 in every search 17.7 s; a default h of 150 weakens the certified line of a
#: small search: the modes near ±ω₀ then fill it).
LAST_BATCH_GAP = 0.02
LAST_BATCH_SCALE = 150.0
#: Modes per complex shift of the left vectors' transposed searches (`_probe_left`).
LEFT_GROUP = 12
#: The first line holds about this share of the probe's modes (`_first_line`).
PROBE_SHARE = 0.75
#: h of the first search as a multiple of its α (between 2α and `DEFAULT_SCALE`): where the
#: modes near the line are slow and crowd near the axis, a small h spreads them (1000
#: inverters, kp = 1e-4, α = 0.3: h = 50 took 2237 Arnoldi steps, h = 100 2491, h = 25 3859,
#: h = 400 about 7800).
PROBE_SCALE = 150.0
#: ... and at least this (1/s): at 3000 inverters (kp = 1e-4, α = 0.051) 150·α = 7.65 took
#: 20 700 solves, h = 25 4710, h = 60 4809, h = 150 9534: a small h crowds the far modes at
#: |c| ≈ 1 − 4h·d/|λ|², as a large one crowds the slow ones at 1 ± 2d/h.
PROBE_MIN_SCALE = 40.0
#: The structural mode: the mode whose right vector is this aligned with the structural one.
STRUCTURAL_COS = 0.5

Solver = Callable[..., np.ndarray]


class FewModesError(ValueError):
    """The few-modes search could not certify its modes (the caller falls back densely)."""


@dataclass
class _Work:
    """The solves one `rightmost_modes` call may do (module docstring), and those done."""

    limit: int
    done: int = 0

    def maxiter(self, ncv: int, k: int) -> int:
        """ARPACK's restarts (about ncv − k solves each) left in the budget (at least 1)."""
        return max(1, (self.limit - self.done) // max(1, ncv - k))

    def exhausted(self) -> bool:
        return self.done >= self.limit


@dataclass
class _Operator:
    """What the search needs of A: products, shifted solves (counted in `work`), its 1-norm.

    `a`: a CSC matrix or a `Descriptor` (whose solves factor the bordered pencil).
    """

    a: scipy.sparse.csc_matrix | Descriptor
    work: _Work = field(default_factory=lambda: _Work(MIN_SOLVES))
    _norm: list = field(default_factory=list)

    @property
    def m(self) -> int:
        return int(self.a.shape[0])

    @property
    def dense_lu(self) -> bool:
        """Factored densely (a matrix denser than `DENSE_FILL`: a Kron-reduced network)."""
        return not isinstance(self.a, Descriptor) and self.a.nnz > DENSE_FILL * self.m**2

    def solver(self, shift: complex, permc: str = "COLAMD") -> Solver:
        """x ↦ (A − shift·I)⁻¹x (transposed: (A − shift·I)⁻ᵀx), each call counted."""
        solve = self._raw_solver(shift, permc)
        work = self.work

        def counted(x: np.ndarray, transpose: bool = False) -> np.ndarray:
            work.done += 1 if np.ndim(x) == 1 else int(np.shape(x)[1])
            return solve(x, transpose)

        return counted

    def _raw_solver(self, shift: complex, permc: str) -> Solver:
        m = self.m
        if isinstance(self.a, Descriptor):
            return self.a.shifted(shift)
        if self.dense_lu:
            factor = scipy.linalg.lu_factor(self.a.toarray() - shift * np.eye(m))
            return lambda x, t=False: scipy.linalg.lu_solve(factor, x, trans=1 if t else 0)
        shifted = (self.a - shift * scipy.sparse.identity(m, format="csc")).tocsc()
        lu = scipy.sparse.linalg.splu(shifted, permc_spec=permc)
        if np.iscomplexobj(shifted):  # a complex shift: a complex LU
            return lambda x, t=False: lu.solve(np.asarray(x, complex), trans="T" if t else "N")
        return lambda x, t=False: lu.solve(np.asarray(x), trans="T" if t else "N")

    def dot(self, x: np.ndarray) -> np.ndarray:
        """A·x."""
        return self.a @ x

    def tdot(self, x: np.ndarray) -> np.ndarray:
        """Aᵀ·x."""
        return self.a.rmatvec(x) if isinstance(self.a, Descriptor) else self.a.T @ x

    @property
    def norm1(self) -> float:
        """‖A‖₁ (a matrix's exactly; a descriptor's by Hager's estimate, a lower bound within
        a small factor, from a fixed start)."""
        if not self._norm:
            if isinstance(self.a, Descriptor):
                self._norm.append(_hager_norm1(self.dot, self.tdot, self.m))
            else:
                self._norm.append(float(scipy.sparse.linalg.norm(self.a, 1)))
        return max(self._norm[0], 1e-300)


def _hager_norm1(dot: Callable, tdot: Callable, m: int, steps: int = 5) -> float:
    """Hager's (LAPACK dlacon's) estimate of ‖A‖₁ from x = (1/m, …, 1/m)."""
    x = np.full(m, 1.0 / m)
    est = 0.0
    for _ in range(steps):
        y = dot(x)
        est_new = float(np.abs(y).sum())
        z = tdot(np.sign(y) + (y == 0))
        j = int(np.argmax(np.abs(z)))
        if est_new <= est or np.abs(z[j]) <= z @ x:
            return max(est, est_new)
        est = est_new
        x = np.zeros(m)
        x[j] = 1.0
    return est


#: The probe's shift σ₀, its solver x ↦ (A − σ₀I)⁻¹x (transposed: (A − σ₀I)⁻ᵀx) and the
#: radius of its disk |λ − σ₀| ≤ r (the modes it found; 0 where it found none).
Probe = tuple[float, Solver, float]


@dataclass(frozen=True)
class FewModes:
    """Rightmost eigenpairs of a state matrix.

    Attributes
    ----------
    eigenvalues : ndarray of complex, shape (k,)
        λ (1/s), unordered.
    right, left : ndarray of complex, shape (m, k)
        Right and left eigenvectors (columns), not normalized.
    certified_re : float
        Every eigenvalue of A with Re λ > certified_re (1/s) is among `eigenvalues`; a mode
        other than the structural one lies right of it.
    searches : int
        ARPACK runs it took.
    solves : int
        Shifted solves it did (each an application of (A − σI)⁻¹ or its transpose).
    residual : float
        The largest backward error of its pairs (left and right, relative to ‖A‖₁).
    residual_bound : float
        The bound it was held to (module docstring).
    """

    eigenvalues: np.ndarray
    right: np.ndarray
    left: np.ndarray
    certified_re: float
    searches: int
    solves: int = 0
    residual: float = 0.0
    residual_bound: float = 0.0


@dataclass
class _Search:
    """The residual bound of the ARPACK runs made so far (module docstring)."""

    norm: float
    amplification: float = 1.0

    def ran(self, shift: complex, h: float | None = None, lam: np.ndarray | None = None) -> None:
        """Account one run at `shift` (on C with `h`, for the eigenvalues `lam`: the factor
        |λ − σ₂|/(2h), σ₂ = shift − 2h)."""
        amp = 1.0 + abs(shift) / self.norm
        if h is not None and lam is not None and lam.size:
            amp *= max(1.0, float(np.max(np.abs(lam - (shift - 2 * h)))) / (2 * h))
        self.amplification = max(self.amplification, amp)

    def bound(self, m: int) -> float:
        eps = np.finfo(float).eps
        return RESIDUAL_SAFETY * (ARPACK_TOL * self.amplification + np.sqrt(m) * eps)


def _eigs(op: scipy.sparse.linalg.LinearOperator, k: int, work: _Work, **kw: object) -> tuple:
    """`scipy.sparse.linalg.eigs` (largest modulus) within the work budget (ARPACK's maxiter
    from what is left; ArpackNoConvergence past it)."""
    m = op.shape[0]
    ncv = int(kw.pop("ncv", min(m - 1, 2 * k + 20)))
    if work.exhausted():
        raise scipy.sparse.linalg.ArpackNoConvergence("work budget spent", [], [])
    return scipy.sparse.linalg.eigs(
        op, k=k, which="LM", ncv=ncv, maxiter=work.maxiter(ncv, k), **kw
    )


def _arnoldi(
    solve: Solver, m: int, k: int, h: float, transpose: bool, work: _Work
) -> tuple[np.ndarray, np.ndarray]:
    """ARPACK's k largest-modulus eigenpairs of C = I + 2h·(A − σ₁I)⁻¹ (or of Cᵀ)."""
    op = scipy.sparse.linalg.LinearOperator(
        (m, m), matvec=lambda x: x + 2 * h * solve(np.asarray(x), transpose), dtype=float
    )
    v0 = np.random.default_rng(0).standard_normal(m)
    return _eigs(op, k, work, v0=v0, tol=ARPACK_TOL)


def _locked_batch(
    solve: Solver, q: np.ndarray, k: int, h: float, seed: int, work: _Work
) -> tuple[np.ndarray, np.ndarray]:
    """The next k largest-modulus eigenpairs (c, v) of C = I + 2h·(A − σ₁I)⁻¹ outside the
    invariant subspace spanned by the orthonormal, real columns of q: ARPACK on
    P·C (P = I − q·qᵀ), whose spectrum is C's less the locked modes (0 on span q), each
    eigenvector then completed to C's own, v = u + q·x with (T₁₁ − c)·x = −qᵀ·C·u,
    T₁₁ = qᵀ·C·q."""
    m = q.shape[0]

    def c_of(x: np.ndarray) -> np.ndarray:
        if np.iscomplexobj(x):
            return x + 2 * h * (solve(x.real, False) + 1j * solve(x.imag, False))
        return x + 2 * h * solve(x, False)

    def deflated(x: np.ndarray) -> np.ndarray:  # P·C·P = P·C, as C maps span q into itself
        y = c_of(np.asarray(x).ravel())
        return y - q @ (q.T @ y)

    op = scipy.sparse.linalg.LinearOperator((m, m), matvec=deflated, dtype=float)
    v0 = np.random.default_rng(seed).standard_normal(m)
    c, u = _eigs(op, k, work, v0=v0, tol=ARPACK_TOL)
    t11 = q.T @ np.column_stack([c_of(q[:, j]) for j in range(q.shape[1])])
    qcu = q.T @ np.column_stack([c_of(u[:, j]) for j in range(k)])
    v = np.empty_like(u)
    for j in range(k):
        v[:, j] = u[:, j] - q @ np.linalg.solve(t11 - c[j] * np.eye(t11.shape[0]), qcu[:, j])
    return c, v


def _with_conjugates(lam: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(λ, v) with the missing conjugate partners added: ARPACK returns exactly k pairs and
    may keep one of a complex pair at the k boundary; A (and every shift) being real, λ̄ is an
    eigenvalue with the vector v̄. Locking λ's vector locks λ̄'s too (`_lock` spans Re v and
    Im v), so a partner not added here would never be found, nor reported."""
    tol = 1e-8 * np.maximum(1.0, np.abs(lam))
    complex_ = np.abs(lam.imag) > 1e-10 * np.maximum(1.0, np.abs(lam))
    lone = [j for j in np.flatnonzero(complex_) if np.min(np.abs(lam - np.conj(lam[j]))) > tol[j]]
    if not lone:
        return lam, v
    return np.concatenate([lam, lam[lone].conj()]), np.concatenate([v, v[:, lone].conj()], axis=1)


def _lock(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """q extended by an orthonormal real basis of the span of the complex vectors v (and
    their conjugates): the invariant subspace of the modes found so far."""
    basis = np.concatenate([q, v.real, v.imag], axis=1)
    u, sv, _ = np.linalg.svd(basis - q @ (q.T @ basis), full_matrices=False)
    new = u[:, sv > 1e-10 * max(float(sv[0]), 1e-300)]
    return np.concatenate([q, new], axis=1)


def _unstable_batches(
    op: _Operator,
    k: int,
    alpha: float,
    h: float,
    first: tuple[np.ndarray, np.ndarray, Solver],
    search: _Search,
) -> tuple[np.ndarray, np.ndarray, float, Solver, float, int]:
    """Spectrum slicing in |c| where a search of k modes found only unstable ones: the modes
    found are locked (deflated) and the next k sought outside them, with the same Cayley
    transform and factorization, until a batch reaches |c| ≤ 1 (its smallest |c| certifies
    the line, as one search would); each batch costs ARPACK m·k², not m·(total)² as one
    search for every mode at once. A batch after one whose smallest |c| came within
    `LAST_BATCH_GAP` of 1 (near the line, where the droop modes crowd at the axis) takes
    h = `LAST_BATCH_SCALE`: the locked modes span an invariant subspace of A, so they are
    deflated from any Cayley transform of it, and the last batch's certificate is its own
    transform's. Each batch's lone halves of complex pairs get their partners
    (`_with_conjugates`) before they are locked. (λ, right vectors, bound or inf, the last
    shift's solver, its h (1/s), the number of ARPACK runs; `first`: the first search's λ,
    right vectors and solver.)"""
    m = op.m
    lam, vr, solve = first
    lam, vr = _with_conjugates(lam, vr)
    q = _lock(np.zeros((m, 0)), vr)
    lams, vrs = [lam], [vr]
    rho = np.inf
    for batch in range(1, m):
        if q.shape[1] + k > m - 2:
            break
        if rho < 1.0 + LAST_BATCH_GAP and h > max(2.0 * alpha, LAST_BATCH_SCALE):
            h = max(2.0 * alpha, LAST_BATCH_SCALE)  # near the line: the crowd at the axis
            solve = op.solver(-alpha + h)
        s1, s2 = -alpha + h, -alpha - h
        try:
            c, v = _locked_batch(solve, q, k, h, batch, op.work)
        except scipy.sparse.linalg.ArpackNoConvergence:  # not certified: the caller grows k
            break
        lam_b, v = _with_conjugates(s1 + 2 * h / (c - 1.0), v)
        search.ran(s1, h, lam_b)
        lams.append(lam_b)
        vrs.append(v)
        rho = float(np.min(np.abs(c)))
        if rho <= 1.0:
            bound = (s2 + rho * s1) / (1.0 + rho)
            lam_all, v_all = np.concatenate(lams), np.concatenate(vrs, axis=1)
            return lam_all, v_all, float(bound), solve, h, batch + 1
        q = _lock(q, v)
    return np.concatenate(lams), np.concatenate(vrs, axis=1), np.inf, solve, h, len(lams)


def _cayley_search(
    op: _Operator, k: int, alpha: float, h: float, search: _Search
) -> tuple[np.ndarray, np.ndarray, float, Solver]:
    """k largest-|c| eigenpairs of the Cayley transform about Re λ = −alpha (h > alpha puts
    σ₁ right of the structural λ = 0): (λ, right vectors, certified Re bound or inf, the
    shift's solver)."""
    s1, s2 = -alpha + h, -alpha - h
    solve = op.solver(s1)
    c, vr = _arnoldi(solve, op.m, k, h, False, op.work)
    lam = s1 + 2 * h / (c - 1.0)  # c = 1 + 2h/(λ − σ₁)
    search.ran(s1, h, lam)
    rho = float(np.min(np.abs(c)))
    bound = (s2 + rho * s1) / (1.0 + rho) if rho <= 1.0 else np.inf
    return lam, vr, float(bound), solve


def _left_vectors(
    op: _Operator,
    lam: np.ndarray,
    vr: np.ndarray,
    solve: Solver,
    alpha: float,
    h: float,
    search: _Search,
    probe: Probe | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Left eigenvectors: for a sparse A, the k eigenvectors of Aᵀ nearest the probe's shift
    σ₀ (ARPACK on (A − σ₀I)⁻ᵀ, the probe's factorization: a few hundred steps) matched to
    the modes by eigenvalue, inverse iteration on (A − λI)ᴴ for a mode left unmatched; for a dense
    one (a dense LU per mode would cost O(m³) each), ARPACK on Cᵀ (the same factorization,
    transposed; Aᵀu = λu gives the left vector w = ū), each matched to its right pair by
    eigenvalue, inverse iteration for a mode left unmatched. λ refined by wᴴAv / wᴴv."""
    m, k = vr.shape
    vl = np.empty_like(vr)
    if not op.dense_lu:  # a sparse LU per mode is cheaper than a second search
        lam_t, u = _probe_left(op, probe, lam, search)
        for j, mate in enumerate(_conjugate_mates(lam)):
            # A real: the left vector of conj(λ) is conj of λ's (one LU per pair)
            if mate >= 0:
                vl[:, j] = vl[:, mate].conj()
                continue
            best, mirror = _match(lam_t, lam[j]), _match(lam_t, np.conj(lam[j]))
            if best >= 0:
                vl[:, j] = u[:, best].conj()
            elif mirror >= 0:  # the left vector of λ̄ is ū: λ's is its conjugate, u
                vl[:, j] = u[:, mirror]
            else:
                vl[:, j] = _inverse_iteration(op, lam[j])
        return _rayleigh(op, lam, vr, _paired(op, lam, vr, vl))
    s1 = -alpha + h
    c, u = _arnoldi(solve, m, k, h, True, op.work)
    lam_t = s1 + 2 * h / (c - 1.0)
    search.ran(s1, h, lam_t)
    for j, z in enumerate(lam):
        d = np.abs(lam_t - z)
        best = int(np.argmin(d))
        if d[best] <= 1e-6 * max(1.0, abs(z)) and np.sum(d <= 1e-6 * max(1.0, abs(z))) == 1:
            vl[:, j] = u[:, best].conj()
        else:  # a close pair, or missed by the transposed run
            vl[:, j] = _inverse_iteration(op, z)
    return _rayleigh(op, lam, vr, _paired(op, lam, vr, vl))


def _paired(op: _Operator, lam: np.ndarray, vr: np.ndarray, vl: np.ndarray) -> np.ndarray:
    """`vl` with every left vector that is (nearly) orthogonal to its right vector replaced
    by inverse iteration: matched by eigenvalue at a near-double eigenvalue, a mode can get
    its neighbour's left vector (wᴴv = 0 for distinct eigenvalues), which passes the
    residual check but not wᴴv ≠ 0."""
    cos = np.abs(np.einsum("ik,ik->k", vl.conj(), vr))
    cos /= np.maximum(np.linalg.norm(vl, axis=0) * np.linalg.norm(vr, axis=0), 1e-300)
    out = vl.copy()
    for j in np.flatnonzero(cos < PAIRED_COS):
        out[:, j] = _inverse_iteration(op, lam[j])
    return out


def _rayleigh(
    op: _Operator, lam: np.ndarray, vr: np.ndarray, vl: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(λ refined by the two-sided Rayleigh quotient wᴴAv / wᴴv, left vectors)."""
    w_a_v = np.einsum("ik,ik->k", vl.conj(), op.dot(vr))
    return w_a_v / np.einsum("ik,ik->k", vl.conj(), vr), vl


def _probe_left(
    op: _Operator, probe: Probe | None, lam: np.ndarray, search: _Search
) -> tuple[np.ndarray, np.ndarray]:
    """(λ, u): eigenpairs of Aᵀ (Aᵀu = λu; the left vector of λ is ū) near the modes `lam`,
    by shift-invert ARPACK on Aᵀ (a few hundred steps each): nearest the probe's shift σ₀
    (its factorization), as many as `lam` has modes in the probe's disk and 10 more; then,
    for the modes with Im λ > 0 still unmatched, in groups of `LEFT_GROUP` (ordered by angle
    about their mean) at each group's mean, a complex shift (their conjugates' vectors are
    the conjugates). Whatever ARPACK does not give is left to inverse iteration. (1000
    inverters at the paper's gains, 65 unstable pairs: six shifts took 1.2 s and matched 54,
    against about 6 s for 65 inverse iterations; one shift amid all of them, k = 116, 4.5 s.)"""
    m = op.m
    lams, us = [np.zeros(0, complex)], [np.zeros((m, 0), complex)]
    if probe is not None:
        sigma, solve, radius = probe
        inside = int(np.sum(np.abs(lam - sigma) <= 1.05 * radius))
        if inside:
            got = _transposed_near(solve, sigma, m, inside + 10, float, op.work)
            search.ran(sigma)
            lams.append(got[0])
            us.append(got[1])
    found = np.concatenate(lams)
    rest = np.array([z for z in lam if z.imag > 0 and _match(found, z) < 0], complex)
    if rest.size >= LEFT_GROUP // 2:
        rest = rest[np.argsort(np.angle(rest - rest.mean()))]
        for lo in range(0, rest.size, LEFT_GROUP):
            group = rest[lo : lo + LEFT_GROUP]
            shift = complex(group.mean())
            try:
                solve_c = op.solver(shift)
            except (RuntimeError, ValueError, scipy.linalg.LinAlgError):
                continue
            got = _transposed_near(solve_c, shift, m, group.size + 8, complex, op.work)
            search.ran(shift)
            known = np.concatenate(lams)
            new = [j for j, z in enumerate(got[0]) if not _seen(known, z)]  # neighbours' too
            lams.append(got[0][new])
            us.append(got[1][:, new])
    return np.concatenate(lams), np.concatenate(us, axis=1)


def _seen(candidates: np.ndarray, z: complex) -> bool:
    """Whether z is already among `candidates` (to 1e-10 relative: the same eigenvalue found
    by two searches, not two close ones)."""
    return bool(candidates.size) and bool(
        np.min(np.abs(candidates - z)) <= 1e-10 * max(1.0, abs(z))
    )


def _transposed_near(
    solve: Solver, shift: complex, m: int, k: int, dtype: type, work: _Work
) -> tuple[np.ndarray, np.ndarray]:
    """The k eigenpairs of Aᵀ nearest `shift` (ARPACK on (A − shift·I)⁻ᵀ), or none."""
    k = min(k, m - 2)
    op = scipy.sparse.linalg.LinearOperator(
        (m, m), matvec=lambda x: solve(np.asarray(x), True), dtype=dtype
    )
    v0 = np.random.default_rng(3).standard_normal(m).astype(dtype)
    try:
        mu, u = _eigs(op, k, work, v0=v0, tol=ARPACK_TOL)
    except scipy.sparse.linalg.ArpackError:  # the modes are left to inverse iteration
        return np.zeros(0, complex), np.zeros((m, 0), complex)
    return shift + 1.0 / mu, u


def _match(candidates: np.ndarray, z: complex) -> int:
    """The index of the one candidate within 1e-6 (relative) of z, else −1."""
    if candidates.size == 0:
        return -1
    d = np.abs(candidates - z)
    near = d <= 1e-6 * max(1.0, abs(z))
    return int(np.argmin(d)) if int(near.sum()) == 1 else -1


def _conjugate_mates(lam: np.ndarray) -> np.ndarray:
    """Per eigenvalue, the index of an earlier one that is its complex conjugate (to 1e-9
    relative, and the only such), else −1; a real eigenvalue has none."""
    mates = np.full(lam.size, -1)
    taken = np.zeros(lam.size, bool)
    for j, z in enumerate(lam):
        if z.imag == 0.0:
            continue
        d = np.abs(lam[:j] - np.conj(z))
        near = np.flatnonzero((d <= 1e-9 * max(1.0, abs(z))) & ~taken[:j] & (mates[:j] < 0))
        if near.size == 1 and abs(z.imag) > 1e-9 * max(1.0, abs(z)):
            mates[j] = int(near[0])
            taken[near[0]] = True
    return mates


def _inverse_iteration(op: _Operator, z: complex, right: bool = False) -> np.ndarray:
    """The left (`right`: the right) eigenvector of A for the eigenvalue z, by two steps on
    (A − zI)ᴴ (on A − zI), from a fixed start."""
    m = op.m
    if right:
        solve = op.solver(z * (1.0 + 1e-13) + 1e-13, "MMD_AT_PLUS_A")
        transpose = False
    else:  # SuperLU, with less fill than COLAMD's ordering on the network matrices
        solve = op.solver(np.conj(z) * (1.0 + 1e-13) + 1e-13, "MMD_AT_PLUS_A")
        transpose = True
    rng = np.random.default_rng(1)
    w = solve(rng.standard_normal(m) + 1j * rng.standard_normal(m), transpose)
    w = solve(w / np.linalg.norm(w), transpose)
    return w / np.linalg.norm(w)


def _backward_errors(
    op: _Operator, lam: np.ndarray, vr: np.ndarray, vl: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(right, left) normwise backward errors ‖Av − λv‖/(‖A‖₁‖v‖), ‖Aᵀw − λ̄w‖/(‖A‖₁‖w‖)."""
    norm = op.norm1
    right = np.linalg.norm(op.dot(vr) - vr * lam, axis=0) / np.linalg.norm(vr, axis=0)
    left = np.linalg.norm(op.tdot(vl) - vl * lam.conj(), axis=0) / np.linalg.norm(vl, axis=0)
    return right / norm, left / norm


def _checked(
    op: _Operator, lam: np.ndarray, vr: np.ndarray, vl: np.ndarray, bound: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(λ, right, left, worst backward error): every pair held to `bound`; a pair above it
    refined by inverse iteration at its eigenvalue (both vectors, its conjugate partner's
    shared), λ by the Rayleigh quotient.

    Raises
    ------
    FewModesError
        A pair is still above the bound.
    """
    right, left = _backward_errors(op, lam, vr, vl)
    bad = np.flatnonzero(np.maximum(right, left) > bound)
    if bad.size:
        vr, vl = vr.copy(), vl.copy()
        mates = _conjugate_mates(lam)
        for j in bad:
            mate = int(mates[j]) if mates[j] >= 0 else -1
            if mate >= 0 and mate in bad:
                vr[:, j], vl[:, j] = vr[:, mate].conj(), vl[:, mate].conj()
                continue
            vr[:, j] = _inverse_iteration(op, lam[j], right=True)
            vl[:, j] = _inverse_iteration(op, lam[j])
        lam, vl = _rayleigh(op, lam, vr, vl)
        right, left = _backward_errors(op, lam, vr, vl)
    worst = float(max(right.max(), left.max()))
    if not worst <= bound:
        raise FewModesError(
            f"few-modes eigenpairs not converged (backward error {worst:.2g}, bound {bound:.2g})"
        )
    return lam, vr, vl, worst


def _det_sign(op: _Operator, x: float) -> float:
    """The sign of det(A − x·I), x real, from one LU (0 where singular)."""
    if isinstance(op.a, Descriptor):
        return op.a.det_sign(x)
    m = op.m
    if op.dense_lu:
        lu, piv = scipy.linalg.lu_factor(op.a.toarray() - x * np.eye(m), check_finite=False)
        d = np.diag(lu)
        flips = int(np.sum(piv != np.arange(m))) + int(np.sum(d < 0))
        return 0.0 if np.any(d == 0) else (-1.0 if flips % 2 else 1.0)
    shifted = (op.a - x * scipy.sparse.identity(m, format="csc")).tocsc()
    return lu_det_sign(scipy.sparse.linalg.splu(shifted))


def _parity_check(op: _Operator, lam: np.ndarray, x: float) -> None:
    """The certificate against an independent count: A being real, det(A − x·I) =
    Π(λ − x) has the sign (−1)^(real eigenvalues left of x) = (−1)^(m − real eigenvalues
    right of x) (the complex ones come in pairs, so m has the parity of the real ones), from
    an LU, not from Arnoldi; the real modes found right of the certified line x must have
    that parity (a missed real mode, a second copy of one, changes it; a missed complex pair
    or two real modes do not).
    The line is moved left off any eigenvalue found within 1e-9·(1 + |x|) of it.

    Raises
    ------
    FewModesError
        The parities differ: a real mode right of the line was missed.
    """
    scale = 1e-9 * (1.0 + abs(x))
    while np.any(np.abs(lam - x) <= scale):
        x -= 10 * scale
    try:
        sign = _det_sign(op, x)
    except (RuntimeError, ValueError, scipy.linalg.LinAlgError):  # singular: no count
        return
    real = np.abs(lam.imag) <= 1e-9 * np.maximum(1.0, np.abs(lam))
    found = int(np.sum(real & (lam.real > x)))
    if sign != 0.0 and sign != (-1.0 if (op.m - found) % 2 else 1.0):
        raise FewModesError(
            f"few-modes certificate fails its determinant-sign count at Re λ = {x:.6g} 1/s "
            f"({found} real modes found right of it, an {'even' if found % 2 else 'odd'} "
            "number by the LU): a real mode was missed"
        )


def _first_line(
    a: scipy.sparse.spmatrix | Descriptor | _Operator,
    k: int,
    window: float,
    scale: float,
) -> tuple[float, float, Probe | None]:
    """(α, h, probe) of the first Cayley search from a cheap probe: the k eigenvalues nearest
    σ₀ = window/2 (plain shift-invert, whose far spectrum maps to 0 and converges in a few
    hundred steps). α puts about `PROBE_SHARE` of them right of the line Re λ = −α; h is
    `PROBE_SCALE`·α, at least `PROBE_MIN_SCALE` and 2α, and at most `scale` (or 2α). That line is taken
    where it is right of Re λ = −window, or left of it where the probe finds no mode but
    λ = 0 right of −window (a stiff network: its slow modes far left, its fast ones, far from
    σ₀, would fill a search at −window with |c| ≈ 1); else, and where the probe fails or
    finds mostly unstable modes, the defaults (window, scale). The probe only places the
    line: the certificate is the Cayley search's own."""
    op = a if isinstance(a, _Operator) else _operator(a)
    sigma = 0.5 * window
    try:
        solve = op.solver(sigma)
    except (RuntimeError, ValueError, scipy.linalg.LinAlgError):  # σ₀ an eigenvalue: no probe
        return window, max(2.0 * window, scale), None
    lin = scipy.sparse.linalg.LinearOperator(
        (op.m, op.m), matvec=lambda x: solve(np.asarray(x), False), dtype=float
    )
    v0 = np.random.default_rng(2).standard_normal(op.m)
    try:
        mu = _eigs(lin, k, op.work, v0=v0, tol=1e-6, return_eigenvectors=False)
    except scipy.sparse.linalg.ArpackError:  # no convergence: the defaults, an empty disk
        return window, max(2.0 * window, scale), (sigma, solve, 0.0)
    radius = float(np.max(np.abs(1.0 / mu)))
    re = np.sort((sigma + 1.0 / mu).real)[::-1]
    alpha = -float(re[min(k - 1, int(PROBE_SHARE * k))])
    stiff = alpha >= window and int(np.sum(re > -window)) <= 1  # only λ = 0 right of −window
    if not (0.0 < alpha < window or stiff):  # modes far from σ₀ may be right of the line
        return window, max(2.0 * window, scale), (sigma, solve, radius)  # too: at most −window
    h = max(PROBE_SCALE * alpha, PROBE_MIN_SCALE, 2.0 * alpha)
    return alpha, float(min(h, max(scale, 2.0 * alpha))), (sigma, solve, radius)


def _operator(a: object, work: _Work | None = None) -> _Operator:
    """`a` (an array, a scipy.sparse matrix or a `Descriptor`) as an `_Operator`."""
    if isinstance(a, Descriptor):
        return _Operator(a, work or _Work(MIN_SOLVES))
    return _Operator(scipy.sparse.csc_matrix(a), work or _Work(MIN_SOLVES))


def work_limit(op: _Operator, ncv: int, factor: float = 1.0) -> int:
    """The solves a search of `op`'s A may do: `factor` times the dense decomposition's time
    (`DENSE_NS`·m³), at least `MIN_SEARCH_NS`, over one Arnoldi step's (`STEP_NS` +
    `ORTHO_NS`·m·ncv + the solve's; a dense LU's solve is 2m² flops, about `ORTHO_NS`·2m²),
    at least `MIN_SOLVES`."""
    m = op.m
    solve = 2.0 * ORTHO_NS * m**2 if op.dense_lu else SOLVE_NS * (op.a.nnz + m)
    step = STEP_NS + ORTHO_NS * m * ncv + solve
    allowed = max(MIN_SEARCH_NS, factor * DENSE_NS * float(m) ** 3)
    return int(max(MIN_SOLVES, allowed / step))


def _holds_a_mode(
    lam: np.ndarray, vr: np.ndarray, bound: float, structural: np.ndarray | None, norm: float
) -> bool:
    """Whether a mode other than the structural one lies right of `bound` (module docstring):
    the structural one is the mode most aligned with `structural` (at least `STRUCTURAL_COS`),
    else, without a structural vector, λ = 0 to 1e-10·‖A‖."""
    right = lam.real > bound
    if structural is not None and np.linalg.norm(structural) > 0:
        s = np.asarray(structural) / np.linalg.norm(structural)
        cos = np.abs(s @ vr) / np.maximum(np.linalg.norm(vr, axis=0), 1e-300)
        if cos.size and cos.max() >= STRUCTURAL_COS:
            right[int(np.argmax(cos))] = False
    else:
        right &= np.abs(lam) > 1e-10 * norm
    return bool(right.any())


def rightmost_modes(
    a: np.ndarray | scipy.sparse.spmatrix | Descriptor,
    count: int = DEFAULT_COUNT,
    window: float = DEFAULT_WINDOW,
    scale: float = DEFAULT_SCALE,
    structural: np.ndarray | None = None,
    work: float = 1.0,
) -> FewModes:
    """The rightmost eigenpairs of A (at least `count` of them), certified (module docstring).

    Parameters
    ----------
    a : ndarray, scipy.sparse matrix or Descriptor, shape (m, m)
        Real state matrix (1/s).
    count : int
        Modes wanted (k ≥ 1; at most m − 2, ARPACK's limit).
    window : float
        Decay rate (1/s) of the first search line Re λ = −window.
    scale : float
        h (1/s), at least 2·α: about the spread of the wanted eigenvalues' imaginary parts
        (the network modes of a rotating frame sit near ±ω₀), for ARPACK's convergence.
    structural : ndarray, shape (m,), optional
        A's structural right null vector: its mode does not count as the mode a certificate
        must hold right of it.
    work : float
        The solves allowed, as a multiple of the dense decomposition's time (`work_limit`):
        1 where the caller can fall back to it, more where that would be refused.

    Raises
    ------
    FewModesError
        When A is too small for ARPACK (m − 2 < count), no search is certified within the
        work budget, or a pair's residual stays above its bound.
    """
    op = _operator(a)
    m = op.m
    k = int(count)
    if k < 1 or k > m - 2:
        raise FewModesError(f"{k} modes of a {m}-state matrix: use the dense decomposition")
    op.work.limit = work_limit(op, 2 * k + 20, work)
    search = _Search(op.norm1)
    try:
        return _rightmost(op, k, float(window), float(scale), structural, search)
    except scipy.sparse.linalg.ArpackError:  # no convergence within the budget
        raise FewModesError(
            f"the few-modes search was not converged within its work bound ({op.work.done} "
            f"of {op.work.limit} shifted solves, {work:g} × the dense decomposition's time)"
        ) from None


def _rightmost(
    op: _Operator,
    k: int,
    window: float,
    scale: float,
    structural: np.ndarray | None,
    search: _Search,
) -> FewModes:
    """`rightmost_modes` on an `_Operator` (ARPACK's errors left to the caller)."""
    m = op.m
    alpha, h_first, probe = _first_line(op, k, window, scale)
    if probe is not None:
        search.ran(probe[0])
    searches = 0
    while True:
        for _ in range(MAX_TRIES):
            h = h_first if searches == 0 else max(2.0 * alpha, scale)
            lam, vr, bound, solve = _cayley_search(op, k, alpha, h, search)
            searches += 1
            h_last = h
            if not np.isfinite(bound) and np.min(lam.real) > 0.0:  # all unstable: slice on
                lam, vr, bound, solve, h_last, runs = _unstable_batches(
                    op, k, alpha, h, (lam, vr, solve), search
                )
                searches += runs - 1
            if np.isfinite(bound):
                if _holds_a_mode(lam, vr, bound, structural, op.norm1):
                    found = (lam, vr, bound, solve)
                    return _finished(op, found, alpha, h_last, probe, search, searches)
                alpha = 4.0 * max(alpha, -bound)  # only the structural mode: the line left
                continue
            closer = -float(np.sort(lam.real)[::-1][k // 2])  # half of them right of it
            if not 0.0 < closer < alpha:
                break
            alpha = closer
        grow = 4 if np.min(lam.real) > 0.0 and 4 * k <= m - 2 else 2
        if grow * k > m - 2:
            raise FewModesError(f"no certified search of {k} modes of a {m}-state matrix")
        k *= grow  # every mode found unstable: likely many more (a large unstable network)


def _finished(
    op: _Operator,
    found: tuple[np.ndarray, np.ndarray, float, Solver],
    alpha: float,
    h: float,
    probe: Probe | None,
    search: _Search,
    searches: int,
) -> FewModes:
    """The `FewModes` of a certified search (`found`: λ, right vectors, bound, the last
    shift's solver): left vectors, refined eigenvalues, residuals."""
    lam, vr, bound, solve = found
    lam, vl = _left_vectors(op, lam, vr, solve, alpha, h, search, probe)
    lam, vr, vl, worst = _checked(op, lam, vr, vl, search.bound(op.m))
    _parity_check(op, lam, float(bound))
    return FewModes(
        eigenvalues=frozen(lam),
        right=frozen(vr),
        left=frozen(vl),
        certified_re=float(bound),
        searches=searches,
        solves=op.work.done,
        residual=worst,
        residual_bound=search.bound(op.m),
    )
