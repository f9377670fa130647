"""A state matrix held as its sparse descriptor pencil: the algebraic unknowns kept.

The exact elimination of the buses without a source and without capacitance
(`droopdesign.model.elimination`) solves two sparse systems for their voltages and the
clusters' offsets. Their inverse is dense over every connected set of such buses (a chain or
tree of load-only buses: each voltage depends on every current of the set), so the reduced A
fills in as the network grows (non-zeros per row 14 → 34 → 92 at 300 / 1000 / 3000
inverters of `tests/scalegen.py`'s feeders, its LU 0.06 M → 0.51 M → 4.2 M entries). Held
instead as the pencil of the differential-algebraic system

    dx/dt = T_x·x + T_y·y,      0 = G_x·x + G_y·y      (G_y square, nonsingular),

A = T_x − T_y·G_y⁻¹·G_x is never formed: its products, its transpose's, and the shifted solves
(A − σI)⁻¹ of the few-modes search (`droopdesign.analysis.fewmodes`) are sparse solves of the
bordered matrix [[T_x − σI, T_y], [G_x, G_y]], whose LU keeps the network's own sparsity
(x: m states, y: q algebraic unknowns; an eigenvector v of A is the x part of the pencil's,
its y part −G_y⁻¹·G_x·v; a left eigenvector of A is the x part of the pencil's left one).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

Sparse = scipy.sparse.csr_matrix

__all__ = ["Descriptor", "algebraic_part", "lu_det_sign"]


@dataclass(frozen=True)
class _Factor:
    """A SuperLU factorization and whether it is complex (SuperLU does not say so cheaply:
    its ``L`` builds a matrix)."""

    lu: Any
    complex_: bool

    def solve(self, rhs: np.ndarray, trans: str = "N") -> np.ndarray:
        return self.lu.solve(rhs, trans=trans)


def _lu(mat: Any) -> _Factor:
    """SuperLU of a square sparse matrix (COLAMD ordering)."""
    csc = scipy.sparse.csc_matrix(mat)
    return _Factor(scipy.sparse.linalg.splu(csc), bool(np.iscomplexobj(csc)))


def algebraic_part(constraint: Any, x: np.ndarray) -> np.ndarray:
    """y = −G_y⁻¹·G_x·x of the constraint rows G = [G_x, G_y] (q × (m + q), CSR; x of shape
    (m,) or (m, k), real or complex, as the columns of G_x)."""
    q = constraint.shape[0]
    m = constraint.shape[1] - q
    g = scipy.sparse.csc_matrix(constraint)
    return _solve(_lu(g[:, m:]), -(g[:, :m] @ x), False)


@dataclass(frozen=True)
class Descriptor:
    """A (m × m, 1/s) as the pencil of `top` = [T_x, T_y] (m × (m + q)) and `constraint` =
    [G_x, G_y] (q × (m + q)), both read-only real CSR (module docstring).

    Its products (``a @ x``, `rmatvec`), `toarray` (the reduced A, dense) and `shifted`
    (the LU of the bordered pencil at a shift) are what the analysis needs of an A.
    """

    top: Sparse
    constraint: Sparse
    _g_lu: list = field(default_factory=list, repr=False, compare=False)

    @property
    def shape(self) -> tuple[int, int]:
        m = self.top.shape[0]
        return m, m

    @property
    def algebraic(self) -> int:
        """q, the number of algebraic unknowns."""
        return self.constraint.shape[0]

    @property
    def nnz(self) -> int:
        """Entries of the pencil (both blocks)."""
        return int(self.top.nnz + self.constraint.nnz)

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(float)

    def _gy(self) -> Any:
        """The LU of G_y (computed once)."""
        if not self._g_lu:
            m = self.shape[0]
            self._g_lu.append(_lu(scipy.sparse.csc_matrix(self.constraint)[:, m:]))
        return self._g_lu[0]

    def augment(self, x: np.ndarray) -> np.ndarray:
        """[x; y] with y = −G_y⁻¹·G_x·x: the pencil's vector of A's vector x ((m,) or (m, k))."""
        m = self.shape[0]
        rhs = -(self.constraint[:, :m] @ x)
        y = _solve(self._gy(), rhs, False)
        return np.concatenate([x, y], axis=0)

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        """A·x ((m,) or (m, k))."""
        return self.top @ self.augment(np.asarray(x))

    def rmatvec(self, w: np.ndarray) -> np.ndarray:
        """Aᵀ·w = T_xᵀ·w + G_xᵀ·u with G_yᵀ·u = −T_yᵀ·w ((m,) or (m, k))."""
        m = self.shape[0]
        w = np.asarray(w)
        u = _solve(self._gy(), -(self.top[:, m:].T @ w), True)
        return self.top[:, :m].T @ w + self.constraint[:, :m].T @ u

    def pencil(self, shift: complex = 0.0) -> scipy.sparse.csc_matrix:
        """The bordered matrix [[T_x − shift·I, T_y], [G_x, G_y]] (CSC)."""
        m, q = self.shape[0], self.algebraic
        eye = scipy.sparse.diags(np.concatenate([np.ones(m), np.zeros(q)]))
        return scipy.sparse.csc_matrix(
            scipy.sparse.vstack([self.top, self.constraint]) - shift * eye
        )

    def shifted(self, shift: complex) -> Callable[[np.ndarray, bool], np.ndarray]:
        """x ↦ (A − shift·I)⁻¹x (transposed: (A − shift·I)⁻ᵀx), x of shape (m,) or (m, k): one
        sparse LU of `pencil` (module docstring)."""
        m, q = self.shape[0], self.algebraic
        lu = _lu(self.pencil(shift))

        def solve(x: np.ndarray, transpose: bool = False) -> np.ndarray:
            x = np.asarray(x)
            pad = np.zeros((q,) + x.shape[1:], x.dtype)
            return _solve(lu, np.concatenate([x, pad], axis=0), transpose)[:m]

        return solve

    def det_sign(self, shift: float) -> float:
        """The sign of det(A − shift·I) (real shift): the bordered pencil's LU determinant
        sign over G_y's (det of the pencil = det(G_y)·det(A − shift·I), its Schur
        complement); 0 where either is singular."""
        return lu_det_sign(_lu(self.pencil(shift)).lu) * lu_det_sign(self._gy().lu)

    def toarray(self) -> np.ndarray:
        """The reduced A, dense (m × m; holds an m × q block besides)."""
        m = self.shape[0]
        gx = self.constraint[:, :m].toarray()
        y = -_solve(self._gy(), gx, False)
        return self.top[:, :m].toarray() + self.top[:, m:] @ y


def _permutation_sign(perm: np.ndarray) -> float:
    """(−1)^(n − cycles) of a permutation."""
    seen = np.zeros(perm.size, bool)
    cycles = 0
    for start in range(perm.size):
        if not seen[start]:
            cycles += 1
            j = start
            while not seen[j]:
                seen[j] = True
                j = int(perm[j])
    return -1.0 if (perm.size - cycles) % 2 else 1.0


def lu_det_sign(lu: Any) -> float:
    """The sign of the determinant of a real matrix from its SuperLU factorization
    (Pr·A·Pc = L·U, L unit lower triangular): U's diagonal and the two permutations; 0 where
    U has a zero pivot."""
    d = lu.U.diagonal()
    if np.any(d == 0):
        return 0.0
    sign = -1.0 if int(np.sum(d < 0)) % 2 else 1.0
    return sign * _permutation_sign(lu.perm_r) * _permutation_sign(lu.perm_c)


def _solve(lu: _Factor, rhs: Any, transpose: bool) -> np.ndarray:
    """lu⁻¹·rhs (or lu⁻ᵀ·rhs) for a real or complex right-hand side of a real LU."""
    rhs = np.asarray(rhs.toarray() if scipy.sparse.issparse(rhs) else rhs)
    trans = "T" if transpose else "N"
    if lu.complex_:  # a complex shift's LU
        return lu.solve(np.ascontiguousarray(rhs, dtype=complex), trans=trans)
    if np.iscomplexobj(rhs):
        return lu.solve(np.ascontiguousarray(rhs.real), trans=trans) + 1j * lu.solve(
            np.ascontiguousarray(rhs.imag), trans=trans
        )
    return lu.solve(np.ascontiguousarray(rhs), trans=trans)
