"""LMI certificates (cvxpy): a common quadratic Lyapunov function over a polytope of operating points.

For a found design, `certify` proves a decay rate σ (and optionally a damping sector ζ) for a
set of state matrices {A_k} with one matrix P ≻ 0:

    A_kᵀP + P·A_k + 2σ·P ≼ 0                      for all k       (decay rate σ, 1/s)
    [[sinθ·H_k, cosθ·D_k], [−cosθ·D_k, sinθ·H_k]] ≺ 0,   θ = arccos ζ   (damping ≥ ζ)

with H_k = A_kᵀP + P·A_k and D_k = A_kᵀP − P·A_k (Chilali–Gahinet's conic sector written for
A_kᵀ, which has the spectrum of A_k, so that the same P serves both LMIs). Both are linear in
A, so the certificate holds for every matrix in the convex hull of the A_k. The largest σ (or ζ)
is found by a safeguarded secant/bisection search, each step a small SDP; every P a solver
returns is re-verified with dense linear algebra, and the reported σ and ζ are exactly what
that P proves (`decay_of`, `zeta_of`), never the solver's claim.

`polytope_matrices` builds the A_k: each load (p_w, q_var) scaled by 1 ± x %, each line
impedance (r_ohm, x_ohm) by 1 ± y %, as droop operating points of the droop-equivalent config
(`droopdesign.model.uncertainty`), reduced to the quotient by the structural zero mode in
common coordinates (`reduce_structural`: every phasor in the frame of inverter 1's voltage) and
balanced by one fixed diagonal scaling. `improve_decay` is an iterative LMI design mode:
alternately certify σ with P free, then with P fixed maximize σ over the gain coefficients
c = [wf_i, kp_i·wf_i, kv'_i·wf_i] (A is affine in c), within bounds and a trust region; a step
is kept only when the re-certified σ improves. The derivation is in ``docs/lmi.md``.
"""

from __future__ import annotations

import itertools
import math
import numbers
import time
import warnings
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import cvxpy as cp
import numpy as np
import scipy.linalg

from droopdesign._arrays import frozen
from droopdesign.config import Config
from droopdesign.errors import ConfigError, OperatingPointError
from droopdesign.model import (
    AffineStateMatrix,
    droop_equivalent,
    operating_point,
    perturbed,
    system_from_config,
)
from droopdesign.model.dynamic import build_dynamic_model

#: Model levels `polytope_matrices` can build.
LEVELS = ("quasi_static", "dynamic_network")
#: SDP solvers `certify` accepts (those installed with cvxpy are used).
SDP_SOLVERS = ("CLARABEL", "SCS", "MOSEK", "CVXOPT")
#: Gain names, in the order of the coefficient blocks [wf, kp·wf, kv'·wf].
GAINS = ("kp", "kv", "wf")
#: Default solver options (SCS is first order: it needs tight tolerances for a usable P).
SOLVER_OPTIONS: dict[str, dict[str, float]] = {
    "SCS": {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 50_000},
}
#: Settings tried in turn when a solve fails numerically (Clarabel's equilibration can stall
#: on the sector LMI of the dynamic level).
FALLBACK_OPTIONS: dict[str, tuple[dict[str, object], ...]] = {
    "CLARABEL": ({"equilibrate_enable": False}, {"static_regularization_constant": 1e-7}),
}


# --------------------------------------------------------------------------------------------
# Structural reduction
# --------------------------------------------------------------------------------------------


def phasor_state(e: np.ndarray) -> np.ndarray:
    """Equilibrium state of the quasi-static model: per inverter [Δω = 0, e_d, e_q] (V).

    Parameters
    ----------
    e : ndarray of complex, shape (n,)
        Inverter voltage phasors (V, line-to-line rms).
    """
    e = np.asarray(e, complex)
    x0 = np.zeros(3 * e.size)
    x0[1::3], x0[2::3] = e.real, e.imag
    return x0


def _complex_pairs(m: int, n: int) -> list[tuple[int, int]]:
    """(re, im) state indices of every phasor: inverter voltages, then the network pairs."""
    pairs = [(3 * i + 1, 3 * i + 2) for i in range(n)]
    pairs += [(j, j + 1) for j in range(3 * n, m, 2)]
    return pairs


