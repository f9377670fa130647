"""Analytic eigenvalue sensitivities agree with central differences of the eigenvalues."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from netgen import random_network_doc, to_toml

from droopdesign.analysis import GAIN_NAMES
from droopdesign.config import parse_config
from droopdesign.model import Gains
from droopdesign.pipeline import run_analysis
from droopdesign.pipeline.analyze import Analysis

ROOT = Path(__file__).resolve().parents[1]


def _rerun(an: Analysis, gains: Gains) -> np.ndarray:
    """Eigenvalues with other gains: operating point (droop mode) and A recomputed from scratch."""
    from dataclasses import replace

    from droopdesign.analysis import modal_analysis
    from droopdesign.model import operating_point, state_matrix

    s = replace(an.system, gains=gains)
    op = operating_point(s)
    a = state_matrix(
        op.e, s.network.y_reduced, gains.kp, gains.kv / s.basis_scale, gains.wf, s.network.measure
    )
    return np.asarray(modal_analysis(a, op.e, s.network.inverter_names).eigenvalues)


def _docs():
    paper = tomllib.loads((ROOT / "configs" / "paper_case1.toml").read_text())
    out = [
        ("paper-dispatch", paper),
        ("paper-droop", {**paper, "operating_point": {"mode": "droop"}}),
    ]
    coupled = tomllib.loads((ROOT / "configs" / "paper_case1_coupling.toml").read_text())
    out += [
        ("coupled-dispatch", coupled),
        ("coupled-droop", {**coupled, "operating_point": {"mode": "droop"}}),
    ]
    rng = np.random.default_rng(99)
    for k in range(4):
        mode = ("dispatch", "droop")[k % 2]
        out.append(
            (f"random{k}-{mode}", random_network_doc(rng, mode, n_inv=int(rng.integers(2, 6))))
        )
    return out


@pytest.mark.parametrize(("name", "doc"), _docs(), ids=[d[0] for d in _docs()])
def test_sensitivities_match_central_differences(name, doc):
    an = run_analysis(parse_config(to_toml(doc)))
    lam = np.asarray(an.paper.modes.eigenvalues)
    keep = ~np.asarray(an.paper.modes.structural)
    gap = np.array([np.min(np.abs(np.delete(lam, k) - lam[k])) for k in range(lam.size)])
    keep &= gap > 1e-3 * np.max(np.abs(lam))  # simple, well-separated eigenvalues only
    assert keep.sum() >= 2
    g = an.system.gains
    base = np.array([g.kp, g.kv, g.wf])
    for i in range(an.system.n):
        for j, gname in enumerate(GAIN_NAMES):
            h = 1e-5 * base[j, i]
            vals = []
            for sign in (1.0, -1.0):
                b = base.copy()
                b[j, i] += sign * h
                pert = _rerun(an, Gains(kp=b[0], kv=b[1], wf=b[2]))
                vals.append(pert[np.argmin(np.abs(pert[None, :] - lam[:, None]), axis=1)])
            fd = (vals[0] - vals[1]) / (2 * h)
            analytic = an.paper.sensitivities[:, i, j]
            scale = np.max(np.abs(fd[keep])) + 1e-30
            np.testing.assert_allclose(
                analytic[keep], fd[keep], rtol=0, atol=1e-5 * scale, err_msg=f"{gname}[{i}]"
            )
