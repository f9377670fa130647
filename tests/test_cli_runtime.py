"""The CLI at run time, through real subprocesses: exit codes (3 on a fail), interrupts
(SIGINT/SIGTERM: exit 130, one line, nothing that looks finished), time limits, the optuna
journal after a SIGKILL, one run per folder, what `report` embeds, and the output options."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from clirun import run_cli

ROOT = Path(__file__).resolve().parents[1]
CASE1 = (ROOT / "configs" / "paper_case1.toml").read_text()
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


def start_cli(*args: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "droopdesign", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        env=ENV,
    )


def _optuna_case(tmp_path: Path, trials: int, extra: str = "") -> Path:
    """Case I designed by optuna (fast trials), validated by the phasor model only."""
    text = CASE1.replace('method = "ipopt"', f'method = "optuna"\ntrials = {trials}{extra}')
    text = re.sub(r"^validate = \[.*\]", 'validate = ["phasor"]', text, flags=re.MULTILINE)
    path = tmp_path / "optuna_case.toml"
    path.write_text(text)
    return path


def _long_case(tmp_path: Path) -> Path:
    """Case I's EMT run (low-pass) over 300 s: within every bound of a run (about 1.4e6
    solver steps of the 2e6, 30,001 rows), so it runs for many seconds."""
    text = CASE1.replace('measurement = "epll"', 'measurement = "lowpass"')
    text = text.replace("t_end_s = 1.0", "t_end_s = 300.0").replace("dt_s = 0.0001", "dt_s = 0.01")
    path = tmp_path / "long.toml"
    path.write_text(text)
    return path


def _cpu_s(pid: int) -> tuple[str, float]:
    """The state letter and CPU seconds (user + system, all threads) of process `pid`, read
    from /proc (a zombie keeps both until it is reaped)."""
    data = Path(f"/proc/{pid}/stat").read_text()
    fields = data.rsplit(")", 1)[1].split()
    return fields[0], (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _interrupt(proc: subprocess.Popen, sig: int, wait_for: Path | None, delay: float) -> float:
    """Send `sig` `delay` s after `wait_for` exists (or after start); the CPU seconds the
    process spent from the signal to its end.

    CPU time, not wall time: on a loaded machine the process waits for a core, but what it
    does after the signal (stop the solver, write run.json) costs the same; a process that
    sleeps instead of ending is caught by the generous wall-time guard of the wait.
    """
    t_end = time.monotonic() + 300
    while wait_for is not None and not wait_for.exists() and time.monotonic() < t_end:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    time.sleep(delay)
    state, before = _cpu_s(proc.pid)
    assert state != "Z", "the command ended before the signal"
    proc.send_signal(sig)
    t_guard, after = time.monotonic() + 60, before
    while state != "Z":  # not reaped yet: /proc still holds its times
        assert time.monotonic() < t_guard, "the command did not end within 60 s of the signal"
        time.sleep(0.01)
        state, after = _cpu_s(proc.pid)
    proc.wait(timeout=30)
    return after - before


# --- exit codes ----------------------------------------------------------------------------


def test_simulate_fail_verdict_exits_3(tmp_path):
    # the paper's case I with its E-PLLs in EMT is unstable (README): a fail verdict
    r = run_cli(
        "simulate", str(ROOT / "configs/paper_case1.toml"), "-q", "--out", "o", cwd=tmp_path
    )
    assert r.returncode == 3, r.stderr
    assert r.stdout.splitlines() == ["simulate: FAIL; wrote 3 files to o/"]  # csv, json, png
    assert r.stderr == ""
    assert json.loads((tmp_path / "o" / "verdict.json").read_text())["verdict"] == "fail"


def test_readme_has_one_exit_code_table():
    readme = (ROOT / "README.md").read_text()
    assert readme.count("## Exit codes") == 1
    table = readme.split("## Exit codes", 1)[1].split("\n## ", 1)[0]
    for code in ("0", "1", "2", "3", "130"):
        assert f"| {code} |" in table, code


# --- interrupts ----------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupted_design_exits_130_with_one_line(tmp_path, sig):
    out = tmp_path / "out"
    proc = start_cli(
        "design", str(ROOT / "configs/paper_case1.toml"), "--out", str(out), cwd=tmp_path
    )
    cpu = _interrupt(proc, sig, out / "PARTIAL", 1.0)
    stdout, stderr = proc.communicate()
    assert proc.returncode == 130, stderr
    assert stderr.splitlines() == ["droopdesign: interrupted"]
    assert cpu < 2.0
    assert not (out / "design.json").exists()
    assert (out / "PARTIAL").exists()
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"
    r = run_cli("report", str(out), cwd=tmp_path)  # nothing of it is reported as a result
    assert r.returncode == 2 and "no run results found" in r.stderr


@pytest.mark.slow
def test_interrupted_simulate_is_not_a_failed_run(tmp_path):
    out = tmp_path / "out"
    proc = start_cli("simulate", str(_long_case(tmp_path)), "--out", str(out), cwd=tmp_path)
    cpu = _interrupt(proc, signal.SIGINT, None, 3.0)
    stdout, stderr = proc.communicate()
    assert proc.returncode == 130, stderr
    assert stderr.splitlines() == ["droopdesign: interrupted"]
    assert cpu < 2.0
    assert not (out / "verdict.json").exists()


@pytest.mark.slow
def test_sigterm_stops_a_sweep_and_keeps_its_chunks(tmp_path):
    out = tmp_path / "sweep"
    cfg = str(ROOT / "configs/paper_case1_sweep.toml")
    proc = start_cli("sweep", cfg, "--workers", "2", "--out", str(out), cwd=tmp_path)
    cpu = _interrupt(proc, signal.SIGTERM, out / "chunks" / "chunk-000000.parquet", 0.5)
    stdout, stderr = proc.communicate()
    assert proc.returncode == 130, stderr
    assert len(stderr.splitlines()) == 1 and "finished chunks are kept" in stderr
    assert cpu < 3.0
    assert list((out / "chunks").glob("chunk-*.parquet"))


@pytest.mark.slow
def test_optuna_run_killed_by_sigkill_resumes(tmp_path):
    cfg = _optuna_case(tmp_path, 4000)
    out = tmp_path / "out"
    proc = start_cli("design", str(cfg), "--out", str(out), cwd=tmp_path)
    journal = out / "optuna.journal"
    t_end = time.monotonic() + 60
    while (not journal.exists() or journal.stat().st_size < 50_000) and time.monotonic() < t_end:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    import optuna

    def study() -> optuna.Study:
        backend = optuna.storages.journal.JournalFileBackend(str(journal))
        storage = optuna.storages.JournalStorage(backend)
        (summary,) = optuna.get_all_study_summaries(storage)
        return optuna.load_study(study_name=summary.study_name, storage=storage)

    lock = Path(str(journal) + ".lock")
    lock.unlink(missing_ok=True)  # (set again below: this process's optuna would wait on it)
    orphan = study().ask().number  # a trial left RUNNING by a process that has ended
    # what a kill inside a journal write leaves: optuna's lock, here 20 s old
    os.symlink(journal, lock)
    old = time.time() - 20
    os.utime(lock, (old, old), follow_symlinks=False)
    cfg.write_text(cfg.read_text().replace("trials = 4000", "trials = 120"))
    log = tmp_path / "resume.log"
    r = run_cli("design", str(cfg), "--out", str(out), "--log-file", str(log), cwd=tmp_path)
    assert r.returncode in (0, 3), r.stderr
    # the stale lock was removed at once (not waited out: optuna's own grace period is 30 s)
    assert "removed the stale journal lock" in log.read_text()
    assert not lock.exists()
    assert json.loads((out / "run.json").read_text())["status"] == "complete"
    trials = study().trials
    assert trials[orphan].state == optuna.trial.TrialState.FAIL
    assert optuna.trial.TrialState.RUNNING not in {t.state for t in trials}


def test_storage_that_is_a_folder_names_design_storage(tmp_path):
    (tmp_path / "adir").mkdir()
    cfg = _optuna_case(tmp_path, 8, f'\nstorage = "{(tmp_path / "adir").as_posix()}"')
    r = run_cli("design", str(cfg), "--out", "o", cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "design.storage" in lines[0] and "--out" not in lines[0]


# --- one run per folder --------------------------------------------------------------------


@pytest.mark.slow
def test_rerun_clears_what_the_previous_run_owned(tmp_path):
    cfg = _optuna_case(tmp_path, 16)
    out = tmp_path / "out"
    mine = out / "validate_measurements"  # a user's folder named like a design's: never touched
    mine.mkdir(parents=True)
    (mine / "notes.txt").write_text("mine")
    r = run_cli("design", str(cfg), "--out", str(out), cwd=tmp_path)
    assert r.returncode in (0, 3), r.stderr
    assert (mine / "notes.txt").read_text() == "mine"
    first = json.loads((out / "run.json").read_text())
    assert first["status"] == "complete" and first["command"] == "design"
    assert "design.json" in first["files"] and "validate_phasor/verdict.json" in first["files"]
    assert not any(k.startswith("validate_measurements/") for k in first["files"])
    assert not (out / "PARTIAL").exists()
    r = run_cli("design", str(cfg), "--out", str(out), cwd=tmp_path)
    assert r.returncode in (0, 3), r.stderr
    assert (mine / "notes.txt").read_text() == "mine"
    assert json.loads((out / "run.json").read_text())["run_id"] != first["run_id"]
    r = run_cli("report", str(out), "--format", "json", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    second = json.loads((out / "run.json").read_text())["run_id"]
    assert {run["run_id"] for run in json.loads(r.stdout)["runs"]} == {second}


def _locked_by(proc: subprocess.Popen, lock: Path) -> dict:
    """The holder recorded in `lock`, once `proc` has written it."""
    t_end = time.monotonic() + 120
    while time.monotonic() < t_end:
        assert proc.poll() is None, proc.communicate()
        try:
            info = json.loads(lock.read_text())
        except (OSError, json.JSONDecodeError):
            info = None
        if isinstance(info, dict) and info.get("pid") == proc.pid:
            return info
        time.sleep(0.05)
    raise AssertionError("no lock")


def test_a_second_run_into_a_busy_folder_exits_2_naming_the_first(tmp_path):
    """The first run is held stopped (SIGSTOP) while it holds the folder: the second, through
    the real CLI, is refused with the first's pid, command and start time."""
    cfg = _optuna_case(tmp_path, 16)
    out = tmp_path / "out"
    proc = start_cli("design", str(cfg), "--out", str(out), cwd=tmp_path)
    info = _locked_by(proc, out / ".droopdesign.lock")
    proc.send_signal(signal.SIGSTOP)
    try:
        r = run_cli("analyze", str(ROOT / "configs/paper_case1.toml"), "--out", str(out))
    finally:
        proc.send_signal(signal.SIGCONT)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"--out {out}: another run is writing into this folder" in lines[0]
    assert f"pid {proc.pid}" in lines[0] and f"started {info['started_utc']}" in lines[0]
    assert f"'droopdesign design {cfg} --out {out}'" in lines[0]
    proc.communicate(timeout=300)
    assert proc.returncode in (0, 3)
    assert not (out / "analysis.json").exists() and (out / "design.json").is_file()
    assert not (out / ".droopdesign.lock").exists()


