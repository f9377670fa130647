"""Results as pandas DataFrames: eigenvalues, margins, participation, time series.

Each frame is built from the same values the records hold (`droopdesign.report`), with units
in the column names.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from droopdesign import names
from droopdesign.analysis import Modes


def mode_names(modes: Modes) -> list[str]:
    """``λ1``, ``λ2``, … (the order of `modes`, least damped first; as in analysis.md)."""
    return [f"λ{k + 1}" for k in range(np.asarray(modes.eigenvalues).size)]


def _level_rows(level: str, modes: Modes, min_share: float) -> dict[str, Any]:
    lam = np.asarray(modes.eigenvalues)
    return {
        "level": [level] * lam.size,
        "mode": mode_names(modes),
        "re": lam.real,
        "im": lam.imag,
        "damping": np.asarray(modes.damping, float),
        "freq_hz": np.asarray(modes.freq_hz, float),
        "label": list(modes.labels) if modes.labels else [None] * lam.size,
        "structural": np.asarray(modes.structural, bool),
        "counted": np.asarray(modes.selected(min_share=min_share), bool),
    }


def eigenvalue_frame(levels: Mapping[str, Modes], min_share: float | None = None) -> Any:
    """Every computed mode of every level, one row each.

    Columns: ``level``, ``mode`` (λk, least damped first within a level), ``re`` (1/s), ``im``
    (rad/s), ``damping`` (ζ, NaN for the structural mode), ``freq_hz`` (|Im λ|/2π), ``label``
    (``structural``, or the group of states that takes the largest part: droop, voltage,
    network, measurement, inner_loop, filter), ``structural``, ``counted`` (a droop/voltage
    mode the margins count).
    """
    import pandas as pd

    from droopdesign.analysis.modes import DROOP_SHARE

    share = DROOP_SHARE if min_share is None else min_share
    ordered = [lv for lv in names.LEVEL_NAMES if lv in levels] + [
        lv for lv in levels if lv not in names.LEVEL_NAMES
    ]
    parts = [pd.DataFrame(_level_rows(lv, levels[lv], share)) for lv in ordered]
    return pd.concat(parts, ignore_index=True)


def margin_frame(levels: Mapping[str, Modes], min_share: float | None = None) -> Any:
    """The margins of every level, one row each (index ``level``).

    Columns: ``min_damping`` and ``decay_rate_1_s`` over the counted (droop/voltage) modes,
    ``min_damping_all`` and ``decay_rate_all_1_s`` over every non-structural mode, ``stable``
    (every non-structural mode decays).
    """
    import pandas as pd

    from droopdesign.analysis.modes import DROOP_SHARE

    share = DROOP_SHARE if min_share is None else min_share
    rows = []
    for lv, m in levels.items():
        zeta, decay = m.margins(min_share=share)
        rows.append(
            {
                "level": lv,
                "min_damping": zeta,
                "decay_rate_1_s": decay,
                "min_damping_all": m.min_damping,
                "decay_rate_all_1_s": m.decay_rate,
                "stable": bool(m.decay_rate > 0),
            }
        )
    return pd.DataFrame(rows).set_index("level")


def participation_frame(modes: Modes) -> Any:
    """Normalized participation factors, states (rows, in the polar states ``DG1.omega``,
    ``DG1.angle``, ``DG1.E``, then the level's others) × modes (columns λ1 …); each column
    sums to 1."""
    import pandas as pd

    part = np.asarray(modes.participation)
    return pd.DataFrame(
        part, index=list(modes.participation_states)[: part.shape[0]], columns=mode_names(modes)
    )


def timeseries_frame(t_s: np.ndarray, outputs: Mapping[str, np.ndarray]) -> Any:
    """A run's outputs, one column each (``DG1.p_w`` …), indexed by ``t_s`` (s)."""
    import pandas as pd

    frame = pd.DataFrame({k: np.asarray(v) for k, v in outputs.items()})
    frame.index = pd.Index(np.asarray(t_s), name="t_s")
    return frame
