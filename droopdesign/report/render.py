"""Render a report `Document`: self-contained HTML, Markdown, CSV of the eigenvalue tables and
one combined JSON.

The HTML is one file: inline CSS, figures as base64 ``data:`` URIs, no script, and a Content
Security Policy that forbids loading anything (it opens offline, and nothing in it can run).
Every string that comes from a run or a config is escaped.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import os
import re
from pathlib import Path
from typing import Any

from droopdesign.report.blocks import (
    Bullets,
    Code,
    Document,
    Figure,
    KeyValues,
    Section,
    Table,
    Text,
)

#: Nothing may be loaded: images only from data: URIs, styles only inline, no scripts.
CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"

_CSS = """
:root { --fg: #1d232b; --muted: #5b6675; --line: #d5dbe3; --bg-alt: #f4f6f9;
        --pass: #176b2c; --pass-bg: #e3f4e7; --fail: #a4161a; --fail-bg: #fbe4e4;
        --warn: #8a5300; --warn-bg: #fff3d6; }
* { box-sizing: border-box; }
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif;
       color: var(--fg); margin: 0 auto; max-width: 1180px; padding: 1.5rem 2rem 3rem; }
h1 { font-size: 1.6rem; margin: 0 0 .3rem; }
h2 { font-size: 1.3rem; margin: 2.2rem 0 .6rem; padding-top: .6rem;
     border-top: 2px solid var(--line); }
h3 { font-size: 1.05rem; margin: 1.4rem 0 .5rem; }
.meta { color: var(--muted); margin: 0 0 1rem; }
nav ol { columns: 2; margin: .3rem 0 0; padding-left: 1.4rem; }
nav a { color: inherit; }
table { border-collapse: collapse; margin: .4rem 0 1rem; font-size: .86rem; }
th, td { border: 1px solid var(--line); padding: .22rem .5rem; text-align: left;
         vertical-align: top; }
