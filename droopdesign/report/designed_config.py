"""The designed config: the config's own text with the designed values of every inverter
written into it (comments and layout kept; `droopdesign.io.toml_edit`), so that it loads and
analyzes to the design's eigenvalues (``droopdesign design --write-config PATH``,
``droopdesign.Design.config``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from droopdesign import __version__, names
from droopdesign.errors import InputError
from droopdesign.io.toml_edit import set_inverter_values
from droopdesign.pipeline.design import DesignRun
from droopdesign.report.files import write_atomic

#: The keys of the rows of `DesignRun.gains` in an inverter's table (Rv, Lv in its control;
#: then the outer control's parameters, `row_keys`).
GAIN_KEYS = ("kp", "kv", "wf", "control.rv_ohm", "control.lv_h")


def row_keys(run: DesignRun) -> tuple[str, ...]:
    """The key of every row of the run's gains (`GAIN_KEYS`, then ``[droop] law``'s keys)."""
    return GAIN_KEYS + tuple(names.OUTER_LAWS[run.config.droop_law])


def source_text(run: DesignRun) -> str:
    """The text the run's config was read from (its file, re-read, or the string given).

    Raises
    ------
    InputError
        The config file cannot be read any more.
    """
    cfg = run.config
    if cfg.source_text is not None:
        return cfg.source_text
    try:
        return Path(cfg.source).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(
            "--write-config", f"cannot re-read the config {cfg.source}: {exc}"
        ) from None


def designed_config_text(run: DesignRun, text: str | None = None) -> str:
    """`text` (default: the run's config text, `source_text`) with the designed values of
    every inverter (kp rad/s/W, kv V/var, wf rad/s and, where designed, Rv ohm, Lv H), a
    header comment saying what was designed and whether it validated."""
    gains = np.asarray(run.gains)
    keys = row_keys(run)
    values = {
        inv.name: {
            keys[g]: float(gains[g, i])
            for g in range(gains.shape[0])
            if inv.has_inner_loops or not keys[g].startswith("control.")
        }
        for i, inv in enumerate(run.config.inverters)
    }
    spec = run.spec
    verdict = "validated" if run.passed else f"NOT validated ({run.status})"
    header = [
        f"Designed by droopdesign {__version__}: {spec.objective} by {spec.method} at "
        f"{spec.fidelity}, {verdict};",
        f"the designed {', '.join(k.rpartition('.')[2] for k in _written(values))} "
        "of every inverter are written into its [[inverters]] table below.",
    ]
    return set_inverter_values(source_text(run) if text is None else text, values, header)


def _written(values: dict[str, dict[str, float]]) -> list[str]:
    """The keys written into some inverter's table, in row order."""
    return list(dict.fromkeys(k for row in values.values() for k in row))


def write_designed_config(run: DesignRun, path: str | Path) -> Path:
    """Write `designed_config_text` to `path` (atomically); returns the path."""
    return write_atomic(Path(path), designed_config_text(run))