def reduction_map(x0: np.ndarray, n_inverters: int) -> np.ndarray:
    """The map T ((m−1) × m) from Δx to the states in the frame of inverter 1's voltage.

    For every phasor state z (inverter voltages, branch currents, node voltages)
    Δz' = (Δz − j·z0·Δδ1)·e^{−jδ1,0} with Δδ1 = Im(Δe_1 / e_1,0); frequencies are unchanged.
    The state e_q,1' (identically zero: inverter 1 defines the frame) is dropped. The
    structural vector (a common rotation j·z0) spans ker T.

    Parameters
    ----------
    x0 : ndarray, shape (m,)
        Equilibrium state: per inverter [Δω, e_d, e_q] (rad/s, V), then (re, im) pairs.
    n_inverters : int
    """
    x0 = np.asarray(x0, float)
    m, n = x0.size, int(n_inverters)
    if n < 1 or m < 3 * n or (m - 3 * n) % 2:
        raise ConfigError(
            "x0",
            f"a state of length {m} does not have the layout [ω, e_d, e_q]×{n} + (re, im) pairs",
        )
    e1 = complex(x0[1], x0[2])
    if abs(e1) == 0:
        raise ConfigError("x0", "inverter 1's equilibrium voltage is zero: no reference frame")
    grad = np.zeros(m)  # Δδ1 = grad · Δx
    grad[1], grad[2] = -e1.imag / abs(e1) ** 2, e1.real / abs(e1) ** 2
    rot = np.conj(e1) / abs(e1)  # e^{−jδ1,0}
    t = np.zeros((m, m))
    for i in range(n):
        t[3 * i, 3 * i] = 1.0
    for p, q in _complex_pairs(m, n):
        w_re = x0[q] * grad  # Re(Δz − j z0 Δδ1) = Δz_d + z0_q Δδ1
        w_re[p] += 1.0
        w_im = -x0[p] * grad  # Im(...) = Δz_q − z0_d Δδ1
        w_im[q] += 1.0
        t[p] = rot.real * w_re - rot.imag * w_im
        t[q] = rot.imag * w_re + rot.real * w_im
    return np.delete(t, 2, axis=0)


def reduce_structural(
    a: np.ndarray, x0: np.ndarray, n_inverters: int
) -> tuple[np.ndarray, np.ndarray]:
    """State matrix on the quotient by the structural zero mode, in inverter 1's frame.

    A_r = T·A·R with T from `reduction_map` and R = pinv(T) (any right inverse gives the same
    A_r, since A annihilates ker T). A_r is the state matrix of the linearized model written in
    the frame of inverter 1's voltage angle, so matrices of different operating points share
    their coordinates. eig(A_r) = eig(A) without the structural zero.

    Parameters
    ----------
    a : ndarray, shape (m, m)
        State matrix (1/s), quasi-static (m = 3n) or dynamic-network layout.
    x0 : ndarray, shape (m,)
        Its equilibrium state (see `phasor_state` for the quasi-static level,
        `DynamicModel.x0` for the dynamic one).
    n_inverters : int

    Returns
    -------
    a_r : ndarray, shape (m − 1, m − 1)
    t : ndarray, shape (m − 1, m)
        Δx_r = T·Δx.

    Raises
    ------
    ConfigError
        If the shapes do not match or A does not annihilate the structural vector.
    """
    a = np.asarray(a, float)
    t = reduction_map(x0, n_inverters)
    m = t.shape[1]
    if a.shape != (m, m):
        raise ConfigError("a", f"expected a ({m}, {m}) state matrix, got shape {a.shape}")
    v0 = structural_state(x0, n_inverters)
    if np.linalg.norm(a @ v0) > 1e-8 * max(np.linalg.norm(a, 2) * np.linalg.norm(v0), 1e-300):
        raise ConfigError(
            "a", "A does not annihilate the structural vector of x0 (wrong equilibrium state?)"
        )
    r = np.linalg.pinv(t)
    return t @ a @ r, t


def structural_state(x0: np.ndarray, n_inverters: int) -> np.ndarray:
    """The structural vector j·z0 (a common rotation of every phasor) in the state layout."""
    x0 = np.asarray(x0, float)
    v = np.zeros_like(x0)
    for p, q in _complex_pairs(x0.size, int(n_inverters)):
        v[p], v[q] = -x0[q], x0[p]
    return v


def reduced_state_names(names: Sequence[str]) -> tuple[str, ...]:
    """Names of the reduced states: the phasor states in inverter 1's frame (primed), e_q,1' out."""
    out = [s if s.endswith(".omega") else s + "'" for s in names]
    del out[2]
    return tuple(out)


# --------------------------------------------------------------------------------------------
# Polytope of operating points
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Vertex:
    """One point of the operating-point set.

    Attributes
    ----------
    label : str
        E.g. ``nominal`` or ``load 1 +10%, line 1-2 -10%``.
    load_scale : tuple of (bus name, factor)
    impedance_scale : tuple of (line name, factor)
    decay : float
        True decay rate −max Re λ of this point (1/s), structural mode excluded.
    damping : float
        True minimum damping ratio of this point.
    """

    label: str
    load_scale: tuple[tuple[str, float], ...]
    impedance_scale: tuple[tuple[str, float], ...]
    decay: float
    damping: float


