"""Element names through the real CLI: any printable name works (dots, commas, quotes, spaces,
unicode), output keys cannot collide, control characters and overlong names are refused at the
config boundary (exit 2, one line naming file and key)."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import pytest
from clirun import run_cli

ROOT = Path(__file__).resolve().parents[1]
CASE1 = (ROOT / "configs" / "paper_case1.toml").read_text()

#: The paper's names, replaced by awkward printable ones (TOML basic-string escapes).
RENAME = {
    '"1"': '"B2.1"',
    '"2"': '"b, \\"two\\""',
    '"3"': "\"Bus ü 'drei'\"",
    '"DG1"': '"DG,1"',
    '"DG2"': '"DG.2 \\"x\\""',
    '"DG3"': '"Ω 3 ."',
}
NAMES = ("B2.1", 'b, "two"', "Bus ü 'drei'", "DG,1", 'DG.2 "x"', "Ω 3 .")


def _renamed(design: bool = False) -> str:
    text = CASE1
    for old, new in RENAME.items():
        text = text.replace(old, new)
    # a short phasor run and a one-start design validated by the phasor backend
    text = text.replace('backend = "emt"', 'backend = "phasor"')
    text = text.replace('measurement = "epll"', "").replace("dt_s = 0.0001", "dt_s = 0.001")
    head = text[: text.index("[design]")]
    if not design:
        return head
    return head + (
        '[design]\nobjective = "max_damping"\nmethod = "ipopt"\nkp = 0.0005\nkv = 0.0005\n'
        'wf = [20.0, 300.0]\nper_inverter = ["wf"]\nstarts = 1\nseed = 0\nvalidate = ["phasor"]\n'
    )


def _read_csv(path: Path) -> list[list[str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.reader(f))


def test_simulate_with_awkward_names_writes_a_consistent_csv(tmp_path):
    cfg = tmp_path / "names.toml"
    cfg.write_text(_renamed(), encoding="utf-8")
    out = str(tmp_path / "sim")
    r = run_cli("simulate", str(cfg), "--out", out, "--figures", "all", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    rows = _read_csv(tmp_path / "sim" / "timeseries.csv")
    header = rows[0]
    assert len(rows) > 2 and {len(row) for row in rows} == {len(header)}
    assert header[0] == "t_s"
    for inv in ("DG,1", 'DG.2 "x"', "Ω 3 ."):
        assert f"{inv}.p_w" in header and f"{inv}.f_hz" in header
    for bus in ("B2.1", 'b, "two"', "Bus ü 'drei'"):
        assert f"load@{bus}.p_w" in header and f"load@{bus}.q_var" in header
    assert all(float(x) == float(x) for x in rows[-1])  # numbers, no shifted text
    verdict = json.loads((tmp_path / "sim" / "verdict.json").read_text(encoding="utf-8"))
    assert verdict["verdict"] == "pass"
    assert verdict["settling_time_s"] and set(verdict["settling_time_s"]) <= set(header)
    for png in ("response.png", "loads.png"):
        assert (tmp_path / "sim" / png).stat().st_size > 0


def test_design_with_awkward_names(tmp_path):
    cfg = tmp_path / "names.toml"
    cfg.write_text(_renamed(design=True), encoding="utf-8")
    r = run_cli("design", str(cfg), "--out", str(tmp_path / "des"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    rows = _read_csv(tmp_path / "des" / "validate_phasor" / "timeseries.csv")
    assert {len(row) for row in rows} == {len(rows[0])}
    assert (tmp_path / "des" / "design.json").is_file()


def _one_line_error(r: subprocess.CompletedProcess, *needles: str) -> None:
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ('name = "DG1"', 'name = "DG\\u00001"', "inverters[0].name"),
        ('name = "DG1"', 'name = "DG\\t1"', "inverters[0].name"),
        ('name = "2"', 'name = "2\\n"', "buses[1].name"),
        ('from = "1"\nto = "2"', 'from = "1"\nto = "2"\nname = "a\\u007fb"', "lines[0].name"),
        ('name = "Paper case I"', 'name = "Paper\\u001bcase"', "system.name"),
        ('inverter = "DG2"', 'inverter = "DG\\r2"', "simulation.events[0].inverter"),
    ],
)
def test_control_characters_are_refused(tmp_path, old, new, key):
    assert old in CASE1
    cfg = tmp_path / "ctl.toml"
    cfg.write_text(CASE1.replace(old, new, 1), encoding="utf-8")
    r = run_cli("analyze", str(cfg), "--out", str(tmp_path / "out"), cwd=tmp_path)
    _one_line_error(r, "ctl.toml", key, "control characters")


def test_overlong_name_is_refused(tmp_path):
    cfg = tmp_path / "long.toml"
    cfg.write_text(CASE1.replace('name = "DG1"', f'name = "{"x" * 201}"'), encoding="utf-8")
    r = run_cli("analyze", str(cfg), "--out", str(tmp_path / "out"), cwd=tmp_path)
    _one_line_error(r, "long.toml", "inverters[0].name", "at most 200 characters")


def test_a_name_of_200_characters_is_fine():
    from droopdesign.config import parse_config

    cfg = parse_config(CASE1.replace('name = "DG1"', f'name = "{"é" * 200}"'))
    assert cfg.inverters[0].name == "é" * 200


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ('name = "DG1"', 'name = "load@2"', "inverters[0].name"),
        ('from = "1"\nto = "2"', 'from = "1"\nto = "2"\nname = "load@3"', "lines[0].name"),
    ],
)
def test_names_whose_output_keys_collide_are_refused(tmp_path, old, new, key):
    cfg = tmp_path / "clash.toml"
    cfg.write_text(CASE1.replace(old, new, 1), encoding="utf-8")
    r = run_cli("analyze", str(cfg), "--out", str(tmp_path / "out"), cwd=tmp_path)
    _one_line_error(r, "clash.toml", key, "buses[", "rename one of them")


def test_load_prefix_without_a_clash_is_fine():
    from droopdesign.config import parse_config

    # no bus "9" exists, so "load@9" names nothing else
    cfg = parse_config(CASE1.replace('name = "DG1"', 'name = "load@9"'))
    assert cfg.inverters[0].name == "load@9"


def test_every_name_round_trips_through_the_loader():
    from droopdesign.config import parse_config

    cfg = parse_config(_renamed())
    got = {b.name for b in cfg.buses} | {i.name for i in cfg.inverters}
    assert got == set(NAMES)
