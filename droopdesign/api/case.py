"""A case: one validated config with the TOML text it was read from (`load`,
`from_pandapower`).

Everything a case holds passed the config reader (`droopdesign.config.loader`), whatever it
was built from: a file, TOML text, a dict (the document a file reads to), a pandapower net, or
a table changed in Python (`Case.with_tables`): the new tables are written into the TOML text
and the whole text is read again, by the same rules as a file.
"""

from __future__ import annotations

import difflib
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from droopdesign.config import Config, config_stem, load_config, parse_config
from droopdesign.errors import ConfigError, InputError

#: The name of a case built in Python (no file), in messages and records.
PYTHON_SOURCE = "<python>"
#: Added to a file's name in messages and records once tables were set in Python.
EDITED = " (tables set in Python)"


@dataclass(frozen=True, repr=False)
class Case:
    """A validated config and its TOML text.

    Attributes
    ----------
    config : droopdesign.config.Config
        The validated config (frozen).
    text : str or None
        The TOML text it was read from (its comments kept; `with_tables` and the designed
        config edit it in place); None for a `Config` changed in Python (`as_case`).
    source : str
        The file it came from, or ``<python>``.
    warnings : tuple of str
        What an import changed or left out (`from_pandapower`), one line each.
    """

    config: Config
    text: str | None
    source: str
    warnings: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        """The system's name (``[system] name``)."""
        return self.config.system.name

    @property
    def stem(self) -> str:
        """A short name for folders: the file's stem, else the system's name made safe."""
        if self.source != PYTHON_SOURCE:
            return config_stem(self.source)
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in self.name).strip("_")
        return safe[:60] or "case"

    @property
    def document(self) -> dict[str, Any]:
        """The config document (a fresh copy: changing it changes nothing here)."""
        return tomllib.loads(self._text("document"))

    def with_tables(self, **tables: Any) -> Case:
        """The case with top-level tables replaced (``simulation={...}``, ``design={...}``,
        ``sweep={...}``; None removes one), read again by the config reader.

        Raises
        ------
        ConfigError
            A table breaking the config's rules (named as in a file: ``design.wf``).
        """
        import tomlkit

        doc = tomlkit.parse(self._text("with_tables"))
        for name, table in tables.items():
            if table is None:
                doc.pop(name, None)
            else:
                doc[name] = _plain(table)
        text = tomlkit.dumps(doc)
        where = self.config.source
        if where != PYTHON_SOURCE and not where.endswith(EDITED):
            where += EDITED
        return Case(parse_config(text, where), text, self.source, self.warnings)

    def save(self, path: str | Path) -> Path:
        """Write the TOML text to `path` (a new file; atomically); returns the path.

        Raises
        ------
        InputError
            `path` exists already.
        """
        from droopdesign._files import write_atomic

        target = Path(path)
        if target.exists() or target.is_symlink():
            raise InputError("path", "exists already; name a new file", str(target))
        return write_atomic(target, self._text("save"))

    def _text(self, what: str) -> str:
        if self.text is None:
            raise InputError(
                what,
                "this config was changed in Python and has no TOML text; build it with "
                "droopdesign.load (a file, TOML text or a dict) to change its tables",
                self.source,
            )
        return self.text

    def __repr__(self) -> str:
        c = self.config
        tables = [t for t in ("simulation", "design", "sweep") if getattr(c, t) is not None]
        return (
            f"<Case {self.name!r} from {self.source}: {len(c.buses)} buses, {len(c.lines)} "
            f"lines, {len(c.inverters)} inverters, fidelity {c.model.fidelity}"
            + (f"; [{'], ['.join(tables)}]" if tables else "")
            + ">"
        )


def _plain(value: Any) -> Any:
    """`value` as plain TOML data: dataclass values (an `EventSpec`, a `SimulationSpec`)
    written as their tables, tuples as lists."""
    from droopdesign.config import EventSpec, SimulationSpec
    from droopdesign.config.tables import event_table, simulation_table

    if isinstance(value, SimulationSpec):
        # a fidelity or measurement left at the dataclass's default is the case's own (as a
        # file's [simulation] table without them: [model] fidelity, the level's measurement)
        table = simulation_table(value)
        for key in ("fidelity", "measurement"):
            if table[key] == getattr(SimulationSpec, key):
                del table[key]
        return table
    if isinstance(value, EventSpec):
        return event_table(value)
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _from_text(text: str, source: str, warnings: tuple[str, ...] = ()) -> Case:
    """A case of TOML `text`, read by `parse_config` (named `source` in messages)."""
    return Case(parse_config(text, source), text, source, warnings)


