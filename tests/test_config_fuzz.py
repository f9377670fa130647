"""Property-based fuzz of the config parser (hypothesis): any TOML document either loads or
raises `ConfigError` (exit 2 with one line through the CLI), never another exception.

Three sources of documents: arbitrary TOML text; random documents of tables, arrays and values
(keys drawn partly from the schema's own names so that the readers go deep); and mutations of
configs/paper_case1.toml (keys deleted, values replaced by wrong types and extreme numbers,
elements renamed)."""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from droopdesign.config import Config, build_config, parse_config
from droopdesign.config.loader import TOP_LEVEL
from droopdesign.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
CASE1_TEXT = (ROOT / "configs" / "paper_case1.toml").read_text()
CASE1 = tomllib.loads(CASE1_TEXT)
SWEEP = tomllib.loads((ROOT / "configs" / "paper_case1_sweep.toml").read_text())

#: Fast enough for every run of the suite; no example database (the suite writes only under
#: temporary folders).
FUZZ = settings(
    max_examples=200,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _keys_of(value: Any) -> set[str]:
    """Every key of a document, at every depth (iteratively)."""
    out: set[str] = set()
    todo = [value]
    while todo:
        v = todo.pop()
        if isinstance(v, dict):
            out.update(v)
            todo.extend(v.values())
        elif isinstance(v, list):
            todo.extend(v)
    return out


#: Key names the readers know, so that random documents reach the readers.
KEYS = sorted(_keys_of(CASE1) | _keys_of(SWEEP) | set(TOP_LEVEL) | {"epll", "robust", "load"})

EXTREME_NUMBERS = st.sampled_from(
    [
        0,
        -1,
        1,
        0.0,
        -0.0,
        1e-300,
        -1e-300,
        5e-324,
        1e12,
        -1e12,
        1e13,
        1e308,
        -1e308,
        math.inf,
        -math.inf,
        math.nan,
        2**63 - 1,
        -(2**63),
        10**30,
    ]
)
SCALARS = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    EXTREME_NUMBERS,
    st.text(max_size=30),
    st.sampled_from(
        [
            "",
            " ",
            "1",
            "2",
            "DG1",
            "DG2",
            "dispatch",
            "droop",
            "phasor",
            "emt",
            "quasi_static",
            "dynamic_network",
            "grid",
            "kp",
            "a\x00b",
            "x" * 300,
        ]
    ),
)
KEY = st.one_of(st.sampled_from(KEYS), st.text(min_size=1, max_size=12))


def _values(depth: int = 3) -> st.SearchStrategy:
    return st.recursive(
        SCALARS,
        lambda inner: st.one_of(
            st.lists(inner, max_size=4),
            st.dictionaries(KEY, inner, max_size=5),
        ),
        max_leaves=12,
    )


DOCUMENTS = st.dictionaries(st.one_of(st.sampled_from(TOP_LEVEL), KEY), _values(), max_size=8)


def _load_or_config_error(doc: dict[str, Any]) -> None:
    try:
        cfg = build_config(doc, "fuzz.toml")
    except ConfigError as exc:
        assert str(exc).startswith("fuzz.toml: "), str(exc)
        assert len(str(exc).splitlines()) == 1, str(exc)
        return
    assert isinstance(cfg, Config)


# -- TOML text ------------------------------------------------------------------------------
def _toml_key(key: str) -> str:
    return json.dumps(key)  # a TOML basic string (JSON's escapes are TOML's)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"


def to_toml(doc: dict[str, Any]) -> str:
    """TOML text of a document (every value inline)."""
    return "".join(f"{_toml_key(k)} = {_toml_value(v)}\n" for k, v in doc.items())


@FUZZ
@given(st.text(max_size=400))
def test_arbitrary_text_loads_or_is_a_config_error(text):
    try:
        parse_config(text, "fuzz.toml")
    except ConfigError as exc:
        assert len(str(exc).splitlines()) == 1, str(exc)


@FUZZ
@given(DOCUMENTS)
def test_random_documents_load_or_are_config_errors(doc):
    _load_or_config_error(doc)
    # the same document as TOML text, through the TOML reader
    try:
        parse_config(to_toml(doc), "fuzz.toml")
    except ConfigError as exc:
        assert len(str(exc).splitlines()) == 1, str(exc)


# -- mutations of the paper's case I --------------------------------------------------------
def _paths(doc: Any) -> list[tuple[Any, ...]]:
    """The path (keys and indices) of every value of a document."""
    out: list[tuple[Any, ...]] = []
    todo: list[tuple[tuple[Any, ...], Any]] = [((), doc)]
    while todo:
        path, v = todo.pop()
        items = v.items() if isinstance(v, dict) else enumerate(v) if isinstance(v, list) else ()
        for k, x in items:
            out.append((*path, k))
            todo.append(((*path, k), x))
    return sorted(out, key=repr)


CASE_PATHS = {"case1": _paths(CASE1), "sweep": _paths(SWEEP)}
BASES = {"case1": CASE1, "sweep": SWEEP}


@st.composite
def mutated(draw: st.DrawFn) -> dict[str, Any]:
    base = draw(st.sampled_from(sorted(BASES)))
    doc = copy.deepcopy(BASES[base])
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(doc) if doc else []
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = doc
        try:
            for k in path[:-1]:
                parent = parent[k]
            last = path[-1]
            parent[last]  # noqa: B018 - still there after earlier mutations
        except (KeyError, IndexError, TypeError):
            continue
        action = draw(st.sampled_from(["delete", "replace", "extreme", "rename", "wrap"]))
        if action == "delete":
            del parent[last]
        elif action == "replace":
            parent[last] = draw(_values())
        elif action == "extreme":
            parent[last] = draw(EXTREME_NUMBERS)
        elif action == "rename" and isinstance(parent, dict):
            parent[draw(KEY)] = parent.pop(last)
        else:
            parent[last] = [parent[last]]
    return doc


@FUZZ
@given(mutated())
def test_mutated_paper_configs_load_or_are_config_errors(doc):
    _load_or_config_error(doc)


@FUZZ
@given(
    st.sampled_from(["buses", "inverters", "lines"]),
    st.text(min_size=0, max_size=250),
)
def test_any_element_name_loads_or_is_a_config_error(table, name):
    doc = copy.deepcopy(CASE1)
    doc[table][0]["name"] = name
    _load_or_config_error(doc)


# -- a few through the real CLI: exit 2, one line ---------------------------------------------
@pytest.mark.parametrize(
    "text",
    [
        "= 1",
        to_toml({"system": {"frequency_hz": 1e308, "voltage_v": [[[]]]}}),
        to_toml({"system": "x", "buses": [1, 2]}),
        CASE1_TEXT.replace("r_ohm = 1.5", "r_ohm = 1e400"),
        CASE1_TEXT.replace("[[lines]]", "[[lines]]\nname = {a = [1, {b = 2}]}", 1),
        CASE1_TEXT.replace('name = "DG2"', 'name = "DG\\u0000"'),
        CASE1_TEXT.replace("t_s = 0.5", "t_s = -9223372036854775808", 1),
    ],
)
def test_cli_gives_exit_2_and_one_line(tmp_path, text):
    cfg = tmp_path / "fuzz.toml"
    cfg.write_text(text, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [sys.executable, "-m", "droopdesign", "analyze", str(cfg), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "fuzz.toml" in lines[0], r.stderr
