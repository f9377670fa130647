"""Shared test set-up: the test helpers (`netgen`, `refmodel`) importable from every test folder,
the repository's paths, and the shipped configs. The suite writes only under temporary
folders: hypothesis keeps its caches in one (pytest's own cache is off, pyproject.toml)."""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
CONFIGS = ROOT / "configs"
if str(TESTS) not in sys.path:  # the helpers sit beside this file
    sys.path.insert(0, str(TESTS))
os.environ.setdefault(
    "HYPOTHESIS_STORAGE_DIRECTORY", str(Path(tempfile.gettempdir()) / "droopdesign-hypothesis")
)


def _one_blas_thread() -> None:
    """BLAS on one thread in the test process and the commands it starts, as the CLI runs it:
    OpenBLAS's spinning threads make a loaded small machine several times slower, and the
    suite's results then do not depend on the machine's core count. (Tests of the thread
    options start their own processes with the environment they need.)"""
    from droopdesign._threads import limit_blas_threads

    limit_blas_threads(1)  # for the whole session (the returned limit is never restored)


_one_blas_thread()


@pytest.fixture(scope="session")
def paper_text():
    """The text of a shipped config by name (``paper_text("paper_case1")``)."""

    def text(name: str) -> str:
        return (CONFIGS / f"{name}.toml").read_text()

    return text


def pytest_configure(config):
    """The ``slow`` marker: a test of 5 s CPU or more (a design, a sweep, the real CLI several
    times), or one that waits on a command (interrupts). They run in CI and in the README's
    command, which runs everything; ``-m "not slow"`` is a quicker loop."""
    config.addinivalue_line(
        "markers", "slow: 5 s CPU or more, or waits on a command (kept in CI: run by default)"
    )


@pytest.fixture(autouse=True)
def _records_match_their_schemas(request):
    """After each test that used ``tmp_path``: every record droopdesign wrote there
    (analysis.json, verdict.json, design.json, run.json, manifest.json, summary.json,
    report.json, carrying this version's ``droopdesign_version``) validates against its
    schema (droopdesign/schemas, docs/records.md)."""
    yield
    folder = request.node.funcargs.get("tmp_path") if hasattr(request.node, "funcargs") else None
    if folder is None:
        return
    from droopdesign import __version__
    from droopdesign.schemas import check_folder

    bad = check_folder(folder, __version__)
    assert not bad, "records that break their schema: " + "; ".join(
        f"{p}: {e[0]}" for p, e in bad.items()
    )
