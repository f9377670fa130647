"""From a point's axis values to what is evaluated: its config (`config_at`), its gains
(`gains_at`), its operating-point group (`operating_point_groups`) and the batched evaluator of
that operating point at the sweep's level (`prepare_evaluator`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from droopdesign.analysis import BatchEvaluator
from droopdesign.analysis.levels import level_evaluator
from droopdesign.config import Config
from droopdesign.config.sweep import GAIN_PARAMS, AxisSpec
from droopdesign.model import system_from_config


def config_at(config: Config, axes: Sequence[AxisSpec], values: Sequence[float]) -> Config:
    """The config of one point: `config` with each axis of `axes` set to its value.

    Gains and dispatch replace the inverters' values; ``load_scale`` multiplies the P and Q of
    the targeted loads; ``impedance_scale`` multiplies the targeted lines' R and X (shunt B
    unchanged).
    """
    buses, lines, invs = list(config.buses), list(config.lines), list(config.inverters)
    for axis, v in zip(axes, values, strict=True):
        v = float(v)
        if axis.param == "load_scale":
            for k, b in enumerate(buses):
                if b.load is not None and axis.target in (None, b.name):
                    buses[k] = replace(b, load=b.load.scaled(v))
        elif axis.param == "impedance_scale":
            for k, ln in enumerate(lines):
                if axis.target in (None, ln.name):
                    lines[k] = replace(ln, r_ohm=ln.r_ohm * v, x_ohm=ln.x_ohm * v)
        else:
            for k, inv in enumerate(invs):
                if axis.target in (None, inv.name):
                    invs[k] = replace(inv, **{axis.param: v})
    return replace(config, buses=tuple(buses), lines=tuple(lines), inverters=tuple(invs))


def gains_at(
    config: Config, axes: Sequence[AxisSpec], values: np.ndarray, gain_cols: Sequence[int]
) -> list[np.ndarray]:
    """The gains of a batch of points: kp (rad/s per W), kv (V per var), wf (rad/s), each of
    shape (batch, inverters): the config's gains with the gain axes `gain_cols` (columns of
    `values`, indices into `axes`) set."""
    invs = config.inverters
    inverter_names = [i.name for i in invs]
    out = []
    for param in GAIN_PARAMS:
        g = np.tile(np.array([getattr(i, param) for i in invs], float), (values.shape[0], 1))
        for j in gain_cols:
            a = axes[j]
            if a.param == param:
                if a.target is None:
                    g[:, :] = values[:, j : j + 1]
                else:
                    g[:, inverter_names.index(a.target)] = values[:, j]
        out.append(g)
    return out


def operating_point_groups(
    values: np.ndarray, op_cols: Sequence[int]
) -> list[tuple[tuple[float, ...], np.ndarray]]:
    """The points of a batch by operating point: (the values of the `op_cols` axes, the rows of
    `values` that have them), in the order of those values; one group ``((), all rows)``
    without operating-point axes."""
    if not op_cols:
        return [((), np.arange(values.shape[0]))]
    keys, inverse, counts = np.unique(
        values[:, list(op_cols)], axis=0, return_inverse=True, return_counts=True
    )
    order = np.argsort(np.asarray(inverse).reshape(-1), kind="stable")
    parts = np.split(order, np.cumsum(counts)[:-1])
    return [(tuple(keys[g]), parts[g]) for g in range(keys.shape[0])]


def prepare_evaluator(config: Config, fidelity: str) -> BatchEvaluator:
    """The batched evaluator of `config`'s operating point at level `fidelity`
    (`droopdesign.analysis.levels.level_evaluator`: in ``droop`` mode the level's network
    alone, each design's own equilibrium being solved in the batch, so no equilibrium is
    needed at the configured gains, one without would otherwise fail the whole group).

    Raises
    ------
    InputError
        No operating point, or a network the level cannot model.
    """
    return level_evaluator(config, system_from_config(config), fidelity)
