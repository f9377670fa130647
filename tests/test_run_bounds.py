"""The bounds of a simulation run are counts, never time (`droopdesign.simulate.integrate`):
a run too long or too large for them is refused from the config or before it starts (exit 2,
naming the key and the numbers); a run that needs more solver steps than its budget, or more
steps to one output time than CVODES may take, ends as a ``fail`` with the bound in its
reason, the same way on every machine and at any load; sweeps go through the same bounds."""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from clirun import run_cli

from droopdesign.config import parse_config
from droopdesign.errors import InputError
from droopdesign.model import operating_point, system_from_config
from droopdesign.pipeline.sweep.verdicts import simulate_point
from droopdesign.simulate import get_simulator, integrate

ROOT = Path(__file__).resolve().parents[1]
CASE1 = (ROOT / "configs" / "paper_case1.toml").read_text()


def _case(tmp_path: Path | None = None, **sim: str) -> str:
    """Case I's config text with `sim` replacing [simulation] keys (TOML values as text)."""
    text = CASE1
    for key, value in sim.items():
        text, n = re.subn(rf"^{key} = .*$", f"{key} = {value}", text, count=1, flags=re.M)
        assert n == 1, key
    if tmp_path is not None:
        (tmp_path / "case.toml").write_text(text)
    return text


def _one_line(r, code: int) -> str:
    assert r.returncode == code, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.mark.parametrize(("t_end", "dt"), [("2000.0", "0.001"), ("1e6", "1.0")])
def test_a_run_longer_than_its_bound_is_refused_from_the_config(tmp_path, t_end, dt):
    # issue 23's runs without end: refused before anything is computed
    _case(tmp_path, t_end_s=t_end, dt_s=dt)
    line = _one_line(run_cli("simulate", "case.toml", "--out", "o", cwd=tmp_path), 2)
    assert "case.toml: simulation.t_end_s: must be ≤ 1000 s" in line
    pieces = float(t_end) / integrate.CHECK_S
    assert f"{pieces:.3g} pieces, at most 20000" in line
    assert not (tmp_path / "o" / "verdict.json").exists()


def test_an_output_larger_than_its_bound_is_refused_before_the_run_starts(tmp_path):
    # 1e6 rows (within the 2e6 points a config may ask for) × the 27 states of case I's EMT
    _case(tmp_path, t_end_s="500.0", dt_s="0.0005", measurement='"lowpass"')
    line = _one_line(run_cli("simulate", "case.toml", "--out", "o", cwd=tmp_path), 2)
    m = re.search(r"(\d+) output rows × (\d+) states = ([0-9.e+]+) values", line)
    assert m is not None and line.startswith("droopdesign: error: case.toml: simulation.dt_s:"), (
        line
    )
    rows, states = int(m[1]), int(m[2])
    assert rows == 1_000_001 and rows * states > integrate.MAX_OUTPUT_VALUES
    # the dt_s it proposes fits the bound
    dt_min = float(re.search(r"at least ([0-9.e+-]+) s", line)[1])
    assert (500.0 / dt_min + 1) * states <= integrate.MAX_OUTPUT_VALUES


def _emt_case1(t_end: str = "1.0") -> tuple:
    cfg = parse_config(_case(measurement='"lowpass"', t_end_s=t_end), "case1.toml")
    system = system_from_config(cfg)
    return cfg, system, operating_point(system)


def test_a_run_past_its_step_budget_fails_the_same_way_every_time(monkeypatch):
    cfg, system, op = _emt_case1()
    sim = get_simulator("emt", "cvodes")
    full = sim.run(cfg, system, op, cfg.simulation)
    assert full.status == "ok" and full.solver_steps > 0
    limit = full.solver_steps // 3  # reached within the first segment (0-0.5 s)
    monkeypatch.setattr(integrate, "MAX_RUN_STEPS", limit)
    runs = [sim.run(cfg, system, op, cfg.simulation) for _ in range(2)]
    for r in runs:
        assert r.status == "failed"
        assert r.message.startswith("step bound reached: "), r.message
        assert f"above the {limit} a run may take" in r.message
        assert r.solver_steps > limit
    first, second = runs
    # a count, not a clock: the same stop, the same rows, every time
    assert first.message == second.message and first.solver_steps == second.solver_steps
    np.testing.assert_array_equal(first.t_s, second.t_s)
    # the rows it kept are the unbounded run's (the piece that crossed the budget is kept)
    k = first.t_s.size
    assert 0 < k < full.t_s.size and first.t_s[-1] == pytest.approx(0.5)
    np.testing.assert_array_equal(first.states, full.states[:k])


