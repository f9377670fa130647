"""The input-format registry: TOML is read through it, and a format whose reader cannot be
imported is a clear one-line error that names the format, never a silent fallback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from droopdesign.config import build_config, load_config
from droopdesign.errors import ConfigError
from droopdesign.io import FORMATS, Format, format_for, read_document

ROOT = Path(__file__).resolve().parents[1]


def test_toml_goes_through_the_registry():
    path = ROOT / "configs" / "paper_case1.toml"
    assert format_for(path) is FORMATS["toml"]
    doc = read_document(path)
    assert build_config(doc, str(path)) == load_config(path)


def test_a_format_whose_reader_is_missing_is_named():
    fmt = Format("matpower", (".m",), "droopdesign_no_such_module:read")
    with pytest.raises(ConfigError, match="the matpower format needs a package"):
        fmt.read(Path("case9.m"))


def test_unreadable_file_names_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"\xff\xfe not utf-8")
    out = subprocess.run(
        [sys.executable, "-m", "droopdesign", "analyze", str(bad)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        f"droopdesign: error: {bad}: config file is not valid UTF-8 text"
    ]
