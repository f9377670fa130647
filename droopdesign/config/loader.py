"""Load and validate a droopdesign TOML config (SPEC §6), once, at the boundary."""

from __future__ import annotations

import hashlib
import sys
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Any, BinaryIO

from droopdesign import names
from droopdesign.config.design import parse_design
from droopdesign.config.inverter import read_inverter_tables, read_outer
from droopdesign.config.reader import MissingKeyError, TableReader, resolve_missing
from droopdesign.config.scenarios import NetworkNames
from droopdesign.config.sweep import parse_sweep
from droopdesign.config.types import (
    EPLL_CHAINS,
    EPLL_COMBINATIONS,
    EPLL_FILTERS,
    EPLL_INPUTS,
    EPLL_NORMALIZATIONS,
    EPLL_PHASE_LOOPS,
    EVENT_KINDS,
    FIDELITY_LEVELS,
    MEASUREMENTS,
    OPERATING_POINT_MODES,
    SIMULATION_BACKENDS,
    SIMULATION_SOLVERS,
    VOLTAGE_BASIS_SCALE,
    BusSpec,
    Config,
    EpllSpec,
    EventSpec,
    InverterSpec,
    LineSpec,
    LoadSpec,
    ModelSpec,
    OperatingPointSpec,
    SimulationSpec,
    SystemSpec,
)
from droopdesign.errors import ConfigError, InputError
from droopdesign.io import MAX_FILE_BYTES, read_document
from droopdesign.io import toml as toml_format
from droopdesign.names import EVENT_KINDS as EVENT_FACTS

GAIN_KEYS = ("kp", "kv", "wf")
#: Smallest accepted line impedance magnitude (ohm); below it the admittances lose meaning.
MIN_IMPEDANCE_OHM = 1e-6
TOP_LEVEL = (
    "system",
    "model",
    "droop",
    "operating_point",
    "buses",
    "lines",
    "inverters",
    "simulation",
    "sweep",
    "design",
)


#: The config path that means standard input, and the name it has in messages and results.
STDIN_PATH = "-"
STDIN_SOURCE = "<stdin>"


#: The fewest output steps a simulation may have (the verdict identifies modes from them).
MIN_OUTPUT_STEPS = 20
#: The most output points a simulation may have (the simulator also bounds rows × states,
#: `droopdesign.simulate.integrate.MAX_OUTPUT_VALUES`).
MAX_OUTPUT_POINTS = 2_000_000
#: The longest simulation (s): a run is integrated and checked for divergence in pieces of at
#: most 50 ms (`droopdesign.simulate.integrate.CHECK_S`; the dynamic phasor levels restart
#: CVODES at each), so this bounds a run to 20,000 pieces, whatever its solver steps.
MAX_T_END_S = 1000.0


#: Hex digits of the SHA-256 of a config read from standard input in its results folder's name.
STDIN_HASH_DIGITS = 12


def config_stem(path: str | Path, text: str | None = None) -> str:
    """The name of a config's default results folder: the file's stem; for ``-`` (standard
    input) ``stdin-`` and the first `STDIN_HASH_DIGITS` hex digits of the SHA-256 of its UTF-8
    `text` (``stdin`` without it), so that different configs piped in get different folders."""
    if str(path) != STDIN_PATH:
        return Path(path).stem
    if text is None:
        return "stdin"
    return "stdin-" + hashlib.sha256(text.encode("utf-8")).hexdigest()[:STDIN_HASH_DIGITS]


def read_stdin(stream: BinaryIO | None = None) -> str:
    """The config text on standard input (or `stream`), at most `MAX_FILE_BYTES` of UTF-8.

    Raises
    ------
    ConfigError
        Too large, or not UTF-8 (named ``<stdin>``).
    """
    stream = sys.stdin.buffer if stream is None else stream
    raw = stream.read(MAX_FILE_BYTES + 1)
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(
            "", f"config is larger than the limit of {MAX_FILE_BYTES} bytes", STDIN_SOURCE
        )
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError("", "config is not valid UTF-8 text", STDIN_SOURCE) from None


