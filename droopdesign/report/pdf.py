"""PDF export of a report.

Two engines, no new dependency:

- ``chromium``: the HTML report (folded parts unfolded, print CSS, A4) printed by headless
  Chromium (``--print-to-pdf``), when a Chromium or Chrome binary is found
  (``$DROOPDESIGN_CHROMIUM``, else ``chromium``, ``chromium-browser``, ``google-chrome`` on the
  PATH). The page forbids
  scripts and every network load (Content Security Policy), and Chromium runs with a fresh
  profile, networking services off and ``--no-sandbox`` (the page is our own static file; the
  sandbox is unavailable as root and in many containers).
- ``matplotlib``: always available: text pages (monospace tables) and one page per figure,
  laid out with matplotlib's PdfPages.

``auto`` uses Chromium when found and working, else matplotlib.
"""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import tempfile
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from droopdesign.report.blocks import (
    Bullets,
    Code,
    Document,
    Figure,
    KeyValues,
    Table,
    Text,
)

ENGINES = ("auto", "chromium", "matplotlib")

#: Flags for a headless, offline, throw-away Chromium (a fresh --user-data-dir is added).
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--disable-default-apps",
    "--mute-audio",
)

_CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")


def find_chromium() -> str | None:
    """Path of a Chromium/Chrome binary: ``$DROOPDESIGN_CHROMIUM`` if set (empty: none), else
    the first of chromium, chromium-browser, google-chrome on the PATH; None if there is none."""
    env = os.environ.get("DROOPDESIGN_CHROMIUM")
    if env is not None:
        return env if env and (shutil.which(env) or Path(env).is_file()) else None
    for name in _CANDIDATES:
        found = shutil.which(name)
        if found:
            return found
    return None


def pdf_chromium(html_text: str, chromium: str, timeout_s: float = 120.0) -> bytes:
    """Print an HTML page to PDF with headless Chromium.

    Parameters
    ----------
    html_text : str
        A self-contained page.
    chromium : str
        The browser binary.
    timeout_s : float

    Returns
    -------
    bytes
        The PDF.

    Raises
    ------
    RuntimeError
        When Chromium fails, times out or writes no PDF.
    """
    with tempfile.TemporaryDirectory(prefix="droopdesign-pdf-") as tmp:
        page = Path(tmp) / "report.html"
        out = Path(tmp) / "report.pdf"
        page.write_text(html_text, encoding="utf-8")
        cmd = [
            chromium,
            *CHROMIUM_FLAGS,
            f"--user-data-dir={Path(tmp) / 'profile'}",
            "--no-pdf-header-footer",
            f"--print-to-pdf={out}",
            page.as_uri(),
        ]
        try:
            proc = subprocess.run(
                cmd,
                capture_output=True,
                text=True,
                timeout=timeout_s,
                stdin=subprocess.DEVNULL,
                check=False,
            )
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise RuntimeError(f"chromium did not run: {exc}") from None
        if not out.is_file() or out.read_bytes()[:5] != b"%PDF-":
            tail = (proc.stderr or "").strip().splitlines()[-1:] or [f"exit code {proc.returncode}"]
            raise RuntimeError(f"chromium wrote no PDF ({tail[0][:200]})")
        return out.read_bytes()


# ---------------------------------------------------------------------------------------------
# matplotlib engine

_PAGE_W, _PAGE_H = 8.27, 11.69  # A4, inches
_MARGIN = 0.55
_FONT = 6.6  # pt, monospace
_LINE = 1.28 * _FONT / 72.0  # inches
_COLS = int((_PAGE_W - 2 * _MARGIN) * 72.0 / (0.6 * _FONT))
_STYLES = {
    "h1": {"size": 12.0, "weight": "bold", "color": "#1d232b"},
    "h2": {"size": 9.5, "weight": "bold", "color": "#1d232b"},
    "h3": {"size": 7.8, "weight": "bold", "color": "#1d232b"},
    "": {"size": _FONT, "weight": "normal", "color": "#1d232b"},
    "note": {"size": _FONT, "weight": "normal", "color": "#5b6675"},
    "warning": {"size": _FONT, "weight": "bold", "color": "#8a5300"},
    "pass": {"size": _FONT, "weight": "bold", "color": "#176b2c"},
    "fail": {"size": _FONT, "weight": "bold", "color": "#a4161a"},
}


