"""A MATPOWER case file (``.m`` text or ``.mat`` MATLAB 5 binary) as a pandapower net.

The file is read once (a regular file of at most `MAX_CASE_BYTES`) and its kind told by its
content, not by its suffix (``.MAT`` and a ``.mat`` holding text read alike). Nothing in it is
evaluated: an ``.m`` case is parsed by matpowercaseframes' regular expressions (never by
MATLAB or Octave), a ``.mat`` file by `scipy.io.loadmat` (which builds arrays and never runs
MATLAB code). Before that, an ``.m`` case is checked here for what those parsers assume (a
``function mpc = NAME`` line, each of ``mpc.baseMVA``, ``mpc.bus``, ``mpc.gen``,
``mpc.branch`` assigned once, every value closed, at most `MAX_FIELDS` fields) and its blank
lines and each line's outer white space removed, so that a malformed case is one line naming
what is missing and a hostile one cannot make the parser's searches quadratic. pandapower's
`from_mpc` converts a private temporary copy named by the content's kind.
"""

from __future__ import annotations

import bisect
import re
import tempfile
import warnings
from pathlib import Path
from typing import Any

from droopdesign.errors import ConfigError

#: Largest case file read (bytes); the 70,000-bus ACTIVSg70k case is about 30 MB.
MAX_CASE_BYTES = 64 * 1024 * 1024
#: Most ``mpc.<field>`` assignments an ``.m`` case may hold (a case has about 15).
MAX_FIELDS = 100
#: The fields every case needs.
REQUIRED_FIELDS = ("baseMVA", "bus", "gen", "branch")

_FUNCTION = re.compile(r"function\s*mpc\s*=\s*\S[^\n]*\n")
_FIELD = re.compile(r"^mpc\.([^\s=]*)[ \t]*=[ \t]*(\[|\{)?", re.MULTILINE)
#: What closes a field's value, by its opening bracket (none: a scalar or string).
_CLOSE = {"[": "];", "{": "};", None: ";"}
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
    from pandapower.converter.matpower import from_mpc  # missing: the install hint, first

    from droopdesign.io import check_file

    check_file(source, what="MATPOWER case", limit=MAX_CASE_BYTES)
    raw = Path(source).read_bytes()
    if raw.startswith(MAT73_HEADER):
        raise ConfigError(
            "", "a MATLAB 7.3 (HDF5) .mat file cannot be read; save the case with -v7"
        )
    suffix = ".mat" if raw.startswith(MAT5_HEADER) else ".m"
    if suffix == ".m":
        raw = m_text(_text(raw)).encode("utf-8")

    with tempfile.TemporaryDirectory(prefix="droopdesign-case-") as tmp:
        copy = Path(tmp) / f"case{suffix}"
        copy.write_bytes(raw)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return from_mpc(str(copy))
        except ImportError:
            raise
        except Exception as exc:  # noqa: BLE001 - the converter raises anything on a bad file
            raise ConfigError(
                "", f"not a MATPOWER case pandapower can convert: {type(exc).__name__}: {exc}"
            ) from None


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
    seen: set[str] = set()
    for count, m in enumerate(_FIELD.finditer(text), start=1):
        name, tok = m.group(1), _CLOSE[m.group(2)]
        if count > MAX_FIELDS:
            raise ConfigError("", f"not a MATPOWER case: more than {MAX_FIELDS} mpc fields")
        if name in seen:
            raise ConfigError(f"mpc.{name}", "is assigned twice")
        seen.add(name)
        if bisect.bisect_left(closes[tok], m.end()) == len(closes[tok]):
            raise ConfigError(f"mpc.{name}", f"its value is not closed by {tok!r}")
    for name in REQUIRED_FIELDS:
        if name not in seen:
            raise ConfigError(f"mpc.{name}", "required field is missing")
    return text
