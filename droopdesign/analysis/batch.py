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

Counted margins (``count_min_share``). The design optimizer and ``analyze`` judge only the modes
that the droop and voltage states take part in (`droopdesign.analysis.modes.Modes.selected`).
With `BatchEvaluator.evaluate`'s ``count_min_share`` the batch gets the same: the deflated
block's right eigenvectors Y (B·Y = Y·Λ) and left ones Y⁻¹ give A's own, v_k = H·[r·y_k/λ_k; y_k]
(r the first row of H·A·H past its zero corner) and w_kᴴ = [0, (Y⁻¹)_k]·H, so that w_kᴴ·v_k = 1;
their participation |w_k,i*·v_k,i| is taken in the polar states [ω, angle, |e|] of
`droopdesign.analysis.modes.polar_transform` (the network and measurement states as they are),
normalized over the mode, and a mode counts when the droop and voltage states (the first 3n)
carry at least ``count_min_share`` of it, exactly as `modal_analysis` and `Modes.selected` do.
A model whose first 3n states are not [Δω, e_d, e_q] (the E-PLL-filter model) gives its counted
states itself (`participation_frame`, kept as `BatchEvaluator.droop_mask`), taken as they are.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from droopdesign._arrays import frozen, sealed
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
    count_min_share : float or None
        The participation share a counted mode needs (None: no counted margins computed, and
        the four fields below are None).
    droop_share : ndarray, shape (batch, m) or None
        Per mode (the columns of `eigenvalues`), the share of its normalized participation
        carried by the droop and voltage states (the polar [ω, angle, |e|] of every inverter),
        in [0, 1]; NaN in column 0 (the structural mode) and where not ok.
    min_damping_counted : ndarray, shape (batch,) or None
        Smallest damping ratio over the counted modes (non-structural, ``droop_share ≥
        count_min_share``); NaN where no mode counts or not ok.
    decay_rate_counted : ndarray, shape (batch,) or None
        −max Re λ over the counted modes (1/s); NaN where no mode counts or not ok.
    least_counted : ndarray of complex, shape (batch,) or None
        The counted mode of largest real part (the one setting `decay_rate_counted`; 1/s), with
        Im ≥ 0 (the +Im member of a pair); NaN where no mode counts or not ok.
    """

    a: np.ndarray | None
    eigenvalues: np.ndarray
    ok: np.ndarray
    min_damping: np.ndarray
    decay_rate: np.ndarray
    count_min_share: float | None = None
    droop_share: np.ndarray | None = None
    min_damping_counted: np.ndarray | None = None
    decay_rate_counted: np.ndarray | None = None
    least_counted: np.ndarray | None = None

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


def deflated_row(a: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(H·A·H)[0, 1:] with H = I − 2uuᵀ (the first row past its zero corner), batched like
    `deflate`: A[0, 1:] − u_0·r[1:] − s_0·u[1:] with the same s and r."""
    au = (a @ u[..., :, None])[..., 0]
    ua = (u[..., None, :] @ a)[..., 0, :]
    beta = np.einsum("...i,...i->...", u, au)[..., None]
    s = 2.0 * (au - beta * u)
    r = 2.0 * (ua - beta * u)
    return a[..., 0, 1:] - u[..., :1] * r[..., 1:] - s[..., :1] * u[..., 1:]


#: Designs per slice of the counted-margin computation (bounds its eigenvector memory).
COUNTED_SLICE = 1024


