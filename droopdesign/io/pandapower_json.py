"""A pandapower net file (``pandapower.to_json``) read without running anything it names.

pandapower's own reader (`pandapower.from_json`) imports the module that an object's
``_module`` field names and calls its ``_class``, and hands a table's extra fields to
`pandas.read_json` as arguments: a net file could run code or read other files. This reader
parses the JSON itself. The file must hold one net object (``_class`` ``pandapowerNet``); of
it only the element tables the import converts (`TABLES`) and a few scalars (`SCALARS`) are
read, each table a pandas frame (`FRAME_CLASSES`) in the ``split`` (or ``columns``) layout,
its cells plain numbers, strings, booleans or null, converted to the column's type
(`DTYPES`). A field naming any other class is refused by name; nothing the file names is
imported, called or opened. Results, geodata, controllers, costs, standard types and power
flow options are not read. The net is pandapower's `create_empty_network` with these tables
put in, upgraded from the file's format version by pandapower's `convert_format`.
"""

from __future__ import annotations

import copy
import functools
import json
import math
import warnings
from pathlib import Path
from typing import Any

from droopdesign.errors import ConfigError
from droopdesign.io.import_types import UNSUPPORTED_TABLES

#: The ``(_module, _class)`` of a net object, and of a table.
NET_CLASSES = frozenset(
    {("pandapower.auxiliary", "pandapowerNet"), ("pandapower", "pandapowerNet")}
)
FRAME_CLASSES = frozenset({("pandas.core.frame", "DataFrame"), ("pandas", "DataFrame")})

#: The tables read: the elements the import converts or refuses by name, and the tap and
#: shunt characteristics pandapower's power flow reads beside them.
TABLES = (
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
    *UNSUPPORTED_TABLES,
    "trafo_characteristic_table",
    "shunt_characteristic_table",
)
#: The plain values read, with their accepted types.
SCALARS = {
    "name": (str,),
    "f_hz": (int, float),
    "sn_mva": (int, float),
    "version": (str,),
    "format_version": (str,),
}
#: Column types a table may declare, by kind; any other declared type is read as ``object``.
DTYPES = {
    "float": {"float64", "float32", "float16"},
    "int": {"int64", "int32", "int16", "int8", "uint64", "uint32", "uint16", "uint8"},
    "nullable_int": {"Int64", "Int32", "Int16", "Int8", "UInt64", "UInt32", "UInt16", "UInt8"},
    "bool": {"bool"},
    "nullable_bool": {"boolean"},
}
#: Deepest nesting of arrays and objects accepted in the file (a net needs 4).
MAX_DEPTH = 32
#: Largest net file read (bytes): a 10,000-bus net with its results is about 10 MB.
MAX_NET_BYTES = 64 * 1024 * 1024


def load_json(source: str) -> Any:
    """The pandapower net saved in the JSON file `source`, read by `read_net_document`.

    Raises
    ------
    ConfigError
        The file is not a pandapower net, names a class other than a net and its tables, or
        a cell does not fit its column (named by table, row and column).
    """
    import pandapower  # noqa: F401 - `build_net` needs it; missing: the install hint, first

    from droopdesign.io import check_file

    check_file(source, what="net file", limit=MAX_NET_BYTES)
    raw = Path(source).read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise ConfigError("", "not a pandapower JSON net: the file is not UTF-8 text") from None
    return build_net(read_net_document(text))


def _loads(text: str, what: str) -> Any:
    """`json.loads` of `text`, refused past `MAX_DEPTH` levels (before parsing: the parser
    recurses once per level)."""
    depth = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            if depth > MAX_DEPTH:
                raise ConfigError("", f"{what} nests arrays or objects deeper than {MAX_DEPTH}")
        elif ch in "]}":
            depth -= 1
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise ConfigError("", f"not a pandapower JSON net: {what} is not JSON ({exc})") from None


def _class_of(value: Any) -> tuple[str, str] | None:
    """The ``(_module, _class)`` a JSON object names, or None for a plain value."""
    if isinstance(value, dict) and ("_module" in value or "_class" in value):
        return str(value.get("_module", "")), str(value.get("_class", ""))
    return None