def load(source: str | Path | Mapping[str, Any] | Case) -> Case:
    """Load a case: a config file, TOML text or a config document (a dict).

    Parameters
    ----------
    source : str, Path, dict or Case
        A path (a ``str`` without a newline, or a ``Path``), TOML text (a ``str`` with a
        newline), or the document a config file reads to (tables as dicts, arrays of tables as
        lists of dicts). A `Case` is returned as it is.

    Raises
    ------
    ConfigError
        The file, the key and the rule broken (the same messages as the command line).
    """
    if isinstance(source, Case):
        return source
    if isinstance(source, Mapping):
        from droopdesign.io.toml_write import dumps

        try:
            text = dumps(_plain(source))
        except ValueError as exc:
            raise ConfigError("", str(exc), PYTHON_SOURCE) from None
        return _from_text(text, PYTHON_SOURCE)
    if isinstance(source, str) and "\n" in source:
        return _from_text(source, PYTHON_SOURCE)
    path = Path(source)
    config = load_config(path)  # the file's checks (size, kind, UTF-8) and the reader
    return Case(config, path.read_text(encoding="utf-8"), str(path))


def _import_options(options: Mapping[str, Any]) -> Any:
    """The `ImportOptions` of keyword `options` (the ``droopdesign import`` options by their
    field names: ``frequency_droop_hz``, ``wf_rad_s``, ``ext_grid``, ``drop`` …).

    Raises
    ------
    ConfigError
        An unknown option (with the closest known one) or a bad value.
    """
    from droopdesign.io.netimport import ImportOptions

    known = [f.name for f in fields(ImportOptions)]
    for key in options:
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else f" (known: {', '.join(known)})"
            raise ConfigError(key, f"unknown import option{hint}", "from_pandapower")
    opts = dict(options)
    if "drop" in opts:
        opts["drop"] = tuple([opts["drop"]] if isinstance(opts["drop"], str) else opts["drop"])
    try:
        return ImportOptions(**opts)
    except InputError as exc:
        raise exc.with_file("from_pandapower") from None


def from_pandapower(net: Any, **options: Any) -> Case:
    """Import a pandapower net held in memory, as ``droopdesign import`` imports a file
    (docs/import.md: every gen and storage a droop inverter, a bus of sgens a grid-following
    unit, dispatched by pandapower's power flow).

    Parameters
    ----------
    net : pandapowerNet
        The net (a copy is converted; `net` is unchanged).
    **options
        The import options by the fields of `droopdesign.io.netimport.ImportOptions`:
        ``frequency_droop_hz`` (Hz at rated power), ``voltage_droop_v`` (V at rated reactive
        power), ``wf_rad_s`` (rad/s), ``voltage_kv`` (kV), ``ext_grid`` (error | inverter |
        drop), ``nominal_taps``, ``drop`` (names of `DROPPABLE`), ``name``, ``coupling_x_pu``,
        ``coupling_r_pu`` (pu of each inverter's rating), ``sgen_as`` (grid_following |
        grid_forming: what a bus of sgens becomes).

    Raises
    ------
    ConfigError
        An element that cannot be represented (named, with the option that leaves it out), an
        unknown option, or pandapower's power flow failing.
    """
    from droopdesign.io.netimport import render
    from droopdesign.io.pandapower_net import net_to_document

    opts = _import_options(options)
    try:
        result = net_to_document(net, opts, str(getattr(net, "name", "") or "pandapower net"))
    except InputError as exc:
        raise exc.with_file("from_pandapower") from None
    shown = ", ".join(f"{k}={v!r}" for k, v in options.items())
    text = render(result, f"droopdesign.from_pandapower(net{', ' if shown else ''}{shown})")
    return _from_text(text, PYTHON_SOURCE, tuple(result.warnings))


def as_case(source: Any) -> Case:
    """`source` as a `Case`: `load`'s arguments, or a validated `Config` with the text of its
    file when it is still that file's config (else without text: changed in Python, it can be
    run but not edited by `Case.with_tables`)."""
    if isinstance(source, Config):
        text = source.source_text
        if text is None:
            try:
                same = load_config(source.source) == source
                text = Path(source.source).read_text(encoding="utf-8") if same else None
            except (InputError, OSError):
                text = None
        return Case(source, text, source.source)  # type: ignore[arg-type]
    return load(source)
