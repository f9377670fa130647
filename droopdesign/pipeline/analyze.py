"""The ``analyze`` job: config → operating point → A → modes, margins, sensitivities."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.analysis import Modes, eigen_sensitivities, modal_analysis
from droopdesign.config import Config, load_config
from droopdesign.errors import InputError
from droopdesign.model import (
    DroopSystem,
    OperatingPoint,
    operating_point,
    state_matrix,
    system_from_config,
)


@dataclass(frozen=True)
class Analysis:
    """Everything ``analyze`` computes for one config.

    Attributes
    ----------
    a : ndarray, shape (3n, 3n)
        State matrix in the states ``system.state_names()``.
    sensitivities : ndarray of complex, shape (3n, n, 3)
        ∂λ_k/∂(kp_i, kv_i, wf_i), see `droopdesign.analysis.eigen_sensitivities`.
    """

    config: Config
    system: DroopSystem
    op: OperatingPoint
    a: np.ndarray
    modes: Modes
    sensitivities: np.ndarray


def run_analysis(config: Config) -> Analysis:
    """Analyze a validated config.

    Raises
    ------
    InputError
        With the config's file attached, if no operating point exists.
    """
    try:
        system = system_from_config(config)
        op = operating_point(system)
    except InputError as exc:
        raise exc.with_file(config.source) from None
    g = system.gains
    a = state_matrix(op.e, system.network.y_reduced, g.kp, g.kv / system.basis_scale, g.wf)
    modes = modal_analysis(a, op.e, system.network.inverter_names)
    return Analysis(
        config=config,
        system=system,
        op=op,
        a=frozen(a),
        modes=modes,
        sensitivities=eigen_sensitivities(system, op, modes),
    )


def analyze_file(path: str | Path) -> Analysis:
    """Load `path` and analyze it."""
    return run_analysis(load_config(path))