@dataclass(frozen=True)
class Polytope:
    """Reduced state matrices of a design over a box of loads and line impedances.

    Attributes
    ----------
    matrices : ndarray, shape (K, r, r)
        A_k (1/s) in common coordinates: the reduced states (`reduce_structural`) divided by
        `scaling`. Point 0 is the nominal point, the others are box vertices.
    bases : ndarray, shape (K, 1 + 3n, r, r)
        Affine bases, same coordinates: A_k(c) = Σ_j c_j·bases[k, j] with c = [1, wf_i,
        kp_i·wf_i, kv'_i·wf_i] at the vertex operating points of the gains the polytope was
        built for (in droop mode the operating points themselves move with kp and kv).
    vertices : tuple of Vertex
    complete : bool
        True when every one of the 2^d box vertices is present.
    rule : str
        How the vertex set was chosen.
    level : str
    load_pct, impedance_pct : float
    scaling : ndarray, shape (r,)
        Fixed diagonal scaling: matrix state = reduced state / scaling (balancing of the
        nominal matrix, powers of 2).
    state_names : tuple of str
        Reduced state names.
    basis_scale : float
        kv' = kv / basis_scale.
    """

    matrices: np.ndarray
    bases: np.ndarray
    vertices: tuple[Vertex, ...]
    complete: bool
    rule: str
    level: str
    load_pct: float
    impedance_pct: float
    scaling: np.ndarray
    state_names: tuple[str, ...]
    basis_scale: float

    @property
    def labels(self) -> tuple[str, ...]:
        """The vertex labels."""
        return tuple(v.label for v in self.vertices)

    @property
    def decay(self) -> float:
        """Smallest true decay rate over the points (1/s): an upper bound of any certificate."""
        return min(v.decay for v in self.vertices)


