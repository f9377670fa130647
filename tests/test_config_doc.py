"""docs/config.md against the parser: every key the readers accept is documented in its table's
section, and every documented key is accepted there (so the reference cannot go stale).

The accepted keys are collected by instrumenting `TableReader.finish` (each table's reader
records the keys its getters asked for) while loading configs that take every branch of the
readers: the `init` example and variants of it (E-PLL level, droop mode, every event kind,
every sweep method and axis, every design objective and method)."""

from __future__ import annotations

import json
import re
from collections import defaultdict
from pathlib import Path

import pytest
from clirun import run_cli

from droopdesign.config import parse_config
from droopdesign.config.example import EXAMPLE_TOML
from droopdesign.config.reader import TableReader
from droopdesign.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "config.md"

_HEADING = re.compile(r"^#{2,4} (.*)$")
_TABLE_NAME = re.compile(r"`\[\[?([A-Za-z_.]+)\]?\]`")
_ROW = re.compile(r"^\| `([A-Za-z_0-9]+)` \|")


def documented() -> dict[str, set[str]]:
    """{table path: keys} of docs/config.md (``""``: the top level)."""
    out: dict[str, set[str]] = defaultdict(set)
    current: list[str] = []
    for line in DOC.read_text(encoding="utf-8").splitlines():
        h = _HEADING.match(line)
        if h:
            names = _TABLE_NAME.findall(h.group(1))
            current = names or ([""] if h.group(1).strip() == "Top level" else [])
            for n in current:
                out.setdefault(n, set())
            continue
        row = _ROW.match(line)
        if row:
            for n in current:
                out[n].add(row.group(1))
    return dict(out)


def _replace(text: str, *pairs: tuple[str, str]) -> str:
    for old, new in pairs:
        assert old in text, old
        text = text.replace(old, new, 1)
    return text


def _design(body: str) -> str:
    return EXAMPLE_TOML[: EXAMPLE_TOML.index("[design]")] + "[design]\n" + body


def _sweep(body: str) -> str:
    head, tail = EXAMPLE_TOML.split("[sweep]\n", 1)
    return head + "[sweep]\n" + body + "\n[design]" + tail.split("[design]", 1)[1]


_EVENTS = """
[[simulation.events]]
t_s = 0.1
bus = "2"
load_scale = 1.2

[[simulation.events]]
t_s = 0.2
line = "1-2"
trip = true

[[simulation.events]]
t_s = 0.3
inverter = "DG1"
p_step_w = 100.0

[[simulation.events]]
t_s = 0.4
inverter = "DG1"
q_step_var = -50.0
"""

