"""A level's linear model in the set-points, dx̃/dt = A·x̃ + B·u, y = C·x̃ + D·u, and its step
responses, for one design or a batch of designs.

Inputs u: each inverter's set-points ΔP0 (W) and ΔQ0 (var), in the order P0_1, Q0_1, P0_2, ….
Outputs y: each inverter's measured ΔP (W), ΔQ (var) — the powers its droop law reads —,
Δω (rad/s) and Δ|E| (V, line to line rms), in the order of `OUTPUTS` per inverter. x: the
level's states, deviations from its equilibrium.

Nothing is written twice: A is the level's own; B_f is the derivative of the level's own
nonlinear right-hand side with respect to the set-points (linear in them, so a central
difference is exact to rounding); the rows of ΔP and ΔQ are the level's own linearization of
the measured powers (the droop law's parts of A, `droopdesign.model.components.droop.
droop_linear_parts`: the ``p`` part's Δω row is −∂P/∂x, the ``v`` part's e rows are
−(c, s)·∂Q/∂x); Δω is a state, and Δ|E| = c·Δe_d + s·Δe_q at the equilibrium e = |E|·(c + js).

The droop law's set-point form (``[droop] setpoint``) decides B and D. Under ``filtered`` a
set-point moves only the states' rates: x̃ = x, B = B_f, D = 0. Under ``step`` (the paper's
law, the default) a set-point step also moves the droop states at once, x → x + J·Δu
(`DroopLaw.enter_setpoints`, J its derivative): the continuous states are then x̃ = x − J·u,
with B = A·J + B_f and D = C·J (Δω and |E| jump with the set-point, and the powers with them).

Designs in a batch (`LinearForm`): at an equilibrium that does not move with the gains
(``dispatch`` mode) C is the same for every design and the set-points enter the droop law only
through kp·wf·P0 and kv'·wf·Q0 in the rates and kp·ΔP0, kv'·ΔQ0 in the jump, so B_f's column of
inverter i's P0 is kp_i·wf_i times a fixed column (its Q0's: kv'_i·wf_i times one), and J's
kp_i (kv'_i) times one; A comes from the level's affine basis (`AffineStateMatrix.evaluate`,
the batched evaluator's A).

Step responses (`step_responses`): for set-point steps Δu_e at times t_e, superposed,
y(t) = Σ_{t_e < t} D·Δu_e + C·x̃_e(t − t_e) with x̃_e(τ) = ∫_0^τ e^{A·s} ds·B·Δu_e, evaluated on
the output grid from the eigendecomposition A = V·Λ·V⁻¹: x̃_e(τ) = V·diag(φ(λ, τ))·V⁻¹·B·Δu_e,
φ(λ, τ) = (e^{λτ} − 1)/λ (τ at λ = 0, the structural mode, whose outputs C·v0 vanish: a common
rotation moves no power, frequency or magnitude). On a uniform grid e^{λτ} is the running
product of e^{λΔτ} (one exponential per mode, rounding ~N·1e-16); a conjugate pair of modes is
summed once, as twice its real part. A design whose V is worse conditioned than
`MAX_EIGVEC_COND` is refused (its ``ok`` False, its rows NaN), not approximated.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.sparse

from droopdesign._arrays import frozen
from droopdesign.model.components.droop import droop_law
from droopdesign.model.levels import LevelModel

#: The output quantities per inverter, in the order of the rows of C.
OUTPUTS = ("p_w", "q_var", "omega_rad_s", "e_v")
#: The most condition number of a design's eigenvectors V its step response is computed with
#: (the response's relative error is about cond(V)·1e-16: below 1e-8 here).
MAX_EIGVEC_COND = 1e8
#: |λ|·τ below which φ(λ, τ) is taken as τ·(1 + λτ/2) (its Taylor series to rounding).
SMALL_LAMBDA_TAU = 1e-8
#: |λ|·τ below which φ(λ, τ) is expm1(λτ)/λ itself, not (e^{λτ} − 1)/λ of the running
#: product (whose rounding, relative to e^{λτ}, would be large against a small e^{λτ} − 1).
SLOW_LAMBDA_TAU = 1.0
#: Relative spread of the time steps below which the grid is uniform (`_growth`).
UNIFORM_GRID_RTOL = 1e-9
#: Designs per block of `step_responses` (bounds its memory: a block holds
#: CHUNK·m·N complex numbers).
CHUNK = 4


def _dense(x: Any) -> np.ndarray:
    return np.asarray(x.toarray() if scipy.sparse.issparse(x) else x, float)


def has_droop_layout(model: LevelModel, inverters: Sequence[str]) -> bool:
    """Whether the level's first 3n states are [Δω, e_d, e_q] per inverter and it has the
    droop law's four parts (where they hold the measured powers' linearization): the layout
    B, C, J are taken from (the E-PLL-as-filter level has no Δω and |E| states)."""
    states = tuple(model.state_names[: 3 * len(inverters)])
    want = tuple(f"{i}.{s}" for i in inverters for s in ("omega", "e_d", "e_q"))
    return states == want and len(getattr(model, "parts", ())) == 4


def _interleave(cols: np.ndarray, n: int) -> np.ndarray:
    """The last axis [P0_1..P0_n, Q0_1..Q0_n] reordered to P0_1, Q0_1, P0_2, …"""
    return cols[..., np.ravel(np.column_stack([np.arange(n), n + np.arange(n)]))]


def input_matrix(model: LevelModel) -> np.ndarray:
    """B_f (m, 2n): ∂(dx/dt)/∂(P0_i, Q0_i) of the level's right-hand side at its equilibrium
    (1/s per W and per var on the rates' units), columns P0_1, Q0_1, P0_2, …"""
    op = model.op
    x0 = np.asarray(model.x0, float)
    n = len(op.p0_w)
    scale = float(max(np.max(np.abs(np.asarray(op.p0_w) + 1j * np.asarray(op.q0_var))), 1.0))
    h = 1e-3 * scale
    cols = []
    for key in ("p0_w", "q0_var"):
        base = np.asarray(getattr(op, key), float)
        for i in range(n):
            step = np.zeros(n)
            step[i] = h
            up = replace(model, op=replace(op, **{key: base + step})).rhs(x0)  # type: ignore[type-var]
            down = replace(model, op=replace(op, **{key: base - step})).rhs(x0)  # type: ignore[type-var]
            cols.append((np.asarray(up) - np.asarray(down)) / (2 * h))
    return _interleave(np.column_stack(cols), n)


def jump_matrix(model: LevelModel, setpoint: str) -> np.ndarray:
    """J (m, 2n): the droop states' jump per unit set-point step (columns P0_1, Q0_1, P0_2, …)
    under the set-point form `setpoint` (`DroopLaw.enter_setpoints`, linear in the step)."""
    op = model.op
    x0 = np.asarray(model.x0, float)
    n = len(op.p0_w)
    law = droop_law(model.system, op, setpoint)
    p0, q0 = np.asarray(op.p0_w, float), np.asarray(op.q0_var, float)
    cols = []
    for i in range(n):
        unit = np.zeros(n)
        unit[i] = 1.0
        cols.append(law.enter_setpoints(x0, p0 + unit, q0) - x0)
        cols.append(law.enter_setpoints(x0, p0, q0 + unit) - x0)
    return np.column_stack(cols)


def output_matrix(model: LevelModel) -> np.ndarray:
    """C (4n, m): ΔP (W), ΔQ (var), Δω (rad/s), Δ|E| (V) of every inverter in the level's
    states (rows in the order of `OUTPUTS` per inverter)."""
    x0 = np.asarray(model.x0, float)
    n = len(model.op.p0_w)
    _, _, p_part, v_part = model.parts
    p_part, v_part = _dense(p_part), _dense(v_part)
    c = np.zeros((4 * n, x0.size))
    for i in range(n):
        ed, eq = x0[3 * i + 1], x0[3 * i + 2]
        mag = float(np.hypot(ed, eq))
        cs, sn = ed / mag, eq / mag
        c[4 * i] = -p_part[3 * i]
        c[4 * i + 1] = -(cs * v_part[3 * i + 1] + sn * v_part[3 * i + 2])
        c[4 * i + 2, 3 * i] = 1.0
        c[4 * i + 3, 3 * i + 1], c[4 * i + 3, 3 * i + 2] = cs, sn
    return c


def state_space(model: LevelModel, a: Any, setpoint: str) -> tuple[np.ndarray, ...]:
    """(A, B, C, D) of level `model` (A: its state matrix `a`, dense or sparse) under the
    set-point form `setpoint` (module docstring)."""
    a = _dense(a)
    b, c = input_matrix(model), output_matrix(model)
    jump = jump_matrix(model, setpoint)
    return a, b + a @ jump, c, c @ jump


@dataclass(frozen=True)
class LinearForm:
    """A level's linear model as a function of the gains, at an equilibrium that does not move
    with them (``dispatch`` mode; module docstring).

    Attributes
    ----------
    affine : AffineStateMatrix
        The level's affine basis of A.
    c : ndarray, shape (4n, m)
        C (`output_matrix`).
    b_unit : ndarray, shape (m, 2n)
        B_f per unit kp_i·wf_i (P0_i column) and kv'_i·wf_i (Q0_i column).
    j_unit : ndarray, shape (m, 2n)
        J per unit kp_i (P0_i column) and kv'_i (Q0_i column).
    """

    affine: Any
    c: np.ndarray
    b_unit: np.ndarray
    j_unit: np.ndarray

    def matrices(
        self, kp: np.ndarray, kv_ll: np.ndarray, wf: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A (k, m, m), B (k, m, 2n), D (k, 4n, 2n)) at the gains of shape (k, n): kp (rad/s
        per W), kv_ll (kv / basis scale, V LL rms per var), wf (rad/s)."""
        kp, kv_ll, wf = (np.atleast_2d(np.asarray(g, float)) for g in (kp, kv_ll, wf))
        a = self.affine.evaluate(kp, kv_ll, wf)
        n = kp.shape[-1]
        rate = _interleave(np.concatenate([kp * wf, kv_ll * wf], axis=-1), n)
        gain = _interleave(np.concatenate([kp, kv_ll], axis=-1), n)
        jump = self.j_unit[None] * gain[:, None, :]
        b = self.b_unit[None] * rate[:, None, :] + a @ jump
        return a, b, self.c[None] @ jump


def linear_form(model: LevelModel, setpoint: str) -> LinearForm:
    """The `LinearForm` of level `model` (built in ``dispatch`` mode, droop layout:
    `has_droop_layout`) under the set-point form `setpoint`, from its own B_f and J at its
    gains.

    Raises
    ------
    ValueError
        A gain of the model is 0 (no column to scale).
    """
    g = model.system.gains
    kv_ll = np.asarray(g.kv, float) / model.system.basis_scale
    kp, wf = np.asarray(g.kp, float), np.asarray(g.wf, float)
    n = kp.size
    rate = _interleave(np.concatenate([kp * wf, kv_ll * wf]), n)
    gain = _interleave(np.concatenate([kp, kv_ll]), n)
    if not (np.all(rate != 0) and np.all(gain != 0)):
        raise ValueError("a linear form needs kp, kv and wf nonzero")
    return LinearForm(
        affine=model.affine(),
        c=frozen(output_matrix(model)),
        b_unit=frozen(input_matrix(model) / rate),
        j_unit=frozen(jump_matrix(model, setpoint) / gain),
    )


@dataclass(frozen=True)
class StepResponses:
    """The step responses of a batch of designs on one output grid.

    Attributes
    ----------
    t_s : ndarray, shape (N,)
        The output times (s).
    y : ndarray, shape (k, p, N)
        Every output's deviation from its value before the first event (units of C's rows).
    ok : ndarray of bool, shape (k,)
        The design's eigenvectors are conditioned well enough (`MAX_EIGVEC_COND`); where not,
        its rows of `y` are NaN.
    eigvec_cond : ndarray, shape (k,)
        cond(V) of each design.
    """

    t_s: np.ndarray
    y: np.ndarray
    ok: np.ndarray
    eigvec_cond: np.ndarray


def _growth(lam: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """e^{λτ} (k, r, N) for λ (k, r) on times τ (N,). On a uniform grid τ_j = τ_0 + j·Δτ by
    doubling: the first 2^q samples times e^{λ·2^q·Δτ} give the next 2^q (log2 N products,
    each factor an exponential of its own: rounding ~log2 N·1e-16 of |e^{λτ}|); else by the
    exponential itself."""
    dt = np.diff(tau)
    if tau.size < 3 or np.ptp(dt) > UNIFORM_GRID_RTOL * abs(dt[0]):
        return np.exp(lam[..., None] * tau)
    g = np.empty((*lam.shape, tau.size), complex)
    g[..., 0] = np.exp(lam * tau[0])
    filled = 1
    while filled < tau.size:
        m = min(filled, tau.size - filled)
        np.multiply(
            g[..., :m], np.exp(lam * (filled * dt[0]))[..., None], out=g[..., filled : filled + m]
        )
        filled += m
    return g


def _modal(lam: np.ndarray, res: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Re Σ_j res[..., j]·φ(λ_j, τ) (k, p, N), φ(λ, τ) = (e^{λτ} − 1)/λ, for λ (k, m) of a
    real A (its complex eigenvalues in conjugate pairs, as LAPACK returns them) and residues
    `res` (k, p, m): each pair once, twice its real part (`_pairs`), as one real product of
    (res/λ)·e^{λτ} less its value at τ = 0. The designs are taken in groups of the same number
    of kept modes, so that each design's response is the same whatever the batch around it."""
    keep = lam.imag >= 0.0  # a real A: λ̄ is an eigenvalue too, with the conjugate residue
    counts = keep.sum(axis=1)
    out = np.empty((lam.shape[0], res.shape[1], tau.size))
    for count in np.unique(counts):
        rows = np.flatnonzero(counts == count)
        order = np.argsort(~keep[rows], axis=1, kind="stable")[:, : int(count)]
        lam_k = np.take_along_axis(lam[rows], order, axis=1)
        res_k = np.take_along_axis(res[rows], order[:, None, :], axis=2)
        res_k = res_k * np.where(lam_k.imag > 0.0, 2.0, 1.0)[:, None, :]
        out[rows] = _pairs(lam_k, res_k, tau)
    return out


