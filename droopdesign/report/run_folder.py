"""One run per results folder: ``run.json`` with a run id, and the ``PARTIAL`` marker.

A command (analyze, simulate, design) that writes into a folder first clears what a previous
run there owned (the files its ``run.json`` lists, and the folders of `OWNED_DIRS`), then
writes ``PARTIAL`` and a ``run.json`` with a fresh run id and ``"status": "running"``. When it
has written every result it records each file's SHA-256 in ``run.json`` (``"status":
"complete"``) and removes ``PARTIAL``; an interrupted run leaves ``PARTIAL`` and ``"status":
"interrupted"``. The report embeds a file of a folder with a ``run.json`` only when the run is
complete and lists that file with that content, so files of two runs mixed in one folder, or a
partial run, are never reported as one finished run. Other files the folder holds (an optuna
journal, a sweep beside it, sub-folders of other runs) are left alone.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from droopdesign import __version__
from droopdesign._files import write_atomic
from droopdesign._interrupt import raise_if_interrupted

#: The run record of a folder, and the marker of a run that has not finished.
RUN_FILE = "run.json"
PARTIAL = "PARTIAL"
#: Sub-folders a command owns outright (cleared before it runs), by command.
OWNED_DIRS: Mapping[str, tuple[str, ...]] = MappingProxyType({"design": ("validate_*",)})
#: Run statuses.
RUNNING, COMPLETE, INTERRUPTED = "running", "complete", "interrupted"


@dataclass(frozen=True)
class RunFolder:
    """A results folder a run writes into.

    Attributes
    ----------
    path : Path
    run_id : str
        A fresh uuid4 (hex).
    command : str
    started_utc : str
        ISO 8601 time the run started (UTC).
    """

    path: Path
    run_id: str
    command: str
    started_utc: str

    def record(self, status: str, files: dict[str, str] | None = None) -> dict:
        """The ``run.json`` content for `status` and `files` (relative path → SHA-256)."""
        rec = {
            "run_id": self.run_id,
            "command": self.command,
            "status": status,
            "started_utc": self.started_utc,
            "droopdesign": __version__,
            "droopdesign_version": __version__,
        }
        if status == COMPLETE:
            rec["finished_utc"] = _now()
        rec["files"] = dict(sorted((files or {}).items()))
        return rec


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def read_run(folder: Path) -> dict | None:
    """The folder's ``run.json`` as a dict, or None when it has none or it is unreadable."""
    p = Path(folder) / RUN_FILE
    if p.is_symlink() or not p.is_file():
        return None
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


def _inside(folder: Path, rel: str) -> Path | None:
    """`folder / rel` when it names a path inside `folder` (no ``..``, not absolute, no linked
    folder on the way that leads out of it); None otherwise."""
    p = Path(rel)
    if p.is_absolute() or ".." in p.parts or not p.parts:
        return None
    target = folder / p
    try:  # a linked folder on the way must not lead outside
        inside = target.parent.resolve().is_relative_to(folder.resolve())
    except OSError:
        return None
    return target if inside else None


def clear_previous(folder: Path, command: str) -> None:
    """Remove what an earlier run in `folder` owned: the files its ``run.json`` lists, the
    folders of `OWNED_DIRS` for `command`, ``run.json`` and ``PARTIAL``. Links are removed,
    never followed."""
    old = read_run(folder) or {}
    files = old.get("files") if isinstance(old.get("files"), dict) else {}
    for rel in files:
        p = _inside(folder, str(rel))
        if p is not None and (p.is_symlink() or p.is_file()):
            p.unlink(missing_ok=True)
    for pattern in OWNED_DIRS.get(command, ()):
        for d in folder.glob(pattern):
            if d.is_symlink() or not d.is_dir():
                d.unlink(missing_ok=True)
            else:
                shutil.rmtree(d)
    for name in (RUN_FILE, PARTIAL):
        (folder / name).unlink(missing_ok=True)


