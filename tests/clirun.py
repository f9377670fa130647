"""Running the real command line in a subprocess that imports this checkout."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


def run_cli(
    *args: str, cwd: Path | None = None, stdin: str | None = None, timeout: float = 300
) -> subprocess.CompletedProcess:
    """``python -m droopdesign ARGS`` in `cwd` (default: the repository), text output
    captured, `stdin` fed to it."""
    return subprocess.run(
        [sys.executable, "-m", "droopdesign", *args],
        capture_output=True,
        text=True,
        cwd=cwd or ROOT,
        env=ENV,
        input=stdin,
        timeout=timeout,
    )
