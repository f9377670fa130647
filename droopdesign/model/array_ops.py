"""Two array kinds, one set of operations: dense numpy and scipy.sparse (CSR).

The levels' equations (the network operators of `droopdesign.model.dynamic`, the elimination
of `droopdesign.model.elimination`, the power linearization and the gain combination of
`droopdesign.model.state_matrix`) are written once over an `ArrayOps`: `DENSE` (numpy arrays,
the build at or below ``[model] dense_max_states``; its operations are the ones the dense
build always used, so its numbers stay bit for bit) or `SPARSE` (CSR matrices, the build
above it, `droopdesign.model.dynamic_sparse`). Only structure lives here (placement, stacking,
incidence products, solves); no physics.

Memory of the sparse kind: every operation keeps O(nnz) except `ArrayOps.solve`, whose sparse
LU solves a dense right-hand side (rows × columns, complex): the algebraic buses' and the
clusters' solves of the elimination hold one such block over the level's z.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from droopdesign.model.components.droop import droop_linear_parts
from droopdesign.network.ybus import sparse_incidence

#: The ground's bus index in a branch's ends.
GROUND = -1

Sparse = scipy.sparse.csr_matrix

__all__ = ["DENSE", "GROUND", "SPARSE", "ArrayOps", "DescriptorOps", "ops_of", "realify"]


class _Ends(Protocol):
    a: int
    b: int  # GROUND: to the neutral; a branch may carry ``ratio`` (its a-end transformer)


def _ends_of(branches: Sequence[_Ends]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The branches' a and b ends and the weight 1/ratio of their a end (1: no transformer)."""
    a = np.array([br.a for br in branches], dtype=int)
    b = np.array([br.b for br in branches], dtype=int)
    wa = np.array([1.0 / getattr(br, "ratio", 1.0) for br in branches], dtype=float)
    return a, b, wa


def realify(m: np.ndarray) -> np.ndarray:
    """The real (2p × 2q) matrix, interleaved (re, im), of a complex (p × q) matrix."""
    out = np.zeros((2 * m.shape[0], 2 * m.shape[1]))
    out[0::2, 0::2], out[0::2, 1::2] = m.real, -m.imag
    out[1::2, 0::2], out[1::2, 1::2] = m.imag, m.real
    return out


def _csr(x: Any, dtype: Any = None) -> Sparse:
    out = Sparse(x, dtype=dtype, copy=scipy.sparse.issparse(x))  # a sealed input stays so
    out.eliminate_zeros()
    return out


