"""A from the one set of equations: the exact Jacobian of a composition's right-hand side
(casadi's algorithmic differentiation of `ComposedModel.casadi_rhs`), and its polynomial
structure in the gains recovered automatically.

With g = [kp_1..kp_n, kv'_1..kv'_n, wf_1..wf_n] (rad/s per W, V per var, rad/s; kv' = kv /
basis scale) and the state fixed at the equilibrium, A(g) = ∂f/∂x(x0, g). `gain_structure`
differentiates A once more in g, twice more, … at g = 0 (AD: exact to rounding), which gives
its Taylor polynomial degree by degree,

    A(g) ≈ A0 + Σ_k g_k·B_k + Σ_{k≤l} g_k·g_l·C_kl + …,

keeps the monomials whose coefficient matrix is not exactly zero, and stops at the first
degree whose remainder vanishes: A at the config's gains and at a second, random point equals
the polynomial to `REMAINDER_REL` of the sum of the terms' magnitudes (a polynomial identity
checked at two points). Today's levels are of degree two (kp·wf, kv'·wf; the E-PLL filter's
wf·kv'); a mixed composition where one inverter's algebraic droop voltage reaches another's
droop rows is of degree three; a gain entering A otherwise (e.g. through a division) fails
the check by `MAX_DEGREE` and is refused (`NotPolynomial`).

`affine_basis` writes the result in the form the batched evaluator consumes
(`droopdesign.analysis.batch`): the standard per-inverter basis [A0, W_i, P_i, V_i] with the
coefficients [1, wf_i, kp_i·wf_i, kv'_i·wf_i] (`AffineStateMatrix`) where the monomials are
those, the E-PLL-filter basis [1, wf_i, kp_i, kv'_i, wf_i·kv'_j] (`FilterAffine`) where they
are those, else a `MonomialAffine` with its own monomials and their derivatives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from droopdesign._arrays import frozen
from droopdesign.model.compose import ComposedModel
from droopdesign.model.epll_filter import FilterAffine
from droopdesign.model.state_matrix import AffineStateMatrix

#: The gain parameters, in the order of g.
GAINS = ("kp", "kv_ll", "wf")
#: The remainder (relative to the sum of the terms' magnitudes) below which A is its Taylor
#: polynomial in g: a few hundred roundings of the terms.
REMAINDER_REL = 1e-12
#: The highest degree tried (3: a gain of one inverter's algebraic droop, kv'_j, reaching
#: another's droop rows, kv'_i·wf_i, in a mixed composition).
MAX_DEGREE = 3


class NotPolynomial(ValueError):
    """A's dependence on the gains is not a polynomial of degree two (`gain_structure`)."""


@dataclass(frozen=True)
class GainStructure:
    """A(g) = Σ_j Π_{k ∈ monomials[j]} g_k · basis[j] at a fixed equilibrium.

    Attributes
    ----------
    monomials : tuple of tuple of int
        Indices into g (sorted, with repetition for a square); () is the constant term.
    basis : ndarray, shape (len(monomials), m, m)
    remainder : float
        The largest relative remainder found by the check.
    """

    monomials: tuple[tuple[int, ...], ...]
    basis: np.ndarray
    remainder: float


def _symbols(model: ComposedModel) -> tuple[dict[str, Any], Any]:
    syms = {k: ca.SX.sym(k, model.n) for k in model.param_names}
    theta = ca.vertcat(*[syms[k] for k in GAINS])
    return syms, theta


def jacobian_function(model: ComposedModel) -> ca.Function:
    """(x, p) → ∂f/∂x (m × m), the exact Jacobian of `model`'s right-hand side."""
    x, p, f = model.casadi_rhs(ca.SX)
    return ca.Function("jacobian", [x, p], [ca.jacobian(f, x)])


def state_matrix(model: ComposedModel, params: np.ndarray | None = None) -> np.ndarray:
    """A (1/s) at the equilibrium: the exact Jacobian at `x0` with parameters `params`
    (default `model.param_vector()`)."""
    p = model.param_vector() if params is None else params
    return np.array(jacobian_function(model)(model.x0, p))


def gain_vector(model: ComposedModel, kp: Any, kv_ll: Any, wf: Any) -> np.ndarray:
    """g = [kp, kv', wf] for one design (each (n,))."""
    return np.concatenate(
        [np.broadcast_to(np.asarray(v, float), (model.n,)) for v in (kp, kv_ll, wf)]
    )


