"""Provenance of a result: which config file (with its hash and text) and which version made it."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any


def config_record(source: str | Path, text: str | None = None) -> dict[str, Any]:
    """The ``config`` entry of a result file: the config's path, SHA-256 and text.

    Parameters
    ----------
    source : str or Path
        The config file the run was made from (``Config.source``).
    text : str, optional
        The text the config was parsed from (``Config.source_text``: a string or standard
        input); when given it is recorded and hashed (as UTF-8) instead of re-reading `source`.

    Returns
    -------
    dict
        ``path`` (as given), ``sha256`` (hex digest of the file's bytes) and ``text`` (the file
        decoded as UTF-8). When the file cannot be read (a config parsed from a string, or a
        file removed since) ``sha256`` and ``text`` are None and ``note`` says why.
    """
    path = str(source)
    if text is not None:
        raw = text.encode("utf-8")
        return {"path": path, "sha256": hashlib.sha256(raw).hexdigest(), "text": text}
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        return {
            "path": path,
            "sha256": None,
            "text": None,
            "note": f"config file not readable when the result was written: {exc.strerror or exc}",
        }
    return {
        "path": path,
        "sha256": hashlib.sha256(raw).hexdigest(),
        "text": raw.decode("utf-8", errors="replace"),
    }
