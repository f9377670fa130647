"""The virtual impedance as a design variable: ``[design] rv_ohm`` and ``lv_h`` bands.

The virtual impedance Zv = Rv + j·ωn·Lv sits in the voltage reference of an inverter with inner
loops (`droopdesign.model.components.inverter`): the loops hold v_o = e − Zv·i_o, so the network
seen from the droop voltage changes with it, and with it the equilibrium and every row of A.
A is therefore not affine in Rv, Lv: a design with them is evaluated per design, each model
rebuilt at its own equilibrium (`droopdesign.analysis.inverter_batch.RebuildEvaluator`, behind
the same `droopdesign.design.scenarios.Case` as the ``droop``-mode designs), and the affine
fast path of every other design is untouched.

The variables extend `droopdesign.design.problem.Variables` by two rows after kp, kv, wf: Rv
(ohm) and Lv (H) of every inverter (fixed at the config's values where not designed or where
an inverter has no inner loops), normalized log-values like the gains. ∂λ/∂Rv_i and ∂λ/∂Lv_i
are w_kᴴ·(∂A/∂x)·v_k with ∂A/∂x the central difference of A rebuilt at x ± h, the equilibrium
re-solved there (as `droopdesign.analysis.moving_sensitivity`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from droopdesign import names as facts
from droopdesign._arrays import frozen
from droopdesign.analysis.inverter_batch import ConfigRebuildEvaluator, RebuildEvaluator
from droopdesign.analysis.moving_sensitivity import REL_STEP
from droopdesign.config import Config
from droopdesign.config.design import DesignSpec
from droopdesign.model.system import Gains

if TYPE_CHECKING:
    from droopdesign.analysis.modes import Modes

#: `droopdesign.design.problem.Variables` (which imports this module).
Variables = TypeVar("Variables")

#: Rows of the design's gains array past kp, kv, wf: the virtual resistance and inductance,
#: then the outer control's parameters (``[droop] law``'s keys, `droopdesign.names.OUTER_LAWS`).
RV_ROW, LV_ROW, OUTER_ROW = 3, 4, 5


def outer_keys(config: Config) -> tuple[str, ...]:
    """The keys of the outer control's parameters, in their rows' order from `OUTER_ROW`."""
    return tuple(facts.OUTER_LAWS[config.droop_law])


def row_of(config: Config, name: str) -> int:
    """The row of the rebuilt parameter `name` (``rv_ohm``, ``lv_h`` or an outer key)."""
    if name in ("rv_ohm", "lv_h"):
        return RV_ROW if name == "rv_ohm" else LV_ROW
    return OUTER_ROW + outer_keys(config).index(name)


def config_impedance(config: Config) -> np.ndarray:
    """(Rv ohm, Lv H, then the outer control's parameters) of every inverter, shape (2 + k,
    n) (Rv, Lv 0 without inner loops)."""
    keys = outer_keys(config)
    out = np.zeros((2 + len(keys), len(config.inverters)))
    for i, inv in enumerate(config.inverters):
        if inv.has_inner_loops:
            out[:2, i] = inv.control.rv_ohm, inv.control.lv_h
        out[2:, i] = [inv.outer_param(k) for k in keys]
    return out


def with_impedance(config: Config, rv: np.ndarray, lv: np.ndarray) -> Config:
    """`config` with the virtual impedance Rv (ohm), Lv (H) of every inverter (n,) replaced
    where it has inner loops."""
    invs = tuple(
        replace(inv, control=replace(inv.control, rv_ohm=float(rv[i]), lv_h=float(lv[i])))
        if inv.has_inner_loops
        else inv
        for i, inv in enumerate(config.inverters)
    )
    return replace(config, inverters=invs)


def with_outer(config: Config, values: np.ndarray) -> Config:
    """`config` with the outer control's parameters (k, n) (rows in `outer_keys` order)."""
    keys = outer_keys(config)
    invs = tuple(
        replace(inv, outer_params=tuple((k, float(values[j, i])) for j, k in enumerate(keys)))
        for i, inv in enumerate(config.inverters)
    )
    return replace(config, inverters=invs)


def with_design(config: Config, gains: np.ndarray) -> Config:
    """`config` at one design's gains (k, n): kp, kv, wf and, where k > 3, Rv and Lv, then
    the outer control's parameters."""
    g = np.asarray(gains)
    out = config.with_gains(g[0], g[1], g[2])
    if g.shape[0] > RV_ROW:
        out = with_impedance(out, g[RV_ROW], g[LV_ROW])
    if g.shape[0] > OUTER_ROW:
        out = with_outer(out, g[OUTER_ROW:])
    return out


