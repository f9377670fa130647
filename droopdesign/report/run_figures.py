"""The figures of a time-domain run, per unit, drawn from its arrays or from its folder (and a
design's trajectory, drawn from its record).

A run's signals are drawn per unit by default: P and Q of each inverter on its own rating
(``inverters[].rating_va``; an inverter without one on the apparent power of its set-point
or dispatch, |S0| = √(P0² + Q0²)), of each load on its nominal |S|, the voltage on the system's nominal
``voltage_v``; ``units="si"`` draws kW, kvar and V. The one voltage drawn is the droop law's
|E| (the source voltage the droop sets; at an inverter without a coupling impedance or inner
loops, the PCC voltage), line-to-line rms, in every figure; the E-PLLs' estimate of their
measured voltage (phase peak in the record) is converted to line-to-line rms too.

Figures (`SIMULATION_FIGURES`): ``response.png`` (P, Q, |E| and f of every inverter, the one a
``simulate`` writes by default), ``loads.png`` (P and Q of every load) and ``epll.png`` (the
E-PLL estimates of f and of the voltage beside the droop's own, runs with E-PLLs), the last two
with ``--figures all`` or drawn by ``report`` from ``timeseries.csv`` (`read_traces`).
``before_after_png``: a design's run with the config's gains (dashed) and the designed gains
(solid) on the same four panels.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from droopdesign.config.loader import LOAD_PREFIX
from droopdesign.report.figures import (
    LEGEND_IN,
    MAX_LINES,
    fixed_layout,
    new_figure,
    outside_legend,
    png_bytes,
    unit_lines,
)
from droopdesign.report.files import write_atomic

#: Phase peak to line-to-line rms: √3 / √2.
PEAK_TO_LL_RMS = math.sqrt(1.5)


@dataclass(frozen=True)
class Traces:
    """A run's signals as the figures draw them.

    Attributes
    ----------
    t_s : numpy.ndarray
        Sample times (s).
    outputs : mapping of str to numpy.ndarray
        The run's outputs (``<element>.<quantity>``, SI units as recorded).
    inverters, loads : tuple of str
        The inverters' names and the loads' elements (``load@<bus>``).
    power_va : mapping of str to float
        Each element's power base (VA); empty: SI figures.
    voltage_v : float or None
        The voltage base (V, line-to-line rms); None: SI figures.
    basis : str
        One line saying what the bases are (a figure's caption).
    """

    t_s: np.ndarray
    outputs: Mapping[str, np.ndarray]
    inverters: tuple[str, ...]
    loads: tuple[str, ...]
    power_va: Mapping[str, float] = field(default_factory=dict)
    voltage_v: float | None = None
    basis: str = "SI units"

    @property
    def per_unit(self) -> bool:
        """Whether the figures are drawn per unit."""
        return self.voltage_v is not None

    def power(self, element: str, quantity: str) -> np.ndarray:
        """P (``p_w``) or Q (``q_var``) of `element`: pu of its base, or kW / kvar."""
        y = np.asarray(self.outputs[f"{element}.{quantity}"], float)
        return y / self.power_va[element] if self.per_unit else y * 1e-3

    def voltage(self, key: str, phase_peak: bool = False) -> np.ndarray:
        """The voltage output `key` as line-to-line rms: pu of the base, or V."""
        y = np.asarray(self.outputs[key], float) * (PEAK_TO_LL_RMS if phase_peak else 1.0)
        return y / self.voltage_v if self.per_unit else y

    def label(self, quantity: str) -> str:
        """The y-axis label of ``p``, ``q``, ``v``, ``f``, ``v_epll``."""
        pu = self.per_unit
        return {
            "p": "P (pu)" if pu else "P (kW)",
            "q": "Q (pu)" if pu else "Q (kvar)",
            "v": f"|E| line-to-line rms ({'pu' if pu else 'V'})",
            "v_epll": f"|E|, E-PLL, LL rms ({'pu' if pu else 'V'})",
            "f": "f (Hz)",
        }[quantity]


def per_unit_bases(config: Any) -> dict[str, Any]:
    """The per-unit bases of a config's figures (a record: ``verdict.json``'s ``per_unit``).

    Returns
    -------
    dict
        ``voltage_v`` (the nominal line-to-line rms voltage, V), ``power_va`` (element → VA:
        each inverter's ``rating_va``, else its set-point |S0|, each load's nominal |S|; an
        element whose |S| is 0 gets the largest base of the others) and ``rated`` (the
        inverters whose base is their rating).
    """
    power: dict[str, float] = {}
    rated = []
    for inv in config.inverters:
        if inv.rating_va:
            power[inv.name] = float(inv.rating_va)
            rated.append(inv.name)
        else:
            power[inv.name] = float(math.hypot(inv.p_w, inv.q_var))
    for bus in config.buses:
        if bus.load is not None:
            power[LOAD_PREFIX + bus.name] = float(math.hypot(bus.load.p_w, bus.load.q_var))
    largest = max(power.values(), default=1.0) or 1.0
    power = {k: (v if v > 0 else largest) for k, v in power.items()}
    return {"voltage_v": float(config.system.voltage_v), "power_va": power, "rated": rated}


def _basis_line(bases: Mapping[str, Any], inverters: tuple[str, ...]) -> str:
    rated = set(bases.get("rated", ()))
    own = (
        "each inverter's rating_va"
        if rated >= set(inverters)
        else "each inverter's rating_va, or its set-point |S0| where none is given"
        if rated
        else "each inverter's set-point |S0| (no rating_va given)"
    )
    return (
        f"per unit: P, Q on {own}, loads on their nominal |S|; voltage on "
        f"{bases['voltage_v']:g} V line-to-line rms"
    )


def traces(
    t_s: np.ndarray,
    outputs: Mapping[str, np.ndarray],
    inverters: tuple[str, ...],
    bases: Mapping[str, Any] | None,
    units: str = "pu",
) -> Traces:
    """The `Traces` of a run's arrays; SI when `units` is ``si`` or no `bases` are known."""
    loads = tuple(sorted({k.rpartition(".")[0] for k in outputs if k.startswith(LOAD_PREFIX)}))
    if units == "si" or not bases:
        return Traces(np.asarray(t_s), outputs, tuple(inverters), loads)
    power = dict(bases["power_va"])
    missing = [e for e in (*inverters, *loads) if not power.get(e)]
    if missing:  # a record without this element's base: SI rather than a wrong base
        return Traces(np.asarray(t_s), outputs, tuple(inverters), loads)
    return Traces(
        np.asarray(t_s),
        outputs,
        tuple(inverters),
        loads,
        power,
        float(bases["voltage_v"]),
        _basis_line(bases, tuple(inverters)),
    )


