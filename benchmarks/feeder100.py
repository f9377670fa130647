"""The 100-inverter study of issue 15's done-when, as a user runs it: a pandapower feeder
(`benchmarks/feeder100_net.py`) imported, analyzed, designed, and the designed gains simulated,
each command a whole process (wall and CPU time, exit code).

    python3 benchmarks/feeder100.py [--n 100] [--keep DIR] [--repeats 1]

The steps, as an engineer would type them (DIR the working folder)::

    python3 benchmarks/feeder100_net.py DIR/feeder100.json
    droopdesign import DIR/feeder100.json -o DIR/feeder100.toml --coupling-x-pu 0.06 \
        --coupling-r-pu 0.015 --sgen-as grid_forming
    # append STUDY (below) to DIR/feeder100.toml: the study's [design], [simulation]
    droopdesign analyze DIR/feeder100.toml --out DIR/analyze
    droopdesign design DIR/feeder100.toml --out DIR/design
    # DIR/feeder100_designed.toml: the config with design.json's gains (`designed_config`)
    droopdesign simulate DIR/feeder100_designed.toml --out DIR/simulate

`--keep DIR` keeps the files (default: a temporary folder).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

from droopdesign.io.toml_write import dumps  # noqa: E402

#: The study's tables, appended to the imported config (what the engineer adds by hand).
STUDY = """
# ---- The study (benchmarks/feeder100.py STUDY), added to the imported config
[model]
dense_max_states = 1400       # both dynamic levels dense (762 and 1362 states, 1 s and 3 s)

[design]
objective = "max_region"      # decay and damping of the droop modes together
method = "ipopt"
fidelity = "quasi_static"
wf = [5.0, 100.0]             # rad/s, one corner for every inverter
starts = 1
validate = ["phasor"]

[simulation]
backend = "phasor"
solver = "scipy"              # scipy's BDF on the numpy rhs: 0.9 s for the dynamic phasor run
                              # of these 766 states, where casadi's CVODES exceeds its 20 s limit
epll = {{ chain = "three_phase" }}  # the sites' E-PLLs (the design's E-PLL re-check)
t_end_s = 0.6
dt_s = 0.0005

[[simulation.events]]
t_s = 0.1
inverter = "PV1"
p_step_rel = 0.10

[[simulation.events]]
t_s = 0.1
inverter = "PV{last}"
p_step_rel = 0.10
"""

#: The import's options: each site's step-up transformer as its coupling impedance (vk 6 %,
#: vkr 1.5 % of its rating); its PV-and-battery sites grid-forming, as the study measured them.
IMPORT_OPTIONS = (
    "--coupling-x-pu",
    "0.06",
    "--coupling-r-pu",
    "0.015",
    "--sgen-as",
    "grid_forming",
)

#: Thread variables the commands must not inherit (the CLI sets one BLAS thread itself).
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def designed_config(config_text: str, design: dict) -> str:
    """TOML text of the config `config_text` with the gains of the design record `design`
    (``design.json``) written into each inverter, without its ``[design]`` table."""
    doc = tomllib.loads(config_text)
    doc.pop("design", None)
    gains = design["gains"]
    by_name = {n: k for k, n in enumerate(design["inverters"])}
    for inv in doc["inverters"]:
        k = by_name[inv["name"]]
        for g in ("kp", "kv", "wf"):
            inv[g] = float(gains[g][k])
    return dumps(doc, ("The config with the designed gains (benchmarks/feeder100.py).",))


def _timed(cmd: list[str], env: dict[str, str]) -> tuple[float, float, int, str]:
    """(wall s, CPU s of the child, exit code, its output) of one whole process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.returncode, proc.stdout + proc.stderr


def study(n: int, work: Path, show: bool = False) -> dict[str, tuple[float, float, int]]:
    """Run the study's commands in `work`; per command (wall s, CPU s, exit code)."""
    import pandapower as pp
    from feeder100_net import feeder_net

    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    env["PYTHONPATH"] = str(ROOT)
    dd = [sys.executable, "-m", "droopdesign"]
    net_json, cfg = work / f"feeder{n}.json", work / f"feeder{n}.toml"
    pp.to_json(feeder_net(n), str(net_json))
    out: dict[str, tuple[float, float, int]] = {}

    def run(label: str, args: list[str]) -> None:
        wall, cpu, rc, text = _timed([*dd, *args], env)
        out[label] = (wall, cpu, rc)
        if show or rc not in (0,):
            print(f"--- {label} (rc {rc})\n{text}", flush=True)

    run("import", ["import", str(net_json), "-o", str(cfg), *IMPORT_OPTIONS, "--force"])
    with cfg.open("a", encoding="utf-8") as f:
        f.write(STUDY.format(last=n - 1))
    run("analyze", ["analyze", str(cfg), "--out", str(work / "analyze")])
    run("design", ["design", str(cfg), "--out", str(work / "design")])
    record = json.loads((work / "design" / "design.json").read_text(encoding="utf-8"))
    designed = work / f"feeder{n}_designed.toml"
    designed.write_text(designed_config(cfg.read_text(encoding="utf-8"), record), "utf-8")
    run("simulate", ["simulate", str(designed), "--out", str(work / "simulate")])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="grid-forming sites (default 100)")
    ap.add_argument("--keep", type=Path, help="keep the files in this folder")
    ap.add_argument("--show", action="store_true", help="print every command's output")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        times = study(args.n, work, args.show)
    load = os.getloadavg()[0]
    print(f"\nthe {args.n}-inverter feeder study, whole processes (load average {load:.1f})")
    print(f"{'command':<10} {'wall s':>8} {'CPU s':>8} {'rc':>4}")
    for label, (wall, cpu, rc) in times.items():
        print(f"{label:<10} {wall:8.2f} {cpu:8.2f} {rc:4d}")
    total = sum(t[0] for t in times.values())
    print(f"{'together':<10} {total:8.2f}   (without import {total - times['import'][0]:.2f})")


if __name__ == "__main__":
    main()