th { background: var(--bg-alt); font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
table.kv th { width: 18rem; }
tr.fail td { background: var(--fail-bg); }
tr.structural td { color: var(--muted); }
caption { caption-side: top; text-align: left; color: var(--muted); padding: 0 0 .25rem;
          font-size: .85rem; }
.scroll { overflow-x: auto; }
/* a wide table keeps its row labels in view while it scrolls sideways */
table.data tr > :first-child { position: sticky; left: 0; z-index: 1; background: #fff; }
table.data thead tr > :first-child { background: var(--bg-alt); }
table.data tr.fail > :first-child { background: var(--fail-bg); }
table.participation tr > :first-child { width: 3.6rem; min-width: 3.6rem; max-width: 3.6rem; }
table.participation tr > :nth-child(2) { position: sticky; left: 3.6rem; z-index: 1;
  background: #fff; white-space: nowrap; box-shadow: 2px 0 0 var(--line); }
table.participation thead tr > :nth-child(2) { background: var(--bg-alt); }
p.tone { padding: .45rem .7rem; border-radius: 4px; border-left: 4px solid; }
p.pass { color: var(--pass); background: var(--pass-bg); font-weight: 600; }
p.fail { color: var(--fail); background: var(--fail-bg); font-weight: 600; }
p.warning { color: var(--warn); background: var(--warn-bg); }
p.note { color: var(--muted); background: var(--bg-alt); }
pre { background: var(--bg-alt); padding: .7rem; overflow-x: auto; font-size: .8rem;
      border: 1px solid var(--line); }
details { margin: .4rem 0 1rem; }
summary { cursor: pointer; color: var(--muted); }
figure { margin: .6rem 0 1.4rem; page-break-inside: avoid; break-inside: avoid; }
figure img { max-width: 100%; height: auto; border: 1px solid var(--line); }
figcaption { color: var(--muted); font-size: .85rem; }
footer { margin-top: 3rem; color: var(--muted); font-size: .8rem; }
@media print {
  body { max-width: none; padding: 0; font-size: 10px; }
  h2 { page-break-before: always; break-before: page; }
  h2#runs { page-break-before: auto; break-before: auto; }
  table { font-size: 7.5px; }
  .scroll { overflow: visible; }
  table.data tr > :first-child, table.participation tr > :nth-child(2) { position: static; }
  table.participation, table.sensitivities { font-size: 5.5px; }
  table.participation th, table.sensitivities th { word-break: break-all; }
  th, td { padding: 1px 3px; }
  pre { font-size: 7.5px; white-space: pre-wrap; }
  figure img { max-height: 22cm; }
  nav { display: none; }
}
@page { size: A4; margin: 14mm 12mm; }
"""


def _e(text: Any) -> str:
    return html.escape(str(text), quote=True)


_NUM = re.compile(
    r"^[-+−]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?( [-+−] (\d+\.?\d*|\.\d+)([eE][-+]?\d+)?j)?%?$"
)


def _is_numeric(cell: str) -> bool:
    return bool(_NUM.match(cell.strip()))


def _html_table(t: Table, open_all: bool) -> str:
    cls = " ".join(c for c in ("data", t.kind) if c)
    head = "".join(f"<th>{_e(h)}</th>" for h in t.header)
    body = []
    for k, row in enumerate(t.rows):
        tone = t.row_tones[k] if k < len(t.row_tones) else ""
        cells = "".join(
            f'<td class="num">{_e(c)}</td>' if _is_numeric(c) else f"<td>{_e(c)}</td>" for c in row
        )
        body.append(f'<tr class="{_e(tone)}">{cells}</tr>' if tone else f"<tr>{cells}</tr>")
    cap = f"<caption>{_e(t.caption)}</caption>" if t.caption and not t.collapsed else ""
    table = (
        f'<div class="scroll"><table class="{_e(cls)}">{cap}<thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table></div>"
    )
    if t.collapsed:
        summary = t.caption or "table"
        return (
            f"<details{' open' if open_all else ''}><summary>{_e(summary)} "
            f"({len(t.rows)} rows)</summary>{table}</details>"
        )
    return table


def _html_block(b: Any, open_all: bool) -> str:
    if isinstance(b, Text):
        cls = f' class="tone {_e(b.tone)}"' if b.tone else ""
        return f"<p{cls}>{_e(b.text)}</p>"
    if isinstance(b, Bullets):
        cap = f"<p><strong>{_e(b.caption)}</strong></p>" if b.caption else ""
        return cap + "<ul>" + "".join(f"<li>{_e(i)}</li>" for i in b.items) + "</ul>"
    if isinstance(b, KeyValues):
        cap = f"<caption>{_e(b.caption)}</caption>" if b.caption else ""
        rows = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in b.rows)
        return f'<div class="scroll"><table class="kv">{cap}<tbody>{rows}</tbody></table></div>'
    if isinstance(b, Table):
        return _html_table(b, open_all)
    if isinstance(b, Code):
        pre = f"<pre>{_e(b.text)}</pre>"
        if b.collapsed:
            return (
                f"<details{' open' if open_all else ''}><summary>{_e(b.caption or 'text')}"
                f"</summary>{pre}</details>"
            )
        return pre
    if isinstance(b, Figure):
        try:
            data = base64.b64encode(b.path.read_bytes()).decode("ascii")
        except OSError as exc:
            return f'<p class="tone note">{_e(b.rel)}: not readable ({_e(exc.strerror or exc)})</p>'
        return (
            f'<figure><img src="data:image/png;base64,{data}" alt="{_e(b.caption)}">'
            f"<figcaption>{_e(b.caption)}</figcaption></figure>"
        )
    return f"<p>{_e(b)}</p>"


def _anchor(k: int, s: Section) -> str:
    return s.anchor or f"s{k}"


def to_html(doc: Document, *, for_print: bool = False) -> str:
    """The report as one self-contained HTML page.

    Parameters
    ----------
    doc : Document
    for_print : bool
        Unfold the folded tables and config listings (used for the PDF).

    Returns
    -------
    str
    """
    toc = "".join(
        f'<li><a href="#{_e(_anchor(k, s))}">{_e(s.title)}</a></li>'
        for k, s in enumerate(doc.sections)
        if s.level == 2
    )
    parts = []
    for k, s in enumerate(doc.sections):
        tag = "h2" if s.level <= 2 else "h3"
        parts.append(f'<{tag} id="{_e(_anchor(k, s))}">{_e(s.title)}</{tag}>')
        parts += [_html_block(b, for_print) for b in s.blocks]
    notes = ""
    if doc.notes:
        notes = (
            '<h2 id="notes">Notes</h2><ul class="notes">'
            + "".join(f"<li>{_e(n)}</li>" for n in doc.notes)
            + "</ul>"
        )
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f'<meta http-equiv="Content-Security-Policy" content="{_e(CSP)}">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f'<meta name="generator" content="droopdesign {_e(doc.version)}">\n'
        f"<title>{_e(doc.title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        f"<header><h1>{_e(doc.title)}</h1>"
        f'<p class="meta">Run folder {_e(doc.run_dir.name)}/ · report by droopdesign '
        f"{_e(doc.version)}</p></header>\n"
        f"<nav><strong>Contents</strong><ol>{toc}</ol></nav>\n<main>\n"
        + "\n".join(parts)
        + notes
        + "\n</main>\n"
        f"<footer>droopdesign {_e(doc.version)}: design and stability analysis of "
        "droop-controlled grid-forming inverters.</footer>\n</body>\n</html>\n"
    )


# ---------------------------------------------------------------------------------------------
# Markdown


_MD_UNDERSCORE = re.compile(r"(?<![A-Za-z0-9])_|_(?![A-Za-z0-9])")


def _md_text(text: Any) -> str:
    """Escape a user string for Markdown: no raw HTML, no stray emphasis or code."""
    t = html.escape(str(text), quote=False).replace("\n", " ")
    t = t.replace("\\", "\\\\").replace("*", "\\*").replace("`", "\\`")
    return _MD_UNDERSCORE.sub(r"\\_", t)


def _md_cell(text: Any) -> str:
    return _md_text(text).replace("|", "\\|")


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(_md_cell(h) for h in header) + " |"]
    lines.append("|" + "---|" * len(header))
    lines += ["| " + " | ".join(_md_cell(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _fence(text: str) -> str:
    ticks = "```"
    while ticks in text:
        ticks += "`"
    return f"{ticks}toml\n{text.rstrip()}\n{ticks}"


def to_markdown(doc: Document, figure_links: dict[Path, str]) -> str:
    """The report as Markdown.

    Parameters
    ----------
    doc : Document
    figure_links : dict
        Relative link of each figure file (from the Markdown file); figures not in it are
        named without an image.

    Returns
    -------
    str
    """
    out = [f"# {_md_text(doc.title)}", "", f"Report by droopdesign {_md_text(doc.version)}.", ""]
    for s in doc.sections:
        out += ["#" * min(max(s.level, 2), 4) + " " + _md_text(s.title), ""]
        for b in s.blocks:
            if isinstance(b, Text):
                text = _md_text(b.text)
                if b.tone in ("pass", "fail"):
                    text = f"**{text}**"
                elif b.tone == "warning":
                    body = text.removeprefix("WARNING: ")
                    text = f"**Warning:** {body}"
                elif b.tone == "note":
                    text = f"*{text}*"
                out += [text, ""]
            elif isinstance(b, Bullets):
                if b.caption:
                    out += [f"{_md_text(b.caption)}:", ""]
                out += [f"- {_md_text(i)}" for i in b.items] + [""]
            elif isinstance(b, KeyValues):
                if b.caption:
                    out += [f"*{_md_text(b.caption)}*", ""]
                out += [_md_table(["", "value"], [[k, v] for k, v in b.rows]), ""]
            elif isinstance(b, Table):
                if b.caption:
                    out += [f"*{_md_text(b.caption)}*", ""]
                out += [_md_table(b.header, b.rows), ""]
            elif isinstance(b, Code):
                if b.caption:
                    out += [f"*{_md_text(b.caption)}*", ""]
                out += [_fence(b.text), ""]
            elif isinstance(b, Figure):
                link = figure_links.get(b.path)
                if link:
                    alt = _md_text(b.caption).replace("[", "(").replace("]", ")")
                    out += [f"![{alt}]({link.replace(' ', '%20')})", ""]
                out += [f"*{_md_text(b.caption)}*", ""]
    if doc.notes:
        out += ["## Notes", ""] + [f"- {_md_text(n)}" for n in doc.notes] + [""]
    return "\n".join(out).rstrip() + "\n"


# ---------------------------------------------------------------------------------------------
# CSV and JSON

CSV_COLUMNS = (
    "run",
    "file",
    "table",
    "level",
    "mode",
    "re",
    "im",
    "damping",
    "freq_hz",
    "natural_freq_hz",
    "structural",
    "counted",
    "label",
    "dominant_states",
    "energy",
    "nearest_re",
    "nearest_im",
    "rel_error",
    "well_excited",
)


def _csv_value(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def to_csv(doc: Document) -> str:
    """Every eigenvalue table of the report (and the modes identified from simulations) as one
    CSV, one row per eigenvalue; `table` and `level` say which table a row is from."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for row in doc.eigen_rows:
        w.writerow([_csv_value(row.get(c)) for c in CSV_COLUMNS])
    return buf.getvalue()


def _block_dict(b: Any, run_dir: Path) -> dict[str, Any]:
    if isinstance(b, Figure):
        try:
            rel = os.path.relpath(b.path, run_dir)
        except ValueError:
            rel = str(b.path)
        return {"type": "figure", "path": rel, "caption": b.caption}
    d = {"type": type(b).__name__.lower()}
    d.update({k: v for k, v in vars(b).items()})
    if isinstance(b, KeyValues):
        d["rows"] = [list(r) for r in b.rows]
    return d


def to_json_dict(doc: Document) -> dict[str, Any]:
    """One combined JSON object: the runs' records as read and the report's sections."""
    runs = []
    for r in doc.runs:
        runs.append(
            {
                "kind": r.kind,
                "folder": r.rel,
                "file": r.file.name if r.file else None,
                "error": r.error or None,
                "figures": [os.path.relpath(p, doc.run_dir) for p in r.figures],
                "data_files": [os.path.relpath(p, doc.run_dir) for p in r.extra_files],
                "data": r.data,
                "attachments": r.attachments or None,
            }
        )
    return {
        "droopdesign_version": doc.version,
        "report": {"title": doc.title, "run_dir": str(doc.run_dir), "version": doc.version},
        "runs": runs,
        "sections": [
            {
                "title": s.title,
                "level": s.level,
                "blocks": [_block_dict(b, doc.run_dir) for b in s.blocks],
            }
            for s in doc.sections
        ],
        "eigenvalues": doc.eigen_rows,
        "notes": doc.notes,
    }
