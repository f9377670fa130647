"""A MATPOWER case file (``.m`` text or ``.mat`` MATLAB 5 binary) as a pandapower net.

The file is read once (a regular file of at most `MAX_CASE_BYTES`) and its kind told by its
content, not by its suffix (``.MAT`` and a ``.mat`` holding text read alike). Nothing in it is
evaluated. An ``.m`` case is parsed by matpowercaseframes' regular expressions (never by
MATLAB or Octave), after it is checked here for what that parser assumes (a ``function mpc =
NAME`` line, each of ``mpc.baseMVA``, ``mpc.bus``, ``mpc.gen``, ``mpc.branch`` assigned once,
every value closed before the next field, the bus, gen and branch matrices numbers in rows of
one length, at most `MAX_FIELDS` fields) and its blank lines and each line's outer white
space removed, so that a malformed case is one line naming what is missing and a hostile one
cannot make the parser's searches quadratic; pandapower's `from_mpc` converts a private
temporary copy. A ``.mat`` file is read by `droopdesign.io.matfile` (not by
`scipy.io.loadmat`, which a corrupted file can crash) into pandapower's case layout, which its
`from_ppc` converts, as its own ``.mat`` reader does.
"""

from __future__ import annotations

import bisect
import itertools
import re
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from droopdesign.errors import ConfigError

#: Largest case file read (bytes); the 70,000-bus ACTIVSg70k case is about 30 MB.
MAX_CASE_BYTES = 64 * 1024 * 1024
#: Most ``mpc.<field>`` assignments an ``.m`` case may hold (a case has about 15).
MAX_FIELDS = 100
#: The fields every case needs.
REQUIRED_FIELDS = ("baseMVA", "bus", "gen", "branch")
#: The fewest columns of each matrix the conversion reads (MATPOWER's case format version 2).
MIN_COLUMNS = {"bus": 13, "gen": 10, "branch": 11}

_FUNCTION = re.compile(r"function\s*mpc\s*=\s*\S[^\n]*\n")
_FIELD = re.compile(r"^mpc\.([^\s=]*)[ \t]*=[ \t]*(\[|\{)?", re.MULTILINE)
#: What closes a field's value, by its opening bracket (none: a scalar or string).
_CLOSE = {"[": "];", "{": "};", None: ";"}
#: The frequency a MATPOWER case (which has none) is imported at (Hz): pandapower's default.
F_HZ = 50.0
#: The header of a MATLAB 5 MAT-file (v6, v7); version 7.3 files are HDF5.
MAT5_HEADER = b"MATLAB 5.0 MAT-file"
MAT73_HEADER = b"MATLAB 7.3 MAT-file"


def load_matpower(source: str) -> Any:
    """The pandapower net of the MATPOWER case file `source`.

    Raises
    ------
    ConfigError
        Not a regular file, not a MATPOWER case (saying what is missing), or one pandapower
        cannot convert.
    """
    from pandapower.converter.matpower import from_mpc
    from pandapower.converter.pypower import from_ppc  # missing: the install hint, first

    from droopdesign.io import check_file

    check_file(source, what="MATPOWER case", limit=MAX_CASE_BYTES)
    raw = Path(source).read_bytes()
    if raw.startswith(MAT73_HEADER):
        raise ConfigError(
            "", "a MATLAB 7.3 (HDF5) .mat file cannot be read; save the case with -v7"
        )
    if raw.startswith(MAT5_HEADER):
        return _convert(lambda: from_ppc(mat_case(raw), f_hz=F_HZ))
    text = m_text(_text(raw))
    with tempfile.TemporaryDirectory(prefix="droopdesign-case-") as tmp:
        copy = Path(tmp) / "case.m"
        copy.write_text(text, encoding="utf-8")
        return _convert(lambda: from_mpc(str(copy), f_hz=F_HZ))