def read_traces(folder: Path, units: str = "pu") -> tuple[Traces, dict[str, Any]] | None:
    """The `Traces` of a simulate folder (``timeseries.csv`` and ``verdict.json``) and its
    verdict record; None when either is missing or unreadable."""
    try:
        record = json.loads((folder / "verdict.json").read_text(encoding="utf-8"))
        with open(folder / "timeseries.csv", encoding="utf-8", newline="") as f:
            header = next(csv.reader(f))
            data = np.loadtxt(f, delimiter=",", ndmin=2)
    except (OSError, ValueError, StopIteration, UnicodeDecodeError):
        return None
    if not isinstance(record, dict) or data.shape[1] != len(header) or header[0] != "t_s":
        return None
    outputs = {k: data[:, j] for j, k in enumerate(header) if j > 0}
    bases = record.get("per_unit") if isinstance(record.get("per_unit"), dict) else None
    invs = [k[: -len(".p_w")] for k in header[1:] if k.endswith(".p_w")]
    invs = tuple(k for k in invs if not k.startswith(LOAD_PREFIX))
    try:
        return traces(data[:, 0], outputs, invs, bases, units), record
    except (KeyError, TypeError, ValueError):
        return traces(data[:, 0], outputs, invs, None, "si"), record


def _title(fig: Any, title: str, fontsize: float = 10) -> int:
    fig.suptitle(title, y=1.0 - 0.08 / fig.get_figheight(), va="top", fontsize=fontsize)
    return title.count("\n") + 1


