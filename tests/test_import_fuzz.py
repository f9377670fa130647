"""Property-based fuzz of the network importers (hypothesis), beside the config fuzz: any net
file either imports into a config the tool's own reader accepts, or raises `ConfigError` with
one line; never another exception, and nothing the file names is ever imported.

Four sources of files: random JSON documents shaped like a pandapower net (the class names,
table names, layouts and column types a net file holds, and a module that must never be
imported); mutations of a real pandapower net file (cells replaced by extreme or wrong values,
columns and rows deleted, types changed); mutations of a MATPOWER ``.m`` case (numbers replaced,
lines deleted, repeated or garbled); and byte mutations of a MATPOWER ``.mat`` case.

``DROOPDESIGN_FUZZ_EXAMPLES`` sets the examples per property (default 200, the suite's)."""

from __future__ import annotations

import copy
import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from droopdesign.config import Config, build_config
from droopdesign.errors import ConfigError

pp = pytest.importorskip("pandapower")

#: Examples per property.
EXAMPLES = int(os.environ.get("DROOPDESIGN_FUZZ_EXAMPLES", "200"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
#: A module a hostile file names; importing it would put it in `sys.modules`.
SENTINEL = "droopdesign_fuzz_never_imported"
#: The tables of a net, and what a file may say about them.
TABLE_NAMES = ["bus", "line", "trafo", "load", "sgen", "gen", "ext_grid", "switch", "trafo3w"]
CLASSES = [
    ("pandapower.auxiliary", "pandapowerNet"),
    ("pandas.core.frame", "DataFrame"),
    ("pandas", "DataFrame"),
    ("pandas.core.series", "Series"),
    (SENTINEL, "Evil"),
    ("os", "system"),
    ("builtins", "eval"),
    ("numpy", "array"),
]
EXTREMES = st.sampled_from(
    [0, -1, 1, 0.0, -0.0, 1e-300, 5e-324, 1e12, -1e12, 1e308, -1e308, 2**63, -(2**63), 10**30]
)
CELLS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**64), max_value=2**64),
    st.floats(allow_nan=False, allow_infinity=False),
    EXTREMES,
    st.text(max_size=12),
    st.sampled_from(["b", "l", "t", "hv", "lv", "NaN", "1e999", "\u202e", "x" * 300]),
    st.fixed_dictionaries({"_module": st.just(SENTINEL), "_class": st.just("Evil")}),
    st.lists(st.integers(), max_size=3),
)
DTYPES = st.sampled_from(
    ["float64", "int64", "uint32", "bool", "object", "Int64", "boolean", "category", "geometry"]
)


def _import(path: Path) -> None:
    """The property, as ``droopdesign import`` runs it: the config text of the net reads back
    into a `Config`, or the import is one line of `ConfigError` (exit 2)."""
    from droopdesign.io import toml
    from droopdesign.io.netimport import ImportOptions, import_network, render

    try:
        result = import_network(str(path), ImportOptions(ext_grid="inverter"))
        config = build_config(toml.loads(render(result, "droopdesign import fuzz")), "fuzz")
    except ConfigError as exc:
        assert len(str(exc).splitlines()) == 1, str(exc)
        return
    finally:
        assert SENTINEL not in sys.modules
    assert isinstance(config, Config)


def _write(data: bytes | str, suffix: str) -> Path:
    fd, name = tempfile.mkstemp(prefix="droopdesign-fuzz-", suffix=suffix)
    os.close(fd)
    path = Path(name)
    if isinstance(data, str):
        data = data.encode("utf-8", "surrogatepass")
    path.write_bytes(data)
    return path


def _run(data: bytes | str, suffix: str) -> None:
    path = _write(data, suffix)
    try:
        _import(path)
    finally:
        path.unlink(missing_ok=True)


# -- random net-shaped JSON ------------------------------------------------------------------
@st.composite
def _frame(draw: st.DrawFn) -> dict[str, Any]:
    cols = draw(
        st.lists(st.sampled_from(["name", "bus", "vn_kv", "in_service", "p_mw", "x"]), max_size=5)
    )
    n = draw(st.integers(0, 3))
    rows = [[draw(CELLS) for _ in cols] for _ in range(n)]
    index = draw(
        st.lists(st.one_of(st.integers(-3, 5), st.text(max_size=3)), min_size=n, max_size=n)
    )
    body: Any = {"columns": cols, "index": index, "data": rows}
    body = draw(st.one_of(st.just(json.dumps(body)), st.just(body), CELLS))
    mod, cls = draw(st.sampled_from(CLASSES))
    out = {"_module": mod, "_class": cls, "_object": body}
    if draw(st.booleans()):
        out["orient"] = draw(st.sampled_from(["split", "columns", "index", 3]))
    if draw(st.booleans()):
        out["dtype"] = draw(st.dictionaries(st.sampled_from(cols or ["x"]), DTYPES, max_size=4))
    return out


@st.composite
def _net_json(draw: st.DrawFn) -> str:
    obj = draw(
        st.dictionaries(
            st.sampled_from([*TABLE_NAMES, "name", "f_hz", "version", "controller", "std_types"]),
            st.one_of(_frame(), CELLS),
            max_size=6,
        )
    )
    mod, cls = draw(st.sampled_from(CLASSES))
    doc: Any = {"_module": mod, "_class": cls, "_object": obj}
    if draw(st.booleans()):
        doc["_object"] = json.dumps(obj)
    return json.dumps(doc)


@FUZZ
@given(_net_json())
def test_random_net_json_imports_or_is_a_config_error(text):
    _run(text, ".json")


