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

Resume (`open_store`): a folder whose manifest has the plan's definition hash resumes, the
chunks with a file skipped; another sweep there is refused unless restarted.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from droopdesign import __version__
from droopdesign._files import atomic_path, write_atomic
from droopdesign.config import Config
from droopdesign.errors import InputError
from droopdesign.pipeline.sweep.columns import REPORT_FILES
from droopdesign.pipeline.sweep.plan import SweepPlan, plan_sweep

MANIFEST = "manifest.json"
CHUNK_DIR = "chunks"
FORMAT = "droopdesign-sweep/1"
_CHUNK_RE = re.compile(r"^chunk-(\d{6,})\.parquet$")


def chunk_path(out: str | Path, index: int) -> Path:
    """Path of chunk `index`'s result file in the output folder `out`."""
    return Path(out) / CHUNK_DIR / f"chunk-{index:06d}.parquet"


def arrow_column(values: Any) -> Any:
    """A chunk column as a `pyarrow.Array`, made from its numpy buffers.

    ``pa.array`` of a numpy array or a list imports pandas to look for its types (0.3–0.5 s
    of CPU, once in every pool worker); a float64, int64 or bool array is wrapped without a
    copy of its values (bool packed to bits), an array of Python strings encoded as UTF-8 with
    its offsets. Any other value (already a `pyarrow.Array`) is returned as it is.
    """
    import numpy as np
    import pyarrow as pa

    if not isinstance(values, np.ndarray):
        return values
    a = np.ascontiguousarray(values)
    if a.dtype == object:
        return _string_column(a.tolist())
    if a.dtype == bool:
        bits = np.packbits(a, bitorder="little")
        return pa.Array.from_buffers(pa.bool_(), a.size, [None, pa.py_buffer(bits)])
    kind = {np.dtype(np.float64): pa.float64(), np.dtype(np.int64): pa.int64()}.get(a.dtype)
    if kind is None:
        return pa.array(a)
    return pa.Array.from_buffers(kind, a.size, [None, pa.py_buffer(a)])


def _string_column(values: list[Any]) -> Any:
    """A `pyarrow` string array of `values` (a column of a few distinct texts, as status and
    message are): each distinct text encoded once, the bytes gathered by numpy."""
    import numpy as np
    import pyarrow as pa

    index = {v: k for k, v in enumerate(dict.fromkeys(values))}
    texts = [str(v).encode("utf-8") for v in index]
    if len(texts) == 1:  # one text in every row (a chunk whose points are all "ok"): repeated
        size = len(texts[0])
        offsets = np.arange(len(values) + 1, dtype=np.int64) * size
        bufs = [None, pa.py_buffer(offsets), pa.py_buffer(texts[0] * len(values))]
        return pa.Array.from_buffers(pa.large_string(), len(values), bufs).cast(pa.string())
    sizes = np.array([len(t) for t in texts], np.int64)
    codes = np.fromiter(map(index.__getitem__, values), np.int64, len(values))
    lengths = sizes[codes]
    offsets = np.zeros(len(values) + 1, np.int64)
    np.cumsum(lengths, out=offsets[1:])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    gather = np.repeat(starts[codes] - offsets[:-1], lengths) + np.arange(offsets[-1])
    data = np.frombuffer(b"".join(texts), np.uint8)[gather].tobytes()
    bufs = [None, pa.py_buffer(offsets), pa.py_buffer(data)]
    return pa.Array.from_buffers(pa.large_string(), len(values), bufs).cast(pa.string())


def arrow_table(columns: dict[str, Any]) -> Any:
    """A chunk's `pyarrow.Table` of named columns (numpy arrays or `pyarrow.Array`s), in
    order, built by `arrow_column`."""
    import pyarrow as pa

    names = list(columns)
    return pa.Table.from_arrays([arrow_column(columns[n]) for n in names], names=names)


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
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = chunk_path(out, index)
    # dictionary encoding only for the text columns (status, message: a few distinct values);
    # on the float columns it finds nothing to share and was half of the write's time
    text = [f.name for f in table.schema if pa.types.is_string(f.type)]
    with atomic_path(path) as tmp:
        pq.write_table(table, str(tmp), compression="snappy", use_dictionary=text)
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


def _is_own_temporary(name: str) -> bool:
    """Whether `name` is the temporary of an atomic write of a sweep's own file
    (``.<file>.<random>.tmp``, `droopdesign._files`): a chunk, the manifest or a report file;
    any other file, a user's ``.notes.tmp`` too, is not the sweep's."""
    m = re.fullmatch(r"\.(.+)\.[A-Za-z0-9_]+\.tmp", name)
    return m is not None and (
        m.group(1) in (MANIFEST, *REPORT_FILES) or _CHUNK_RE.match(m.group(1)) is not None
    )