def test_the_scipy_path_counts_every_step_against_the_same_budget(monkeypatch):
    cfg, system, op = _emt_case1()
    sc = replace(cfg.simulation, backend="phasor", fidelity="quasi_static", solver="scipy")
    sim = get_simulator("phasor", "scipy")
    full = sim.run(cfg, system, op, sc)
    assert full.status == "ok" and full.solver_steps > 10
    monkeypatch.setattr(integrate, "MAX_RUN_STEPS_SCIPY", full.solver_steps // 2)
    cut = sim.run(cfg, system, op, sc)
    assert cut.status == "failed" and cut.message.startswith("step bound reached: ")
    assert cut.solver_steps == full.solver_steps // 2 + 1  # stopped at the first step over
    k = cut.t_s.size
    np.testing.assert_array_equal(cut.states, full.states[:k])


def test_a_runaway_run_fails_on_its_step_bound_with_nothing_on_stderr(tmp_path):
    # a set-point step of 1e6 × rated on the quasi-static level: the angle spins ever faster
    text = _case(backend='"phasor"', measurement='"lowpass"', t_end_s="0.6")
    text = text.replace('backend = "phasor"', 'backend = "phasor"\nfidelity = "quasi_static"')
    text = text.replace("t_s = 0.5", "t_s = 0.1").replace("p_step_rel = 0.10", "p_step_rel = 1e6")
    (tmp_path / "runaway.toml").write_text(text)
    r = run_cli("simulate", "runaway.toml", "--json", "--out", "o", cwd=tmp_path)
    assert r.returncode == 3, r.stderr
    assert r.stderr == ""  # CVODES' own warnings are the run's message, not stderr lines
    data = json.loads(r.stdout)
    assert data["verdict"] == "fail" and data["status"] == "failed"
    # the limit of an output interval of dt_s = 1e-4 s
    limit = integrate.piece_step_limit(np.array([1e-4, 2e-4]))
    assert limit == integrate.STEPS_PER_OUTPUT + round(integrate.STEPS_PER_S * 1e-4)
    assert f"more than {limit} steps to one output time" in data["message"], data["message"]


def test_a_sweeps_simulate_columns_have_the_same_bounds(monkeypatch):
    cfg, _, _ = _emt_case1()
    sc = replace(cfg.simulation, backend="phasor", fidelity="dynamic_network", t_end_s=0.6)
    sc = replace(sc, events=tuple(replace(e, t_s=0.2) for e in sc.events))
    assert simulate_point(cfg, sc)["sim_status"] == "pass"
    monkeypatch.setattr(integrate, "MAX_RUN_STEPS", 20)
    row = simulate_point(cfg, sc)
    assert row["sim_status"] == "fail" and "step bound reached" in row["sim_reasons"]
    monkeypatch.setattr(integrate, "MAX_OUTPUT_VALUES", 1000)
    row = simulate_point(cfg, sc)
    assert row["sim_status"] == "error" and "simulation.dt_s" in row["sim_reasons"]


def test_the_bound_on_rows_times_states_names_the_numbers():
    sc = replace(parse_config(CASE1).simulation, t_end_s=2.0, dt_s=1e-4)
    integrate.check_run_size(integrate.MAX_OUTPUT_VALUES // 20_001, sc)  # fits exactly
    with pytest.raises(InputError, match=r"20001 output rows × 1001 states") as exc:
        integrate.check_run_size(1001, sc)
    assert exc.value.key == "simulation.dt_s"


def test_the_documented_bounds_are_the_codes():
    doc = (ROOT / "docs" / "config.md").read_text()
    table = doc.split("### Bounds of a run", 1)[1].split("\n### ", 1)[0]
    assert f"≤ {integrate.MAX_RUN_STEPS:,} with `cvodes`" in table
    assert f"≤ {integrate.MAX_RUN_STEPS_SCIPY:,} with `scipy`" in table
    assert f"≤ {integrate.STEPS_PER_OUTPUT} + {integrate.STEPS_PER_S:,} per second" in table
    assert f"≤ {integrate.MAX_OUTPUT_VALUES:.0e}".replace("e+0", "e") in table
    assert f"pieces of at most {integrate.CVODES_MAX_PIECE_S:g} s" in table
    assert f"pieces of {integrate.CHECK_S * 1000:g} ms" in table
