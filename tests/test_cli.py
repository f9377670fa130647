"""The real CLI: the paper case end to end, and bad input (exit 2, one line, no traceback)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from clirun import run_cli

ROOT = Path(__file__).resolve().parents[1]
CASE1 = (ROOT / "configs" / "paper_case1.toml").read_text()


def test_analyze_paper_case_writes_table_and_files(tmp_path):
    out = tmp_path / "out"
    r = run_cli("analyze", "configs/paper_case1.toml", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "structural" in r.stdout and "min damping ratio" in r.stdout
    data = json.loads((out / "analysis.json").read_text())
    assert (out / "analysis.md").read_text().startswith("# Analysis: Paper case I")
    qs = data["levels"]["quasi_static"]["eigenvalues"]
    lams = [complex(e["re"], e["im"]) for e in qs if not e["structural"]]
    assert len(lams) == 8
    # the least-damped pair of the S = V·I* model (SPEC §3: near −36.5 ± 132.0j)
    assert any(abs(z - complex(-36.49, 132.04)) < 0.05 for z in lams)
    # the configured level is dynamic_network: 9 + 2·(3 lines + 3 loads) states
    assert data["model"]["fidelity"] == "dynamic_network" and len(data["eigenvalues"]) == 21
    dyn = [complex(e["re"], e["im"]) for e in data["eigenvalues"]]
    assert any(abs(z - complex(-28.72, 145.83)) < 0.05 for z in dyn)
    assert data["trust"]["trusted"] is False and "WARNING" in r.stdout


def test_analyze_json_object(tmp_path):
    r = run_cli("analyze", "configs/paper_case2.toml", "--json", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    for key in ("eigenvalues", "states", "operating_point", "margins", "sensitivities"):
        assert key in data
    assert len(data["states"]) == 21 and data["states"][0] == "DG1.omega"
    eig = data["eigenvalues"]
    assert set(eig[0]) >= {"re", "im", "damping", "freq_hz", "structural"}
    assert sum(e["structural"] for e in eig) == 1
    structural = next(e for e in eig if e["structural"])
    assert structural["damping"] is None and abs(structural["re"]) < 1e-9
    for e in eig:  # damping and frequency are consistent with re, im
        if not e["structural"]:
            mag = abs(complex(e["re"], e["im"]))
            assert e["damping"] == pytest.approx(-e["re"] / mag)
            assert e["freq_hz"] == pytest.approx(abs(e["im"]) / (2 * 3.141592653589793))
    assert data["margins"]["min_damping"] == pytest.approx(
        min(e["damping"] for e in eig if not e["structural"])
    )


def _sub(old: str, new: str, count: int = 1):
    def f(text: str) -> str:
        assert old in text, old
        return text.replace(old, new, count)

    return f


def _drop_inverters(text: str) -> str:
    return text[: text.index("[[inverters]]")]


def _cut_bus3(text: str) -> str:
    text = _sub('from = "1"\nto = "3"', 'from = "1"\nto = "2"')(text)
    return _sub('from = "2"\nto = "3"', 'from = "1"\nto = "2"')(text)


def _no_droop_table(text: str) -> str:
    start = text.index("[droop]")
    return text[:start] + text[text.index("[operating_point]") :]


BAD = [
    ("malformed-toml", _sub("[system]", "[system"), "malformed TOML"),
    (
        "missing-table",
        lambda t: t[t.index("[droop]") :],
        "system: required table [system] is missing",
    ),
    ("misspelt-table", _sub("[system]", "[sytsem]"), "sytsem: unknown key; did you mean 'system'"),
    ("missing-key", _sub("voltage_v = 480.0", ""), "system.voltage_v:"),
    (
        "unknown-key",
        _sub("r_ohm = 1.5", "r_ohms = 1.5"),
        "lines[0].r_ohms: unknown key; did you mean 'r_ohm'",
    ),
    ("unknown-table", _sub("[droop]", "[droops]"), "droops: unknown key; did you mean 'droop'"),
    (
        "wrong-type",
        _sub("frequency_hz = 60.0", 'frequency_hz = "60"'),
        "system.frequency_hz: must be a number",
    ),
    ("bool-number", _sub("kp = 0.0005", "kp = true"), "droop.kp: must be a number"),
    ("nan", _sub("kv = 0.0005", "kv = nan"), "droop.kv: must be a finite number"),
    ("inf", _sub("x_ohm = 1.0", "x_ohm = inf"), "lines[1].x_ohm: must be a finite number"),
    ("negative-r", _sub("r_ohm = 0.5", "r_ohm = -1.5"), "lines[2].r_ohm: must be ≥ 0, got -1.5"),
    (
        "zero-impedance",
        _sub("r_ohm = 0.25\nx_ohm = 1.0", "r_ohm = 0.0\nx_ohm = 0.0"),
        "lines[1].x_ohm: r_ohm and x_ohm are both 0",
    ),
    ("unknown-bus-line", _sub('to = "2"', 'to = "9"'), "lines[0].to: unknown bus '9'"),
    ("unknown-bus-inverter", _sub('bus = "2"', 'bus = "7"'), "inverters[1].bus: unknown bus '7'"),
    (
        "duplicate-inverter",
        _sub('name = "DG2"', 'name = "DG1"'),
        "inverters[1].name: duplicate name 'DG1'",
    ),
    ("duplicate-bus", _sub('name = "2"', 'name = "1"'), "buses[1].name: duplicate name '1'"),
    ("disconnected", _cut_bus3, "lines: network is not connected"),
    ("no-inverter", _drop_inverters, "inverters: at least one [[inverters]] entry is required"),
    (
        "dispatch-no-solution",
        _sub("p_w = 11073.0", "p_w = 1.0e7"),
        "inverters[0].p_w: the dispatch has no power-flow solution",
    ),
    ("gain-zero", _sub("kv = 0.0005", "kv = 0.0"), "droop.kv: must be > 0"),
    (
        "gain-negative-override",
        _sub('name = "DG1"\nbus = "1"', 'name = "DG1"\nbus = "1"\nwf = -5.0'),
        "inverters[0].wf: must be > 0",
    ),
    (
        "bad-mode",
        _sub('mode = "dispatch"', 'mode = "dispath"'),
        "operating_point.mode: must be one of 'dispatch', 'droop', got 'dispath'; did you mean 'dispatch'",
    ),
    (
        "bad-basis",
        _sub('voltage_basis = "line_to_line_rms"', 'voltage_basis = "phase-peak"'),
        "droop.voltage_basis: must be one of",
    ),
    (
        "e0-in-dispatch",
        _sub('name = "DG3"\nbus = "3"', 'name = "DG3"\nbus = "3"\ne0_v = 480.0'),
        "inverters[2].e0_v: only used with operating_point.mode = 'droop'",
    ),
    ("negative-load", _sub("p_w = 11059.0", "p_w = -11059.0"), "buses[0].load.p_w: must be ≥ 0"),
    (
        "self-loop",
        _sub('from = "2"\nto = "3"', 'from = "3"\nto = "3"'),
        "lines[2].to: a line must join two different buses",
    ),
    (
        "two-inverters-one-bus",
        _sub('bus = "3"', 'bus = "1"'),
        "inverters[2].bus: bus '1' already has inverter 'DG1'",
    ),
    (
        "gain-not-inherited",
        _no_droop_table,
        "inverters[0].kp: required key is missing (and [droop] has no kp",
    ),
    (
        "load-not-table",
        _sub("load = { p_w = 7025.0, q_var = 3462.0 }", "load = 7025.0"),
        "buses[2].load: must be a table",
    ),
    (
        "bad-fidelity",
        _sub("[droop]", '[model]\nfidelity = "dynamic"\n\n[droop]'),
        "model.fidelity: must be one of 'quasi_static', 'dynamic_network', 'dynamic_network_epll', 'inverter_dynamics', got 'dynamic'; did you mean",
    ),
    (
        "epll-table-needs-epll-fidelity",
        _sub("[droop]", "[model]\nepll = { k1 = 300.0 }\n\n[droop]"),
        "model.epll: only used with fidelity = 'dynamic_network_epll'",
    ),
    (
        "event-unknown-inverter",
        _sub('inverter = "DG2"', 'inverter = "DG9"'),
        "simulation.events[0].inverter: unknown inverter 'DG9'",
    ),
    (
        "event-two-kinds",
        _sub("p_step_rel = 0.10", "p_step_rel = 0.10\nq_step_rel = 0.1"),
        "simulation.events[0].q_step_rel: an event needs exactly one of",
    ),
    (
        "event-after-end",
        _sub("t_s = 0.5", "t_s = 2.0"),
        "simulation.events[0].t_s: must be < simulation.t_end_s = 1, got 2",
    ),
    (
        "output-step-as-long-as-the-run",
        _sub("dt_s = 0.0001", "dt_s = 1.0"),
        "simulation.dt_s: must be ≤ t_end_s / 20 = 0.05 s (the verdict needs the response sampled), got 1",
    ),
    (
        "simulation-unknown-key",
        _sub("dt_s = 0.0001", "dts = 0.0001"),
        "simulation.dts: unknown key; did you mean 'dt_s'",
    ),
    (
        "phasor-with-epll",
        _sub('backend = "emt"', 'backend = "phasor"'),
        "simulation.measurement: the phasor backend at fidelity 'dynamic_network' models the low-pass only",
    ),
    (
        "droop-no-solution",
        lambda t: _sub('mode = "dispatch"', 'mode = "droop"')(
            _sub("kv = 0.0005", "kv = 50.0")(re.sub(r"q_var = \d+\.0\n", "q_var = 0.0\n", t))
        ),
        "operating_point",
    ),
]


@pytest.mark.parametrize(("name", "mutate", "expected"), BAD, ids=[b[0] for b in BAD])
def test_bad_config_exit_2_one_line(tmp_path, name, mutate, expected):
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text(mutate(CASE1))
    r = run_cli("analyze", str(cfg), "--out", str(tmp_path / "out"))
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert str(cfg) in lines[0]
    assert expected in lines[0], lines[0]
    assert not (tmp_path / "out").exists()  # nothing half-written


def test_missing_file_exit_2(tmp_path):
    r = run_cli("analyze", str(tmp_path / "nope.toml"))
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "nope.toml" in r.stderr


def test_readme_quick_start_matches_ci():
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"^## Quick start\n+```[a-z]*\n(.*?)```", readme, re.S | re.M)
    assert block, "README needs a '## Quick start' heading followed by a fenced block"
    cmds = [c for c in block.group(1).splitlines() if c.strip()]
    assert len(cmds) == 2
    assert "design configs/paper_case1.toml" in cmds[0]  # the main job: a design of case I
    assert cmds[1] in (ROOT / ".ci" / "run").read_text()


def test_simulate_phasor_writes_verdict_timeseries_and_figures(tmp_path):
    r = run_cli(
        "simulate",
        "configs/paper_case1.toml",
        "--backend",
        "phasor",
        "--out",
        str(tmp_path),
        "--json",
    )
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["verdict"] == "pass" and data["backend"] == "phasor/cvodes (dynamic_network)"
    assert data["model_level"] == "dynamic_network"
    assert data["measurement"] == "lowpass" and data["notes"]  # the override is said, not silent
    assert json.loads((tmp_path / "verdict.json").read_text())["verdict"] == "pass"
    header = (tmp_path / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "t_s" and "DG2.f_hz" in header and "load@3.q_var" in header
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs == ["response.png"]  # the default: the one figure looked at first
    assert (tmp_path / "response.png").read_bytes()[:4] == b"\x89PNG"


def test_simulate_without_scenario_is_bad_input(tmp_path):
    cfg = tmp_path / "nosim.toml"
    cfg.write_text(CASE1[: CASE1.index("# The paper's scenario")])
    r = run_cli("simulate", str(cfg), "--out", str(tmp_path / "out"))
    assert r.returncode == 2
    assert "simulation: required table [simulation] is missing" in r.stderr


def test_trip_that_floats_a_bus_names_the_event(tmp_path):
    text = """
[system]
frequency_hz = 60.0
voltage_v = 480.0
[model]
fidelity = "quasi_static"
[droop]
kp = 0.0005
kv = 0.0005
wf = 75.4
[[buses]]
name = "a"
load = { p_w = 5000.0, q_var = 1000.0 }
[[buses]]
name = "b"
load = { p_w = 5000.0, q_var = 1000.0 }
[[buses]]
name = "c"
[[lines]]
from = "a"
to = "b"
r_ohm = 0.5
x_ohm = 1.0
[[lines]]
from = "b"
to = "c"
r_ohm = 0.5
x_ohm = 1.0
[[inverters]]
name = "A"
bus = "a"
p_w = 5000.0
q_var = 1000.0
[[inverters]]
name = "B"
bus = "b"
p_w = 5000.0
q_var = 1000.0
[simulation]
t_end_s = 0.2
[[simulation.events]]
t_s = 0.1
trip = true
line = "b-c"
"""
    cfg = tmp_path / "float.toml"
    cfg.write_text(text)
    r = run_cli("simulate", str(cfg), "--out", str(tmp_path / "out"))
    assert r.returncode == 2, r.stderr
    assert "simulation.events[0]: after this event the network cannot be reduced" in r.stderr