def remove_temporaries(out: str | Path) -> int:
    """Delete the temporaries of the sweep's own files left by a killed run; returns how
    many."""
    count = 0
    for folder in (Path(out), Path(out) / CHUNK_DIR):
        if folder.is_dir() and not folder.is_symlink():
            for p in folder.iterdir():
                if _is_own_temporary(p.name) and p.is_file() and not p.is_symlink():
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


# -- a plan's sweep in a folder ----------------------------------------------------------------


def plan_manifest(plan: SweepPlan, complete: bool = False) -> dict[str, Any]:
    """The manifest of `plan`'s sweep (`complete`: every chunk file written)."""
    return {
        "droopdesign_version": __version__,
        "definition_hash": plan.digest,
        "total_points": plan.total,
        "chunk_size": plan.chunk_size,
        "n_chunks": plan.n_chunks,
        "n_modes": plan.n_modes,
        "config": plan.config.source,
        "system": plan.config.system.name,
        "axes": [
            {"name": a.name, "param": a.param, "target": a.target, "unit": a.unit}
            for a in plan.file_axes
        ],
        "enumeration": [a.name for a in plan.axes],
        "simulate": plan.scenario is not None,
        "columns": list(plan.columns),
        "complete": complete,
        "definition": plan.definition,
    }


def _existing_manifest(plan: SweepPlan, out: Path, restart: bool) -> dict[str, Any] | None:
    """The manifest of the sweep in `out` to resume (None: start anew; cleared if `restart`)."""
    src = plan.config.source
    try:
        old = read_manifest(out)
    except ValueError as exc:
        if not restart:
            raise InputError(
                "sweep", f"{exc}; use --restart to start a new sweep there, or another --out", src
            ) from None
        old = None
    if restart:
        clear(out, REPORT_FILES)
        return None
    if old is None and finished_chunks(out):
        raise InputError(
            "sweep",
            f"{out} holds chunk files but no manifest; use --restart to discard them, "
            "or another --out",
            src,
        )
    return old


def open_store(
    plan: SweepPlan, out: str | Path, *, restart: bool = False, chunk_size_given: bool = False
) -> tuple[SweepPlan, set[int]]:
    """Prepare the output folder: a new manifest, or the existing sweep to resume.

    Returns the plan (with the existing sweep's chunk size when resuming and none was given)
    and the finished chunks.

    Raises
    ------
    InputError
        When the folder holds another sweep (changed definition or chunk size, unreadable
        manifest), unless `restart`.
    """
    out = Path(out)
    src = plan.config.source
    old = _existing_manifest(plan, out, restart)
    if old is None:
        write_manifest(out, plan_manifest(plan))
        return plan, set()
    if old.get("definition_hash") != plan.digest:
        raise InputError(
            "sweep",
            f"the sweep definition differs from the one in {out} (hash "
            f"{str(old.get('definition_hash'))[:12]} there, {plan.digest[:12]} now); use "
            "--restart to discard its results, or another --out",
            src,
        )
    old_size = int(old.get("chunk_size", 0))
    if old_size != plan.chunk_size:
        if chunk_size_given:
            raise InputError(
                "--chunk-size",
                f"{plan.chunk_size} differs from the chunk size {old_size} of the sweep in "
                f"{out}; leave it out to resume, or use --restart",
                src,
            )
        plan = replace(plan, chunk_size=old_size)
    remove_temporaries(out)
    done = {k for k in finished_chunks(out) if k < plan.n_chunks}
    return plan, done - set(damaged_chunks(out, done))


def damaged_chunks(out: str | Path, chunks: set[int]) -> list[int]:
    """The chunks of `chunks` whose file is not a readable Parquet table (truncated or damaged
    after it was written: the writer itself is atomic); their files are removed, so a resume
    computes them again."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    bad = []
    for k in sorted(chunks):
        path = chunk_path(out, k)
        try:
            pq.ParquetFile(path).metadata  # noqa: B018 - reads the footer, which a cut file lacks
        except (OSError, pa.ArrowInvalid):
            path.unlink(missing_ok=True)
            bad.append(k)
    return bad


def load_results(plan: SweepPlan, out: str | Path, columns: list[str] | None = None) -> Any:
    """The sweep's finished points as one `pyarrow.Table` (point order), `columns` only."""
    return read_results(out, plan.n_chunks, columns)


def read_plan(config: Config, out: str | Path) -> SweepPlan:
    """The plan of the sweep stored in `out` (its chunk size), for the config that made it.

    Raises
    ------
    InputError
        If `out` holds no sweep or another sweep.
    """
    plan = plan_sweep(config)
    try:
        old = read_manifest(out)
    except ValueError as exc:
        raise InputError("sweep", str(exc), config.source) from None
    if old is None or old.get("definition_hash") != plan.digest:
        raise InputError("sweep", f"{out} holds no results of this sweep", config.source)
    return replace(plan, chunk_size=int(old["chunk_size"]))