def load_config(path: str | Path) -> Config:
    """Read, parse and validate a config file.

    Parameters
    ----------
    path : str or Path
        The TOML file; ``"-"`` reads TOML from standard input (named ``<stdin>``).

    Returns
    -------
    Config

    Raises
    ------
    ConfigError
        With the file, the dotted key and the rule broken in its message.
    """
    source = str(path)
    if source == STDIN_PATH:
        return parse_config(read_stdin(), STDIN_SOURCE)
    try:
        data = read_document(path)
    except InputError as exc:
        raise exc.with_file(source) from None
    return build_config(data, source)


def parse_config(text: str, source: str = "<string>") -> Config:
    """Parse and validate config text (TOML); `source` names it in messages."""
    try:
        data = toml_format.loads(text)
    except InputError as exc:
        raise exc.with_file(source) from None
    return replace(build_config(data, source), source_text=text)


def build_config(data: dict[str, Any], source: str = "<document>") -> Config:
    """Validate a config document (from any `droopdesign.io` reader); `source` names it."""
    try:
        return _build(data, source)
    except MissingKeyError as exc:  # a misspelling, or a valid key beside a missing one
        raise resolve_missing(exc, data, lambda d: _build(d, source)).with_file(source) from None
    except InputError as exc:
        raise exc.with_file(source) from None


def _build(data: dict[str, Any], source: str) -> Config:
    root = TableReader(data)
    root.expect(TOP_LEVEL)
    system = _system(root.table("system"))
    model = _model(root.table("model", required=False))
    droop = root.table("droop", required=False)
    defaults: dict[str, Any] = {}
    basis = "line_to_line_rms"
    setpoint = names.SETPOINT_STEP
    law = names.DROOP_LAW
    if droop is not None:
        for k in GAIN_KEYS:
            if droop.has(k):
                defaults[k] = droop.number(k, gt=0.0)
        basis = droop.choice("voltage_basis", tuple(VOLTAGE_BASIS_SCALE), default=basis)
        setpoint = droop.choice("setpoint", names.SETPOINT_FORMS, default=setpoint)
        law = droop.choice("law", tuple(names.OUTER_LAWS), default=law)
        defaults["outer"] = _outer_params(droop, law)
        defaults["inner"] = read_inverter_tables(droop)
        droop.finish()
    op = _operating_point(root.table("operating_point", required=False))
    buses = tuple(_bus(r) for r in root.tables("buses"))
    lines = _name_parallel_lines([_line(r) for r in root.tables("lines", required=False)])
    inverters = tuple(_inverter(r, defaults, op.mode, law) for r in root.tables("inverters"))
    sim = root.table("simulation", required=False)
    simulation = None if sim is None else _simulation(sim, model)
    sw = root.table("sweep", required=False)
    sweep = None
    if sw is not None:
        sweep = parse_sweep(
            sw,
            inverters=tuple(i.name for i in inverters),
            buses={b.name: b.load is not None for b in buses},
            lines=tuple(ln.name for ln in lines),
            default_fidelity=model.fidelity,
            mode=op.mode,
        )
    des = root.table("design", required=False)
    design = None
    if des is not None:
        design = parse_design(
            des,
            inverter_gains={k: tuple(getattr(i, k) for i in inverters) for k in GAIN_KEYS},
            ratings_va=tuple(i.rating_va for i in inverters),
            inner_loops=tuple(i.has_inner_loops for i in inverters),
            outer_keys=names.OUTER_LAWS[law],
            default_fidelity=model.fidelity,
            fidelity_levels=FIDELITY_LEVELS,
            network=NetworkNames(
                tuple(b.name for b in buses),
                tuple((ln.name, ln.from_bus, ln.to_bus) for ln in lines),
                tuple((i.name, i.bus) for i in inverters),
            ),
            epll_wf_band=_design_epll(model, simulation).wf_band(),
        )
    root.finish()

    _check_topology(buses, lines, inverters)
    _check_grid_forming(inverters, op.mode, law)
    _check_distinct_keys(buses, lines, inverters)
    if simulation is not None:
        _check_events(simulation, buses, lines, inverters)
    return Config(
        source=source,
        system=system,
        voltage_basis=basis,
        setpoint=setpoint,
        droop_law=law,
        operating_point=op,
        buses=buses,
        lines=lines,
        inverters=inverters,
        simulation=simulation,
        model=model,
        sweep=sweep,
        design=design,
    )


