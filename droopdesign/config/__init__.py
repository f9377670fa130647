"""Config loading and validation (the only place user input is checked)."""

from droopdesign.config.loader import build_config, config_stem, load_config, parse_config
from droopdesign.config.types import (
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

__all__ = [
    "VOLTAGE_BASIS_SCALE",
    "BusSpec",
    "Config",
    "EpllSpec",
    "EventSpec",
    "InverterSpec",
    "LineSpec",
    "LoadSpec",
    "ModelSpec",
    "OperatingPointSpec",
    "SimulationSpec",
    "SystemSpec",
    "build_config",
    "config_stem",
    "load_config",
    "parse_config",
]