def _convert(make: Any) -> Any:
    """pandapower's net of the case `make` converts, its failure one line."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return make()
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - the converter raises anything on a bad case
        raise ConfigError(
            "", f"not a MATPOWER case pandapower can convert: {type(exc).__name__}: {exc}"
        ) from None


def mat_case(raw: bytes) -> dict[str, Any]:
    """The pypower case (``ppc``) of the MAT-file `raw`: its struct ``mpc`` read by
    `droopdesign.io.matfile` (never by `scipy.io.loadmat`), with the index shift and tap
    default of pandapower's own ``.mat`` reader (buses, branch ends and generator buses from
    1-based to 0-based; a branch ratio of 0, a line, as 1).

    Raises
    ------
    ConfigError
        No struct ``mpc``, or a field missing or not a matrix of `MIN_COLUMNS` columns.
    """
    from droopdesign.io.matfile import read_mat

    variables = read_mat(raw)
    mpc = variables.get("mpc")
    if not isinstance(mpc, dict):
        held = ", ".join(sorted(variables)) or "nothing"
        raise ConfigError("mpc", f"the .mat file holds no struct 'mpc' (it holds {held})")
    base = mpc.get("baseMVA")
    if not isinstance(base, float):
        raise ConfigError("mpc.baseMVA", "required number is missing")
    ppc: dict[str, Any] = {"version": str(mpc.get("version", "2")), "baseMVA": base}
    for name, cols in MIN_COLUMNS.items():
        v = mpc.get(name)
        if not (isinstance(v, np.ndarray) and v.ndim == 2 and v.shape[1] >= cols and len(v)):
            raise ConfigError(f"mpc.{name}", f"must be a matrix of at least {cols} columns")
        ppc[name] = np.array(v, dtype=float)
    if isinstance(mpc.get("gencost"), np.ndarray) and mpc["gencost"].ndim == 2:
        ppc["gencost"] = np.array(mpc["gencost"], dtype=float)
    ppc["bus"][:, 0] -= 1
    ppc["branch"][:, :2] -= 1
    ppc["gen"][:, 0] -= 1
    ppc["branch"][ppc["branch"][:, 8] == 0, 8] = 1
    return ppc


def _text(raw: bytes) -> str:
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise ConfigError(
            "", "not a MATPOWER case: neither a MATLAB 5 .mat file nor UTF-8 text"
        ) from None


def m_text(text: str) -> str:
    """The ``.m`` case `text` with blank lines and each line's outer white space removed
    (the parser's results are unchanged; its line-start search is then linear), after the
    checks of the module.

    Raises
    ------
    ConfigError
        The case lacks what the parser assumes, naming what is missing or repeated.
    """
    text = "\n".join(line.strip() for line in text.splitlines() if line.strip()) + "\n"
    if not text.strip():
        raise ConfigError("", "not a MATPOWER case: the file is empty")
    if _FUNCTION.search(text) is None:
        raise ConfigError("", "not a MATPOWER case: no 'function mpc = NAME' line")
    closes = {
        tok: [m.start() for m in re.finditer(re.escape(tok), text)] for tok in _CLOSE.values()
    }
    fields = list(itertools.islice(_FIELD.finditer(text), MAX_FIELDS + 1))
    if len(fields) > MAX_FIELDS:
        raise ConfigError("", f"not a MATPOWER case: more than {MAX_FIELDS} mpc fields")
    seen: set[str] = set()
    for k, m in enumerate(fields):
        name, tok = m.group(1), _CLOSE[m.group(2)]
        if name in seen:
            raise ConfigError(f"mpc.{name}", "is assigned twice")
        seen.add(name)
        limit = fields[k + 1].start() if k + 1 < len(fields) else len(text)
        j = bisect.bisect_left(closes[tok], m.end())
        if j == len(closes[tok]) or closes[tok][j] >= limit:
            raise ConfigError(
                f"mpc.{name}", f"its value is not closed by {tok!r} before the next field"
            )
        if name in MIN_COLUMNS:
            _check_matrix(name, text[m.end() : closes[tok][j]])
    for name in REQUIRED_FIELDS:
        if name not in seen:
            raise ConfigError(f"mpc.{name}", "required field is missing")
    return text


def _check_matrix(name: str, body: str) -> None:
    """Refuse a matrix whose rows (split as matpowercaseframes splits them) are not numbers,
    have different lengths, or fewer than `MIN_COLUMNS`."""
    width = None
    row = 0
    for line in body.splitlines():
        cells = line.split("%")[0].replace(";", "").split()
        if not cells:
            continue
        row += 1
        for c in cells:
            try:
                float(c.replace(",", "."))
            except ValueError:
                raise ConfigError(f"mpc.{name}", f"row {row}: {c[:40]!r} is not a number") from None
        if width is None:
            width = len(cells)
            if width < MIN_COLUMNS[name]:
                raise ConfigError(
                    f"mpc.{name}", f"has {width} columns; a case needs at least {MIN_COLUMNS[name]}"
                )
        elif len(cells) != width:
            raise ConfigError(
                f"mpc.{name}", f"row {row} has {len(cells)} values, the rows before it {width}"
            )
    if width is None:
        raise ConfigError(f"mpc.{name}", "is empty")