def _model(r: TableReader | None) -> ModelSpec:
    d = ModelSpec()
    if r is None:
        return d
    fidelity = r.choice("fidelity", FIDELITY_LEVELS, default=d.fidelity)
    epll_keys = [k for k in ("epll", "epll_harmonics") if r.contains(k)]
    if epll_keys and fidelity != "dynamic_network_epll":
        raise r.error(epll_keys[0], "only used with fidelity = 'dynamic_network_epll'")
    er = r.table("epll", required=False)
    epll = None if er is None else _epll(er)
    spec = ModelSpec(
        fidelity=fidelity,
        node_capacitance_f=r.number("node_capacitance_f", default=d.node_capacitance_f, gt=0.0),
        trust_threshold=r.number("trust_threshold", default=d.trust_threshold, gt=0.0),
        compare_levels=r.boolean("compare_levels", default=d.compare_levels),
        epll=epll,
        epll_harmonics=_small_integer(r, "epll_harmonics", d.epll_harmonics, 0, 3),
        dense_max_states=_small_integer(r, "dense_max_states", d.dense_max_states, 10, 10**6),
        few_modes=_small_integer(r, "few_modes", d.few_modes, 4, 10**4),
        dense_memory_gib=r.number(
            "dense_memory_gib", default=d.dense_memory_gib, gt=0.0, le=1024.0
        ),
    )
    if spec.fidelity != "quasi_static" and not spec.compare_levels:
        raise r.error(
            "compare_levels",
            "false needs fidelity = 'quasi_static' (the dynamic level is the primary one)",
        )
    r.finish()
    return spec


def _design_epll(model: ModelSpec, simulation: SimulationSpec | None) -> EpllSpec:
    """The E-PLL a design's ``wf = "epll"`` band refers to: the level's (``[model] epll``, else
    ``[simulation] epll``, else the paper's), as `droopdesign.model.dynamic_epll.epll_spec`."""
    if model.epll is not None:
        return model.epll
    return simulation.epll if simulation is not None else EpllSpec()


def _epll(er: TableReader) -> EpllSpec:
    """An E-PLL table ({a0_v, k1, xi, wn_rad_s, chain, input, normalization, filter, combine,
    phase_loop}; each key defaults to the paper's value)."""
    de = EpllSpec()
    spec = EpllSpec(
        a0_v=er.number("a0_v", default=de.a0_v, gt=0.0),
        k1=er.number("k1", default=de.k1, gt=0.0),
        xi=er.number("xi", default=de.xi, gt=0.0),
        wn_rad_s=er.number("wn_rad_s", default=de.wn_rad_s, gt=0.0),
        chain=er.choice("chain", EPLL_CHAINS, default=de.chain),
        input=er.choice("input", EPLL_INPUTS, default=de.input),
        normalization=er.choice("normalization", EPLL_NORMALIZATIONS, default=de.normalization),
        filter=er.choice("filter", EPLL_FILTERS, default=de.filter),
        combine=er.choice("combine", EPLL_COMBINATIONS, default=de.combine),
        phase_loop=er.choice("phase_loop", EPLL_PHASE_LOOPS, default=de.phase_loop),
    )
    if spec.filter == EPLL_FILTERS[1] and spec.chain != EPLL_CHAINS[1]:
        raise er.error(
            "filter",
            "'epll' (the E-PLL is the filter) needs chain = 'three_phase': a single-phase "
            "E-PLL's 2ω ripple would reach the droop law unfiltered",
        )
    if spec.combine != EPLL_COMBINATIONS[0] and spec.chain != EPLL_CHAINS[1]:
        raise er.error(
            "combine",
            f"{spec.combine!r} needs chain = 'three_phase' (a single-phase E-PLL has one "
            "update, nothing to combine)",
        )
    if spec.phase_loop != EPLL_PHASE_LOOPS[0] and spec.filter != EPLL_FILTERS[1]:
        raise er.error(
            "phase_loop",
            f"{spec.phase_loop!r} (ωn tied to wf) needs filter = 'epll' (wf is the E-PLL's own "
            "bandwidth only where the E-PLL is the filter)",
        )
    er.finish()
    return spec


def _small_integer(r: TableReader, name: str, default: int, lo: int, hi: int) -> int:
    value = r.value(name, default)
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise r.error(name, f"must be an integer from {lo} to {hi}, got {value!r}")
    return int(value)