def read_net_document(text: str) -> dict[str, Any]:
    """The tables (``name -> {"columns", "index", "data", "dtype"}``) and scalars of the net
    JSON `text`, every named class checked against `NET_CLASSES` and `FRAME_CLASSES`.

    Raises
    ------
    ConfigError
        Not JSON, not one net object, or a table that is not a plain frame.
    """
    doc = _loads(text, "the file")
    if _class_of(doc) not in NET_CLASSES:
        found = _class_of(doc)
        what = f"an object of class {'.'.join(found)!r}" if found else "no pandapowerNet object"
        raise ConfigError("", f"not a pandapower JSON net: the file holds {what} (not imported)")
    obj = doc.get("_object")
    if isinstance(obj, str):  # files of pandapower 2.0 to 2.2: the net's fields as a string
        obj = _loads(obj, "the net object")
    if not isinstance(obj, dict):
        raise ConfigError("", "not a pandapower JSON net: its _object is not a JSON object")
    out: dict[str, Any] = {"tables": {}, "scalars": {}}
    for key in TABLES:
        if key in obj:
            out["tables"][key] = _frame_fields(key, obj[key])
    for key, types in SCALARS.items():
        v = obj.get(key)
        if isinstance(v, types) and not isinstance(v, bool):
            out["scalars"][key] = v
    return out


def _frame_fields(key: str, value: Any) -> dict[str, Any]:
    """The columns, index, rows and declared types of the table `key`."""
    cls = _class_of(value)
    if cls not in FRAME_CLASSES:
        what = f"an object of class {'.'.join(cls)!r}" if cls else f"a JSON {type(value).__name__}"
        raise ConfigError(
            key, f"must be a pandas DataFrame table, the file holds {what} (not imported)"
        )
    body = value.get("_object")
    if isinstance(body, str):
        body = _loads(body, f"table {key!r}")
    orient = value.get("orient", "split")
    dtype = value.get("dtype") if isinstance(value.get("dtype"), dict) else {}
    if orient == "split" and isinstance(body, dict):
        columns, index, data = body.get("columns"), body.get("index", []), body.get("data", [])
    elif orient == "columns" and isinstance(body, dict):
        columns = list(body)
        index = sorted({k for col in body.values() if isinstance(col, dict) for k in col}, key=str)
        data = [
            [body[c].get(i) if isinstance(body[c], dict) else None for c in columns] for i in index
        ]
    else:
        raise ConfigError(
            key, f"a table in the {orient!r} layout cannot be read (pandapower writes 'split')"
        )
    if not (isinstance(columns, list) and isinstance(index, list) and isinstance(data, list)):
        raise ConfigError(key, "a table needs lists of columns, index and data")
    if len(data) != len(index) or any(
        not isinstance(r, list) or len(r) != len(columns) for r in data
    ):
        raise ConfigError(key, "every row needs one value per column, and one index entry")
    if not all(isinstance(c, str) for c in columns) or len(set(columns)) != len(columns):
        raise ConfigError(key, "column names must be distinct strings")
    return {"columns": columns, "index": _index(key, index), "data": data, "dtype": dtype}


def _index(key: str, index: list[Any]) -> list[int]:
    out = []
    for i in index:
        if isinstance(i, str) and i.lstrip("-").isdigit() and len(i) < 19:
            i = int(i)
        if isinstance(i, bool) or not isinstance(i, int) or abs(i) >= 2**62:
            raise ConfigError(key, f"the index must hold whole numbers, got {i!r}")
        out.append(i)
    if len(set(out)) != len(out):
        raise ConfigError(key, "an index entry appears twice")
    return out


def _kind(dtype: Any) -> str:
    for kind, names in DTYPES.items():
        if dtype in names:
            return kind
    return "object"


