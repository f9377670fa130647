"""Simulation verdicts of a ``simulate`` sweep: each point's config runs the sweep's scenario
(`droopdesign.pipeline.sweep.plan.sweep_scenario`) and its verdict is summarized in the
`SIM_COLUMNS`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from droopdesign.config import Config, SimulationSpec
from droopdesign.config.sweep import AxisSpec
from droopdesign.errors import InputError
from droopdesign.pipeline.simulate import run_simulation
from droopdesign.pipeline.sweep.columns import SIM_COLUMNS, SIM_REASONS_MAX
from droopdesign.pipeline.sweep.points import config_at


def _clip(text: str, limit: int = SIM_REASONS_MAX) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


#: The response-metric columns and the `droopdesign.validate.metrics` summary keys each is
#: the largest (``sim_ise_s``: the sum) of (docs/metrics.md).
_METRIC_COLUMNS = (
    ("sim_settling_s", ("p_settling_s", "q_settling_s")),
    ("sim_overshoot_pct", ("p_overshoot_pct", "q_overshoot_pct")),
    ("sim_ise_s", ("p_ise_sum_s", "q_ise_sum_s")),
    ("sim_f_nadir_hz", ("f_nadir_hz",)),
    ("sim_f_zenith_hz", ("f_zenith_hz",)),
    ("sim_rocof_hz_s", ("rocof_hz_s",)),
)


def _metric_row(verdict: Any) -> dict[str, float]:
    """The response metrics of a verdict (NaN where the run gave none)."""
    if verdict.metrics is None:
        return {c: float("nan") for c, _ in _METRIC_COLUMNS}
    s = verdict.metrics.summary()
    row = {c: float(max(s[k] for k in keys)) for c, keys in _METRIC_COLUMNS}
    row["sim_ise_s"] = float(s["p_ise_sum_s"] + s["q_ise_sum_s"])
    return row


def _error_row(reason: str, wall: float) -> dict[str, Any]:
    return {
        "sim_status": "error",
        "sim_reasons": _clip(reason),
        **{c: float("nan") for c, _ in _METRIC_COLUMNS},
        "sim_growing": False,
        "sim_wall_s": wall,
    }


def simulate_point(config: Config, scenario: SimulationSpec) -> dict[str, Any]:
    """Simulate `scenario` on one point's config and summarize the verdict.

    Parameters
    ----------
    config : Config
        The point's config (`config_at`).
    scenario : SimulationSpec
        The scenario (`sweep_scenario`), which replaces the config's own.

    Returns
    -------
    dict
        The point's value of every column of `SIM_COLUMNS` (``sim_settling_s``, the worst P
        or Q settling time, ``sim_ise_s``, the summed P and Q ISE, and ``sim_wall_s`` in s,
        ``sim_overshoot_pct``, the worst P or Q overshoot, in % of the commanded step, the
        frequency extremes in Hz, the largest RoCoF over 100 ms in Hz/s: the response metrics
        of `droopdesign.validate.metrics`, docs/metrics.md). An input error (no operating point,
        a network the backend cannot model) or a non-finite matrix is ``sim_status = "error"``
        with its message, never an exception.
    """
    cfg = replace(config, simulation=scenario, sweep=None)
    t0 = time.perf_counter()
    try:
        verdict = run_simulation(cfg, backend=scenario.backend).verdict
    except InputError as exc:
        reason = f"{exc.key}: {exc.rule}" if exc.key else exc.rule
        verdict = None
    except np.linalg.LinAlgError as exc:
        reason, verdict = f"linear algebra failed: {exc}", None
    wall = time.perf_counter() - t0
    if verdict is None:
        return _error_row(reason, wall)
    growing = (
        verdict.simulation_status == "diverged"
        or verdict.growth is not None
        or any(
            (m["well_excited"] or m.get("strong", False)) and m["re"] > 0.0
            for m in verdict.identified_modes
        )
    )
    return {
        "sim_status": "pass" if verdict.passed else "fail",
        "sim_reasons": _clip("; ".join(verdict.reasons)),
        **_metric_row(verdict),
        "sim_growing": bool(growing),
        "sim_wall_s": wall,
    }


def simulation_columns(
    config: Config, axes: Sequence[AxisSpec], values: np.ndarray, scenario: SimulationSpec
) -> dict[str, Any]:
    """The `SIM_COLUMNS` of a batch of points (rows of `values`, columns in `axes` order):
    one run per point, in point order; the text columns as `pyarrow` string arrays."""
    import pyarrow as pa

    rows = [simulate_point(config_at(config, axes, v), scenario) for v in values]
    cols: dict[str, Any] = {}
    for name in SIM_COLUMNS:
        column = [r[name] for r in rows]
        if name in ("sim_status", "sim_reasons"):
            cols[name] = pa.array(column, pa.string())
        elif name == "sim_growing":
            cols[name] = np.array(column, bool)
        else:
            cols[name] = np.array(column, float)
    return cols
