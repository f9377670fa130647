"""The command line runs BLAS on one thread unless asked otherwise (``--threads N`` or a
thread count in the environment); a bad count is an input error."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from clirun import ROOT, run_cli

from droopdesign._threads import THREAD_VARIABLES

PROBE = (
    "import sys, numpy; from droopdesign._threads import limit_blas_threads; "
    "from threadpoolctl import threadpool_info; "
    "limit_blas_threads(None if sys.argv[1] == 'none' else int(sys.argv[1])); "
    "print(max(i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas'))"
)


def _threads(arg: str, **env: str) -> int:
    clean = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    out = subprocess.run(
        [sys.executable, "-c", PROBE, arg],
        capture_output=True,
        text=True,
        check=True,
        env={**clean, "PYTHONPATH": str(ROOT), **env},
    )
    return int(out.stdout.strip())


def test_one_blas_thread_by_default_and_what_the_user_asks_otherwise():
    assert _threads("none") == 1
    assert _threads("2") == 2
    # a count the user set in the environment is left as it is
    assert _threads("none", OPENBLAS_NUM_THREADS="2", OMP_NUM_THREADS="2") == 2


@pytest.mark.parametrize("bad", ["0", "-3"])
def test_a_bad_thread_count_is_an_input_error(tmp_path, bad):
    out = run_cli("--threads", bad, "analyze", str(ROOT / "configs/paper_case1.toml"), cwd=tmp_path)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        f"droopdesign: error: --threads: must be a whole number ≥ 1, got {bad}"
    ]


def test_the_limit_of_a_command_run_in_process_ends_with_it():
    """The CLI's thread limit is scoped: a command run in-process (a test, a notebook) leaves
    the caller's BLAS thread counts and environment as it found them."""
    import scipy.linalg  # noqa: F401 - both BLAS libraries loaded
    from threadpoolctl import threadpool_info, threadpool_limits

    from droopdesign._threads import limit_blas_threads

    def counts() -> list[int]:
        return sorted(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")

    env = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    with threadpool_limits(limits=2, user_api="blas"):
        before = counts()
        assert 2 in before  # (a library built single-threaded stays at 1)
        with limit_blas_threads(1) as lim:
            assert lim.count == 1 and set(counts()) == {1}
            assert all(os.environ[k] == "1" for k in THREAD_VARIABLES)
        assert counts() == before
        assert {k: os.environ.get(k) for k in THREAD_VARIABLES} == env
