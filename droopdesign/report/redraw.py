"""The figures a run did not draw, drawn by ``report`` from the run's records.

A command draws the figures its user looks at first (``--figures main``); ``report`` draws the
others from what the run recorded, into its own folder, never into the run's: a time-domain
run's ``loads.png`` and ``epll.png`` (and ``response.png`` of a run that drew none) from its
``timeseries.csv`` and ``verdict.json``, a design's ``optimizer_trajectory.png`` from the
``solver.history`` of its ``design.json``.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any

from droopdesign.report.files import write_atomic
from droopdesign.report.run_figures import SIMULATION_FIGURES, read_traces, trajectory_png


def record_title(record: dict[str, Any]) -> str:
    """A run figure's title from its ``verdict.json``: system, backend, verdict."""
    verdict = str(record.get("verdict", "?")).upper()
    reasons = record.get("reasons") or []
    if verdict == "FAIL" and reasons:
        short = textwrap.shorten(str(reasons[0]), width=150, placeholder=" …")
        verdict += "\n" + "\n".join(textwrap.wrap(short, width=78))
    return f"{record.get('system', '')}: {record.get('backend', '')}, verdict {verdict}"


def missing_figures(kind: str, folder: Path, data: Any, target: Path, units: str) -> list[Path]:
    """Draw into `target` the figures of the run in `folder` that it did not write.

    Parameters
    ----------
    kind : str
        The run's kind (``simulate``, ``design``; others draw nothing).
    folder : Path
        The run's folder (read only).
    data : dict or None
        The run's record as read.
    target : Path
        The report's folder for this run's figures.
    units : {"pu", "si"}
        The figures' units.

    Returns
    -------
    list of Path
        The figures written.
    """
    if not isinstance(data, dict):
        return []
    if kind == "design":
        if (folder / "optimizer_trajectory.png").exists():
            return []
        solver = data.get("solver") if isinstance(data.get("solver"), dict) else {}
        objective = data.get("objective") if isinstance(data.get("objective"), dict) else {}
        try:
            png = trajectory_png(
                solver.get("history", []), str(data.get("method")), str(objective.get("name"))
            )
        except (TypeError, ValueError):
            return []
        return [] if png is None else [write_atomic(target / "optimizer_trajectory.png", png)]
    if kind != "simulate":
        return []
    todo = [n for n in SIMULATION_FIGURES if not (folder / n).exists()]
    got = read_traces(folder, units) if todo else None
    if got is None:
        return []
    tr, record = got
    title = record_title(record)
    paths = []
    for name in todo:
        png = SIMULATION_FIGURES[name][0](tr, title)
        if png is not None:
            paths.append(write_atomic(target / name, png))
    return paths