VARIANTS = {
    "example": EXAMPLE_TOML,
    "epll-level": _replace(
        EXAMPLE_TOML,
        ('fidelity = "dynamic_network"   # quasi', 'fidelity = "dynamic_network_epll"   # quasi'),
        ("# node_capacitance_f = 1e-6", "node_capacitance_f = 1e-6"),
        ("# epll_harmonics = 1", "epll_harmonics = 1"),
        ("# epll = { a0_v", "epll = { a0_v"),
        ('fidelity = "dynamic_network"   # the phasor', 'fidelity = "dynamic_network_epll" #'),
        ('measurement = "lowpass"', 'measurement = "epll"'),
    ).replace('fidelity = "dynamic_network"   # default [model]', "# ", 2),
    "droop-mode": _replace(
        EXAMPLE_TOML,
        ('mode = "dispatch"', 'mode = "droop"'),
        ("# e0_v = 480.0", "e0_v = 480.0"),
        ("# f0_hz = 60.0", "f0_hz = 60.0"),
        ("# kp = 0.0005 ", "kp = 0.0005 "),
        ('# name = "1-2"', 'name = "l12"'),
    ),
    "events": EXAMPLE_TOML.replace("[sweep]", _EVENTS + "\n[sweep]", 1),
    "transient-droop": _replace(
        EXAMPLE_TOML,
        (
            'voltage_basis = "line_to_line_rms"',
            'voltage_basis = "line_to_line_rms"\nlaw = "transient_droop"\nkpd = 1e-6\nkvd = 1e-6',
        ),
        ("p_w = 11073.0", "kpd = 2e-6\nkvd = 0.0\np_w = 11073.0"),
    ),
    "inverter-loops": _replace(
        EXAMPLE_TOML,
        ("# filter = { lf_h", "filter = { lf_h"),
        ("# control = { kpv", "control = { kpv"),
    ),
    "grid-following": _replace(
        EXAMPLE_TOML,
        (
            "q_var = 4296.0\nrating_va = 20000.0\n",
            "q_var = 4296.0\nrating_va = 20000.0\ncoupling_x_ohm = 0.4\ngrid_following = { "
            "kp_pll = 0.37, ki_pll = 33.0, wlp_rad_s = 1000.0, kpc = 1.33, kic = 62.8, "
            "dp_w_per_rad_s = 0.0, dq_var_per_v = 0.0 }\n",
        ),
    ),
    "inverter-loops-defaults": EXAMPLE_TOML.replace(
        'voltage_basis = "line_to_line_rms"',
        'voltage_basis = "line_to_line_rms"\nfilter = { lf_h = 1.35e-3, rlf_ohm = 0.1, cf_f = 5e-5 }\n'
        "control = { kpv = 0.05, kiv = 390.0, kpc = 10.5, kic = 16e3, feedforward = 0.75, "
        "rv_ohm = 0.0, lv_h = 0.0 }",
        1,
    ),
    "sweep-lhs": _sweep(
        'method = "lhs"\nsamples = 10\nseed = 1\nmargins = "counted"\ncount_min_share = 0.2\n'
        'simulate = true\nsimulate_backend = "phasor"\nchunk_size = 5\nout = "x"\n'
        '[[sweep.axes]]\nparam = "kp"\ninverter = "DG1"\nmin = 1e-4\nmax = 1e-3\n'
        'spacing = "log"\n'
        '[[sweep.axes]]\nparam = "load_scale"\nbus = "2"\nmin = 0.5\nmax = 1.5\n'
        '[[sweep.axes]]\nparam = "impedance_scale"\nline = "1-2"\nmin = 0.5\nmax = 1.5\n'
    ),
    "sweep-values": _sweep(
        '[[sweep.axes]]\nparam = "p_w"\ninverter = "DG2"\nvalues = [1e4, 1.2e4]\n'
    ),
    "design-pareto": _design(
        'objective = "pareto"\nmethod = "optuna"\nsampler = "nsga2"\nstorage = "s.log"\n'
        'pareto = ["min_damping", "wf"]\ntrials = 10\nwf = [20.0, 300.0]\n'
    ),
    "design-region": _design(
        'objective = "region"\nsigma_min = 10.0\nzeta_min = 0.1\nfrequency_droop_hz = [0.1, 1.0]\n'
        "voltage_droop_v = 10.0\n"
    ),
    "design-scenarios": _design(
        'wf = [20.0, 300.0]\n[[design.scenarios]]\nname = "a"\nload_scale = 0.8\n'
        'line_out = "1-2"\ninverter_out = "DG1"\n[[design.scenarios.set_points]]\n'
        'inverter = "DG2"\np_w = 1.0e4\nq_var = 5.0e3\n[design.scenario_set]\n'
        "load_scale = [0.5, 1.5]\nload_points = 3\nline_outages = true\n"
        "inverter_outages = true\n"
    ),
    "design-place": _design(
        'objective = "place"\ntargets = [[-40.0, 100.0]]\nwf = [20.0, 300.0]\n'
        'method = "lmi"\nlmi_iterations = 2\n'
        "robust = { load_pct = 5.0, impedance_pct = 5.0, max_vertices = 8 }\n"
    ),
    "design-response": _design(
        'objective = "response"\nresponse_surrogate = "max_decay"\nresponse_evaluations = 10\n'
        "wf = [20.0, 300.0]\nperformance = { settling_time_s = 0.2, overshoot_pct = 150.0, "
        "ise_s = 1.0, f_nadir_hz = 59.5, f_zenith_hz = 60.5, rocof_hz_s = 50.0 }\n"
    ),
}


@pytest.fixture(scope="module")
def accepted() -> dict[str, set[str]]:
    """{table path: keys its reader asks for} over every variant (array indices dropped)."""
    seen: dict[str, set[str]] = defaultdict(set)
    original = TableReader.finish

    def finish(self: TableReader) -> None:
        seen[re.sub(r"\[\d+\]", "", self._path)].update(self._allowed)
        original(self)

    mp = pytest.MonkeyPatch()
    mp.setattr(TableReader, "finish", finish)
    try:
        for name, text in VARIANTS.items():
            try:
                parse_config(text, name)
            except Exception as exc:  # noqa: BLE001 - name the variant that broke
                raise AssertionError(f"variant {name!r} does not load: {exc}") from exc
    finally:
        mp.undo()
    return dict(seen)