def _gain_arrays(
    config: Config, kp: object, kv: object, wf: object
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = len(config.inverters)
    out = []
    for name, g in zip(GAINS, (kp, kv, wf), strict=True):
        try:
            arr = np.broadcast_to(np.asarray(g, float), (n,)).copy()
        except (TypeError, ValueError):
            raise ConfigError(name, f"must be a number or {n} numbers (one per inverter)") from None
        if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise ConfigError(name, f"every gain must be a finite number > 0, got {arr.tolist()}")
        out.append(arr)
    return out[0], out[1], out[2]


def with_gains(config: Config, kp: np.ndarray, kv: np.ndarray, wf: np.ndarray) -> Config:
    """`config` with every inverter's kp (rad/s per W), kv (V per var) and wf (rad/s) replaced."""
    return config.with_gains(*_gain_arrays(config, kp, kv, wf))


def _point_basis(config: Config, level: str) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Affine basis (1 + 3n, m, m), equilibrium state x0 and state names at one config."""
    system = system_from_config(config)
    if level == "quasi_static":
        op = operating_point(system)
        basis = AffineStateMatrix.at(op.e, system.network.y_reduced, system.network.measure).basis
        return np.asarray(basis), phasor_state(op.e), system.state_names()
    model = build_dynamic_model(config, system, node_capacitance_f=config.model.node_capacitance_f)
    return np.asarray(model.affine().basis), np.asarray(model.x0), model.state_names


def _coefficients(kp: np.ndarray, kv_ll: np.ndarray, wf: np.ndarray) -> np.ndarray:
    return AffineStateMatrix.coefficients(kp, kv_ll, wf)


def _vertex_plan(
    config: Config, load_pct: float, impedance_pct: float, max_vertices: int, seed: int
) -> tuple[list[tuple[dict[str, float], dict[str, float], str]], bool, str]:
    loads = [b.name for b in config.buses if b.load is not None and (b.load.p_w or b.load.q_var)]
    lines = [ln.name for ln in config.lines]
    params = [("load", n, load_pct) for n in (loads if load_pct > 0 else [])]
    params += [("line", n, impedance_pct) for n in (lines if impedance_pct > 0 else [])]
    d = len(params)
    plan: list[tuple[dict[str, float], dict[str, float], str]] = [({}, {}, "nominal")]
    if d == 0:
        return plan, True, "nominal point only (no uncertainty)"
    if 2**d <= max_vertices:
        signs = list(itertools.product((-1, 1), repeat=d))
        complete = True
        rule = f"nominal point + all 2^{d} = {2**d} box vertices"
    else:
        rng = np.random.default_rng(seed)
        kinds = np.array([p[0] == "load" for p in params])
        chosen: list[tuple[int, ...]] = []
        for sl, sn in itertools.product((-1, 1), repeat=2):  # all loads ± × all lines ±
            s = tuple(int(sl) if k else int(sn) for k in kinds)
            if s not in chosen:
                chosen.append(s)
        budget = max(max_vertices, len(chosen))
        tries = 0
        while len(chosen) < budget and tries < 100 * budget:
            s = tuple(int(x) for x in rng.choice((-1, 1), size=d))
            tries += 1
            if s not in chosen:
                chosen.append(s)
        signs = chosen
        complete = False
        rule = (
            f"nominal point + {len(signs)} of the 2^{d} box vertices (max_vertices = "
            f"{max_vertices}): the corners with all loads and all lines up/down, then distinct "
            f"random vertices (seed {seed}); the certificate covers only these"
        )
    for s in signs:
        ls: dict[str, float] = {}
        zs: dict[str, float] = {}
        parts = []
        for (kind, name, pct), sign in zip(params, s, strict=True):
            f = 1.0 + sign * pct / 100.0
            (ls if kind == "load" else zs)[name] = f
            parts.append(f"{kind} {name} {sign * pct:+g}%")
        plan.append((ls, zs, ", ".join(parts)))
    return plan, complete, rule


def polytope_matrices(
    config: Config,
    kp: np.ndarray | float,
    kv: np.ndarray | float,
    wf: np.ndarray | float,
    *,
    load_pct: float,
    impedance_pct: float,
    level: str = "quasi_static",
    max_vertices: int = 64,
    seed: int = 0,
) -> Polytope:
    """Reduced state matrices of a design at the vertices of a load/impedance box.

    Every load's p_w and q_var are scaled by 1 ± load_pct/100 and every line's r_ohm and x_ohm
    by 1 ± impedance_pct/100; each combination is a droop operating point of the droop-equivalent
    config (`droopdesign.model.droop_equivalent`, so in ``dispatch`` mode the inverters' droop
    absorbs the change; at nominal loads it is the dispatch point). The nominal point is always
    included (point 0). With more than `max_vertices` box vertices a reduced set is used: the
    (up to 4) corners with all loads and all lines up or down, then distinct random vertices
    drawn with `seed` up to `max_vertices` in all; `Polytope.complete` is then False and
    `Polytope.rule` says so.

    Parameters
    ----------
    config : Config
    kp : float or ndarray, shape (n,)
        Frequency droop gains (rad/s per W).
    kv : float or ndarray, shape (n,)
        Voltage droop gains (V per var, in the config's voltage basis).
    wf : float or ndarray, shape (n,)
        Measurement corners (rad/s).
    load_pct, impedance_pct : float
        Half-widths of the box (%), in [0, 100).
    level : {"quasi_static", "dynamic_network"}
    max_vertices : int
        Most box vertices used (the nominal point comes on top).
    seed : int
        Seed of the random vertex choice of a reduced set.

    Returns
    -------
    Polytope

    Raises
    ------
    ConfigError
        For bad arguments, or a network the dynamic level does not model.
    OperatingPointError
        If a vertex has no operating point (its label is in the message).
    """
    if level not in LEVELS:
        raise ConfigError("level", f"must be one of {', '.join(LEVELS)}, got {level!r}")
    for key, pct in (("load_pct", load_pct), ("impedance_pct", impedance_pct)):
        if not (isinstance(pct, numbers.Real) and not isinstance(pct, bool) and 0 <= pct < 100):
            raise ConfigError(key, f"must be a percentage in [0, 100), got {pct!r}")
    if not (isinstance(max_vertices, numbers.Integral) and max_vertices >= 1):
        raise ConfigError("max_vertices", f"must be an integer ≥ 1, got {max_vertices!r}")
    kp, kv, wf = _gain_arrays(config, kp, kv, wf)
    base = with_gains(droop_equivalent(config), kp, kv, wf)
    n = len(config.inverters)
    coeff = _coefficients(kp, kv / config.basis_scale, wf)
    plan, complete, rule = _vertex_plan(base, load_pct, impedance_pct, max_vertices, seed)
    bases, names = [], ()
    for ls, zs, label in plan:
        try:
            basis, x0, names = _point_basis(perturbed(base, ls, zs), level)
        except OperatingPointError as exc:
            raise OperatingPointError(exc.key, f"at polytope point {label!r}: {exc.rule}") from None
        t = reduction_map(x0, n)
        r = np.linalg.pinv(t)
        bases.append(t @ basis @ r)
    bases_arr = np.array(bases)  # (K, J, r, r)
    mats = np.einsum("j,kjab->kab", coeff, bases_arr)
    _, (scale, _) = scipy.linalg.matrix_balance(mats[0], permute=False, separate=True)
    inv = 1.0 / scale
    bases_arr = inv[:, None] * bases_arr * scale[None, :]
    mats = inv[:, None] * mats * scale[None, :]
    vertices = []
    for (ls, zs, label), a in zip(plan, mats, strict=True):
        lam = np.linalg.eigvals(a)
        vertices.append(
            Vertex(
                label=label,
                load_scale=tuple(ls.items()),
                impedance_scale=tuple(zs.items()),
                decay=float(-np.max(lam.real)),
                damping=float(np.min(_damping(lam))),
            )
        )
    return Polytope(
        matrices=frozen(mats),
        bases=frozen(bases_arr),
        vertices=tuple(vertices),
        complete=complete,
        rule=rule,
        level=level,
        load_pct=float(load_pct),
        impedance_pct=float(impedance_pct),
        scaling=frozen(scale),
        state_names=reduced_state_names(names),
        basis_scale=config.basis_scale,
    )


def _damping(lam: np.ndarray) -> np.ndarray:
    mag = np.abs(lam)
    return np.where(mag > 0, -lam.real / np.where(mag > 0, mag, 1.0), 1.0)


# --------------------------------------------------------------------------------------------
# Certificates
# --------------------------------------------------------------------------------------------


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


class _Sdp:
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
        ok = _solve(self.problem, self.solver, self.options)
        self.solve_time += time.perf_counter() - t0
        if not ok or self.p.value is None or self.s.value is None:
            return None, math.nan
        return 0.5 * (self.p.value + self.p.value.T), float(self.s.value)


def _solve(problem: cp.Problem, solver: str, options: dict) -> bool:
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


def _check_solver(solver: str) -> str:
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
    name = _check_solver(solver)
    if zeta_min is not None and not (0.0 < zeta_min < 1.0):
        raise ConfigError("zeta_min", f"must lie in (0, 1), got {zeta_min!r}")
    if not (0.0 < rel_tol < 0.5):
        raise ConfigError("rel_tol", f"must lie in (0, 0.5), got {rel_tol!r}")
    options = dict(SOLVER_OPTIONS.get(name, {}))
    options.update(solver_options or {})
    lam = np.concatenate([np.linalg.eigvals(a) for a in mats])
    upper_sigma = float(-np.max(lam.real))
    upper_zeta = float(np.min(_damping(lam)))
    # solve on A/ρ (O(1) numbers); σ scales with ρ, ζ does not
    rho = float(max(np.linalg.norm(a, 2) for a in mats))
    scaled = mats / rho
    r = mats.shape[1]
    nan_p = frozen(np.full((r, r), np.nan))
    solves, solve_time = 0, 0.0

    def done(
        status: str, sigma: float, p: np.ndarray | None, zeta: float | None, p_sec=None
    ) -> Certificate:
        return Certificate(
            sigma=float(sigma),
            zeta=None if zeta is None else float(zeta),
            P=frozen(p) if p is not None else nan_p,
            p_sector=frozen(p_sec) if p_sec is not None else None,
            n_vertices=len(mats),
            solver=name,
            status=status,
            vertices=names,
            rule=rule,
            upper_sigma=upper_sigma,
            upper_zeta=upper_zeta,
            n_solves=solves,
            solve_time_s=solve_time,
            time_s=time.perf_counter() - t_start,
        )

    cot_min = 0.0
    if zeta_min is not None:
        if upper_zeta < zeta_min:
            return done("infeasible", math.nan, None, upper_zeta)
        cot_min = zeta_min / math.sqrt(1.0 - zeta_min**2)

    # decay rate (with the sector ζ ≥ zeta_min when asked)
    sdp = _Sdp(scaled, decay=True, sector=zeta_min is not None, solver=name, options=options)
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

    single = len(mats) == 1
    hi = upper_sigma / rho
    best = _maximize(
        try_sigma,
        hi,
        0.0 if hi > 0 else hi - max(abs(hi), 1.0),
        rel_tol,
        first=hi - 0.5 * rel_tol * abs(hi) if single else None,
        expand=True,
    )
    solves, solve_time = sdp.n_solves, sdp.solve_time
    if "sigma" not in found or best == -math.inf:
        status = "infeasible" if zeta_min is not None else "solver_failed"
        return done(status, math.nan, None, None if zeta_min is None else 0.0)
    sigma_s, p = found["sigma"]
    sigma = sigma_s * rho
    zeta: float | None = None if zeta_min is None else zeta_of(p, scaled)
    status = "certified" if sigma > 0 else "not_certified"
    if not sector or zeta_min is not None:
        return done(status, sigma, p, zeta)

    # sector mode: the largest ζ, with its own P
    sdp_z = _Sdp(scaled, decay=False, sector=True, solver=name, options=options)

    def try_zeta(z: float) -> tuple[float, float]:
        z = min(max(z, 0.0), 1.0 - 1e-12)
        q, margin = sdp_z.solve(cot=z / math.sqrt(1.0 - z * z))
        if q is None:
            return -math.inf, math.nan
        v = zeta_of(q, scaled)
        if v > found.get("zeta", (-math.inf, None))[0]:
            found["zeta"] = (v, q)
        return v, margin

    z_hi = min(upper_zeta, 1.0 - 1e-9)
    _maximize(try_zeta, z_hi, 0.0, rel_tol, first=z_hi * (1 - 0.5 * rel_tol) if single else None)
    solves, solve_time = solves + sdp_z.n_solves, solve_time + sdp_z.solve_time
    if "zeta" not in found or found["zeta"][0] <= 0:
        return done(status, sigma, p, 0.0)
    zeta_v, q = found["zeta"]
    return done(status, sigma, p, zeta_v, q)


# --------------------------------------------------------------------------------------------
# Iterative LMI design
# --------------------------------------------------------------------------------------------


class Improvement(NamedTuple):
    """Result of `improve_decay` (unpacks as ``kp, kv, wf, sigma_history``).

    Attributes
    ----------
    kp : ndarray, shape (n,)
        Frequency droop gains (rad/s per W).
    kv : ndarray, shape (n,)
        Voltage droop gains (V per var, config's voltage basis).
    wf : ndarray, shape (n,)
        Measurement corners (rad/s).
    sigma_history : ndarray, shape (iterations + 1,)
        Certified σ (1/s) of the kept gains: the start, then after each iteration
        (non-decreasing: a step is kept only when its re-certified σ is larger).
    """

    kp: np.ndarray
    kv: np.ndarray
    wf: np.ndarray
    sigma_history: np.ndarray


def _check_design_args(
    config: Config,
    gains: dict[str, np.ndarray],
    free: Collection[str],
    bounds: Mapping[str, tuple[float, float]],
    shared: Collection[str],
) -> None:
    for key, coll in (("free", free), ("shared", shared), ("bounds", bounds)):
        bad = [g for g in coll if g not in GAINS]
        if bad:
            raise ConfigError(key, f"unknown gain {bad[0]!r} (gains: {', '.join(GAINS)})")
    for g, lim in bounds.items():
        try:
            lo, hi = (float(v) for v in lim)
        except (TypeError, ValueError):
            raise ConfigError(f"bounds.{g}", "must be a pair (lo, hi)") from None
        if not (0 < lo <= hi < math.inf):
            raise ConfigError(f"bounds.{g}", f"need 0 < lo ≤ hi < inf, got ({lo:g}, {hi:g})")
        val = gains[g]
        if np.any(val < lo * (1 - 1e-12)) or np.any(val > hi * (1 + 1e-12)):
            raise ConfigError(
                f"bounds.{g}",
                f"the starting {g} = {val.tolist()} lies outside its bounds ({lo:g}, {hi:g})",
            )
    for g in shared:
        if np.ptp(gains[g]) > 1e-12 * np.max(np.abs(gains[g])):
            raise ConfigError(
                f"shared.{g}", f"the starting {g} = {gains[g].tolist()} is not shared (equal)"
            )
    n = len(config.inverters)
    wf_per_inverter = "wf" in free and "wf" not in shared and n > 1
    for g in ("kp", "kv"):
        if g in free and g in shared and wf_per_inverter:
            raise ConfigError(
                f"shared.{g}",
                f"a shared free {g} with a per-inverter free wf is bilinear in the LMI "
                "coefficients (c = g·wf): share wf too, or fix it",
            )


def _gain_step(
    pol: Polytope,
    p: np.ndarray,
    gains: dict[str, np.ndarray],
    free: Collection[str],
    bounds: Mapping[str, tuple[float, float]],
    shared: Collection[str],
    trust: float,
    cot_min: float | None,
    solver: str,
    options: dict,
) -> dict[str, np.ndarray] | None:
    """With P fixed: maximize σ over c = [wf, kp·wf, kv'·wf] (linear LMIs), in a trust region."""
    n = gains["kp"].size
    c_scale = pol.basis_scale
    bases = np.asarray(pol.bases)
    rho = float(max(np.linalg.norm(a, 2) for a in pol.matrices))
    cw0 = gains["wf"]
    ckp0 = gains["kp"] * cw0
    ckv0 = gains["kv"] / c_scale * cw0
    cw, ckp, ckv = cp.Variable(n), cp.Variable(n), cp.Variable(n)
    sig = cp.Variable()
    # coefficients relative to their start values (O(1) numbers)
    u = cp.hstack([cw / cw0, ckp / ckp0, ckv / ckv0])
    cons = [cp.abs(u - 1.0) <= trust]
    coeffs = {"wf": (cw, cw0), "kp": (ckp, ckp0), "kv": (ckv, ckv0)}
    for g in ("kp", "kv"):
        var, _ = coeffs[g]
        ratio = gains[g] if g == "kp" else gains[g] / c_scale  # c_g = ratio·c_wf
        div = 1.0 if g == "kp" else c_scale
        if g not in free:
            cons.append(var == cp.multiply(ratio, cw))
        else:
            if g in bounds:
                lo, hi = bounds[g]
                cons += [var >= lo / div * cw, var <= hi / div * cw]
            if g in shared and n > 1:
                if "wf" in free:  # wf shared too (checked): equal coefficients
                    cons += [var[i] == var[0] for i in range(1, n)]
                else:  # wf fixed: equal c_g / wf
                    cons += [var[i] / cw0[i] == var[0] / cw0[0] for i in range(1, n)]
    if "wf" not in free:
        cons.append(cw == cw0)
    else:
        if "wf" in bounds:
            lo, hi = bounds["wf"]
            cons += [cw >= lo, cw <= hi]
        if "wf" in shared and n > 1:
            cons += [cw[i] == cw[0] for i in range(1, n)]
    r = p.shape[0]
    eye2 = np.eye(2 * r)
    for bk in bases:
        # LMI terms per coefficient: G_j = B_jᵀP + P·B_j (and D_j), scaled by 1/ρ
        g_all = np.einsum("jba,bc->jac", bk, p) + np.einsum("ab,jbc->jac", p, bk)
        g_all /= rho
        coef = cp.hstack([cp.Constant(np.ones(1)), cw, ckp, ckv])
        h = cp.reshape(coef @ g_all.reshape(len(g_all), -1), (r, r), order="C")
        m = h + 2 * sig * (p / rho)
        cons.append(0.5 * (m + m.T) << 0)
        if cot_min is not None:
            d_all = (np.einsum("jba,bc->jac", bk, p) - np.einsum("ab,jbc->jac", p, bk)) / rho
            d = cp.reshape(coef @ d_all.reshape(len(d_all), -1), (r, r), order="C")
            blk = cp.bmat([[h, cot_min * d], [-cot_min * d, h]])
            cons.append(0.5 * (blk + blk.T) << 0 * eye2)
    prob = cp.Problem(cp.Maximize(sig), cons)
    if not _solve(prob, solver, dict(options)) or cw.value is None:
        return None
    wf = np.asarray(cw.value, float)
    kp = np.asarray(ckp.value, float) / wf
    kv = np.asarray(ckv.value, float) / wf * c_scale
    new = {"kp": kp, "kv": kv, "wf": wf}
    # make fixed, shared and bounded gains exact (the solver meets them to its tolerance)
    for g in GAINS:
        if g not in free:
            new[g] = gains[g].copy()
            continue
        if g in shared:
            new[g] = np.full(n, float(np.mean(new[g])))
        if g in bounds:
            new[g] = np.clip(new[g], *bounds[g])
        if not np.all(np.isfinite(new[g])) or np.any(new[g] <= 0):
            return None
    return new


def _central_p(
    pol: Polytope,
    cert: Certificate,
    backoff: float,
    cot_min: float | None,
    solver: str,
    options: dict,
) -> np.ndarray:
    """P for the gain step: the SDP's minimum-margin P at σ = backoff·σ_cert.

    The P of the certificate itself is tight at σ_cert (the LMI is singular along the
    slowest mode), which pins the gains; one with slack in every direction lets them move.
    """
    if backoff >= 1.0:
        return np.asarray(cert.P)
    mats = np.asarray(pol.matrices)
    rho = float(max(np.linalg.norm(a, 2) for a in mats))
    sdp = _Sdp(mats / rho, decay=True, sector=cot_min is not None, solver=solver, options=options)
    p, _ = sdp.solve(sigma=backoff * cert.sigma / rho, cot=cot_min or 0.0)
    return np.asarray(cert.P) if p is None else p


def improve_decay(
    config: Config,
    kp: np.ndarray | float,
    kv: np.ndarray | float,
    wf: np.ndarray | float,
    *,
    free: Collection[str] = GAINS,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    shared: Collection[str] = (),
    load_pct: float = 0.0,
    impedance_pct: float = 0.0,
    iterations: int = 5,
    level: str = "quasi_static",
    zeta_min: float | None = None,
    trust: float = 0.2,
    backoff: float = 0.8,
    max_vertices: int = 64,
    seed: int = 0,
    solver: str = "CLARABEL",
    rel_tol: float = 1e-3,
) -> Improvement:
    """Iterative LMI design: raise the decay rate σ certified over the polytope.

    Each iteration (a) certifies σ with P free at the current gains (`certify` over
    `polytope_matrices`), then (b) with that P fixed maximizes σ over the coefficients
    c = [wf_i, kp_i·wf_i, kv'_i·wf_i] (kv' = kv / basis scale), in which every vertex matrix is
    affine at fixed operating points, so (b) is one SDP linear in (c, σ). Constraints: a gain
    not in `free` keeps its value (c_kp,i = kp_i·c_wf,i), bounds become linear inequalities
    (lo·c_wf,i ≤ c_kp,i ≤ hi·c_wf,i), shared gains are equal across inverters, and each
    coefficient moves by at most `trust` (relative) per step. The new gains are re-certified
    from scratch by (a) (vertex operating points recomputed: in droop mode they move with kp
    and kv); the step is kept only if σ improves, otherwise the trust region is halved.

    Parameters
    ----------
    config : Config
    kp, kv, wf : float or ndarray, shape (n,)
        Starting gains: rad/s per W, V per var (config's voltage basis), rad/s.
    free : collection of {"kp", "kv", "wf"}
        The gains that vary.
    bounds : mapping gain → (lo, hi), optional
        Bounds (same units as the gains) of the free gains; the start must respect them.
    shared : collection of gain names
        Gains kept equal across inverters (the start must have them equal). A shared free kp
        or kv needs wf shared or fixed (otherwise the constraint is bilinear in c).
    load_pct, impedance_pct : float
        The polytope (see `polytope_matrices`); 0, 0 is the nominal point only.
    iterations : int
        Outer iterations.
    level : {"quasi_static", "dynamic_network"}
    zeta_min : float, optional
        Also keep the damping sector ζ ≥ zeta_min certified (joint LMI with the same P).
    trust : float
        Trust region: largest relative change of each coefficient per step.
    backoff : float
        Step (b) uses the P of the SDP at σ = backoff·σ_certified (in (0, 1]): the certificate's
        own P is tight along the slowest mode and lets the gains move very little; one with
        slack in every direction makes much larger steps (1 uses the certificate's P).
    max_vertices, seed
        As in `polytope_matrices`.
    solver : str
        SDP solver of both steps.
    rel_tol : float
        Relative search tolerance of the certification.

    Returns
    -------
    Improvement
        (kp, kv, wf, sigma_history), arrays read-only.

    Raises
    ------
    ConfigError
        For bad arguments, or start gains that break bounds, shared flags or zeta_min.
    """
    kp0, kv0, wf0 = _gain_arrays(config, kp, kv, wf)
    gains = {"kp": kp0, "kv": kv0, "wf": wf0}
    free = tuple(free)
    shared = tuple(shared)
    bounds = dict(bounds or {})
    _check_design_args(config, gains, free, bounds, shared)
    if not (isinstance(iterations, numbers.Integral) and iterations >= 0):
        raise ConfigError("iterations", f"must be an integer ≥ 0, got {iterations!r}")
    if not (0 < trust < 1):
        raise ConfigError("trust", f"must lie in (0, 1), got {trust!r}")
    if not (0 < backoff <= 1):
        raise ConfigError("backoff", f"must lie in (0, 1], got {backoff!r}")
    if zeta_min is not None and not (0.0 < zeta_min < 1.0):
        raise ConfigError("zeta_min", f"must lie in (0, 1), got {zeta_min!r}")
    name = _check_solver(solver)
    options = dict(SOLVER_OPTIONS.get(name, {}))
    base = droop_equivalent(config)
    cot_min = None if zeta_min is None else zeta_min / math.sqrt(1.0 - zeta_min**2)

    def evaluate(g: dict[str, np.ndarray]) -> tuple[Polytope, Certificate]:
        pol = polytope_matrices(
            base,
            g["kp"],
            g["kv"],
            g["wf"],
            load_pct=load_pct,
            impedance_pct=impedance_pct,
            level=level,
            max_vertices=max_vertices,
            seed=seed,
        )
        return pol, certify(pol, zeta_min=zeta_min, solver=name, rel_tol=rel_tol)

    start = evaluate(gains)  # errors in the arguments or the network surface here
    if start[1].status != "certified":
        raise ConfigError(
            "gains",
            "the starting gains have no positive certified decay rate over the polytope"
            + (f" with damping ≥ {zeta_min:g}" if zeta_min is not None else "")
            + f" (certificate status {start[1].status!r})",
        )
    pol, cert = start
    history = [cert.sigma]
    radius = trust
    for _ in range(iterations):
        trial = None
        try:
            p_b = _central_p(pol, cert, backoff, cot_min, name, options)
            step = _gain_step(pol, p_b, gains, free, bounds, shared, radius, cot_min, name, options)
            if step is not None:
                trial = evaluate(step)
        except (OperatingPointError, np.linalg.LinAlgError):
            trial = None  # a step without an operating point at some vertex: rejected
        if trial is not None and trial[1].status == "certified" and trial[1].sigma > cert.sigma:
            gains, (pol, cert) = step, trial
            radius = min(trust, 1.5 * radius)
        else:
            radius *= 0.5
        history.append(cert.sigma)
    return Improvement(
        kp=frozen(gains["kp"]),
        kv=frozen(gains["kv"]),
        wf=frozen(gains["wf"]),
        sigma_history=frozen(history),
    )