def impedance_variables(
    variables: Variables, spec: DesignSpec, config: Config
) -> tuple[Variables, np.ndarray]:
    """`variables` (a `droopdesign.design.problem.Variables` of kp, kv, wf) extended by the
    rows Rv, Lv and the variables of `spec.impedance`; also the start z (the config's values,
    clipped to the box) of the new variables. Returns (variables, z0 of the new ones)."""
    n = variables.fixed.shape[1]
    inv_names = tuple(inv.name for inv in config.inverters)
    base = config_impedance(config)
    k_rows = base.shape[0]
    names, units = list(variables.names), list(variables.units)
    lo, hi = list(variables.log_lo), list(variables.log_hi)
    fixed = np.vstack([variables.fixed, base])
    index = np.vstack([variables.index, np.full((k_rows, n), -1)])
    ratio = np.vstack([variables.ratio, np.ones((k_rows, n))])
    z0 = []
    for sp in spec.impedance:
        row = row_of(config, sp.name)
        groups = [(k,) for k in sp.inverters] if sp.per_inverter else [sp.inverters]
        for j, group in enumerate(groups):
            label = sp.name if not sp.per_inverter else f"{sp.name}[{inv_names[group[0]]}]"
            a, b = np.log(sp.lo[j]), np.log(sp.hi[j])
            for k in group:
                index[row, k] = len(names)
                fixed[row, k] = np.nan
            start = np.mean([base[row - RV_ROW, k] for k in group])
            z0.append(float(np.clip((np.log(max(start, sp.lo[j])) - a) / (b - a), 0.0, 1.0)))
            names.append(label)
            units.append(sp.unit)
            lo.append(a)
            hi.append(b)
    extended = replace(
        variables,
        names=tuple(names),
        units=tuple(units),
        log_lo=frozen(np.array(lo, float)),
        log_hi=frozen(np.array(hi, float)),
        fixed=frozen(fixed),
        index=frozen(index),
        ratio=frozen(ratio),
    )
    return extended, np.array(z0)


def impedance_sensitivities(
    evaluator: RebuildEvaluator, gains: np.ndarray, modes: Modes
) -> np.ndarray:
    """∂λ/∂(Rv_i, Lv_i) (m, n, 2) of `modes` (the modes of the model at `gains` (5, n), left
    and right eigenvectors with wᴴv = 1), by A rebuilt at Rv ± h, Lv ± h of each inverter with
    inner loops (h = `REL_STEP` of the value, or of 1e-3 ohm / 1e-6 H at 0); 0 elsewhere."""
    g = np.asarray(gains, float)
    base = Gains(g[0], g[1], g[2])
    wn = evaluator.loops.omega_n  # xv = ωn·Lv, as the config's loops (`inner_loops`)
    left, right = np.asarray(modes.left), np.asarray(modes.right)
    sens = np.zeros((right.shape[1], g.shape[1], 2), complex)
    floor = (1e-3, 1e-6)
    for row in (0, 1):
        for i in np.asarray(evaluator.loops.index):
            x = g[RV_ROW + row, i]
            h = REL_STEP * (x if x > 0 else floor[row])
            a = []
            for sign in (1.0, -1.0):
                imp = g[RV_ROW:].copy()
                imp[row, i] = x + sign * h
                a.append(evaluator.model(base, imp[0], wn * imp[1]).state_matrix())
            da = (a[0] - a[1]) / (2.0 * h)
            sens[:, i, row] = np.einsum("ik,ij,jk->k", left.conj(), da, right)
    sens[np.asarray(modes.structural)] = 0.0
    return frozen(sens)


def rebuild_sensitivities(
    evaluator: ConfigRebuildEvaluator, gains: np.ndarray, modes: Modes
) -> np.ndarray:
    """∂λ/∂(row r of inverter i) (m, n, k − 3) of `modes` (the modes of the model at `gains`
    (k, n), wᴴv = 1) for the rows past kp, kv, wf the evaluator's designs move (0 for the
    others), by A rebuilt at the row's value ± h (h =
    `REL_STEP` of the value, or of the row's largest value (1 where all are 0) at 0), each
    design's equilibrium its own."""
    g = np.asarray(gains, float)
    left, right = np.asarray(modes.left), np.asarray(modes.right)
    sens = np.zeros((right.shape[1], g.shape[1], g.shape[0] - RV_ROW), complex)
    for row in evaluator.rows:
        top = np.max(np.abs(g[row]))
        for i in range(g.shape[1]):
            x = g[row, i]
            h = REL_STEP * (x if x > 0 else (top if top > 0 else 1.0))
            a = []
            for sign in (1.0, -1.0):
                moved = g.copy()
                moved[row, i] = x + sign * h
                a.append(evaluator.model(moved).state_matrix())
            da = (a[0] - a[1]) / (2.0 * h)
            sens[:, i, row - RV_ROW] = np.einsum("ik,ij,jk->k", left.conj(), da, right)
    sens[np.asarray(modes.structural)] = 0.0
    return frozen(sens)
