"""Importing networks engineers keep elsewhere (pandapower, MATPOWER, shipped benchmarks) as
droopdesign configs: a registry of import formats, the options of the conversion and its result.

Every format loads its source as a pandapower net (pandapower is an optional dependency,
``pip install -e ".[pandapower]"``); one converter (`droopdesign.io.pandapower_net`) maps
that net onto the config schema (SPEC §6) by the rules of docs/import.md and names what it
cannot map. A new format is one loader (``module:function``, ``source -> net``) and one entry
in `IMPORT_FORMATS`; `tests/contract/test_import_formats.py` holds each to the same contract.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

from droopdesign._text import one_line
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
            "droopdesign.io.pandapower_json:load_json",
            "a pandapower net saved with pandapower.to_json (read without pandapower.from_json)",
        ),
        "matpower": ImportFormat(
            "matpower",
            (".m", ".mat"),
            "droopdesign.io.matpower:load_matpower",
            "a MATPOWER case file (.m text or MATLAB 5 .mat), converted by pandapower's from_mpc",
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

    The net is checked (`droopdesign.io.net_check.check_net`) before it is converted, and a
    source dispatched beyond its rating is warned about; pandapower's log lines go to the
    ``droopdesign.io`` logger, not to stderr.

    Raises
    ------
    ConfigError
        The source cannot be read, pandapower is missing, or an element cannot be
        represented (named, with the option that leaves it out where there is one).
    """
    from droopdesign.io.net_check import check_net, quiet_pandapower, rating_warnings

    form = import_format_for(source, fmt)
    try:
        with quiet_pandapower():
            net = form.load(source)
            check_net(net)
            from droopdesign.io.pandapower_net import net_to_document

            options = options or ImportOptions()
            _set_frequency(form, net, options)
            default_name = one_line(Path(source).stem if form.name != "builtin" else source)
            result = net_to_document(net, options, default_name)
    except ConfigError as exc:  # pandapower's words may span lines: one line, always
        raise ConfigError(exc.key, " ".join(exc.rule.split())) from None
    _check_finite(result.document)
    extra = tuple(rating_warnings(result.document))
    return replace(result, warnings=result.warnings + extra) if extra else result


def _check_finite(doc: Any, path: str = "") -> None:
    """Refuse a converted document holding a number that is not finite (a value of the net
    beyond what a config can hold), by its config key."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            _check_finite(v, f"{path}.{k}" if path else str(k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            _check_finite(v, f"{path}[{i}]")
    elif isinstance(doc, float) and not math.isfinite(doc):
        raise ConfigError(path, f"is {doc} after the conversion: a value of the net is too large")


def _set_frequency(form: ImportFormat, net: Any, options: ImportOptions) -> None:
    """Give a net without a frequency of its own (MATPOWER) the option's ``--frequency-hz``."""
    if options.frequency_hz is None:
        return
    from droopdesign.io.pandapower_net import set_frequency

    if form.carries_frequency:
        raise ConfigError(
            "--frequency-hz",
            f"a {form.name} source carries its own frequency (f_hz = "
            f"{getattr(net, 'f_hz', '?')} Hz); --frequency-hz is for MATPOWER cases",
        )
    set_frequency(net, options.frequency_hz)


def render(result: ImportResult, command: str) -> str:
    """The TOML text of an imported config: the regenerating `command`, the rules and the
    warnings as header comments, then the document."""
    from droopdesign.io.toml_write import dumps

    header = [f"Imported by: {command}", "Regenerate with the same command (docs/import.md)."]
    header += list(result.notes)
    header += [f"warning: {w}" for w in result.warnings]
    return dumps(result.document, [_comment(h) for h in header])


def _comment(text: str) -> str:
    """`text` as one comment line (`one_line`: a newline of a source path as ``\\n``)."""
    return one_line(text)
