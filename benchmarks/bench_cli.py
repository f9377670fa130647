"""Benchmark: the everyday commands as whole processes, against the import floor and ANDES.

Run by hand (not in CI):  python3 benchmarks/bench_cli.py [--rounds 5] [--against DIR]
                                 [--phases] [--no-andes] [--only NAME,NAME]

Each round runs, one after another in fresh processes, the import floor
(``python -c "import numpy, scipy.linalg"``), ``droopdesign analyze``, ``simulate --backend
phasor``, ``simulate --backend emt`` and ``design`` of configs/paper_case1.toml, each into a
temporary ``--out`` folder, and, where ANDES is installed, ``andes run`` of its 3-bus case
(below) with ``-r tds`` (its default trapezoid method and ``trap_adapt``) and ``-r eig``.
``--against DIR`` runs the same droopdesign commands from a second checkout (e.g. the commit
before a change, exported with ``git archive``) in the same rounds, so every pair of numbers
shares the machine's load. Printed per command: the median over the rounds of the wall time and
of the CPU time (user + system of the process and its children, less sensitive to other jobs
on a shared machine), and the median over the rounds of each round's ratio to the floor and to
ANDES TDS; the machine's load (``uptime``) before and after.

Bytecode: this environment sets ``PYTHONDONTWRITEBYTECODE=1``, under which an uncompiled
checkout recompiles every droopdesign module at each start (0.3 s of an ``analyze``); an
installed package is compiled, so the benchmark compiles each checkout first
(`compileall`, which writes ``__pycache__`` whatever the variable says).

ANDES's 3-bus case is its ``smib/SMIB.xlsx`` (a classical machine against an infinite bus, a
bolted fault at t = 0.1 s cleared at 0.2 s, 20 s). ANDES 2.0's TDS stops at the fault of the
case as shipped ("Time step reduced to zero", exit code 1, 0.1 s of 20 simulated), so the
case is run with the fault's reactance raised from 1e-4 to 1e-3 pu (written once to a JSON
case by ANDES itself), which its TDS integrates to the end.

``--phases``: the CPU time of each command's phases in one process (imports, the computation,
the writing of its files), median over the rounds, for this checkout (and ``--against``).

The table is printed; results/benchmarks/cli.md holds a copy with the machine's state.
"""

from __future__ import annotations

import argparse
import compileall
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASE = "configs/paper_case1.toml"
FLOOR = "floor"

#: droopdesign commands: name -> the arguments after ``python -m droopdesign``.
COMMANDS = {
    "analyze": ["analyze", "-q", CASE, "--out", "{out}"],
    "simulate phasor": ["simulate", "-q", CASE, "--backend", "phasor", "--out", "{out}"],
    "simulate emt": ["simulate", "-q", CASE, "--backend", "emt", "--out", "{out}"],
    "design": ["design", "-q", CASE, "--out", "{out}"],
}
#: ANDES runs: name -> the arguments after ``andes run CASE``.
ANDES = {
    "andes tds": ["-r", "tds"],
    "andes tds trap_adapt": ["-r", "tds", "-O", "TDS.method=trap_adapt"],
    "andes eig": ["-r", "eig"],
}
#: The ANDES run the simulate ratios are taken against.
ANDES_TDS = "andes tds"

