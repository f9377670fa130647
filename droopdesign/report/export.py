"""``droopdesign report RUN_DIR``: one report of every run found in a results folder.

The run kind is told by the files present: ``analysis.json`` (analyze), ``verdict.json``
(simulate), ``design.json`` (design), ``manifest.json`` (sweep), in `RUN_DIR` itself and in its
sub-folders one level down (``results/paper_case1/`` holds ``analysis.json`` and
``simulate_emt/``, ``simulate_phasor/``, ``design/``, ``sweep/``), and in the sub-folders of those
run folders (a design's ``validate_emt/``). Every PNG of those folders is a figure of the
report, and so are the figures a run left to the report (`droopdesign.report.redraw`: drawn
from its records into the report's ``figures/``). Formats:

- ``html``: ``report.html``, one self-contained file (inline CSS, figures as data URIs, no
  script, nothing loaded from anywhere);
- ``md``: ``report.md`` with the figures copied to ``figures/`` beside it and linked relatively,
  so the folder can be moved or committed as it is;
- ``pdf``: ``report.pdf`` (headless Chromium printing the HTML, or matplotlib; see
  `droopdesign.report.pdf`);
- ``json``: ``report.json``, the runs' records as read plus the report's sections;
- ``csv``: ``eigenvalues.csv``, every eigenvalue table (and the identified modes) of the report.

Everything is written atomically to ``RUN_DIR/report/`` unless another folder is given.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from droopdesign import __version__
from droopdesign.errors import DroopDesignError, InputError
from droopdesign.report.blocks import RUN_FILES, Document, Run
from droopdesign.report.document import build_document
from droopdesign.report.files import dumps, write_atomic
from droopdesign.report.pdf import ENGINES, find_chromium, render_pdf
from droopdesign.report.redraw import missing_figures
from droopdesign.report.render import to_csv, to_html, to_json_dict, to_markdown
from droopdesign.report.run_folder import check_run_files, is_image, owning_run, read_run

#: Report formats, in the order they are written.
FORMATS = ("html", "md", "json", "csv", "pdf")

#: File name of each format.
FILE_NAMES = {
    "html": "report.html",
    "md": "report.md",
    "json": "report.json",
    "csv": "eigenvalues.csv",
    "pdf": "report.pdf",
}

_DATA_SUFFIXES = (".csv", ".parquet", ".npz", ".db", ".sqlite", ".sqlite3")
_RULE = (
    "RUN_DIR must hold analysis.json, verdict.json, design.json or manifest.json (written by "
    "analyze, simulate, design or sweep), itself or in a sub-folder one level down"
)


@dataclass
class ReportResult:
    """What `write_report` wrote.

    Attributes
    ----------
    out_dir : Path
    paths : list of Path
        The files written (the figures under figures/ included: copies for Markdown, and
        those the report drew).
    runs : list of Run
    pdf_engine : str or None
        The engine that made the PDF, None without ``pdf``.
    notes : list of str
        Sections that could not be laid out, unreadable files.
    """

    out_dir: Path
    paths: list[Path]
    runs: list[Run]
    pdf_engine: str | None = None
    notes: list[str] = field(default_factory=list)


def parse_formats(text: str | None) -> tuple[str, ...]:
    """The formats of a ``--format`` value (comma-separated; ``all`` or None: every format).

    Raises
    ------
    InputError
        For an unknown or empty format list.
    """
    if text is None or text.strip().lower() == "all":
        return FORMATS
    names = [t.strip().lower() for t in text.split(",") if t.strip()]
    names = ["md" if n == "markdown" else n for n in names]
    bad = [n for n in names if n not in FORMATS]
    if bad or not names:
        what = f"unknown format {bad[0]!r}" if bad else "no format given"
        raise InputError("--format", f"{what}; choose from {', '.join(FORMATS)} (comma-separated)")
    return tuple(f for f in FORMATS if f in names)


def _is_report_folder(folder: Path) -> bool:
    return any((folder / n).is_file() for n in ("report.html", "report.json", "report.md"))


def _read(path: Path) -> tuple[dict | None, str]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        return None, f"not readable ({exc.strerror or exc})"
    except UnicodeDecodeError:
        return None, "not UTF-8 text"
    except json.JSONDecodeError as exc:
        return None, f"not valid JSON ({exc.msg}, line {exc.lineno})"
    if not isinstance(data, dict):
        return None, f"not a JSON object (a {type(data).__name__})"
    return data, ""


def _listing(folder: Path, rel: str, notes: list[str]) -> list[Path]:
    """The folder's entries (hidden ones aside); links are never followed, only named."""
    try:
        entries = sorted(p for p in folder.iterdir() if not p.name.startswith("."))
    except OSError:
        return []
    links = [p for p in entries if p.is_symlink()]
    for p in links:
        notes.append(f"{rel}/{p.name}: a link, not followed")
    return [p for p in entries if not p.is_symlink()]


