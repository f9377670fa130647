"""Figures on the Agg canvas (droopdesign.report.figures, run_figures): decimation against the
full series, the fixed layout keeps every text inside its figure, pyplot is never imported,
many units drawn as a band and their extremes with the legend outside the data, per unit on
the ratings; the CSV reads back the run's arrays bit for bit."""

from __future__ import annotations

import csv
import io
import subprocess
import sys

import numpy as np
import pytest
from clirun import ENV, ROOT

from droopdesign.report.figures import (
    decimated,
    fixed_layout,
    new_figure,
    png_bytes,
    png_description,
)

CASE = ROOT / "configs" / "paper_case1.toml"


def _loop_decimated(t, y, max_points):
    """The reference: the bucket loop the vectorized `decimated` replaced."""
    edges = np.linspace(0, t.size, max_points // 2 + 1).astype(int)
    keep = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        a, b = lo + int(np.argmin(y[lo:hi])), lo + int(np.argmax(y[lo:hi]))
        keep += [a, b]
    idx = np.unique(keep)
    return t[idx], y[idx]


def test_decimated_equals_the_bucket_loop_and_keeps_each_buckets_extrema():
    rng = np.random.default_rng(3)
    for n, points in ((2001, 2000), (5004, 2000), (10_001, 2000), (12_345, 600), (999, 100)):
        t = np.sort(rng.uniform(0.0, 1.0, n))
        y = np.cumsum(rng.standard_normal(n))
        y[n // 3] = 50.0 + np.abs(y).max()  # a one-sample spike
        td, yd = decimated(t, y, points)
        tr, yr = _loop_decimated(t, y, points)
        assert np.array_equal(td, tr) and np.array_equal(yd, yr)
        assert td.size <= points and np.all(np.diff(td) > 0)
        assert yd.max() == y.max() and yd.min() == y.min()
        # every bucket's extrema survive: the running max over the kept points in a bucket
        edges = np.linspace(0, n, points // 2 + 1).astype(int)
        kept = np.searchsorted(t, td)
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            inside = (kept >= lo) & (kept < hi)
            assert yd[inside].max() == y[lo:hi].max() and yd[inside].min() == y[lo:hi].min()


def _outside(fig) -> float:
    """How far (inches) the drawn artists (titles, labels, tick labels, legends) reach past
    the figure's edges after one draw; 0 when everything is inside."""
    fig.canvas.draw()
    bb = fig.get_tightbbox(fig.canvas.get_renderer())  # inches
    w, h = fig.get_size_inches()
    return max(0.0, -bb.x0, -bb.y0, bb.x1 - w, bb.y1 - h)


def test_fixed_layout_keeps_titles_labels_and_ticks_inside_the_figure():
    """The layout the run figures use: a two-line suptitle, an axes title, seven-character
    tick labels, stacked axes with a shared x axis."""
    fig, ax = new_figure((8, 6), 2, 1, sharex=True)
    t = np.linspace(0.0, 1.0, 500)
    ax[0].plot(t, 59.8 + 0.6 * np.sin(40 * t), label="DG1")
    ax[1].plot(t, -12345.6 * np.cos(30 * t), label="DG1")
    ax[0].set_ylabel("frequency (Hz)")
    ax[1].set_ylabel("Q (kvar)")
    ax[1].set_xlabel("t (s)")
    ax[0].set_title("real and reactive power of each inverter")
    ax[0].legend(loc="best", fontsize=8)
    fig.suptitle(
        "Paper case I: emt/cvodes, verdict FAIL\nunstable: grows at +11.43 1/s", y=0.99, va="top"
    )
    fixed_layout(fig, title_lines=3)
    assert _outside(fig) < 0.01
    assert png_bytes(fig).startswith(b"\x89PNG")


def test_simulate_figures_without_pyplot_and_inside_their_canvas(tmp_path):
    """The simulate command's figures: drawn without importing pyplot (its import was a
    third of the command), each a PNG of the size its figure asks for; the default is the one
    figure of four panels, ``all`` adds the loads."""
    code = (
        "import sys\n"
        "from droopdesign.config import load_config\n"
        "from droopdesign.pipeline import run_simulation\n"
        "from droopdesign.report import write_simulation\n"
        f"run = run_simulation(load_config({str(CASE)!r}), backend='phasor')\n"
        f"main = write_simulation(run, {str(tmp_path / 'main')!r})\n"
        f"every = write_simulation(run, {str(tmp_path / 'all')!r}, figures='all')\n"
        "print(sorted(p.name for p in main if p.suffix == '.png'))\n"
        "print(sorted(p.name for p in every if p.suffix == '.png'))\n"
        "print('pyplot' if 'matplotlib.pyplot' in sys.modules else 'no pyplot')\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=ENV, cwd=ROOT
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[-3:] == ["['response.png']", "['loads.png', 'response.png']", "no pyplot"]
    from PIL import Image

    sizes = {p: Image.open(tmp_path / "all" / p).size for p in ("response.png", "loads.png")}
    assert sizes == {"response.png": (850, 800), "loads.png": (850, 500)}
    caption = png_description(tmp_path / "main" / "response.png")
    assert caption.startswith("P, Q, droop voltage |E|") and "480 V line-to-line rms" in caption


def test_csv_reads_back_the_runs_arrays_exactly():
    """timeseries.csv, written by pyarrow in one call: csv.reader gives back the header (names
    with commas and quotes) and every float64 bit for bit (nan, ±inf, −0, 1/3, 1e300, a
    subnormal)."""
    from droopdesign.report.simulation import timeseries_csv

    rng = np.random.default_rng(5)

    class _Res:
        t_s = np.linspace(0.0, 0.5, 7)
        outputs = {
            "DG,1.p_w": np.array([1.0 / 3.0, -0.0, 1e300, 5e-324, np.pi, -2.5e-17, 7.0]),
            'b "x".q_var': np.array([np.nan, np.inf, -np.inf, -123456.789012345, 0.1, 1e-5, 2.0]),
            "load@1.p_w": rng.standard_normal(7) * 1e4,
        }

    class _Run:
        result = _Res()

    text = timeseries_csv(_Run())
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0] == ["t_s", "DG,1.p_w", 'b "x".q_var', "load@1.p_w"]
    back = np.array([[float(x) for x in row] for row in rows[1:]])
    data = np.column_stack([_Res.t_s, *_Res.outputs.values()])
    assert back.shape == data.shape
    assert np.array_equal(back, data, equal_nan=True)
    assert np.array_equal(np.signbit(back), np.signbit(data))  # −0 stays −0


def _traces(n: int, rating: float | None = None):
    from droopdesign.report.run_figures import traces

    t = np.linspace(0.0, 1.0, 5001)
    names = tuple(f"inverter number {k} of the west feeder" for k in range(n))
    outputs = {}
    for k, name in enumerate(names):
        p0 = 1000.0 * (k + 1)
        outputs[f"{name}.p_w"] = p0 * (1 + 0.1 * np.tanh(20 * (t - 0.5)) * np.sin(k + t))
        outputs[f"{name}.q_var"] = 0.5 * outputs[f"{name}.p_w"]
        outputs[f"{name}.v_ll_v"] = 480.0 + k + np.sin(30 * t)
        outputs[f"{name}.f_hz"] = 60.0 + 0.01 * k * np.sin(20 * t)
    bases = {
        "voltage_v": 480.0,
        "power_va": {
            n_: (rating or np.hypot(1000.0 * (k + 1), 500.0 * (k + 1)))
            for k, n_ in enumerate(names)
        },
        "rated": list(names) if rating else [],
    }
    return traces(t, outputs, names, bases), outputs, names


def test_many_units_are_a_band_and_their_extremes_with_the_legend_outside():
    """24 inverters: no 24-entry legend: the band of all (min–max of the data at each time,
    its extremes those of the data) and the two extreme units, the legend right of the axes;
    each panel's values are the recorded ones over each unit's base."""
    from droopdesign.report.figures import MAX_LINES, new_figure, outside_legend, unit_lines

    tr, outputs, names = _traces(24)
    p = {n: tr.power(n, "p_w") for n in names}
    fig, ax = new_figure((8.5, 4))
    unit_lines(ax, tr.t_s, p)
    outside_legend(ax)
    fixed_layout(fig, right=1.75)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(labels) == 3 and labels[0] == "all 24 (min–max)"
    every = np.vstack(list(p.values()))
    top = names[int(np.argmax(every.max(axis=1)))]
    bottom = names[int(np.argmin(every.min(axis=1)))]
    assert labels[1:] == [top[:21] + "…", bottom[:21] + "…"]  # names cut to 22 characters
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    assert band.max() == pytest.approx(every.max(), rel=1e-12)
    assert band.min() == pytest.approx(every.min(), rel=1e-12)
    # per unit on |S0| = hypot(P0, Q0): the plotted extreme equals the recorded one over it
    line = ax.get_lines()[0]
    k = names.index(top)
    assert line.get_ydata().max() == pytest.approx(
        outputs[f"{top}.p_w"].max() / np.hypot(1000.0 * (k + 1), 500.0 * (k + 1)), rel=1e-12
    )
    # the legend lies right of the data, inside the figure
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    leg, axes = ax.get_legend().get_window_extent(r), ax.get_window_extent(r)
    assert leg.x0 >= axes.x1 and _outside(fig) < 0.01
    few, *_ = _traces(MAX_LINES)
    fig, ax = new_figure((8.5, 4))
    unit_lines(ax, few.t_s, {n: few.power(n, "p_w") for n in few.inverters})
    assert len(ax.get_lines()) == MAX_LINES and not ax.collections


def test_response_figure_per_unit_on_ratings_and_in_si():
    """The P panel on each inverter's rating_va (when given), the voltage on the nominal
    line-to-line rms voltage; SI: kW and V as recorded; every text inside the figure."""
    from PIL import Image

    from droopdesign.report.run_figures import response_png, traces

    tr, outputs, names = _traces(3, rating=20_000.0)
    assert "each inverter's rating_va" in tr.basis
    assert np.allclose(tr.power(names[2], "p_w"), outputs[f"{names[2]}.p_w"] / 20_000.0)
    assert np.allclose(tr.voltage(f"{names[0]}.v_ll_v"), outputs[f"{names[0]}.v_ll_v"] / 480.0)
    assert tr.label("v") == "|E| line-to-line rms (pu)"
    si = traces(tr.t_s, outputs, names, None)
    assert np.allclose(si.power(names[1], "q_var"), outputs[f"{names[1]}.q_var"] / 1e3)
    assert si.label("p") == "P (kW)" and si.label("v") == "|E| line-to-line rms (V)"
    png = response_png(tr, "title")
    assert Image.open(io.BytesIO(png)).size == (850, 800)
