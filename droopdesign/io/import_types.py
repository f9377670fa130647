"""The options and the result of a network import (`droopdesign.io.netimport`), shared by
the registry and the converter (`droopdesign.io.pandapower_net`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from droopdesign._text import bad_character
from droopdesign.errors import ConfigError

#: The one-line hint of a missing optional dependency.
INSTALL_HINT = 'from the droopdesign clone: python3 -m pip install -e ".[pandapower]"'

#: What becomes of an in-service external grid (an islanded config has no grid).
EXT_GRID_MODES = ("error", "inverter", "drop")
#: What an sgen becomes (`ImportOptions.sgen_as`).
SGEN_MODES = ("grid_following", "grid_forming")

#: Element tables the converter cannot represent; each may be left out with ``drop``.
UNSUPPORTED_TABLES = (
    "trafo3w",
    "ward",
    "xward",
    "dcline",
    "asymmetric_load",
    "asymmetric_sgen",
    "motor",
    "svc",
    "tcsc",
    "ssc",
    "vsc",
)

#: Everything ``drop`` may name: the unsupported tables and the buses no source supplies.
DROPPABLE = (*UNSUPPORTED_TABLES, "isolated_buses")


@dataclass(frozen=True)
class ImportOptions:
    """How a net becomes a config (docs/import.md, "Rules").

    Attributes
    ----------
    frequency_droop_hz : float or None
        Δf at rated power (Hz): kp_i = 2π·Δf / rating_i. None: 1 % of the nominal frequency.
    voltage_droop_v : float or None
        ΔV at rated reactive power (V, line-to-line rms at the config's voltage): kv_i = ΔV /
        rating_i. None: 2 % of the config's nominal voltage.
    wf_rad_s : float
        Corner of every inverter's power-measurement low-pass (rad/s).
    voltage_kv : float or None
        The voltage level every impedance is referred to (kV). None: the level holding the
        most inverters (ties: the most buses, then the lowest).
    ext_grid : str
        `EXT_GRID_MODES`: refuse an in-service external grid, make it a grid-forming inverter
        (dispatched with the slack power of the power flow), or leave it out.
    nominal_taps : bool
        Import a transformer whose ratio is off-nominal (a tap off neutral, rated voltages other
        than its buses') at its nominal ratio, with a warning, instead of refusing it.
    drop : tuple of str
        `DROPPABLE` names left out with a warning instead of refused.
    name : str or None
        The config's ``system.name``. None: the net's name, else the source's stem.
    coupling_x_pu : float
        Coupling reactance of every inverter (its output filter or virtual reactance), per unit
        of its rating at the config's voltage: X = x·V²/rating (ohm). 0: none.
    coupling_r_pu : float
        Coupling resistance of every inverter (its transformer's or filter's losses), per unit
        of its rating: R = r·V²/rating (ohm). 0: none.
    frequency_hz : float or None
        The nominal frequency of a MATPOWER case (Hz; MATPOWER files do not carry one). None:
        50 Hz there; a pandapower net's own ``f_hz`` otherwise (giving it for a pandapower net
        is refused).
    island : int or None
        Which island of a net with several (1 to N, numbered by their lowest bus index) to
        import. None: a net with several islands is refused, naming N.
    sgen_as : str
        `SGEN_MODES`: a bus whose sources are all sgens becomes a grid-following unit
        (``[inverters.grid_following]``), or a grid-forming droop inverter as gen and storage.
    """

    frequency_droop_hz: float | None = None
    voltage_droop_v: float | None = None
    wf_rad_s: float = 31.4
    voltage_kv: float | None = None
    ext_grid: str = "error"
    nominal_taps: bool = False
    drop: tuple[str, ...] = ()
    name: str | None = None
    coupling_x_pu: float = 0.0
    coupling_r_pu: float = 0.0
    frequency_hz: float | None = None
    island: int | None = None
    sgen_as: str = "grid_following"

    def __post_init__(self) -> None:
        if self.ext_grid not in EXT_GRID_MODES:
            raise ConfigError("--ext-grid", f"must be one of {', '.join(EXT_GRID_MODES)}")
        if self.sgen_as not in SGEN_MODES:
            raise ConfigError("--sgen-as", f"must be one of {', '.join(SGEN_MODES)}")
        if self.name is not None:
            bad = bad_character(self.name)
            if bad is not None:
                raise ConfigError("--name", f"{bad[1]}, got {bad[0]}")
            if not self.name.strip() or len(self.name) > 200:
                raise ConfigError("--name", "must be a non-empty name of at most 200 characters")
        for d in self.drop:
            if d not in DROPPABLE:
                raise ConfigError("--drop", f"{d!r} is not one of {', '.join(DROPPABLE)}")
        for key, v in (
            ("--frequency-droop-hz", self.frequency_droop_hz),
            ("--voltage-droop-v", self.voltage_droop_v),
            ("--wf", self.wf_rad_s),
            ("--voltage-kv", self.voltage_kv),
            ("--coupling-x-pu", self.coupling_x_pu or None),
            ("--coupling-r-pu", self.coupling_r_pu or None),
            ("--frequency-hz", self.frequency_hz),
        ):
            if v is not None and not (0 < v < 1e12):
                raise ConfigError(key, f"must be a number > 0, got {v}")
        if self.island is not None and not (isinstance(self.island, int) and self.island >= 1):
            raise ConfigError("--island", f"must be an island number ≥ 1, got {self.island}")


@dataclass(frozen=True)
class ImportResult:
    """A converted net.

    Attributes
    ----------
    document : dict
        The config document (SPEC §6), ready for `droopdesign.config.build_config`.
    warnings : tuple of str
        What was changed or left out, one line each, by element name.
    notes : tuple of str
        The rules applied (header comments of the written config).
    bus_index : dict
        Config bus name -> the net's bus index.
    angle_offset_deg : dict
        Config bus name -> the transformer phase shift between it and the reference bus
        (deg): the net's voltage angle is the config's plus this.
    reference : dict
        pandapower's power flow the config's operating point should reproduce (empty where
        none was run: an island without a slack): ``vm_pu`` and ``va_deg`` (config bus name ->
        |V| in pu of the bus's nominal voltage and the angle less the bus's shift, deg) and
        ``flow_va`` (config line name -> (P, Q) into its from end, W and var).
    """

    document: dict[str, Any]
    warnings: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    bus_index: dict[str, int] = field(default_factory=dict)
    angle_offset_deg: dict[str, float] = field(default_factory=dict)
    reference: dict[str, Any] = field(default_factory=dict)