def _footer(fig: Any, tr: Traces) -> None:
    fig.text(0.01, 0.01, tr.basis, fontsize=7, color="0.35", va="bottom")


def _legends(ax: Any, n_units: int) -> None:
    """One legend right of the top panel when every unit has its line (the same colours in
    every panel); one per panel when they are a band, whose extreme units differ by panel."""
    for a in ax if n_units > MAX_LINES else ax[:1]:
        outside_legend(a)


def _panels(tr: Traces, runs: list[tuple[Traces, str, str]], title: str, caption: str) -> bytes:
    """P, Q, |E|, f of every inverter, one panel each; `runs`: (traces, style, label)."""
    fig, ax = new_figure((8.5, 8.0), 4, 1, sharex=True)
    for k, (quantity, getter) in enumerate(
        (
            ("p", lambda r, n: r.power(n, "p_w")),
            ("q", lambda r, n: r.power(n, "q_var")),
            ("v", lambda r, n: r.voltage(f"{n}.v_ll_v")),
            ("f", lambda r, n: np.asarray(r.outputs[f"{n}.f_hz"], float)),
        )
    ):
        for r, style, label in runs:
            series = {n: getter(r, n) for n in r.inverters}
            unit_lines(
                ax[k], r.t_s, series, style, label, band_color="0.5" if style != "-" else "C0"
            )
        ax[k].set_ylabel(tr.label(quantity))
        ax[k].grid(alpha=0.3)
    ax[-1].set_xlabel("t (s)")
    _legends(ax, len(tr.inverters))
    n_title = _title(fig, title)
    fixed_layout(fig, title_lines=n_title, right=LEGEND_IN, bottom=0.75, hspace_in=0.25)
    _footer(fig, tr)
    return png_bytes(fig, dpi=100, caption=caption)


def response_png(tr: Traces, title: str) -> bytes:
    """``response.png``: P, Q, |E| and f of every inverter against time."""
    caption = (
        "P, Q, droop voltage |E| (line-to-line rms) and frequency of every inverter against "
        f"time; {tr.basis}"
    )
    return _panels(tr, [(tr, "-", "")], title, caption)


def before_after_png(before: Traces, after: Traces, title: str, t_from: float) -> bytes:
    """A design's response with the config's gains (dashed) and the designed ones (solid)."""
    caption = (
        "P, Q, droop voltage |E| (line-to-line rms) and frequency of every inverter with the "
        f"config's gains (dashed) and the designed gains (solid); {after.basis}"
    )
    cut = [
        (_after(r, t_from), style, label)
        for r, style, label in ((before, "--", "before"), (after, "-", "after"))
    ]
    return _panels(after, cut, title, caption)


def _after(tr: Traces, t_from: float) -> Traces:
    """`tr` from `t_from` (s) on (the figures of a step start just before it)."""
    keep = tr.t_s >= t_from
    outs = {k: np.asarray(v)[keep] for k, v in tr.outputs.items()}
    return Traces(tr.t_s[keep], outs, tr.inverters, tr.loads, tr.power_va, tr.voltage_v, tr.basis)


def loads_png(tr: Traces, title: str) -> bytes | None:
    """``loads.png``: P and Q of every load (None without loads)."""
    if not tr.loads:
        return None
    fig, ax = new_figure((8.5, 5.0), 2, 1, sharex=True)
    for k, (quantity, key) in enumerate((("p", "p_w"), ("q", "q_var"))):
        unit_lines(ax[k], tr.t_s, {n: tr.power(n, key) for n in tr.loads})
        ax[k].set_ylabel(tr.label(quantity))
        ax[k].grid(alpha=0.3)
    ax[-1].set_xlabel("t (s)")
    _legends(ax, len(tr.loads))
    fixed_layout(fig, title_lines=_title(fig, title), right=LEGEND_IN, bottom=0.75)
    _footer(fig, tr)
    caption = f"P and Q of every constant-impedance load against time; {tr.basis}"
    return png_bytes(fig, dpi=100, caption=caption)