def test_the_lock_of_a_killed_run_is_taken_over(tmp_path):
    cfg = _optuna_case(tmp_path, 16)
    out = tmp_path / "out"
    proc = start_cli("design", str(cfg), "--out", str(out), cwd=tmp_path)
    _locked_by(proc, out / ".droopdesign.lock")
    proc.kill()
    proc.communicate()
    assert (out / ".droopdesign.lock").exists()  # left behind; its flock died with the process
    r = run_cli("analyze", str(ROOT / "configs/paper_case1.toml"), "--json", "--out", str(out))
    assert r.returncode == 0, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"took over the lock of {out}: pid {proc.pid}" in lines[0]
    assert json.loads((out / "run.json").read_text())["command"] == "analyze"
    assert not (out / ".droopdesign.lock").exists()


def _simulated(tmp_path: Path) -> Path:
    out = tmp_path / "sim"
    cfg = tmp_path / "short.toml"
    cfg.write_text(
        CASE1.replace('backend = "emt"', 'backend = "phasor"').replace(
            'measurement = "epll"', 'measurement = "lowpass"'
        )
    )
    r = run_cli("simulate", str(cfg), "-q", "--out", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.slow
def test_report_refuses_files_of_two_runs_in_one_folder(tmp_path):
    out = _simulated(tmp_path)
    r = run_cli("analyze", str(ROOT / "configs/paper_case1.toml"), "-q", "--out", "a", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    (out / "analysis.json").write_bytes((tmp_path / "a" / "analysis.json").read_bytes())
    r = run_cli("report", str(out), cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "analysis.json" in lines[0] and "two runs" in lines[0]


def test_report_never_follows_links_and_embeds_only_images(tmp_path):
    out = _simulated(tmp_path)
    secret = tmp_path / "secret.txt"
    secret.write_text("root:x:0:0:TOP-SECRET-LINE\n")
    (out / "passwd.png").symlink_to(secret)
    (out / "fake.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really an image")
    (out / "linked").symlink_to(tmp_path, target_is_directory=True)
    r = run_cli("report", str(out), "--json", "--format", "html,md", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert any("passwd.png: a link, not followed" in n for n in data["notes"])
    assert any("fake.png: not a PNG image" in n for n in data["notes"])
    html = (out / "report" / "report.html").read_text()
    md = (out / "report" / "report.md").read_text()
    import base64

    leaked = base64.b64encode(secret.read_bytes()).decode()[:16]
    for text in (html, md):
        assert "TOP-SECRET" not in text and leaked not in text
    figures = {p.name for p in (out / "report" / "figures").iterdir()}
    assert "passwd.png" not in figures and "fake.png" not in figures
    assert "response.png" in figures and "loads.png" in figures  # the run's, the report's own


# --- output options ------------------------------------------------------------------------


def test_quiet_verbose_and_log_file(tmp_path):
    cfg = str(ROOT / "configs/paper_case1.toml")
    r = run_cli("analyze", cfg, "-q", "--out", "o", cwd=tmp_path)
    assert r.returncode == 0 and r.stderr == ""
    assert r.stdout.splitlines() == ["wrote o/analysis.json and o/analysis.md"]
    log = tmp_path / "run.log"
    r = run_cli("analyze", cfg, "-v", "--log-file", str(log), "--out", "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "droopdesign: analyze:" in r.stderr
    assert "INFO droopdesign.progress: analyze:" in log.read_text()
    r = run_cli("analyze", cfg, "--log-file", str(tmp_path / "no" / "such" / "x.log"), cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "--log-file" in r.stderr


def test_sweep_json(tmp_path):
    text = CASE1 + (
        '\n[sweep]\nmethod = "grid"\n[[sweep.axes]]\nparam = "kp"\nmin = 1e-4\nmax = 1e-3\n'
        "points = 3\n"
    )
    cfg = tmp_path / "sw.toml"
    cfg.write_text(text)
    r = run_cli(
        "sweep", str(cfg), "--json", "--workers", "1", "--no-figures", "--out", "s", cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert sum(data["status_counts"].values()) == 3


def test_progress_on_a_terminal_only(tmp_path):
    import pty

    cfg = str(ROOT / "configs/paper_case1.toml")
    r = run_cli("analyze", cfg, "--out", "o", cwd=tmp_path)
    assert r.returncode == 0 and r.stderr == ""  # piped: no progress
    main, tty = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "droopdesign", "analyze", cfg, "--out", "o"],
        stdout=subprocess.DEVNULL,
        stderr=tty,
        cwd=tmp_path,
        env=ENV,
    )
    os.close(tty)
    seen = b""
    while True:
        try:
            data = os.read(main, 4096)
        except OSError:  # the terminal's other end closed
            break
        if not data:
            break
        seen += data
    os.close(main)
    assert proc.wait(timeout=60) == 0
    assert b"droopdesign: analyze: " in seen


def test_clearing_a_previous_run_never_removes_a_file_outside_the_folder(tmp_path):
    """A run.json that lists a file behind a linked folder (or with ..) removes nothing
    outside the run folder."""
    from droopdesign.report.run_folder import clear_previous

    outside = tmp_path / "outside"
    outside.mkdir()
    victim = outside / "keep.txt"
    victim.write_text("mine")
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "link").symlink_to(outside, target_is_directory=True)
    (folder / "own.csv").write_text("x")
    files = {"link/keep.txt": "0", "../outside/keep.txt": "0", "own.csv": "0"}
    (folder / "run.json").write_text(json.dumps({"run_id": "r", "files": files}))
    clear_previous(folder, "simulate")
    assert victim.read_text() == "mine"
    assert not (folder / "own.csv").exists() and not (folder / "run.json").exists()