@dataclass(frozen=True)
class ArrayOps:
    """The operations the level builds need, for dense arrays (``sparse=False``) or CSR.

    Matrix products (``@``), sums, row indexing and slicing are the arrays' own; what differs
    between the two kinds is here. Shapes are (rows, columns); the dense kind also takes
    leading batch axes where a docstring says (..., ).
    """

    sparse: bool

    def columns(self, size: int) -> int:
        """The columns of the matrices over z (`size` entries): `size` itself; the descriptor
        kind (`DescriptorOps`) adds its solves' unknowns."""
        return size

    def constraint(self) -> Any:
        """The rows G·[z; y] = 0 of the solves kept as unknowns (`DescriptorOps`); None: every
        solve was done."""
        return None

    def mat(self, x: Any, dtype: Any = None) -> Any:
        """`x` as this kind's matrix (CSR without explicit zeros, or an ndarray; a sparse `x`
        densified for the dense kind)."""
        if self.sparse:
            return _csr(x, dtype)
        return np.asarray(x.toarray() if scipy.sparse.issparse(x) else x, dtype=dtype)

    def zeros(self, shape: tuple[int, int], dtype: Any = float) -> Any:
        """A zero matrix."""
        return Sparse(shape, dtype=dtype) if self.sparse else np.zeros(shape, dtype)

    def eye(self, n: int) -> Any:
        """The n × n identity."""
        return scipy.sparse.identity(n, format="csr") if self.sparse else np.eye(n)

    def entries(self, shape: tuple[int, int], rows: Any, cols: Any, vals: Any) -> Any:
        """A matrix with `vals` (an array or one value) at (rows, cols) (distinct positions)
        and zeros elsewhere."""
        if self.sparse:
            return Sparse((np.broadcast_to(vals, np.shape(rows)), (rows, cols)), shape=shape)
        out = np.zeros(shape, np.result_type(vals, float))
        out[rows, cols] = vals
        return out

    def minus_entries(self, mat: Any, rows: Any, cols: Any, vals: Any) -> Any:
        """mat − `entries` (vals at (rows, cols)). Dense: subtracted in place and `mat`
        returned, so pass an array the caller has just built and holds alone."""
        if self.sparse:
            return Sparse(mat - self.entries(mat.shape, rows, cols, vals))
        mat[rows, cols] -= vals
        return mat

    def real_imag(self, y: Any) -> tuple[Any, Any]:
        """(Re y, Im y), each without explicit zeros (sparse) or contiguous (dense)."""
        if self.sparse:
            ys = _csr(y)
            return _csr(ys.real), _csr(ys.imag)
        return np.ascontiguousarray(y.real), np.ascontiguousarray(y.imag)

    def apply(self, mat: Any, x: np.ndarray) -> np.ndarray:
        """mat·x for vectors x of shape (..., n) (dense: a batch, as x @ matᵀ)."""
        return mat @ x if self.sparse else x @ mat.T

    def scale_rows(self, x: np.ndarray, mat: Any) -> Any:
        """diag(x)·mat: row r of `mat` times x[r] (dense: x of shape (..., rows))."""
        if self.sparse:
            return Sparse(scipy.sparse.diags(x) @ mat)
        return x[..., :, None] * mat

    def row_scales(self, *xs: np.ndarray) -> tuple[Any, ...]:
        """For each x, a factor d with ``d * mat`` = diag(x)·mat for a matrix of this kind:
        dense, the column x[..., :, None] (broadcast); sparse, the `scipy.sparse.diags`
        matrix (whose ``*`` is the matrix product)."""
        if self.sparse:
            return tuple(scipy.sparse.diags(x) for x in xs)
        return tuple(x[..., :, None] for x in xs)

    def divide_rows(self, mat: Any, x: np.ndarray) -> Any:
        """diag(x)⁻¹·mat by division (row r of `mat` divided by x[r])."""
        if not self.sparse:
            return mat / x[:, None]
        out = Sparse(mat, copy=True, dtype=np.result_type(mat.dtype, x))
        out.data = out.data / np.repeat(x, np.diff(out.indptr))
        return out

    def scale_cols(self, mat: Any, x: np.ndarray) -> Any:
        """mat·diag(x): column c of `mat` times x[c]."""
        return Sparse(mat @ scipy.sparse.diags(x)) if self.sparse else mat * x[None, :]

    def place_cols(self, blocks: Sequence[tuple[Any, Any]], n_cols: int) -> Any:
        """Σ blocks placed by column: each (mat, cols) puts mat's column j at column cols[j]
        (an index array or a slice) of a (..., rows × n_cols) result, zeros elsewhere (the
        column sets disjoint)."""
        if self.sparse:
            out = None
            for mat, cols in blocks:
                cols = np.arange(n_cols)[cols] if isinstance(cols, slice) else np.asarray(cols)
                shape = (cols.size, n_cols)
                place = Sparse((np.ones(cols.size), (np.arange(cols.size), cols)), shape=shape)
                out = mat @ place if out is None else out + mat @ place
            return Sparse(out)
        dtype = np.result_type(*(mat for mat, _ in blocks))
        out = np.zeros(blocks[0][0].shape[:-1] + (n_cols,), dtype)
        for mat, cols in blocks:
            out[..., cols] = mat
        return out

    def move_cols(self, mat: Any, moves: Sequence[tuple[slice, slice]], n_cols: int) -> Any:
        """mat's columns moved: each (src, dst) puts mat[:, src] at columns dst of a
        (rows × n_cols) result, zeros elsewhere (sparse: one placement product)."""
        if self.sparse:
            src = np.concatenate([np.arange(mat.shape[1])[a] for a, _ in moves])
            dst = np.concatenate([np.arange(n_cols)[b] for _, b in moves])
            place = Sparse((np.ones(src.size), (src, dst)), shape=(mat.shape[1], n_cols))
            return Sparse(mat @ place)
        out = np.zeros((mat.shape[0], n_cols), mat.dtype)
        for a, b in moves:
            out[:, b] = mat[:, a]
        return out

    def place_rows(self, blocks: Sequence[tuple[Any, Any]], n_rows: int) -> Any:
        """Σ blocks placed by row: each (mat, rows) puts mat's row j at row rows[j] (an index
        array or a slice) of an n_rows-row result, zeros elsewhere (the row sets disjoint)."""
        if self.sparse:
            return _place_rows_sparse(blocks, n_rows)
        dtype = np.result_type(*(mat for mat, _ in blocks))
        out = np.zeros((n_rows,) + blocks[0][0].shape[1:], dtype)
        for mat, rows in blocks:
            out[rows] = mat
        return out

    def set_rows(self, base: Any, rows: np.ndarray, mat: Any) -> Any:
        """`base` with its rows `rows` replaced by those of `mat`."""
        if not self.sparse:
            out = np.array(base, dtype=np.result_type(base, mat))
            out[rows] = mat
            return out
        keep = np.ones(base.shape[0])
        keep[rows] = 0.0
        moved = self.place_rows([(mat, rows)], base.shape[0])
        return Sparse(scipy.sparse.diags(keep) @ base + moved)

    def vstack(self, blocks: Sequence[Any]) -> Any:
        """The blocks stacked by rows."""
        return Sparse(scipy.sparse.vstack(blocks)) if self.sparse else np.vstack(blocks)

    def block(self, rows: Sequence[Sequence[Any]]) -> Any:
        """The block matrix of `rows` (None: a zero block, shaped by its row and column)."""
        if self.sparse:
            return Sparse(scipy.sparse.bmat(rows))
        heights = [next(b.shape[0] for b in row if b is not None) for row in rows]
        widths = [
            next(r[j].shape[1] for r in rows if r[j] is not None) for j in range(len(rows[0]))
        ]
        return np.block(
            [
                [np.zeros((h, w)) if b is None else b for b, w in zip(row, widths, strict=True)]
                for row, h in zip(rows, heights, strict=True)
            ]
        )

    def solve(self, lhs: Any, rhs: Any) -> Any:
        """lhs⁻¹·rhs (sparse: one sparse LU of `lhs`, the right-hand side solved densely
        together: its rows × columns complex block is held, module docstring)."""
        if not self.sparse:
            return np.linalg.solve(lhs, rhs)
        lu = scipy.sparse.linalg.splu(scipy.sparse.csc_matrix(lhs, dtype=complex))
        return _csr(lu.solve(np.asarray(rhs.toarray(), complex)))

    def ends(self, rows: Any, branches: Sequence[_Ends], n_bus: int) -> Any:
        """Incᵀ·rows: rows[a]/ratio − rows[b] of every branch (rows[GROUND] = 0), one row per
        branch (Inc: the n_bus × branches incidence, 1/ratio at a, −1 at b; ratio: the branch's
        ideal transformer at its a end, 1 where it has none)."""
        a, b, wa = _ends_of(branches)
        if self.sparse:
            return Sparse(sparse_incidence(n_bus, a, b, wa).T @ rows)
        grounded = (b == GROUND)[:, None]
        out = wa[:, None] * rows[a] - np.where(grounded, 0.0, rows[np.where(b == GROUND, 0, b)])
        return out.reshape(len(branches), rows.shape[1])

    def leaving(self, rows: Any, branches: Sequence[_Ends], n_bus: int) -> Any:
        """Inc·rows: the net of `rows` (one per branch, the current at its b end) leaving every
        bus (dense: summed branch by branch in branch order, O(branches · columns))."""
        if self.sparse:
            a, b, wa = _ends_of(branches)
            return Sparse(sparse_incidence(n_bus, a, b, wa) @ rows)
        out = np.zeros((n_bus, rows.shape[1]), np.result_type(rows, float))
        for j, br in enumerate(branches):
            t = getattr(br, "ratio", 1.0)
            out[br.a] += rows[j] if t == 1.0 else rows[j] / t
            if br.b != GROUND:
                out[br.b] -= rows[j]
        return out

    def laplacian(self, branches: Sequence[_Ends], g: np.ndarray, n_bus: int) -> Any:
        """Inc·diag(g)·Incᵀ (n_bus × n_bus): the weighted Laplacian of `branches` (weights g;
        a branch to GROUND adds to its bus's diagonal only; `ends` for the ratio). Dense:
        accumulated branch by branch in branch order."""
        if self.sparse:
            a, b, wa = _ends_of(branches)
            inc = sparse_incidence(n_bus, a, b, wa)
            return Sparse(inc @ scipy.sparse.diags(g) @ inc.T)
        out = np.zeros((n_bus, n_bus))
        for br, gb in zip(branches, np.asarray(g, float).tolist(), strict=True):
            wa = 1.0 / getattr(br, "ratio", 1.0)
            out[br.a, br.a] += gb * wa * wa
            if br.b != GROUND:
                out[br.b, br.b] += gb
                out[br.a, br.b] -= gb * wa
                out[br.b, br.a] -= gb * wa
        return out

    def realify(self, mat: Any) -> Any:
        """The interleaved (re, im) real matrix of a complex one ([[re, −im], [im, re]] per
        entry)."""
        if not self.sparse:
            return realify(mat)
        eye = scipy.sparse.identity(2, format="csr")
        rot = Sparse(np.array([[0.0, -1.0], [1.0, 0.0]]))
        mat = Sparse(mat)
        re, im = Sparse(mat.real), Sparse(mat.imag)
        return Sparse(scipy.sparse.kron(re, eye) + scipy.sparse.kron(im, rot))

    def droop_rows(self, ed: Any, eq: Any, jp: Any, jq: Any) -> tuple[Any, Any, Any, Any]:
        """The inverters' rows (3n × m) of the gain parts from `droop_linear_parts` (the one
        linearization of the droop law; `ed`, `eq` in V, `jp`, `jq` in W and var per state
        unit). Sparse: its per-inverter blocks on the inverter's own three states (a0, w) and
        its coefficients of ∂P/∂x (p) and ∂Q/∂x (v), applied to the sparse jp, jq."""
        if not self.sparse:
            return droop_linear_parts(ed, eq, jp, jq)
        n, m = jp.shape
        unit = np.zeros((n, 1, 3))  # ∂P/∂x = ∂Q/∂x = 1 on the first local column
        unit[:, 0, 0] = 1.0
        a0b, wb, pb, vb = droop_linear_parts(ed[:, None], eq[:, None], unit, unit)
        r = (3 * np.arange(n))[:, None, None] + np.arange(3)[None, :, None]
        c = (3 * np.arange(n))[:, None, None] + np.arange(3)[None, None, :]
        rr, cc = np.broadcast_to(r, (n, 3, 3)).ravel(), np.broadcast_to(c, (n, 3, 3)).ravel()
        rows, cols = np.arange(3 * n), np.repeat(np.arange(n), 3)  # row 3i + r: inverter i

        def block(x: np.ndarray) -> Sparse:
            return _csr(Sparse((x.ravel(), (rr, cc)), shape=(3 * n, m)))

        def coef(x: np.ndarray, j: Sparse) -> Sparse:
            return Sparse(_csr(Sparse((x[:, :, 0].ravel(), (rows, cols)), shape=(3 * n, n))) @ j)

        return block(a0b), block(wb), coef(pb[:, :, :1], jp), coef(vb[:, :, :1], jq)

    def seal(self, x: Any) -> Any:
        """`x` itself made read-only (an array built by the caller and held by nothing else:
        no copy; CSR: its data, indices and index pointers)."""
        if self.sparse:
            x = Sparse(x)
            x.sum_duplicates()
            for arr in (x.data, x.indices, x.indptr):
                arr.flags.writeable = False
            return x
        x.flags.writeable = False
        return x