def test_every_accepted_key_is_documented(accepted):
    doc = documented()
    missing = [
        f"[{table}] {key}" if table else key
        for table, keys in accepted.items()
        for key in sorted(keys)
        if key not in doc.get(table, set())
    ]
    assert not missing, f"keys missing from docs/config.md: {missing}"


def test_every_documented_key_is_accepted(accepted):
    stale = [
        f"[{table}] {key}" if table else key
        for table, keys in documented().items()
        for key in sorted(keys)
        if key not in accepted.get(table, set())
    ]
    assert not stale, f"docs/config.md documents keys the parser refuses: {stale}"


def test_every_documented_table_is_a_table_of_the_parser(accepted):
    assert set(documented()) == set(accepted)


def test_the_documented_limits_are_the_parser_s():
    from droopdesign.config.reader import MAX_MAGNITUDE, MAX_NAME_LENGTH
    from droopdesign.io import MAX_FILE_BYTES
    from droopdesign.io.toml import MAX_DEPTH

    text = DOC.read_text(encoding="utf-8")
    assert "within ±" + f"{MAX_MAGNITUDE:.0e}".replace("e+", "e") in text
    assert f"at most {MAX_NAME_LENGTH} characters" in text
    assert f"nested at most {MAX_DEPTH} deep" in text
    assert f"at most {MAX_FILE_BYTES // 2**20} MB" in text


# -- droopdesign init: the commented example --------------------------------------------------


def test_init_writes_an_example_that_analyzes(tmp_path):
    r = run_cli("init", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    cfg = tmp_path / "droopdesign.toml"
    assert cfg.read_text(encoding="utf-8") == EXAMPLE_TOML
    r = run_cli("analyze", "droopdesign.toml", "--json", "--out", "out", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["model"]["fidelity"] == "dynamic_network" and len(data["eigenvalues"]) == 21
    # the paper's case I (SPEC §3): the least-damped dynamic-network pair
    dyn = [complex(e["re"], e["im"]) for e in data["eigenvalues"]]
    assert any(abs(z - complex(-28.72, 145.83)) < 0.05 for z in dyn)


def test_init_refuses_to_overwrite_without_force(tmp_path):
    target = tmp_path / "mine.toml"
    target.write_text("keep me")
    r = run_cli("init", str(target), cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "mine.toml" in r.stderr and "--force" in r.stderr
    assert target.read_text() == "keep me"
    r = run_cli("init", str(target), "--force", cwd=tmp_path)
    assert r.returncode == 0 and target.read_text(encoding="utf-8") == EXAMPLE_TOML


def test_init_to_stdout(tmp_path):
    r = run_cli("init", "-", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout == EXAMPLE_TOML
    assert not list(tmp_path.iterdir())


def test_every_table_of_the_parser_is_in_the_example(accepted):
    tables = {t for t in accepted if t}
    text = EXAMPLE_TOML
    for t in tables:
        leaf = t.rsplit(".", 1)[-1]
        assert f"[{t}]" in text or f"[[{t}]]" in text or f"{leaf} = " in text, t


def test_every_key_of_the_example_is_commented_and_known():
    """The first line of each active key carries a comment (its unit, default); each
    commented-out key, uncommented alone, is a key the parser knows (it may clash with the
    active ones, but is never refused as unknown)."""
    lines = EXAMPLE_TOML.splitlines()
    for k, line in enumerate(lines):
        m = re.match(r"^# ([a-z_0-9]+) = ", line)
        if not m:
            continue
        variant = "\n".join([*lines[:k], line[2:].split("  #")[0], *lines[k + 1 :]])
        try:
            parse_config(variant)
        except ConfigError as exc:
            assert "unknown key" not in exc.rule, (line, str(exc))
    first = {}
    for line in lines:
        m = re.match(r"^([a-z_0-9]+) = ", line)
        if m and m.group(1) not in first:
            first[m.group(1)] = line
    for key, line in first.items():
        assert "#" in line, f"the first {key!r} of the example has no comment: {line}"
