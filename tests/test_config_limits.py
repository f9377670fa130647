"""Input limits at the config boundary, through the real CLI where a user meets them: the file
type and size, the nesting depth, number ranges, standard input, and no dense O(n³) check on
a large network. Each bad input gives exit 2 and one line naming the file and the key."""

from __future__ import annotations

import hashlib
import io
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from clirun import run_cli

from droopdesign.config import config_stem, load_config, parse_config
from droopdesign.config.loader import read_stdin
from droopdesign.errors import ConfigError
from droopdesign.io import MAX_FILE_BYTES
from droopdesign.io.toml import MAX_DEPTH, nesting_error

ROOT = Path(__file__).resolve().parents[1]
CASE1 = (ROOT / "configs" / "paper_case1.toml").read_text()


def _one_line_error(r: subprocess.CompletedProcess, *needles: str) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


# -- the file itself ------------------------------------------------------------------------
def test_dev_zero_is_refused_without_reading(tmp_path):
    r = run_cli("analyze", "/dev/zero", "--out", str(tmp_path / "o"), cwd=tmp_path)
    _one_line_error(r, "/dev/zero", "regular file")


def test_fifo_is_refused_without_hanging(tmp_path):
    fifo = tmp_path / "cfg.toml"
    os.mkfifo(fifo)
    r = run_cli("analyze", str(fifo), "--out", str(tmp_path / "o"), cwd=tmp_path)
    _one_line_error(r, "cfg.toml", "regular file")


def test_directory_is_refused(tmp_path):
    r = run_cli("analyze", str(tmp_path), "--out", str(tmp_path / "o"), cwd=tmp_path)
    _one_line_error(r, str(tmp_path), "regular file", "directory")


def test_missing_file(tmp_path):
    r = run_cli("analyze", "nope.toml", "--out", str(tmp_path / "o"), cwd=tmp_path)
    _one_line_error(r, "nope.toml", "cannot read config file")


def test_oversized_file_is_refused_before_reading(tmp_path):
    big = tmp_path / "big.toml"
    with big.open("wb") as f:
        f.truncate(MAX_FILE_BYTES + 1)  # sparse: no 10 MB written
    with pytest.raises(ConfigError, match="larger than the limit"):
        load_config(big)


def test_oversized_stdin_is_refused():
    with pytest.raises(ConfigError, match="<stdin>: config is larger than the limit"):
        read_stdin(io.BytesIO(b" " * (MAX_FILE_BYTES + 1)))


def test_stdin_that_is_not_utf8():
    with pytest.raises(ConfigError, match="<stdin>: config is not valid UTF-8"):
        read_stdin(io.BytesIO(b"\xff\xfe"))


# -- nesting --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "text",
    [
        "a = " + "[" * 5000 + "]" * 5000,
        "a = " + "{b = " * 5000 + "1" + "}" * 5000,
        "a = " + "[" * 5000,  # not even closed
    ],
)
def test_deep_nesting_is_refused_through_the_cli(tmp_path, text):
    cfg = tmp_path / "deep.toml"
    cfg.write_text(text)
    r = run_cli("analyze", str(cfg), "--out", str(tmp_path / "o"), cwd=tmp_path)
    _one_line_error(r, "deep.toml", "line 1", f"deeper than {MAX_DEPTH}")


def test_nesting_scanner_skips_strings_and_comments():
    deep = "[" * (MAX_DEPTH + 1)
    assert nesting_error(f'a = "{deep}"') is None
    assert nesting_error(f"a = '{deep}'") is None
    assert nesting_error(f'a = """\n{deep}\n"""') is None
    assert nesting_error(f"a = '''{deep}'''") is None
    assert nesting_error(f'a = """x""""\nb = "\\"{deep}"') is None  # quotes before the end
    assert nesting_error(f"# {deep}\nb = 1") is None
    assert nesting_error(f'"{deep}" = 1') is None  # a quoted key
    assert nesting_error(f"a = 1\nb = {deep}") == 2
    assert nesting_error("a = [[[1]]]", limit=3) is None
    assert nesting_error("a = [[[1]]]", limit=2) == 1
    assert nesting_error(CASE1, limit=2) is None  # [[buses]] and inline tables: depth 2


def test_depth_within_the_limit_still_parses_to_the_reader():
    text = CASE1.replace("[droop]", "[droop]\nextra = " + "[" * 40 + "]" * 40)
    with pytest.raises(ConfigError, match="droop.extra: unknown key"):
        parse_config(text)