#: The phases script: CPU seconds of the imports, the computation and the writing.
PHASES = r"""
import sys, time, json
from pathlib import Path
t0 = time.process_time()
from droopdesign._threads import limit_blas_threads
limit_blas_threads(None)
from droopdesign.config import load_config
kind, out = sys.argv[1], Path(sys.argv[2])
if kind == "design":
    from droopdesign.pipeline.design import run_design
    from droopdesign.report.design import write_design as write
elif kind == "analyze":
    from droopdesign.pipeline import run_analysis
    from droopdesign.report.analysis import write_analysis
    def write(an, out):
        return write_analysis(an, out)
else:
    from droopdesign.pipeline import run_simulation
    from droopdesign.report import write_simulation as write
t1 = time.process_time()
cfg = load_config(sys.argv[3])
if kind == "design":
    res = run_design(cfg, workdir=out)
elif kind == "analyze":
    res = run_analysis(cfg)
else:
    res = run_simulation(cfg, backend=kind)
t2 = time.process_time()
write(res, out)
t3 = time.process_time()
print(json.dumps({"imports": t1 - t0, "compute": t2 - t1, "write": t3 - t2}))
"""


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(cmd: list[str], cwd: Path, env: dict[str, str]) -> tuple[float, float, int]:
    """(wall s, CPU s, exit code) of one process."""
    c0, t0 = _cpu_children(), time.perf_counter()
    rc = subprocess.run(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wall = time.perf_counter() - t0
    return wall, _cpu_children() - c0, rc.returncode


def andes_case(work: Path) -> Path | None:
    """The SMIB case with a fault ANDES's TDS integrates (module docstring), or None."""
    if shutil.which("andes") is None:
        return None
    path = work / "smib_xf1e-3.json"
    code = (
        "import andes, sys\n"
        "andes.config_logger(stream_level=40)\n"
        "ss = andes.load(andes.get_case('smib/SMIB.xlsx'), setup=False, no_output=True,"
        " default_config=True)\n"
        "ss.Fault.xf.v[0] = 1e-3\n"
        "ss.setup()\n"
        f"andes.io.dump(ss, 'json', {str(path)!r}, overwrite=True)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    return path if r.returncode == 0 and path.is_file() else None


def _env(checkout: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(checkout)
    return env


def jobs(checkouts: dict[str, Path], case: Path | None, work: Path, only: set[str]) -> list:
    """(label, argv, cwd, env) of every process of a round."""
    out = []
    py = sys.executable
    out.append((FLOOR, [py, "-c", "import numpy, scipy.linalg"], ROOT, dict(os.environ)))
    for tag, co in checkouts.items():
        for name, args in COMMANDS.items():
            if only and name not in only:
                continue
            folder = work / f"{tag}-{name.replace(' ', '_')}"
            argv = [py, "-m", "droopdesign"] + [a.replace("{out}", str(folder)) for a in args]
            label = name if tag == "this" else f"{name} [{tag}]"
            out.append((label, argv, co, _env(co)))
    if case is not None:
        for name, args in ANDES.items():
            argv = ["andes", "-v", "40", "run", str(case), "--no-output", *args]
            out.append((name, argv, work, dict(os.environ)))
    return out


def _median_ratio(a: list[float], b: list[float]) -> float:
    return statistics.median(x / y for x, y in zip(a, b, strict=True))


def table(results: dict[str, dict[str, list[float]]], codes: dict[str, set[int]]) -> list[str]:
    """The printed rows: medians and the medians of the per-round ratios."""
    floor = results[FLOOR]
    tds = results.get(ANDES_TDS)
    head = f"{'command':>30} {'wall':>8} {'cpu':>8} {'cpu/floor':>10} {'wall/floor':>11}"
    head += f" {'cpu/TDS':>8} {'wall/TDS':>9}  exit" if tds else "  exit"
    rows = [head]
    for label, r in results.items():
        row = (
            f"{label:>30} {statistics.median(r['wall']):7.2f}s {statistics.median(r['cpu']):7.2f}s"
            f" {_median_ratio(r['cpu'], floor['cpu']):9.2f}x"
            f" {_median_ratio(r['wall'], floor['wall']):10.2f}x"
        )
        if tds:
            row += (
                f" {_median_ratio(r['cpu'], tds['cpu']):7.2f}x"
                f" {_median_ratio(r['wall'], tds['wall']):8.2f}x"
            )
        rows.append(row + "  " + ",".join(str(c) for c in sorted(codes[label])))
    return rows


def phases(checkouts: dict[str, Path], rounds: int, work: Path, only: set[str]) -> list[str]:
    """CPU seconds of each command's phases (median over `rounds`), per checkout."""
    import json

    script = work / "phases.py"
    script.write_text(PHASES)
    names = {"analyze": "analyze", "phasor": "simulate phasor", "emt": "simulate emt"}
    kinds = [
        k for k in ("analyze", "phasor", "emt", "design") if not only or names.get(k, k) in only
    ]
    got: dict[tuple[str, str], list[dict[str, float]]] = {}
    for _ in range(rounds):
        for tag, co in checkouts.items():
            for kind in kinds:
                folder = work / f"phase-{tag}-{kind}"
                argv = [sys.executable, str(script), kind, str(folder), CASE]
                r = subprocess.run(argv, cwd=co, env=_env(co), capture_output=True, text=True)
                if r.returncode != 0:
                    raise RuntimeError(f"{tag} {kind}: {r.stderr.strip().splitlines()[-1]}")
                got.setdefault((tag, kind), []).append(json.loads(r.stdout.splitlines()[-1]))
    rows = [f"{'command':>24} {'imports':>9} {'compute':>9} {'writing':>9} {'sum':>8}  (CPU s)"]
    for (tag, kind), runs in got.items():
        med = {k: statistics.median(r[k] for r in runs) for k in ("imports", "compute", "write")}
        label = kind if tag == "this" else f"{kind} [{tag}]"
        rows.append(
            f"{label:>24} {med['imports']:8.3f}s {med['compute']:8.3f}s {med['write']:8.3f}s"
            f" {sum(med.values()):7.3f}s"
        )
    return rows


def _uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--against", type=Path, help="a second checkout run in the same rounds")
    ap.add_argument("--phases", action="store_true", help="the CPU of each command's phases")
    ap.add_argument("--no-andes", action="store_true")
    ap.add_argument("--only", default="", help="comma-separated droopdesign commands")
    args = ap.parse_args()
    checkouts = {"this": ROOT}
    if args.against:
        checkouts["against"] = args.against.resolve()
    for co in checkouts.values():
        compileall.compile_dir(str(co / "droopdesign"), quiet=1)
    only = {s.strip() for s in args.only.split(",") if s.strip()}
    work = Path(tempfile.mkdtemp(prefix="bench_cli_"))
    try:
        print(f"start: {_uptime()}")
        if args.phases:
            print("\n".join(phases(checkouts, args.rounds, work, only)))
            print(f"end: {_uptime()}")
            return
        case = None if args.no_andes else andes_case(work)
        if case is None and not args.no_andes:
            print("ANDES: not installed or its case could not be prepared; no ANDES rows")
        plan = jobs(checkouts, case, work, only)
        results: dict[str, dict[str, list[float]]] = {}
        codes: dict[str, set[int]] = {}
        for _label, argv, cwd, env in plan:  # warm-up: file caches, ANDES's generated code
            timed(argv, cwd, env)
        for _ in range(args.rounds):
            for label, argv, cwd, env in plan:
                wall, cpu, rc = timed(argv, cwd, env)
                r = results.setdefault(label, {"wall": [], "cpu": []})
                r["wall"].append(wall)
                r["cpu"].append(cpu)
                codes.setdefault(label, set()).add(rc)
        print(
            f"{args.rounds} paired rounds, {os.cpu_count()} CPUs, Python {sys.version.split()[0]}"
        )
        print("\n".join(table(results, codes)))
        print(f"end: {_uptime()}")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