def _place_rows_sparse(blocks: Sequence[tuple[Any, Any]], n_rows: int) -> Sparse:
    """`ArrayOps.place_rows` of CSR blocks: stacked where every block's rows are a slice
    (zero blocks in the gaps), else by placement products."""
    n_cols = blocks[0][0].shape[1]
    if all(isinstance(r, slice) and r.step in (None, 1) for _, r in blocks):
        parts, at = [], 0
        for mat, rows in sorted(blocks, key=lambda b: b[1].indices(n_rows)[0]):
            start, stop, _ = rows.indices(n_rows)
            if start > at:
                parts.append(Sparse((start - at, n_cols)))
            parts.append(mat)
            at = stop
        if at < n_rows:
            parts.append(Sparse((n_rows - at, n_cols)))
        return Sparse(scipy.sparse.vstack(parts))
    out = None
    for mat, rows in blocks:
        rows = np.arange(n_rows)[rows] if isinstance(rows, slice) else np.asarray(rows)
        shape = (n_rows, rows.size)
        place = Sparse((np.ones(rows.size), (rows, np.arange(rows.size))), shape=shape)
        out = place @ mat if out is None else out + place @ mat
    return Sparse(out)


@dataclass(frozen=True)
class DescriptorOps(ArrayOps):
    """The sparse kind whose `solve` does not solve: lhs⁻¹·rhs becomes a block of new unknowns
    y (columns after z's `size`, reserved in call order by `reserved`) with the constraint
    rows lhs·y − rhs = 0, so that no dense inverse fills the operators in
    (`droopdesign.model.descriptor`). One instance serves one build: call `columns` once,
    then the solves in the order of `reserved`, then `constraint`.
    """

    sparse: bool = True
    reserved: tuple[int, ...] = ()
    _rows: list = field(default_factory=list, repr=False, compare=False)
    _base: list = field(default_factory=list, repr=False, compare=False)

    def columns(self, size: int) -> int:
        self._base[:] = [int(size)]
        return int(size) + sum(self.reserved)

    def solve(self, lhs: Any, rhs: Any) -> Any:
        k = len(self._rows)
        if not self._base or k >= len(self.reserved) or lhs.shape[0] != self.reserved[k]:
            raise ValueError("descriptor solves must follow `columns` in the reserved order")
        rows, start = lhs.shape[0], self._base[0] + sum(self.reserved[:k])
        total = self._base[0] + sum(self.reserved)
        unknowns = Sparse(
            (np.ones(rows, complex), (np.arange(rows), start + np.arange(rows))),
            shape=(rows, total),
        )
        self._rows.append(_csr(Sparse(lhs, dtype=complex) @ unknowns - rhs))
        return unknowns

    def constraint(self) -> Any:
        if len(self._rows) != len(self.reserved):
            raise ValueError("a reserved descriptor solve was not made")
        return _csr(scipy.sparse.vstack(self._rows)) if self._rows else None


#: Dense numpy arrays.
DENSE = ArrayOps(sparse=False)
#: scipy.sparse CSR matrices.
SPARSE = ArrayOps(sparse=True)


def ops_of(x: Any) -> ArrayOps:
    """The kind of `x`: `SPARSE` for a scipy.sparse matrix, else `DENSE`."""
    return SPARSE if scipy.sparse.issparse(x) else DENSE