def start_run(out: str | Path, command: str) -> RunFolder:
    """Prepare `out` for a new run of `command`: clear the previous run's files, write
    ``PARTIAL`` and a ``run.json`` with a new run id (status ``running``)."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    clear_previous(folder, command)
    run = RunFolder(folder, uuid.uuid4().hex, command, _now())
    write_atomic(folder / PARTIAL, f"run {run.run_id} of {command} has not finished\n")
    write_atomic(folder / RUN_FILE, json.dumps(run.record(RUNNING), indent=2) + "\n")
    return run


def file_digest(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def finish_run(run: RunFolder, paths: list[Path]) -> Path:
    """Record the run's files (`paths`, inside its folder) with their SHA-256 as complete and
    remove ``PARTIAL``; returns the ``run.json`` path.

    Raises
    ------
    KeyboardInterrupt
        When an interrupt arrived during the run (it is then not marked complete).
    """
    raise_if_interrupted()
    root = run.path.resolve()
    files = {}
    for p in paths:
        rel = Path(p).resolve().relative_to(root).as_posix()
        files[rel] = file_digest(Path(p))
    target = write_atomic(run.path / RUN_FILE, json.dumps(run.record(COMPLETE, files), indent=2))
    (run.path / PARTIAL).unlink(missing_ok=True)
    return target


def mark_interrupted(run: RunFolder) -> None:
    """Record an interrupted run (``PARTIAL`` stays); never raises on a write error."""
    try:
        write_atomic(run.path / RUN_FILE, json.dumps(run.record(INTERRUPTED), indent=2) + "\n")
    except OSError:
        pass


@contextmanager
def run_in(out: str | Path, command: str) -> Iterator[RunFolder]:
    """`start_run`, yield the `RunFolder`; on an interrupt mark it interrupted and re-raise.
    The caller ends it with `finish_run`."""
    run = start_run(out, command)
    try:
        yield run
    except KeyboardInterrupt:
        mark_interrupted(run)
        raise


#: The first eight bytes of every PNG file.
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def is_image(path: Path) -> bool:
    """Whether `path` is a regular file (not a link) holding a PNG image that decodes."""
    path = Path(path)
    if path.is_symlink() or not path.is_file():
        return False
    try:
        with open(path, "rb") as f:
            if f.read(8) != PNG_SIGNATURE:
                return False
        from PIL import Image  # matplotlib's own dependency

        with Image.open(path) as im:
            im.verify()
        with Image.open(path) as im:
            im.load()
    except Exception:  # noqa: BLE001 - anything that does not decode is not an image
        return False
    return True


def owning_run(folder: Path) -> tuple[dict | None, str]:
    """The ``run.json`` that governs `folder` and the prefix of its files' keys there: the
    folder's own, else its parent's when that lists files under this folder (a design's
    ``validate_*``); (None, "") for a folder no run recorded (an older run, a sweep)."""
    folder = Path(folder)
    own = read_run(folder)
    if own is not None:
        return own, ""
    parent = read_run(folder.parent)
    prefix = f"{folder.name}/"
    files = parent.get("files") if parent is not None else None
    if isinstance(files, dict) and any(str(k).startswith(prefix) for k in files):
        return parent, prefix
    return None, ""


def check_run_files(folder: Path, files: list[Path], rel: str) -> str:
    """Check the result files of `folder` against the run that governs it (`owning_run`).

    Returns
    -------
    str
        "" when the files may be reported (all listed with their content, or no run
        recorded); else why the folder's run is not reported (it did not finish).

    Raises
    ------
    InputError
        A file that the recorded run did not write, or that changed since: files of two
        runs in one folder.
    """
    from droopdesign.errors import InputError

    run, prefix = owning_run(folder)
    if run is None:
        return ""
    where = rel if rel != "." else "RUN_DIR"
    if run.get("status") != COMPLETE or (folder / PARTIAL).exists():
        return (
            f"{where}: the {run.get('command', '?')} run {run.get('run_id', '?')} did not finish "
            f"(status {run.get('status', '?')}); its files are not reported"
        )
    listed = run.get("files") if isinstance(run.get("files"), dict) else {}
    for f in files:
        digest = listed.get(prefix + f.name)
        if digest is None or digest != file_digest(f):
            what = "changed since" if digest is not None else "not written by"
            raise InputError(
                f"{where}/{f.name}",
                f"{what} the {run.get('command', '?')} run {run.get('run_id', '?')} recorded "
                "in run.json: files of two runs are mixed in this folder (rerun into an empty "
                "folder)",
            )
    return ""
