"""The ``sweep`` job: eigen-analysis of many designs, chunked, in parallel, resumable.

A sweep (the config's ``[sweep]`` table, `droopdesign.config.sweep`) is a list of points, each a
value for every axis. The points are cut into chunks of consecutive point indices; a chunk is
evaluated by `evaluate_chunk` in one vectorized call of the batched evaluator
(`droopdesign.analysis.BatchEvaluator`) per distinct operating point in it, and its results go
to one Parquet file (`droopdesign.pipeline.sweep_store`). Chunks run in this process, on a local
process pool (default) or on a Dask cluster.

Point order. Grid points enumerate the Cartesian product with the axes that move the operating
point (``load_scale``, ``impedance_scale``, ``p_w``, ``q_var``) outermost and the gain axes
innermost, each group in file order, the last varying fastest: so a chunk holds few distinct
operating points, and each is prepared once (operating point, affine bases) and shared by all
the chunk's gain values. Random and Latin-hypercube points follow the sampler; each point with
its own operating point is prepared on its own (slower: a power flow per point).

Reproducibility. The points depend only on the sweep definition (random samples are drawn in
fixed blocks of `RANDOM_BLOCK` points from ``seed``, independent of the chunk size); chunk
results depend only on the chunk's points, so a resumed sweep, a process pool and a Dask
cluster give identical files.

Columns of every chunk file: ``point`` (index), one column per axis (named by
`AxisSpec.name`), ``ok``, ``status`` (``ok``, ``no_operating_point``, ``error``), ``message``,
``stable`` (decay rate > 0), ``min_damping``, ``decay_rate`` (1/s; both over every
non-structural mode), ``least_re``, ``least_im`` (the least-damped eigenvalue, +Im of a pair,
1/s), and with ``eigenvalues = true`` ``re_k``, ``im_k`` for k = 0 … m − 1: column 0 is the
structural zero mode (exactly 0), the others sorted by real part, largest first (so ``re_1``
is ``least_re``). NaN where the point has no result.

Counted margins (``margins = "counted"``). After ``least_im``: ``min_damping_counted``,
``decay_rate_counted`` (1/s) and ``least_counted_re``, ``least_counted_im`` (the counted mode of
largest real part, +Im of a pair, 1/s), over the modes whose participation the droop and
voltage states carry at least ``count_min_share`` of (`BatchEvaluator.evaluate`'s
``count_min_share``, the definition of `droopdesign.analysis.modes.Modes.selected`): the
margins ``design`` and ``analyze`` judge. NaN where the point has no result or no mode counts.
``stable`` stays the decay rate over every mode (a network mode can destabilize a point too).

Simulation verdicts (``simulate = true``). Every point's config (the one its eigenvalues are of)
also runs the config's ``[simulation]`` scenario (`sweep_scenario`: the backend
``simulate_backend``, at the sweep's fidelity) through `run_simulation`, inside the same chunk
task: the runs parallelize as the chunks do, and a chunk file is written only once all its runs
are done. Columns, after ``least_im``: ``sim_status`` (``pass``, ``fail``, ``error``: an input
error such as no operating point, with its message in ``sim_reasons``), ``sim_reasons`` (the
verdict's reasons joined by ``"; "``, at most `SIM_REASONS_MAX` characters), ``sim_settling_s``
and ``sim_overshoot_pct`` (the largest over the inverter outputs; NaN without them),
``sim_growing`` (a well-excited identified mode with Re λ > 0, or a diverged run) and
``sim_wall_s`` (wall time of the point's run and verdict, s). Every column but ``sim_wall_s``
depends only on the point.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.analysis import BatchEvaluator
from droopdesign.analysis.modes import damping_ratio
from droopdesign.config import Config, LoadSpec, SimulationSpec
from droopdesign.config.sweep import GAIN_PARAMS, AxisSpec, SweepSpec
from droopdesign.errors import ConfigError, InputError, OperatingPointError
from droopdesign.model import system_from_config
from droopdesign.model.dynamic import build_dynamic_model, dynamic_network
from droopdesign.model.dynamic_epll import EPLL_STATES, build_epll_model, epll_spec
from droopdesign.pipeline import sweep_store as store
from droopdesign.pipeline.simulate import run_simulation, scenario_for

#: Random samples are drawn in blocks of this many points (one generator per block).
RANDOM_BLOCK = 4096
#: Default chunk size bounds (points).
DEFAULT_CHUNK_MIN, DEFAULT_CHUNK_MAX = 1000, 10_000
#: Default largest chunk of a sweep with simulations (points; a run takes ≈ 0.1–10 s).
DEFAULT_SIM_CHUNK_MAX = 50
#: Statuses of a point.
STATUSES = ("ok", "no_operating_point", "error")
#: Simulation verdicts of a point (``sim_status``).
SIM_STATUSES = ("pass", "fail", "error")
#: The simulation columns (``simulate = true``), in file order.
SIM_COLUMNS = (
    "sim_status",
    "sim_reasons",
    "sim_settling_s",
    "sim_overshoot_pct",
    "sim_growing",
    "sim_wall_s",
)
#: The counted-margin columns (``margins = "counted"``), in file order.
COUNTED_COLUMNS = (
    "min_damping_counted",
    "decay_rate_counted",
    "least_counted_re",
    "least_counted_im",
)
#: Longest ``sim_reasons`` text (characters; longer ones end in "…").
SIM_REASONS_MAX = 400
#: Figures and summaries the report layer writes next to the chunks (removed by ``restart``).
REPORT_FILES = (
    "summary.json",
    "stability_map.png",
    "margin_curve.png",
    "root_locus.png",
    "eigenvalue_cloud.png",
    "margin_histogram.png",
)


@dataclass(frozen=True)
class SweepPlan:
    """A sweep resolved against its config: the points, the chunks, the result layout.

    Attributes
    ----------
    config : Config
        The base config (with its ``[sweep]`` table).
    spec : SweepSpec
    axes : tuple of AxisSpec
        In enumeration order (operating-point axes first, then gains; see the module docstring).
    grids : tuple of ndarray
        Grid method: each axis's values, in `axes` order; empty otherwise.
    total : int
        Number of points.
    chunk_size : int
        Points per chunk (the last chunk may be shorter).
    n_modes : int
        Eigenvalues per point (state-matrix size at the sweep's fidelity).
    digest : str
        SHA-256 of the sweep definition (`definition`), recorded in the manifest.
    definition : dict
        What determines the results: the network, the model level, the sweep and, with
        ``simulate``, the simulated scenario (not the output folder, the chunk size or the
        executor).
    scenario : SimulationSpec or None
        The scenario simulated at every point (`sweep_scenario`); None without ``simulate``.
    """

    config: Config
    spec: SweepSpec
    axes: tuple[AxisSpec, ...]
    grids: tuple[np.ndarray, ...]
    total: int
    chunk_size: int
    n_modes: int
    digest: str
    definition: dict[str, Any]
    scenario: SimulationSpec | None = None

    @property
    def n_chunks(self) -> int:
        """Number of chunks."""
        return -(-self.total // self.chunk_size)

    def chunk_range(self, index: int) -> tuple[int, int]:
        """Point indices [start, stop) of chunk `index`."""
        start = index * self.chunk_size
        return start, min(start + self.chunk_size, self.total)

    @property
    def file_axes(self) -> tuple[AxisSpec, ...]:
        """The axes in file order (the column order)."""
        return self.spec.axes

    @property
    def columns(self) -> tuple[str, ...]:
        """Column names of every chunk file, in order."""
        names = ["point", *(a.name for a in self.file_axes)]
        names += ["ok", "status", "message", "stable", "min_damping", "decay_rate"]
        names += ["least_re", "least_im"]
        if self.spec.margins == "counted":
            names += list(COUNTED_COLUMNS)
        if self.scenario is not None:
            names += list(SIM_COLUMNS)
        if self.spec.eigenvalues:
            names += [f"re_{k}" for k in range(self.n_modes)]
            names += [f"im_{k}" for k in range(self.n_modes)]
        return tuple(names)


@dataclass(frozen=True)
class ChunkJob:
    """One chunk to evaluate (picklable; sent to a worker process or a Dask worker).

    Attributes
    ----------
    config : Config
    axes : tuple of AxisSpec
        Enumeration order, the column order of `values`.
    file_axes : tuple of AxisSpec
        File (column) order.
    fidelity : str
    eigenvalues : bool
    n_modes : int
    digest : str
    index, start : int
        Chunk index and its first point index.
    values : ndarray, shape (count, len(axes))
        The chunk's points.
    write_to : str or None
        Output folder: the worker writes the chunk file itself (a shared file system); None:
        the table is returned to the caller, which writes it.
    scenario : SimulationSpec or None
        Simulate this scenario at every point (the ``sim_*`` columns); None: eigenvalues only.
    count_min_share : float or None
        Also the counted-mode margins with this share (the `COUNTED_COLUMNS`); None: not.
    """

    config: Config
    axes: tuple[AxisSpec, ...]
    file_axes: tuple[AxisSpec, ...]
    fidelity: str
    eigenvalues: bool
    n_modes: int
    digest: str
    index: int
    start: int
    values: np.ndarray
    write_to: str | None = None
    scenario: SimulationSpec | None = None
    count_min_share: float | None = None


@dataclass(frozen=True)
class SweepRun:
    """What `run_sweep` did.

    Attributes
    ----------
    plan : SweepPlan
    out : Path
        The output folder.
    resumed_chunks : int
        Chunks found finished on disk (not recomputed).
    computed_chunks : int
        Chunks computed by this run.
    executor : str
        ``single``, ``process`` (N workers), ``dask-local`` or ``dask`` (with its address).
    wall_s : float
        Wall time of the run (s), setup included.
    compute_s : float
        Wall time from the first submitted chunk to the last written one (s): without the
        start of the process pool or cluster.
    resumed_points, computed_points : int
        Points found finished on disk, and computed by this run.
    """

    plan: SweepPlan
    out: Path
    resumed_chunks: int
    computed_chunks: int
    executor: str
    wall_s: float
    compute_s: float
    resumed_points: int = 0
    computed_points: int = 0


# -- the plan ----------------------------------------------------------------------------------


def axis_grid(axis: AxisSpec) -> np.ndarray:
    """The grid values of `axis` (explicit values, or `points` values linear / geometric)."""
    if axis.values is not None:
        return np.asarray(axis.values, float)
    if axis.spacing == "log":
        return np.geomspace(axis.low, axis.high, int(axis.points))
    return np.linspace(axis.low, axis.high, int(axis.points))


def _definition(
    config: Config, spec: SweepSpec, scenario: SimulationSpec | None = None
) -> dict[str, Any]:
    out = {
        "system": asdict(config.system),
        "voltage_basis": config.voltage_basis,
        "operating_point": asdict(config.operating_point),
        "buses": [asdict(b) for b in config.buses],
        "lines": [asdict(ln) for ln in config.lines],
        "inverters": [_inverter_definition(i) for i in config.inverters],
        "node_capacitance_f": config.model.node_capacitance_f,
        "sweep": {
            "method": spec.method,
            "samples": spec.samples,
            "seed": spec.seed,
            "fidelity": spec.fidelity,
            "eigenvalues": spec.eigenvalues,
            "axes": [asdict(a) for a in spec.axes],
        },
    }
    if spec.fidelity == "dynamic_network_epll":  # the level's E-PLLs set its eigenvalues
        out["epll"] = asdict(epll_spec(config))
        out["epll_harmonics"] = config.model.epll_harmonics
    if spec.margins == "counted":  # absent otherwise: "all" sweeps keep their earlier hash
        out["sweep"]["margins"] = spec.margins
        out["sweep"]["count_min_share"] = spec.count_min_share
    if scenario is not None:  # absent otherwise: eigen-only sweeps keep their earlier hash
        out["sweep"]["simulate"] = {
            "backend": spec.simulate_backend,
            "scenario": asdict(scenario),
        }
    return out


def _inverter_definition(inv: Any) -> dict[str, Any]:
    """An inverter's part of the sweep definition: the coupling fields (added later) only when
    used, so a sweep begun before they existed keeps its hash and resumes."""
    out = asdict(inv)
    for key in ("coupling_r_ohm", "coupling_x_ohm", "measure_bus"):
        if out.get(key) in (0.0, None):
            out.pop(key, None)
    return out


def sweep_scenario(config: Config, spec: SweepSpec) -> SimulationSpec:
    """The scenario a ``simulate`` sweep runs at every point.

    The config's ``[simulation]`` scenario with the backend ``sweep.simulate_backend`` and the
    fidelity ``sweep.fidelity``: the phasor backend integrates the model of that level (as
    ``droopdesign simulate --backend phasor`` does at the scenario's level), and every verdict
    compares the identified modes with the A of that level, the A of the eigenvalue columns.
    The phasor backend measures as the level does (the low-pass below ``dynamic_network_epll``,
    the E-PLLs at it); so does the EMT backend: with the E-PLLs of the ``dynamic_network_epll``
    level (`droopdesign.model.dynamic_epll.epll_spec`) at that level, else with the low-pass,
    whatever the config's ``[simulation] measurement`` says (so its verdict is judged against the
    A of the sweep's level). Every level simulates set-point steps, load steps and line trips.

    Raises
    ------
    ConfigError
        Naming ``sweep.simulate``: no ``[simulation]`` table.
    """
    if config.simulation is None:
        raise ConfigError(
            "sweep.simulate",
            "needs the config's [simulation] table (the scenario simulated at every point); "
            "add one or set simulate = false",
            config.source,
        )
    base = replace(config.simulation, fidelity=spec.fidelity)
    if spec.fidelity == "dynamic_network_epll":
        base = replace(base, epll=epll_spec(config))
    if spec.simulate_backend == "emt":
        if spec.fidelity == "dynamic_network_epll":
            base = replace(base, measurement="epll")
        else:
            base = replace(base, measurement="lowpass")
    scenario, _ = scenario_for(replace(config, simulation=base), backend=spec.simulate_backend)
    return scenario


def default_chunk_size(total: int, simulate: bool = False) -> int:
    """Points per chunk when not given: about 1 % of the sweep, within 1000 … 10 000; with
    simulations 1 % of the sweep, at most `DEFAULT_SIM_CHUNK_MAX` (short, resumable tasks)."""
    share = -(-total // 100)
    if simulate:
        return max(1, min(total, DEFAULT_SIM_CHUNK_MAX, share))
    return max(1, min(total, max(DEFAULT_CHUNK_MIN, min(DEFAULT_CHUNK_MAX, share))))


def _n_modes(config: Config, fidelity: str) -> int:
    n = len(config.inverters)
    if fidelity == "quasi_static":
        return 3 * n
    net = dynamic_network(config, config.model.node_capacitance_f)
    m = 3 * n + net.n_states
    if fidelity == "dynamic_network_epll":  # E-PLL means and ripple coefficients per inverter
        m += len(EPLL_STATES) * n * (2 * config.model.epll_harmonics + 1)
    return m


def plan_sweep(config: Config, *, chunk_size: int | None = None) -> SweepPlan:
    """Resolve the config's ``[sweep]`` table.

    Parameters
    ----------
    config : Config
        A config with a ``[sweep]`` table.
    chunk_size : int, optional
        Points per chunk (default: ``sweep.chunk_size``, else `default_chunk_size`).

    Raises
    ------
    ConfigError
        Without a ``[sweep]`` table, when the network cannot be modelled at the sweep's
        fidelity, or for ``simulate`` without a scenario it can run (`sweep_scenario`; the file
        attached).
    """
    spec = config.sweep
    if spec is None:
        raise ConfigError("sweep", "the config has no [sweep] table", config.source)
    try:
        system_from_config(config)
        n_modes = _n_modes(config, spec.fidelity)
    except InputError as exc:
        raise exc.with_file(config.source) from None
    scenario = sweep_scenario(config, spec) if spec.simulate else None
    order = [a for a in spec.axes if a.moves_operating_point]
    order += [a for a in spec.axes if not a.moves_operating_point]
    grids = tuple(frozen(axis_grid(a)) for a in order) if spec.method == "grid" else ()
    total = spec.total_points
    size = chunk_size or spec.chunk_size or default_chunk_size(total, scenario is not None)
    definition = _definition(config, spec, scenario)
    text = json.dumps(definition, sort_keys=True, allow_nan=False)
    return SweepPlan(
        config=config,
        spec=spec,
        axes=tuple(order),
        grids=grids,
        total=total,
        chunk_size=int(min(size, total)),
        n_modes=n_modes,
        digest=hashlib.sha256(text.encode("utf-8")).hexdigest(),
        definition=definition,
        scenario=scenario,
    )


def _lhs_unit(seed: int, d: int, total: int) -> np.ndarray:
    """A Latin hypercube of `total` points in [0, 1)^d: one point in each of `total` strata."""
    rng = np.random.default_rng([seed, 0x1A5])
    u = np.empty((total, d))
    for j in range(d):
        u[:, j] = (rng.permutation(total) + rng.random(total)) / total
    return u


_LHS_CACHE: dict[tuple[int, int, int], np.ndarray] = {}


def _unit_samples(plan: SweepPlan, start: int, stop: int) -> np.ndarray:
    d = len(plan.axes)
    if plan.spec.method == "lhs":
        key = (plan.spec.seed, d, plan.total)
        if key not in _LHS_CACHE:
            _LHS_CACHE.clear()
            _LHS_CACHE[key] = _lhs_unit(*key)
        return _LHS_CACHE[key][start:stop]
    first, last = start // RANDOM_BLOCK, (stop - 1) // RANDOM_BLOCK
    blocks = [
        np.random.default_rng([plan.spec.seed, b]).random((RANDOM_BLOCK, d))
        for b in range(first, last + 1)
    ]
    u = np.concatenate(blocks)
    off = start - first * RANDOM_BLOCK
    return u[off : off + (stop - start)]


def point_values(plan: SweepPlan, start: int, stop: int) -> np.ndarray:
    """Axis values of points [start, stop), shape (stop − start, len(plan.axes)).

    Columns in `plan.axes` (enumeration) order; units of each axis's param.
    """
    if not 0 <= start < stop <= plan.total:
        raise ValueError(f"point range [{start}, {stop}) outside [0, {plan.total})")
    if plan.spec.method == "grid":
        idx = np.unravel_index(np.arange(start, stop), tuple(g.size for g in plan.grids))
        return np.column_stack([g[i] for g, i in zip(plan.grids, idx, strict=True)])
    u = _unit_samples(plan, start, stop)
    out = np.empty_like(u)
    for j, a in enumerate(plan.axes):
        if a.spacing == "log":
            out[:, j] = np.exp(np.log(a.low) + u[:, j] * np.log(a.high / a.low))
        else:
            out[:, j] = a.low + u[:, j] * (a.high - a.low)
    return out


def config_at(config: Config, axes: Sequence[AxisSpec], values: Sequence[float]) -> Config:
    """The config of one point: `config` with each axis of `axes` set to its value.

    Gains and dispatch replace the inverters' values; ``load_scale`` multiplies the P and Q of
    the targeted loads; ``impedance_scale`` multiplies the targeted lines' R and X (shunt B
    unchanged).
    """
    buses, lines, invs = list(config.buses), list(config.lines), list(config.inverters)
    for axis, v in zip(axes, values, strict=True):
        v = float(v)
        if axis.param == "load_scale":
            for k, b in enumerate(buses):
                if b.load is not None and axis.target in (None, b.name):
                    buses[k] = replace(b, load=LoadSpec(p_w=b.load.p_w * v, q_var=b.load.q_var * v))
        elif axis.param == "impedance_scale":
            for k, ln in enumerate(lines):
                if axis.target in (None, ln.name):
                    lines[k] = replace(ln, r_ohm=ln.r_ohm * v, x_ohm=ln.x_ohm * v)
        else:
            for k, inv in enumerate(invs):
                if axis.target in (None, inv.name):
                    invs[k] = replace(inv, **{axis.param: v})
    return replace(config, buses=tuple(buses), lines=tuple(lines), inverters=tuple(invs))


# -- one chunk ---------------------------------------------------------------------------------

#: Per-process cache of prepared evaluators (or the error preparing one), by operating point.
_PREPARED: OrderedDict[tuple, BatchEvaluator | InputError] = OrderedDict()
_PREPARED_MAX = 32


def _prepare(job: ChunkJob, op_axes: tuple[AxisSpec, ...], key: tuple[float, ...]) -> Any:
    ck = (job.digest, job.fidelity, key)
    if ck in _PREPARED:
        _PREPARED.move_to_end(ck)
        return _PREPARED[ck]
    cfg = config_at(job.config, op_axes, key)
    try:
        system = system_from_config(cfg)
        c_node = cfg.model.node_capacitance_f
        if job.fidelity == "dynamic_network" and system.mode == "droop":
            # each design's own equilibrium is solved in the batch; no equilibrium is needed at
            # the configured gains (one without would otherwise fail the whole group)
            net = dynamic_network(cfg, node_capacitance_f=c_node)
            prepared: Any = BatchEvaluator.prepare(system, dynamic=net)
        elif job.fidelity == "dynamic_network":
            dm = build_dynamic_model(cfg, system, node_capacitance_f=c_node)
            prepared = BatchEvaluator.prepare(system, dynamic=dm)
        elif job.fidelity == "dynamic_network_epll":
            em = build_epll_model(cfg, system, node_capacitance_f=c_node)
            prepared = BatchEvaluator.prepare(system, dynamic=em)  # type: ignore[arg-type]
        else:
            prepared = BatchEvaluator.prepare(system)
    except InputError as exc:
        prepared = exc
    _PREPARED[ck] = prepared
    while len(_PREPARED) > _PREPARED_MAX:
        _PREPARED.popitem(last=False)
    return prepared


def _gains(job: ChunkJob, vals: np.ndarray, gain_cols: list[int]) -> list[np.ndarray]:
    invs = job.config.inverters
    names = [i.name for i in invs]
    out = []
    for param in GAIN_PARAMS:
        g = np.tile(np.array([getattr(i, param) for i in invs], float), (vals.shape[0], 1))
        for j in gain_cols:
            a = job.axes[j]
            if a.param == param:
                if a.target is None:
                    g[:, :] = vals[:, j : j + 1]
                else:
                    g[:, names.index(a.target)] = vals[:, j]
        out.append(g)
    return out


def _counted(res: Any) -> np.ndarray | None:
    """The `COUNTED_COLUMNS` of a `BatchResult` as one array (batch, 4), None without them."""
    if res.count_min_share is None:
        return None
    least = np.asarray(res.least_counted)
    return np.column_stack(
        [res.min_damping_counted, res.decay_rate_counted, least.real, least.imag]
    )


def _evaluate_group(
    ev: BatchEvaluator,
    kp: np.ndarray,
    kv: np.ndarray,
    wf: np.ndarray,
    count_min_share: float | None = None,
) -> Any:
    """Evaluate, isolating points whose A breaks LAPACK (non-finite) instead of failing all.

    Returns (eigenvalues, ok, bad or None, counted margins (batch, 4) or None).
    """
    opts = {"return_a": False, "count_min_share": count_min_share}
    try:
        res = ev.evaluate(kp, kv, wf, **opts)
        return res.eigenvalues, res.ok, None, _counted(res)
    except np.linalg.LinAlgError:
        rows, ok, bad = [], [], np.zeros(kp.shape[0], bool)
        counted = None if count_min_share is None else np.full((kp.shape[0], 4), np.nan)
        for b in range(kp.shape[0]):
            try:
                r = ev.evaluate(kp[b : b + 1], kv[b : b + 1], wf[b : b + 1], **opts)
                rows.append(np.asarray(r.eigenvalues)[0])
                ok.append(bool(r.ok[0]))
                if counted is not None:
                    counted[b] = _counted(r)[0]
            except np.linalg.LinAlgError:
                rows.append(None)
                ok.append(False)
                bad[b] = True
        m = max((r.size for r in rows if r is not None), default=0)
        lam = np.full((kp.shape[0], m), np.nan, complex)
        for b, r in enumerate(rows):
            if r is not None:
                lam[b] = r
        return lam, np.array(ok), bad, counted


def evaluate_chunk(job: ChunkJob) -> Any:
    """Evaluate one chunk; returns its `pyarrow.Table` (or, with `job.write_to`, writes the
    chunk file and returns its path as a string).

    Points that fail (no operating point, a non-finite state matrix) get their status and
    message and NaN results; they never raise.
    """
    import pyarrow as pa

    vals = np.asarray(job.values, float)
    count, m = vals.shape[0], job.n_modes
    op_cols = [j for j, a in enumerate(job.axes) if a.moves_operating_point]
    gain_cols = [j for j, a in enumerate(job.axes) if not a.moves_operating_point]
    op_axes = tuple(job.axes[j] for j in op_cols)
    lam = np.full((count, m), np.nan, complex)
    counted = np.full((count, len(COUNTED_COLUMNS)), np.nan)
    ok = np.zeros(count, bool)
    status = np.full(count, "ok", dtype=object)
    message = np.full(count, "", dtype=object)
    if op_cols:
        keys, inverse, counts = np.unique(
            vals[:, op_cols], axis=0, return_inverse=True, return_counts=True
        )
        order = np.argsort(np.asarray(inverse).reshape(-1), kind="stable")
        parts = np.split(order, np.cumsum(counts)[:-1])
        groups = [(tuple(keys[g]), parts[g]) for g in range(keys.shape[0])]
    else:
        groups = [((), np.arange(count))]
    for key, rows in groups:
        ev = _prepare(job, op_axes, key)
        if isinstance(ev, InputError):
            status[rows] = "no_operating_point" if isinstance(ev, OperatingPointError) else "error"
            message[rows] = f"{ev.key}: {ev.rule}" if ev.key else ev.rule
            continue
        kp, kv, wf = _gains(job, vals[rows], gain_cols)
        eig, ok_g, bad, counted_g = _evaluate_group(ev, kp, kv, wf, job.count_min_share)
        if eig.shape[1] != m:
            status[rows] = "error"
            message[rows] = f"{eig.shape[1]} eigenvalues where the sweep expects {m}"
            continue
        ok_g = np.asarray(ok_g, bool)
        lam[rows] = eig
        if counted_g is not None:
            counted[rows] = counted_g
        ok[rows] = ok_g
        failed = rows[~ok_g]
        status[failed] = "no_operating_point"
        message[failed] = "the droop power flow did not converge for these gains"
        if bad is not None and bad.any():
            status[rows[bad]] = "error"
            message[rows[bad]] = (
                "the state matrix is not finite (a gain or network value out of range)"
            )
    lam[~ok] = np.nan
    counted[~ok] = np.nan
    lam = _sorted_modes(lam)
    rest = lam[:, 1:]
    with np.errstate(invalid="ignore"):
        min_damping = np.where(ok, np.min(damping_ratio(rest), axis=1), np.nan)
    decay = -rest[:, 0].real
    cols: dict[str, Any] = {"point": np.arange(job.start, job.start + count, dtype=np.int64)}
    for a in job.file_axes:
        cols[a.name] = vals[:, job.axes.index(a)]
    cols["ok"] = ok
    cols["status"] = pa.array(status.tolist(), pa.string())
    cols["message"] = pa.array(message.tolist(), pa.string())
    cols["stable"] = ok & (decay > 0)
    cols["min_damping"] = min_damping
    cols["decay_rate"] = decay
    cols["least_re"] = rest[:, 0].real
    cols["least_im"] = rest[:, 0].imag
    if job.count_min_share is not None:
        for k, name in enumerate(COUNTED_COLUMNS):
            cols[name] = np.ascontiguousarray(counted[:, k])
    if job.scenario is not None:
        cols.update(_simulate_points(job, vals))
    if job.eigenvalues:
        for k in range(m):
            cols[f"re_{k}"] = np.ascontiguousarray(lam[:, k].real)
        for k in range(m):
            cols[f"im_{k}"] = np.ascontiguousarray(lam[:, k].imag)
    table = pa.table(cols)
    if job.write_to is not None:
        return str(store.write_chunk(job.write_to, job.index, table))
    return table


def _clip(text: str, limit: int = SIM_REASONS_MAX) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


def simulate_point(config: Config, scenario: SimulationSpec) -> dict[str, Any]:
    """Simulate `scenario` on one point's config and summarize the verdict.

    Parameters
    ----------
    config : Config
        The point's config (`config_at`).
    scenario : SimulationSpec
        The scenario (`sweep_scenario`), which replaces the config's own.

    Returns
    -------
    dict
        The point's value of every column of `SIM_COLUMNS`. An input error (no operating point,
        a network the backend cannot model) or a non-finite matrix is ``sim_status = "error"``
        with its message, never an exception.
    """
    cfg = replace(config, simulation=scenario, sweep=None)
    t0 = time.perf_counter()
    try:
        verdict = run_simulation(cfg, backend=scenario.backend).verdict
    except InputError as exc:
        reason = f"{exc.key}: {exc.rule}" if exc.key else exc.rule
        verdict = None
    except np.linalg.LinAlgError as exc:
        reason, verdict = f"linear algebra failed: {exc}", None
    wall = time.perf_counter() - t0
    if verdict is None:
        return {
            "sim_status": "error",
            "sim_reasons": _clip(reason),
            "sim_settling_s": float("nan"),
            "sim_overshoot_pct": float("nan"),
            "sim_growing": False,
            "sim_wall_s": wall,
        }
    settling = list(verdict.settling_time_s.values())
    overshoot = list(verdict.overshoot_pct.values())
    growing = verdict.simulation_status == "diverged" or any(
        (m["well_excited"] or m.get("strong", False)) and m["re"] > 0.0
        for m in verdict.identified_modes
    )
    return {
        "sim_status": "pass" if verdict.passed else "fail",
        "sim_reasons": _clip("; ".join(verdict.reasons)),
        "sim_settling_s": float(max(settling)) if settling else float("nan"),
        "sim_overshoot_pct": float(max(overshoot)) if overshoot else float("nan"),
        "sim_growing": bool(growing),
        "sim_wall_s": wall,
    }


def _simulate_points(job: ChunkJob, vals: np.ndarray) -> dict[str, Any]:
    """The simulation columns of a chunk: one run per point, in point order."""
    import pyarrow as pa

    rows = [simulate_point(config_at(job.config, job.axes, v), job.scenario) for v in vals]
    cols: dict[str, Any] = {}
    for name in SIM_COLUMNS:
        values = [r[name] for r in rows]
        if name in ("sim_status", "sim_reasons"):
            cols[name] = pa.array(values, pa.string())
        elif name == "sim_growing":
            cols[name] = np.array(values, bool)
        else:
            cols[name] = np.array(values, float)
    return cols


def _sorted_modes(lam: np.ndarray) -> np.ndarray:
    """Column 0 kept (the structural mode), the rest by real part descending, +Im first."""
    rest = lam[:, 1:]
    order = np.lexsort((-rest.imag, -rest.real), axis=-1)
    out = lam.copy()
    out[:, 1:] = np.take_along_axis(rest, order, axis=1)
    return out


# -- executors ---------------------------------------------------------------------------------


class _Single:
    """Chunks evaluated in this process, one at a time."""

    name = "single"
    slots = 1
    shared_fs = True

    def submit(self, job: ChunkJob) -> Any:
        return evaluate_chunk(job)

    @staticmethod
    def wait(pending: set) -> tuple[set, set]:  # never called: results are immediate
        return set(pending), set()

    def close(self) -> None:
        pass


def limit_blas_threads(n: int = 1) -> int:
    """Limit the OpenBLAS libraries loaded in this process to `n` threads (best effort).

    Each pool worker is one of several processes sharing the cores: OpenBLAS's own threads
    (which spin while waiting) then only compete with the other workers. Dask's workers get
    the same through ``OPENBLAS_NUM_THREADS=1`` in their environment. Returns how many
    libraries were limited (0 where none is found, e.g. not on Linux).
    """
    import ctypes

    try:
        with open("/proc/self/maps", encoding="utf-8") as fh:
            paths = {ln.split()[-1] for ln in fh if "openblas" in ln.lower() and ".so" in ln}
    except OSError:
        return 0
    names = [
        f"{pre}openblas_set_num_threads{suf}"
        for pre in ("", "scipy_")
        for suf in ("", "64_", "_64")
    ]
    done = 0
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in names:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn(ctypes.c_int(n))
                done += 1
                break
    return done


class _Pool:
    """A local `concurrent.futures.ProcessPoolExecutor` (single-threaded BLAS in its workers)."""

    shared_fs = True

    def __init__(self, workers: int) -> None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        if "fork" in mp.get_all_start_methods() and threading.active_count() == 1:
            ctx = mp.get_context("fork")  # fast, and safe while this process has one thread
        else:
            ctx = mp.get_context("forkserver" if os.name == "posix" else "spawn")
        self.ex = ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=limit_blas_threads
        )
        self.slots = 2 * workers
        self.name = f"process ({workers} workers)"

    def submit(self, job: ChunkJob) -> Any:
        return self.ex.submit(evaluate_chunk, job)

    @staticmethod
    def wait(pending: set) -> tuple[set, set]:
        from concurrent.futures import FIRST_COMPLETED, wait

        done, rest = wait(pending, return_when=FIRST_COMPLETED)
        return done, rest

    def close(self) -> None:
        self.ex.shutdown(wait=True, cancel_futures=True)


class _Dask:
    """A Dask cluster: a scheduler at `address`, or a `LocalCluster` of `local` workers."""

    def __init__(self, address: str | None, local: int | None) -> None:
        import logging

        from distributed import Client, LocalCluster

        self.cluster = None
        if address is None:
            self.cluster = LocalCluster(
                n_workers=int(local or 1),
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            self.client = Client(self.cluster)
            self.name = f"dask-local ({int(local or 1)} workers)"
            self.shared_fs = True
        else:
            try:
                self.client = Client(address, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise InputError(
                    "--scheduler", f"cannot connect to the Dask scheduler {address!r}: {exc}"
                ) from None
            self.name = f"dask ({address})"
            self.shared_fs = False  # the workers may not see this folder: results come back
        threads = sum(self.client.nthreads().values()) or 1
        self.slots = 2 * threads

    def submit(self, job: ChunkJob) -> Any:
        return self.client.submit(evaluate_chunk, job, pure=False)

    @staticmethod
    def wait(pending: set) -> tuple[set, set]:
        from distributed import wait

        res = wait(list(pending), return_when="FIRST_COMPLETED")
        return set(res.done), set(res.not_done)

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _cpu_count() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _executor(workers: int | None, scheduler: str | None, dask_local: int | None) -> Any:
    if scheduler is not None or dask_local is not None:
        return _Dask(scheduler, dask_local)
    workers = workers or _cpu_count()
    return _Single() if workers == 1 else _Pool(workers)


# -- the store ---------------------------------------------------------------------------------


def _manifest(plan: SweepPlan, complete: bool = False) -> dict[str, Any]:
    return {
        "definition_hash": plan.digest,
        "total_points": plan.total,
        "chunk_size": plan.chunk_size,
        "n_chunks": plan.n_chunks,
        "n_modes": plan.n_modes,
        "config": plan.config.source,
        "system": plan.config.system.name,
        "axes": [
            {"name": a.name, "param": a.param, "target": a.target, "unit": a.unit}
            for a in plan.file_axes
        ],
        "enumeration": [a.name for a in plan.axes],
        "simulate": plan.scenario is not None,
        "columns": list(plan.columns),
        "complete": complete,
        "definition": plan.definition,
    }


def open_store(
    plan: SweepPlan, out: str | Path, *, restart: bool = False, chunk_size_given: bool = False
) -> tuple[SweepPlan, set[int]]:
    """Prepare the output folder: a new manifest, or the existing sweep to resume.

    Returns the plan (with the existing sweep's chunk size when resuming and none was given)
    and the finished chunks.

    Raises
    ------
    InputError
        When the folder holds another sweep (changed definition or chunk size, unreadable
        manifest), unless `restart`.
    """
    out = Path(out)
    src = plan.config.source
    try:
        old = store.read_manifest(out)
    except ValueError as exc:
        if not restart:
            raise InputError(
                "sweep", f"{exc}; use --restart to start a new sweep there, or another --out", src
            ) from None
        old = None
    if restart:
        store.clear(out, REPORT_FILES)
        old = None
    if old is None:
        if store.finished_chunks(out):
            raise InputError(
                "sweep",
                f"{out} holds chunk files but no manifest; use --restart to discard them, "
                "or another --out",
                src,
            )
        store.write_manifest(out, _manifest(plan))
        return plan, set()
    if old.get("definition_hash") != plan.digest:
        raise InputError(
            "sweep",
            f"the sweep definition differs from the one in {out} (hash "
            f"{str(old.get('definition_hash'))[:12]} there, {plan.digest[:12]} now); use "
            "--restart to discard its results, or another --out",
            src,
        )
    old_size = int(old.get("chunk_size", 0))
    if old_size != plan.chunk_size:
        if chunk_size_given:
            raise InputError(
                "--chunk-size",
                f"{plan.chunk_size} differs from the chunk size {old_size} of the sweep in "
                f"{out}; leave it out to resume, or use --restart",
                src,
            )
        plan = replace(plan, chunk_size=old_size)
    store.remove_temporaries(out)
    done = {k for k in store.finished_chunks(out) if k < plan.n_chunks}
    return plan, done


def run_sweep(
    config: Config,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    dask_local: int | None = None,
    chunk_size: int | None = None,
    restart: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> SweepRun:
    """Run (or resume) the config's sweep into the folder `out`.

    Parameters
    ----------
    config : Config
        With a ``[sweep]`` table.
    out : str or Path
        Output folder: ``manifest.json`` and ``chunks/chunk-NNNNNN.parquet``.
    workers : int, optional
        Local process pool size (default: the CPUs available); 1 runs in this process.
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://host:8786``); its workers need droopdesign.
    dask_local : int, optional
        Start a Dask `LocalCluster` with this many worker processes.
    chunk_size : int, optional
        Points per chunk (default ``sweep.chunk_size`` or `default_chunk_size`; a resumed sweep
        keeps its own).
    restart : bool
        Discard the results of another sweep in `out` instead of refusing.
    progress : callable, optional
        Called as ``progress(done_points, total_points)`` after every finished chunk (and once
        at the start).

    Raises
    ------
    InputError
        A bad config, or `out` holding another sweep without `restart` (exit code 2).

    Notes
    -----
    The pool's workers are forked while the calling process has a single thread, else started
    by a fork server; Dask's are spawned. Scripts that call this from their top level should
    therefore guard it with ``if __name__ == "__main__":``, as multiprocessing requires.
    """
    t0 = time.perf_counter()
    out = Path(out)
    plan = plan_sweep(config, chunk_size=chunk_size)
    plan, done = open_store(plan, out, restart=restart, chunk_size_given=chunk_size is not None)
    sizes = [b - a for a, b in (plan.chunk_range(k) for k in range(plan.n_chunks))]
    finished = sum(sizes[k] for k in done)
    resumed = len(done)
    if progress is not None:
        progress(finished, plan.total)
    todo = [k for k in range(plan.n_chunks) if k not in done]
    computed = 0
    t1 = time.perf_counter()
    executor = "none (complete)"
    if todo:
        ex = _executor(workers, scheduler, dask_local)
        executor = ex.name
        t1 = time.perf_counter()
        try:
            queue = iter(todo)
            pending: set = set()
            owner: dict[Any, int] = {}

            def job(k: int) -> ChunkJob:
                start, stop = plan.chunk_range(k)
                return ChunkJob(
                    config=plan.config,
                    axes=plan.axes,
                    file_axes=plan.file_axes,
                    fidelity=plan.spec.fidelity,
                    eigenvalues=plan.spec.eigenvalues,
                    n_modes=plan.n_modes,
                    digest=plan.digest,
                    index=k,
                    start=start,
                    values=point_values(plan, start, stop),
                    write_to=str(out) if ex.shared_fs else None,
                    scenario=plan.scenario,
                    count_min_share=plan.spec.count_min_share,
                )

            def finish(k: int, result: Any) -> None:
                nonlocal finished, computed
                if not isinstance(result, str):
                    store.write_chunk(out, k, result)
                finished += sizes[k]
                computed += 1
                if progress is not None:
                    progress(finished, plan.total)

            if isinstance(ex, _Single):
                for k in queue:
                    finish(k, ex.submit(job(k)))
            else:
                for k in queue:
                    fut = ex.submit(job(k))
                    owner[fut] = k
                    pending.add(fut)
                    while len(pending) >= ex.slots:
                        ready, pending = ex.wait(pending)
                        for f in ready:
                            finish(owner.pop(f), f.result())
                while pending:
                    ready, pending = ex.wait(pending)
                    for f in ready:
                        finish(owner.pop(f), f.result())
        finally:
            ex.close()
    t2 = time.perf_counter()
    store.write_manifest(out, _manifest(plan, complete=True))
    return SweepRun(
        plan=plan,
        out=out,
        resumed_chunks=resumed,
        computed_chunks=computed,
        executor=executor,
        wall_s=time.perf_counter() - t0,
        compute_s=t2 - t1,
        resumed_points=sum(sizes[k] for k in done),
        computed_points=finished - sum(sizes[k] for k in done),
    )


def load_results(plan: SweepPlan, out: str | Path, columns: list[str] | None = None) -> Any:
    """The sweep's finished points as one `pyarrow.Table` (point order), `columns` only."""
    return store.read_results(out, plan.n_chunks, columns)


def read_plan(config: Config, out: str | Path) -> SweepPlan:
    """The plan of the sweep stored in `out` (its chunk size), for the config that made it.

    Raises
    ------
    InputError
        If `out` holds no sweep or another sweep.
    """
    plan = plan_sweep(config)
    try:
        old = store.read_manifest(out)
    except ValueError as exc:
        raise InputError("sweep", str(exc), config.source) from None
    if old is None or old.get("definition_hash") != plan.digest:
        raise InputError("sweep", f"{out} holds no results of this sweep", config.source)
    return replace(plan, chunk_size=int(old["chunk_size"]))
