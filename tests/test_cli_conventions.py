"""The CLI's conventions (issue 25, item 5): global options before or after the command, an
unstable system said as ``UNSTABLE`` first, an import unstable at its gains warned with the
option that helps, quantities labelled by what they are, install hints that work in a clone."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import pytest
from clirun import run_cli

ROOT = Path(__file__).resolve().parents[1]
CASE1 = ROOT / "configs" / "paper_case1.toml"


def _rightmost(record: dict) -> complex:
    lam = [complex(e["re"], e["im"]) for e in record["eigenvalues"] if not e["structural"]]
    return max(lam, key=lambda z: (z.real, z.imag))


# --- global options ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args",
    [
        ("-q", "analyze", str(CASE1), "--out", "o"),
        ("analyze", str(CASE1), "--out", "o", "-q"),
        ("--threads", "1", "analyze", str(CASE1), "-q", "--out", "o"),
        ("analyze", str(CASE1), "--threads", "1", "--out", "o", "--quiet"),
    ],
    ids=["q-before", "q-after", "threads-before", "threads-after"],
)
def test_global_options_before_or_after_the_command(tmp_path, args):
    r = run_cli(*args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    assert r.stdout.splitlines() == ["wrote o/analysis.json and o/analysis.md"]


def test_a_bad_global_option_after_the_command_is_one_line(tmp_path):
    r = run_cli("analyze", str(CASE1), "--threads", "0", cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.splitlines() == [
        "droopdesign: error: --threads: must be a whole number ≥ 1, got 0"
    ]
    for args in (("-q", "analyze", str(CASE1), "-v"), ("-v", "analyze", str(CASE1), "-q")):
        r = run_cli(*args, cwd=tmp_path)
        assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
        assert "not allowed with argument -q/--quiet" in r.stderr
    assert not (tmp_path / "results").exists()  # refused before anything ran


def test_verbose_and_log_file_before_the_command(tmp_path):
    log = tmp_path / "run.log"
    r = run_cli("-v", "--log-file", str(log), "analyze", str(CASE1), "--out", "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "droopdesign: analyze:" in r.stderr  # -v: the run's steps on stderr
    assert "INFO droopdesign.progress: analyze:" in log.read_text()


def test_verbose_counts_add_up_across_the_command():
    from droopdesign.cli.main import _parse

    assert _parse(["-v", "analyze", "c.toml", "-v"]).verbose == 2
    assert _parse(["analyze", "c.toml"]).verbose == 0
    args = _parse(["--threads", "2", "analyze", "c.toml", "--threads", "3", "--debug"])
    assert args.threads == 3 and args.debug and not args.quiet  # after the command wins
    assert _parse(["--log-file", "a.log", "analyze", "c.toml"]).log_file == "a.log"


# --- analyze says UNSTABLE -----------------------------------------------------------------


def test_analyze_says_unstable_first(tmp_path):
    """Case I with wf = 300 rad/s: the dynamic-network level is unstable above wf ≈ 205 rad/s
    (docs/paper_comparison.md), the paper's quasi-static model is not. The first line of
    stdout and the Markdown report's status say so and name the rightmost pair, which must be
    the record's own rightmost eigenvalue."""
    text = CASE1.read_text()
    assert "\nwf = 75.4 " in text
    (tmp_path / "c.toml").write_text(text.replace("\nwf = 75.4 ", "\nwf = 300.0", 1))
    r = run_cli("analyze", "c.toml", "--out", "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr  # an analysis that ran is a success; the verdict is said
    first = r.stdout.splitlines()[0]
    assert first.startswith("UNSTABLE at dynamic_network: 2 unstable modes: "), first
    record = json.loads((tmp_path / "o" / "analysis.json").read_text())
    z = _rightmost(record)
    assert z.real > 0
    assert f"{z.real:+.3f} ± {z.imag:.3f}j 1/s" in first
    qs = record["levels"]["quasi_static"]
    assert _rightmost(qs).real < 0  # the paper's model misses it (the fidelity check warns)
    md = (tmp_path / "o" / "analysis.md").read_text().split("\n\n")
    assert md[0] == "# Analysis: Paper case I"
    assert md[2].startswith("**UNSTABLE** at dynamic_network: 2 unstable modes: ")
    r = run_cli("analyze", "c.toml", "--out", "o", "-q", cwd=tmp_path)
    assert r.stdout.splitlines() == [first + "; wrote o/analysis.json and o/analysis.md"]


def test_analyze_says_stable_first_with_the_decay_rate(tmp_path):
    r = run_cli("analyze", str(CASE1), "--out", "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    record = json.loads((tmp_path / "o" / "analysis.json").read_text())
    decay = -_rightmost(record).real
    assert decay == pytest.approx(record["margins"]["decay_rate_1_s"])
    first = r.stdout.splitlines()[0]
    assert first.startswith(f"stable at dynamic_network: decay rate {decay:.4g} 1/s"), first
    assert "UNSTABLE" not in r.stdout


# --- import warns ---------------------------------------------------------------------------


@pytest.mark.slow
def test_import_warns_when_unstable_at_its_gains(tmp_path):
    """CIGRE LV with every site a grid-forming droop inverter and no coupling reactance is
    unstable at every gain tried (docs/import.md); with 0.1 pu it is stable. The warning names
    the option, and `analyze` of the same file agrees with it. (Its PV sites as grid-following
    units, the import's default, get a 0.1 pu filter and are stable.)"""
    pytest.importorskip("pandapower")
    gfm = ("--sgen-as", "grid_forming")
    r = run_cli("import", "cigre_lv", "-o", "lv.toml", *gfm, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    warned = [ln for ln in r.stderr.splitlines() if "UNSTABLE" in ln]
    assert len(warned) == 1 and warned[0].startswith("droopdesign: warning: the imported network")
    assert "--coupling-x-pu" in warned[0]
    a = run_cli("analyze", "lv.toml", "-q", "--out", "a", cwd=tmp_path)
    assert a.returncode == 0 and a.stdout.startswith("UNSTABLE at dynamic_network"), a.stdout
    z = _rightmost(json.loads((tmp_path / "a" / "analysis.json").read_text()))
    assert f"rightmost {z.real:+.3f} ± {z.imag:.3f}j 1/s" in warned[0]
    r = run_cli(
        "import", "cigre_lv", "-o", "lv1.toml", "--coupling-x-pu", "0.1", *gfm, cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    assert "UNSTABLE" not in r.stderr


def test_install_hint_names_an_extra_of_this_clone():
    from droopdesign.io.netimport import INSTALL_HINT

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    m = re.search(r'pip install -e "\.\[(\w+)\]"', INSTALL_HINT)
    assert m, INSTALL_HINT  # droopdesign is on no package index: installed from its clone
    assert any(d.startswith("pandapower") for d in extras[m.group(1)])


# --- labels ---------------------------------------------------------------------------------


@pytest.mark.slow
def test_sweep_summary_labels_decay_rate_and_damping_ratio(tmp_path):
    (tmp_path / "sw.toml").write_text(
        CASE1.read_text()
        + '\n[sweep]\nmethod = "grid"\n[[sweep.axes]]\nparam = "kp"\nmin = 1e-4\nmax = 1e-3\n'
        "points = 3\n"
    )
    r = run_cli("sweep", "sw.toml", "--workers", "1", "--no-figures", "--out", "s", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "s" / "summary.json").read_text())
    best = summary["best_decay_rate"]
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("largest decay rate"))
    assert line.startswith(f"largest decay rate: {best['decay_rate']:.4g} 1/s (min damping ratio")
    best = summary["best_min_damping"]
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("largest min damping"))
    assert line.startswith(f"largest min damping ratio: {best['min_damping']:.3f} (decay rate ")
    assert "best damping" not in r.stdout
