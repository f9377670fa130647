"""The ``[sweep]`` table: batch parameter sweeps (grid, random or Latin-hypercube samples).

Schema (every key optional unless said)::

    [sweep]
    method = "grid"            # "grid" (Cartesian product of the axes) | "random" | "lhs"
    samples = 10000            # random / lhs only (required there): number of points
    seed = 0                   # random / lhs only: integer ≥ 0
    fidelity = "dynamic_network"   # "quasi_static" | "dynamic_network" | "dynamic_network_epll"
                                   # (default [model] fidelity)
    eigenvalues = true         # store every eigenvalue (re_k, im_k columns)
    margins = "all"            # "all" | "counted": also the margins over the counted
                               # droop/voltage modes (min_damping_counted, ... columns)
    count_min_share = 0.1      # margins = "counted" only: share (0, 1] a mode needs
    simulate = false           # also run the config's [simulation] scenario at every point
    simulate_backend = "phasor"    # simulate only: "phasor" | "emt" ("emt" at the E-PLL level)
    chunk_size = 10000         # points per result file (default from the size of the sweep)
    out = "results/x/sweep"    # output folder (default results/<config name>/sweep)

    [[sweep.axes]]             # one or more
    param = "kp"               # kp | kv | wf | load_scale | impedance_scale | p_w | q_var
    inverter = "DG1"           # kp, kv, wf: one inverter (default: all, one shared value);
                               # p_w, q_var: required (the inverter's dispatch or set-point)
    bus = "2"                  # load_scale: one bus's load (default: every bus with a load)
    line = "1-2"               # impedance_scale: one line's R + jX (default: every line)
    min = 1e-4                 # range (units of the param: rad/s/W, V/var, rad/s, W, var, or
    max = 2e-3                 # a factor for the scales)
    points = 100               # grid only: number of values, ≥ 2
    spacing = "log"            # "linear" (default) | "log" (log-uniform for random / lhs)
    values = [1e-4, 5e-4]      # grid only, instead of min / max / points / spacing

This module only validates; `droopdesign.pipeline.sweep` builds and evaluates the points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from droopdesign import names
from droopdesign.config.reader import MAX_MAGNITUDE, TableReader, as_number

SWEEP_METHODS = ("grid", "random", "lhs")
GAIN_PARAMS = names.GAIN_NAMES
#: Axes that move the operating point (the network or the dispatch), in contrast to the gains.
OPERATING_POINT_PARAMS = ("load_scale", "impedance_scale", "p_w", "q_var")
AXIS_PARAMS = GAIN_PARAMS + OPERATING_POINT_PARAMS
SPACINGS = ("linear", "log")
#: ``sweep.margins``: every non-structural mode only, or also the counted droop/voltage modes.
SWEEP_MARGINS = ("all", "counted")
#: Default ``sweep.count_min_share`` (`droopdesign.analysis.modes.DROOP_SHARE`, the default of
#: ``design.count_min_share``; not imported from there to keep the config layer standalone).
DEFAULT_COUNT_MIN_SHARE = 0.1
SWEEP_FIDELITIES = names.LEVEL_NAMES
#: The levels whose batched evaluation needs ``dispatch`` mode.
DISPATCH_ONLY_FIDELITIES = names.levels_where(droop_batch=False)
#: Simulators a sweep's per-point run may use.
SWEEP_SIMULATION_BACKENDS = names.SIMULATION_BACKENDS
#: The largest sweep accepted (points).
MAX_POINTS = 10**9
#: The largest Latin hypercube (its strata are drawn jointly, in memory).
MAX_LHS_POINTS = 10**7
#: The target key each param accepts (None: no target key).
_TARGET_KEY = {
    "kp": "inverter",
    "kv": "inverter",
    "wf": "inverter",
    "p_w": "inverter",
    "q_var": "inverter",
    "load_scale": "bus",
    "impedance_scale": "line",
}
_UNITS = {
    "kp": "rad/s per W",
    "kv": "V per var",
    "wf": "rad/s",
    "load_scale": "factor",
    "impedance_scale": "factor",
    "p_w": "W",
    "q_var": "var",
}


@dataclass(frozen=True)
class AxisSpec:
    """One ``[[sweep.axes]]`` entry.

    Attributes
    ----------
    param : str
        One of `AXIS_PARAMS`: a droop gain (``kp`` rad/s per W, ``kv`` V per var in the voltage
        basis, ``wf`` rad/s), a load scale factor (P and Q of a constant-impedance load, both
        times the factor), a line impedance factor (R and X times the factor; shunt B kept), or
        an inverter's dispatch / set-point (``p_w`` W, ``q_var`` var).
    target : str or None
        The inverter, bus or line named; None means all of them (gains: one value shared by every
        inverter; load_scale: every bus with a load; impedance_scale: every line).
    low, high : float
        The range (units of `param`).
    points : int or None
        Grid only: number of values from `low` to `high` (None with explicit `values`).
    spacing : str
        ``linear`` or ``log`` (geometric grid; log-uniform samples).
    values : tuple of float or None
        Grid only: explicit strictly increasing values, instead of low/high/points/spacing.
    """

    param: str
    target: str | None
    low: float
    high: float
    points: int | None = None
    spacing: str = "linear"
    values: tuple[float, ...] | None = None

    @property
    def name(self) -> str:
        """Column name: ``kp`` (shared), ``kp@DG1``, ``load_scale@2``, ``impedance_scale@1-2``."""
        return self.param if self.target is None else f"{self.param}@{self.target}"

    @property
    def moves_operating_point(self) -> bool:
        """Whether the axis changes the network or the dispatch (not only the gains)."""
        return self.param in OPERATING_POINT_PARAMS

    @property
    def unit(self) -> str:
        """Unit of the axis values."""
        return _UNITS[self.param]

    @property
    def size(self) -> int:
        """Number of grid values (grid axes)."""
        return len(self.values) if self.values is not None else int(self.points or 0)


@dataclass(frozen=True)
class SweepSpec:
    """The ``[sweep]`` table (see the module docstring for the TOML form).

    Attributes
    ----------
    axes : tuple of AxisSpec
        In file order.
    method : str
        ``grid``: the Cartesian product of the axes' values; ``random``: `samples` independent
        uniform (or log-uniform) points; ``lhs``: a Latin hypercube of `samples` points.
    samples : int or None
        random / lhs: number of points.
    seed : int
        random / lhs: seed of the sampler (same seed, same points).
    fidelity : str
        Model level the points are evaluated at, one of `SWEEP_FIDELITIES` (the dynamic levels
        in ``dispatch`` mode only).
    eigenvalues : bool
        Store every eigenvalue, not only the margins.
    margins : str
        ``all``: the margins over every non-structural mode only; ``counted``: also over the
        counted modes, those whose participation the droop and voltage states carry at least
        `count_min_share` of (as ``design`` and ``analyze`` judge a design; the
        ``min_damping_counted``, ``decay_rate_counted``, ``least_counted_re`` and
        ``least_counted_im`` columns).
    count_min_share : float or None
        ``counted`` margins: the share in (0, 1] (default 0.1); None with ``all``.
    chunk_size : int or None
        Points per result file (None: chosen from the size of the sweep).
    out : str or None
        Output folder (relative to the current directory).
    simulate : bool
        Also run the config's ``[simulation]`` scenario at every point and record its verdict
        (the ``sim_*`` columns); needs a ``[simulation]`` table (checked by the sweep's plan).
    simulate_backend : str
        The simulator of those runs, one of `SWEEP_SIMULATION_BACKENDS` (``phasor`` runs at
        `fidelity`; ``emt`` is judged against the A of `fidelity`, with the E-PLL measurement at
        ``dynamic_network_epll`` and the low-pass below; see
        `droopdesign.pipeline.sweep.sweep_scenario`).
    """

    axes: tuple[AxisSpec, ...]
    method: str = "grid"
    samples: int | None = None
    seed: int = 0
    fidelity: str = "dynamic_network"
    eigenvalues: bool = True
    chunk_size: int | None = None
    out: str | None = None
    simulate: bool = False
    simulate_backend: str = "phasor"
    margins: str = "all"
    count_min_share: float | None = None

    @property
    def total_points(self) -> int:
        """Number of points of the sweep."""
        if self.method == "grid":
            return math.prod(a.size for a in self.axes)
        return int(self.samples or 0)


def _raw(r: TableReader, name: str) -> Any:
    """The raw value of a key that is present (and marks it allowed)."""
    r.has(name)
    return r.value(name, None)


_REQUIRED = object()


def _integer(r: TableReader, name: str, default: Any, *, ge: int, le: int | None = None) -> Any:
    if not r.has(name):
        if default is _REQUIRED:
            raise r.error(name, "required key is missing")
        return default
    value = _raw(r, name)
    if isinstance(value, bool) or not isinstance(value, int):
        raise r.error(name, f"must be an integer, got {value!r}")
    if value < ge:
        raise r.error(name, f"must be ≥ {ge}, got {value}")
    if le is not None and value > le:
        raise r.error(name, f"must be ≤ {le:g}, got {value}")
    return value


def _numbers(r: TableReader, name: str) -> tuple[float, ...]:
    value = _raw(r, name)
    if not isinstance(value, list) or not value:
        raise r.error(name, "must be a non-empty array of numbers")
    out = []
    for k, v in enumerate(value):
        x = as_number(v)
        if x is None:
            raise r.error(
                name, f"element {k} must be a finite number within ±{MAX_MAGNITUDE:g}, got {v!r}"
            )
        out.append(x)
    if any(b <= a for a, b in zip(out, out[1:], strict=False)):
        raise r.error(name, "must be strictly increasing")
    return tuple(out)


def _lower_bound(param: str) -> float | None:
    """Values of `param` must be > this (None: any real)."""
    return 0.0 if param in GAIN_PARAMS + ("load_scale", "impedance_scale") else None


def _axis(
    r: TableReader,
    method: str,
    names: dict[str, dict[str, Any]],
) -> AxisSpec:
    param = r.choice("param", AXIS_PARAMS)
    tkey = _TARGET_KEY[param]
    for other in ("inverter", "bus", "line"):
        if other != tkey and r.contains(other):
            users = ", ".join(repr(p) for p, k in _TARGET_KEY.items() if k == other)
            raise r.error(other, f"only used with param = {users} (this axis is {param!r})")
    target = None
    if r.contains(tkey) or param in ("p_w", "q_var"):
        target = r.string(tkey)
        known = names[tkey]
        if target not in known:
            shown = ", ".join(repr(n) for n in known)
            raise r.error(tkey, f"unknown {tkey} {target!r} ({tkey}s: {shown})")
        if param == "load_scale" and not known[target]:
            raise r.error(tkey, f"bus {target!r} has no load to scale")
    elif param == "load_scale" and not any(names["bus"].values()):
        raise r.error("param", "no bus has a load to scale")

    floor = _lower_bound(param)
    grid_only = ("points", "values")
    if method != "grid":
        for k in grid_only:
            if r.contains(k):
                raise r.error(k, f"only used with sweep.method = 'grid' (this is {method!r})")
    if r.contains("values"):
        if method == "grid":
            for k in ("min", "max", "points", "spacing"):
                if r.contains(k):
                    raise r.error(k, "give either values or min, max and points, not both")
        values = _numbers(r, "values")
        if floor is not None and values[0] <= floor:
            raise r.error("values", f"every value must be > {floor:g} for {param}")
        r.finish()
        return AxisSpec(param, target, values[0], values[-1], None, "linear", values)
    spacing = r.choice("spacing", SPACINGS, default="linear")
    low = r.number("min")
    high = r.number("max")
    if floor is not None and low <= floor:
        raise r.error("min", f"must be > {floor:g} for {param} ({_UNITS[param]}), got {low:g}")
    if spacing == "log" and low <= 0.0:
        raise r.error("min", f"must be > 0 with spacing = 'log', got {low:g}")
    if not high > low:
        raise r.error("max", f"must be > min = {low:g}, got {high:g}")
    points = None
    if method == "grid":
        points = _integer(r, "points", _REQUIRED, ge=2, le=MAX_POINTS)
    r.finish()
    return AxisSpec(param, target, low, high, points, spacing, None)


def _claims(axis: AxisSpec, names: dict[str, dict[str, Any]]) -> set[tuple[str, str]]:
    """What an axis sets: (quantity, element) pairs, to reject two axes setting one value."""
    if axis.param in GAIN_PARAMS + ("p_w", "q_var"):
        targets = [axis.target] if axis.target else list(names["inverter"])
        return {(axis.param, t) for t in targets}
    if axis.param == "load_scale":
        targets = [axis.target] if axis.target else [b for b, ld in names["bus"].items() if ld]
        return {("load", t) for t in targets}
    targets = [axis.target] if axis.target else list(names["line"])
    return {("impedance", t) for t in targets}


def _sampling(r: TableReader) -> tuple[str, int | None, int]:
    """``method``, ``samples`` and ``seed`` (the last two for random / lhs only)."""
    method = r.choice("method", SWEEP_METHODS, default="grid")
    if method == "grid":
        for k in ("samples", "seed"):
            if r.contains(k):
                raise r.error(k, "only used with sweep.method = 'random' or 'lhs'")
        return method, None, 0
    samples = _integer(
        r, "samples", _REQUIRED, ge=1, le=MAX_LHS_POINTS if method == "lhs" else MAX_POINTS
    )
    seed = _integer(r, "seed", 0, ge=0, le=2**63 - 1)
    return method, samples, seed


def _fidelity(r: TableReader, default_fidelity: str, mode: str) -> str:
    """``fidelity`` (default ``[model] fidelity``), checked against the operating-point mode."""
    default = default_fidelity if default_fidelity in SWEEP_FIDELITIES else names.DYNAMIC_NETWORK
    fidelity = r.choice("fidelity", SWEEP_FIDELITIES, default=default)
    if fidelity in DISPATCH_ONLY_FIDELITIES and mode != "dispatch":
        raise r.error(
            "fidelity",
            f"{fidelity!r} sweeps need operating_point.mode = 'dispatch' (in droop mode the "
            "equilibrium moves with the gains; the batched E-PLL level does not follow it yet); "
            "use fidelity = 'dynamic_network' or 'quasi_static'",
        )
    return fidelity


def _simulation(r: TableReader) -> tuple[bool, str]:
    """``simulate`` and ``simulate_backend`` (only given with ``simulate = true``)."""
    simulate = r.boolean("simulate", default=False)
    simulate_backend = r.choice("simulate_backend", SWEEP_SIMULATION_BACKENDS, default="phasor")
    if not simulate and r.contains("simulate_backend"):
        raise r.error("simulate_backend", "only used with sweep.simulate = true")
    return simulate, simulate_backend


def _margins(r: TableReader) -> tuple[str, float | None]:
    """``margins`` and ``count_min_share`` (only given with ``margins = "counted"``)."""
    margins = r.choice("margins", SWEEP_MARGINS, default="all")
    if margins == "counted":
        share = r.number("count_min_share", default=DEFAULT_COUNT_MIN_SHARE, gt=0.0, le=1.0)
        return margins, share
    if r.contains("count_min_share"):
        raise r.error("count_min_share", "only used with sweep.margins = 'counted'")
    return margins, None


def _axes(r: TableReader, method: str, elements: dict[str, dict[str, Any]]) -> tuple[AxisSpec, ...]:
    """The ``[[sweep.axes]]`` entries, no two setting one value."""
    if not r.contains("axes"):
        r.has("axes")
        raise r.error("axes", "at least one [[sweep.axes]] entry is required")
    axes: list[AxisSpec] = []
    claimed: dict[tuple[str, str], int] = {}
    for k, ar in enumerate(r.tables("axes")):
        axis = _axis(ar, method, elements)
        for c in sorted(_claims(axis, elements)):
            if c in claimed:
                raise ar.error(
                    "param",
                    f"sets {c[0]} of {c[1]!r}, which sweep.axes[{claimed[c]}] already sweeps",
                )
            claimed[c] = k
        axes.append(axis)
    if not axes:
        raise r.error("axes", "at least one [[sweep.axes]] entry is required")
    return tuple(axes)


def parse_sweep(
    r: TableReader,
    *,
    inverters: tuple[str, ...],
    buses: dict[str, bool],
    lines: tuple[str, ...],
    default_fidelity: str,
    mode: str,
) -> SweepSpec:
    """Parse and validate the ``[sweep]`` table.

    Parameters
    ----------
    r : TableReader
        The ``sweep`` table.
    inverters : tuple of str
        Inverter names of the config.
    buses : dict of str to bool
        Bus names, each with whether it has a load.
    lines : tuple of str
        Line names (after default naming of parallel lines).
    default_fidelity : str
        ``[model] fidelity``, the default of ``sweep.fidelity``.
    mode : str
        ``operating_point.mode``.

    Raises
    ------
    ConfigError
        Naming the key and the rule (the loader attaches the file).
    """
    elements: dict[str, dict[str, Any]] = {
        "inverter": dict.fromkeys(inverters, True),
        "bus": dict(buses),
        "line": dict.fromkeys(lines, True),
    }
    method, samples, seed = _sampling(r)
    fidelity = _fidelity(r, default_fidelity, mode)
    simulate, simulate_backend = _simulation(r)
    eigenvalues = r.boolean("eigenvalues", default=True)
    margins, count_min_share = _margins(r)
    chunk_size = _integer(r, "chunk_size", None, ge=1, le=10**7)
    out = r.string("out", default=None, max_length=4096)
    spec = SweepSpec(
        axes=_axes(r, method, elements),
        method=method,
        samples=samples,
        seed=seed,
        fidelity=fidelity,
        eigenvalues=eigenvalues,
        chunk_size=chunk_size,
        out=out,
        simulate=simulate,
        simulate_backend=simulate_backend,
        margins=margins,
        count_min_share=count_min_share,
    )
    if spec.total_points > MAX_POINTS:
        raise r.error(
            "axes", f"the grid has {spec.total_points:.3g} points (at most {MAX_POINTS:g})"
        )
    r.finish()
    return spec


__all__ = [
    "AXIS_PARAMS",
    "DISPATCH_ONLY_FIDELITIES",
    "GAIN_PARAMS",
    "OPERATING_POINT_PARAMS",
    "SWEEP_FIDELITIES",
    "SWEEP_MARGINS",
    "SWEEP_METHODS",
    "SWEEP_SIMULATION_BACKENDS",
    "AxisSpec",
    "SweepSpec",
    "parse_sweep",
]
