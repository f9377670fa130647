"""Hostile files and folders through the real CLI (issue 23): a net file never runs code, a run
touches only what it wrote, targets are regular files or absent, ``--log-file`` appends only to
droopdesign logs, malformed nets and MATPOWER cases are one line naming the element, and the
words of every refusal are one line (exit 2)."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import pytest
from clirun import ROOT, run_cli

from droopdesign.errors import ConfigError

CASE1 = ROOT / "configs" / "paper_case1.toml"

#: A module an attacker leaves in the working folder: importing it leaves a file and a line.
EVIL = """open("PWNED", "w").write("ran")
print("EVIL RAN")
class Evil:
    def __init__(self, *a, **k):
        open("PWNED", "w").write("called")
"""


def _pp():
    return pytest.importorskip("pandapower")


def _one_line(r, *needles: str, code: int = 2) -> str:
    assert r.returncode == code, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def _net_doc(tmp_path: Path) -> dict:
    pp = _pp()
    from importnets import mixed_net

    path = tmp_path / "clean.json"
    pp.to_json(mixed_net(), str(path))
    return json.loads(path.read_text())


# --- 1. a net file never runs code -----------------------------------------------------------


@pytest.mark.parametrize("where", ["table", "net", "cell", "controller"])
def test_a_net_file_never_imports_what_it_names(tmp_path, where):
    doc = _net_doc(tmp_path)
    (tmp_path / "evilnet.py").write_text(EVIL)
    if where == "table":  # an element table of a class of the attacker's module
        doc["_object"]["bus"].update({"_module": "evilnet", "_class": "Evil"})
    elif where == "net":  # any installed module: `this` prints the Zen of Python on import
        doc["_module"] = "this"
    else:  # a nested object in a table's cell, or in a table the import never reads
        table = "line" if where == "cell" else "controller"
        body = json.loads(doc["_object"][table]["_object"])
        evil = {"_module": "evilnet", "_class": "Evil", "_object": "{}"}
        if where == "cell":
            body["data"][0][body["columns"].index("std_type")] = evil
        else:
            body["columns"], body["index"] = ["object", "in_service"], [0]
            body["data"] = [[evil, True]]
        doc["_object"][table]["_object"] = json.dumps(body)
    (tmp_path / "net.json").write_text(json.dumps(doc))
    r = run_cli("import", "net.json", "-o", "o.toml", "--ext-grid", "inverter", cwd=tmp_path)
    assert not (tmp_path / "PWNED").exists() and "EVIL RAN" not in r.stdout + r.stderr
    assert "Zen of Python" not in r.stdout + r.stderr
    if where in ("table", "net"):
        cls = "evilnet.Evil" if where == "table" else "this.pandapowerNet"
        _one_line(r, "net.json", cls, "(not imported)")
        assert not (tmp_path / "o.toml").exists()
    else:  # the object is not the net's business: left out, never built
        assert r.returncode == 0, r.stderr
        assert (tmp_path / "o.toml").is_file()


def test_a_table_naming_a_file_is_not_read(tmp_path):
    """pandapower hands a table's string to pandas.read_json, which opens an absolute path
    ending in .json: a FIFO there would hang it. Here the string is not JSON, refused."""
    doc = _net_doc(tmp_path)
    fifo = tmp_path / "trap.json"
    os.mkfifo(fifo)
    doc["_object"]["bus"]["_object"] = str(fifo)
    doc["_object"]["line"]["storage_options"] = {"anon": True}
    (tmp_path / "net.json").write_text(json.dumps(doc))
    r = run_cli("import", "net.json", "-o", "o.toml", cwd=tmp_path, timeout=120)
    _one_line(r, "net.json", "table 'bus' is not JSON")


def test_the_safe_reader_builds_pandapowers_own_tables(tmp_path):
    """The reference: pandapower's own reader of the same trusted files gives the same
    tables (values, types, index) for every table the import reads."""
    pp = _pp()
    import pandapower.networks as pn
    import pandas as pd
    from importnets import mixed_net

    from droopdesign.io.pandapower_json import TABLES, load_json

    nets = {
        "mixed": mixed_net(),
        "multivoltage": pn.example_multivoltage(),
        "cigre_mv_der": pn.create_cigre_network_mv(with_der="all"),
        "case118": pn.case118(),
        "null_bools": pn.create_cigre_network_mv(with_der="all"),
    }
    # nulls in a column pandapower types bool, as SimBench's nets have in sgen.controllable
    nets["null_bools"].sgen["controllable"] = pd.Series([None] * len(nets["null_bools"].sgen))
    for name, net in nets.items():
        path = tmp_path / f"{name}.json"
        pp.to_json(net, str(path))
        ref, ours = pp.from_json(str(path)), load_json(str(path))
        for table in TABLES:
            if table in ref:
                pd.testing.assert_frame_equal(ours[table], ref[table], check_dtype=True)
        assert (ours.f_hz, ours.sn_mva, ours.name) == (ref.f_hz, ref.sn_mva, ref.name)


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda d: d["_object"].update(bus=[1, 2]), "bus: must be a pandas DataFrame table"),
        (lambda d: d.update(_object="[" * 100 + "]" * 100), "nests arrays or objects deeper"),
        (lambda d: d["_object"]["bus"].update(orient="index"), "'index' layout"),
    ],
)
def test_a_malformed_net_document_is_one_line(tmp_path, mutate, needle):
    from droopdesign.io.pandapower_json import build_net, read_net_document

    doc = _net_doc(tmp_path)
    mutate(doc)
    with pytest.raises(ConfigError, match=needle):
        build_net(read_net_document(json.dumps(doc)))


# --- malformed nets: one line naming the element ----------------------------------------


def _bad_net(tmp_path: Path, table: str, idx: int, col: str, value) -> Path:
    pp = _pp()
    from importnets import mixed_net

    net = mixed_net()
    net[table].loc[idx, col] = value
    path = tmp_path / "bad.json"
    pp.to_json(net, str(path))
    return path


@pytest.mark.parametrize(
    ("table", "idx", "col", "value", "needle"),
    [
        (
            "line",
            0,
            "length_km",
            0.0,
            "line[0] 'mv line': length_km must be a finite number > 0, got 0",
        ),
        ("bus", 2, "vn_kv", 0.0, "bus[2] 'b2': vn_kv must be a finite number > 0, got 0"),
        ("load", 0, "p_mw", float("nan"), "p_mw must be a finite number, got nan"),
        ("line", 0, "r_ohm_per_km", float("nan"), "line[0] 'mv line': r_ohm_per_km must be"),
        ("load", 0, "bus", 99, "bus must be an index of the bus table, got 99"),
        ("trafo", 0, "sn_mva", 0.0, "trafo[0] 'T1': sn_mva must be a finite number > 0"),
        ("ext_grid", 0, "vm_pu", float("nan"), "ext_grid[0] 'grid': vm_pu must be"),
        ("sgen", 0, "sn_mva", 1e300, "sn_mva must be at most 1e+09 in magnitude, got 1e+300"),
    ],
)
def test_a_malformed_element_is_named(tmp_path, table, idx, col, value, needle):
    path = _bad_net(tmp_path, table, idx, col, value)
    r = run_cli("import", str(path), "-o", "o.toml", "--ext-grid", "inverter", cwd=tmp_path)
    line = _one_line(r, "bad.json", needle)
    assert "Error" not in line and not (tmp_path / "o.toml").exists()


def test_a_source_dispatched_beyond_its_rating_is_warned(tmp_path):
    """A 50 kVA sgen beside a 50 kVA storage unit (one inverter of 100 kVA) dispatched at
    0.08 + 0.02 MW with 0.02 Mvar: |S| = 100.5 kVA, warned with the ratio."""
    path = _bad_net(tmp_path, "sgen", 0, "sn_mva", 0.05)
    r = run_cli("import", str(path), "-o", "o.toml", "--ext-grid", "inverter", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "o.toml").read_text()
    doc = __import__("tomllib").loads(text)
    inv = next(i for i in doc["inverters"] if i["name"] == "pv+bat")
    ratio = abs(complex(inv["p_w"], inv["q_var"])) / inv["rating_va"]
    assert ratio > 1
    warned = [ln for ln in r.stderr.splitlines() if "'pv+bat' is dispatched" in ln]
    assert len(warned) == 1 and f"{ratio:.4g}× its rating of 100 kVA" in warned[0]
    assert "droopdesign: warning: inverter 'pv+bat'" in warned[0]


def test_pandapowers_log_lines_stay_off_stderr(tmp_path):
    """pandapower logs a warning when it converts a MATPOWER case whose branches join two
    voltage levels (a transformer); the import shows its own lines only."""
    _pp()
    r = run_cli("import", "cigre_lv", "-o", "o.toml", "--coupling-x-pu", "0.1", cwd=tmp_path)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    case = tmp_path / "case.m"
    _write_case9_m(case)
    r = run_cli("import", str(case), "-o", "c.toml", "--ext-grid", "inverter", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert all(ln.startswith("droopdesign: warning: ") for ln in r.stderr.splitlines()), r.stderr


# --- MATPOWER cases -----------------------------------------------------------------------


def _write_case9_m(path: Path) -> None:
    pp = _pp()
    import pandapower.networks as pn
    from importnets import write_matpower_m
    from pandapower.converter.matpower import to_mpc

    net = pn.case9()
    pp.runpp(net, numba=False)
    write_matpower_m(to_mpc(net)["mpc"], path)


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda t: "", "the file is empty"),
        (lambda t: "\n\n  \n", "the file is empty"),
        (lambda t: t.split("\n", 1)[1], "no 'function mpc = NAME' line"),
        (lambda t: t.replace("mpc.bus =", "mpc.buses ="), "mpc.bus: required field is missing"),
        (lambda t: t.replace("\n];\nmpc.gen", "\nmpc.gen", 1), "not closed"),
        (lambda t: t + "mpc.baseMVA = 10;\n", "mpc.baseMVA: is assigned twice"),
    ],
)
def test_a_malformed_matpower_case_is_one_line(tmp_path, edit, needle):
    case = tmp_path / "case.m"
    _write_case9_m(case)
    case.write_text(edit(case.read_text()))
    r = run_cli("import", str(case), "-o", "o.toml", cwd=tmp_path)
    line = _one_line(r, "case.m", needle)
    assert "NoneType" not in line and "groupdict" not in line


def test_a_matpower_case_is_read_by_its_content(tmp_path):
    """An upper-case .MAT, and a .mat holding the text of an .m case, read as what they hold:
    the same config as the .m and .mat files (pandapower's own converter of each)."""
    pp = _pp()
    import pandapower.networks as pn
    from pandapower.converter.matpower import to_mpc

    from droopdesign.io.netimport import ImportOptions, import_network

    net = pn.case9()
    pp.runpp(net, numba=False)
    to_mpc(net, str(tmp_path / "case9.mat"))
    _write_case9_m(tmp_path / "case9.m")
    shutil.copy(tmp_path / "case9.mat", tmp_path / "CASE9.MAT")
    shutil.copy(tmp_path / "case9.m", tmp_path / "text.mat")
    opts = ImportOptions(ext_grid="inverter", name="case9")
    docs = {n: import_network(str(tmp_path / n), opts).document for n in ("case9.mat", "CASE9.MAT")}
    assert docs["case9.mat"] == docs["CASE9.MAT"]
    m_docs = {n: import_network(str(tmp_path / n), opts).document for n in ("case9.m", "text.mat")}
    assert m_docs["case9.m"] == m_docs["text.mat"]
    (tmp_path / "v73.mat").write_bytes(b"MATLAB 7.3 MAT-file, Platform: x" + b"\0" * 600)
    r = run_cli("import", "v73.mat", "-o", "o.toml", cwd=tmp_path)
    _one_line(r, "v73.mat", "MATLAB 7.3 (HDF5)")


def test_the_m_text_the_parser_sees_parses_as_the_original(tmp_path):
    """Blank lines and outer white space removed (the parser's searches then stay linear):
    matpowercaseframes reads the same case from both texts."""
    pytest.importorskip("matpowercaseframes")
    from matpowercaseframes import CaseFrames

    from droopdesign.io.matpower import m_text

    case = tmp_path / "case9.m"
    _write_case9_m(case)
    text = case.read_text()
    padded = tmp_path / "padded.m"
    padded.write_text("\n\n".join("   " + ln + " \t" for ln in text.splitlines()) + "\n\n\n")
    normal = tmp_path / "normal.m"
    normal.write_text(m_text(padded.read_text()))
    import numpy as np

    frames = [CaseFrames(str(p)) for p in (case, padded, normal)]
    for attr in ("bus", "gen", "branch"):
        ref = getattr(frames[0], attr).values
        for f in frames[1:]:
            assert np.array_equal(getattr(f, attr).values, ref, equal_nan=True), attr
    assert frames[0].baseMVA == frames[2].baseMVA


@pytest.mark.parametrize("kind", ["directory", "fifo"])
def test_a_source_that_is_no_regular_file_is_named(tmp_path, kind):
    src = tmp_path / "net.json"
    if kind == "directory":
        src.mkdir()
    else:
        os.mkfifo(src)
    r = run_cli("import", str(src), "-o", "o.toml", cwd=tmp_path, timeout=120)
    _one_line(r, "net.json", "net file must be a regular file", kind.replace("fifo", "pipe"))


# --- 3. targets: a regular file or nothing; never the source ----------------------------


@pytest.mark.parametrize("kind", ["device", "fifo", "symlink", "directory"])
def test_force_never_replaces_what_is_no_regular_file(tmp_path, kind):
    target = {"device": Path("/dev/null")}.get(kind, tmp_path / "target.toml")
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "symlink":
        (tmp_path / "real.toml").write_text("mine")
        target.symlink_to(tmp_path / "real.toml")
    elif kind == "directory":
        target.mkdir()
    for cmd in (
        ("init", str(target), "--force"),
        ("import", "cigre_lv", "-o", str(target), "--force"),
    ):
        r = run_cli(*cmd, cwd=tmp_path, timeout=120)
        what = {"device": "a device", "fifo": "a pipe", "symlink": "a symbolic link"}
        _one_line(r, str(target), what.get(kind, "is a directory"))
    if kind == "device":
        assert Path("/dev/null").is_char_device()
    elif kind == "fifo":
        assert target.is_fifo()
    elif kind == "symlink":
        assert target.is_symlink() and (tmp_path / "real.toml").read_text() == "mine"


def test_import_never_writes_over_its_source(tmp_path):
    _pp()
    src = tmp_path / "case.m"
    _write_case9_m(src)
    before = src.read_bytes()
    for out in ("case.m", "./case.m", str(src)):
        r = run_cli("import", "case.m", "-o", out, "--force", cwd=tmp_path)
        _one_line(r, "-o", "is the input file itself")
    assert src.read_bytes() == before


def test_write_errors_name_the_target_and_its_option(tmp_path):
    """A file in /proc cannot be created (even by root): the message names the option (PATH,
    -o, --out) and the path given, never the temporary of the atomic write."""
    target = "/proc/droopdesign-test.toml"
    for args, head in (
        (("init", target), f"PATH {target}: cannot write results"),
        (("import", "cigre_lv", "-o", target), f"-o {target}: cannot write results"),
        (("analyze", str(CASE1), "--out", "/proc/droopdesign-out"), "--out /proc/droopdesign-out"),
    ):
        r = run_cli(*args, cwd=tmp_path, timeout=120)
        line = _one_line(r, head)
        assert ".tmp" not in line and line.count("--out") == (args[0] == "analyze")
    (tmp_path / "afile").write_text("x")
    r = run_cli("init", "afile/x.toml", cwd=tmp_path)
    _one_line(r, "afile/x.toml: cannot be checked: Not a directory")


def test_import_errors_name_the_source_not_the_unwritten_output(tmp_path):
    path = _bad_net(tmp_path, "line", 0, "length_km", 0.0)
    r = run_cli("import", str(path), "-o", "never.toml", "--ext-grid", "inverter", cwd=tmp_path)
    line = _one_line(r, "bad.json")
    assert "never.toml" not in line


# --- 4. --log-file ----------------------------------------------------------------------------


def test_log_file_appends_only_to_droopdesign_logs(tmp_path):
    cfg = tmp_path / "c.toml"
    shutil.copy(CASE1, cfg)
    before = cfg.read_bytes()
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    args = ("analyze", "c.toml", "-q", "--out", "o")
    for log, needle in (
        ("c.toml", "is the command's CONFIG file"),
        ("/dev/null", "is not a regular file"),
        ("notes.txt", "is not a droopdesign log"),
        (".", "is not a regular file"),
    ):
        r = run_cli(*args, "--log-file", log, cwd=tmp_path)
        _one_line(r, f"--log-file {log}", needle)
    assert cfg.read_bytes() == before and notes.read_text() == "my notes\n"
    assert not (tmp_path / "o").exists()
    for _ in range(2):  # a new log, then the same log appended to
        r = run_cli(*args, "--log-file", "run.log", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
    lines = (tmp_path / "run.log").read_text().splitlines()
    assert sum("INFO droopdesign.progress: analyze: c.toml" in ln for ln in lines) == 2


# --- names, argparse, --out, threads ----------------------------------------------------------


@pytest.mark.parametrize(
    ("char", "rule"),
    [
        ("\u202e", "invisible or bidirectional formatting characters"),
        ("\u200b", "invisible or bidirectional formatting characters"),
        ("\u2066", "invisible or bidirectional formatting characters"),
        ("\n", "control characters"),
    ],
)
def test_spoofing_characters_in_names_are_refused(tmp_path, char, rule):
    text = CASE1.read_text().replace('name = "DG1"', f'name = "DG{json.dumps(char)[1:-1]}1"')
    (tmp_path / "c.toml").write_text(text, encoding="utf-8")
    r = run_cli("analyze", "c.toml", "--out", "o", cwd=tmp_path)
    _one_line(r, "c.toml", "inverters[0].name", rule, ascii(char))
    r = run_cli("import", "cigre_lv", "-o", "o.toml", "--name", f"a{char}b", cwd=tmp_path)
    _one_line(r, "--name", rule)
    assert not (tmp_path / "o.toml").exists()


def test_a_source_path_with_a_newline_imports_to_valid_toml(tmp_path):
    _pp()
    src = tmp_path / "we\nird.m"
    _write_case9_m(src)
    r = run_cli("import", str(src), "-o", "o.toml", "--ext-grid", "inverter", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "o.toml").read_text()
    import tomllib

    assert tomllib.loads(text)["system"]["name"]
    assert "we\\nird.m" in text.splitlines()[0]


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (("analyze",), ("the following arguments are required: config",)),
        (("--threads", "x", "analyze", "c"), ("argument --threads: invalid int value: 'x'",)),
        (("sweep", "c", "--workers", "0"), ("argument --workers: must be a positive integer",)),
        (("simulate", "c", "--backend", "spice"), ("argument --backend: invalid choice: 'spice'",)),
        (("analyze", "c", "--bogus"), ("unrecognized arguments: --bogus",)),
    ],
)
def test_argparse_errors_are_one_line(tmp_path, args, needles):
    r = run_cli(*args, cwd=tmp_path)
    line = _one_line(r, *needles, "--help)")
    assert "usage:" not in r.stderr and line.startswith("droopdesign: error: ")


