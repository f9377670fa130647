"""A reader of MATLAB 5 MAT-files (version 6 and 7, compressed or not) for MATPOWER cases,
in Python: numeric and logical arrays, character arrays, structs and cells.

`scipy.io.loadmat` is not hardened for files from others (its Cython reader indexes tables by
codes read from the file: a corrupted case crashed the process with a segmentation fault).
This reader checks every tag, length, dimension and code before it uses it, so a corrupted
or hostile file is one `ConfigError`; a compressed element may expand to at most
`MAX_EXPANDED` bytes (no zlib bomb), and structs and cells nest at most `MAX_DEPTH` levels.
Arrays are returned in MATLAB's column-major order as NumPy arrays of their dims; a 1×1
numeric array as a float, a character array as a str, a struct as a dict of its fields (a
struct array as a list of dicts), a cell array as a list.
"""

from __future__ import annotations

import struct
import zlib
from typing import Any

import numpy as np

from droopdesign.errors import ConfigError

#: The header's text starts so; the file's body follows its 128 bytes.
HEADER = b"MATLAB 5.0 MAT-file"
HEADER_BYTES = 128
#: Largest total of decompressed bytes read from one file.
MAX_EXPANDED = 256 * 1024 * 1024
#: Deepest nesting of structs and cells.
MAX_DEPTH = 8
#: Most elements of one array.
MAX_ELEMENTS = 50_000_000

MI_MATRIX, MI_COMPRESSED = 14, 15
#: Data types of numeric data elements (miINT8 ... miUINT64), by code.
MI_TYPES = {
    1: "i1",
    2: "u1",
    3: "i2",
    4: "u2",
    5: "i4",
    6: "u4",
    7: "f4",
    9: "f8",
    12: "i8",
    13: "u8",
}
MI_TEXT = {16: "utf-8", 17: "utf-16", 18: "utf-32"}
#: Array classes: cell, struct, char, and the numeric ones (mxDOUBLE_CLASS ... mxUINT64_CLASS).
MX_CELL, MX_STRUCT, MX_CHAR = 1, 2, 4
MX_NUMERIC = {
    6: "f8",
    7: "f4",
    8: "i1",
    9: "u1",
    10: "i2",
    11: "u2",
    12: "i4",
    13: "u4",
    14: "i8",
    15: "u8",
}


def _bad(what: str) -> ConfigError:
    return ConfigError("", f"not a readable MATLAB 5 .mat file: {what}")