def epll_png(tr: Traces, title: str) -> bytes | None:
    """``epll.png``: each E-PLL's estimate of f and of its voltage (dashed) beside the droop
    law's own f and |E| (solid); None for a run without E-PLLs."""
    with_epll = [n for n in tr.inverters if f"{n}.epll_f_hz" in tr.outputs]
    if not with_epll:
        return None
    fig, ax = new_figure((8.5, 5.0), 2, 1, sharex=True)
    unit_lines(ax[0], tr.t_s, {n: np.asarray(tr.outputs[f"{n}.f_hz"]) for n in with_epll})
    unit_lines(
        ax[0],
        tr.t_s,
        {n: np.asarray(tr.outputs[f"{n}.epll_f_hz"]) for n in with_epll},
        "--",
        "E-PLL",
    )
    unit_lines(ax[1], tr.t_s, {n: tr.voltage(f"{n}.v_ll_v") for n in with_epll})
    amp = {n: tr.voltage(f"{n}.epll_v_amp_v", phase_peak=True) for n in with_epll}
    unit_lines(ax[1], tr.t_s, amp, "--", "E-PLL")
    ax[0].set_ylabel(tr.label("f"))
    ax[1].set_ylabel(tr.label("v_epll"))
    for a in ax:
        a.grid(alpha=0.3)
    ax[-1].set_xlabel("t (s)")
    _legends(ax, len(with_epll))
    fixed_layout(fig, title_lines=_title(fig, title), right=LEGEND_IN, bottom=0.75)
    _footer(fig, tr)
    caption = (
        "frequency and voltage (line-to-line rms) of every inverter: the droop law's own "
        f"(solid) and its E-PLL's estimates (dashed); {tr.basis}"
    )
    return png_bytes(fig, dpi=100, caption=caption)


def trajectory_png(history: Any, method: str, objective: str) -> bytes | None:
    """``optimizer_trajectory.png``: the best loss against the designs evaluated, from the
    record's ``solver.history`` ((evaluations, best loss) rows); None when it is empty."""
    h = np.asarray(history, float)
    if h.ndim != 2 or h.shape[0] == 0 or h.shape[1] < 2:
        return None
    fig, ax = new_figure((6, 3.5))
    y = h[:, 1]
    ok = np.isfinite(y)
    ax.plot(h[ok, 0], y[ok], "-", drawstyle="steps-post")
    ax.set_xlabel("designs evaluated")
    ax.set_ylabel("best loss so far")
    ax.set_title(f"{method}: {objective} (loss = −margin)")
    ax.grid(alpha=0.3)
    fixed_layout(fig, title_lines=1)
    caption = f"the best loss (−margin) of the {method} search against the designs it evaluated"
    return png_bytes(fig, dpi=110, caption=caption)


#: The figures of a time-domain run: file name → (drawer, drawn by default).
SIMULATION_FIGURES: Mapping[str, tuple[Callable[[Traces, str], bytes | None], bool]] = {
    "response.png": (response_png, True),
    "loads.png": (loads_png, False),
    "epll.png": (epll_png, False),
}


def figure_names(which: str) -> tuple[str, ...]:
    """The file names of the figure set `which` (`droopdesign.names.FIGURE_SETS`)."""
    if which == "none":
        return ()
    return tuple(n for n, (_, main) in SIMULATION_FIGURES.items() if main or which == "all")


def write_run_figures(
    tr: Traces, title: str, out: Path, names: tuple[str, ...] | list[str]
) -> list[Path]:
    """Draw the figures `names` of `tr` into `out`; returns the paths written."""
    paths = []
    for name in names:
        png = SIMULATION_FIGURES[name][0](tr, title)
        if png is not None:
            paths.append(write_atomic(out / name, png))
    return paths