@FUZZ
@given(st.binary(max_size=200) | st.text(max_size=200))
def test_arbitrary_bytes_as_a_net_file(data):
    _run(data, ".json")


# -- mutations of a real net file ------------------------------------------------------------
def _mixed_doc() -> dict[str, Any]:
    from importnets import mixed_net

    path = _write(b"", ".json")
    pp.to_json(mixed_net(), str(path))
    doc = json.loads(path.read_text())
    path.unlink()
    return doc


MIXED = _mixed_doc()
READ = [
    t
    for t in (
        "bus",
        "line",
        "trafo",
        "load",
        "sgen",
        "gen",
        "storage",
        "ext_grid",
        "switch",
        "shunt",
    )
]


@st.composite
def _mutated_net(draw: st.DrawFn) -> str:
    doc = copy.deepcopy(MIXED)
    for _ in range(draw(st.integers(1, 4))):
        table = draw(st.sampled_from(READ))
        body = json.loads(doc["_object"][table]["_object"])
        what = draw(st.sampled_from(["cell", "cell", "cell", "column", "row", "dtype", "index"]))
        if what == "cell" and body["data"]:
            i = draw(st.integers(0, len(body["data"]) - 1))
            j = draw(st.integers(0, len(body["columns"]) - 1))
            body["data"][i][j] = draw(CELLS)
        elif what == "column" and body["columns"]:
            j = draw(st.integers(0, len(body["columns"]) - 1))
            body["columns"].pop(j)
            for row in body["data"]:
                row.pop(j)
        elif what == "row" and body["data"]:
            i = draw(st.integers(0, len(body["data"]) - 1))
            body["data"].pop(i)
            body["index"].pop(i)
        elif what == "dtype" and body["columns"]:
            col = draw(st.sampled_from(body["columns"]))
            doc["_object"][table].setdefault("dtype", {})[col] = draw(DTYPES)
        elif what == "index" and body["index"]:
            body["index"][draw(st.integers(0, len(body["index"]) - 1))] = draw(CELLS)
        doc["_object"][table]["_object"] = json.dumps(body)
    if draw(st.booleans()):
        doc["_object"]["f_hz"] = draw(CELLS)
    return json.dumps(doc)


@FUZZ
@given(_mutated_net())
def test_mutated_net_files_import_or_are_config_errors(text):
    _run(text, ".json")


# -- MATPOWER cases --------------------------------------------------------------------------
def _case9() -> tuple[str, bytes]:
    import pandapower.networks as pn
    from importnets import write_matpower_m
    from pandapower.converter.matpower import to_mpc

    net = pn.case9()
    pp.runpp(net, numba=False)
    m = _write(b"", ".m")
    write_matpower_m(to_mpc(net)["mpc"], m)
    mat = _write(b"", ".mat")
    to_mpc(net, str(mat))
    out = m.read_text(), mat.read_bytes()
    m.unlink()
    mat.unlink()
    return out


CASE9_M, CASE9_MAT = _case9()
M_LINES = CASE9_M.splitlines()
TOKENS = st.sampled_from(
    [
        "0",
        "-1",
        "1e308",
        "-1e308",
        "nan",
        "inf",
        "NaN",
        "1e-320",
        "999",
        "1,5",
        "'x'",
        "[",
        "];",
        "mpc.bus = [",
        "%",
        "function mpc = x",
        "",
        "1 2 3",
        "\t",
        "mpc.gen = [];",
        "{",
        "};",
    ]
)


@st.composite
def _mutated_m(draw: st.DrawFn) -> str:
    lines = list(M_LINES)
    for _ in range(draw(st.integers(1, 5))):
        i = draw(st.integers(0, len(lines) - 1))
        what = draw(st.sampled_from(["number", "number", "delete", "repeat", "insert", "cut"]))
        if what == "number":
            parts = lines[i].split()
            if parts:
                parts[draw(st.integers(0, len(parts) - 1))] = draw(
                    st.one_of(TOKENS, st.floats().map(repr), st.integers().map(str))
                )
                lines[i] = "\t".join(parts)
        elif what == "delete":
            lines.pop(i)
        elif what == "repeat":
            lines.insert(i, lines[i])
        elif what == "insert":
            lines.insert(i, draw(st.one_of(TOKENS, st.text(max_size=20))))
        else:
            lines[i] = lines[i][: draw(st.integers(0, len(lines[i])))]
        if not lines:
            break
    return "\n".join(lines) + "\n"


@FUZZ
@given(_mutated_m())
def test_mutated_matpower_m_cases_import_or_are_config_errors(text):
    _run(text, ".m")


@FUZZ
@given(
    st.lists(
        st.tuples(st.integers(0, len(CASE9_MAT) - 1), st.integers(0, 255)), min_size=1, max_size=8
    )
)
def test_mutated_matpower_mat_files_import_or_are_config_errors(edits):
    data = bytearray(CASE9_MAT)
    for pos, byte in edits:
        data[pos] = byte
    _run(bytes(data), ".mat")


def test_the_unmutated_samples_import():
    """The fuzz's bases are good nets: a property failing on them would test nothing."""
    for data, suffix in ((json.dumps(MIXED), ".json"), (CASE9_M, ".m"), (CASE9_MAT, ".mat")):
        path = _write(data, suffix)
        try:
            from droopdesign.io.netimport import ImportOptions, import_network

            doc = import_network(str(path), ImportOptions(ext_grid="inverter")).document
            assert isinstance(build_config(doc, "base"), Config)
            assert all(math.isfinite(i["p_w"]) for i in doc["inverters"])
        finally:
            path.unlink()