def _pairs(lam: np.ndarray, res: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Re Σ_j res[..., j]·φ(λ_j, τ) (k, p, N) for kept modes λ (k, r), residues (k, p, r).
    A slow mode (|λ|·max τ < `SLOW_LAMBDA_TAU`) takes φ itself, expm1(λτ)/λ (no cancellation
    in e^{λτ} − 1), or τ·(1 + λτ/2) below `SMALL_LAMBDA_TAU` (the structural mode, λ ≈ 0)."""
    span = np.abs(lam) * (tau[-1] if tau.size else 0.0)
    slow = span < SLOW_LAMBDA_TAU
    g = _growth(lam, tau)
    if np.any(slow):
        lt = lam[slow][:, None] * tau
        tiny = (span[slow] < SMALL_LAMBDA_TAU)[:, None]
        safe = np.where(tiny[:, 0], 1.0, lam[slow])[:, None]
        g[slow] = np.where(tiny, tau * (1.0 + 0.5 * lt), np.expm1(lt) / safe)
    coef = res / np.where(slow, 1.0, lam)[:, None, :]
    offset = np.where(slow[:, None, :], 0.0, coef).sum(axis=2).real
    lhs = np.concatenate([coef.real, -coef.imag], axis=2)
    return lhs @ np.concatenate([g.real, g.imag], axis=1) - offset[..., None]


def step_responses(
    a: np.ndarray,
    b: np.ndarray,
    c: np.ndarray,
    d: np.ndarray,
    t_s: np.ndarray,
    steps: Sequence[tuple[float, np.ndarray]],
) -> StepResponses:
    """The responses y(t) of the designs (A, B, C, D) (leading batch axis k; C may be one
    (p, m) for all) to the set-point steps `steps` ((t_e (s), Δu (r,)), superposed) on the
    output grid `t_s` (module docstring); y(t) = 0 up to and at the first event.

    A sample at an event's time is the value just before that event (as a simulation's
    output there: `droopdesign.simulate.schedule.segment_times`).

    Parameters
    ----------
    a : ndarray, shape (k, m, m)
        A (1/s).
    b : ndarray, shape (k, m, r)
        B (state units per s per input unit).
    c : ndarray, shape (p, m) or (k, p, m)
        C (output units per state unit).
    d : ndarray, shape (k, p, r)
        D (output units per input unit).
    t_s : ndarray, shape (N,)
        Output times (s), increasing.
    steps : sequence of (float, ndarray)
        (t_e (s), Δu (W, var in the order of the inputs)) per set-point step.
    """
    a = np.asarray(a, float)
    k = a.shape[0]
    t = np.asarray(t_s, float)
    b, d = np.asarray(b, float), np.asarray(d, float)
    c = np.broadcast_to(np.asarray(c, float), (k, *np.shape(c)[-2:]))
    y = np.full((k, c.shape[1], t.size), np.nan)
    cond = np.full(k, np.inf)
    for lo in range(0, k, CHUNK):
        part = slice(lo, min(lo + CHUNK, k))
        y[part], cond[part] = _block(a[part], b[part], c[part], d[part], t, steps)
    ok = cond <= MAX_EIGVEC_COND
    return StepResponses(frozen(t), frozen(y), frozen(ok), frozen(cond))


def _block(
    a: np.ndarray,
    b: np.ndarray,
    c: np.ndarray,
    d: np.ndarray,
    t: np.ndarray,
    steps: Sequence[tuple[float, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray]:
    """(y (k, p, N), cond(V) (k,)) of a block of `step_responses` (NaN rows and an infinite
    cond where A is not finite, NaN rows where cond(V) > `MAX_EIGVEC_COND`)."""
    k = a.shape[0]
    y = np.full((k, c.shape[1], t.size), np.nan)
    cond = np.full(k, np.inf)
    finite = np.all(np.isfinite(a.reshape(k, -1)), axis=1)
    if not np.any(finite):
        return y, cond
    lam, v = np.linalg.eig(a[finite])
    cond[finite] = np.linalg.cond(v)
    ok = finite & (cond <= MAX_EIGVEC_COND)
    good = ok[finite]
    if not np.any(good):
        return y, cond
    lam, v = lam[good], v[good]
    cv = c[ok] @ v
    yo = np.zeros((lam.shape[0], c.shape[1], t.size))
    for t_e, du in steps:
        first = int(np.searchsorted(t, t_e, side="right"))
        if first >= t.size:
            continue
        du = np.asarray(du, float)
        w = np.linalg.solve(v, (b[ok] @ du)[..., None].astype(complex))[..., 0]
        yo[:, :, first:] += _modal(lam, cv * w[:, None, :], t[first:] - t_e)
        yo[:, :, first:] += (d[ok] @ du)[..., None]
    y[ok] = yo
    return y, cond