def _simulation(r: TableReader, model: ModelSpec) -> SimulationSpec:
    d = SimulationSpec()
    backend = r.choice("backend", SIMULATION_BACKENDS, default=d.backend)
    # the phasor backend runs every level, its measurement being the level's (the E-PLLs at
    # dynamic_network_epll, the low-pass below); for emt the level is the one that judges the run
    fidelity = r.choice("fidelity", FIDELITY_LEVELS, default=model.fidelity)
    # the level's measurement by default (EMT at the E-PLL level measures with its E-PLLs)
    phasor_meas = "epll" if fidelity == "dynamic_network_epll" else "lowpass"
    default_meas = phasor_meas if backend == "phasor" or phasor_meas == "epll" else d.measurement
    measurement = r.choice("measurement", MEASUREMENTS, default=default_meas)
    if backend == "phasor" and measurement != phasor_meas:
        raise r.error(
            "measurement",
            f"the phasor backend at fidelity {fidelity!r} models the "
            + (
                "E-PLLs (measurement = 'epll')"
                if phasor_meas == "epll"
                else "low-pass only (the E-PLLs at fidelity 'dynamic_network_epll'); "
                "use backend = 'emt' or that fidelity"
            ),
        )
    er = r.table("epll", required=False)
    epll = d.epll if er is None else _epll(er)
    spec = SimulationSpec(
        backend=backend,
        fidelity=fidelity,
        solver=r.choice("solver", SIMULATION_SOLVERS, default=d.solver),
        measurement=measurement,
        epll=epll,
        t_end_s=r.number("t_end_s", default=d.t_end_s, gt=0.0),
        dt_s=r.number("dt_s", default=d.dt_s, gt=0.0),
        rtol=r.number("rtol", default=d.rtol, gt=0.0, le=1e-2),
        atol=r.number("atol", default=d.atol, gt=0.0),
    )
    if spec.t_end_s > MAX_T_END_S:
        raise r.error(
            "t_end_s",
            f"must be ≤ {MAX_T_END_S:g} s, got {spec.t_end_s:g} (a run is integrated and "
            f"checked in pieces of at most 50 ms: {spec.t_end_s / 0.05:.3g} pieces, at most "
            f"{MAX_T_END_S / 0.05:.0f})",
        )
    if spec.t_end_s / spec.dt_s < MIN_OUTPUT_STEPS:
        raise r.error(
            "dt_s",
            f"must be ≤ t_end_s / {MIN_OUTPUT_STEPS} = {spec.t_end_s / MIN_OUTPUT_STEPS:g} s "
            f"(the verdict needs the response sampled), got {spec.dt_s:g}",
        )
    if spec.t_end_s / spec.dt_s > MAX_OUTPUT_POINTS:
        raise r.error(
            "dt_s",
            f"gives {spec.t_end_s / spec.dt_s:.3g} output points (at most "
            f"{MAX_OUTPUT_POINTS:.0e}: dt_s ≥ t_end_s / {MAX_OUTPUT_POINTS:.0e} = "
            f"{spec.t_end_s / MAX_OUTPUT_POINTS:.3g} s)",
        )
    events = []
    for er in r.tables("events", required=False):
        t_s = er.number("t_s", ge=0.0)
        if t_s >= spec.t_end_s:
            raise er.error("t_s", f"must be < simulation.t_end_s = {spec.t_end_s:g}, got {t_s:g}")
        present = [k for k in EVENT_KINDS if er.contains(k)]
        if not present:
            _unknown_event_kind(er)
        if len(present) != 1:
            raise er.error(
                "t_s" if not present else present[1],
                "an event needs exactly one of "
                + ", ".join(repr(k) for k in EVENT_KINDS)
                + (f", got {', '.join(present)}" if present else ""),
            )
        kind = present[0]
        if kind == "trip":
            if er.boolean("trip") is not True:
                raise er.error("trip", "must be true (a line trip)")
            value, target = 1.0, er.string("line")
        elif kind == "load_scale":
            value, target = er.number(kind, ge=0.0), er.string("bus")
        else:
            value, target = er.number(kind), er.string("inverter")
            if kind.endswith("_rel") and value <= -1.0:
                raise er.error(kind, f"must be > -1 (a relative step), got {value:g}")
        er.finish()
        events.append(EventSpec(t_s=t_s, kind=kind, target=target, value=value))
    r.finish()
    return replace(spec, events=tuple(sorted(events, key=lambda e: e.t_s)))


