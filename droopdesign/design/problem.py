"""A design problem: variables z ∈ [0, 1]^d ↦ gains ↦ A ↦ counted modes ↦ objective.

Variables are normalized log-gains: u = exp(log lo + z·(log hi − log lo)) for each free
design variable (see `droopdesign.config.design.GainSpec`), so every method searches the same
unit box and bounds and specifications hold by construction. A is affine in the coefficients
c = [1, wf_i, kp_i·wf_i, kv'_i·wf_i] at the gain-independent operating point of ``dispatch``
mode, at the fidelity level the design names (``quasi_static``, ``dynamic_network`` or
``dynamic_network_epll``, whose E-PLL gains are fixed numbers); its eigen-decomposition gives
the modes, their participation in the polar states (ω, angle, |E|) and, for gradients, the
analytic eigenvalue sensitivities ∂λ/∂c = wᴴ·B_c·v (w, v the left and right eigenvectors,
wᴴv = 1).

A mode *counts* when the droop and voltage states carry at least ``min_share`` (s) of its
participation; the structural zero mode (found by its eigenvector) never counts, and the modes
carried by the network states or (``dynamic_network_epll``) the E-PLL measurement states are
reported, not optimized. A hard threshold would let an optimizer "improve" a design by pushing
a poorly damped mode's share just below s, so the objective sees every mode through a
continuous guard band: a mode with share σ_k enters as ζ_k + ρ_k (and −Re λ_k/100 + ρ_k),
ρ_k = clip((s/2 − σ_k)/(s/4), 0, 1), i.e. fully at σ_k ≥ s/2, not at all below s/4. The
objective is therefore continuous, a lower bound on the margin over the counted modes (which is
what a design run reports and checks), and a mode can leave it only by becoming a clear network
or measurement mode (share under s/4), not by slipping just under the threshold.

Cases (``droop`` mode, ``[design]`` scenarios; `droopdesign.design.scenarios`): the problem
holds the nominal system and every scenario, each with its own batched evaluator, which in
``droop`` mode re-solves every design's equilibrium (it moves with kp, kv and the loads). The
objective is the worst case: the guarded margins above, minimized over the cases; the smooth
pieces are every case's slots one after the other, their ∂λ/∂z from the analytic
sensitivities at each case's own equilibrium, whose motion enters by the implicit-function
theorem (`droopdesign.analysis.sensitivity`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial

import numpy as np
import scipy.linalg
import scipy.optimize

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.analysis import BatchEvaluator, damping_ratio
from droopdesign.analysis.modes import polar_transform
from droopdesign.analysis.sensitivity import affine_row_blocks, modal_gain_products
from droopdesign.config import Config
from droopdesign.config.design import PARETO_SENSE, DesignSpec
from droopdesign.design.coupled import coupled_eigen_gradients
from droopdesign.design.guard import coefficient_jacobian, guard_gradient, guard_gradient_fd
from droopdesign.design.nonaffine import impedance_variables
from droopdesign.design.objectives import (
    DECAY_SCALE,
    MAX_SLOTS,
    Objective,
    Slots,
    objective,
    region_scale,
)
from droopdesign.design.scenarios import Case, build_cases
from droopdesign.errors import ConfigError, InputError
from droopdesign.model import DroopSystem, system_from_config
from droopdesign.model.levels import build_level

__all__ = ["DECAY_SCALE", "MAX_SLOTS", "DesignProblem", "Evaluation", "Variables", "region_scale"]


@dataclass(frozen=True)
class Variables:
    """The map between the unit box z ∈ [0, 1]^d and the gains (batch, n) of every inverter.

    Attributes
    ----------
    names : tuple of str
        One per variable, e.g. ``wf[DG1]`` or ``kp``.
    units : tuple of str
    log_lo, log_hi : ndarray, shape (d,)
        Natural-log bounds of the variables (in their units, see `GainSpec`).
    fixed : ndarray, shape (3, n)
        kp, kv, wf of the gains that are not variables (NaN where a variable).
    index : ndarray of int, shape (3, n)
        The variable that sets gain g of inverter i (−1 where fixed).
    ratio : ndarray, shape (3, n)
        gain = ratio · u.
    """

    names: tuple[str, ...]
    units: tuple[str, ...]
    log_lo: np.ndarray
    log_hi: np.ndarray
    fixed: np.ndarray
    index: np.ndarray
    ratio: np.ndarray

    @classmethod
    def from_spec(cls, spec: DesignSpec, inverter_names: tuple[str, ...]) -> Variables:
        """Build the variables of `spec` for inverters `inverter_names`."""
        n = len(inverter_names)
        names, units, lo, hi = [], [], [], []
        fixed = np.full((3, n), np.nan)
        index = np.full((3, n), -1)
        ratio = np.ones((3, n))
        for g, gs in enumerate(spec.gains):
            ratio[g] = gs.ratio
            if gs.fixed:
                fixed[g] = np.asarray(gs.ratio) * np.broadcast_to(gs.lo, (n,))
                continue
            label = gs.key.removeprefix("design.")
            if gs.per_inverter:
                for i in range(n):
                    index[g, i] = len(names)
                    names.append(f"{label}[{inverter_names[i]}]")
                    units.append(gs.unit)
                    lo.append(gs.lo[i])
                    hi.append(gs.hi[i])
            else:
                index[g, :] = len(names)
                names.append(label)
                units.append(gs.unit)
                lo.append(gs.lo[0])
                hi.append(gs.hi[0])
        return cls(
            names=tuple(names),
            units=tuple(units),
            log_lo=frozen(np.log(lo), float),
            log_hi=frozen(np.log(hi), float),
            fixed=frozen(fixed),
            index=frozen(index),
            ratio=frozen(ratio),
        )

    @property
    def d(self) -> int:
        """Number of variables."""
        return len(self.names)

    def values(self, z: np.ndarray) -> np.ndarray:
        """Variable values u (their units) at z, shape like z."""
        z = np.asarray(z, float)
        return np.exp(self.log_lo + z * (self.log_hi - self.log_lo))

    def gains(self, z: np.ndarray) -> np.ndarray:
        """Gains (3, batch, n): kp (rad/s per W), kv (V per var), wf (rad/s) at z (batch, d)."""
        z = np.atleast_2d(np.asarray(z, float))
        u = self.values(z)
        k, batch, n = self.fixed.shape[0], z.shape[0], self.fixed.shape[1]
        out = np.empty((k, batch, n))
        for g in range(k):
            idx = self.index[g]
            free = idx >= 0
            out[g][:, ~free] = self.fixed[g][~free]
            if free.any():
                out[g][:, free] = self.ratio[g][free] * u[:, idx[free]]
        return out

    def gain_jacobian(self, z: np.ndarray) -> np.ndarray:
        """∂gain/∂z (3, n, d) at one point z (d,)."""
        g = self.gains(z[None])[:, 0]
        span = self.log_hi - self.log_lo
        jac = np.zeros((g.shape[0], g.shape[1], self.d))
        for k in range(g.shape[0]):
            for i, j in enumerate(self.index[k]):
                if j >= 0:
                    jac[k, i, j] = g[k, i] * span[j]
        return jac

    def z_of(self, kp: np.ndarray, kv: np.ndarray, wf: np.ndarray) -> np.ndarray:
        """The point z (d,) nearest to the per-inverter gains (clipped to the box)."""
        gains = (np.asarray(kp, float), np.asarray(kv, float), np.asarray(wf, float))
        z = np.zeros(self.d)
        count = np.zeros(self.d)
        for g in range(3):
            for i, j in enumerate(self.index[g]):
                if j >= 0:
                    u = gains[g][i] / self.ratio[g, i]
                    span = self.log_hi[j] - self.log_lo[j]
                    z[j] += (np.log(u) - self.log_lo[j]) / span if span > 0 else 0.0
                    count[j] += 1
        return np.clip(z / np.maximum(count, 1), 0.0, 1.0)


@dataclass(frozen=True)
class Evaluation:
    """Eigen-analysis and objective of a batch of designs.

    Attributes
    ----------
    z : ndarray, shape (batch, d)
    gains : ndarray, shape (3, batch, n)
        kp (rad/s per W), kv (V per var), wf (rad/s).
    eigenvalues : ndarray of complex, shape (batch, m)
    counted : ndarray of bool, shape (batch, m)
        The modes the objective counts (droop/voltage participation ≥ min_share).
    structural : ndarray of bool, shape (batch, m)
    min_damping : ndarray, shape (batch,)
        Minimum damping ratio over the counted modes.
    decay_rate : ndarray, shape (batch,)
        −max Re λ over the counted modes (1/s).
    loss : ndarray, shape (batch,)
        The objective as a loss (smaller is better): −min ζ (``max_damping``),
        −decay/DECAY_SCALE (``max_decay``), squared distance to the config's design in z
        (``region``), relative squared distance to the targets (``place``), −first Pareto
        figure (``pareto``).
    violation : ndarray, shape (batch,)
        ``region``: max(0, max(Re λ + σ_min)/DECAY_SCALE, max(ζ_min − ζ)); 0 otherwise.
    pareto : ndarray, shape (batch, 2)
        The two Pareto figures, as losses (negated where maximized).
    case_margins : ndarray, shape (batch, cases, 2) or None
        Problems with cases (``droop`` mode or scenarios, `DesignProblem.cases`): the min
        damping and decay rate (1/s) over the counted modes of every case (NaN where a case
        has no equilibrium or no counted mode); `eigenvalues`, `counted` and `structural`
        are the nominal case's, `min_damping`, `decay_rate` and `loss` the worst case's.
    """

    z: np.ndarray
    gains: np.ndarray
    eigenvalues: np.ndarray
    counted: np.ndarray
    structural: np.ndarray
    min_damping: np.ndarray
    decay_rate: np.ndarray
    loss: np.ndarray
    violation: np.ndarray
    pareto: np.ndarray
    case_margins: np.ndarray | None = None

    @property
    def feasible(self) -> np.ndarray:
        """Designs meeting every constraint of the objective (tolerance 1e-6)."""
        return np.isfinite(self.loss) & (self.violation <= 1e-6)


@dataclass(frozen=True)
class DesignProblem:
    """One design problem at one fidelity level (over its `cases` when it has them).

    Build it with `design_problem`. Pure: every method is a function of z.

    Attributes
    ----------
    config : Config
        The config the problem was built from (its gains are the start).
    spec : DesignSpec
    variables : Variables
    system : DroopSystem
        At the design's level (for ``dynamic_network`` and ``dynamic_network_epll``: the
        network at the equilibrium ω).
    evaluator : BatchEvaluator
        Holds the affine basis of A at the level.
    state_names : tuple of str
    transform : ndarray, shape (m, m)
        Cartesian → polar states (ω, angle, |E| per inverter; network and E-PLL measurement
        states unchanged).
    droop_states : ndarray of bool, shape (m,)
        The inverter (droop and voltage) states: the first 3n, or the model's own
        (`participation_frame`: the E-PLL-filter model's angles). The network states and, at
        ``dynamic_network_epll``, the E-PLL states (``epll:…``, labelled ``measurement`` by
        `droopdesign.analysis.modes`) are not, so the modes they dominate are not counted.
    structural : ndarray, shape (m,)
        The structural right null vector.
    z_nominal : ndarray, shape (d,)
        The config's gains in the box (clipped): the start and the ``region`` reference.
    cases : tuple of Case
        Empty for a ``dispatch``-mode design without scenarios (A affine in the gains, the
        fields above). Otherwise the nominal system and every scenario
        (`droopdesign.design.scenarios`), each evaluated by its own batched evaluator (in
        ``droop`` mode every design's equilibrium re-solved); the objective is the worst case.
    sigma_ref, zeta_ref : float
        ``max_region``: the shape of the D-region (decay rate 1/s, damping ratio), scaled by
        the objective: ``sigma_min`` / ``zeta_min`` when given, else the config's gains'
        margins over the counted modes.
    finite_difference_guard : bool
        The previous gradient code path, for benchmarks and tests: the guard band's gradient
        by forward differences (d extra eigen-decompositions) instead of analytically, and
        the eigenvalue sensitivities from the full products W·B_j·V (3n·m³) instead of the
        inverter row blocks (9n·m²).
    transform_inv : ndarray, shape (m, m) or None
        T⁻¹, once per problem (None: computed where needed).
    row_blocks : ndarray, shape (3, n, 3, m) or None
        The inverter rows of the gain terms of the affine basis
        (`droopdesign.analysis.sensitivity.affine_row_blocks`), where the basis is affine in
        the standard coefficients and its gain terms live on those rows only (checked once,
        `_row_blocks`); None otherwise.
    frame_blocks : ndarray, shape (2, n, 3, 3) or None
        The diagonal 3×3 blocks of T and of T⁻¹ where T is block-diagonal on the first 3n
        states and the identity on the others (the polar map, `_frame_blocks`); None otherwise.
    slot_count : int
        K, the number of slots of each set (`slots`): the least-damped modes that enter the
        smooth forms (MAX_SLOTS unless a method asks for more).
    """

    config: Config
    spec: DesignSpec
    variables: Variables
    system: DroopSystem
    evaluator: BatchEvaluator
    state_names: tuple[str, ...]
    transform: np.ndarray
    droop_states: np.ndarray
    structural: np.ndarray
    z_nominal: np.ndarray
    cases: tuple[Case, ...] = ()
    sigma_ref: float = 1.0
    zeta_ref: float = 1.0
    finite_difference_guard: bool = False
    transform_inv: np.ndarray | None = None
    row_blocks: np.ndarray | None = None
    slot_count: int = MAX_SLOTS
    frame_blocks: np.ndarray | None = None

    @property
    def level(self) -> str:
        """The fidelity level."""
        return self.spec.fidelity

    @property
    def objective(self) -> Objective:
        """The objective (`droopdesign.design.objectives`)."""
        return objective(self.spec.objective)

    @property
    def d(self) -> int:
        """Number of variables."""
        return self.variables.d

    @property
    def m(self) -> int:
        """Number of states."""
        return self.transform.shape[0]

    # -- the modes ---------------------------------------------------------------------------
    def state_matrices(self, z: np.ndarray) -> np.ndarray:
        """A (batch, m, m) at z (batch, d): A0 plus the gain terms on the inverter rows
        (`row_blocks`, 9n·m per design instead of the basis product's 3n·m²), or the
        affine basis' own product where the basis has no such rows."""
        kp, kv, wf = self.variables.gains(z)
        aff = self.evaluator.affine
        kv_ll = kv / self.system.basis_scale
        if self.row_blocks is None:
            return aff.evaluate(kp, kv_ll, wf)
        blocks = self.row_blocks  # (3, n, 3, m)
        n, m = blocks.shape[1], blocks.shape[-1]
        coef = np.stack([wf, kp * wf, kv_ll * wf], axis=1)  # (batch, term, inverter)
        rows = np.einsum("bti,tiam->biam", coef, blocks, optimize=True)
        a = np.repeat(np.asarray(aff.basis[0])[None], coef.shape[0], axis=0)
        a[:, : 3 * n] += rows.reshape(-1, 3 * n, m)
        return a

    @property
    def all_droop(self) -> bool:
        """Every state is a droop or voltage state (``quasi_static``): every share is 1, so
        no mode is outside the count and the guard band is always empty."""
        return bool(np.all(self.droop_states))

    def _decompose(self, a: np.ndarray, left: bool = True) -> tuple[np.ndarray, ...]:
        """(λ, V, W, counted, structural, ρ) of a batch A (batch, m, m); W = V⁻¹ (rows: left
        eigenvectors, w_k·v_k = 1), None where `left` is False and the shares need none
        (`all_droop`: every share 1)."""
        lam, v = np.linalg.eig(a)
        w = np.linalg.inv(v) if left or not self.all_droop else None
        if self.all_droop:
            share = np.ones(lam.shape)
        else:
            vp, wp = self._polar(v, w)
            part = np.abs(np.swapaxes(wp, -1, -2) * vp)  # (batch, state, mode)
            part /= part.sum(axis=-2, keepdims=True)
            share = part[:, self.droop_states, :].sum(axis=-2)  # (batch, mode)
        v0 = self.structural / np.linalg.norm(self.structural)
        align = np.abs(np.einsum("bsm,s->bm", v.conj(), v0)) / np.linalg.norm(v, axis=-2)
        structural = np.zeros(lam.shape, bool)
        np.put_along_axis(structural, np.argmax(align, axis=-1)[:, None], True, axis=-1)
        counted, guard = self._count(share, structural)
        return lam, v, w, counted, structural, guard

    def _polar(self, v: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T·V, W·T⁻¹) of a batch: block by block on the first 3n states where T is the
        polar map there and the identity elsewhere (`frame_blocks`: 9n·m per matrix against
        m³), else the dense products."""
        if self.frame_blocks is None:
            t = self.transform
            t_inv = self.transform_inv if self.transform_inv is not None else np.linalg.inv(t)
            return t @ v, w @ t_inv
        blocks, inv_blocks = self.frame_blocks
        n, m = blocks.shape[0], v.shape[-1]
        k = 3 * n
        vp, wp = v.copy(), w.copy()
        head = v[..., :k, :].reshape(*v.shape[:-2], n, 3, m)
        vp[..., :k, :] = np.einsum("iab,...ibm->...iam", blocks, head).reshape(*v.shape[:-2], k, m)
        left = w[..., :, :k].reshape(*w.shape[:-1], n, 3)
        wp[..., :, :k] = np.einsum("...jia,iab->...jib", left, inv_blocks).reshape(*w.shape[:-1], k)
        return vp, wp

    def _count(self, share: np.ndarray, structural: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(counted, ρ) of the modes from their shares: the count threshold and guard band."""
        s = self.spec.min_share
        counted = (share >= s) & ~structural
        guard = np.clip((0.5 * s - share) / (0.25 * s), 0.0, 1.0)
        guard[structural] = np.inf
        return counted, guard

    def _modes(self, a: np.ndarray, single: bool = False) -> tuple[np.ndarray, ...]:
        """(λ, counted, structural, ρ) of a batch A: `_decompose` without the vectors where
        none are needed (`all_droop`: the structural mode is then the eigenvalue nearest 0,
        A·v0 = 0 for every design; designs where a second eigenvalue is as near 0 (within
        1e-8 of the largest |λ|), so that only the eigenvector tells them apart, are
        decomposed with vectors). `single`: there, the eigenvalues in single precision."""
        if not self.all_droop:
            lam, _, _, counted, structural, guard = self._decompose(a)
            return lam, counted, structural, guard
        lam = _single_eigvals(a) if single else np.linalg.eigvals(a)
        mag = np.sort(np.abs(lam), axis=-1)
        ambiguous = mag[:, 1] <= 1e-8 * mag[:, -1]
        structural = np.zeros(lam.shape, bool)
        np.put_along_axis(structural, np.argmin(np.abs(lam), axis=-1)[:, None], True, axis=-1)
        if ambiguous.any():
            lam_v, _, _, _, structural_v, _ = self._decompose(a[ambiguous], left=False)
            lam[ambiguous], structural[ambiguous] = lam_v, structural_v
        counted, guard = self._count(np.ones(lam.shape), structural)
        return lam, counted, structural, guard

    def evaluate(self, z: np.ndarray, *, screen: bool = False) -> Evaluation:
        """Evaluate a batch of designs z (batch, d) (or one, (d,)).

        `screen`: the evaluation only ranks candidate starts (a Latin hypercube screened in
        one batch): where no vectors are needed (`all_droop`, no cases) the eigenvalues come
        from LAPACK in single precision (sgeev, 0.6× the time of the double at 300 states;
        ζ within about 1e-6 of the double's on the 100-inverter benchmark). A start's own
        loss, and every result, is evaluated in double precision.
        """
        z = np.atleast_2d(np.asarray(z, float))
        if self.cases:
            return self._evaluate_cases(z)
        gains = self.variables.gains(z)
        lam, counted, structural, guard = self._modes(self.state_matrices(z), single=screen)
        min_damping, decay, zeta_g, decay_g, none = _margins(lam, counted, structural, guard)
        loss, violation, pareto = self._objective(
            z, gains, zeta_g, decay_g, none, lambda b: self._placement(lam[b], counted[b])[0]
        )
        return Evaluation(
            z=frozen(z),
            gains=frozen(gains),
            eigenvalues=frozen(lam),
            counted=frozen(counted),
            structural=frozen(structural),
            min_damping=frozen(min_damping),
            decay_rate=frozen(decay),
            loss=frozen(loss),
            violation=frozen(violation),
            pareto=frozen(pareto),
        )

    def _objective(
        self,
        z: np.ndarray,
        gains: np.ndarray,
        zeta_g: np.ndarray,
        decay_g: np.ndarray,
        none: np.ndarray,
        placement: Callable[[int], float],
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The loss, the constraint violation and the Pareto figures of a batch from its guarded
        least damping `zeta_g` and decay rate `decay_g` (in units of `DECAY_SCALE`);
        `placement(b)` is design b's placement loss (``place`` only)."""
        # the Pareto figures use the guarded margins too (continuous, not gamed by the threshold)
        pareto = self._pareto(gains, zeta_g, decay_g * DECAY_SCALE)
        if self.objective.info.form == names.PARETO_FORM:
            loss, violation = pareto[:, 0], np.zeros(z.shape[0])
        else:
            loss, violation = self.objective.loss(self, z, zeta_g, decay_g, none, placement)
        return np.where(np.isfinite(loss), loss, np.inf), violation, pareto

    def _pareto(self, gains: np.ndarray, zeta: np.ndarray, decay: np.ndarray) -> np.ndarray:
        figures = {
            "min_damping": zeta,
            "decay_rate": decay / DECAY_SCALE,
            "kp": gains[0].mean(axis=1),
            "kv": gains[1].mean(axis=1),
            "wf": gains[2].mean(axis=1),
        }
        cols = [-PARETO_SENSE[k] * figures[k] for k in self.spec.pareto]
        out = np.stack(cols, axis=1)
        return np.where(np.isfinite(out), out, np.inf)

    def _placement(self, lam: np.ndarray, counted: np.ndarray) -> tuple[float, np.ndarray]:
        """(loss, assigned mode index per target) for one design."""
        idx = np.flatnonzero(counted & (lam.imag >= 0))
        targets = np.asarray(self.spec.targets)
        if idx.size < targets.size:
            return np.inf, np.full(targets.size, -1)
        cost = np.abs(lam[idx][None, :] - targets[:, None]) ** 2 / np.abs(targets)[:, None] ** 2
        rows, cols = scipy.optimize.linear_sum_assignment(cost)
        assigned = np.full(targets.size, -1)
        assigned[rows] = idx[cols]
        return float(cost[rows, cols].sum()), assigned

    # -- smooth pieces with analytic gradients (for ipopt and local polish) -------------------
    def eigen_gradients(
        self,
        z: np.ndarray,
        select: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(λ (m,), counted (m,), ∂λ/∂z (m, d), guard ρ (m,), ∂ρ/∂z (m, d)) at one design z (d,).

        ∂λ_k/∂c_j = w_k·B_j·v_k from the affine basis B, chained through c(gains) and gains(z).
        ∂ρ/∂z (nonzero only for modes inside the guard band) analytic, from the eigenvector
        derivatives (`droopdesign.design.guard`), or by forward differences where
        `finite_difference_guard` is set (the previous code path). `select`: (λ, ρ) ↦ the modes
        whose ∂λ/∂z and ∂ρ/∂z are needed (the rows of the others are 0; `slots` asks for its
        candidates, `_slot_candidates`); where the shares need no left vectors (`all_droop`)
        only those modes' left vectors are computed, by one LU of V.
        """
        z = np.asarray(z, float)
        if hasattr(self.evaluator.affine, "gain_derivatives"):  # not the standard basis
            return coupled_eigen_gradients(self, z)
        fd = self.finite_difference_guard
        a = self.state_matrices(z[None])
        subset = select is not None and not fd
        lam, v, w, counted, _, guard = (
            x if x is None else x[0] for x in self._decompose(a, left=not subset)
        )
        rows = np.asarray(select(lam, guard), int) if subset else np.arange(lam.size)
        w_rows = _left_rows(v, rows) if w is None else w[rows]
        basis = np.asarray(self.evaluator.affine.basis)  # (1 + 3n, m, m)
        kp, kv, wf = self.variables.gains(z[None])[:, 0]
        c = self.system.basis_scale
        n = kp.size
        blocks = self.row_blocks if self.row_blocks is not None else affine_row_blocks(basis, n)
        if fd:  # the previous path: full products W·B_j·V
            s = np.einsum("km,jmn,nk->kj", w, basis[1:], v, optimize=True)
        else:  # (modes, 3n): w_k·B_j·v_k, gain terms
            s = modal_gain_products(blocks, w_rows, v[:, rows])
        s_w, s_p, s_v = s[:, :n], s[:, n : 2 * n], s[:, 2 * n :]
        d_kp = s_p * wf
        d_kv = s_v * wf / c
        d_wf = s_w + s_p * kp + s_v * kv / c
        jac = self.variables.gain_jacobian(z)  # (3, n, d)
        dlam = np.zeros((lam.size, self.d), complex)
        dlam[rows] = d_kp @ jac[0] + d_kv @ jac[1] + d_wf @ jac[2]
        if fd:
            dguard = guard_gradient_fd(z, lam, guard, self._guard_at)
        elif self.all_droop:  # every share 1: the band is empty
            dguard = np.zeros((lam.size, self.d))
        else:
            dguard = guard_gradient(
                lam,
                v,
                w,
                guard,
                min_share=self.spec.min_share,
                transform=self.transform,
                droop_states=self.droop_states,
                blocks=blocks,
                dcoef=coefficient_jacobian(kp, kv, wf, c, jac),
                transform_inv=self.transform_inv,
                modes=rows if subset else None,
            )
        return lam, counted, dlam, guard, dguard

    def _guard_at(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(λ, ρ) of a batch z (batch, d), for the finite-difference guard gradient."""
        lam, _, _, _, _, guard = self._decompose(self.state_matrices(z))
        return lam, guard

    def slots(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Smooth pieces of the objective at one design, with their Jacobian (K, d).

        ``max_damping``: ζ_k + ρ_k of the K = `slot_count` lowest modes (upper half-plane, guard
        band ρ, see the module docstring), ascending, always K rows (see `fixed_rows`); ``max_decay``: −Re λ_k / DECAY_SCALE + ρ_k;
        ``region``: both sets (minus σ_min/DECAY_SCALE, ζ_min); ``place``: the placement loss
        (K = 1). A max-min of smooth pieces: an epigraph constraint per slot makes it smooth
        for a gradient method.
        """
        if self.cases:
            return self._case_slots(z)
        select = None
        if self.objective.info.form != names.SCALAR_FORM:  # the placement reads every mode
            select = partial(_slot_candidates, count=self.slot_count)
        return self.slot_rows(*self.eigen_gradients(z, select))

    def slot_rows(
        self,
        lam: np.ndarray,
        counted: np.ndarray,
        dlam: np.ndarray,
        guard: np.ndarray,
        dguard: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """`slots` of one system's modes (the `eigen_gradients` tuple)."""
        spec = self.spec
        if self.objective.info.targets:
            loss, assigned = self._placement(lam, counted)
            if not np.isfinite(loss):
                return np.array([1e3]), np.zeros((1, self.d))
            t = np.asarray(spec.targets)
            diff = lam[assigned] - t
            grad = 2 * (diff.conj()[:, None] * dlam[assigned]).real / np.abs(t)[:, None] ** 2
            return np.array([loss]), grad.sum(axis=0)[None]
        sel = _slot_modes(lam, guard)
        x, y = lam.real[sel], lam.imag[sel]
        mag = np.abs(lam[sel])
        rho, drho = guard[sel], dguard[sel]
        zeta = -x / mag + rho
        dzeta = (
            (-(y**2) / mag**3)[:, None] * dlam[sel].real
            + (x * y / mag**3)[:, None] * dlam[sel].imag
            + drho
        )
        decay = -x / DECAY_SCALE + rho
        ddecay = -dlam[sel].real / DECAY_SCALE + drho
        pieces = Slots(zeta, dzeta, decay, ddecay, self.d, self.slot_count)
        return self.objective.slots(self, pieces)

    # -- cases: droop mode and scenarios (the worst case over the nominal system and each) ----
    def _case_modes(self, case: Case, gains: np.ndarray) -> dict[str, np.ndarray]:
        """One case's modes and guarded margins for a batch of gains (3, batch, n)."""
        lam, share, ok = case.modes(gains, self.spec.min_share)
        s = self.spec.min_share
        structural = np.zeros(lam.shape, bool)
        structural[:, 0] = True
        with np.errstate(invalid="ignore"):
            counted = (share >= s) & ~structural
            guard = np.clip((0.5 * s - share) / (0.25 * s), 0.0, 1.0)
        guard[structural | ~np.isfinite(guard)] = np.inf
        min_damping, decay, zeta_g, decay_g, none = _margins(lam, counted, structural, guard)
        none = none | ~ok
        min_damping[none] = np.nan
        decay[none] = np.nan
        zeta_g[~ok] = -np.inf
        decay_g[~ok] = -np.inf
        return {
            "lam": lam, "counted": counted, "structural": structural, "guard": guard,
            "min_damping": min_damping, "decay": decay, "zeta_g": zeta_g, "decay_g": decay_g,
            "none": none, "ok": ok,
        }  # fmt: skip

    def _evaluate_cases(self, z: np.ndarray) -> Evaluation:
        """`evaluate` over the cases: every margin the worst over them."""
        gains = self.variables.gains(z)
        per = [self._case_modes(c, gains) for c in self.cases]
        nom = per[0]
        zeta_g = np.min([p["zeta_g"] for p in per], axis=0)
        decay_g = np.min([p["decay_g"] for p in per], axis=0)
        none = np.any([p["none"] for p in per], axis=0)
        margins = np.stack([np.stack([p["min_damping"], p["decay"]], axis=1) for p in per], axis=1)
        with np.errstate(invalid="ignore"):
            min_damping = np.where(none, np.nan, margins[:, :, 0].min(axis=1))
            decay = np.where(none, np.nan, margins[:, :, 1].min(axis=1))
        loss, violation, pareto = self._objective(
            z,
            gains,
            zeta_g,
            decay_g,
            none,
            lambda b: self._placement(nom["lam"][b], nom["counted"][b])[0],
        )
        return Evaluation(
            z=frozen(z),
            gains=frozen(gains),
            eigenvalues=frozen(nom["lam"]),
            counted=frozen(nom["counted"]),
            structural=frozen(nom["structural"]),
            min_damping=frozen(min_damping),
            decay_rate=frozen(decay),
            loss=frozen(loss),
            violation=frozen(violation),
            pareto=frozen(pareto),
            case_margins=frozen(margins),
        )

    def case_gradients(
        self, case: Case, z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """`eigen_gradients` of one case at one design z (d,); None where it has no
        equilibrium. λ, the counted modes and the guard come from the batched evaluator (the
        equilibrium re-solved), ∂λ/∂z from the case's sensitivities at the design
        (`Case.sensitivities`, matched to λ by nearest eigenvalue) chained through gains(z),
        ∂ρ/∂z by forward differences as in `eigen_gradients`."""
        z = np.asarray(z, float)
        gains = self.variables.gains(z[None, :])
        cm = self._case_modes(case, gains)
        if not cm["ok"][0]:
            return None
        lam, guard = cm["lam"][0], cm["guard"][0]
        band = np.flatnonzero((guard > 0) & (guard < 1))
        try:
            lam_s, sens = case.sensitivities(gains[:, 0], self.level)
        except InputError:
            return None
        match = np.argmin(np.abs(lam_s[None, :] - lam[:, None]), axis=1)
        jac = self.variables.gain_jacobian(z)[:, case.columns, :]  # (3, n_case, d)
        dlam = np.einsum("kig,gid->kd", sens[match], jac)
        dguard = np.zeros((lam.size, self.d))
        if band.size:
            h = 1e-6
            step = np.where(z + h <= 1.0, h, -h)
            ph = self._case_modes(case, self.variables.gains(z[None, :] + np.diag(step)))
            for k in band:
                for j in range(self.d):
                    near = int(np.argmin(np.abs(ph["lam"][j] - lam[k])))
                    dguard[k, j] = (ph["guard"][j, near] - guard[k]) / step[j]
        return lam, cm["counted"][0], dlam, guard, dguard

    def _case_slots(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`slots` over the cases: each case's rows, one after the other (the nominal case's
        alone for ``place``); a case without an equilibrium at z gives rows of −1."""
        cases = self.cases[:1] if self.objective.info.nominal_only else self.cases
        vals, jacs = [], []
        for case in cases:
            g = self.case_gradients(case, z)
            if g is None:
                v, j = self.objective.no_equilibrium_rows(self, self.d, self.slot_count)
            else:
                v, j = self.slot_rows(*g)
            vals.append(v)
            jacs.append(j)
        return np.concatenate(vals), np.concatenate(jacs)


def _margins(
    lam: np.ndarray, counted: np.ndarray, structural: np.ndarray, guard: np.ndarray
) -> tuple[np.ndarray, ...]:
    """A batch's least damping and decay rate (1/s) over the counted modes (NaN where none
    counts), the guarded margins over every non-structural mode (each mode's damping or decay
    rate in units of `DECAY_SCALE`, plus its `guard`, which lifts modes below the counting
    threshold out of the minimum), and the mask of designs where no mode counts."""
    with np.errstate(invalid="ignore"):
        zeta = np.where(counted, damping_ratio(lam), np.inf)
        min_damping = np.min(zeta, axis=1)
        decay = -np.max(np.where(counted, lam.real, -np.inf), axis=1)
        zeta_g = np.min(damping_ratio(np.where(structural, -1.0, lam)) + guard, axis=1)
        decay_g = np.min(-lam.real / DECAY_SCALE + guard, axis=1)
    none = ~counted.any(axis=1)
    min_damping[none] = np.nan
    decay[none] = np.nan
    return min_damping, decay, zeta_g, decay_g, none


def _slot_modes(lam: np.ndarray, guard: np.ndarray) -> np.ndarray:
    """The modes a design's slots are taken from: outside the guard (ρ < 1, not the
    structural mode), in the upper half-plane (all of them where none is)."""
    live = np.isfinite(guard) & (guard < 1.0)
    sel = np.flatnonzero(live & (lam.imag >= -1e-9 * np.abs(lam)))
    return sel if sel.size else np.flatnonzero(live)


def _slot_candidates(lam: np.ndarray, guard: np.ndarray, count: int) -> np.ndarray:
    """The modes any of the `count` slots of `slot_rows` can take (whatever the objective):
    the count + 4 lowest guarded damping ratios and decay rates of `_slot_modes` (4 spare
    against ties ordered otherwise after a shift or scale)."""
    sel = _slot_modes(lam, guard)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = -lam.real[sel] / np.abs(lam[sel]) + guard[sel]
    decay = -lam.real[sel] / DECAY_SCALE + guard[sel]
    k = count + 4
    return np.union1d(sel[np.argsort(zeta)[:k]], sel[np.argsort(decay)[:k]])


def _left_rows(right: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Rows `rows` of V⁻¹ (the left eigenvectors w_k, w_k·v_k = 1), (len(rows), m), from one
    LU of V instead of the whole inverse."""
    lu = scipy.linalg.lu_factor(right, check_finite=False)
    unit = np.zeros((right.shape[0], rows.size), right.dtype)
    unit[rows, np.arange(rows.size)] = 1.0
    return scipy.linalg.lu_solve(lu, unit, trans=1, check_finite=False).T


def design_problem(config: Config) -> DesignProblem:
    """The design problem of a config with a ``[design]`` table.

    Raises
    ------
    ConfigError
        No ``[design]`` table, or a mode the design cannot handle yet.
    """
    spec = config.design
    if spec is None:
        raise ConfigError("design", "required table [design] is missing", config.source)
    if not names.fixed_equilibrium(config.operating_point.mode) or spec.scenarios or spec.impedance:
        return _cases_problem(config)
    try:
        system = system_from_config(config)
        model = build_level(spec.fidelity, config, system)
        evaluator = BatchEvaluator.prepare(model.system, dynamic=model)  # type: ignore[arg-type]
    except InputError as exc:
        raise exc.with_file(config.source) from None
    return _problem(config, system, model, evaluator, ())


def _problem(
    config: Config, system: DroopSystem, model: object, evaluator: BatchEvaluator, cases: tuple
) -> DesignProblem:
    """The `DesignProblem` of `config` at its level's `model` (the nominal system)."""
    spec = config.design
    n = system.n
    try:
        e = model.op.e  # type: ignore[attr-defined]
        names = model.state_names  # type: ignore[attr-defined]
        structural = model.structural_vector()  # type: ignore[attr-defined]
        level_system = model.system  # type: ignore[attr-defined]
    except InputError as exc:
        raise exc.with_file(config.source) from None
    t, droop = _participation_frame(model, e, len(names), n)
    variables = Variables.from_spec(spec, system.network.inverter_names)
    z_imp = np.zeros(0)
    if spec.impedance:  # Rv, Lv as variables: two more rows (droopdesign.design.nonaffine)
        variables, z_imp = impedance_variables(variables, spec, config)
    g = system.gains
    z0 = variables.z_of(g.kp, g.kv, g.wf)
    z0[z0.size - z_imp.size :] = z_imp
    problem = DesignProblem(
        config=config,
        spec=spec,
        variables=variables,
        system=level_system,
        evaluator=evaluator,
        state_names=tuple(names),
        transform=frozen(t),
        transform_inv=frozen(np.linalg.inv(t)),
        row_blocks=_row_blocks(evaluator, n) if not cases else None,
        frame_blocks=_frame_blocks(t, n),
        droop_states=frozen(droop),
        structural=frozen(structural),
        z_nominal=frozen(z0),
        cases=cases,
    )
    return _with_region_shape(problem) if objective(spec.objective).shaped else problem


def _row_blocks(evaluator: BatchEvaluator, n: int) -> np.ndarray | None:
    """`affine_row_blocks` of the evaluator's affine basis, None where there is none, it is
    not in the standard coefficients (``gain_derivatives``) or a gain term of inverter i
    has a nonzero outside rows 3i..3i+2."""
    aff = evaluator.affine
    if aff is None or hasattr(aff, "gain_derivatives") or not hasattr(aff, "basis"):
        return None
    basis = np.asarray(aff.basis)
    if basis.shape[0] != 1 + 3 * n:
        return None
    blocks = affine_row_blocks(basis, n)
    rest = basis[1:].copy()
    t, i = np.divmod(np.arange(3 * n), n)
    for a in range(3):
        rest[t * n + i, 3 * i + a] = 0.0
    return frozen(blocks) if not rest.any() else None


def _frame_blocks(t: np.ndarray, n: int) -> np.ndarray | None:
    """(T's, T⁻¹'s) diagonal 3×3 blocks (2, n, 3, 3) where T is block-diagonal on the first 3n
    states and the identity on the others, else None."""
    k = 3 * n
    idx = np.arange(n)
    blocks = np.asarray(t)[:k, :k].reshape(n, 3, n, 3)[idx, :, idx, :]  # (n, 3, 3)
    rebuilt = np.eye(t.shape[0])
    rebuilt[:k, :k] = 0.0
    for i in range(n):
        rebuilt[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = blocks[i]
    if not np.array_equal(rebuilt, t):
        return None
    return frozen(np.stack([blocks, np.linalg.inv(blocks)]))


def _participation_frame(
    model: object, e: np.ndarray, m: int, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """(T, droop mask): the model's own (`participation_frame`, e.g. the E-PLL-filter model's
    angle-only droop block), else polar [ω, angle, |E|] on the first 3n states, which count."""
    frame = getattr(model, "participation_frame", None)
    if frame is not None:
        return frame()
    t = np.eye(m)
    t[: 3 * n, : 3 * n] = polar_transform(e)
    droop = np.zeros(m, bool)
    droop[: 3 * n] = True
    return t, droop


def _cases_problem(config: Config) -> DesignProblem:
    """A design with cases (`DesignProblem.cases`): ``droop`` mode, ``[design]`` scenarios or
    the virtual impedance as a variable (every candidate rebuilt, `droopdesign.design.nonaffine`).

    Raises
    ------
    ConfigError
        The ``lmi`` method (it needs a fixed operating point), or a level without a batched
        ``droop``-mode evaluator (`droopdesign.names.LevelInfo.droop_batch`).
    """
    spec = config.design
    if spec.method == "lmi":
        raise ConfigError(
            "design.method",
            "'lmi' needs dispatch mode and no scenarios (a fixed operating point)",
            config.source,
        )
    try:
        cases = build_cases(config, spec.fidelity)
        system = system_from_config(config)
        model = build_level(spec.fidelity, config, system)
    except InputError as exc:
        raise exc.with_file(config.source) from None
    return _problem(config, system, model, cases[0].evaluator, cases)


def with_objective(problem: DesignProblem, objective: str) -> DesignProblem:
    """`problem` posed with another eigenvalue objective (e.g. the surrogate of a time-domain
    design), the D-region's shape set for ``max_region``."""
    posed = replace(problem, spec=replace(problem.spec, objective=objective))
    return _with_region_shape(posed) if posed.objective.shaped else posed


def _with_region_shape(problem: DesignProblem) -> DesignProblem:
    """`problem` with the D-region's shape: ``sigma_min``/``zeta_min`` where given (> 0), else
    the config's gains' margins over the counted modes (raises when they are not positive)."""
    spec = problem.spec
    ev = problem.evaluate(problem.z_nominal)
    sigma = spec.sigma_min if spec.sigma_min > 0 else float(ev.decay_rate[0])
    zeta = spec.zeta_min if spec.zeta_min > 0 else float(ev.min_damping[0])
    if not (sigma > 0 and zeta > 0):
        raise ConfigError(
            "design.objective",
            f"max_region needs a positive shape: the config's gains have decay {sigma:.4g} 1/s"
            f" and damping {zeta:.4g}; give sigma_min and zeta_min",
            problem.config.source,
        )
    return replace(problem, sigma_ref=sigma, zeta_ref=zeta)


def _single_eigvals(a: np.ndarray) -> np.ndarray:
    """The eigenvalues of a batch of real matrices (batch, m, m) by LAPACK's single-precision
    sgeev (scipy; numpy computes a float32 matrix in double), as complex128."""
    from scipy.linalg import eigvals

    a32 = np.asarray(a, np.float32)
    out = np.empty(a.shape[:-1], complex)
    for b in range(a32.shape[0]):
        out[b] = eigvals(a32[b], check_finite=False, overwrite_a=True)
    return out
