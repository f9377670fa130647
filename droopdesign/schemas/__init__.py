"""JSON Schemas (draft 2020-12) of the config document and of every record droopdesign writes
(docs/records.md), shipped as package data: ``<name>.schema.json``.

`RECORDS` maps a record's file name to its schema; `check_record` and `check_folder` validate
with the ``jsonschema`` package (the test extra), imported when called.
"""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

#: Record file name → schema name.
RECORDS = MappingProxyType(
    {
        "analysis.json": "analysis",
        "verdict.json": "verdict",
        "design.json": "design",
        "run.json": "run",
        "manifest.json": "manifest",
        "summary.json": "summary",
        "report.json": "report",
    }
)
#: Every schema shipped: the config's and the records'.
SCHEMAS = ("config", *RECORDS.values())


@cache
def schema(name: str) -> dict[str, Any]:
    """The schema `name` (one of `SCHEMAS`) as a dict (cached: do not change it)."""
    if name not in SCHEMAS:
        raise KeyError(f"no schema {name!r}; known: {', '.join(SCHEMAS)}")
    text = resources.files(__name__).joinpath(f"{name}.schema.json").read_text(encoding="utf-8")
    return json.loads(text)


def check_record(data: Any, name: str) -> list[str]:
    """The schema errors of `data` against schema `name` (empty: valid), one line each."""
    from jsonschema import Draft202012Validator

    errors = Draft202012Validator(schema(name)).iter_errors(data)
    return [f"{'/'.join(map(str, e.absolute_path)) or '(top)'}: {e.message}" for e in errors]


def check_folder(folder: str | Path, version: str | None = None) -> dict[str, list[str]]:
    """Every record under `folder` (by file name, `RECORDS`; sweep chunks aside) that carries
    ``droopdesign_version`` (= `version` when given), validated: path → its errors, for the
    invalid ones only."""
    bad = {}
    for path in sorted(Path(folder).rglob("*.json")):
        if path.name not in RECORDS or path.is_symlink() or not path.is_file():
            continue
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            continue  # a file a test broke on purpose
        if not isinstance(data, dict) or "droopdesign_version" not in data:
            continue  # not written by droopdesign (a test's own file)
        if version is not None and data["droopdesign_version"] != version:
            continue
        errors = check_record(data, RECORDS[path.name])
        if errors:
            bad[str(path)] = errors
    return bad
