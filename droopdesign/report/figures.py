"""Figures drawn on matplotlib's Agg canvas directly: no pyplot, a fixed layout, one draw each.

`new_figure` makes a `matplotlib.figure.Figure` on its own `FigureCanvasAgg` (pyplot, its
figure manager and its import of every backend module are never touched); `fixed_layout`
places the axes with margins given in inches, so that a figure is drawn once, by `png_bytes`
(``tight_layout`` and ``constrained`` layouts measure every text by drawing it first).
`decimated` reduces a long series to at most `FIGURE_POINTS` points keeping each bucket's
minimum and maximum, so peaks and overshoots stay where they are. `unit_lines` draws one
quantity of many units: a line each up to `MAX_LINES` units, else the band of all of them and
the two extreme units, so that no legend of twenty entries covers the traces; `outside_legend`
puts a legend right of the data, in the margin `LEGEND_IN` that `fixed_layout` leaves for it.
`png_bytes` writes the figure's caption into the PNG (its ``Description`` text chunk), where
`png_description` reads it back for the report.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

#: The most points a figure draws per line.
FIGURE_POINTS = 2000

#: Fixed margins (inches) of `fixed_layout`: room for tick labels of up to about seven
#: characters and an axis label on the left, an x label below, a legend-free right edge.
MARGIN_IN = MappingProxyType({"left": 0.95, "right": 0.25, "bottom": 0.6, "top": 0.3})

#: Height (inches) of one line of a figure's title at the default font size.
TITLE_LINE_IN = 0.22

#: The most units drawn as a line each; more are drawn as a band and their two extremes.
MAX_LINES = 8

#: Right margin (inches) of a figure whose legend sits right of its axes.
LEGEND_IN = 1.75

#: The longest legend entry (characters), longer names shortened with "…".
LEGEND_CHARS = 22


def decimated(t: np.ndarray, y: np.ndarray, max_points: int = FIGURE_POINTS) -> tuple:
    """(t, y) with at most `max_points` points.

    Each of ``max_points // 2`` buckets of consecutive samples keeps its minimum and its
    maximum, in time order (a bucket whose minimum and maximum are one sample keeps it once); a
    series no longer than `max_points` is returned as it is.

    Parameters
    ----------
    t : numpy.ndarray
        Sample times (s), increasing.
    y : numpy.ndarray
        Samples (any unit), one per time.
    max_points : int
        The most points returned.
    """
    n = t.size
    if n <= max_points:
        return t, y
    buckets = max_points // 2
    edges = np.linspace(0, n, buckets + 1).astype(int)
    lo = edges[:-1]
    width = int(np.max(np.diff(edges)))
    # Padded index table: row b holds bucket b's sample indices, padded with its last index.
    idx = np.minimum(lo[:, None] + np.arange(width)[None, :], edges[1:, None] - 1)
    seg = y[idx]
    rows = np.arange(buckets)
    picked = (idx[rows, np.argmin(seg, axis=1)], idx[rows, np.argmax(seg, axis=1)])
    keep = np.unique(np.concatenate(picked))
    return t[keep], y[keep]


def new_figure(figsize: tuple[float, float], nrows: int = 1, ncols: int = 1, **kw: Any) -> tuple:
    """A figure on its own Agg canvas and its axes (as `Figure.subplots` returns them).

    Parameters
    ----------
    figsize : tuple of float
        Width and height (inches).
    nrows, ncols : int
        The grid of axes.
    **kw
        Passed to `Figure.subplots` (``sharex``, ``squeeze``, ...).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kw)


