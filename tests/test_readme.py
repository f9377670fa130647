"""The README runs as written (issue 25's done-when): every ``droopdesign …`` and
``python3 -m droopdesign …`` command of its fenced shell blocks, and its Python block, are run
in order in one scratch folder holding a copy of the repository's ``configs/`` (the repository's
own ``results/`` is never touched), each checked for its exit code: 0, or the code its comment
documents (``# … exit 3``).

Not run: the ``pip install`` parts of the quick start (this process already runs the checkout
they install) and its ``python3 -m pytest`` (this suite itself); instead the two quick-start
lines are checked to be there verbatim, as ``.ci/run`` calls the second. ``droopdesign`` is run
as ``python -m droopdesign`` with this checkout first on the path, which is what the installed
entry point runs. The README stays under 200 lines.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from clirun import ENV

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
QUICK_START = (
    "python3 -m pip install -e . && python3 -m droopdesign design configs/paper_case1.toml",
    'python3 -m pip install -e ".[test]" && python3 -m pytest',
)
#: Commands cheap enough for the quick loop (``-m "not slow"``); every other one is slow.
FAST = {"init", "analyze"}
#: Fenced block languages that hold shell commands.
SHELL = {"", "sh", "bash", "shell", "console"}


def _blocks(lang: set[str]) -> list[str]:
    found = re.findall(r"^```(\w*)\n(.*?)^```", README, re.M | re.S)
    return [body for kind, body in found if kind in lang]


def _commands() -> list[tuple[list[str], int, str]]:
    """(argv after ``droopdesign``, expected exit code, the README's line) of every command."""
    out = []
    for block in _blocks(SHELL):
        for line in block.splitlines():
            code, _, comment = line.partition(" #")
            for part in code.split("&&"):
                words = shlex.split(part)
                if words[:1] == ["droopdesign"]:
                    args = words[1:]
                elif words[:3] == ["python3", "-m", "droopdesign"]:
                    args = words[3:]
                else:
                    continue  # pip install, pytest
                m = re.search(r"\bexit (\d+)\b", comment)
                if all(args != seen for seen, _, _ in out):  # the tour repeats the quick start
                    out.append((args, int(m.group(1)) if m else 0, line.strip()))
    return out


COMMANDS = _commands()


def _param(i: int, args: list[str], code: int, line: str):  # noqa: ANN202 - a pytest param
    marks = [] if args[0] in FAST else [pytest.mark.slow]
    return pytest.param(i, id=f"{i}-{'-'.join(args[:2])}", marks=marks)


class Workspace:
    """The scratch folder every README command runs in, in the README's order; ``report``
    first runs the earlier commands that have not run yet (it reports what they wrote)."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        shutil.copytree(ROOT / "configs", folder / "configs")
        self.done: dict[int, subprocess.CompletedProcess] = {}

    def run(self, i: int) -> subprocess.CompletedProcess:
        for j in range(i + 1) if COMMANDS[i][0][0] == "report" else (i,):
            if j not in self.done:
                args = COMMANDS[j][0]
                if args[0] == "import":
                    pytest.importorskip("pandapower")
                self.done[j] = subprocess.run(
                    [sys.executable, "-m", "droopdesign", *args],
                    capture_output=True,
                    text=True,
                    cwd=self.folder,
                    env=ENV,
                    timeout=900,
                )
        return self.done[i]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Workspace:
    return Workspace(tmp_path_factory.mktemp("readme"))


def _records_valid(folder: Path) -> None:
    from droopdesign import __version__
    from droopdesign.schemas import check_folder

    bad = check_folder(folder, __version__)
    assert not bad, bad


def test_readme_is_a_front_door():
    lines = README.splitlines()
    assert len(lines) < 200, len(lines)
    for cmd in QUICK_START:
        assert cmd in lines, cmd  # verbatim, each a line of its own
    assert QUICK_START[1] in (ROOT / ".ci" / "run").read_text()
    for img in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", README):
        assert (ROOT / img).is_file(), img
    for link in re.findall(r"\]\(((?:docs|results)/[^)#]+)", README):
        assert (ROOT / link).exists(), link
    names = {args[0] for args, _, _ in COMMANDS}
    assert {"init", "import", "analyze", "simulate", "design", "sweep", "report"} <= names


@pytest.mark.parametrize("i", [_param(i, *c) for i, c in enumerate(COMMANDS)])
def test_readme_command_runs_as_written(workspace, i):
    args, code, line = COMMANDS[i]
    r = workspace.run(i)
    assert r.returncode == code, (line, r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr
    assert not (ROOT / "lv.toml").exists() and not (ROOT / "my_case.toml").exists()
    _records_valid(workspace.folder)


@pytest.mark.slow
def test_readme_python_runs_as_written(workspace):
    (block,) = _blocks({"python"})
    r = subprocess.run(
        [sys.executable, "-"],
        input=block,
        capture_output=True,
        text=True,
        cwd=workspace.folder,
        env={**ENV, "MPLBACKEND": "Agg"},
        timeout=900,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "decay_rate_1_s" in r.stdout  # an.margins
    assert re.search(r"^True \(\)$", r.stdout, re.M), r.stdout  # run.passed, no reasons
    _records_valid(workspace.folder)


def test_readme_commands_are_parsed():
    """The parser sees the quick start's design (the pip part left out) and the documented
    exit code of the EMT simulate."""
    assert COMMANDS[0][:2] == (["design", "configs/paper_case1.toml"], 0)
    assert any(
        args == ["simulate", "configs/paper_case1.toml"] and code == 3 for args, code, _ in COMMANDS
    )
    assert not any("pytest" in args or "pip" in args for args, _, _ in COMMANDS)
