"""The polytope of uncertain operating points and its state matrices.

`polytope_matrices` builds the A_k of a design: each load (p_w, q_var) scaled by 1 ± x %, each
line impedance (r_ohm, x_ohm) by 1 ± y %, as droop operating points of the droop-equivalent
config (`droopdesign.model.uncertainty`), reduced to the quotient by the structural zero mode in
common coordinates (`reduce_structural`: every phasor in the frame of inverter 1's voltage) and
balanced by one fixed diagonal scaling. The derivation is in ``docs/lmi.md`` (§1, §2).
"""

from __future__ import annotations

import itertools
import numbers
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.analysis.modes import damping_ratio
from droopdesign.analysis.robust.reduction import (
    phasor_state,
    reduced_state_names,
    reduction_map,
)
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
LEVELS = names.levels_where(lmi=True)
#: Gain names, in the order of the coefficient blocks [wf, kp·wf, kv'·wf].
GAINS = names.GAIN_NAMES

#: One point of the plan: (load scales by bus, impedance scales by line, label).
_Point = tuple[dict[str, float], dict[str, float], str]
#: One uncertain parameter of the box: (kind "load" or "line", its name, half-width %).
_Param = tuple[str, str, float]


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


def gain_arrays(
    config: Config, kp: object, kv: object, wf: object
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """kp (rad/s per W), kv (V per var) and wf (rad/s) as arrays of shape (n,), checked > 0.

    Raises
    ------
    ConfigError
        A gain that is not a number or n numbers, or not finite and > 0.
    """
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
    return config.with_gains(*gain_arrays(config, kp, kv, wf))


def _point_basis(config: Config, level: str) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Affine basis (1 + 3n, m, m), equilibrium state x0 and state names at one config."""
    system = system_from_config(config)
    if not names.level_info(level).network_dynamics:
        op = operating_point(system)
        basis = AffineStateMatrix.at(op.e, system.network.y_reduced, system.network.measure).basis
        return np.asarray(basis), phasor_state(op.e), system.state_names()
    model = build_dynamic_model(config, system, node_capacitance_f=config.model.node_capacitance_f)
    return np.asarray(model.affine().basis), np.asarray(model.x0), model.state_names


def _box_params(config: Config, load_pct: float, impedance_pct: float) -> list[_Param]:
    """The uncertain parameters: every nonzero load, then every line (those with a width > 0)."""
    loads = [b.name for b in config.buses if b.load is not None and (b.load.p_w or b.load.q_var)]
    lines = [ln.name for ln in config.lines]
    params = [("load", n, load_pct) for n in (loads if load_pct > 0 else [])]
    params += [("line", n, impedance_pct) for n in (lines if impedance_pct > 0 else [])]
    return params


def _reduced_signs(params: list[_Param], max_vertices: int, seed: int) -> list[tuple[int, ...]]:
    """A reduced vertex set: the (up to 4) corners with all loads and all lines up or down,
    then distinct random vertices drawn with `seed`, `max_vertices` in all."""
    d = len(params)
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
    return chosen


def _box_point(params: list[_Param], signs: tuple[int, ...]) -> _Point:
    """The load and impedance scales of one box vertex and its label."""
    ls: dict[str, float] = {}
    zs: dict[str, float] = {}
    parts = []
    for (kind, name, pct), sign in zip(params, signs, strict=True):
        f = 1.0 + sign * pct / 100.0
        (ls if kind == "load" else zs)[name] = f
        parts.append(f"{kind} {name} {sign * pct:+g}%")
    return ls, zs, ", ".join(parts)


def _vertex_plan(
    config: Config, load_pct: float, impedance_pct: float, max_vertices: int, seed: int
) -> tuple[list[_Point], bool, str]:
    """The points (the nominal one first), whether every box vertex is there, and the rule."""
    params = _box_params(config, load_pct, impedance_pct)
    d = len(params)
    nominal: _Point = ({}, {}, "nominal")
    if d == 0:
        return [nominal], True, "nominal point only (no uncertainty)"
    if 2**d <= max_vertices:
        signs = list(itertools.product((-1, 1), repeat=d))
        complete = True
        rule = f"nominal point + all 2^{d} = {2**d} box vertices"
    else:
        signs = _reduced_signs(params, max_vertices, seed)
        complete = False
        rule = (
            f"nominal point + {len(signs)} of the 2^{d} box vertices (max_vertices = "
            f"{max_vertices}): the corners with all loads and all lines up/down, then distinct "
            f"random vertices (seed {seed}); the certificate covers only these"
        )
    return [nominal] + [_box_point(params, s) for s in signs], complete, rule


def _check_box(level: str, load_pct: float, impedance_pct: float, max_vertices: int) -> None:
    """Reject a level without the LMI, a width outside [0, 100) % or max_vertices < 1."""
    if level not in LEVELS:
        raise ConfigError("level", f"must be one of {', '.join(LEVELS)}, got {level!r}")
    for key, pct in (("load_pct", load_pct), ("impedance_pct", impedance_pct)):
        if not (isinstance(pct, numbers.Real) and not isinstance(pct, bool) and 0 <= pct < 100):
            raise ConfigError(key, f"must be a percentage in [0, 100), got {pct!r}")
    if not (isinstance(max_vertices, numbers.Integral) and max_vertices >= 1):
        raise ConfigError("max_vertices", f"must be an integer ≥ 1, got {max_vertices!r}")


def _reduced_bases(
    base: Config, plan: list[_Point], level: str
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Affine bases (K, 1 + 3n, r, r) of every point, reduced (T·B·pinv(T)), and state names."""
    n = len(base.inverters)
    bases, state_names = [], ()
    for ls, zs, label in plan:
        try:
            basis, x0, state_names = _point_basis(perturbed(base, ls, zs), level)
        except OperatingPointError as exc:
            raise OperatingPointError(exc.key, f"at polytope point {label!r}: {exc.rule}") from None
        t = reduction_map(x0, n)
        r = np.linalg.pinv(t)
        bases.append(t @ basis @ r)
    return np.array(bases), state_names


def _vertex(point: _Point, a: np.ndarray) -> Vertex:
    """The `Vertex` of one point, with the true decay rate and damping of its matrix a."""
    ls, zs, label = point
    lam = np.linalg.eigvals(a)
    return Vertex(
        label=label,
        load_scale=tuple(ls.items()),
        impedance_scale=tuple(zs.items()),
        decay=float(-np.max(lam.real)),
        damping=float(np.min(damping_of(lam))),
    )


def polytope_matrices(
    config: Config,
    kp: np.ndarray | float,
    kv: np.ndarray | float,
    wf: np.ndarray | float,
    *,
    load_pct: float,
    impedance_pct: float,
    level: str = names.QUASI_STATIC,
    max_vertices: int = 64,
    seed: int = 0,
) -> Polytope:
    """Reduced state matrices of a design at the vertices of a load/impedance box.

    Every load's p_w and q_var are scaled by 1 ± load_pct/100 and every line's r_ohm and x_ohm
    by 1 ± impedance_pct/100; each combination is a droop operating point of the droop-equivalent
    config (`droopdesign.model.droop_equivalent`: in ``dispatch`` mode the droop absorbs the
    change). Point 0 is the nominal point. Beyond `max_vertices` box vertices a reduced set is
    used (`_reduced_signs`); `Polytope.complete` is then False and `Polytope.rule` says so.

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
    level : str
        A level with the LMI (`LEVELS`: ``names.levels_where(lmi=True)``).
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
    _check_box(level, load_pct, impedance_pct, max_vertices)
    kp, kv, wf = gain_arrays(config, kp, kv, wf)
    base = with_gains(droop_equivalent(config), kp, kv, wf)
    coeff = AffineStateMatrix.coefficients(kp, kv / config.basis_scale, wf)
    plan, complete, rule = _vertex_plan(base, load_pct, impedance_pct, max_vertices, seed)
    bases_arr, state_names = _reduced_bases(base, plan, level)
    mats = np.einsum("j,kjab->kab", coeff, bases_arr)
    _, (scale, _) = scipy.linalg.matrix_balance(mats[0], permute=False, separate=True)
    inv = 1.0 / scale
    bases_arr = inv[:, None] * bases_arr * scale[None, :]
    mats = inv[:, None] * mats * scale[None, :]
    return Polytope(
        matrices=frozen(mats),
        bases=frozen(bases_arr),
        vertices=tuple(_vertex(pt, a) for pt, a in zip(plan, mats, strict=True)),
        complete=complete,
        rule=rule,
        level=level,
        load_pct=float(load_pct),
        impedance_pct=float(impedance_pct),
        scaling=frozen(scale),
        state_names=reduced_state_names(state_names),
        basis_scale=config.basis_scale,
    )


def damping_of(lam: np.ndarray) -> np.ndarray:
    """Damping ratio −Re λ / |λ| of each eigenvalue (`damping_ratio`), 1 for λ = 0."""
    return np.where(np.abs(lam) > 0, damping_ratio(lam), 1.0)
