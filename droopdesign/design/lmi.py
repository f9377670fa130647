"""The iterative LMI design (the ``lmi`` method's engine): raise the certified decay rate.

`improve_decay` alternately certifies σ with P free (`droopdesign.analysis.robust.certify` over
`droopdesign.analysis.robust.polytope_matrices`), then with P fixed maximizes σ over the gain
coefficients c = [wf_i, kp_i·wf_i, kv'_i·wf_i] (A is affine in c), within bounds and a trust
region; a step is kept only when the re-certified σ improves. The polytope, the structural
reduction and the certificate live in the analysis layer (`droopdesign.analysis.robust`); the
derivation is in ``docs/lmi.md`` (§5).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import NamedTuple

import cvxpy as cp
import numpy as np

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.analysis.robust import (
    SOLVER_OPTIONS,
    Certificate,
    LyapunovSdp,
    Polytope,
    certify,
    check_solver,
    gain_arrays,
    polytope_matrices,
    solve_sdp,
)
from droopdesign.config import Config
from droopdesign.errors import ConfigError, OperatingPointError
from droopdesign.model import droop_equivalent

#: Gain names, in the order of the coefficient blocks [wf, kp·wf, kv'·wf].
GAINS = names.GAIN_NAMES

#: The gains as a dict gain name → array of shape (n,) (rad/s per W, V per var, rad/s).
Gains = dict[str, np.ndarray]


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


def _check_bounds(gains: Gains, bounds: Mapping[str, tuple[float, float]]) -> None:
    """Each bound a pair 0 < lo ≤ hi < inf that the starting gain respects."""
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


def _check_design_args(
    config: Config,
    gains: Gains,
    free: Collection[str],
    bounds: Mapping[str, tuple[float, float]],
    shared: Collection[str],
) -> None:
    """Known gain names, bounds met by the start, shared gains equal and not bilinear."""
    for key, coll in (("free", free), ("shared", shared), ("bounds", bounds)):
        bad = [g for g in coll if g not in GAINS]
        if bad:
            raise ConfigError(key, f"unknown gain {bad[0]!r} (gains: {', '.join(GAINS)})")
    _check_bounds(gains, bounds)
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


def _check_iteration_args(
    iterations: int, trust: float, backoff: float, zeta_min: float | None
) -> None:
    """iterations ≥ 0, trust in (0, 1), backoff in (0, 1], zeta_min in (0, 1)."""
    if not (isinstance(iterations, numbers.Integral) and iterations >= 0):
        raise ConfigError("iterations", f"must be an integer ≥ 0, got {iterations!r}")
    if not (0 < trust < 1):
        raise ConfigError("trust", f"must lie in (0, 1), got {trust!r}")
    if not (0 < backoff <= 1):
        raise ConfigError("backoff", f"must lie in (0, 1], got {backoff!r}")
    if zeta_min is not None and not (0.0 < zeta_min < 1.0):
        raise ConfigError("zeta_min", f"must lie in (0, 1), got {zeta_min!r}")


@dataclass(frozen=True)
class _Box:
    """What a gain step may do: the free, bounded and shared gains, the trust radius."""

    free: tuple[str, ...]
    bounds: Mapping[str, tuple[float, float]]
    shared: tuple[str, ...]
    trust: float


@dataclass(frozen=True)
class _Coefficients:
    """The step's variables c = [wf, kp·wf, kv'·wf] (cvxpy) and their start values."""

    cw: cp.Variable
    ckp: cp.Variable
    ckv: cp.Variable
    start: Gains  # gain name → start value of its coefficient

    @classmethod
    def at(cls, gains: Gains, c_scale: float) -> _Coefficients:
        """Fresh variables, started at the coefficients of `gains` (kv' = kv / c_scale)."""
        n = gains["kp"].size
        cw0 = gains["wf"]
        start = {"wf": cw0, "kp": gains["kp"] * cw0, "kv": gains["kv"] / c_scale * cw0}
        return cls(cp.Variable(n), cp.Variable(n), cp.Variable(n), start)

    def var(self, g: str) -> cp.Variable:
        """The coefficient variable of gain g."""
        return {"wf": self.cw, "kp": self.ckp, "kv": self.ckv}[g]


def _slope_constraints(
    c: _Coefficients, gains: Gains, box: _Box, c_scale: float
) -> list[cp.Constraint]:
    """kp and kv: fixed (c_g = g·c_wf), bounded (lo·c_wf ≤ c_g ≤ hi·c_wf), shared."""
    n = gains["kp"].size
    cw0 = c.start["wf"]
    cons: list[cp.Constraint] = []
    for g in ("kp", "kv"):
        var = c.var(g)
        ratio = gains[g] if g == "kp" else gains[g] / c_scale  # c_g = ratio·c_wf
        div = 1.0 if g == "kp" else c_scale
        if g not in box.free:
            cons.append(var == cp.multiply(ratio, c.cw))
            continue
        if g in box.bounds:
            lo, hi = box.bounds[g]
            cons += [var >= lo / div * c.cw, var <= hi / div * c.cw]
        if g in box.shared and n > 1:
            if "wf" in box.free:  # wf shared too (checked): equal coefficients
                cons += [var[i] == var[0] for i in range(1, n)]
            else:  # wf fixed: equal c_g / wf
                cons += [var[i] / cw0[i] == var[0] / cw0[0] for i in range(1, n)]
    return cons


def _coefficient_constraints(
    c: _Coefficients, gains: Gains, box: _Box, c_scale: float
) -> list[cp.Constraint]:
    """The trust region (relative), then the kp, kv and wf constraints of `box`."""
    n = gains["kp"].size
    # coefficients relative to their start values (O(1) numbers)
    u = cp.hstack([c.cw / c.start["wf"], c.ckp / c.start["kp"], c.ckv / c.start["kv"]])
    cons = [cp.abs(u - 1.0) <= box.trust]
    cons += _slope_constraints(c, gains, box, c_scale)
    if "wf" not in box.free:
        cons.append(c.cw == c.start["wf"])
        return cons
    if "wf" in box.bounds:
        lo, hi = box.bounds["wf"]
        cons += [c.cw >= lo, c.cw <= hi]
    if "wf" in box.shared and n > 1:
        cons += [c.cw[i] == c.cw[0] for i in range(1, n)]
    return cons


def _lmi_constraints(
    pol: Polytope, p: np.ndarray, c: _Coefficients, sig: cp.Variable, cot_min: float | None
) -> list[cp.Constraint]:
    """With P fixed, per vertex: A_k(c)ᵀP + P·A_k(c) + 2σP ≼ 0 (and the sector), all over ρ."""
    rho = float(max(np.linalg.norm(a, 2) for a in pol.matrices))
    r = p.shape[0]
    eye2 = np.eye(2 * r)
    cons: list[cp.Constraint] = []
    for bk in np.asarray(pol.bases):
        # LMI terms per coefficient: G_j = B_jᵀP + P·B_j (and D_j), scaled by 1/ρ
        g_all = np.einsum("jba,bc->jac", bk, p) + np.einsum("ab,jbc->jac", p, bk)
        g_all /= rho
        coef = cp.hstack([cp.Constant(np.ones(1)), c.cw, c.ckp, c.ckv])
        h = cp.reshape(coef @ g_all.reshape(len(g_all), -1), (r, r), order="C")
        m = h + 2 * sig * (p / rho)
        cons.append(0.5 * (m + m.T) << 0)
        if cot_min is not None:
            d_all = (np.einsum("jba,bc->jac", bk, p) - np.einsum("ab,jbc->jac", p, bk)) / rho
            d = cp.reshape(coef @ d_all.reshape(len(d_all), -1), (r, r), order="C")
            blk = cp.bmat([[h, cot_min * d], [-cot_min * d, h]])
            cons.append(0.5 * (blk + blk.T) << 0 * eye2)
    return cons


def _exact_gains(c: _Coefficients, gains: Gains, box: _Box, c_scale: float) -> Gains | None:
    """The gains of the solved coefficients, fixed, shared and bounded gains made exact (the
    solver meets them to its tolerance); None when one is not finite and > 0."""
    n = gains["kp"].size
    wf = np.asarray(c.cw.value, float)
    kp = np.asarray(c.ckp.value, float) / wf
    kv = np.asarray(c.ckv.value, float) / wf * c_scale
    new = {"kp": kp, "kv": kv, "wf": wf}
    for g in GAINS:
        if g not in box.free:
            new[g] = gains[g].copy()
            continue
        if g in box.shared:
            new[g] = np.full(n, float(np.mean(new[g])))
        if g in box.bounds:
            new[g] = np.clip(new[g], *box.bounds[g])
        if not np.all(np.isfinite(new[g])) or np.any(new[g] <= 0):
            return None
    return new


def _gain_step(
    pol: Polytope,
    p: np.ndarray,
    gains: Gains,
    box: _Box,
    cot_min: float | None,
    solver: str,
    options: dict,
) -> Gains | None:
    """With P fixed: maximize σ over c = [wf, kp·wf, kv'·wf] (linear LMIs), in a trust region."""
    c = _Coefficients.at(gains, pol.basis_scale)
    sig = cp.Variable()
    cons = _coefficient_constraints(c, gains, box, pol.basis_scale)
    cons += _lmi_constraints(pol, p, c, sig, cot_min)
    prob = cp.Problem(cp.Maximize(sig), cons)
    if not solve_sdp(prob, solver, dict(options)) or c.cw.value is None:
        return None
    return _exact_gains(c, gains, box, pol.basis_scale)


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
    sdp = LyapunovSdp(
        mats / rho, decay=True, sector=cot_min is not None, solver=solver, options=options
    )
    p, _ = sdp.solve(sigma=backoff * cert.sigma / rho, cot=cot_min or 0.0)
    return np.asarray(cert.P) if p is None else p


@dataclass(frozen=True)
class _Evaluator:
    """Polytope and certificate of a set of gains (the vertices recomputed at those gains)."""

    base: Config
    load_pct: float
    impedance_pct: float
    level: str
    max_vertices: int
    seed: int
    zeta_min: float | None
    solver: str
    rel_tol: float

    def __call__(self, g: Gains) -> tuple[Polytope, Certificate]:
        """(polytope, certificate) at gains g."""
        pol = polytope_matrices(
            self.base,
            g["kp"],
            g["kv"],
            g["wf"],
            load_pct=self.load_pct,
            impedance_pct=self.impedance_pct,
            level=self.level,
            max_vertices=self.max_vertices,
            seed=self.seed,
        )
        cert = certify(pol, zeta_min=self.zeta_min, solver=self.solver, rel_tol=self.rel_tol)
        return pol, cert


def _iterate(
    evaluate: _Evaluator,
    gains: Gains,
    box: _Box,
    iterations: int,
    backoff: float,
    options: dict,
) -> tuple[Gains, list[float]]:
    """The outer iterations from `gains`: the kept gains and the certified σ history (1/s)."""
    zeta_min = evaluate.zeta_min
    cot_min = None if zeta_min is None else zeta_min / math.sqrt(1.0 - zeta_min**2)
    pol, cert = evaluate(gains)  # errors in the arguments or the network surface here
    if cert.status != "certified":
        raise ConfigError(
            "gains",
            "the starting gains have no positive certified decay rate over the polytope"
            + (f" with damping ≥ {zeta_min:g}" if zeta_min is not None else "")
            + f" (certificate status {cert.status!r})",
        )
    history = [cert.sigma]
    radius = box.trust
    for _ in range(iterations):
        trial = None
        step_box = _Box(box.free, box.bounds, box.shared, radius)
        try:
            p_b = _central_p(pol, cert, backoff, cot_min, evaluate.solver, options)
            step = _gain_step(pol, p_b, gains, step_box, cot_min, evaluate.solver, options)
            if step is not None:
                trial = evaluate(step)
        except (OperatingPointError, np.linalg.LinAlgError):
            trial = None  # a step without an operating point at some vertex: rejected
        if trial is not None and trial[1].status == "certified" and trial[1].sigma > cert.sigma:
            gains, (pol, cert) = step, trial
            radius = min(box.trust, 1.5 * radius)
        else:
            radius *= 0.5
        history.append(cert.sigma)
    return gains, history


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
    level: str = names.QUASI_STATIC,
    zeta_min: float | None = None,
    trust: float = 0.2,
    backoff: float = 0.8,
    max_vertices: int = 64,
    seed: int = 0,
    solver: str = "CLARABEL",
    rel_tol: float = 1e-3,
) -> Improvement:
    """Iterative LMI design: raise the decay rate σ certified over the polytope.

    Each iteration certifies σ with P free at the current gains, then with that P fixed
    maximizes σ over c = [wf_i, kp_i·wf_i, kv'_i·wf_i] (kv' = kv / basis scale; one SDP linear
    in (c, σ)) within the bounds and a trust region, and re-certifies the new gains from
    scratch: the step is kept only if σ improves, else the trust region is halved
    (``docs/lmi.md`` §5).

    Parameters
    ----------
    config : Config
    kp, kv, wf : float or ndarray, shape (n,)
        Starting gains: rad/s per W, V per var (config's voltage basis), rad/s.
    free : collection of {"kp", "kv", "wf"}
        The gains that vary; the others keep their values.
    bounds : mapping gain → (lo, hi), optional
        Bounds (units of the gains) of the free gains; the start must respect them.
    shared : collection of gain names
        Gains kept equal across inverters (equal at the start). A shared free kp or kv needs
        wf shared or fixed (otherwise the constraint is bilinear in c).
    load_pct, impedance_pct, max_vertices, seed
        The polytope (`polytope_matrices`); 0, 0 is the nominal point only.
    iterations : int
        Outer iterations.
    level : str
        A level with the LMI (``names.levels_where(lmi=True)``).
    zeta_min : float, optional
        Also keep the damping sector ζ ≥ zeta_min certified (joint LMI with the same P).
    trust : float
        Largest relative change of each coefficient per step.
    backoff : float
        The gain step uses the SDP's P at σ = backoff·σ_certified, in (0, 1] (the
        certificate's own P is tight along the slowest mode and pins the gains).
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
    kp0, kv0, wf0 = gain_arrays(config, kp, kv, wf)
    gains = {"kp": kp0, "kv": kv0, "wf": wf0}
    box = _Box(tuple(free), MappingProxyType(dict(bounds or {})), tuple(shared), trust)
    _check_design_args(config, gains, box.free, box.bounds, box.shared)
    _check_iteration_args(iterations, trust, backoff, zeta_min)
    name = check_solver(solver)
    options = dict(SOLVER_OPTIONS.get(name, {}))
    base = droop_equivalent(config)
    evaluate = _Evaluator(
        base, load_pct, impedance_pct, level, max_vertices, seed, zeta_min, name, rel_tol
    )
    gains, history = _iterate(evaluate, gains, box, iterations, backoff, options)
    return Improvement(*(frozen(gains[g]) for g in GAINS), sigma_history=frozen(history))
