"""The report as a document: sections of text, tables, config listings and figures, built from
the result files of a run folder and rendered by `droopdesign.report.render` (HTML, Markdown,
CSV, JSON) and `droopdesign.report.pdf`.

Every builder reads the run's JSON defensively: a missing or unexpected key is skipped with a
note, a section that cannot be built falls back to a generic listing of its data, and keys the
builder does not know are listed under "Other fields". Nothing here raises on bad run data.

Each record's sections sit beside the writer of that record (`analysis_section` beside
`analysis`, `simulation_section`, `design_section`, `sweep_section`), over the blocks and
shared parts of `droopdesign.report.blocks`; this module lays out the runs of a folder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from droopdesign.report.analysis_section import (
    _analysis_sections,
)
from droopdesign.report.blocks import (
    Document,
    Run,
    Section,
    Table,
    Text,
    _extra_files,
    _figures,
    _get,
    fnum,
    fvalue,
    generic_blocks,
)
from droopdesign.report.design_section import (
    _design_sections,
    _is_sim_record,
)
from droopdesign.report.simulation_section import (
    _simulate_sections,
)
from droopdesign.report.sweep_section import (
    _sweep_sections,
)

_BUILDERS = {
    "analyze": ("Analysis", _analysis_sections),
    "simulate": ("Simulation", _simulate_sections),
    "design": ("Design", _design_sections),
    "sweep": ("Sweep", _sweep_sections),
}


# ---------------------------------------------------------------------------------------------
# the document


def _status_of(run: Run) -> str:
    d = run.data or {}
    if run.error:
        return "unreadable"
    if run.kind == "simulate":
        return fvalue(d.get("verdict"))
    if run.kind == "design":
        v = d.get("validation")
        verdicts = []
        if isinstance(v, dict):
            verdicts = [
                f"{k} {fvalue(x.get('verdict'))}" for k, x in v.items() if _is_sim_record(x)
            ]
            if "verdict" in v and not _is_sim_record(v):
                verdicts.append(fvalue(v["verdict"]))
        tail = f"; validation {', '.join(verdicts)}" if verdicts else ""
        return fvalue(d.get("status")) + tail
    if run.kind == "analyze":
        t = d.get("trust")
        md = _get(d, "margins", "min_damping")
        head = f"min damping {fnum(md, '.4f')}"
        if isinstance(t, dict) and t.get("trusted") is False:
            head += ", quasi-static model not trusted"
        return head
    return fvalue(d.get("status")) if "status" in d else ""


def build_document(run_dir: Path, runs: list[Run], version: str) -> Document:
    """Lay out the report of the runs found in `run_dir`.

    Parameters
    ----------
    run_dir : Path
    runs : list of Run
        As found by `droopdesign.report.export.find_runs`.
    version : str
        The droopdesign version writing the report.

    Returns
    -------
    Document
    """
    notes: list[str] = []
    sink: list[dict[str, Any]] = []
    seen: dict[str, str] = {}
    systems = []
    for r in runs:
        s = (r.data or {}).get("system")
        if isinstance(s, str) and s not in systems:
            systems.append(s)
    title = "droopdesign report: " + (", ".join(systems) if systems else run_dir.name)
    overview = Table(
        ["folder", "run", "file", "system", "result", "droopdesign version"],
        [
            [
                r.rel,
                r.kind,
                r.file.name if r.file else "",
                fvalue((r.data or {}).get("system")) if r.data else "",
                _status_of(r),
                fvalue((r.data or {}).get("version", (r.data or {}).get("droopdesign_version")))
                if r.data
                else "",
            ]
            for r in runs
        ],
        f"runs found in {run_dir.name}/ and one level down",
        "runs",
    )
    sections = [Section("Runs", [overview], 2, "runs")]
    for k, run in enumerate(runs):
        anchor = f"run-{k + 1}"
        where = "" if run.rel == "." else f" in {run.rel}/"
        if run.kind == "figures":
            sections.append(Section(f"Figures{where}", [], 2, anchor))
            sections += _figures(run)
            continue
        name, builder = _BUILDERS[run.kind]
        head = f"{name}{where} ({run.file.name if run.file else ''})"
        if run.error or run.data is None:
            msg = (
                f"{run.rel}/{run.file.name if run.file else ''}: {run.error or 'no data'}; skipped"
            )
            notes.append(msg)
            sections.append(Section(head, [Text(msg, "warning")], 2, anchor))
            sections += _figures(run)
            continue
        sections.append(Section(head, _extra_files(run), 2, anchor))
        try:
            sections += builder(run, seen, sink, notes)
        except Exception as exc:  # noqa: BLE001 - fall back to the raw record
            msg = f"{head}: could not be laid out ({type(exc).__name__}: {exc})"
            notes.append(msg)
            sections.append(Section("Record", [Text(msg, "note"), *generic_blocks(run.data)]))
        sections += _figures(run)
    return Document(title, run_dir, version, runs, sections, sink, notes)
