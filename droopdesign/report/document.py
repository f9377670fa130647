"""The report as a document: sections of text, tables, config listings and figures, built from
the result files of a run folder and rendered by `droopdesign.report.render` (HTML, Markdown,
CSV, JSON) and `droopdesign.report.pdf`.

Every builder reads the run's JSON defensively: a missing or unexpected key is skipped with a
note, a section that cannot be built falls back to a generic listing of its data, and keys the
builder does not know are listed under "Other fields". Nothing here raises on bad run data.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from droopdesign import names
from droopdesign.report.figures import png_description
from droopdesign.report.paper import (
    LITERAL_FIT_RAD_S,
    PAPER_GAINS,
    damping,
    match_published,
    paper_case,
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


# ---------------------------------------------------------------------------------------------
# analyze


_ANALYSIS_KNOWN = (
    "droopdesign_version",
    "version",
    "config",
    "system",
    "model",
    "states",
    "operating_point",
    "eigenvalues",
    "margins",
    "levels",
    "trust",
    "across_levels",
    "participation_states",
    "participation",
    "sensitivities",
    "sensitivity_units",
    "a_matrix",
)


def _margins_blocks(margins: Any, caption: str = "margins (structural mode excluded)") -> list:
    if not isinstance(margins, dict):
        return []
    titles = {
        "min_damping": "minimum damping ratio",
        "decay_rate_1_s": "decay rate (1/s)",
        "droop_voltage_min_damping": "minimum damping, droop/voltage modes",
        "droop_voltage_decay_rate_1_s": "decay rate (1/s), droop/voltage modes",
    }
    rows = [
        (titles.get(k, k), fnum(v, ".4f") if _is_num(v) else fvalue(v)) for k, v in margins.items()
    ]
    return [KeyValues(rows, caption)]


def _operating_point(op: Any) -> list[Block]:
    if not isinstance(op, dict):
        return [Text("no operating point recorded", "note")]
    blocks: list[Block] = [
        KeyValues(
            [
                ("mode", fvalue(op.get("mode"))),
                ("frequency (Hz)", fnum(op.get("frequency_hz"), ".6f")),
                ("largest dispatch residual (W, var)", fnum(op.get("max_residual_w_var"), ".3g")),
            ]
        )
    ]
    invs = op.get("inverters")
    if isinstance(invs, list) and invs:
        cols = [
            ("name", "inverter", None),
            ("bus", "bus", None),
            ("v_ll_rms_v", "|V| (V LL rms)", ".3f"),
            ("angle_deg", "angle (deg)", ".4f"),
            ("p_w", "P (W)", ".1f"),
            ("q_var", "Q (var)", ".1f"),
            ("p_set_w", "P set (W)", ".1f"),
            ("q_set_var", "Q set (var)", ".1f"),
            ("residual_p_w", "residual P (W)", ".3g"),
            ("residual_q_var", "residual Q (var)", ".3g"),
            ("kp_rad_s_per_w", "kp (rad/s/W)", ".4g"),
            ("kv_v_per_var", "kv (V/var)", ".4g"),
            ("wf_rad_s", "wf (rad/s)", ".4g"),
        ]
        present = [c for c in cols if any(isinstance(i, dict) and c[0] in i for i in invs)]
        rows = [
            [
                fnum(i.get(k), spec) if spec else fvalue(i.get(k))
                for k, _, spec in present
                if isinstance(i, dict)
            ]
            for i in invs
            if isinstance(i, dict)
        ]
        blocks.append(Table([c[1] for c in present], rows, "inverters", "operating-point"))
    buses = op.get("buses")
    if isinstance(buses, list) and buses:
        rows = [
            [
                fvalue(b.get("name")),
                fnum(b.get("v_ll_rms_v"), ".3f"),
                fnum(b.get("angle_deg"), ".4f"),
            ]
            for b in buses
            if isinstance(b, dict)
        ]
        blocks.append(Table(["bus", "|V| (V LL rms)", "angle (deg)"], rows, "buses"))
    return blocks


def _trust(tr: Any) -> list[Block]:
    if not isinstance(tr, dict):
        return [Text("no fidelity check recorded", "note")]
    trusted = tr.get("trusted")
    reason = fvalue(tr.get("reason"))
    if trusted is True:
        head = Text(f"The quasi-static (paper's) model can be trusted here: {reason}.", "pass")
    elif trusted is False:
        head = Text(
            "WARNING: the quasi-static (paper's) model is NOT safe for this network and these "
            f"gains: {reason}.",
            "warning",
        )
    else:
        head = Text(f"Fidelity check not conclusive: {reason}.", "note")
    rows = []
    other = tr.get("level") if isinstance(tr.get("level"), str) else names.DEFAULT_DYNAMIC_LEVEL
    for level in (names.PAPER_LEVEL, other):
        ld = _get(tr, "least_damped", level, default={})
        rows.append(
            [
                level,
                fcomplex(_get(ld, "re"), _get(ld, "im"), 3),
                fnum(_get(tr, "min_damping", level), ".4f"),
                fnum(_get(tr, "decay_rate_1_s", level), ".3f"),
            ]
        )
    table = Table(
        ["level", "least-damped droop/voltage mode (1/s)", "damping", "decay rate (1/s)"],
        rows,
        f"relative difference {fnum(tr.get('relative_difference'), '.3f')} "
        f"(threshold {fnum(tr.get('threshold'), '.3g')})",
    )
    return [head, table]


#: How the record's ``trusted`` reads in the table of every level.
_ACROSS_VERDICT = {None: "reference", True: "may be trusted", False: "NOT to be trusted"}


def _across(checks: list[Any]) -> list[Block]:
    """The least-damped counted mode on every computed level against the most faithful one
    (the analysis record's ``across_levels``)."""
    rows, tones = [], []
    for c in checks:
        c = c if isinstance(c, dict) else {}
        ld = c.get("least_damped") if isinstance(c.get("least_damped"), dict) else {}
        trusted = c.get("trusted")
        rows.append(
            [
                fvalue(c.get("level")),
                fcomplex(ld.get("re"), ld.get("im"), 3),
                fnum(c.get("min_damping"), ".4f"),
                fnum(c.get("decay_rate_1_s"), ".3f"),
                fnum(_pct(c.get("relative_difference")), ".1f"),
                _ACROSS_VERDICT.get(trusted, fvalue(trusted)),
            ]
        )
        tones.append("fail" if trusted is False else "")
    ref = next((r[0] for r, c in zip(rows, checks, strict=True) if c.get("trusted") is None), "?")
    header = [
        "level",
        "least-damped droop/voltage mode (1/s)",
        "damping",
        "decay rate (1/s)",
        "difference (%)",
        "verdict",
    ]
    caption = f"every level the config builds, against {ref} (decay rate difference)"
    return [Table(header, rows, caption, kind="across_levels", row_tones=tones)]


def _pct(x: Any) -> Any:
    return 100.0 * x if _is_num(x) else x


def _participation(data: dict[str, Any]) -> list[Block]:
    states = data.get("participation_states")
    part = data.get("participation")
    eigs = data.get("eigenvalues")
    if not isinstance(states, list) or not isinstance(part, list) or not part:
        return []
    header = ["mode", "eigenvalue (1/s)"] + [fvalue(s) for s in states]
    rows = []
    for k, row in enumerate(part[:_MAX_ROWS]):
        if not isinstance(row, list):
            continue
        e = (
            eigs[k]
            if isinstance(eigs, list) and k < len(eigs) and isinstance(eigs[k], dict)
            else {}
        )
        cells = [(f"{v:.2f}" if v >= 0.005 else "") if _is_num(v) else fvalue(v) for v in row]
        rows.append([f"λ{k + 1}", fcomplex(e.get("re"), e.get("im"), 2), *cells])
    return [
        Table(
            header,
            rows,
            "participation factors |p| / Σ|p| of each mode (rows) in each state (columns); "
            "blank below 0.005",
            "participation",
            collapsed=True,
        )
    ]


def _sensitivities(data: dict[str, Any]) -> list[Block]:
    sens = data.get("sensitivities")
    eigs = data.get("eigenvalues")
    if not isinstance(sens, list) or not sens or not isinstance(sens[0], dict):
        return [Text("eigenvalue sensitivities not recorded for this run", "note")]
    cols = [(inv, g) for inv, gs in sens[0].items() if isinstance(gs, dict) for g in gs]
    header = ["mode"] + [f"∂Re λ/∂{g} {inv}" for inv, g in cols]
    rows = []
    for k, s in enumerate(sens[:_MAX_ROWS]):
        e = (
            eigs[k]
            if isinstance(eigs, list) and k < len(eigs) and isinstance(eigs[k], dict)
            else {}
        )
        if e.get("structural"):
            continue
        rows.append([f"λ{k + 1}"] + [fnum(_get(s, inv, g, "re"), ".4g") for inv, g in cols])
    units = data.get("sensitivity_units")
    cap = "real part of the eigenvalue sensitivities"
    if isinstance(units, dict):
        cap += "; units: " + ", ".join(f"{k} {fvalue(v)}" for k, v in units.items())
    return [Table(header, rows, cap, "sensitivities", collapsed=True)]


def _paper_comparison(data: dict[str, Any]) -> list[Block] | None:
    case = paper_case(data.get("system"))
    if case is None:
        return None
    label, published = case
    eigs = _get(data, "levels", names.PAPER_LEVEL, "eigenvalues")
    if not isinstance(eigs, list) and _get(data, "model", "fidelity") == names.PAPER_LEVEL:
        eigs = data.get("eigenvalues")
    if not isinstance(eigs, list):
        return [Text("No quasi-static eigenvalues recorded: nothing to compare.", "note")]
    lam = [
        complex(e["re"], e["im"])
        for e in eigs
        if isinstance(e, dict) and _is_num(e.get("re")) and _is_num(e.get("im"))
    ]
    if len(lam) < len(published):
        return [Text("Fewer computed eigenvalues than published ones: no comparison.", "note")]
    pairs, left = match_published(lam, published)
    rows = [[fcomplex(p.real, p.imag), fcomplex(c.real, c.imag), f"{d:.3f}"] for p, c, d in pairs]
    worst = max(d for _, _, d in pairs)
    blocks: list[Block] = [
        Table(
            [
                f"published ({label})",
                "droopdesign, quasi-static (the paper's model)",
                "|Δ| (rad/s)",
            ],
            rows,
            f"the paper's {label} against the computed eigenvalues, paired to minimize the total "
            f"distance; largest difference {worst:.1f} rad/s",
            "paper-comparison",
        ),
        Text(
            "Computed but not in the published table: "
            + "; ".join(
                f"{fcomplex(z.real, z.imag, 2)} (ζ {fnum(damping(z), '.3f')})"
                for z in sorted(left, key=lambda z: -z.real)
            )
            + "."
        ),
        Text(
            "droopdesign computes the physically consistent model (S = V·I*, 480 V line-to-line "
            "rms) and does not reproduce the published values, which lack its lightly damped "
            f"pairs. A paper-literal reconstruction (eq. 15's Q sign taken as printed, loop gains "
            f"as if the network were at about 129 V, the three slowest eigenvalues left out) "
            f"comes within {LITERAL_FIT_RAD_S:.2f} rad/s of every published value; see "
            "docs/paper_comparison.md in the droopdesign repository."
        ),
    ]
    invs = _get(data, "operating_point", "inverters", default=[])
    changed = sorted(
        {
            k
            for inv in invs
            if isinstance(inv, dict)
            for k, v in PAPER_GAINS.items()
            if _is_num(inv.get(k)) and not math.isclose(inv[k], v, rel_tol=1e-9)
        }
    )
    if changed:
        blocks.append(
            Text(
                "This run's gains differ from the paper's (" + ", ".join(changed) + "): "
                "the comparison is for orientation only.",
                "warning",
            )
        )
    return blocks


def _analysis_sections(run: Run, seen: dict[str, str], sink: list, notes: list) -> list[Section]:
    d = run.data or {}
    fidelity = _get(d, "model", "fidelity", default="configured level")
    out = [
        _safe(
            "Summary",
            lambda: [
                KeyValues(
                    [
                        ("system", fvalue(d.get("system"))),
                        ("model fidelity", fvalue(_get(d, "model", "fidelity"))),
                        ("voltage basis", fvalue(_get(d, "model", "voltage_basis"))),
                        (
                            "states",
                            fnum(len(d["states"]))
                            if isinstance(d.get("states"), list)
                            else MISSING,
                        ),
                    ]
                ),
                *_margins_blocks(d.get("margins")),
            ],
            notes,
        ),
        _safe("Config and version", lambda: _config_blocks(d, run, seen), notes),
        _safe("Operating point", lambda: _operating_point(d.get("operating_point")), notes),
        _safe(
            f"Eigenvalues ({fvalue(fidelity)})",
            lambda: _eigen_table(
                d.get("eigenvalues"),
                f"eigenvalues of A at the {fvalue(fidelity)} level, damping ratio, damped "
                "frequency, label and the three states with the largest participation",
                run,
                str(fidelity),
                sink,
            ),
            notes,
        ),
    ]
    if "trust" in d:
        out.append(_safe("Fidelity check", lambda: _trust(d.get("trust")), notes))
    if isinstance(d.get("across_levels"), list) and len(d["across_levels"]) >= 3:
        out.append(_safe("Levels across", lambda: _across(d["across_levels"]), notes))
    levels = d.get("levels")
    if isinstance(levels, dict):
        for name, lv in levels.items():
            if name == fidelity or not isinstance(lv, dict):
                continue
            out.append(
                _safe(
                    f"Eigenvalues ({fvalue(name)})",
                    lambda name=name, lv=lv: (
                        _eigen_table(
                            lv.get("eigenvalues"),
                            f"eigenvalues of A at the {fvalue(name)} level"
                            + (" (the paper's model)" if name == names.PAPER_LEVEL else ""),
                            run,
                            str(name),
                            sink,
                        )
                        + _margins_blocks(lv.get("margins"))
                    ),
                    notes,
                    lv,
                )
            )
    comparison = None
    try:
        comparison = _paper_comparison(d)
    except Exception as exc:  # noqa: BLE001
        notes.append(f"paper comparison could not be made ({type(exc).__name__}: {exc})")
    if comparison:
        out.append(Section("Paper comparison", comparison))
    part = _safe("Participation factors", lambda: _participation(d), notes)
    if part.blocks:
        out.append(part)
    if "sensitivities" in d:
        out.append(_safe("Eigenvalue sensitivities", lambda: _sensitivities(d), notes))
    return out + _other_fields(d, _ANALYSIS_KNOWN)


# ---------------------------------------------------------------------------------------------
# simulate


_SIM_KNOWN = (
    "droopdesign_version",
    "version",
    "config",
    "system",
    "backend",
    "measurement",
    "status",
    "message",
    "wall_time_s",
    "notes",
    "scenario",
    "verdict",
    "reasons",
    "simulation_status",
    "settled",
    "equilibrium_error_rel_step",
    "settling_time_s",
    "overshoot_pct",
    "predicted_final",
    "simulated_final",
    "identified_modes",
    "model_level",
    "model_eigenvalues",
    "tolerances",
    "response_metrics",
)

#: (summary key, output key, label, format, scale) of the response metrics' summary rows
#: (`droopdesign.validate.metrics`, docs/metrics.md).
_RESPONSE_ROWS = (
    ("p_settling_s", "p_settling_output", "worst P settling, 2 % band (ms)", ".1f", 1e3),
    ("q_settling_s", "q_settling_output", "worst Q settling, 2 % band (ms)", ".1f", 1e3),
    ("p_overshoot_pct", "p_overshoot_output", "worst P overshoot (% of step)", ".3g", 1.0),
    ("q_overshoot_pct", "q_overshoot_output", "worst Q overshoot (% of step)", ".3g", 1.0),
    ("p_ise_s", "p_ise_output", "worst P ISE (s)", ".4g", 1.0),
    ("q_ise_s", "q_ise_output", "worst Q ISE (s)", ".4g", 1.0),
    ("p_ise_sum_s", None, "summed P ISE (s)", ".4g", 1.0),
    ("q_ise_sum_s", None, "summed Q ISE (s)", ".4g", 1.0),
    ("f_peak_mhz", "f_peak_output", "frequency peak deviation (mHz)", ".4g", 1.0),
    ("rocof_hz_s", "rocof_output", "RoCoF over 100 ms (Hz/s)", ".4g", 1.0),
    ("f_settling_s", "f_settling_output", "frequency settling, ±10 mHz (ms)", ".1f", 1e3),
    ("f_nadir_hz", None, "frequency nadir (Hz)", ".6g", 1.0),
    ("f_zenith_hz", None, "frequency zenith (Hz)", ".6g", 1.0),
    ("v_deviation_pct", "v_deviation_output", "voltage peak deviation (% of nominal)", ".3g", 1.0),
)
#: (per-output key, column label, format, scale) of the per-output table.
_RESPONSE_COLUMNS = (
    ("reference_step", "reference step", ".5g", 1.0),
    ("settling_time_s", "settling (ms)", ".1f", 1e3),
    ("overshoot_pct", "overshoot (%)", ".3g", 1.0),
    ("ise_s", "ISE (s)", ".4g", 1.0),
    ("f_peak_mhz", "peak Δf (mHz)", ".4g", 1.0),
    ("rocof_hz_s", "RoCoF (Hz/s)", ".4g", 1.0),
    ("v_deviation_pct", "peak ΔV (%)", ".3g", 1.0),
)


def _response(m: Any) -> list[Block]:
    """The response metrics of a run: the worst output of every metric, then every output's
    figures."""
    if not isinstance(m, dict):
        return [Text("no response metrics (the run failed)", "note")]
    rows = []
    for k, at, label, f, sc in _RESPONSE_ROWS:
        v = m.get(k)
        text = fnum(v * sc, f) if _is_num(v) else fvalue(v)
        rows.append((label, f"{text} ({fvalue(m.get(at))})" if at and m.get(at) else text))
    blocks: list[Block] = [KeyValues(rows, "response (the worst output of each metric)")]
    per = m.get("outputs")
    if isinstance(per, dict) and per:
        table = [
            [
                k,
                *(
                    fnum(v[c] * sc, f) if isinstance(v, dict) and _is_num(v.get(c)) else ""
                    for c, _, f, sc in _RESPONSE_COLUMNS
                ),
            ]
            for k, v in per.items()
        ]
        blocks.append(
            Table(
                ["output", *(label for _, label, _, _ in _RESPONSE_COLUMNS)],
                table,
                "response per output",
                collapsed=True,
            )
        )
    return blocks


def _before_after(ba: Any) -> list[Block]:
    """The design's response against the config's gains, per validation scenario."""
    runs = ba.get("runs") if isinstance(ba, dict) else None
    if not isinstance(runs, dict) or not runs:
        return [Text("no before/after runs (not simulated)", "note")]
    blocks: list[Block] = []
    for label, rec in runs.items():
        trade = rec.get("trade") if isinstance(rec, dict) else None
        if not isinstance(trade, dict):
            blocks.append(Text(f"{label}: {fvalue(rec)}", "note"))
            continue
        rows = [
            [
                k,
                _at(fnum(v.get("before")), v.get("before_output")),
                _at(fnum(v.get("after")), v.get("after_output")),
                "better" if v.get("better") else "worse or equal",
            ]
            for k, v in trade.items()
            if isinstance(v, dict)
        ]
        tones = [
            "pass" if v.get("better") else "fail" for v in trade.values() if isinstance(v, dict)
        ]
        blocks.append(
            Table(
                ["figure", "config's gains (worst at)", "design (worst at)", ""],
                rows,
                f"{label}: response before and after",
                row_tones=tones,
            )
        )
    steady = ba.get("steady_state")
    if isinstance(steady, dict) and steady:
        rows = [[k, fnum(v.get("before")), fnum(v.get("after"))] for k, v in steady.items()]
        blocks.append(
            Table(
                ["figure (load step)", "config's gains", "design"],
                rows,
                "steady state of the load step (magnitudes)",
            )
        )
    return blocks


def _at(value: str, output: Any) -> str:
    """`value` with the output it is worst at, when named."""
    return f"{value} ({fvalue(output)})" if output else value


def _verdict_text(verdict: Any, what: str = "verdict") -> Text:
    if isinstance(verdict, str) and verdict.lower() in ("pass", "passed", "ok"):
        return Text(f"{what}: PASS", "pass")
    if isinstance(verdict, bool):
        return Text(f"{what}: {'PASS' if verdict else 'FAIL'}", "pass" if verdict else "fail")
    if isinstance(verdict, str) and verdict.lower() in ("fail", "failed"):
        return Text(f"{what}: FAIL", "fail")
    return Text(f"{what}: {fvalue(verdict)}", "note")


def _sim_summary(d: dict[str, Any]) -> list[Block]:
    blocks: list[Block] = [_verdict_text(d.get("verdict"))]
    blocks.append(
        KeyValues(
            [
                ("system", fvalue(d.get("system"))),
                ("backend", fvalue(d.get("backend"))),
                ("measurement", fvalue(d.get("measurement"))),
                ("model level of the prediction", fvalue(d.get("model_level"))),
                ("simulation status", fvalue(d.get("status", d.get("simulation_status")))),
                ("message", fvalue(d.get("message")) if d.get("message") else ""),
                ("settled", fvalue(d.get("settled"))),
                ("wall time (s)", fnum(d.get("wall_time_s"), ".3f")),
            ]
        )
    )
    reasons = d.get("reasons")
    if isinstance(reasons, list) and reasons:
        blocks.append(Bullets([fvalue(r, 400) for r in reasons], "reasons"))
    notes = d.get("notes")
    if isinstance(notes, list) and notes:
        blocks.append(Bullets([fvalue(n, 400) for n in notes], "notes"))
    return blocks


def _scenario(sc: Any) -> list[Block]:
    if not isinstance(sc, dict):
        return [Text("no scenario recorded", "note")]
    rows = [(k, fvalue(v)) for k, v in sc.items() if k != "events"]
    blocks: list[Block] = [KeyValues(rows)]
    ev = sc.get("events")
    if isinstance(ev, list) and ev:
        blocks.append(records_table(ev, "events"))
    return blocks


def _identified(d: dict[str, Any], run: Run, sink: list) -> list[Block]:
    modes = d.get("identified_modes")
    if not isinstance(modes, list) or not modes:
        return [Text("no modes identified from the response", "note")]
    header = [
        "mode",
        "identified (1/s)",
        "damping",
        "freq (Hz)",
        "energy",
        "nearest eigenvalue of A (1/s)",
        "relative error",
        "well excited",
    ]
    rows, tones = [], []
    for k, m in enumerate(modes[:_MAX_ROWS]):
        if not isinstance(m, dict):
            continue
        re, im = m.get("re"), m.get("im")
        z = complex(re, im) if _is_num(re) and _is_num(im) else None
        zeta = damping(z) if z is not None else None
        freq = abs(im) / (2 * math.pi) if _is_num(im) else None
        rows.append(
            [
                f"{k + 1}",
                fcomplex(re, im, 3),
                fnum(zeta, ".4f"),
                fnum(freq, ".3f"),
                fnum(m.get("energy"), ".3f"),
                fcomplex(m.get("nearest_re"), m.get("nearest_im"), 3),
                fnum(m.get("rel_error"), ".2%") if _is_num(m.get("rel_error")) else MISSING,
                fvalue(m.get("well_excited")),
            ]
        )
        tones.append("fail" if _is_num(re) and re > 0 else "")
        sink.append(
            {
                "run": run.rel,
                "file": run.file.name if run.file else "",
                "table": "identified_modes",
                "level": "simulation",
                "mode": k + 1,
                "re": re,
                "im": im,
                "damping": zeta,
                "freq_hz": freq,
                "energy": m.get("energy"),
                "nearest_re": m.get("nearest_re"),
                "nearest_im": m.get("nearest_im"),
                "rel_error": m.get("rel_error"),
                "well_excited": m.get("well_excited"),
            }
        )
    return [
        Table(
            header,
            rows,
            "modes identified from the simulated response (matrix pencil) and the nearest "
            "eigenvalue of A",
            "identified-modes",
            tones,
        )
    ]


def _signals(d: dict[str, Any]) -> list[Block]:
    cols = [
        ("predicted_final", "predicted final", ".6g", 1.0),
        ("simulated_final", "simulated final", ".6g", 1.0),
        ("equilibrium_error_rel_step", "equilibrium error (% of step)", ".3g", 100.0),
        ("settling_time_s", "settling time (ms)", ".1f", 1e3),
        ("overshoot_pct", "overshoot (%)", ".3g", 1.0),
    ]
    present = [c for c in cols if isinstance(d.get(c[0]), dict)]
    if not present:
        return []
    outputs: list[str] = []
    for c in present:
        outputs += [k for k in d[c[0]] if k not in outputs]
    rows = []
    for n in outputs:
        row = [n]
        for key, _, spec, scale in present:
            v = d[key].get(n)
            row.append(fnum(v * scale, spec) if _is_num(v) else fvalue(v) if n in d[key] else "")
        rows.append(row)
    return [Table(["signal"] + [c[1] for c in present], rows, "figures of merit per signal")]


def _simulate_sections(run: Run, seen: dict[str, str], sink: list, notes: list) -> list[Section]:
    d = run.data or {}
    out = [
        _safe("Verdict", lambda: _sim_summary(d), notes),
        _safe("Config and version", lambda: _config_blocks(d, run, seen), notes),
        _safe("Scenario", lambda: _scenario(d.get("scenario")), notes),
        _safe("Identified modes", lambda: _identified(d, run, sink), notes),
    ]
    sig = _safe("Settling, overshoot and equilibrium", lambda: _signals(d), notes)
    if sig.blocks:
        out.append(sig)
    if "response_metrics" in d:
        out.append(_safe("Response metrics", lambda: _response(d["response_metrics"]), notes))
    if "model_eigenvalues" in d:
        level = fvalue(d.get("model_level", "model"))

        def model_eigs() -> list[Block]:
            blocks = _eigen_table(
                d.get("model_eigenvalues"),
                f"eigenvalues of A the response is judged against ({level})",
                run,
                level,
                sink,
            )
            for b in blocks:
                if isinstance(b, Table):
                    b.collapsed = True
            return blocks

        out.append(_safe("Eigenvalues of the model", model_eigs, notes))
    if isinstance(d.get("tolerances"), dict):
        out.append(
            _safe("Tolerances", lambda: generic_blocks(d["tolerances"], "tolerances"), notes)
        )
    return out + _other_fields(d, _SIM_KNOWN)


# ---------------------------------------------------------------------------------------------
# design


_DESIGN_KNOWN = (
    "kind",
    "droopdesign_version",
    "version",
    "config",
    "system",
    "status",
    "passed",
    "reasons",
    "method",
    "seed",
    "objective",
    "inverters",
    "gains",
    "gains_before",
    "eigenvalues",
    "eigenvalues_before",
    "margins",
    "specifications",
    "sharing",
    "validation",
    "timings",
    "before_after",
)

_GOOD = ("ok", "optimal", "feasible", "success", "pass", "passed")
_BAD = ("fail", "failed", "infeasible", "error", "unstable")


def _design_summary(d: dict[str, Any]) -> list[Block]:
    status = d.get("status")
    passed = d.get("passed")
    tone = "note"
    if passed is True or (isinstance(status, str) and status.lower() in _GOOD):
        tone = "pass"
    if passed is False or (isinstance(status, str) and status.lower() in _BAD):
        tone = "fail"
    head = f"design status: {fvalue(status)}"
    if isinstance(passed, bool):
        head += f" ({'passed' if passed else 'not passed'})"
    blocks: list[Block] = [Text(head, tone)]
    reasons = d.get("reasons")
    if isinstance(reasons, list) and reasons:
        blocks.append(Bullets([fvalue(r, 400) for r in reasons], "reasons"))
    rows = [
        ("system", fvalue(d.get("system"))),
        ("method", fvalue(d.get("method"))),
    ]
    if "seed" in d:
        rows.append(("seed", fvalue(d.get("seed"))))
    obj = d.get("objective")
    if isinstance(obj, dict):
        rows += [(f"objective.{k}", fvalue(v)) for k, v in _flat_scalars(obj)]
    else:
        rows.append(("objective", fvalue(obj)))
    blocks.append(KeyValues(rows))
    return blocks


def _gain_lists(gains: Any) -> dict[str, list]:
    if not isinstance(gains, dict):
        return {}
    return {
        k: v for k, v in gains.items() if isinstance(v, list) and k not in ("inverters", "names")
    }


def _gains(d: dict[str, Any]) -> list[Block]:
    gains = d.get("gains")
    lists = _gain_lists(gains)
    n = max((len(v) for v in lists.values()), default=0)
    if not n:
        return generic_blocks(gains, "gains")
    names = d.get("inverters") or gains.get("inverters") or gains.get("names")
    before = _gain_lists(d.get("gains_before"))
    units = {"kp": "kp (rad/s/W)", "kv": "kv (V/var)", "wf": "wf (rad/s)"}
    header = ["inverter"]
    for k in lists:
        header += (
            [f"{units.get(k, k)} before", units.get(k, k)] if k in before else [units.get(k, k)]
        )
    rows = []

    def cell(v: list, i: int) -> str:
        return fnum(v[i], ".6g") if i < len(v) else ""

    for i in range(n):
        name = names[i] if isinstance(names, list) and i < len(names) else f"#{i + 1}"
        if isinstance(name, dict):
            name = name.get("name", f"#{i + 1}")
        row = [fvalue(name)]
        for k, v in lists.items():
            row += [cell(before[k], i), cell(v, i)] if k in before else [cell(v, i)]
        rows.append(row)
    cap = "designed gains" + (" (and the config's, before the design)" if before else "")
    blocks: list[Block] = [Table(header, rows, cap, "gains")]
    rest = {k: v for k, v in gains.items() if k not in lists and k not in ("inverters", "names")}
    if rest:
        blocks += generic_blocks(rest, "gains")
    return blocks


def _is_sim_record(x: Any) -> bool:
    return isinstance(x, dict) and "verdict" in x and ("backend" in x or "reasons" in x)


def _folded_identified(v: dict[str, Any], run: Run, sink: list) -> list[Block]:
    """Identified modes of a validation run, folded (they recur in its own folder's section,
    which also puts them in the CSV)."""
    blocks = _identified(v, run, [])
    for b in blocks:
        if isinstance(b, Table):
            b.collapsed = True
    return blocks


def _validation(v: Any, run: Run, sink: list) -> list[Block]:
    if not isinstance(v, dict):
        return generic_blocks(v, "validation")
    if _is_sim_record(v):
        return _sim_summary(v) + _folded_identified(v, run, sink)
    blocks: list[Block] = []
    rest = {}
    for k, sub in v.items():
        if _is_sim_record(sub):
            blocks.append(Text(f"validation by {fvalue(k)}", ""))
            blocks += _sim_summary(sub)
            blocks += _folded_identified(sub, run, sink)
        elif k in ("verdict", "passed", "pass"):
            blocks.insert(0, _verdict_text(sub, "validation"))
        else:
            rest[k] = sub
    if rest:
        blocks += generic_blocks(rest, "validation")
    return blocks


def _design_margins(m: Any) -> list[Block]:
    if isinstance(m, dict) and all(_is_num(x) or x is None for x in m.values()):
        return _margins_blocks(m, "margins")
    return generic_blocks(m, "margins")


def _design_sections(run: Run, seen: dict[str, str], sink: list, notes: list) -> list[Section]:
    d = run.data or {}
    out = [
        _safe("Design record", lambda: _design_summary(d), notes),
        _safe("Config and version", lambda: _config_blocks(d, run, seen), notes),
        _safe("Gains", lambda: _gains(d), notes, d.get("gains")),
        _safe(
            "Eigenvalues of the design",
            lambda: _eigen_table(
                d.get("eigenvalues"),
                "eigenvalues of A with the designed gains",
                run,
                "design",
                sink,
            ),
            notes,
            d.get("eigenvalues"),
        ),
    ]
    if "eigenvalues_before" in d:

        def before() -> list[Block]:
            blocks = _eigen_table(
                d.get("eigenvalues_before"),
                "eigenvalues of A with the config's gains (before the design)",
                run,
                "before design",
                sink,
            )
            for b in blocks:
                if isinstance(b, Table):
                    b.collapsed = True
            return blocks

        out.append(_safe("Eigenvalues before the design", before, notes))
    if "margins" in d:
        out.append(_safe("Margins", lambda: _design_margins(d["margins"]), notes))
    for key, title in (("specifications", "Specifications"), ("sharing", "Power sharing")):
        if key in d:
            out.append(_safe(title, lambda key=key: generic_blocks(d[key], key), notes, d[key]))
    if "validation" in d:
        out.append(_safe("Validation", lambda: _validation(d["validation"], run, sink), notes))
    if "before_after" in d:
        out.append(_safe("Before and after", lambda: _before_after(d["before_after"]), notes))
    if "timings" in d:
        out.append(_safe("Timings", lambda: generic_blocks(d["timings"], "timings"), notes))
    return out + _other_fields(d, _DESIGN_KNOWN)


# ---------------------------------------------------------------------------------------------
# sweep


def _sweep_sections(run: Run, seen: dict[str, str], sink: list, notes: list) -> list[Section]:
    d = run.data or {}
    out = []
    if "config" in d or "version" in d:
        out.append(_safe("Config and version", lambda: _config_blocks(d, run, seen), notes))

    def summary() -> list[Block]:
        chunks = [p for p in run.extra_files if p.suffix == ".parquet"]
        blocks: list[Block] = []
        total = d.get("n_chunks")
        if _is_num(total):
            done = "complete" if d.get("complete") else "in progress or interrupted"
            blocks.append(
                Text(f"{len(chunks)} of {int(total)} chunk files present; sweep {done}.", "note")
            )
        rest = {k: v for k, v in d.items() if k not in ("config", "version")}
        return blocks + generic_blocks(rest)

    att = run.attachments.get("summary.json")
    if att is not None:
        out.append(_safe("Sweep summary", lambda: generic_blocks(att, "summary"), notes))
    out.append(_safe("Sweep manifest", summary, notes))
    return out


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
