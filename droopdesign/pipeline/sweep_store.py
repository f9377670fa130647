"""On-disk store of a sweep: one Parquet file per finished chunk and a JSON manifest.

Layout of an output folder::

    manifest.json                 # sweep definition and its hash, total points, chunk size
    chunks/chunk-000000.parquet   # points [0, chunk_size), then the next chunk, ...

Every file is written under a temporary name in its own folder and renamed into place
(`os.replace`, atomic on POSIX), so a chunk file either exists complete or not at all: a sweep
killed at any moment (SIGKILL included) loses at most the chunks in flight, and a restart with
the same definition skips every chunk whose file exists. Leftover temporaries are removed on
restart. A file's data is flushed to disk (fsync) before its rename, so after a power loss a
chunk file that survived is complete; a lost rename only means that chunk is computed again.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from droopdesign._files import atomic_path, write_atomic

MANIFEST = "manifest.json"
CHUNK_DIR = "chunks"
FORMAT = "droopdesign-sweep/1"
_CHUNK_RE = re.compile(r"^chunk-(\d{6,})\.parquet$")


def chunk_path(out: str | Path, index: int) -> Path:
    """Path of chunk `index`'s result file in the output folder `out`."""
    return Path(out) / CHUNK_DIR / f"chunk-{index:06d}.parquet"


def write_chunk(out: str | Path, index: int, table: Any) -> Path:
    """Write a chunk's results (a `pyarrow.Table`) atomically as Parquet.

    Parameters
    ----------
    out : str or Path
        Output folder of the sweep.
    index : int
        Chunk index.
    table : pyarrow.Table

    Returns
    -------
    Path
        The chunk file.
    """
    import pyarrow.parquet as pq

    path = chunk_path(out, index)
    with atomic_path(path) as tmp:
        pq.write_table(table, str(tmp), compression="snappy")
    return path


def finished_chunks(out: str | Path) -> set[int]:
    """Indices of the chunks whose result file exists (hence is complete)."""
    folder = Path(out) / CHUNK_DIR
    if not folder.is_dir():
        return set()
    done = set()
    for p in folder.iterdir():
        m = _CHUNK_RE.match(p.name)
        if m:
            done.add(int(m.group(1)))
    return done


def remove_temporaries(out: str | Path) -> int:
    """Delete temporaries left by a killed run; returns how many."""
    count = 0
    for folder in (Path(out), Path(out) / CHUNK_DIR):
        if folder.is_dir():
            for p in folder.iterdir():
                if p.name.startswith(".") and p.name.endswith(".tmp") and p.is_file():
                    p.unlink(missing_ok=True)
                    count += 1
    return count


def clear(out: str | Path, extra: Iterable[str] = ()) -> None:
    """Remove a sweep's own files from `out` (manifest, chunk files, temporaries, `extra`).

    Other files in the folder are left alone.
    """
    out = Path(out)
    remove_temporaries(out)
    for k in finished_chunks(out):
        chunk_path(out, k).unlink(missing_ok=True)
    for name in (MANIFEST, *extra):
        (out / name).unlink(missing_ok=True)


def read_manifest(out: str | Path) -> dict[str, Any] | None:
    """The manifest of `out` (None when there is none).

    Raises
    ------
    ValueError
        If the manifest exists but is not a droopdesign sweep manifest.
    """
    path = Path(out) / MANIFEST
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is not readable JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path} is not a {FORMAT} manifest")
    return data


def write_manifest(out: str | Path, manifest: dict[str, Any]) -> Path:
    """Write the manifest atomically."""
    text = json.dumps({"format": FORMAT, **manifest}, indent=2, allow_nan=False) + "\n"
    return write_atomic(Path(out) / MANIFEST, text)


def iter_chunks(out: str | Path, n_chunks: int, columns: list[str] | None = None) -> Iterator[Any]:
    """The finished chunks' tables (`pyarrow.Table`), in chunk order, with `columns` only."""
    import pyarrow.parquet as pq

    for k in range(n_chunks):
        path = chunk_path(out, k)
        if path.exists():
            yield pq.read_table(path, columns=columns)


def read_results(out: str | Path, n_chunks: int, columns: list[str] | None = None) -> Any:
    """All finished points as one `pyarrow.Table` (in point order), with `columns` only."""
    import pyarrow as pa

    tables = list(iter_chunks(out, n_chunks, columns))
    if not tables:
        raise FileNotFoundError(f"no chunk files in {Path(out) / CHUNK_DIR}")
    return pa.concat_tables(tables)
