"""Analysis: modes, margins, participation factors, sensitivities, batched evaluation."""

from droopdesign.analysis.batch import (
    BatchEvaluator,
    BatchResult,
    deflate,
    evaluate_batch,
    householder,
)
from droopdesign.analysis.modes import Modes, damping_ratio, modal_analysis, mode_order
from droopdesign.analysis.sensitivity import GAIN_NAMES, eigen_sensitivities

__all__ = [
    "GAIN_NAMES",
    "BatchEvaluator",
    "BatchResult",
    "Modes",
    "damping_ratio",
    "deflate",
    "eigen_sensitivities",
    "evaluate_batch",
    "householder",
    "modal_analysis",
    "mode_order",
]