def simulation_from_table(config: Config, table: dict[str, Any], source: str) -> SimulationSpec:
    """The scenario of a ``[simulation]`` table for `config`, read by the same rules as a
    config file's (defaults, ranges, event kinds and targets; ``fidelity`` defaults to
    ``[model] fidelity``).

    Raises
    ------
    ConfigError
        Naming `source`, the key (``simulation.…``) and the rule broken.
    """
    try:
        root = TableReader({"simulation": table})
        spec = _simulation(root.table("simulation"), config.model)  # type: ignore[arg-type]
        _check_events(spec, config.buses, config.lines, config.inverters)
    except InputError as exc:
        raise exc.with_file(source) from None
    return spec


def check_simulation(
    config: Config, spec: SimulationSpec, source: str | None = None
) -> SimulationSpec:
    """`spec` (a scenario built in Python) checked by the rules of a config file's
    ``[simulation]`` table: written back as that table (`droopdesign.config.tables`) and read
    by `simulation_from_table`. Returns the scenario read (events in time order).

    Raises
    ------
    ConfigError
        Naming `source` (default: the config's, marked as set in Python), the key and the rule.
    """
    from droopdesign.config.tables import simulation_table

    where = source or f"{config.source} (scenario set in Python)"
    return simulation_from_table(config, simulation_table(spec), where)


def _unknown_event_kind(er: TableReader) -> None:
    """Name a key of an event without a kind that is close to one (a typo of a kind)."""
    import difflib

    for key in er.keys():
        close = difflib.get_close_matches(key, EVENT_KINDS, n=1, cutoff=0.6)
        if close and key not in ("t_s", "inverter", "bus", "line"):
            raise er.error(key, f"unknown event kind; did you mean {close[0]!r}?")


def _check_events(
    sim: SimulationSpec,
    buses: tuple[BusSpec, ...],
    lines: tuple[LineSpec, ...],
    inverters: tuple[InverterSpec, ...],
) -> None:
    names = {
        "inverter": {i.name for i in inverters},
        "bus": {b.name for b in buses},
        "line": {ln.name for ln in lines},
    }
    for k, ev in enumerate(sim.events):
        what = EVENT_FACTS[ev.kind].target
        if ev.target not in names[what]:
            known = ", ".join(repr(n) for n in sorted(names[what]))
            raise ConfigError(
                f"simulation.events[{k}].{what}", f"unknown {what} {ev.target!r} ({what}s: {known})"
            )
        if ev.kind == "load_scale" and next(b for b in buses if b.name == ev.target).load is None:
            raise ConfigError(
                f"simulation.events[{k}].bus", f"bus {ev.target!r} has no load to scale"
            )


def _system(r: TableReader) -> SystemSpec:
    spec = SystemSpec(
        name=r.string("name", default="unnamed system"),
        frequency_hz=r.number("frequency_hz", gt=0.0, le=1e6),
        voltage_v=r.number("voltage_v", ge=1.0),
    )
    r.finish()
    return spec


def _operating_point(r: TableReader | None) -> OperatingPointSpec:
    if r is None:
        return OperatingPointSpec()
    spec = OperatingPointSpec(
        mode=r.choice("mode", OPERATING_POINT_MODES),
        max_residual_rel=r.number(
            "max_residual_rel", default=OperatingPointSpec.max_residual_rel, gt=0.0
        ),
    )
    r.finish()
    return spec


def _bus(r: TableReader) -> BusSpec:
    name = r.string("name")
    load = None
    lr = r.table("load", required=False)
    if lr is not None:
        load = LoadSpec(
            p_w=lr.number("p_w", ge=0.0),
            q_var=lr.number("q_var"),
            v_v=lr.number("v_v", default=None, ge=1.0),
        )
        lr.finish()
    r.finish()
    return BusSpec(name=name, load=load)


