"""Growth of a response, read from its envelope: independent of any mode identification.

A run whose response grows is unstable whatever a fit of its poles says. The record after the
last event is cut into `CHUNKS` equal pieces; the peak-to-peak excursion of a signal in each
piece is its envelope (offset-free, so a step to a new equilibrium does not count). Its growth
rate σ is that of the best fit c·exp(σt) + b (c, b ≥ 0, relative error) of the envelope at the
pieces' mid times, leaving out the first piece (the event's own transient): an exponential on a
constant background (noise, a steady ripple), so a mode that rises out of noise late is read at
its own rate. A signal grows when that slope is at
least `min_rate` (1/s), its last piece has the largest excursion of all, that excursion is at
least `MIN_RATIO` times the first's, and it is larger than the signal's floor (what counts as
visible: noise and solver ripple below it are never growth).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

#: Pieces the post-event record is cut into.
CHUNKS = 8
#: Least ratio of the last piece's excursion to the first's (after the event's piece).
MIN_RATIO = 2.0
#: Least samples per piece.
MIN_SAMPLES = 8


@dataclass(frozen=True)
class Growth:
    """The clearest visible growth of a run (the signal whose envelope rises the most).

    Attributes
    ----------
    rate_1_s : float
        Growth rate of its envelope (1/s).
    signal : str
        Its name.
    t_from_s, t_to_s : float
        The span the rate was fitted on (s).
    ratio : float
        Excursion of the last piece over that of the first fitted piece.
    """

    rate_1_s: float
    signal: str
    t_from_s: float
    t_to_s: float
    ratio: float

    def to_dict(self) -> dict[str, float | str]:
        """A JSON-ready dict."""
        return {
            "rate_1_s": self.rate_1_s,
            "signal": self.signal,
            "t_from_s": self.t_from_s,
            "t_to_s": self.t_to_s,
            "ratio": self.ratio,
        }

    def reason(self) -> str:
        """The verdict's reason: ``unstable: grows at … 1/s …``."""
        return (
            f"unstable: grows at {self.rate_1_s:+.2f} 1/s (the envelope of {self.signal} from "
            f"{self.t_from_s:.3f} to {self.t_to_s:.3f} s, ×{self.ratio:.3g})"
        )


def _envelope(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mid times, peak-to-peak excursion) of `y` over `CHUNKS` equal pieces of `t`."""
    edges = np.linspace(t[0], t[-1], CHUNKS + 1)
    idx = np.searchsorted(t, edges)
    idx[-1] = t.size
    mids, p2p = [], []
    for a, b in zip(idx[:-1], idx[1:], strict=True):
        if b - a >= 1:
            seg = y[a:b]
            mids.append(0.5 * (t[a] + t[b - 1]))
            p2p.append(float(np.max(seg) - np.min(seg)))
    return np.asarray(mids), np.asarray(p2p)


def _fit_rate(t: np.ndarray, p2p: np.ndarray) -> float:
    """σ (1/s) of the best fit p2p ≈ c·exp(σ·t) + b with c, b ≥ 0 (an exponential on a
    constant background), in relative error: the σ on a grid, then refined."""
    # imported here: only a growing run is fitted (scipy.optimize is 0.25 s of every import)
    from scipy.optimize import minimize_scalar, nnls

    def misfit(sigma: float) -> float:
        basis = np.column_stack([np.exp(sigma * (t - t[-1])), np.ones_like(t)]) / p2p[:, None]
        return float(nnls(basis, np.ones_like(t))[1])

    span = max(float(t[-1] - t[0]), 1e-12)
    grid = np.geomspace(1e-2 / span, 100.0 / span, 120)
    k = int(np.argmin([misfit(float(x)) for x in grid]))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    return float(minimize_scalar(misfit, bounds=(lo, hi), method="bounded").x)


def signal_growth(
    t: np.ndarray, y: np.ndarray, floor: float, min_rate: float
) -> tuple[float, float] | None:
    """(growth rate in 1/s, last-to-first ratio) of one signal `y` sampled at `t` (s), or None
    when it does not grow (module docstring); `floor` is its visible size (signal unit)."""
    if t.size < CHUNKS * MIN_SAMPLES or not np.all(np.isfinite(y)):
        return None
    mids, p2p = _envelope(t, y)
    mids, p2p = mids[1:], p2p[1:]
    if p2p.size < 3 or p2p[-1] <= floor or p2p[-1] < np.max(p2p) or p2p[0] <= 0:
        return None
    ratio = float(p2p[-1] / p2p[0])
    rate = _fit_rate(mids - mids[0], p2p)
    if rate < min_rate or ratio < MIN_RATIO:
        return None
    return rate, ratio


def envelope_growth(
    t: np.ndarray,
    signals: Mapping[str, np.ndarray],
    t_from: float,
    floors: Mapping[str, float],
    min_rate: float,
) -> Growth | None:
    """The clearest growth among `signals` after `t_from` (s): that of the signal whose
    envelope rises the most; None when none grows.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Sample times (s).
    signals : mapping of name to ndarray (N,)
    t_from : float
        Start of the judged record (s), e.g. the last event.
    floors : mapping of name to float
        Each signal's visible excursion (its unit); smaller is never growth.
    min_rate : float
        Least growth rate (1/s) reported, e.g. the inverse of the record's length.
    """
    t = np.asarray(t, float)
    keep = t > t_from
    found: list[tuple[float, float, str]] = []
    for name, y in signals.items():
        g = signal_growth(t[keep], np.asarray(y, float)[keep], floors[name], min_rate)
        if g is not None:
            found.append((g[1], g[0], name))
    if not found:
        return None
    ratio, rate, name = max(found)  # the clearest growth: the largest rise
    tk = t[keep]
    mids, _ = _envelope(tk, tk)
    return Growth(rate, name, float(mids[1]), float(tk[-1]), ratio)
