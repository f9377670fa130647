"""The paper comparison (docs/paper_comparison.md) checked against the published Tables II, IV."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "docs"))

from paper_reconstruction import PUBLISHED, match, paper_literal_eigenvalues  # noqa: E402

from droopdesign.config import load_config  # noqa: E402
from droopdesign.pipeline import run_analysis  # noqa: E402


@pytest.mark.parametrize("case", ["paper_case1", "paper_case2"])
def test_paper_literal_model_reproduces_published_table(case):
    lam = paper_literal_eigenvalues(case)
    _, err, left = match(lam, PUBLISHED[case])
    assert err.max() < 0.55  # every published eigenvalue within 0.55 rad/s
    # the three left out are the three slowest of the nine
    assert np.sort(np.abs(left)) == pytest.approx(np.sort(np.abs(lam))[:3])


@pytest.mark.parametrize("case", ["paper_case1", "paper_case2"])
def test_physical_model_differs_from_published_table(case):
    an = run_analysis(load_config(ROOT / "configs" / f"{case}.toml"))
    lam = np.asarray(an.paper.modes.eigenvalues)
    _, err, _ = match(lam, PUBLISHED[case])
    assert err.max() > 30.0  # not bent to match: the lightly damped pairs are absent in the paper
    assert an.paper.modes.min_damping < 0.3


def test_voltage_level_is_sharply_determined():
    """Standard voltage bases do not reproduce the tables; only about 129 V does."""
    for v0, worst in ((480.0, 50.0), (480.0 / np.sqrt(3), 30.0), (120.0, 5.0)):
        errs = [match(paper_literal_eigenvalues(c, v0), PUBLISHED[c])[1].max() for c in PUBLISHED]
        assert min(errs) > worst