def droop_shares(
    block: np.ndarray,
    row: np.ndarray,
    u: np.ndarray,
    e: np.ndarray,
    droop_mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues of the deflated blocks and the droop+voltage share of each mode.

    Parameters
    ----------
    block : ndarray, shape (batch, m − 1, m − 1)
        (H·A·H)[1:, 1:] (`deflate`).
    row : ndarray, shape (batch, m − 1)
        (H·A·H)[0, 1:] (`deflated_row`).
    u : ndarray, shape (batch, m) or (m,)
        The Householder vectors of H (`householder` of the structural vector).
    e : ndarray of complex, shape (batch, n) or (n,)
        Equilibrium inverter voltages (V, LL rms): the polar states' reference.
    droop_mask : ndarray of bool, shape (m,), optional
        For a model whose first 3n states are not [Δω, e_d, e_q] (the E-PLL-filter model's
        angles, `participation_frame`): the states that count, taken as they are (no polar
        transform); `e` is then not used.

    Returns
    -------
    lam : ndarray of complex, shape (batch, m − 1)
        Eigenvalues of the blocks (1/s), from ``np.linalg.eig``.
    share : ndarray, shape (batch, m − 1)
        Σ over the 3n inverter states of the normalized participation |w_i*·v_i| / Σ_j |w_j*·v_j|
        of each mode, in the polar states [ω, angle (rad), |e| (V)] as in `modal_analysis`.

    Raises
    ------
    numpy.linalg.LinAlgError
        LAPACK did not converge, or a block's eigenvector matrix is singular (defective).
    """
    batch, k = block.shape[0], block.shape[-1]
    m = k + 1
    e = np.broadcast_to(np.asarray(e), (batch, np.shape(e)[-1]))
    u = np.broadcast_to(np.asarray(u, float), (batch, m))
    n3 = 3 * e.shape[-1]
    lam = np.empty((batch, k), complex)
    share = np.empty((batch, k))
    for lo in range(0, batch, COUNTED_SLICE):
        sl = slice(lo, lo + COUNTED_SLICE)
        lam_s, y = np.linalg.eig(block[sl])
        zh = np.linalg.inv(y)  # rows: left vectors of the block, zh·y = I
        us = u[sl]
        with np.errstate(divide="ignore", invalid="ignore"):
            x0 = np.einsum("bi,bik->bk", row[sl], y) / lam_s
        x0 = np.where(np.isfinite(x0), x0, 0.0)
        # right vectors of A, transposed to (mode, state): rows of [x0; y]ᵀ reflected by H
        vt = np.concatenate([x0[:, :, None], y.transpose(0, 2, 1)], axis=2)
        vt -= 2.0 * np.einsum("bkj,bj->bk", vt, us)[:, :, None] * us[:, None, :]
        # left rows of A: [0, zh]·H
        wh = np.concatenate([np.zeros((zh.shape[0], k, 1), complex), zh], axis=2)
        wh -= 2.0 * np.einsum("bkj,bj->bk", zh, us[:, 1:])[:, :, None] * us[:, None, :]
        if droop_mask is not None:  # the model's own droop states, no polar transform
            part = np.abs(wh * vt)
            with np.errstate(divide="ignore", invalid="ignore"):
                share[sl] = part[..., droop_mask].sum(axis=-1) / part.sum(axis=-1)
            lam[sl] = lam_s
            continue
        # polar states: v' = T·v, w'ᴴ = wᴴ·T⁻¹ on each inverter's (e_d, e_q) pair
        # (the angle row of T is (−s·e_d + c·e_q)/|e|, its T⁻¹ column |e|·(−s, c): |e| cancels)
        es = e[sl]
        mag = np.abs(es)[:, None, :]
        c, s = es.real[:, None, :] / mag, es.imag[:, None, :] / mag
        vd, vq = vt[..., 1:n3:3], vt[..., 2:n3:3]
        wd, wq = wh[..., 1:n3:3], wh[..., 2:n3:3]
        p_ang = (c * wq - s * wd) * (c * vq - s * vd)
        p_mag = (c * wd + s * wq) * (c * vd + s * vq)
        inv_part = (
            np.abs(wh[..., 0:n3:3] * vt[..., 0:n3:3]).sum(axis=-1)
            + np.abs(p_ang).sum(axis=-1)
            + np.abs(p_mag).sum(axis=-1)
        )
        rest = np.abs(wh[..., n3:] * vt[..., n3:]).sum(axis=-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            share[sl] = inv_part / (inv_part + rest)
        lam[sl] = lam_s
    return lam, share


def counted_margins(
    lam: np.ndarray, share: np.ndarray, min_share: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(min damping, decay rate 1/s, least-damped eigenvalue) over the counted modes.

    `lam` and `share` (batch, k) hold the non-structural modes; a mode counts where
    ``share ≥ min_share``. The eigenvalue is the counted one of largest real part, Im ≥ 0.
    NaN where no mode counts (or the row is NaN).
    """
    counted = share >= min_share
    with np.errstate(invalid="ignore"):
        zeta = np.where(counted, damping_ratio(lam), np.inf).min(axis=1)
        re = np.where(counted, lam.real, -np.inf)
    k = np.argmax(re, axis=1)
    least = np.take_along_axis(lam, k[:, None], axis=1)[:, 0]
    least = least.real + 1j * np.abs(least.imag)
    none = ~counted.any(axis=1)
    zeta = np.where(none, np.nan, zeta)
    decay = np.where(none, np.nan, -least.real)
    least = np.where(none, complex(np.nan, np.nan), least)
    return zeta, decay, least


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
    #: ``dispatch`` mode: the deflated first row's basis (nb, m − 1), the Householder vector
    #: (m,) and the voltages e (n,) of the polar states, for the counted margins.
    deflated_row_basis: np.ndarray | None = None
    householder_u: np.ndarray | None = None
    #: The counted (droop and voltage) states of a model that gives its own
    #: (`participation_frame`: the E-PLL-filter model); None: the first 3n, in polar form.
    droop_mask: np.ndarray | None = None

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
        if dynamic is not None and not system.fixed_equilibrium:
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
            return cls(
                system=system,
                op=dynamic.op,
                affine=aff,
                deflated_basis=frozen(psi),
                deflated_row_basis=frozen(deflated_row(aff.basis, u)),
                householder_u=frozen(u),
                droop_mask=_droop_mask(dynamic),
            )
        if not system.fixed_equilibrium:
            return cls(system=system, op=None, affine=None, deflated_basis=None)
        op = op if op is not None else operating_point(system)
        aff = AffineStateMatrix.at(op.e, system.network.y_reduced, system.network.measure)
        u = householder(structural_vector(op.e))
        psi = deflate(aff.basis, u).reshape(aff.basis.shape[0], -1)
        return cls(
            system=system,
            op=op,
            affine=aff,
            deflated_basis=frozen(psi),
            deflated_row_basis=frozen(deflated_row(aff.basis, u)),
            householder_u=frozen(u),
        )

    def evaluate(
        self,
        kp: np.ndarray,
        kv: np.ndarray,
        wf: np.ndarray,
        *,
        return_a: bool = True,
        count_min_share: float | None = None,
    ) -> BatchResult:
        """A and its eigenvalues for gains of shape (batch, n) or (batch,) (shared).

        Parameters
        ----------
        kp, kv, wf : ndarray, shape (batch, n) or (batch,)
            kp in rad/s per W, kv in V per var (voltage basis), wf in rad/s.
        return_a : bool
            Also return the stack of A.
        count_min_share : float, optional
            Also compute the counted-mode margins (`BatchResult.min_damping_counted` and the
            rest): a mode counts when the droop and voltage states carry at least this share of
            its participation, in (0, 1] (`droopdesign.analysis.modes.Modes.selected`). The
            eigenvalues then come from ``np.linalg.eig`` (with eigenvectors) instead of
            ``eigvals``: equal to rounding, not bit for bit. None (default): eigenvalues only.

        Raises
        ------
        ValueError
            `count_min_share` outside (0, 1].
        numpy.linalg.LinAlgError
            LAPACK failed on a design (a non-finite A; with `count_min_share` also a defective
            one).
        """
        if count_min_share is not None and not 0.0 < count_min_share <= 1.0:
            raise ValueError(f"count_min_share must lie in (0, 1], got {count_min_share!r}")
        kp, kv, wf = _broadcast_gains(self.system, kp, kv, wf)
        kv_ll = kv / self.system.basis_scale
        if self.dynamic is not None:
            asm = self._assemble_dynamic_droop(kp, kv, kv_ll, wf)
        elif self.affine is not None:
            asm = self._assemble_affine(kp, kv_ll, wf)
        else:
            asm = self._assemble_droop(kp, kv, kv_ll, wf)
        return _spectrum(asm, return_a, count_min_share)

    def _assemble_dynamic_droop(
        self, kp: np.ndarray, kv: np.ndarray, kv_ll: np.ndarray, wf: np.ndarray
    ) -> _Assembled:
        """``droop`` mode at the dynamic level: every design's ω*, equilibrium and A."""
        ops, n = self.dynamic, kp.shape[1]
        sol = solve_dynamic_droop_batch(self.system, ops, kp, kv)
        ok = np.asarray(sol.converged)
        fill = np.zeros(sol.z.shape[-1])  # any z with e ≠ 0 for the failed designs
        fill[0 : 2 * n : 2] = 1.0
        z = np.where(ok[:, None], sol.z, fill)
        omega = np.where(ok, sol.omega, self.system.omega_nom)
        a_all = ops.state_matrices(omega, z, kp, kv_ll, wf)
        e_pol = z[:, 0 : 2 * n : 2] + 1j * z[:, 1 : 2 * n : 2]
        return _Assembled.deflating(a_all, householder(ops.structural_vector(z)), ok, e_pol)

    def _assemble_affine(self, kp: np.ndarray, kv_ll: np.ndarray, wf: np.ndarray) -> _Assembled:
        """``dispatch`` mode: one product with the affine bases."""
        batch = kp.shape[0]
        m = self.affine.basis.shape[-1]
        coeff = self.affine.coefficients(kp, kv_ll, wf)
        return _Assembled(
            m=m,
            block=(coeff @ self.deflated_basis).reshape(batch, m - 1, m - 1),
            a=lambda: self.affine.evaluate(kp, kv_ll, wf),
            ok=np.ones(batch, bool),
            row=lambda: coeff @ self.deflated_row_basis,
            u=self.householder_u,
            e_pol=None if self.op is None else self.op.e,
            droop_mask=self.droop_mask,
        )

    def _assemble_droop(
        self, kp: np.ndarray, kv: np.ndarray, kv_ll: np.ndarray, wf: np.ndarray
    ) -> _Assembled:
        """``droop`` mode at the quasi-static level: every design's equilibrium and A."""
        system = self.system
        sol = solve_droop_batch(system, kp, kv)
        ok = np.asarray(sol.converged)
        e = np.where(ok[:, None], sol.e, 1.0)
        net = system.network
        a_all = state_matrix(e, net.y_reduced, kp, kv_ll, wf, net.measure)
        return _Assembled.deflating(a_all, householder(structural_vector(e)), ok, e)


def _droop_mask(model: object) -> np.ndarray | None:
    """The counted states of a model with its own `participation_frame` (else None)."""
    frame = getattr(model, "participation_frame", None)
    return None if frame is None else frozen(np.asarray(frame()[1], bool))


@dataclass(frozen=True)
class _Assembled:
    """A batch of state matrices, ready for the eigenvalues: the deflated blocks (the
    structural zero removed), A and the deflated first rows on demand, the designs that
    have an equilibrium (`ok`), the Householder vectors and the voltages of the polar states."""

    m: int
    block: np.ndarray
    a: Callable[[], np.ndarray]
    ok: np.ndarray
    row: Callable[[], np.ndarray]
    u: np.ndarray | None
    e_pol: np.ndarray | None
    droop_mask: np.ndarray | None = None

    @classmethod
    def deflating(
        cls, a_all: np.ndarray, u: np.ndarray, ok: np.ndarray, e_pol: np.ndarray
    ) -> _Assembled:
        block = deflate(a_all, u)
        block[~ok] = 0.0
        return cls(
            m=a_all.shape[-1],
            block=block,
            a=lambda: np.where(ok[:, None, None], a_all, np.nan),
            ok=ok,
            row=lambda: np.where(ok[:, None], deflated_row(a_all, u), 0.0),
            u=u,
            e_pol=e_pol,
        )


def _spectrum(asm: _Assembled, return_a: bool, count_min_share: float | None) -> BatchResult:
    """Eigenvalues (the structural zero first), margins and, on request, the counted-mode
    margins of an assembled batch."""
    ok, batch = asm.ok, asm.block.shape[0]
    lam = np.empty((batch, asm.m), complex)
    lam[:, 0] = 0.0
    counted: dict[str, np.ndarray | float] = {}
    if count_min_share is None:
        lam[:, 1:] = np.linalg.eigvals(asm.block)
    else:
        lam[:, 1:], share = droop_shares(asm.block, asm.row(), asm.u, asm.e_pol, asm.droop_mask)
        share[~ok] = np.nan
        zeta_c, decay_c, least_c = counted_margins(lam[:, 1:], share, count_min_share)
        shares = np.full((batch, asm.m), np.nan)
        shares[:, 1:] = share
        counted = {
            "count_min_share": float(count_min_share),
            "droop_share": frozen(shares),
            "min_damping_counted": frozen(zeta_c),
            "decay_rate_counted": frozen(decay_c),
            "least_counted": frozen(least_c),
        }
    lam[~ok] = np.nan
    rest = lam[:, 1:]
    with np.errstate(invalid="ignore"):
        min_damping = np.min(damping_ratio(rest), axis=1)
        decay = -np.max(rest.real, axis=1)
    return BatchResult(  # fresh arrays of this call: sealed, not copied (A is the largest)
        a=sealed(asm.a()) if return_a else None,
        eigenvalues=sealed(lam),
        ok=frozen(ok),
        min_damping=sealed(min_damping),
        decay_rate=sealed(decay),
        **counted,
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


def stack_spectrum(
    a_all: np.ndarray,
    structural: np.ndarray,
    ok: np.ndarray,
    e_pol: np.ndarray,
    *,
    return_a: bool = True,
    count_min_share: float | None = None,
) -> BatchResult:
    """The `BatchResult` of a stack of state matrices assembled elsewhere (one per design,
    e.g. each rebuilt at its own equilibrium), as `BatchEvaluator.evaluate` gives it.

    Parameters
    ----------
    a_all : ndarray, shape (batch, m, m)
    structural : ndarray, shape (batch, m)
        Each design's structural right null vector.
    ok : ndarray of bool, shape (batch,)
        The designs that have an equilibrium (the others' rows are ignored and come back NaN).
    e_pol : ndarray of complex, shape (batch, n)
        The equilibrium droop voltages (V): the polar states' reference.
    """
    u = householder(np.asarray(structural, float))
    asm = _Assembled.deflating(np.asarray(a_all, float), u, np.asarray(ok, bool), e_pol)
    return _spectrum(asm, return_a, count_min_share)