def _wrap(text: str, indent: str = "") -> list[str]:
    return textwrap.wrap(text, _COLS, initial_indent=indent, subsequent_indent=indent or "  ") or [
        ""
    ]


def _table_lines(header: list[str], rows: list[list[str]]) -> list[str]:
    """A monospace table; columns beyond the page width go to further blocks (first column
    repeated)."""
    cells = [header, *rows]
    widths = [
        min(max(len(str(r[j])) if j < len(r) else 0 for r in cells), 48) for j in range(len(header))
    ]

    def cut(s: str, w: int) -> str:
        s = str(s)
        return s if len(s) <= w else s[: w - 1] + "…"

    groups: list[list[int]] = []
    cur: list[int] = []
    used = widths[0] + 2 if widths else 0
    for j in range(1, len(header)):
        if cur and used + widths[j] + 2 > _COLS:
            groups.append(cur)
            cur, used = [], widths[0] + 2
        cur.append(j)
        used += widths[j] + 2
    groups.append(cur)
    lines: list[str] = []
    for g in groups:
        cols = [0, *g] if header else g
        fmt = "  ".join(f"{{:<{widths[j]}}}" for j in cols)
        get = lambda r, j: cut(r[j], widths[j]) if j < len(r) else ""  # noqa: E731
        lines.append(fmt.format(*(get(header, j) for j in cols)).rstrip()[:_COLS])
        lines.append("  ".join("-" * widths[j] for j in cols)[:_COLS])
        lines += [fmt.format(*(get(r, j) for j in cols)).rstrip()[:_COLS] for r in rows]
        lines.append("")
    return lines


def _layout(doc: Document) -> list[tuple[str, str] | Figure]:
    """The document as (style, line) items and figures, in order."""
    items: list[tuple[str, str] | Figure] = [
        ("h1", doc.title),
        ("note", f"report by droopdesign {doc.version}"),
        ("", ""),
    ]
    for s in doc.sections:
        items += [("h2" if s.level <= 2 else "h3", s.title)]
        for b in s.blocks:
            if isinstance(b, Text):
                items += [(b.tone if b.tone in _STYLES else "", ln) for ln in _wrap(b.text)]
            elif isinstance(b, Bullets):
                if b.caption:
                    items.append(("", b.caption + ":"))
                for it in b.items:
                    items += [("", ln) for ln in _wrap(it, "- ")]
            elif isinstance(b, KeyValues):
                if b.caption:
                    items.append(("note", b.caption))
                w = min(max((len(k) for k, _ in b.rows), default=0), 40)
                for k, v in b.rows:
                    items += [("", ln) for ln in _wrap(f"{k:<{w}}  {v}")]
            elif isinstance(b, Table) and b.collapsed:
                note = f"{b.caption or 'table'}: {len(b.rows)} rows, folded in report.html"
                items += [("note", ln) for ln in _wrap(note + " (left out of this PDF)")]
            elif isinstance(b, Table):
                if b.caption:
                    items += [("note", ln) for ln in _wrap(b.caption)]
                items += [("", ln) for ln in _table_lines(b.header, b.rows)]
            elif isinstance(b, Code):
                if b.caption:
                    items.append(("note", b.caption))
                for raw in b.text.splitlines():
                    items += [("", ln) for ln in (textwrap.wrap(raw, _COLS) or [""])]
            elif isinstance(b, Figure):
                items.append(b)
            items.append(("", ""))
    if doc.notes:
        items.append(("h2", "Notes"))
        for n in doc.notes:
            items += [("note", ln) for ln in _wrap(n, "- ")]
    return items