class _Reader:
    """Data elements of one byte string (the file's body, or a decompressed element)."""

    def __init__(self, data: bytes, order: str, budget: list[int]) -> None:
        self.data, self.pos, self.order, self.budget = data, 0, order, budget

    def done(self) -> bool:
        return self.pos >= len(self.data)

    def element(self) -> tuple[int, bytes]:
        """The next data element: its type code and its bytes (the 8-byte alignment
        skipped)."""
        if self.pos + 8 > len(self.data):
            raise _bad("a data element's tag is cut short")
        first, second = struct.unpack_from(self.order + "II", self.data, self.pos)
        if first >> 16:  # a small data element: type and length in the first word
            mdtype, n = first & 0xFFFF, first >> 16
            if n > 4:
                raise _bad(f"a small data element of {n} bytes")
            body = self.data[self.pos + 4 : self.pos + 4 + n]
            self.pos += 8
            return mdtype, body
        mdtype, n = first, second
        start = self.pos + 8
        if start + n > len(self.data):
            raise _bad(f"a data element of {n} bytes runs past the end")
        body = self.data[start : start + n]
        self.pos = start + (n if mdtype == MI_COMPRESSED else (n + 7) // 8 * 8)
        return mdtype, body

    def inflate(self, body: bytes) -> _Reader:
        """A reader of a compressed element's content."""
        z = zlib.decompressobj()
        try:
            out = z.decompress(body, self.budget[0] + 1)
        except zlib.error as exc:
            raise _bad(f"a compressed element does not decompress ({exc})") from None
        if len(out) > self.budget[0] or z.unconsumed_tail:
            raise _bad(f"its compressed content expands to more than {MAX_EXPANDED} bytes")
        self.budget[0] -= len(out)
        return _Reader(out, self.order, self.budget)


def read_mat(raw: bytes) -> dict[str, Any]:
    """The variables of the MAT-file `raw` (name -> value, see the module).

    Raises
    ------
    ConfigError
        Not a MATLAB 5 MAT-file, or a part of it that is cut short, inconsistent, of an
        unknown type, nested too deeply or too large.
    """
    if not raw.startswith(HEADER) or len(raw) < HEADER_BYTES:
        raise _bad("no MATLAB 5.0 header")
    endian = raw[126:128]
    if endian not in (b"IM", b"MI"):
        raise _bad("its header has no byte-order mark")
    reader = _Reader(raw[HEADER_BYTES:], "<" if endian == b"IM" else ">", [MAX_EXPANDED])
    out: dict[str, Any] = {}
    while not reader.done():
        mdtype, body = reader.element()
        if mdtype == MI_COMPRESSED:
            inner = reader.inflate(body)
            mdtype, body = inner.element()
        if mdtype != MI_MATRIX:
            raise _bad(f"a top-level element of type {mdtype}, not a matrix")
        name, value = _matrix(_Reader(body, reader.order, reader.budget), 0)
        out[name] = value
    return out


def _numbers(r: _Reader, count: int | None = None) -> np.ndarray:
    mdtype, body = r.element()
    if mdtype not in MI_TYPES:
        raise _bad(f"a numeric element of type {mdtype}")
    dt = np.dtype(MI_TYPES[mdtype]).newbyteorder(r.order)
    if len(body) % dt.itemsize:
        raise _bad("a numeric element's length is not a whole number of values")
    arr = np.frombuffer(body, dtype=dt)
    if count is not None and arr.size != count:
        raise _bad(f"an array of {count} elements holds {arr.size}")
    return arr.astype(dt.newbyteorder("="))


def _matrix(r: _Reader, depth: int) -> tuple[str, Any]:
    """The name and value of one miMATRIX element."""
    if depth > MAX_DEPTH:
        raise _bad(f"structs or cells nested deeper than {MAX_DEPTH}")
    if r.done():  # an empty matrix element
        return "", np.zeros((0, 0))
    flags = _numbers(r)
    dims = _numbers(r)
    if flags.size < 1 or dims.size < 2 or (dims < 0).any():
        raise _bad("an array's flags or dimensions are malformed")
    shape = tuple(int(d) for d in dims)
    count = int(np.prod(np.asarray(shape, dtype=object)))
    if count > MAX_ELEMENTS:
        raise _bad(f"an array of {count} elements (at most {MAX_ELEMENTS})")
    mdtype, body = r.element()
    if mdtype not in (1, 2):
        raise _bad("an array's name is not text")
    name = body.decode("latin-1")
    cls, complex_ = int(flags[0]) & 0xFF, bool(int(flags[0]) & 0x0800)
    if cls in MX_NUMERIC:
        return name, _numeric(r, shape, count, complex_)
    if cls == MX_CHAR:
        return name, _chars(r, count)
    if cls == MX_STRUCT:
        return name, _struct(r, shape, count, depth)
    if cls == MX_CELL:
        cells = [_matrix(_sub(r), depth + 1)[1] for _ in range(count)]
        return name, cells
    raise _bad(f"an array of class {cls} (objects, sparse and function handles are not read)")


def _sub(r: _Reader) -> _Reader:
    mdtype, body = r.element()
    if mdtype != MI_MATRIX:
        raise _bad(f"a struct field or cell of type {mdtype}, not a matrix")
    return _Reader(body, r.order, r.budget)


def _numeric(r: _Reader, shape: tuple[int, ...], count: int, complex_: bool) -> Any:
    real = _numbers(r, count).astype(float)
    if complex_:
        real = real + 1j * _numbers(r, count).astype(float)
    arr = real.reshape(shape, order="F")
    return float(arr.reshape(-1)[0].real) if count == 1 and not complex_ else arr


def _chars(r: _Reader, count: int) -> str:
    mdtype, body = r.element()
    if mdtype in MI_TEXT:
        return body.decode(MI_TEXT[mdtype], "replace")
    if mdtype not in MI_TYPES:
        raise _bad(f"a character element of type {mdtype}")
    codes = np.frombuffer(body, dtype=np.dtype(MI_TYPES[mdtype]).newbyteorder(r.order))
    if codes.size != count or (codes < 0).any() or (codes > 0x10FFFF).any():
        raise _bad("a character array's codes are malformed")
    return "".join(chr(int(c)) for c in codes)


def _struct(r: _Reader, shape: tuple[int, ...], count: int, depth: int) -> Any:
    length = _numbers(r)
    if length.size != 1 or not 0 < int(length[0]) <= 64:
        raise _bad("a struct's field-name length is malformed")
    mdtype, body = r.element()
    width = int(length[0])
    if mdtype not in (1, 2) or len(body) % width:
        raise _bad("a struct's field names are malformed")
    names = [
        body[k : k + width].split(b"\0", 1)[0].decode("latin-1") for k in range(0, len(body), width)
    ]
    items = []
    for _ in range(count):
        items.append({n: _matrix(_sub(r), depth + 1)[1] for n in names})
    return items[0] if count == 1 else items
