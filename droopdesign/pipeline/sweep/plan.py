"""A sweep resolved against its config: the axes in enumeration order, the grids, the chunk
size, the result layout and the hash of the sweep definition (`plan_sweep`).

The definition (`SweepPlan.definition`) is what determines the results; its SHA-256 is stored
in the manifest and a stored sweep resumes only under the same hash, so it must not change for
an unchanged sweep (keys added later are left out where they take their earlier value).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.config import Config, SimulationSpec
from droopdesign.config.sweep import AxisSpec, SweepSpec
from droopdesign.errors import ConfigError, InputError
from droopdesign.model import system_from_config
from droopdesign.model.dynamic import dynamic_network
from droopdesign.model.dynamic_epll import EPLL_STATES, epll_spec
from droopdesign.pipeline.simulate import scenario_for
from droopdesign.pipeline.sweep.columns import COUNTED_COLUMNS, SIM_COLUMNS
from droopdesign.validate.metrics import METRICS_VERSION

#: Default chunk size bounds (points).
DEFAULT_CHUNK_MIN, DEFAULT_CHUNK_MAX = 1000, 10_000
#: Default largest chunk of a sweep with simulations (points; a run takes ≈ 0.1–10 s).
DEFAULT_SIM_CHUNK_MAX = 50


@dataclass(frozen=True)
class SweepPlan:
    """A sweep resolved against its config: the points, the chunks, the result layout.

    Attributes
    ----------
    config : Config
        The base config (with its ``[sweep]`` table).
    spec : SweepSpec
    axes : tuple of AxisSpec
        In enumeration order (operating-point axes first, then gains; see
        `droopdesign.pipeline.sweep`).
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
        cols = ["point", *(a.name for a in self.file_axes)]
        cols += ["ok", "status", "message", "stable", "min_damping", "decay_rate"]
        cols += ["least_re", "least_im"]
        if self.spec.margins == "counted":
            cols += list(COUNTED_COLUMNS)
        if self.scenario is not None:
            cols += list(SIM_COLUMNS)
        if self.spec.eigenvalues:
            cols += [f"re_{k}" for k in range(self.n_modes)]
            cols += [f"im_{k}" for k in range(self.n_modes)]
        return tuple(cols)


def axis_grid(axis: AxisSpec) -> np.ndarray:
    """The grid values of `axis` (explicit values, or `points` values linear / geometric), in
    the units of its param."""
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
        "buses": [_bus_definition(b) for b in config.buses],
        "lines": [_line_definition(ln) for ln in config.lines],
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
    if names.level_info(spec.fidelity).epll:  # the E-PLL gains set its eigenvalues
        out["epll"] = _epll_definition(epll_spec(config))
        out["epll_harmonics"] = config.model.epll_harmonics
    if config.droop_law != names.DROOP_LAW:  # absent for the droop: earlier sweeps' hash kept
        out["droop_law"] = config.droop_law
    if spec.margins == "counted":  # absent otherwise: "all" sweeps keep their earlier hash
        out["sweep"]["margins"] = spec.margins
        out["sweep"]["count_min_share"] = spec.count_min_share
    if scenario is not None:  # absent otherwise: eigen-only sweeps keep their earlier hash
        out["sweep"]["simulate"] = {
            "backend": spec.simulate_backend,
            "scenario": asdict(scenario),
            # the droop law the runs integrate and the metrics' definitions (docs/metrics.md):
            # a sweep simulated before either existed has other columns and does not resume
            "setpoint": config.setpoint,
            "metrics": METRICS_VERSION,
        }
    return out


def _epll_definition(spec: Any) -> dict[str, Any]:
    """The E-PLL's part of the sweep definition: ``combine`` and ``phase_loop`` (added later)
    only when not their defaults, so an E-PLL sweep begun before they existed keeps its hash."""
    out = asdict(spec)
    for key, default in (
        ("combine", names.EPLL_AVERAGE),
        ("phase_loop", names.EPLL_OWN_PHASE_LOOP),
    ):
        if out.get(key) == default:
            out.pop(key)
    return out


def _bus_definition(bus: Any) -> dict[str, Any]:
    """A bus's part of the sweep definition: a load's ``v_v`` (added later) only when given,
    so a sweep begun before it existed keeps its hash."""
    out = asdict(bus)
    if out["load"] is not None and out["load"]["v_v"] is None:
        del out["load"]["v_v"]
    return out


def _line_definition(line: Any) -> dict[str, Any]:
    """A line's part of the sweep definition: its transformer ``ratio`` (added later) only
    when not 1, so a sweep begun before it existed keeps its hash."""
    out = asdict(line)
    if out["ratio"] == 1.0:
        del out["ratio"]
    return out


def _inverter_definition(inv: Any) -> dict[str, Any]:
    """An inverter's part of the sweep definition: the coupling fields, the inner-loop tables
    and the outer control's spec and parameters (added later) only when used, so a sweep begun
    before they existed keeps its hash and resumes."""
    out = asdict(inv)
    optional = ("coupling_r_ohm", "coupling_x_ohm", "measure_bus", "filter", "control", "outer")
    for key in (*optional, "outer_params"):
        if out.get(key) in (0.0, None) or (key == "outer_params" and not out.get(key)):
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
    measurement = names.level_info(spec.fidelity).measurement
    base = replace(config.simulation, fidelity=spec.fidelity)
    if names.measures_with_epll(measurement):
        base = replace(base, epll=epll_spec(config))
    if spec.simulate_backend == names.EMT:
        base = replace(base, measurement=measurement)
    scenario, _ = scenario_for(replace(config, simulation=base), backend=spec.simulate_backend)
    return scenario


def default_chunk_size(total: int, simulate: bool = False) -> int:
    """Points per chunk when not given: about 1 % of the sweep, within 1000 … 10 000; with
    simulations 1 % of the sweep, at most `DEFAULT_SIM_CHUNK_MAX` (short, resumable tasks)."""
    share = -(-total // 100)
    if simulate:
        return max(1, min(total, DEFAULT_SIM_CHUNK_MAX, share))
    return max(1, min(total, max(DEFAULT_CHUNK_MIN, min(DEFAULT_CHUNK_MAX, share))))


def n_modes(config: Config, fidelity: str) -> int:
    """Eigenvalues per point at level `fidelity`: three droop states per inverter, the branch
    currents and node voltages (d, q) where the level has network dynamics, and the E-PLL
    means and ripple coefficients per inverter where it measures with them (with
    ``epll.filter = "epll"``: one angle per inverter instead of three droop states, the E-PLL
    means only, `droopdesign.model.epll_filter`)."""
    info = names.level_info(fidelity)
    n = len(config.inverters)
    m = 3 * n
    if info.network_dynamics:
        net = dynamic_network(config, config.model.node_capacitance_f)
        m += net.n_states
    if info.epll:
        if epll_spec(config).is_filter:  # the E-PLL is the filter
            return m - 2 * n + len(EPLL_STATES) * n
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
        modes = n_modes(config, spec.fidelity)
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
        n_modes=modes,
        digest=hashlib.sha256(text.encode("utf-8")).hexdigest(),
        definition=definition,
        scenario=scenario,
    )