class _Pager:
    """Lays text lines and figures onto matplotlib pages of one PDF (local to one render)."""

    def __init__(self, pdf: Any, title: str) -> None:
        self.pdf, self.title = pdf, title
        self.fig: Any = None
        self.y = 0.0
        self.page = 0

    def new_page(self) -> None:
        import matplotlib.pyplot as plt

        if self.fig is not None:
            self.finish()
        self.fig = plt.figure(figsize=(_PAGE_W, _PAGE_H))
        self.page += 1
        self.y = _PAGE_H - _MARGIN

    def finish(self) -> None:
        import matplotlib.pyplot as plt

        self.fig.text(
            0.5,
            _MARGIN / 2 / _PAGE_H,
            f"{self.title} · page {self.page}",
            ha="center",
            fontsize=5.5,
            color="#5b6675",
            family="DejaVu Sans Mono",
            parse_math=False,
        )
        self.pdf.savefig(self.fig)
        plt.close(self.fig)

    def figure(self, item: Figure, img: np.ndarray) -> None:
        """`img` centred at the page width (a new page when it does not fit), its caption
        below."""
        h_img = img.shape[0] / img.shape[1] * (_PAGE_W - 2 * _MARGIN)
        h_need = min(h_img, _PAGE_H - 2 * _MARGIN - 0.4) + 0.35
        if self.y - h_need < _MARGIN:
            self.new_page()
        h = h_need - 0.35
        w = h / h_img * (_PAGE_W - 2 * _MARGIN)
        box = ((_PAGE_W - w) / 2 / _PAGE_W, (self.y - h) / _PAGE_H, w / _PAGE_W, h / _PAGE_H)
        ax = self.fig.add_axes(box)
        ax.imshow(img, interpolation="antialiased")
        ax.set_axis_off()
        self.fig.text(
            _MARGIN / _PAGE_W,
            (self.y - h - 0.05) / _PAGE_H,
            item.caption[:_COLS],
            va="top",
            fontsize=_FONT,
            color="#5b6675",
            family="DejaVu Sans Mono",
            parse_math=False,
        )
        self.y -= h_need

    def line(self, style: str, text: str) -> None:
        """One text line in `style` (headings start a new page in the last quarter)."""
        st = _STYLES.get(style, _STYLES[""])
        step = 1.35 * st["size"] / 72.0 if style.startswith("h") else _LINE
        if style in ("h1", "h2") and self.y < _PAGE_H * 0.25:
            self.new_page()
        if self.y - step < _MARGIN:
            self.new_page()
        self.y -= step
        if text:
            self.fig.text(
                _MARGIN / _PAGE_W,
                self.y / _PAGE_H,
                text,
                fontsize=st["size"],
                weight=st["weight"],
                color=st["color"],
                family="DejaVu Sans Mono",
                parse_math=False,
            )


def pdf_matplotlib(doc: Document) -> bytes:
    """The report as a PDF laid out by matplotlib: text pages, then one page per figure where
    it occurs.

    Parameters
    ----------
    doc : Document

    Returns
    -------
    bytes
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image as mpimg
    from matplotlib.backends.backend_pdf import PdfPages

    buf = io.BytesIO()
    meta = {"Title": doc.title, "Creator": f"droopdesign {doc.version}", "CreationDate": None}
    with PdfPages(buf, metadata=meta) as pdf:
        pager = _Pager(pdf, doc.title)
        pager.new_page()
        for item in _layout(doc):
            if isinstance(item, Figure):
                try:
                    img = mpimg.imread(item.path)
                except Exception:  # noqa: BLE001 - an unreadable PNG is named, not fatal
                    pager.line("note", f"{item.rel}: not readable as PNG")
                else:
                    pager.figure(item, img)
                continue
            pager.line(*item)
        pager.finish()
    return buf.getvalue()


def render_pdf(doc: Document, html_for_print: str, engine: str = "auto") -> tuple[bytes, str]:
    """The report as PDF bytes and the engine that made it (``chromium`` or ``matplotlib``;
    ``matplotlib (chromium failed: …)`` when ``auto`` fell back).

    Raises
    ------
    RuntimeError
        With `engine` ``chromium`` when no browser is found or it fails.
    """
    if engine not in ENGINES:
        raise ValueError(f"unknown PDF engine {engine!r}")
    if engine in ("auto", "chromium"):
        chromium = find_chromium()
        if chromium is None and engine == "chromium":
            raise RuntimeError("no chromium or chrome binary found (set DROOPDESIGN_CHROMIUM)")
        if chromium is not None:
            try:
                return pdf_chromium(html_for_print, chromium), "chromium"
            except RuntimeError as exc:
                if engine == "chromium":
                    raise
                return pdf_matplotlib(doc), f"matplotlib (chromium failed: {exc})"
    return pdf_matplotlib(doc), "matplotlib"
