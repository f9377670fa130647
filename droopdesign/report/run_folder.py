"""One run per results folder: a lock, ``run.json`` with a run id, and the ``PARTIAL`` marker.

A command (analyze, simulate, design, sweep) that writes into a folder first takes the
folder's lock (`folder_lock`: ``.droopdesign.lock``, held with ``flock`` for the whole run, so
a second run into the same folder exits 2 naming the holder; a lock whose process has ended
is released by the kernel and taken over). analyze, simulate and design then clear what a
previous run there owned (only the files its ``run.json`` lists, and the sub-folders that
held nothing else), then write ``PARTIAL`` and a ``run.json`` with a fresh run id and
``"status": "running"``. When it has written every result it records each file's SHA-256 in
``run.json`` (``"status": "complete"``) and removes ``PARTIAL``; an interrupted run leaves
``PARTIAL`` and ``"status": "interrupted"``. The report embeds a file of a folder with a
``run.json`` only when the run is complete and lists that file with that content, so files of
two runs mixed in one folder, or a partial run, are never reported as one finished run; a
``run.json`` that cannot be read is said to be so (`run_record`). Other files the folder holds
(an optuna journal, a sweep beside it, a user's files and folders, sub-folders of other runs)
are left alone.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import shlex
import socket
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from droopdesign import __version__
from droopdesign._files import write_atomic
from droopdesign._interrupt import raise_if_interrupted
from droopdesign.errors import InputError

#: The run record of a folder, and the marker of a run that has not finished.
RUN_FILE = "run.json"
PARTIAL = "PARTIAL"
#: The lock file of a run folder.
LOCK_FILE = ".droopdesign.lock"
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
    """The folder's ``run.json`` as a dict, or None when it has none or it is unreadable
    (its fields unchecked: `run_record` checks them)."""
    return _load_run(folder)[0]


def _load_run(folder: Path) -> tuple[dict | None, str]:
    p = Path(folder) / RUN_FILE
    if not (p.exists() or p.is_symlink()):
        return None, ""
    if p.is_symlink() or not p.is_file():
        return None, "a link or not a regular file"
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        return None, f"not readable ({exc.strerror or exc})"
    except UnicodeDecodeError:
        return None, "not UTF-8 text"
    except json.JSONDecodeError as exc:
        return None, f"not valid JSON ({exc.msg}, line {exc.lineno})"
    if not isinstance(data, dict):
        return None, f"not a JSON object (a {type(data).__name__})"
    return data, ""


def run_record(folder: Path) -> tuple[dict | None, str]:
    """The folder's ``run.json`` and what is wrong with it: (None, "") when there is none,
    (None, why) when it cannot be read or is not a droopdesign run record (a known status,
    a run id, a command, a table of files and digests), (record, "") otherwise."""
    data, why = _load_run(folder)
    if data is None:
        return None, why
    status, files = data.get("status"), data.get("files")
    if status not in (RUNNING, COMPLETE, INTERRUPTED):
        return None, f"status {status!r} is not one of {RUNNING}, {COMPLETE}, {INTERRUPTED}"
    if not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
        return None, "its files are not a table of file names and SHA-256 digests"
    if not isinstance(data.get("run_id"), str) or not isinstance(data.get("command"), str):
        return None, "it has no run_id or command"
    return data, ""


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
    """Remove what an earlier run in `folder` owned: the files its ``run.json`` lists, then
    each sub-folder that held them once it is empty, ``run.json`` and ``PARTIAL``. Nothing
    else is touched (a folder that also holds other files stays); links are removed, never
    followed. `command` is the new run's (every command clears the same way)."""
    old = read_run(folder) or {}
    files = old.get("files") if isinstance(old.get("files"), dict) else {}
    emptied: set[Path] = set()
    for rel in files:
        p = _inside(folder, str(rel))
        if p is not None and (p.is_symlink() or p.is_file()):
            p.unlink(missing_ok=True)
            emptied.update(q for q in p.parents if q != folder and folder in q.parents)
    for d in sorted(emptied, key=lambda q: len(q.parts), reverse=True):
        if d.is_dir() and not d.is_symlink() and not any(d.iterdir()):
            d.rmdir()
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
    """Hold `folder_lock`, `start_run`, yield the `RunFolder`; on an interrupt mark it
    interrupted and re-raise. The caller ends it with `finish_run`.

    Raises
    ------
    InputError
        Another run holds the folder (`folder_lock`).
    """
    with folder_lock(out, command):
        run = start_run(out, command)
        try:
            yield run
        except KeyboardInterrupt:
            mark_interrupted(run)
            raise


def _holder(path: Path) -> str:
    """The holder a lock file records, in words."""
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        info = None
    if not isinstance(info, dict):
        return "a droopdesign run (its lock file does not say which)"
    cmd = "".join(ch if ch.isprintable() else "?" for ch in str(info.get("command", "?")))[:300]
    return (
        f"pid {info.get('pid', '?')} on {info.get('host', '?')}, {cmd!r}, "
        f"started {info.get('started_utc', '?')}"
    )


@contextmanager
def folder_lock(out: str | Path, command: str) -> Iterator[Path]:
    """Hold the lock of the run folder `out` (created if missing) while the block runs.

    The lock is ``out/.droopdesign.lock``, held with ``flock``: the kernel releases it when
    its process ends, however it ends, so a lock file left by a killed run is taken over (a
    warning names its old holder). The file records the holder (pid, host, command line,
    start time) for the message of a second run. Folders it had to create are removed again
    when the run left them empty (a run refused before writing anything).

    Raises
    ------
    InputError
        Another live process holds the lock (exit 2, naming it).
    """
    folder = Path(out)
    made = [p for p in (folder, *folder.parents) if not p.exists()]  # removed again if empty
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_FILE
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise InputError(
                f"--out {folder}",
                f"another run is writing into this folder: {_holder(path)}; wait for it to "
                "end or choose another --out",
            ) from None
        try:  # the file may have been removed by its holder between our open and flock
            same = os.stat(path, follow_symlinks=False).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        if os.fstat(fd).st_size > 0:
            logging.getLogger(__name__).warning(
                "took over the lock of %s: %s (that process has ended)", folder, _holder(path)
            )
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": shlex.join(["droopdesign", *sys.argv[1:]]) if sys.argv else command,
            "started_utc": _now(),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode("utf-8"), 0)
        yield path
    finally:
        path.unlink(missing_ok=True)
        os.close(fd)
        for d in made:  # a run refused before it wrote anything leaves no folder behind
            try:
                d.rmdir()
            except OSError:
                break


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
    where = rel if rel != "." else "RUN_DIR"
    own, problem = run_record(folder)
    shown = f"{where}/{RUN_FILE}"
    if own is None and not problem and rel != ".":  # a design's validate_* beside its run.json
        problem, shown = run_record(folder.parent)[1], f"{RUN_FILE} above {where}"
    if problem:
        return f"{shown}: {problem}; the files it governs cannot be verified and are not reported"
    run, prefix = owning_run(folder)
    if run is None:
        return ""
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