def _folder_runs(folder: Path, rel: str, notes: list[str]) -> list[Run]:
    entries = _listing(folder, rel, notes)
    pngs = []
    for p in entries:
        if p.is_file() and p.suffix.lower() == ".png":
            if is_image(p):
                pngs.append(p)
            else:
                notes.append(f"{rel}/{p.name}: not a PNG image, not embedded")
    extra = [
        p
        for p in entries
        if p.is_file() and p.suffix.lower() in _DATA_SUFFIXES and p.name not in RUN_FILES
    ]
    records = [folder / n for n in RUN_FILES if folder / n in entries and (folder / n).is_file()]
    skipped = check_run_files(folder, records + pngs, rel)
    if skipped:
        notes.append(skipped)
        return []
    if read_run(folder) is not None or owning_run(folder)[0] is not None:
        run, prefix = owning_run(folder)
        listed = run.get("files", {}) if run else {}
        extra = [p for p in extra if isinstance(listed, dict) and prefix + p.name in listed]
    if (folder / "manifest.json").is_file() and (folder / "chunks").is_dir():
        extra += sorted(  # a sweep's chunk files
            p for p in (folder / "chunks").glob("*.parquet") if not p.is_symlink()
        )
    runs = []
    for f in records:
        data, err = _read(f)
        runs.append(Run(RUN_FILES[f.name], folder, rel, f, data, err))
    sweep = next((r for r in runs if r.kind == "sweep"), None)
    summary = folder / "summary.json"
    if sweep is not None and summary.is_file() and not summary.is_symlink():
        data, err = _read(summary)
        sweep.attachments["summary.json"] = data if data is not None else f"unreadable: {err}"
    if not runs and pngs:
        runs.append(Run("figures", folder, rel, None))
    if runs:
        runs[0].figures = pngs
        runs[0].extra_files = extra
    return runs


def _is_sub(p: Path) -> bool:
    """A sub-folder to look into: a real folder (not a link), not hidden."""
    return p.is_dir() and not p.is_symlink() and not p.name.startswith(".")


def find_runs(
    run_dir: str | Path, exclude: tuple[Path, ...] = (), notes: list[str] | None = None
) -> list[Run]:
    """The runs of a results folder: its own result files first, then those of each
    sub-folder (one level down, in name order); folders in `exclude` and earlier reports are
    skipped. Links are never followed; only verified PNG images are figures; a folder with a
    ``run.json`` is reported only when its run finished and wrote every file reported (what is
    left out is said in `notes`).

    Raises
    ------
    InputError
        When `run_dir` is missing, not a folder, or holds no readable run result, or a folder
        mixes the files of two runs.
    """
    notes = [] if notes is None else notes
    path = Path(run_dir)
    if not path.exists():
        raise InputError("RUN_DIR", f"no such folder; {_RULE}", str(run_dir))
    if not path.is_dir():
        raise InputError("RUN_DIR", f"not a folder; {_RULE}", str(run_dir))
    skip = {p.resolve() for p in exclude}
    runs = _folder_runs(path, ".", notes)
    try:
        subs = sorted(p for p in path.iterdir() if _is_sub(p))
    except OSError as exc:
        raise InputError("RUN_DIR", f"not readable ({exc.strerror or exc})", str(run_dir)) from None
    for sub in subs:
        if sub.resolve() in skip or _is_report_folder(sub):
            continue
        found = _folder_runs(sub, sub.name, notes)
        runs += found
        if any(r.kind != "figures" for r in found):  # runs nested in a run (design validations)
            try:
                nested = sorted(p for p in sub.iterdir() if _is_sub(p))
            except OSError:
                nested = []
            for deep in nested:
                if deep.resolve() in skip or _is_report_folder(deep):
                    continue
                runs += _folder_runs(deep, f"{sub.name}/{deep.name}", notes)
    if not any(r.kind != "figures" for r in runs):
        why = next((f" ({n})" for n in notes if n.endswith("not reported")), "")
        raise InputError("RUN_DIR", f"no run results found{why}; {_RULE}", str(run_dir))
    if all(r.data is None for r in runs if r.kind != "figures"):
        bad = next(r for r in runs if r.kind != "figures")
        where = bad.file.relative_to(path) if bad.file else bad.rel
        raise InputError("RUN_DIR", f"no readable run result ({where}: {bad.error})", str(run_dir))
    return runs


