"""Batched evaluation: A and its eigenvalues for a stack of designs in one vectorized call.

The structural zero mode is removed exactly rather than guessed: with v0 the structural right
null vector (A·v0 = 0) and H the Householder reflector mapping v0/|v0| to the first unit vector,
H·A·H has a zero first column, so eig(A) = {0} ∪ eig((H·A·H)[1:, 1:]). Only the deflated
(3n − 1)-square block goes to LAPACK.

In ``dispatch`` mode the operating point does not depend on the gains and A is affine in
(wf, kp·wf, kv·wf): both A and the deflated block are one matrix product of a coefficient
matrix with a precomputed basis. In ``droop`` mode the batch's power flows are solved together
(a vectorized Newton) and A is assembled for every design at once; at the ``dynamic_network``
level that includes every design's own frequency ω* and network at ω*
(`droopdesign.model.dynamic_batch`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.analysis.modes import damping_ratio
from droopdesign.errors import ConfigError
from droopdesign.model import (
    AffineStateMatrix,
    DroopSystem,
    OperatingPoint,
    operating_point,
    solve_droop_batch,
    state_matrix,
    structural_vector,
)
from droopdesign.model.dynamic import DynamicModel, DynamicNetwork
from droopdesign.model.dynamic_batch import DynamicOperators, solve_dynamic_droop_batch


@dataclass(frozen=True)
class BatchResult:
    """Eigen-analysis of a batch of designs.

    Attributes
    ----------
    a : ndarray, shape (batch, m, m) or None (m = 3n at the quasi-static level, the
        dynamic model's state count at the ``dynamic_network`` level)
        State matrices (NaN where no operating point was found); None unless requested.
    eigenvalues : ndarray of complex, shape (batch, m)
        Column 0 is the structural zero mode (exactly 0); the rest in LAPACK order.
    ok : ndarray of bool, shape (batch,)
        An operating point was found (always True in ``dispatch`` mode).
    min_damping : ndarray, shape (batch,)
        Smallest damping ratio over the non-structural modes (NaN where not ok).
    decay_rate : ndarray, shape (batch,)
        −max Re λ over the non-structural modes (1/s).
    """

    a: np.ndarray | None
    eigenvalues: np.ndarray
    ok: np.ndarray
    min_damping: np.ndarray
    decay_rate: np.ndarray

    @property
    def structural(self) -> np.ndarray:
        """Mask (batch, 3n) of the structural mode."""
        mask = np.zeros(self.eigenvalues.shape, bool)
        mask[:, 0] = True
        return mask


def householder(v: np.ndarray) -> np.ndarray:
    """Unit vectors u (..., m) with (I − 2uuᵀ)·v/|v| = e_1 (v must not be parallel to e_1)."""
    vh = v / np.linalg.norm(v, axis=-1, keepdims=True)
    u = vh.copy()
    u[..., 0] -= 1.0
    return u / np.linalg.norm(u, axis=-1, keepdims=True)


def deflate(a: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(H·A·H)[1:, 1:] with H = I − 2uuᵀ, batched over the leading axes of `a` and `u`.

    H·A·H = A − u·rᵀ − s·uᵀ with s = 2(A·u − β·u), r = 2(Aᵀ·u − β·u), β = uᵀ·A·u; only the
    trailing block is formed.
    """
    au = (a @ u[..., :, None])[..., 0]
    ua = (u[..., None, :] @ a)[..., 0, :]
    beta = np.einsum("...i,...i->...", u, au)[..., None]
    s = 2.0 * (au - beta * u)
    r = 2.0 * (ua - beta * u)
    u1 = u[..., 1:]
    return (
        a[..., 1:, 1:] - u1[..., :, None] * r[..., None, 1:] - s[..., 1:, None] * u1[..., None, :]
    )


def _broadcast_gains(system: DroopSystem, *gains: np.ndarray) -> list[np.ndarray]:
    n = system.n
    out = []
    for g in gains:
        g = np.asarray(g, float)
        if g.ndim == 1:
            g = g[:, None]
        out.append(g)
    out = np.broadcast_arrays(*out)
    if out[0].ndim != 2 or out[0].shape[1] not in (1, n):
        raise ValueError(f"gains must have shape (batch,) or (batch, {n}), got {out[0].shape}")
    return [np.broadcast_to(g, (g.shape[0], n)) for g in out]


@dataclass(frozen=True)
class BatchEvaluator:
    """A prepared batched evaluator: the per-system work done once, then many batches.

    Build it with `BatchEvaluator.prepare`. In ``dispatch`` mode it holds the operating point
    and the affine bases of A and of its deflated block; in ``droop`` mode only the system
    (the operating point moves with the gains and is solved per batch) and, at the
    ``dynamic_network`` level, the network's operators (`dynamic`).
    """

    system: DroopSystem
    op: OperatingPoint | None
    affine: AffineStateMatrix | None
    deflated_basis: np.ndarray | None
    dynamic: DynamicOperators | None = None

    @classmethod
    def prepare(
        cls,
        system: DroopSystem,
        op: OperatingPoint | None = None,
        *,
        dynamic: DynamicModel | DynamicNetwork | None = None,
    ) -> BatchEvaluator:
        """Prepare `system` (``dispatch`` mode: `op` is solved if not given).

        With `dynamic` (a `DynamicModel` of the same system), the batch is evaluated at the
        ``dynamic_network`` level. In ``dispatch`` mode the equilibrium does not move with the
        gains: its affine A and structural vector are kept. In ``droop`` mode only the
        network's operators are kept (a `DynamicNetwork` is enough, so no equilibrium at the
        configured gains is needed) and every batch solves its designs' equilibria.

        Raises
        ------
        ConfigError
            A `DynamicNetwork` alone in ``dispatch`` mode (pass the `DynamicModel`).
        """
        if dynamic is not None and system.mode != "dispatch":
            if not isinstance(dynamic, DynamicModel | DynamicNetwork):
                raise ConfigError(
                    "operating_point.mode",
                    f"batched evaluation of a {type(dynamic).__name__} needs dispatch mode (in "
                    "droop mode only the dynamic_network level is available)",
                )
            net = dynamic if isinstance(dynamic, DynamicNetwork) else dynamic.network
            return cls(
                system=system,
                op=None,
                affine=None,
                deflated_basis=None,
                dynamic=DynamicOperators.from_network(net),
            )
        if isinstance(dynamic, DynamicNetwork):
            raise ConfigError(
                "operating_point.mode",
                "batched dynamic_network evaluation in dispatch mode needs the DynamicModel "
                "(its equilibrium), not only the DynamicNetwork",
            )
        if dynamic is not None:
            aff = dynamic.affine()
            u = householder(dynamic.structural_vector())
            psi = deflate(aff.basis, u).reshape(aff.basis.shape[0], -1)
            return cls(system=system, op=dynamic.op, affine=aff, deflated_basis=frozen(psi))
        if system.mode != "dispatch":
            return cls(system=system, op=None, affine=None, deflated_basis=None)
        op = op if op is not None else operating_point(system)
        aff = AffineStateMatrix.at(op.e, system.network.y_reduced, system.network.measure)
        u = householder(structural_vector(op.e))
        psi = deflate(aff.basis, u).reshape(aff.basis.shape[0], -1)
        return cls(system=system, op=op, affine=aff, deflated_basis=frozen(psi))

    def evaluate(
        self, kp: np.ndarray, kv: np.ndarray, wf: np.ndarray, *, return_a: bool = True
    ) -> BatchResult:
        """A and its eigenvalues for gains of shape (batch, n) or (batch,) (shared).

        kp in rad/s per W, kv in V per var (voltage basis), wf in rad/s.
        """
        system = self.system
        kp, kv, wf = _broadcast_gains(system, kp, kv, wf)
        kv_ll = kv / system.basis_scale
        batch, n = kp.shape
        if self.dynamic is not None:
            ops = self.dynamic
            m = ops.m
            sol = solve_dynamic_droop_batch(system, ops, kp, kv)
            ok = np.asarray(sol.converged)
            fill = np.zeros(sol.z.shape[-1])  # any z with e ≠ 0 for the failed designs
            fill[0 : 2 * n : 2] = 1.0
            z = np.where(ok[:, None], sol.z, fill)
            omega = np.where(ok, sol.omega, system.omega_nom)
            a_all = ops.state_matrices(omega, z, kp, kv_ll, wf)
            block = deflate(a_all, householder(ops.structural_vector(z)))
            block[~ok] = 0.0
            a = np.where(ok[:, None, None], a_all, np.nan) if return_a else None
        elif self.affine is not None:
            m = self.affine.basis.shape[-1]
            coeff = self.affine.coefficients(kp, kv_ll, wf)
            block = (coeff @ self.deflated_basis).reshape(batch, m - 1, m - 1)
            a = self.affine.evaluate(kp, kv_ll, wf) if return_a else None
            ok = np.ones(batch, bool)
        else:
            m = 3 * n
            sol = solve_droop_batch(system, kp, kv)
            ok = np.asarray(sol.converged)
            e = np.where(ok[:, None], sol.e, 1.0)
            a_all = state_matrix(e, system.network.y_reduced, kp, kv_ll, wf, system.network.measure)
            block = deflate(a_all, householder(structural_vector(e)))
            block[~ok] = 0.0
            a = np.where(ok[:, None, None], a_all, np.nan) if return_a else None
        lam = np.empty((batch, m), complex)
        lam[:, 0] = 0.0
        lam[:, 1:] = np.linalg.eigvals(block)
        lam[~ok] = np.nan
        rest = lam[:, 1:]
        with np.errstate(invalid="ignore"):
            min_damping = np.min(damping_ratio(rest), axis=1)
            decay = -np.max(rest.real, axis=1)
        return BatchResult(
            a=None if a is None else frozen(a),
            eigenvalues=frozen(lam),
            ok=frozen(ok),
            min_damping=frozen(min_damping),
            decay_rate=frozen(decay),
        )


def evaluate_batch(
    system: DroopSystem,
    kp: np.ndarray,
    kv: np.ndarray,
    wf: np.ndarray,
    *,
    op: OperatingPoint | None = None,
    return_a: bool = True,
) -> BatchResult:
    """A and its eigenvalues for a batch of designs (prepares a `BatchEvaluator` and runs it).

    Parameters
    ----------
    system : DroopSystem
    kp, kv, wf : ndarray, shape (batch, n) or (batch,)
        Gains per design: kp (rad/s per W), kv (V per var, voltage basis), wf (rad/s). A 1-D
        array is one value shared by every inverter.
    op : OperatingPoint, optional
        ``dispatch`` mode: the (gain-independent) operating point, solved if not given.
    return_a : bool
        Also return the stack of A (one more matrix product).
    """
    return BatchEvaluator.prepare(system, op).evaluate(kp, kv, wf, return_a=return_a)