def fixed_layout(
    fig: Any, title_lines: int = 0, hspace_in: float = 0.35, **margin_in: float
) -> None:
    """Place the axes with fixed margins (inches), leaving `title_lines` lines for a suptitle.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure whose subplot grid is placed.
    title_lines : int
        Lines of the figure's suptitle (0: none).
    hspace_in : float
        Vertical gap between stacked axes (inches; their shared x tick labels are hidden).
    **margin_in : float
        Overrides of `MARGIN_IN` (``left``, ``right``, ``bottom``, ``top``).
    """
    m = {**MARGIN_IN, **margin_in}
    w, h = fig.get_size_inches()
    top = m["top"] + title_lines * TITLE_LINE_IN
    n_rows = fig.axes[0].get_gridspec().nrows if fig.axes else 1
    ax_h = (h - top - m["bottom"] - (n_rows - 1) * hspace_in) / max(n_rows, 1)
    fig.subplots_adjust(
        left=m["left"] / w,
        right=1.0 - m["right"] / w,
        bottom=m["bottom"] / h,
        top=1.0 - top / h,
        hspace=hspace_in / ax_h if n_rows > 1 else 0.2,
    )


def png_bytes(fig: Any, dpi: int = 110, caption: str | None = None) -> bytes:
    """The figure drawn once, as PNG bytes.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        A figure made by `new_figure`.
    dpi : int
        Resolution (dots per inch).
    caption : str, optional
        What the figure shows, stored as the PNG's ``Description`` (`png_description`).
    """
    buf = io.BytesIO()
    meta = {"Description": caption} if caption else None
    fig.savefig(buf, format="png", dpi=dpi, metadata=meta)
    return buf.getvalue()


def png_description(path: str | Path) -> str | None:
    """The ``Description`` text of a PNG file (the caption `png_bytes` stored), or None."""
    from PIL import Image  # matplotlib's own dependency

    try:
        with Image.open(path) as im:
            text = im.info.get("Description")
    except Exception:  # noqa: BLE001 - an unreadable image has no caption
        return None
    return text if isinstance(text, str) and text.strip() else None


def _short(name: str) -> str:
    return name if len(name) <= LEGEND_CHARS else name[: LEGEND_CHARS - 1] + "…"


def unit_lines(
    ax: Any,
    t: np.ndarray,
    series: Mapping[str, np.ndarray],
    style: str = "-",
    label: str = "",
    band_color: str = "C0",
) -> None:
    """Draw one quantity of several units against `t`.

    Up to `MAX_LINES` units: a line each, unit k in colour ``Ck`` (the same unit, the same
    colour in every panel and every figure), labelled with its name and `label`. More units:
    the band between the smallest and the largest value of all units at each time (labelled
    ``all N (min–max)``) in `band_color`, and the two units that reach the overall maximum and
    minimum as lines of their own.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    t : numpy.ndarray
        Sample times (s), shape (N,).
    series : mapping of str to numpy.ndarray
        Each unit's samples (N,), in the figure's unit.
    style : str
        Line style of the units' lines (``"-"``, ``"--"``).
    label : str
        Appended to each legend entry (e.g. ``"before"``).
    band_color : str
        Colour of the band (many units).
    """
    suffix = f" {label}" if label else ""
    if len(series) <= MAX_LINES:
        for k, (name, y) in enumerate(series.items()):
            ax.plot(
                *decimated(t, y), style, color=f"C{k % 10}", lw=1.0, label=_short(name) + suffix
            )
        return
    names = list(series)
    y = np.vstack([series[n] for n in names])
    lo, hi = np.min(y, axis=0), np.max(y, axis=0)
    tl, lo_d = decimated(t, lo)
    th, hi_d = decimated(t, hi)
    grid = np.union1d(tl, th)
    ax.fill_between(
        grid,
        np.interp(grid, tl, lo_d),
        np.interp(grid, th, hi_d),
        color=band_color,
        alpha=0.25 if style == "-" else 0.12,
        lw=0,
        label=f"all {len(names)} (min–max){suffix}",
    )
    top = names[int(np.argmax(np.max(y, axis=1)))]
    bottom = names[int(np.argmin(np.min(y, axis=1)))]
    for name, color in ((top, "C3"), (bottom, "C2"))[: 1 if top == bottom else 2]:
        ax.plot(
            *decimated(t, series[name]), style, color=color, lw=1.0, label=_short(name) + suffix
        )


def outside_legend(ax: Any, fontsize: float = 7.5) -> None:
    """The axes' legend right of its data, top-aligned, in the `LEGEND_IN` margin."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(
            handles,
            labels,
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            borderaxespad=0.0,
            fontsize=fontsize,
            frameon=False,
        )
