"""The contract every registered design method must meet (parametrized from the registry):
a design inside the box, its loss what the problem says, deterministic for a seed, an
optimizer trajectory that never gets worse, and an improvement on the paper case's
objective at the paper's gains."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CONFIGS

from droopdesign.config import parse_config
from droopdesign.design.base import get_method, method_names
from droopdesign.design.problem import design_problem
from droopdesign.errors import ConfigError

PREFERRED = ("max_damping", "max_decay")


def _objective(name: str) -> str:
    """The first of `PREFERRED` the method handles (the lmi method: max_decay only)."""
    for objective in PREFERRED:
        try:
            get_method(name, objective)
        except ConfigError:  # not handled: try the next
            continue
        return objective
    raise AssertionError(f"method {name} handles none of {PREFERRED}")


def _problem(objective: str):
    base = (CONFIGS / "paper_case2.toml").read_text().split("[design]")[0]
    design = (
        f'objective = "{objective}"\nfidelity = "quasi_static"\nkp = 0.0005\nkv = 0.0005\n'
        'wf = [20.0, 300.0]\nper_inverter = ["wf"]\ntrials = 60\nstarts = 3\nlmi_iterations = 2\n'
    )
    return design_problem(parse_config(base + "[design]\n" + design, "paper_case2+design"))


@pytest.mark.parametrize(
    "name",  # the lmi method's two solves take ~14 s CPU
    [pytest.param(n, marks=pytest.mark.slow) if n == "lmi" else n for n in method_names()],
)
def test_method_contract(name):
    objective = _objective(name)
    problem = _problem(objective)
    m = get_method(name, objective)
    a, b = m.solve(problem), m.solve(problem)
    assert np.all((a.z >= 0) & (a.z <= 1)) and a.z.shape == (problem.d,)
    assert a.loss == pytest.approx(float(problem.evaluate(a.z).loss[0]), rel=1e-9, abs=1e-12)
    assert np.array_equal(a.z, b.z)
    h = np.asarray(a.history)
    assert np.all(np.diff(h[:, 1][np.isfinite(h[:, 1])]) <= 1e-12)
    assert a.evaluations > 0 and a.message
    # the designed gains lie in the bands, and beat the paper's own gains on the objective
    gains = np.asarray(problem.evaluate(a.z).gains)[:, 0]
    assert np.all(gains[2] >= 20.0 * (1 - 1e-9)) and np.all(gains[2] <= 300.0 * (1 + 1e-9))
    np.testing.assert_allclose(gains[:2], 5e-4, rtol=1e-12)
    nominal = float(problem.evaluate(np.asarray(problem.z_nominal)).loss[0])
    assert a.loss < nominal - 1e-4 * abs(nominal)