def _cell(key: str, idx: int, col: str, v: Any, kind: str) -> Any:
    """Cell `v` as a value of `kind` (a wrong value is refused by table, row and column)."""
    where = f"{key}[{idx}].{col}"
    if kind == "object":
        return v if v is None or isinstance(v, (str, int, float, bool)) else None
    if kind in ("bool", "nullable_bool"):
        if isinstance(v, bool) or (isinstance(v, int) and v in (0, 1)):
            return bool(v)
        if v is None and kind == "nullable_bool":
            return None
        raise ConfigError(where, f"must be true or false, got {v!r}")
    if v is None:
        if kind == "int":
            raise ConfigError(where, "must be a whole number, got null")
        return math.nan if kind == "float" else None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(where, f"must be a number, got {v!r}")
    if kind == "float":
        return float(v)
    if isinstance(v, float) and not (math.isfinite(v) and v.is_integer()):
        raise ConfigError(where, f"must be a whole number, got {v!r}")
    if abs(v) >= 2**62:
        raise ConfigError(where, f"must be a whole number below 2**62, got {v!r}")
    return int(v)


def _series(values: list[Any], index: list[int], kind: str, dtype: str) -> Any:
    """One column as a pandas series of its type."""
    import pandas as pd

    if kind == "object":
        return pd.Series(pd.array(values, dtype=object), index=index, dtype=object)
    if kind == "float":
        return pd.Series(values, index=index, dtype="float64").astype(dtype)
    return pd.Series(values, index=index, dtype=dtype)


def _frame(key: str, fields: dict[str, Any], template: Any) -> Any:
    """The pandas frame of one table; a column typed as pandapower's own table types it
    (`template`, its empty table: a file cannot make a float column an integer one, which
    pandapower's power flow would then fail to write), any other column by the file's
    ``dtype``. A bool column of pandapower's that holds nulls in the file (SimBench's
    ``sgen.controllable``) keeps the file's type, as pandapower's own reader keeps it."""
    import numpy as np
    import pandas as pd

    columns, index, rows = fields["columns"], fields["index"], fields["data"]
    own = {c: str(t) for c, t in getattr(template, "dtypes", {}).items()}
    cols = {}
    for j, col in enumerate(columns):
        dtype = own.get(col) or str(fields["dtype"].get(col, "object"))
        if _kind(dtype) == "bool" and any(row[j] is None for row in rows):
            dtype = str(fields["dtype"].get(col, "object"))
        kind = _kind(dtype)
        values = [_cell(key, idx, col, row[j], kind) for idx, row in zip(index, rows, strict=True)]
        try:
            cols[col] = _series(values, index, kind, dtype)
        except (OverflowError, ValueError, TypeError):
            raise ConfigError(
                f"{key}.{col}", f"a value does not fit the column's type {dtype}"
            ) from None
    frame = pd.DataFrame(cols, index=pd.Index(np.asarray(index, dtype=np.int64)), columns=columns)
    return frame.sort_index()


@functools.lru_cache(maxsize=1)
def _empty_net() -> Any:
    """pandapower's empty net, made once (0.5 s; a copy of it takes 0.04 s)."""
    import pandapower as pp

    return pp.create_empty_network()


def build_net(doc: dict[str, Any]) -> Any:
    """The pandapower net of a `read_net_document` result: pandapower's empty net with the
    tables and scalars put in, then upgraded by its `convert_format`.

    Raises
    ------
    ConfigError
        A cell does not fit its column, or pandapower cannot upgrade the file's format.
    """
    from pandapower.convert_format import convert_format

    net = copy.deepcopy(_empty_net())
    for key, fields in doc["tables"].items():
        net[key] = _frame(key, fields, net[key] if key in net else None)
    for key, v in doc["scalars"].items():
        net[key] = v
    if "version" not in doc["scalars"]:
        net["version"] = "2.0.0"
    if "format_version" not in doc["scalars"]:
        net["format_version"] = net["version"]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            convert_format(net)
    except Exception as exc:  # noqa: BLE001 - pandapower raises anything on an odd version
        raise ConfigError(
            "", f"pandapower cannot read a net of version {net.version!r}: {exc}"
        ) from None
    return net
