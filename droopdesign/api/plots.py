"""The API's figures, drawn with the report layer's figure helpers
(`droopdesign.report.figures`: a figure on its own Agg canvas, a fixed layout, decimated
series), returned as matplotlib Figures (a notebook shows them; ``fig.savefig`` writes one).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from droopdesign.analysis import Modes
from droopdesign.report.figures import decimated, fixed_layout, new_figure

#: (output quantity, axis label, scale) of the time-series figure.
QUANTITIES = (
    ("p_w", "P (kW)", 1e-3),
    ("q_var", "Q (kvar)", 1e-3),
    ("v_ll_v", "|E| line-to-line rms (V)", 1.0),
    ("f_hz", "f (Hz)", 1.0),
)


def eigenvalue_figure(
    sets: Sequence[tuple[str, Modes, str]], title: str, min_share: float | None = None
) -> Any:
    """The eigenvalues of each (label, modes, marker) in the complex plane: the counted
    (droop/voltage) modes large, the others small and grey, the structural mode left out."""
    from droopdesign.analysis.modes import DROOP_SHARE

    share = DROOP_SHARE if min_share is None else min_share
    fig, ax = new_figure((7, 5))
    focus = []
    for label, modes, marker in sets:
        lam = np.asarray(modes.eigenvalues)
        sel = modes.selected(min_share=share)
        other = ~sel & ~np.asarray(modes.structural)
        kw = {"mfc": "none"} if marker == "o" else {}
        ax.plot(lam[sel].real, lam[sel].imag, marker, ms=8, label=f"{label}: counted", **kw)
        ax.plot(
            lam[other].real, lam[other].imag, marker, ms=4, color="0.6", label=f"{label}: other"
        )
        focus.append(lam[sel] if sel.any() else lam[~np.asarray(modes.structural)])
    pts = np.concatenate(focus) if focus else np.zeros(1)
    xmin = 1.3 * min(float(pts.real.min()), -1.0)
    ymax = 1.3 * max(float(np.abs(pts.imag).max()), 1.0)
    ax.axvline(0.0, color="k", lw=0.5)
    ax.set_xlim(xmin, max(0.05 * -xmin, 1.0))
    ax.set_ylim(-ymax, ymax)
    ax.set_xlabel("Re λ (1/s)")
    ax.set_ylabel("Im λ (rad/s)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fixed_layout(fig, title_lines=1)
    return fig


def timeseries_figure(
    runs: Sequence[tuple[str, Any, str]], inverters: Sequence[str], title: str
) -> Any:
    """P, Q, |E| and f of every inverter over time, one axis each, for each (label, result,
    line style) (a `droopdesign.simulate.SimulationResult`); each inverter in its colour."""
    fig, axes = new_figure((8, 9), len(QUANTITIES), 1, sharex=True)
    for label, res, style in runs:
        for ax, (quantity, ylabel, scale) in zip(axes, QUANTITIES, strict=True):
            for k, name in enumerate(inverters):
                key = f"{name}.{quantity}"
                if key in res.outputs:
                    t, y = decimated(res.t_s, np.asarray(res.outputs[key]) * scale)
                    tag = f"{name} {label}".strip()
                    ax.plot(t, y, style, color=f"C{k % 10}", lw=1.0, label=tag)
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    if len(inverters) * len(runs) <= 12:
        axes[0].legend(fontsize=7, ncol=2, loc="best")
    fig.suptitle(title, y=1.0 - 0.08 / fig.get_figheight(), va="top")
    fixed_layout(fig, title_lines=1)
    return fig