def _line(r: TableReader) -> tuple[LineSpec, bool]:
    frm = r.string("from")
    to = r.string("to")
    explicit = r.contains("name")
    name = r.string("name", default=f"{frm}-{to}")
    spec = LineSpec(
        name=name,
        from_bus=frm,
        to_bus=to,
        r_ohm=r.number("r_ohm", ge=0.0),
        x_ohm=r.number("x_ohm", ge=0.0),
        b_siemens=r.number("b_siemens", default=0.0, ge=0.0),
        ratio=r.number("ratio", default=1.0, ge=0.01, le=100.0),
    )
    if spec.r_ohm == 0.0 and spec.x_ohm == 0.0:
        raise r.error(
            "x_ohm", "r_ohm and x_ohm are both 0 (a zero-impedance line; merge the two buses)"
        )
    if abs(complex(spec.r_ohm, spec.x_ohm)) < MIN_IMPEDANCE_OHM:
        raise r.error(
            "x_ohm",
            f"|r_ohm + j·x_ohm| must be ≥ {MIN_IMPEDANCE_OHM:g} ohm (a near-zero line; merge the buses)",
        )
    if frm == to:
        raise r.error("to", f"a line must join two different buses, both ends are {frm!r}")
    r.finish()
    return spec, explicit


def _name_parallel_lines(lines: list[tuple[LineSpec, bool]]) -> tuple[LineSpec, ...]:
    """Give parallel lines without an explicit name distinct default names ("a-b", "a-b#2")."""
    taken = {spec.name for spec, explicit in lines if explicit}
    out = []
    for spec, explicit in lines:
        if not explicit:
            name, k = spec.name, 1
            while name in taken:
                k += 1
                name = f"{spec.name}#{k}"
            spec = replace(spec, name=name)
        taken.add(spec.name)
        out.append(spec)
    return tuple(out)


def _outer_params(
    r: TableReader, law: str, defaults: dict[str, float] | None = None
) -> dict[str, float]:
    """The parameters of the outer control `law` (``[droop] law``) that `r` gives, each a
    number ≥ 0, over `defaults` (``[droop]``'s); a key of another law is refused by name."""
    out = dict(defaults or {})
    for other, keys in names.OUTER_LAWS.items():
        for key in keys:
            if other != law and key in names.OUTER_LAWS[law]:
                continue
            if other != law and r.contains(key):
                raise r.error(key, f"only used with [droop] law = {other!r}")
            if other == law and r.has(key):
                out[key] = r.number(key, ge=0.0)
    return out


def _inverter(r: TableReader, defaults: dict[str, Any], mode: str, law: str) -> InverterSpec:
    name = r.string("name")
    bus = r.string("bus")
    gains = {}
    for k in GAIN_KEYS:
        if r.has(k):
            gains[k] = r.number(k, gt=0.0)
        elif k in defaults:
            gains[k] = defaults[k]
        else:
            raise r.error(k, f"required key is missing (and [droop] has no {k} to inherit)")
    p_w = r.number("p_w")
    q_var = r.number("q_var")
    rating = r.number("rating_va", default=None, gt=0.0)
    coupling = {k: r.number(k, default=0.0, ge=0.0) for k in ("coupling_r_ohm", "coupling_x_ohm")}
    inner = read_inverter_tables(r)
    if inner["filter"] is None and "inner" in defaults:
        inner = defaults["inner"]  # [droop] filter / control, if given
    outer = read_outer(r, inner["filter"] is not None, coupling["coupling_x_ohm"] > 0)
    e0_v = f0_hz = None
    if mode == "droop":
        e0_v = r.number("e0_v", default=None, gt=0.0)
        f0_hz = r.number("f0_hz", default=None, gt=0.0)
    else:
        for k in ("e0_v", "f0_hz"):
            if r.contains(k):
                raise r.error(k, "only used with operating_point.mode = 'droop'")
    law_params = _outer_params(r, law, defaults.get("outer"))
    r.finish()
    return InverterSpec(
        name=name,
        bus=bus,
        p_w=p_w,
        q_var=q_var,
        e0_v=e0_v,
        f0_hz=f0_hz,
        rating_va=rating,
        **coupling,
        **gains,
        **inner,  # type: ignore[arg-type]
        outer=outer,
        outer_params=tuple((k, law_params.get(k, 0.0)) for k in names.OUTER_LAWS[law]),
    )