def _with_gains(model: ComposedModel, g: np.ndarray) -> np.ndarray:
    n = model.n
    vals = dict(model.params)
    for j, k in enumerate(GAINS):
        vals[k] = g[j * n : (j + 1) * n]
    return np.concatenate([np.asarray(vals[k], float) for k in model.param_names])


def _triplets(dm: ca.DM) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows, cols = dm.sparsity().get_triplet()
    return np.asarray(rows, int), np.asarray(cols, int), np.asarray(dm.nonzeros(), float)


def gain_structure(model: ComposedModel, seed: int = 0) -> GainStructure:
    """A's polynomial in the gains at the model's equilibrium (module docstring): the Taylor
    terms of degree 0, 1, … at g = 0, up to the first degree whose remainder vanishes (at most
    `MAX_DEGREE`).

    Raises
    ------
    NotPolynomial
        The remainder does not vanish by `MAX_DEGREE`.
    """
    m, n_g = model.x0.size, 3 * model.n
    syms, theta = _symbols(model)
    x, p, f = model.casadi_rhs(ca.SX, syms)
    deriv = ca.jacobian(f, x)
    p0 = _with_gains(model, np.zeros(n_g))
    terms: dict[tuple[int, ...], np.ndarray] = {
        (): np.array(ca.Function("a0", [x, p], [deriv])(model.x0, p0))
    }
    for degree in range(1, MAX_DEGREE + 1):
        deriv = ca.jacobian(ca.vec(deriv), theta)
        value = ca.Function("d", [x, p], [deriv])(model.x0, p0)
        for row, col, v in zip(*_triplets(value), strict=True):
            e, rest = row % (m * m), row // (m * m)
            ks = []
            for _ in range(degree - 1):
                ks.append(rest % n_g)
                rest //= n_g
            ks.append(int(col))
            if ks != sorted(ks):
                continue  # the symmetric tensor's other orderings: the same term
            t = tuple(int(k) for k in ks)
            mult = np.prod([math.factorial(t.count(k)) for k in set(t)])
            terms.setdefault(t, np.zeros((m, m)))[e % m, e // m] += v / mult
        monomials = ((),) + tuple(
            sorted((t for t in terms if t and np.any(terms[t])), key=lambda t: (len(t), t))
        )
        basis = np.stack([terms[t] for t in monomials])
        remainder = _remainder(model, monomials, basis, seed)
        if remainder <= REMAINDER_REL:
            return GainStructure(monomials, frozen(basis), remainder)
    raise NotPolynomial(
        f"A is not a polynomial of degree ≤ {MAX_DEGREE} in (kp, kv, wf) at this equilibrium "
        f"(remainder {remainder:.3g} of the terms)"
    )


def _remainder(model: ComposedModel, monomials: tuple, basis: np.ndarray, seed: int) -> float:
    """The largest relative remainder of the polynomial against the exact A at the config's
    gains and at a random point (each gain times a factor in [0.5, 2])."""
    jac = jacobian_function(model)
    g0 = gain_vector(model, model.params["kp"], model.params["kv_ll"], model.params["wf"])
    rng = np.random.default_rng(seed)
    worst = 0.0
    for g in (g0, g0 * rng.uniform(0.5, 2.0, g0.size)):
        exact = np.array(jac(model.x0, _with_gains(model, g)))
        coeff = np.array([np.prod(g[list(t)]) for t in monomials])
        terms = coeff[:, None, None] * basis
        size = float(np.max(np.sum(np.abs(terms), axis=0)))
        rel = float(np.max(np.abs(exact - terms.sum(axis=0)))) / max(size, 1e-300)
        worst = max(worst, rel)
    return worst


@dataclass(frozen=True)
class MonomialAffine(AffineStateMatrix):
    """A = Σ_j Π_{k ∈ monomials[j]} g_k·basis[j], g = [kp, kv', wf] (`GainStructure`).

    Attributes
    ----------
    basis : ndarray, shape (len(monomials), m, m)
    monomials : tuple of tuple of int
    """

    monomials: tuple[tuple[int, ...], ...] = ()

    def coefficients(self, kp: np.ndarray, kv_ll: np.ndarray, wf: np.ndarray) -> np.ndarray:
        """The monomials' values (..., len(monomials)) for gains (..., n)."""
        g = np.concatenate(np.broadcast_arrays(kp, kv_ll, wf), axis=-1)
        return np.stack([np.prod(g[..., list(t)], axis=-1) for t in self.monomials], axis=-1)

    def gain_derivatives(
        self, kp: np.ndarray, kv_ll: np.ndarray, wf: np.ndarray, basis_scale: float = 1.0
    ) -> np.ndarray:
        """∂A/∂(kp_i, kv_i, wf_i), shape (..., n, 3, m, m), kv = basis_scale·kv'."""
        kp, kv_ll, wf = np.broadcast_arrays(*(np.asarray(v, float) for v in (kp, kv_ll, wf)))
        n = kp.shape[-1]
        g = np.concatenate([kp, kv_ll, wf], axis=-1)
        b = np.asarray(self.basis)
        out = np.zeros(kp.shape[:-1] + (3 * n,) + b.shape[1:])
        for j, t in enumerate(self.monomials):
            for pos, k in enumerate(t):
                rest = list(t[:pos] + t[pos + 1 :])
                coef = np.prod(g[..., rest], axis=-1) if rest else np.ones(kp.shape[:-1])
                out[..., k, :, :] += coef[..., None, None] * b[j]
        out[..., n : 2 * n, :, :] /= basis_scale
        return np.moveaxis(out.reshape(kp.shape[:-1] + (3, n) + b.shape[1:]), -3, -4)


def standard_monomials(n: int) -> tuple[tuple[int, ...], ...]:
    """[1, wf_i, kp_i·wf_i, kv'_i·wf_i] (the `AffineStateMatrix` coefficients)."""
    wf = [(2 * n + i,) for i in range(n)]
    return (
        ((),)
        + tuple(wf)
        + tuple((i, 2 * n + i) for i in range(n))
        + tuple((n + i, 2 * n + i) for i in range(n))
    )


def filter_monomials(n: int) -> tuple[tuple[int, ...], ...]:
    """[1, wf_i, kp_i, kv'_i, wf_i·kv'_j (i-major)] (the `FilterAffine` coefficients)."""
    cross = tuple(tuple(sorted((2 * n + i, n + j))) for i in range(n) for j in range(n))
    return (
        ((),)
        + tuple((2 * n + i,) for i in range(n))
        + tuple((i,) for i in range(n))
        + tuple((n + i,) for i in range(n))
        + cross
    )


def affine_basis(structure: GainStructure, n: int) -> AffineStateMatrix:
    """The evaluator's form of `structure` (module docstring)."""
    found = dict(zip(structure.monomials, structure.basis, strict=True))
    zero = np.zeros_like(structure.basis[0])
    for kind, target in (
        (AffineStateMatrix, standard_monomials(n)),
        (FilterAffine, filter_monomials(n)),
    ):
        if set(found) <= set(target):
            return kind(basis=frozen(np.stack([found.get(t, zero) for t in target])))
    return MonomialAffine(basis=structure.basis, monomials=structure.monomials)


def standard_parts(affine: AffineStateMatrix, n: int) -> tuple[np.ndarray, ...] | None:
    """(a0, w, p, v) of a standard basis whose inverter terms live on the inverter's own three
    rows (`LevelModel.parts`), else None."""
    if type(affine) is not AffineStateMatrix:
        return None
    b = np.asarray(affine.basis)
    rows = np.arange(b.shape[1])
    out = [b[0]]
    for t in range(3):
        part = b[1 + t * n : 1 + (t + 1) * n]
        for i in range(n):
            off = (rows < 3 * i) | (rows >= 3 * i + 3)
            if np.any(part[i][off]):
                return None
        out.append(part.sum(axis=0))
    return tuple(frozen(x) for x in out)


def composed_gain_derivatives(
    basis: AffineStateMatrix,
    kp: np.ndarray,
    kv_ll: np.ndarray,
    wf: np.ndarray,
    basis_scale: float = 1.0,
) -> np.ndarray:
    """∂A/∂(kp_i, kv_i, wf_i), shape (n, 3, m, m), of a composition's A basis (`affine_basis`:
    the standard [1, wf, kp·wf, kv'·wf] one or a `MonomialAffine`), kv = basis_scale·kv'."""
    kp, kv_ll, wf = (np.asarray(v, float) for v in (kp, kv_ll, wf))
    n = kp.size
    if hasattr(basis, "gain_derivatives"):
        return np.asarray(basis.gain_derivatives(kp, kv_ll, wf, basis_scale))
    b = np.asarray(basis.basis)
    bw, bp, bv = b[1 : 1 + n], b[1 + n : 1 + 2 * n], b[1 + 2 * n : 1 + 3 * n]
    out = np.empty((n, 3) + b.shape[1:])
    out[:, 0] = wf[:, None, None] * bp
    out[:, 1] = wf[:, None, None] * bv / basis_scale
    out[:, 2] = bw + kp[:, None, None] * bp + kv_ll[:, None, None] * bv
    return out