# -- numbers --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("voltage_v = 480.0", "voltage_v = 1e308", "system.voltage_v"),
        ("voltage_v = 480.0", "voltage_v = 99999999999999999999", "system.voltage_v"),
        ("p_w = 11073.0", "p_w = -1e13", "inverters[0].p_w"),
        ("r_ohm = 1.5", "r_ohm = 1.5e300", "lines[0].r_ohm"),
        ("wf = [20.0, 300.0]", "wf = [20.0, 1e300]", "design.wf"),
        ("starts = 6", "starts = 9223372036854775807", "design.starts"),
    ],
)
def test_out_of_range_numbers_are_refused(tmp_path, old, new, key):
    assert old in CASE1
    cfg = tmp_path / "num.toml"
    cfg.write_text(CASE1.replace(old, new, 1))
    r = run_cli("analyze", str(cfg), "--out", str(tmp_path / "o"), cwd=tmp_path)
    _one_line_error(r, "num.toml", key)


# -- standard input -------------------------------------------------------------------------
def test_analyze_reads_the_config_from_stdin(tmp_path):
    r = run_cli("analyze", "-", "--json", cwd=tmp_path, stdin=CASE1)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["config"]["path"] == "<stdin>"
    # the record keeps what was read (no file to re-read): the text and its hash
    assert data["config"]["text"] == CASE1
    assert data["config"]["sha256"] == hashlib.sha256(CASE1.encode("utf-8")).hexdigest()
    assert (
        data["config"]["sha256"]
        == hashlib.sha256((ROOT / "configs" / "paper_case1.toml").read_bytes()).hexdigest()
    )
    # the default folder is named by the text's hash: another config piped in gets its own
    folder = "stdin-" + data["config"]["sha256"][:12]
    assert (tmp_path / "results" / folder / "analysis.json").is_file()


def test_bad_config_on_stdin_is_named_stdin(tmp_path):
    r = run_cli("analyze", "-", cwd=tmp_path, stdin=CASE1.replace("[system]", "[system"))
    _one_line_error(r, "<stdin>", "malformed TOML")
    assert not (tmp_path / "results").exists()


def test_config_stem():
    assert config_stem("-") == "stdin"
    assert config_stem("-", "a") == "stdin-" + hashlib.sha256(b"a").hexdigest()[:12]
    assert config_stem("configs/paper_case1.toml") == "paper_case1"


# -- a large network ------------------------------------------------------------------------
def _chain(n: int) -> str:
    parts = [
        "[system]\nfrequency_hz = 60.0\nvoltage_v = 480.0\n"
        "[droop]\nkp = 0.0005\nkv = 0.0005\nwf = 75.4\n"
    ]
    parts += [f'[[buses]]\nname = "b{k}"\nload = {{ p_w = 100.0, q_var = 50.0 }}' for k in range(n)]
    parts += [
        f'[[lines]]\nfrom = "b{k}"\nto = "b{k + 1}"\nr_ohm = 0.001\nx_ohm = 0.002'
        for k in range(n - 1)
    ]
    parts += [
        f'[[inverters]]\nname = "g{k}"\nbus = "b{k}"\np_w = {50.0 * n}\nq_var = {25.0 * n}'
        for k in (0, n - 1)
    ]
    return "\n".join(parts)


def test_kron_reduction_of_a_long_chain_is_sparse(monkeypatch):
    from droopdesign.network import build_network

    def dense(*args, **kwargs):  # noqa: ANN002, ANN003
        raise AssertionError("a dense O(n³) condition number or solve on the whole network")

    cfg = parse_config(_chain(2000))
    monkeypatch.setattr(np.linalg, "cond", dense)
    monkeypatch.setattr(np.linalg, "svd", dense)
    monkeypatch.setattr(np.linalg, "solve", dense)
    net = build_network(cfg)
    assert net.y_reduced.shape == (2, 2)
    assert np.all(np.isfinite(net.recover)) and net.recover.shape == (1998, 2)


def test_kron_reduction_matches_the_dense_solve_and_keeps_the_singularity_rule():
    from droopdesign.network import build_network, reduce_network

    cfg = parse_config(_chain(30))
    net = build_network(cfg)
    y = np.asarray(net.ybus)
    o, i = np.asarray(net.other_bus), np.asarray(net.inverter_bus)
    dense = -np.linalg.solve(y[np.ix_(o, o)], y[np.ix_(o, i)])
    assert np.allclose(net.recover, dense, rtol=1e-12, atol=0)
    # a floating, load-free pair of buses behind a pure reactance: singular
    ybus = np.array(
        [[1.0 - 1j, -1.0 + 1j, 0, 0], [-1.0 + 1j, 1.0 - 2j, 1j, 0], [0, 1j, -1j, 0], [0, 0, 0, 1j]]
    )
    ybus[3, 3] = 0.0
    with pytest.raises(ConfigError, match="singular network"):
        reduce_network(
            ybus,
            bus_names=("a", "b", "c", "d"),
            inverter_names=("g",),
            inverter_bus=np.array([0]),
            voltage_v=480.0,
            load_admittance=np.zeros(4, complex),
        )
