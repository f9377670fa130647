"""The blocks of a report document (text, bullets, key-values, tables, code, figures,
sections), the formatting of values and the parts every record's section shares (the
eigenvalue table, the config listing, the figures, a section built defensively); the sections
of each record sit beside its writer (`analysis_section`, `simulation_section`,
`design_section`, `sweep_section`), the document itself in `droopdesign.report.document`."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from droopdesign.report.figures import png_description
from droopdesign.report.paper import (
    damping,
)

#: Result file of each run kind, in the order a folder's runs are reported.
RUN_FILES = {
    "analysis.json": "analyze",
    "design.json": "design",
    "verdict.json": "simulate",
    "manifest.json": "sweep",
}

#: Captions of the figures droopdesign writes, by file name, for a figure without its own
#: (the ``Description`` its PNG holds, `droopdesign.report.figures.png_description`).
FIGURE_CAPTIONS = {
    "response.png": "P, Q, droop voltage |E| and frequency of every inverter against time",
    "loads.png": "P and Q of every load against time",
    "epll.png": "the E-PLL estimates of frequency and voltage beside the droop law's own",
    "power_inverters.png": "real and reactive power of each inverter",
    "power_loads.png": "real and reactive power of each load",
    "voltage.png": "voltage amplitude of each inverter",
    "frequency.png": "frequency of each inverter",
    "eigenvalues_before_after.png": "eigenvalues before and after the design",
    "optimizer_trajectory.png": "best loss against the designs evaluated",
    "pareto_front.png": "Pareto front",
}

MISSING = "—"
_MAX_ROWS = 200


# ---------------------------------------------------------------------------------------------
# blocks


@dataclass
class Text:
    """A paragraph. `tone` is ``""``, ``"note"``, ``"warning"``, ``"pass"`` or ``"fail"``."""

    text: str
    tone: str = ""


@dataclass
class Bullets:
    """A bulleted list."""

    items: list[str]
    caption: str = ""


@dataclass
class KeyValues:
    """A two-column table of named values."""

    rows: list[tuple[str, str]]
    caption: str = ""


@dataclass
class Table:
    """A table of strings; `kind` names it for styling and tests (e.g. ``"eigenvalues"``);
    `row_tones` marks rows (``"fail"`` for an unstable eigenvalue); `collapsed` tables are
    folded in HTML (``<details>``)."""

    header: list[str]
    rows: list[list[str]]
    caption: str = ""
    kind: str = ""
    row_tones: list[str] = field(default_factory=list)
    collapsed: bool = False


@dataclass
class Code:
    """Preformatted text (a config file)."""

    text: str
    caption: str = ""
    collapsed: bool = True


@dataclass
class Figure:
    """A PNG file of the run folder; `rel` is its path relative to the run folder."""

    path: Path
    rel: str
    caption: str


Block = Text | Bullets | KeyValues | Table | Code | Figure


@dataclass
class Section:
    """A titled list of blocks; `level` 2 for a run, 3 for its parts."""

    title: str
    blocks: list[Block]
    level: int = 3
    anchor: str = ""


@dataclass
class Run:
    """One result file found in the run folder.

    Attributes
    ----------
    kind : str
        ``analyze``, ``design``, ``simulate``, ``sweep`` or ``figures`` (a folder of PNGs only).
    folder : Path
    rel : str
        The folder relative to the run folder (``"."`` for the run folder itself).
    file : Path or None
    data : dict or None
        The parsed JSON; None when it could not be read (`error` says why).
    error : str
    figures : list of Path
        PNGs of the folder (the first run of a folder carries them).
    extra_files : list of Path
        Other data files worth naming (time series, Parquet chunks).
    attachments : dict
        Other JSON files of the run by name (a sweep's ``summary.json``), parsed, or the
        reason they could not be read.
    """

    kind: str
    folder: Path
    rel: str
    file: Path | None
    data: dict[str, Any] | None = None
    error: str = ""
    figures: list[Path] = field(default_factory=list)
    extra_files: list[Path] = field(default_factory=list)
    attachments: dict[str, Any] = field(default_factory=dict)


@dataclass
class Document:
    """A whole report."""

    title: str
    run_dir: Path
    version: str
    runs: list[Run]
    sections: list[Section]
    eigen_rows: list[dict[str, Any]]
    notes: list[str]


# ---------------------------------------------------------------------------------------------
# formatting


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def fnum(x: Any, spec: str = ".4g") -> str:
    """A number formatted with `spec`; ``—`` for None or NaN; other values as text."""
    if x is None:
        return MISSING
    if isinstance(x, bool):
        return "yes" if x else "no"
    if _is_num(x):
        if isinstance(x, float) and not math.isfinite(x):
            return MISSING if math.isnan(x) else ("∞" if x > 0 else "−∞")
        try:
            return format(x, spec)
        except (TypeError, ValueError):
            return str(x)
    return fvalue(x)


def fvalue(x: Any, limit: int = 160) -> str:
    """Any JSON value as one line of text, shortened to about `limit` characters."""
    if x is None:
        return MISSING
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return fnum(x, ".6g")
    if isinstance(x, (int, str)):
        text = str(x)
    elif isinstance(x, (list, tuple)) and all(
        isinstance(v, (int, float, str, bool)) or v is None for v in x
    ):
        text = ", ".join(fvalue(v) for v in x)
    else:
        try:
            text = json.dumps(x, ensure_ascii=False, default=str)
        except (TypeError, ValueError):
            text = str(x)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def fcomplex(re: Any, im: Any, digits: int = 4) -> str:
    """``a ± bj``; only the real part when the imaginary part is (nearly) zero."""
    if not _is_num(re):
        return MISSING
    if not _is_num(im) or abs(im) < 0.5 * 10.0**-digits:
        return f"{re:.{digits}f}"
    sign = "+" if im >= 0 else "−"
    return f"{re:.{digits}f} {sign} {abs(im):.{digits}f}j"


def _get(d: Any, *keys: str, default: Any = None) -> Any:
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d


# ---------------------------------------------------------------------------------------------
# generic rendering of any JSON value


def _flat_scalars(d: dict[str, Any], prefix: str = "", depth: int = 0) -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and depth < 2 and v:
            out += _flat_scalars(v, key + ".", depth + 1)
        elif isinstance(v, list) and v and all(isinstance(e, dict) for e in v):
            continue  # a table of its own
        else:
            out.append((key, v))
    return out


def records_table(items: list[Any], caption: str = "", kind: str = "") -> Table:
    """A table from a list of objects: one column per key (in order of appearance)."""
    header: list[str] = []
    for it in items[:_MAX_ROWS]:
        if isinstance(it, dict):
            header += [k for k in it if k not in header]
    if not header:
        header = ["value"]
    rows = []
    for it in items[:_MAX_ROWS]:
        if isinstance(it, dict):
            rows.append([fvalue(it.get(k), 80) if k in it else "" for k in header])
        else:
            rows.append([fvalue(it, 80)] + [""] * (len(header) - 1))
    if len(items) > _MAX_ROWS:
        caption = f"{caption} (first {_MAX_ROWS} of {len(items)} rows)".strip()
    return Table(header, rows, caption, kind)


def generic_blocks(obj: Any, caption: str = "") -> list[Block]:
    """Blocks that show any JSON value: scalars as named values, lists of objects as tables."""
    if isinstance(obj, dict):
        if not obj:
            return [Text(f"{caption}: empty" if caption else "empty", "note")]
        blocks: list[Block] = []
        rows = [(k, fvalue(v)) for k, v in _flat_scalars(obj)]
        if rows:
            blocks.append(KeyValues(rows, caption))
        for k, v in obj.items():
            if isinstance(v, list) and v and all(isinstance(e, dict) for e in v):
                blocks.append(records_table(v, f"{caption}.{k}" if caption else k))
        return blocks
    if isinstance(obj, list):
        if obj and all(isinstance(e, dict) for e in obj):
            return [records_table(obj, caption)]
        return [KeyValues([(caption or "values", fvalue(obj, 2000))])]
    return [KeyValues([(caption or "value", fvalue(obj, 2000))])]


# ---------------------------------------------------------------------------------------------
# shared parts


def _eigen_table(
    eigs: Any, caption: str, run: Run, level: str, sink: list[dict[str, Any]]
) -> list[Block]:
    """The eigenvalue table (damping, frequency, label, dominant states with participation);
    also appends the CSV rows to `sink`."""
    if not isinstance(eigs, list) or not eigs:
        return [Text(f"{caption}: no eigenvalues recorded", "note")]
    items = [e for e in eigs if isinstance(e, dict)]
    has = {k: any(k in e for e in items) for k in ("natural_freq_hz", "label", "counted")}
    has_dom = any(e.get("dominant_states") for e in items)
    header = ["mode", "eigenvalue (1/s)", "damping", "freq (Hz)"]
    header += ["natural freq (Hz)"] if has["natural_freq_hz"] else []
    header += ["label"] if has["label"] else []
    header += ["counted"] if has["counted"] else []
    with_part = any(
        isinstance(x, dict) and "participation" in x
        for e in items
        if isinstance(e.get("dominant_states"), list)
        for x in e["dominant_states"]
    )
    if has_dom:
        header.append("dominant states (participation)" if with_part else "dominant states")
    rows, tones = [], []
    for k, e in enumerate(items):
        re, im = e.get("re"), e.get("im")
        structural = bool(e.get("structural"))
        zeta = e.get("damping")
        if zeta is None and _is_num(re) and _is_num(im) and not structural:
            zeta = damping(complex(re, im))
        freq = e.get("freq_hz")
        if freq is None and _is_num(im):
            freq = abs(im) / (2 * math.pi)
        row = [
            f"λ{k + 1}",
            fcomplex(re, im),
            "structural" if structural else fnum(zeta, ".4f"),
            fnum(freq, ".3f"),
        ]
        if has["natural_freq_hz"]:
            row.append(fnum(e.get("natural_freq_hz"), ".3f"))
        if has["label"]:
            row.append(fvalue(e.get("label")) if e.get("label") is not None else "")
        if has["counted"]:
            row.append(fvalue(e.get("counted")) if "counted" in e else "")
        dom = e.get("dominant_states")
        dom_parts = []
        if isinstance(dom, list):
            dom_parts = [
                f"{fvalue(d.get('state'))} {fnum(d.get('participation'), '.2f')}"
                if isinstance(d, dict)
                else fvalue(d, 40)
                for d in dom
            ]
        dom_text = ", ".join(dom_parts)
        if has_dom:
            row.append(dom_text)
        rows.append(row)
        unstable = _is_num(re) and re > 1e-9 and not structural
        tones.append("fail" if unstable else ("structural" if structural else ""))
        sink.append(
            {
                "run": run.rel,
                "file": run.file.name if run.file else "",
                "table": "eigenvalues",
                "level": level,
                "mode": k + 1,
                "re": re,
                "im": im,
                "damping": None if structural else zeta,
                "freq_hz": freq,
                "natural_freq_hz": e.get("natural_freq_hz"),
                "structural": e.get("structural"),
                "counted": e.get("counted"),
                "label": e.get("label"),
                "dominant_states": "; ".join(dom_parts),
            }
        )
    if len(items) < len(eigs):
        caption += f" ({len(eigs) - len(items)} malformed entries left out)"
    return [Table(header, rows, caption, "eigenvalues", tones)]


def _config_blocks(data: dict[str, Any], run: Run, seen: dict[str, str]) -> list[Block]:
    """Config path, hash and text; the text once per report (later runs refer back)."""
    cfg = data.get("config")
    version = data.get("version", data.get("droopdesign_version"))
    rows = [("droopdesign version", fvalue(version))]
    if isinstance(cfg, dict):
        rows.insert(0, ("config file", fvalue(cfg.get("path"))))
        sha = cfg.get("sha256")
        rows.insert(1, ("config SHA-256", fvalue(sha)))
        blocks: list[Block] = [KeyValues(rows)]
        if cfg.get("note"):
            blocks.append(Text(fvalue(cfg["note"]), "note"))
        text = cfg.get("text")
        if isinstance(text, str):
            key = sha if isinstance(sha, str) else text
            if key in seen:
                blocks.append(Text(f"Same config text as the run in {seen[key]}.", "note"))
            else:
                seen[key] = run.rel
                blocks.append(Code(text, "config text"))
        return blocks
    rows.insert(0, ("config file", fvalue(cfg)))
    note = "The run recorded the config's path only (no hash, no text)."
    if isinstance(cfg, str):
        import hashlib

        p = Path(cfg)
        if not p.is_absolute():
            p = Path.cwd() / p
        try:
            rows.insert(1, ("SHA-256 of that file now", hashlib.sha256(p.read_bytes()).hexdigest()))
            note += " The hash shown is of the file as it is now, which may differ from the run's."
        except OSError:
            pass
    return [KeyValues(rows), Text(note, "note")]


def _other_fields(data: dict[str, Any], known: Iterable[str]) -> list[Section]:
    known = set(known)
    rest = {k: v for k, v in data.items() if k not in known}
    if not rest:
        return []
    return [Section("Other fields", generic_blocks(rest))]


def _figures(run: Run) -> list[Section]:
    if not run.figures:
        return []
    blocks: list[Block] = []
    for p in run.figures:
        cap = png_description(p) or FIGURE_CAPTIONS.get(p.name)
        if cap is None and p.name.startswith("before_after_"):
            cap = "the response with the config's gains and the designed gains"
        cap = cap or p.stem.replace("_", " ")
        rel = p.name if run.rel == "." else f"{run.rel}/{p.name}"
        blocks.append(Figure(p, rel, f"{rel}: {cap}"))
    return [Section("Figures", blocks)]


def _size(p: Path) -> str:
    try:
        return f"{p.stat().st_size / 1e3:.1f} kB"
    except OSError:
        return "unreadable"


def _extra_files(run: Run) -> list[Block]:
    if not run.extra_files:
        return []
    items = [f"{p.name} ({_size(p)})" for p in run.extra_files[:20]]
    if len(run.extra_files) > 20:
        items.append(f"… and {len(run.extra_files) - 20} more")
    return [Bullets(items, "data files in this folder")]


def _safe(
    title: str, build: Callable[[], list[Block]], notes: list[str], fallback: Any = None
) -> Section:
    """Build one section; on any error, a note (and the generic listing of `fallback`)."""
    try:
        return Section(title, build())
    except Exception as exc:  # noqa: BLE001 - a report never crashes on odd data
        msg = f"section '{title}' could not be laid out ({type(exc).__name__}: {exc})"
        notes.append(msg)
        blocks: list[Block] = [Text(msg + ".", "note")]
        if fallback is not None:
            try:
                blocks += generic_blocks(fallback, title.lower())
            except Exception:  # noqa: BLE001
                pass
        return Section(title, blocks)
