"""Two identical inverters on a lossless line: eigenvalues against a hand-derived closed form.

Droop mode, E0 = V_nom, equal ω0, P0 = Q0 = 0, no load: the equilibrium carries no power, and
with X the line reactance and E the LL rms voltage the linearization decouples into
  common angle:                       λ = 0 (structural)
  common frequency, common voltage:   λ = −wf, −wf
  voltage difference:                 λ = −wf·(1 + 2·kv'·E/X),   kv' = kv / c (voltage basis)
  angle/frequency difference:         s² + wf·s + 2·kp·wf·E²/X = 0
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from netgen import to_toml
from refmodel import match

from droopdesign.config import parse_config
from droopdesign.pipeline import run_analysis

BASES = {"line_to_line_rms": 1.0, "phase_rms": 1 / math.sqrt(3), "phase_peak": math.sqrt(2 / 3)}


@pytest.mark.parametrize("basis", list(BASES))
@pytest.mark.parametrize(
    ("kp", "kv", "wf", "x"), [(5e-4, 5e-4, 75.4, 3.0), (2e-4, 1e-3, 150.0, 0.7)]
)
def test_two_inverters_lossless_line(basis, kp, kv, wf, x):
    e, c = 480.0, BASES[basis]
    doc = {
        "system": {"name": "two", "frequency_hz": 60.0, "voltage_v": e},
        "droop": {"kp": kp, "kv": kv, "wf": wf, "voltage_basis": basis},
        "operating_point": {"mode": "droop"},
        "buses": [{"name": "a"}, {"name": "b"}],
        "lines": [{"from": "a", "to": "b", "r_ohm": 0.0, "x_ohm": x}],
        "inverters": [
            {"name": n, "bus": n, "p_w": 0.0, "q_var": 0.0, "e0_v": c * e} for n in ("a", "b")
        ],
    }
    an = run_analysis(parse_config(to_toml(doc)))
    disc = wf**2 - 4 * 2 * kp * wf * e**2 / x
    root = np.sqrt(complex(disc))
    expected = np.array(
        [0.0, -wf, -wf, -wf * (1 + 2 * (kv / c) * e / x), (-wf + root) / 2, (-wf - root) / 2]
    )
    got, want = match(np.asarray(an.paper.modes.eigenvalues), expected)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * wf)
    assert an.paper.modes.eigenvalues[an.paper.modes.structural][0] == pytest.approx(
        0.0, abs=1e-9 * wf
    )