def _check_topology(
    buses: tuple[BusSpec, ...], lines: tuple[LineSpec, ...], inverters: tuple[InverterSpec, ...]
) -> None:
    _unique("buses", [b.name for b in buses])
    _unique("lines", [ln.name for ln in lines])
    _unique("inverters", [inv.name for inv in inverters])
    if not buses:
        raise ConfigError("buses", "at least one bus is required")
    if not inverters:
        raise ConfigError("inverters", "at least one inverter is required")
    names = {b.name for b in buses}
    known = ", ".join(repr(n) for n in sorted(names))
    for i, ln in enumerate(lines):
        for end, bus in (("from", ln.from_bus), ("to", ln.to_bus)):
            if bus not in names:
                raise ConfigError(f"lines[{i}].{end}", f"unknown bus {bus!r} (buses: {known})")
    owner: dict[str, str] = {}
    for i, inv in enumerate(inverters):
        if inv.bus not in names:
            raise ConfigError(f"inverters[{i}].bus", f"unknown bus {inv.bus!r} (buses: {known})")
        if inv.bus in owner:
            raise ConfigError(
                f"inverters[{i}].bus",
                f"bus {inv.bus!r} already has inverter {owner[inv.bus]!r} "
                "(one ideal voltage source per bus)",
            )
        owner[inv.bus] = inv.name
    # connectivity (breadth-first from the first bus)
    adj: dict[str, set[str]] = {b.name: set() for b in buses}
    for ln in lines:
        adj[ln.from_bus].add(ln.to_bus)
        adj[ln.to_bus].add(ln.from_bus)
    start = buses[0].name
    seen = {start}
    todo = deque([start])
    while todo:
        for nb in adj[todo.popleft()]:
            if nb not in seen:
                seen.add(nb)
                todo.append(nb)
    if len(seen) != len(buses):
        cut = ", ".join(repr(b.name) for b in buses if b.name not in seen)
        raise ConfigError(
            "lines", f"network is not connected: bus(es) {cut} cannot be reached from bus {start!r}"
        )


def _check_grid_forming(inverters: tuple[InverterSpec, ...], mode: str, law: str) -> None:
    """Refuse a network (one island: `_check_topology`) without a grid-forming inverter, a
    unit that forms no grid in ``droop`` mode (the droop power flow gives every inverter
    the droop law's steady state), and one beside a ``[droop] law`` other than the droop."""
    following = [(i, inv) for i, inv in enumerate(inverters) if not inv.forms_grid]
    if not following:
        return
    if law != names.DROOP_LAW:
        i, inv = following[0]
        raise ConfigError(
            "droop.law",
            f"{law!r} is not modelled beside grid-following units yet ({inv.name!r}, "
            f"inverters[{i}]); use law = {names.DROOP_LAW!r}",
        )
    if len(following) == len(inverters):
        names_ = ", ".join(repr(inv.name) for _, inv in following)
        raise ConfigError(
            "inverters",
            f"no grid-forming inverter: {names_} form no grid (an island needs at least one "
            "droop inverter, an entry without [inverters.grid_following])",
        )
    if mode == names.DROOP:
        i, inv = following[0]
        raise ConfigError(
            f"inverters[{i}]",
            f"{inv.name!r} forms no grid: operating_point.mode = 'droop' is not modelled with "
            "grid-following units (use mode = 'dispatch')",
        )


#: Prefix of a load's element name in results and state names (``load@<bus>.p_w``).
LOAD_PREFIX = "load@"


def _check_distinct_keys(
    buses: tuple[BusSpec, ...], lines: tuple[LineSpec, ...], inverters: tuple[InverterSpec, ...]
) -> None:
    """Reject a line or inverter named like a load (``load@<bus>`` of a bus with a load): its
    results and states would share the load's keys (``load@<bus>.p_w``, ``load@<bus>.i_d``)."""
    loads = {LOAD_PREFIX + b.name: i for i, b in enumerate(buses) if b.load is not None}
    for table, specs in (("lines", lines), ("inverters", inverters)):
        for i, spec in enumerate(specs):
            if spec.name in loads:
                j = loads[spec.name]
                raise ConfigError(
                    f"{table}[{i}].name",
                    f"{spec.name!r} is the name of the load of buses[{j}] ({buses[j].name!r}) "
                    "in results; rename one of them",
                )


def _unique(table: str, names: list[str]) -> None:
    seen: dict[str, int] = {}
    for i, n in enumerate(names):
        if n in seen:
            raise ConfigError(
                f"{table}[{i}].name", f"duplicate name {n!r} (also {table}[{seen[n]}])"
            )
        seen[n] = i
