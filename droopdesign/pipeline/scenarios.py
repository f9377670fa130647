"""The scenarios of a design run: each recomputed from scratch, the worst one validated.

A design over ``[design]`` scenarios claims a worst-case margin. The run recomputes every case
(the nominal system and each scenario, `droopdesign.design.scenarios.scenario_config` of the
designed config) from its config through the level analysis, records the margin of each next to
what the problem claimed, checks the worst against the method's claim and names the worst case,
which the validation simulates besides the nominal system.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from droopdesign.analysis.levels import level_analysis
from droopdesign.config import Config
from droopdesign.config.design import DesignSpec
from droopdesign.design.objectives import claims_of, objective
from droopdesign.design.scenarios import NOMINAL, scenario_config
from droopdesign.errors import InputError
from droopdesign.model import system_from_config


def scenario_margins(designed: Config, spec: DesignSpec, claimed: np.ndarray) -> list[dict]:
    """Per case (nominal first, then `spec.scenarios`): its description, the margins over the
    counted modes recomputed from the case's config at the designed gains, and the margins the
    design problem claimed (`claimed`: ``Evaluation.case_margins`` of the design, (cases, 2)).
    A case whose level cannot be built gets ``error``."""
    out = []
    for k, sc in enumerate((None, *spec.scenarios)):
        cfg = scenario_config(designed, sc)
        row: dict[str, Any] = {
            "name": NOMINAL if sc is None else sc.name,
            "load_scale": 1.0 if sc is None else sc.load_scale,
            "line_out": None if sc is None else sc.line_out,
            "inverter_out": None if sc is None else sc.inverter_out,
            "set_points": [] if sc is None else [vars(s) for s in sc.set_points],
            "claimed_min_damping": float(claimed[k, 0]),
            "claimed_decay_rate_1_s": float(claimed[k, 1]),
        }
        try:
            la = level_analysis(cfg, system_from_config(cfg), spec.fidelity)
            zeta, decay = la.modes.margins(min_share=spec.min_share)
            row |= {"min_damping_counted": zeta, "decay_rate_counted_1_s": decay}
        except InputError as exc:
            row |= {"error": str(exc.rule), "min_damping_counted": np.nan}
            row["decay_rate_counted_1_s"] = np.nan
        out.append(row)
    return out


def _figures(rows: list[dict], spec: DesignSpec, shape: tuple[float, float] | None) -> np.ndarray:
    """Each case's figure of merit: the decay rate (1/s) for ``max_decay``, the D-region scale
    t = min(decay/σ, ζ/ζ_ref) of `shape` (σ 1/s, ζ_ref) for ``max_region``, else the damping."""
    zeta = np.array([r["min_damping_counted"] for r in rows], float)
    decay = np.array([r["decay_rate_counted_1_s"] for r in rows], float)
    return objective(spec.objective).case_figure(zeta, decay, shape)


def worst_case(
    rows: list[dict], spec: DesignSpec, shape: tuple[float, float] | None = None
) -> dict:
    """The case of least margin (`_figures`; NaN first)."""
    vals = _figures(rows, spec, shape)
    return rows[int(np.argmin(np.where(np.isnan(vals), -np.inf, vals)))]


def scenario_checks(
    rows: list[dict], spec: DesignSpec, loss: float, shape: tuple[float, float] | None = None
) -> list[tuple]:
    """(name, value, rule, passed) of the worst case against the method's claim (`loss`);
    `shape` (σ 1/s, ζ_ref) is the D-region's of a ``max_region`` design."""
    n = len(rows)
    zeta = float(np.min([r["min_damping_counted"] for r in rows]))
    decay = float(np.min([r["decay_rate_counted_1_s"] for r in rows]))
    return claims_of(spec, zeta, decay, loss, f"worst of {n} cases", shape)


def worst_config(designed: Config, spec: DesignSpec, name: str) -> Config | None:
    """The designed config in the scenario `name` (None for the nominal system)."""
    for sc in spec.scenarios:
        if sc.name == name:
            return scenario_config(designed, sc)
    return None
