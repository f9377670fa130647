"""Importing networks engineers keep elsewhere (pandapower, MATPOWER, shipped benchmarks) as
droopdesign configs: a registry of import formats, the options of the conversion and its result.

Every format loads its source as a pandapower net (pandapower is an optional dependency,
``pip install droopdesign[pandapower]``); one converter (`droopdesign.io.pandapower_net`) maps
that net onto the config schema (SPEC §6) by the rules of docs/import.md and names what it
cannot map. A new format is one loader (``module:function``, ``source -> net``) and one entry
in `IMPORT_FORMATS`; `tests/contract/test_import_formats.py` holds each to the same contract.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from droopdesign.errors import ConfigError
from droopdesign.io.import_types import (  # noqa: F401 - re-exported
    DROPPABLE,
    EXT_GRID_MODES,
    INSTALL_HINT,
    UNSUPPORTED_TABLES,
    ImportOptions,
    ImportResult,
)


@dataclass(frozen=True)
class ImportFormat:
    """One import format: its name, the suffixes (or names) it claims and its loader
    (``module:function`` taking the source string, returning a pandapower net; imported on
    first use)."""

    name: str
    suffixes: tuple[str, ...]
    loader: str
    description: str
    carries_frequency: bool = True  # False: the source has no nominal frequency (MATPOWER)

    def load(self, source: str) -> Any:
        """The pandapower net of `source`.

        Raises
        ------
        ConfigError
            pandapower (or a package the format needs) is not installed, or the source
            cannot be read as this format.
        """
        module, func = self.loader.split(":")
        try:
            fn: Callable[[str], Any] = getattr(importlib.import_module(module), func)
            return fn(source)
        except ImportError as exc:
            raise ConfigError(
                "",
                f"importing a {self.name} source needs a package that is not installed "
                f"({exc.name or exc}): {INSTALL_HINT}",
            ) from None


#: The registered import formats.
IMPORT_FORMATS = MappingProxyType(
    {
        "pandapower_json": ImportFormat(
            "pandapower_json",
            (".json",),
            "droopdesign.io.pandapower_net:load_json",
            "a pandapower net saved with pandapower.to_json",
        ),
        "matpower": ImportFormat(
            "matpower",
            (".m", ".mat"),
            "droopdesign.io.pandapower_net:load_matpower",
            "a MATPOWER case file, read by pandapower.converter.from_mpc",
            carries_frequency=False,
        ),
        "builtin": ImportFormat(
            "builtin",
            ("cigre_lv",),
            "droopdesign.io.cigre:load_builtin",
            "a shipped benchmark by name: cigre_lv (docs/import.md)",
        ),
    }
)


def import_format_for(source: str, name: str | None = None) -> ImportFormat:
    """The import format of `source`: `name` if given, else by the file suffix (a builtin
    benchmark by its name).

    Raises
    ------
    ConfigError
        An unknown format name, or a source no format claims.
    """
    if name is not None:
        if name not in IMPORT_FORMATS:
            raise ConfigError("--format", f"unknown format {name!r}; known: {_known()}")
        return IMPORT_FORMATS[name]
    suffix = Path(source).suffix.lower()
    for fmt in IMPORT_FORMATS.values():
        if suffix in fmt.suffixes or source in fmt.suffixes:
            return fmt
    raise ConfigError("", f"no import format reads {source!r}; known: {_known()}")


def _known() -> str:
    return "; ".join(f"{f.name} ({', '.join(f.suffixes)})" for f in IMPORT_FORMATS.values())


def import_network(
    source: str, options: ImportOptions | None = None, fmt: str | None = None
) -> ImportResult:
    """Convert the network `source` (a file, or a builtin name) into a config document.

    Raises
    ------
    ConfigError
        The source cannot be read, pandapower is missing, or an element cannot be
        represented (named, with the option that leaves it out where there is one).
    """
    form = import_format_for(source, fmt)
    if form.name != "builtin" and not Path(source).is_file():
        raise ConfigError("", "no such file")
    net = form.load(source)
    from droopdesign.io.pandapower_net import net_to_document, set_frequency

    options = options or ImportOptions()
    if options.frequency_hz is not None:
        if form.carries_frequency:
            raise ConfigError(
                "--frequency-hz",
                f"a {form.name} source carries its own frequency (f_hz = "
                f"{getattr(net, 'f_hz', '?')} Hz); --frequency-hz is for MATPOWER cases",
            )
        set_frequency(net, options.frequency_hz)
    default_name = Path(source).stem if form.name != "builtin" else source
    return net_to_document(net, options, default_name)


def render(result: ImportResult, command: str) -> str:
    """The TOML text of an imported config: the regenerating `command`, the rules and the
    warnings as header comments, then the document."""
    from droopdesign.io.toml_write import dumps

    header = [f"Imported by: {command}", "Regenerate with the same command (docs/import.md)."]
    header += list(result.notes)
    header += [f"warning: {w}" for w in result.warnings]
    return dumps(result.document, header)