def _figure_copies(doc: Document, out: Path) -> tuple[dict[Path, str], list[Path]]:
    links: dict[Path, str] = {}
    paths: list[Path] = []
    for run in doc.runs:
        sub = Path("figures") if run.rel == "." else Path("figures") / run.rel
        for png in run.figures:
            target = out / sub / png.name
            if target != png:  # a figure the report drew is there already
                try:
                    data = png.read_bytes()
                except OSError:
                    continue
                paths.append(write_atomic(target, data))
            links[png] = (sub / png.name).as_posix()
    return links, paths


def _draw_missing(runs: list[Run], out_dir: Path, units: str) -> list[Path]:
    """Draw the figures the runs left to the report (`droopdesign.report.redraw`) into
    ``figures/`` of the report's folder, each run's in its own sub-folder, and add them to the
    runs' figures; returns the files written."""
    paths: list[Path] = []
    for run in runs:
        sub = out_dir / "figures" / ("" if run.rel == "." else run.rel)
        drawn = missing_figures(run.kind, run.folder, run.data, sub, units)
        run.figures = [*run.figures, *drawn]
        paths += drawn
    return paths


def write_report(
    run_dir: str | Path,
    formats: tuple[str, ...] | list[str] = FORMATS,
    out: str | Path | None = None,
    pdf_engine: str = "auto",
    figure_units: str = "pu",
) -> ReportResult:
    """Write the report of a results folder.

    Parameters
    ----------
    run_dir : str or Path
        A folder written by analyze, simulate, design or sweep (or one holding such folders).
    formats : sequence of str
        Any of ``html``, ``md``, ``json``, ``csv``, ``pdf``.
    out : str or Path, optional
        Output folder (default ``RUN_DIR/report/``).
    pdf_engine : str
        ``auto`` (Chromium if found, else matplotlib), ``chromium`` or ``matplotlib``.
    figure_units : {"pu", "si"}
        Units of the figures the report draws itself for html, md and pdf: those a run did
        not draw (`droopdesign.report.redraw`), written to ``figures/`` of the report's folder.

    Returns
    -------
    ReportResult

    Raises
    ------
    InputError
        A bad RUN_DIR, format or PDF engine (exit code 2 at the CLI).
    DroopDesignError
        When the requested PDF engine fails.
    """
    requested = list(formats)
    bad = [f for f in requested if f not in FORMATS]
    if bad or not requested:
        what = f"unknown format {bad[0]!r}" if bad else "no format given"
        raise InputError("--format", f"{what}; choose from {', '.join(FORMATS)}")
    formats = tuple(f for f in FORMATS if f in requested)
    if pdf_engine not in ENGINES:
        raise InputError("--pdf-engine", f"must be one of {', '.join(ENGINES)}, got {pdf_engine!r}")
    if "pdf" in formats and pdf_engine == "chromium" and find_chromium() is None:
        raise InputError(
            "--pdf-engine",
            "chromium: no chromium or chrome binary found (install Debian's chromium, or set "
            "DROOPDESIGN_CHROMIUM to the browser's path)",
        )
    run_dir = Path(run_dir)
    out_dir = Path(out) if out is not None else run_dir / "report"
    found: list[str] = []
    runs = find_runs(run_dir, exclude=(out_dir, out_dir / "figures"), notes=found)
    paths: list[Path] = []
    if {"html", "md", "pdf"} & set(formats):  # the formats that show figures
        paths += _draw_missing(runs, out_dir, figure_units)
    doc = build_document(run_dir, runs, __version__)
    engine = None
    if "html" in formats:
        paths.append(write_atomic(out_dir / FILE_NAMES["html"], to_html(doc)))
    if "md" in formats:
        links, copies = _figure_copies(doc, out_dir)
        paths.append(write_atomic(out_dir / FILE_NAMES["md"], to_markdown(doc, links)))
        paths += copies
    if "json" in formats:
        paths.append(write_atomic(out_dir / FILE_NAMES["json"], dumps(to_json_dict(doc))))
    if "csv" in formats:
        paths.append(write_atomic(out_dir / FILE_NAMES["csv"], to_csv(doc)))
    if "pdf" in formats:
        try:
            data, engine = render_pdf(doc, to_html(doc, for_print=True), pdf_engine)
        except RuntimeError as exc:
            raise DroopDesignError(f"PDF export failed: {exc}") from None
        paths.append(write_atomic(out_dir / FILE_NAMES["pdf"], data))
    return ReportResult(out_dir, paths, runs, engine, found + list(doc.notes))