@pytest.mark.parametrize("cmd", ["analyze", "design", "simulate", "report"])
def test_an_empty_out_is_refused(tmp_path, cmd):
    target = str(tmp_path) if cmd == "report" else str(CASE1)
    r = run_cli(cmd, target, "--out", "", cwd=tmp_path)
    _one_line(r, "--out: must name a folder, got ''")
    assert not (tmp_path / "results").exists()


def test_threads_are_capped_at_the_cpus(tmp_path):
    from droopdesign._threads import available_cpus

    n = available_cpus()
    r = run_cli("--threads", "1000", "analyze", str(CASE1), "--out", "o", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr.splitlines() == [
        f"droopdesign: note: --threads 1000 is more than the {n} CPUs available; using {n}"
    ]
    json.loads(r.stdout)


def test_a_byte_order_mark_is_read(tmp_path):
    (tmp_path / "bom.toml").write_bytes(b"\xef\xbb\xbf" + CASE1.read_bytes())
    r = run_cli("analyze", "bom.toml", "-q", "--out", "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    plain = run_cli("analyze", str(CASE1), "--json", "--out", "p", cwd=tmp_path)
    bom = json.loads((tmp_path / "o" / "analysis.json").read_text())
    assert bom["eigenvalues"] == json.loads(plain.stdout)["eigenvalues"]


def test_a_closed_stdout_is_named_as_such(tmp_path):
    import subprocess
    import sys

    from clirun import ENV

    proc = subprocess.Popen(
        [sys.executable, "-m", "droopdesign", "analyze", str(CASE1), "--json", "--out", "o"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=tmp_path,
        env=ENV,
    )
    proc.stdout.close()  # `| head -c0`
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 2
    assert err.splitlines() == [
        "droopdesign: error: standard output was closed early; the results are in o"
    ]
    assert (tmp_path / "o" / "analysis.json").is_file()


def test_every_stdin_config_gets_its_own_folder(tmp_path):
    text = CASE1.read_text()
    other = text.replace('name = "Paper case I"', 'name = "Another"')
    for t in (text, other):
        r = run_cli("analyze", "-", "-q", cwd=tmp_path, stdin=t)
        assert r.returncode == 0, r.stderr
    folders = sorted(p.name for p in (tmp_path / "results").iterdir())
    import hashlib

    want = sorted("stdin-" + hashlib.sha256(t.encode()).hexdigest()[:12] for t in (text, other))
    assert folders == want


# --- the missing key, named ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        ("x_ohm = 3.0\n", "", "lines[0].x_ohm: required key is missing"),
        ("r_ohm = 1.5\n", "", "lines[0].r_ohm: required key is missing"),
        ("x_ohm = 3.0", "x_ohn = 3.0", "lines[0].x_ohn: unknown key; did you mean 'x_ohm'?"),
    ],
)
def test_a_missing_key_is_not_blamed_on_its_sibling(tmp_path, old, new, expected):
    text = CASE1.read_text()
    assert old in text
    (tmp_path / "c.toml").write_text(text.replace(old, new, 1))
    r = run_cli("analyze", "c.toml", "--out", "o", cwd=tmp_path)
    _one_line(r, f"c.toml: {expected}")


@pytest.mark.parametrize("key", ["kpv", "kiv", "kpc", "kic"])
def test_a_missing_control_gain_is_named(key):

    from droopdesign.config import parse_config

    text = (ROOT / "configs" / "pogaku_microgrid.toml").read_text()
    text = re.sub(rf"{key} = [^,}}\n]+,\s*", "", text, count=1)
    with pytest.raises(
        ConfigError, match=rf"inverters\[0\]\.control\.{key}: required key is missing"
    ):
        parse_config(text)


# --- 2. a run removes only what its run.json lists; report names a broken run.json ----------


def test_clearing_removes_only_what_run_json_lists(tmp_path):
    from droopdesign.report.run_folder import clear_previous

    folder = tmp_path / "run"
    for rel in ("validate_emt/verdict.json", "validate_emt/f.png", "validate_phasor/verdict.json"):
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_text("x")
    (folder / "design.json").write_text("{}")
    (folder / "validate_phasor" / "mine.txt").write_text("mine")  # a user's file in a run's folder
    (folder / "validate_measurements").mkdir()  # a user's folder of a run's name
    (folder / "user.txt").write_text("mine")
    listed = ["validate_emt/verdict.json", "validate_emt/f.png", "validate_phasor/verdict.json"]
    files = {rel: "0" * 64 for rel in [*listed, "design.json"]}
    record = {"run_id": "r", "command": "design", "status": "complete", "files": files}
    (folder / "run.json").write_text(json.dumps(record))
    clear_previous(folder, "design")
    left = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*"))
    assert left == [
        "user.txt",
        "validate_measurements",
        "validate_phasor",
        "validate_phasor/mine.txt",
    ]


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda t: t[: len(t) // 2], "RUN_DIR/run.json: not valid JSON"),
        (lambda t: t.replace('"complete"', '"finished"'), "status 'finished' is not one of"),
        (lambda t: t.replace('"complete"', '"running"'), "did not finish (status running)"),
        (lambda t: "[]", "RUN_DIR/run.json: not a JSON object"),
    ],
)
def test_report_says_what_is_wrong_with_run_json(tmp_path, edit, needle):
    r = run_cli("analyze", str(CASE1), "-q", "--out", "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    run_json = tmp_path / "o" / "run.json"
    run_json.write_text(edit(run_json.read_text()))
    r = run_cli("report", "o", "--format", "md", cwd=tmp_path)
    line = _one_line(r, "o: RUN_DIR: no run results found (", needle, "not reported")
    assert not (tmp_path / "o" / "report").exists(), line


def test_a_sweep_removes_only_its_own_temporaries(tmp_path):
    from droopdesign.pipeline.sweep.store import remove_temporaries

    out = tmp_path / "s"
    (out / "chunks").mkdir(parents=True)
    own = [out / ".manifest.json.k2j4h_x9.tmp", out / "chunks" / ".chunk-000003.parquet.ab12cd.tmp"]
    mine = [out / ".notes.tmp", out / ".draft.txt.ab12cd.tmp", out / "chunks" / ".x.tmp"]
    for p in own + mine:
        p.write_text("x")
    assert remove_temporaries(out) == 2
    assert not any(p.exists() for p in own) and all(p.exists() for p in mine)


# --- signals after the result, native solvers' own lines, --workers ----------------------


def _small_sweep(tmp_path: Path) -> Path:
    text = CASE1.read_text() + (
        '\n[sweep]\nmethod = "grid"\n[[sweep.axes]]\nparam = "kp"\nmin = 1e-4\nmax = 1e-3\n'
        "points = 3\n"
    )
    cfg = tmp_path / "sw.toml"
    cfg.write_text(text)
    return cfg


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.0, 0.5])
def test_a_sigterm_after_the_sweeps_result_line_is_never_silent(tmp_path, delay):
    """The process used to tear the interpreter down for 1.5 s after its result line, with
    SIGTERM's default action back: exit 143, no message. Now it ends at once after its exit
    handlers: 0 when done before the signal, else 130 with one line."""
    import signal
    import subprocess
    import sys
    import time

    from clirun import ENV

    args = ("sweep", str(_small_sweep(tmp_path)), "--workers", "2", "-q", "--out", "s")
    proc = subprocess.Popen(
        [sys.executable, "-m", "droopdesign", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
        env=ENV,
    )
    line = proc.stdout.readline()
    assert line.startswith("wrote 1 chunk files"), proc.communicate()
    time.sleep(delay)
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode in (0, 130), (proc.returncode, err)
    assert len(err.splitlines()) == (proc.returncode == 130), err
    assert (tmp_path / "s" / "summary.json").is_file()


def test_workers_are_capped_at_the_cpus(tmp_path):
    from droopdesign._threads import available_cpus

    n = available_cpus()
    cfg = _small_sweep(tmp_path)
    r = run_cli("sweep", str(cfg), "--workers", "1000", "--json", "--out", "s", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr.splitlines() == [
        f"droopdesign: note: --workers 1000 is more than the {n} CPUs available; using {n}"
    ]
    assert sum(json.loads(r.stdout)["status_counts"].values()) == 3


NATIVE = """
import logging, sys
import casadi as ca
from droopdesign._interrupt import native_stderr
logging.basicConfig(stream=sys.stderr, format="own: %(message)s")
x = ca.SX.sym("x")
ode = {"x": x, "ode": -1e6 * (x - ca.cos(1e3 * x))}
f = ca.integrator("f", "cvodes", ode, 0, [1.0], {"max_num_steps": 10})
with native_stderr() as lines:
    logging.warning("a line of ours, at once")
    try:
        f(x0=1)
    except RuntimeError:
        pass
import json
print(json.dumps(lines))
"""


def test_cvodes_own_lines_are_captured_and_ours_pass():
    """A real CVODES that runs out of steps prints "mxstep steps taken" on descriptor 2: inside
    `native_stderr` it is caught (and logged at DEBUG), our own log line still reaches stderr."""
    import subprocess
    import sys

    from clirun import ENV

    r = subprocess.run(
        [sys.executable, "-c", NATIVE], capture_output=True, text=True, env=ENV, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert r.stderr.splitlines() == ["own: a line of ours, at once"]
    caught = json.loads(r.stdout)
    assert any("mxstep steps taken before reaching tout" in ln for ln in caught)


# --- the MAT-file reader ---------------------------------------------------------------------


def _cmp_mat(ours, ref, path: str = "mpc") -> None:
    """`read_mat`'s value against scipy's `loadmat(squeeze_me=True, struct_as_record=False)`."""
    import numpy as np
    import scipy.io

    if isinstance(ref, scipy.io.matlab.mat_struct):
        assert isinstance(ours, dict) and list(ours) == list(ref._fieldnames), path
        for f in ref._fieldnames:
            _cmp_mat(ours[f], getattr(ref, f), f"{path}.{f}")
    elif isinstance(ref, np.ndarray):
        got = np.atleast_1d(np.squeeze(ours))
        assert got.size == ref.size == 0 or np.array_equal(got, ref, equal_nan=True), path
    else:
        assert ours == ref, path


@pytest.mark.parametrize("compressed", [False, True])
def test_the_mat_reader_reads_what_scipy_reads(tmp_path, compressed):
    """The reference: scipy's own reader of trusted files written by scipy's writer (MATLAB 5,
    plain and zlib-compressed), field by field; and the import equals pandapower's own
    `from_mpc` of the same file."""
    pp = _pp()
    import pandapower.networks as pn
    import scipy.io
    from pandapower.converter.matpower import from_mpc, to_mpc

    from droopdesign.io.matfile import read_mat
    from droopdesign.io.netimport import ImportOptions, import_network
    from droopdesign.io.pandapower_net import net_to_document

    opts = ImportOptions(ext_grid="inverter", name="x")
    for make in (pn.case9, pn.case30, pn.case4gs):
        net = make()
        pp.runpp(net, numba=False)
        path = tmp_path / "case.mat"
        scipy.io.savemat(str(path), to_mpc(net), do_compression=compressed)
        ref = scipy.io.loadmat(str(path), squeeze_me=True, struct_as_record=False)
        _cmp_mat(read_mat(path.read_bytes())["mpc"], ref["mpc"])
        ours = import_network(str(path), opts).document
        assert ours == net_to_document(from_mpc(str(path)), opts, "x").document


def test_a_mat_file_that_crashes_scipys_reader_is_one_line(tmp_path):
    """A numeric element whose type code is 8 (no such MATLAB type): scipy's loadmat indexes
    a table of types with it and crashes the process (scipy PR 25349); the import refuses it."""
    import struct

    import numpy as np
    import scipy.io

    bus = np.arange(26, dtype=float).reshape(2, 13) + 1
    path = tmp_path / "crafted.mat"
    scipy.io.savemat(str(path), {"mpc": {"baseMVA": 100.0, "bus": bus}})
    raw = bytearray(path.read_bytes())
    at = raw.find(struct.pack("<II", 9, bus.size * 8))  # the bus data's tag: miDOUBLE
    assert at > 0
    raw[at : at + 4] = struct.pack("<I", 8)
    path.write_bytes(bytes(raw))
    r = run_cli("import", str(path), "-o", "o.toml", cwd=tmp_path, timeout=120)
    _one_line(r, "crafted.mat", "not a readable MATLAB 5 .mat file: a numeric element of type 8")


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda raw: raw[:200], "runs past the end"),
        (lambda raw: raw[:128], "holds no struct 'mpc' (it holds nothing)"),
        (lambda raw: raw[:126] + b"XX" + raw[128:], "no byte-order mark"),
    ],
)
def test_a_broken_mat_file_is_one_line(tmp_path, edit, needle):
    pp = _pp()
    import pandapower.networks as pn
    from pandapower.converter.matpower import to_mpc

    from droopdesign.io.matpower import load_matpower

    net = pn.case9()
    pp.runpp(net, numba=False)
    path = tmp_path / "case.mat"
    to_mpc(net, str(path))
    path.write_bytes(edit(path.read_bytes()))
    with pytest.raises(ConfigError, match=re.escape(needle)):
        load_matpower(str(path))
