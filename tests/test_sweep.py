"""Sweeps: the batched chunks equal one-at-a-time analyses, executors agree, a killed sweep
resumes without losing or redoing a point, per-point simulation verdicts equal one-at-a-time
runs, and bad [sweep] tables are one-line errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from refmodel import match

from droopdesign.config import LoadSpec, parse_config
from droopdesign.errors import InputError
from droopdesign.pipeline import load_results, plan_sweep, run_analysis, run_simulation, run_sweep
from droopdesign.pipeline.sweep import SIM_COLUMNS, point_values

ROOT = Path(__file__).resolve().parents[1]
SWEEP_CASE = (ROOT / "configs" / "paper_case1_sweep.toml").read_text()
BASE = SWEEP_CASE[: SWEEP_CASE.index("\n[sweep]\n") + 1]
CASE1 = (ROOT / "configs" / "paper_case1.toml").read_text()
#: Paper case I with a short phasor scenario at the dynamic-network level (≈ 0.15 s a run).
SIM_BASE = (
    CASE1[: CASE1.index("\n[simulation]\n") + 1]
    + """[simulation]
backend = "phasor"
fidelity = "dynamic_network"
t_end_s = 0.6

[[simulation.events]]
t_s = 0.2
inverter = "DG2"
p_step_rel = 0.10

"""
)


def _axis(param: str, **kw: object) -> str:
    body = "".join(
        f"{k} = {v!r}\n".replace("'", '"') if not isinstance(v, list) else f"{k} = {v}\n"
        for k, v in kw.items()
    )
    return f'[[sweep.axes]]\nparam = "{param}"\n{body}\n'


def _config(sweep: str, axes: list[str], base: str = BASE, source: str = "sweep.toml"):
    return parse_config(base + "[sweep]\n" + sweep + "\n" + "".join(axes), source)


def _reference_config(config, columns: dict[str, float]):
    """The one-design config of a point, built here (not with the sweep's own helper)."""
    buses, lines, invs = list(config.buses), list(config.lines), list(config.inverters)
    for name, v in columns.items():
        param, _, target = name.partition("@")
        if param == "load_scale":
            buses = [
                replace(b, load=LoadSpec(b.load.p_w * v, b.load.q_var * v))
                if b.load is not None and target in ("", b.name)
                else b
                for b in buses
            ]
        elif param == "impedance_scale":
            lines = [
                replace(ln, r_ohm=ln.r_ohm * v, x_ohm=ln.x_ohm * v)
                if target in ("", ln.name)
                else ln
                for ln in lines
            ]
        else:
            invs = [replace(i, **{param: v}) if target in ("", i.name) else i for i in invs]
    return replace(
        config, buses=tuple(buses), lines=tuple(lines), inverters=tuple(invs), sweep=None
    )


def _rows(table) -> list[dict]:
    return table.to_pylist()


def _check_against_analysis(config, table, n_check: int | None = None) -> int:
    plan = plan_sweep(config)
    m = plan.n_modes
    axes = [a.name for a in plan.file_axes]
    checked = 0
    rows = _rows(table)
    step = max(1, len(rows) // n_check) if n_check else 1
    for row in rows[::step]:
        ref_cfg = _reference_config(config, {a: row[a] for a in axes})
        if row["status"] != "ok":
            with pytest.raises(Exception):  # noqa: B017 - the reference must fail too
                run_analysis(ref_cfg)
            assert row["message"] and np.isnan(row["decay_rate"])
            continue
        modes = run_analysis(ref_cfg).primary.modes
        want = np.asarray(modes.eigenvalues)
        got = np.array([complex(row[f"re_{k}"], row[f"im_{k}"]) for k in range(m)])
        assert got.size == want.size == m
        g, w = match(got, want)
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-8 * np.max(np.abs(want)))
        assert row["decay_rate"] == pytest.approx(modes.decay_rate, rel=1e-7, abs=1e-7)
        assert row["min_damping"] == pytest.approx(modes.min_damping, rel=1e-7, abs=1e-9)
        assert complex(row["least_re"], row["least_im"]) == pytest.approx(
            want[np.argmax(np.where(modes.structural, -np.inf, want.real))], abs=1e-6
        )
        assert row["stable"] == (modes.decay_rate > 0)
        checked += 1
    return checked


def test_grid_sweep_equals_one_at_a_time_dynamic(tmp_path):
    # kp x wf grid with a dispatch axis: DG2's p_w far from its load fails (no operating point)
    config = _config(
        "",
        [
            _axis("p_w", inverter="DG2", values=[13951.0, 14300.0, 40000.0]),
            _axis("kp", min=2e-4, max=2e-3, points=3, spacing="log"),
            _axis("wf", inverter="DG3", min=30.0, max=250.0, points=3),
        ],
    )
    run = run_sweep(config, tmp_path / "s", workers=1, chunk_size=7)
    table = load_results(run.plan, tmp_path / "s")
    assert table.column("point").to_pylist() == list(range(27))
    status = table.column("status").to_pylist()
    assert status.count("no_operating_point") == 9 and status.count("ok") == 18
    assert _check_against_analysis(config, table) == 18
    # the operating-point axis is the outermost of the enumeration: 3 values, 9 gains each
    assert table.column("p_w@DG2").to_pylist()[:9] == [13951.0] * 9


def test_random_sweep_equals_one_at_a_time_droop_quasi_static(tmp_path):
    base = BASE.replace('mode = "dispatch"', 'mode = "droop"')
    base = base.replace(
        "[operating_point]", '[model]\nfidelity = "quasi_static"\n\n[operating_point]'
    )
    config = _config(
        'method = "random"\nsamples = 12\nseed = 7',
        [
            _axis("load_scale", bus="2", min=0.7, max=1.3),
            _axis("impedance_scale", min=0.5, max=2.0, spacing="log"),
            _axis("kv", inverter="DG1", min=1e-4, max=2e-3, spacing="log"),
            _axis("kp", min=2e-4, max=2e-3),
        ],
        base=base,
    )
    assert config.sweep.fidelity == "quasi_static"
    run = run_sweep(config, tmp_path / "r", workers=1, chunk_size=5)
    table = load_results(run.plan, tmp_path / "r")
    assert run.plan.n_modes == 9
    assert _check_against_analysis(config, table) == 12


def test_samples_do_not_depend_on_the_chunking():
    for method in ("random", "lhs"):
        config = _config(
            f'method = "{method}"\nsamples = 5000\nseed = 3',
            [_axis("kp", min=1e-4, max=1e-3, spacing="log"), _axis("wf", min=10.0, max=300.0)],
        )
        plan = plan_sweep(config)
        whole = point_values(plan, 0, 5000)
        parts = np.concatenate(
            [point_values(plan, a, min(a + 777, 5000)) for a in range(0, 5000, 777)]
        )
        np.testing.assert_array_equal(whole, parts)
        assert np.all((whole[:, 0] >= 1e-4) & (whole[:, 0] <= 1e-3))
        if method == "lhs":  # one point in each of the 5000 strata of every axis
            u = np.log(whole[:, 0] / 1e-4) / np.log(10.0)
            assert sorted(np.floor(u * 5000).astype(int)) == list(range(5000))
            v = (whole[:, 1] - 10.0) / 290.0
            assert sorted(np.floor(v * 5000).astype(int)) == list(range(5000))


def _same(a, b) -> None:
    assert a.column_names == b.column_names and a.num_rows == b.num_rows
    for name in a.column_names:
        x = a.column(name).to_numpy(zero_copy_only=False)
        y = b.column(name).to_numpy(zero_copy_only=False)
        np.testing.assert_array_equal(x, y, err_msg=name)


@pytest.mark.slow
def test_process_pool_and_dask_local_cluster_identical(tmp_path):
    config = _config(
        "",
        [
            _axis("p_w", inverter="DG2", values=[13951.0, 40000.0]),
            _axis("kp", min=2e-4, max=2e-3, points=10, spacing="log"),
            _axis("wf", min=20.0, max=300.0, points=8),
        ],
    )
    single = run_sweep(config, tmp_path / "single", workers=1, chunk_size=20)
    pool = run_sweep(config, tmp_path / "pool", workers=2, chunk_size=20)
    dask = run_sweep(config, tmp_path / "dask", dask_local=2, chunk_size=20)
    assert pool.executor.startswith("process") and dask.executor.startswith("dask-local")
    assert single.plan.n_chunks == 8 and dask.computed_chunks == 8
    ref = load_results(single.plan, tmp_path / "single")
    _same(load_results(pool.plan, tmp_path / "pool"), ref)
    _same(load_results(dask.plan, tmp_path / "dask"), ref)
    assert set(ref.column("status").to_pylist()) == {"ok", "no_operating_point"}


def _main(capsys, *args: str) -> tuple[int, str, str]:
    """The real CLI entry point, in this process (exit code, stdout, stderr)."""
    from droopdesign.cli.main import main

    capsys.readouterr()
    code = main(list(args))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _cli(*args: str, **kw):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "droopdesign", *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=120, **kw)


@pytest.mark.slow
def test_killed_sweep_resumes_losing_and_redoing_nothing(tmp_path, capsys):
    cfg = tmp_path / "kill.toml"
    cfg.write_text(
        BASE
        + "[sweep]\n"
        + _axis("kp", min=1e-4, max=3e-3, points=25, spacing="log")
        + _axis("wf", min=10.0, max=500.0, points=200, spacing="log")
    )
    out = tmp_path / "out"
    args = ["sweep", str(cfg), "--out", str(out), "--workers", "2", "--chunk-size", "125"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "droopdesign", *args, "--no-figures"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    chunks = out / "chunks"
    deadline = time.monotonic() + 90
    try:
        while not list(chunks.glob("chunk-*.parquet")):
            assert proc.poll() is None, "the sweep ended before a chunk file appeared"
            assert time.monotonic() < deadline
            time.sleep(0.005)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    before = {p.name: p.stat().st_mtime_ns for p in chunks.glob("chunk-*.parquet")}
    assert 1 <= len(before) < 40, len(before)  # killed midway
    (chunks / ".chunk-000039.parquet.killed.tmp").write_bytes(b"half a file")

    r = _cli(*args, "--no-figures")
    assert r.returncode == 0, r.stderr
    assert f"resumed {125 * len(before)} points ({len(before)} chunks)" in r.stdout
    after = {p.name: p.stat().st_mtime_ns for p in chunks.glob("chunk-*.parquet")}
    assert len(after) == 40 and not list(chunks.glob("*.tmp"))
    assert all(after[name] == t for name, t in before.items())  # finished chunks not redone
    config = parse_config(cfg.read_text(), str(cfg))
    plan = plan_sweep(config, chunk_size=125)
    resumed = load_results(plan, out)
    assert resumed.column("point").to_pylist() == list(range(5000))  # each point once
    ref = run_sweep(config, tmp_path / "ref", workers=1, chunk_size=125)
    _same(resumed, load_results(ref.plan, tmp_path / "ref"))
    # the chunk files are plain Parquet with the documented columns
    cols = pq.read_schema(chunks / "chunk-000000.parquet").names
    assert cols[:4] == ["point", "kp", "wf", "ok"] and "re_20" in cols and "im_0" in cols

    # a finished sweep rerun: nothing computed, the figures drawn
    code, stdout, _ = _main(capsys, "sweep", str(cfg), "--out", str(out))
    assert code == 0 and "computed 0 points" in stdout
    assert (out / "stability_map.png").stat().st_size > 0
    assert (out / "root_locus.png").stat().st_size > 0
    # a changed definition in the same folder: exit 2 unless --restart
    cfg.write_text(cfg.read_text().replace("points = 200", "points = 20"))
    code, _, err = _main(capsys, "sweep", str(cfg), "--out", str(out), "--no-figures")
    assert code == 2
    assert err.count("\n") == 1 and str(cfg) in err and "--restart" in err
    code, _, err = _main(
        capsys, "sweep", str(cfg), "--out", str(out), "--no-figures", "--restart", "--workers", "1"
    )
    assert code == 0, err
    assert len(list(chunks.glob("chunk-*.parquet"))) == 1  # 500 points, 1000 a chunk
    assert not (out / "stability_map.png").exists()


@pytest.mark.parametrize(
    ("sweep", "key"),
    [
        (
            "chunksize = 10\n" + _axis("kp", min=1e-4, max=1e-3, points=3),
            "sweep.chunksize: unknown key; did you mean 'chunk_size'?",
        ),
        (_axis("kp", inverter="DG7", min=1e-4, max=1e-3, points=3), "sweep.axes[0].inverter"),
        (_axis("kp", min=1e-4, max=1e-3, points=1), "sweep.axes[0].points"),
        (_axis("wf", min=100.0, max=10.0, points=5), "sweep.axes[0].max"),
        (_axis("load_scale", bus="9", min=0.5, max=1.5, points=3), "sweep.axes[0].bus"),
        (
            'method = "lhs"\nsamples = 10\n' + _axis("kp", min=1e-4, max=1e-3, points=3),
            "sweep.axes[0].points",
        ),
        (  # no [simulation] table to run
            "simulate = true\n" + _axis("kp", min=1e-4, max=1e-3, points=3),
            "sweep.simulate: needs the config's [simulation] table",
        ),
        (
            'simulate_backend = "emt"\n' + _axis("kp", min=1e-4, max=1e-3, points=3),
            "sweep.simulate_backend: only used with sweep.simulate = true",
        ),
    ],
)
def test_bad_sweep_tables_exit_2_with_one_line(tmp_path, capsys, sweep, key):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(BASE + "[sweep]\n" + sweep)
    code, _, err = _main(capsys, "sweep", str(cfg), "--out", str(tmp_path / "o"))
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{cfg}: {key}" in err
    assert not (tmp_path / "o").exists()


def _reference_sim_columns(config, row: dict, axes: list[str]) -> dict:
    """The simulation columns of a point from an independent `run_simulation` of its config."""
    try:
        verdict = run_simulation(
            _reference_config(config, {a: row[a] for a in axes}), backend="phasor"
        ).verdict
    except InputError as exc:
        return {"sim_status": "error", "sim_reasons": f"{exc.key}: {exc.rule}"}
    reasons = "; ".join(verdict.reasons)
    return {
        "sim_status": "pass" if verdict.passed else "fail",
        "sim_reasons": reasons if len(reasons) <= 400 else reasons[:399] + "…",
        # the worst P or Q output (docs/metrics.md), from every output's figures
        "sim_settling_s": max(
            v for k, v in verdict.settling_time_s.items() if not k.endswith(".f_hz")
        ),
        "sim_overshoot_pct": max(verdict.overshoot_pct.values()),
        "sim_ise_s": sum(v for k, v in verdict.metrics.ise_s.items() if k.endswith(".p_w"))
        + sum(v for k, v in verdict.metrics.ise_s.items() if k.endswith(".q_var")),
        "sim_f_nadir_hz": verdict.metrics.f_nadir_hz,
        "sim_f_zenith_hz": verdict.metrics.f_zenith_hz,
        "sim_rocof_hz_s": max(verdict.metrics.rocof_hz_s.values()),
        "sim_growing": verdict.simulation_status == "diverged"
        or any(m["well_excited"] and m["re"] > 0 for m in verdict.identified_modes),
    }


def _without_wall(table):
    return table.drop_columns(["sim_wall_s"])


def test_simulated_grid_sweep_verdicts_equal_one_at_a_time_runs(tmp_path):
    # kp x wf at the dynamic-network level: (kp 7e-4, wf 150) is unstable there (decay ≈ −12.7
    # 1/s, an oscillation at ≈ 294 rad/s that grows in the run); the other points are stable.
    # Stronger instabilities (kp ≥ 1e-3 with wf 150) cost CVODES seconds a run, so the grid
    # stays near the boundary.
    config = _config(
        "simulate = true",
        [_axis("kp", values=[4e-4, 7e-4]), _axis("wf", values=[40.0, 75.4, 150.0])],
        base=SIM_BASE,
    )
    single = run_sweep(config, tmp_path / "single", workers=1, chunk_size=2)
    pool = run_sweep(config, tmp_path / "pool", workers=2, chunk_size=2)
    assert pool.executor.startswith("process") and pool.plan.n_chunks == 3
    table = load_results(single.plan, tmp_path / "single")
    assert table.column_names[: 11 + len(SIM_COLUMNS)] == [
        "point", "kp", "wf", "ok", "status", "message", "stable", "min_damping", "decay_rate",
        "least_re", "least_im", *SIM_COLUMNS,
    ]  # fmt: skip
    # the process pool gives identical files (but for the wall times)
    _same(_without_wall(load_results(pool.plan, tmp_path / "pool")), _without_wall(table))
    rows = _rows(table)
    assert {r["sim_status"] for r in rows} == {"pass", "fail"}
    for row in rows:
        ref = _reference_sim_columns(config, row, ["kp", "wf"])
        got = {k: row[k] for k in ref}
        assert got == ref, row
        assert row["sim_wall_s"] > 0
        if row["decay_rate"] < 0:
            assert row["sim_status"] == "fail" and row["sim_growing"], row
    assert sum(r["decay_rate"] < 0 for r in rows) == 1
    # a chunk file lost (never written, say): only that chunk's simulations are redone
    (tmp_path / "single" / "chunks" / "chunk-000001.parquet").unlink()
    again = run_sweep(config, tmp_path / "single", workers=1)
    assert (again.resumed_chunks, again.computed_chunks) == (2, 1)
    _same(_without_wall(load_results(again.plan, tmp_path / "single")), _without_wall(table))

    from droopdesign.report.sweep import sweep_summary, write_sweep_report

    s = sweep_summary(single.plan, tmp_path / "single")
    assert s["simulation"]["status_counts"] == {"pass": 5, "fail": 1, "error": 0}
    assert s["simulation"]["eigen_unstable_sim_pass"] == 0
    paths = write_sweep_report(single.plan, tmp_path / "single", summary=s)
    assert {p.name for p in paths} == {"summary.json", "stability_map.png", "root_locus.png"}


def test_simulated_sweep_point_errors_and_definition_hash(tmp_path):
    # DG2 dispatched at 40 kW has no operating point: an "error" verdict, not a crash
    config = _config(
        "simulate = true\nchunk_size = 1",
        [_axis("p_w", inverter="DG2", values=[13951.0, 40000.0])],
        base=SIM_BASE,
    )
    run = run_sweep(config, tmp_path / "e", workers=1)
    ok, bad = _rows(load_results(run.plan, tmp_path / "e"))
    assert ok["status"] == "ok" and ok["sim_status"] == "pass" and ok["sim_reasons"] == ""
    assert bad["status"] == "no_operating_point" and bad["sim_status"] == "error"
    assert bad["sim_reasons"] == bad["message"] and bad["sim_reasons"]
    assert np.isnan(bad["sim_settling_s"]) and not bad["sim_growing"]
    assert ok == {**ok, **_reference_sim_columns(config, ok, ["p_w@DG2"])}
    from droopdesign.report.sweep import write_sweep_report

    names = {p.name for p in write_sweep_report(run.plan, tmp_path / "e")}
    assert names == {"summary.json", "margin_curve.png", "root_locus.png"}
    # the simulate settings are part of the sweep definition (an eigen-only sweep's is not)
    digests = {
        plan_sweep(_config(sweep, [_axis("kp", values=[4e-4])], base=base)).digest
        for sweep, base in [
            ("", SIM_BASE),
            ("", SIM_BASE.replace("t_end_s = 0.6", "t_end_s = 0.7")),
            ("simulate = true", SIM_BASE),
            ('simulate = true\nsimulate_backend = "emt"', SIM_BASE),
            ("simulate = true", SIM_BASE.replace("t_end_s = 0.6", "t_end_s = 0.7")),
        ]
    }
    assert len(digests) == 4
    changed = _config(
        "simulate = true\nchunk_size = 1",
        [_axis("p_w", inverter="DG2", values=[13951.0, 40000.0])],
        base=SIM_BASE.replace("p_step_rel = 0.10", "p_step_rel = 0.05"),
    )
    with pytest.raises(InputError, match="sweep definition differs"):
        run_sweep(changed, tmp_path / "e", workers=1)


def test_sweep_simulation_backends_match_the_simulation_table():
    from droopdesign.config.sweep import SWEEP_SIMULATION_BACKENDS
    from droopdesign.config.types import SIMULATION_BACKENDS

    assert SWEEP_SIMULATION_BACKENDS == SIMULATION_BACKENDS


def test_bad_sweep_table_through_the_real_command(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(BASE + "[sweep]\n" + _axis("kv", inverter="DG4", min=1e-4, max=1e-3, points=3))
    r = _cli("sweep", str(cfg))
    assert r.returncode == 2
    assert r.stderr == (
        f"droopdesign: error: {cfg}: sweep.axes[0].inverter: unknown inverter 'DG4' "
        "(inverters: 'DG1', 'DG2', 'DG3')\n"
    )


def test_random_sweep_report(tmp_path):
    config = _config(
        'method = "lhs"\nsamples = 300\nseed = 1',
        [_axis("kp", min=1e-4, max=3e-3, spacing="log"), _axis("load_scale", min=0.97, max=1.03)],
    )
    from droopdesign.report.sweep import sweep_summary, write_sweep_report

    run = run_sweep(config, tmp_path / "l", workers=1, chunk_size=100)
    paths = write_sweep_report(run.plan, tmp_path / "l")
    assert {p.name for p in paths} == {
        "summary.json",
        "eigenvalue_cloud.png",
        "margin_histogram.png",
    }
    s = sweep_summary(run.plan, tmp_path / "l")
    assert s["stored_points"] == 300 and sum(s["status_counts"].values()) == 300
    assert 0 < s["stable_fraction"] < 1


# -- the sweep package: pinned definition hash, no module-level state, level dispatch ----------

#: The definition hash of configs/paper_case1_sweep.toml's plan, computed by the pre-split code
#: (droopdesign/pipeline/sweep.py as one module) at commit e968addfed21510338a179bc37af600dbab9731f.
#: A stored sweep resumes only under its hash: the same definition must keep it. That code had
#: [model] node_capacitance_f = 1e-6 by default; the key has no default since the dynamic
#: levels eliminate buses without a source exactly, so that definition now states it.
PAPER_CASE1_SWEEP_DIGEST = "ce66f591aa3293cea85093efa289e775ab9a2f4cca1e35e10b8f145863ca0d7e"
#: The same config's hash under exact node elimination (the default since then).
PAPER_CASE1_SWEEP_DIGEST_ELIMINATED = (
    "d0f262d5f014f10f231be3e92c26e47950bc7a67965ace9b28fd8088208186af"
)


def test_paper_case1_sweep_definition_hash_is_pinned():
    from droopdesign.config import load_config

    config = load_config(ROOT / "configs" / "paper_case1_sweep.toml")
    assert plan_sweep(config).digest == PAPER_CASE1_SWEEP_DIGEST_ELIMINATED
    with_c = replace(config, model=replace(config.model, node_capacitance_f=1e-6))
    assert plan_sweep(with_c).digest == PAPER_CASE1_SWEEP_DIGEST


def test_sweep_package_holds_no_module_level_mutable_state():
    import ast

    folder = ROOT / "droopdesign" / "pipeline" / "sweep"
    mutable_calls = {"dict", "list", "set", "OrderedDict", "defaultdict", "deque"}
    bad = []
    for path in sorted(folder.glob("*.py")):
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            if not isinstance(node, ast.Assign | ast.AnnAssign) or node.value is None:
                continue
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if [getattr(t, "id", None) for t in targets] == ["__all__"]:
                continue
            v = node.value
            if isinstance(v, ast.Dict | ast.List | ast.Set | ast.ListComp | ast.DictComp) or (
                isinstance(v, ast.Call)
                and getattr(v.func, "id", getattr(v.func, "attr", None)) in mutable_calls
            ):
                bad.append(f"{path.name}:{node.lineno}")
    assert not bad, bad
    assert not (ROOT / "droopdesign" / "pipeline" / "sweep.py").exists()
    assert not (ROOT / "droopdesign" / "pipeline" / "sweep_store.py").exists()


def test_every_level_has_a_batch_model():
    """Every registered level prepares a sweep evaluator whose eigenvalues are its A's."""
    from droopdesign import names
    from droopdesign.model import system_from_config
    from droopdesign.model.levels import build_level
    from droopdesign.pipeline.sweep.points import prepare_evaluator

    config = parse_config((ROOT / "configs" / "paper_case1.toml").read_text(), "case1")
    for level in names.LEVEL_NAMES:
        cfg = replace(config, model=replace(config.model, fidelity=level))
        g = cfg.inverters
        kp, kv, wf = (np.array([[getattr(i, k) for i in g]]) for k in ("kp", "kv", "wf"))
        lam = np.asarray(prepare_evaluator(cfg, level).evaluate(kp, kv, wf).eigenvalues[0])
        a = build_level(level, cfg, system_from_config(cfg)).state_matrix()
        got, ref = match(lam, np.linalg.eigvals(a))
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-7 * np.abs(ref).max())


def test_point_sampler_draws_a_latin_hypercube_once(monkeypatch):
    from droopdesign.pipeline.sweep import PointSampler, sampling

    config = _config(
        'method = "lhs"\nsamples = 50\nseed = 4',
        [_axis("kp", min=1e-4, max=3e-3, spacing="log"), _axis("load_scale", min=0.9, max=1.1)],
    )
    plan = plan_sweep(config, chunk_size=7)
    whole = point_values(plan, 0, 50)
    drawn = []
    real = sampling.lhs_unit
    monkeypatch.setattr(sampling, "lhs_unit", lambda *a: drawn.append(a) or real(*a))
    sampler = PointSampler(plan)
    parts = [sampler.values(*plan.chunk_range(k)) for k in range(plan.n_chunks)]
    assert len(drawn) == 1
    np.testing.assert_array_equal(np.concatenate(parts), whole)
    # strata: one point per 1/50 of each unit axis (the load scale is linear)
    u = (whole[:, 0] - 0.9) / 0.2
    assert sorted(np.floor(u * 50).astype(int)) == list(range(50))


def test_prepared_cache_reuses_and_bounds(monkeypatch):
    from droopdesign.pipeline.sweep import chunk as chunk_mod
    from droopdesign.pipeline.sweep import chunk_jobs

    config = _config(
        "",
        [
            _axis("load_scale", values=[0.95, 1.0, 1.05]),
            _axis("kp", min=2e-4, max=2e-3, points=4, spacing="log"),
        ],
    )
    plan = plan_sweep(config, chunk_size=3)  # op groups of 4 points cross the chunk edges
    prepared = []
    real = chunk_mod.prepare_evaluator
    monkeypatch.setattr(
        chunk_mod, "prepare_evaluator", lambda c, f: prepared.append(f) or real(c, f)
    )
    cache = chunk_mod.PreparedCache(size=2)
    tables = [chunk_mod.evaluate_chunk(job, cache) for job in chunk_jobs(plan, range(4), None)]
    assert len(prepared) == 3 and len(cache) == 2  # one per operating point, two kept
    fresh = [chunk_mod.evaluate_chunk(job) for job in chunk_jobs(plan, range(4), None)]
    assert len(prepared) == 3 + 6  # without a shared cache: one per (chunk, operating point)
    for a, b in zip(tables, fresh, strict=True):
        assert a.equals(b)


def test_a_sweep_without_operating_point_axes_is_prepared_once(monkeypatch, tmp_path):
    from droopdesign.pipeline.sweep import chunk as chunk_mod
    from droopdesign.pipeline.sweep import chunk_jobs, shared_evaluator

    config = _config(
        "",
        [
            _axis("kp", min=2e-4, max=2e-3, points=4, spacing="log"),
            _axis("wf", values=[40.0, 120.0]),
        ],
    )
    plan = plan_sweep(config, chunk_size=3)
    prepared = []
    real = chunk_mod.prepare_evaluator
    monkeypatch.setattr(
        chunk_mod, "prepare_evaluator", lambda c, f: prepared.append(f) or real(c, f)
    )
    shared = shared_evaluator(plan)
    jobs = list(chunk_jobs(plan, range(plan.n_chunks), None, shared))
    assert all(job.prepared is shared for job in jobs)
    tables = [chunk_mod.evaluate_chunk(job) for job in jobs]
    assert prepared == []  # every task used the run's evaluator
    own = [chunk_mod.evaluate_chunk(job) for job in chunk_jobs(plan, range(plan.n_chunks), None)]
    assert len(prepared) == plan.n_chunks
    for a, b in zip(tables, own, strict=True):
        assert a.equals(b)


def test_resume_recomputes_a_damaged_chunk(tmp_path):
    """A chunk file cut short after it was written (disk full, a copy interrupted) is found on
    resume and computed again: the resumed table equals the uninterrupted one."""
    from droopdesign.pipeline.sweep.store import chunk_path

    config = _config(
        "",
        [
            _axis("kp", min=2e-4, max=2e-3, points=4, spacing="log"),
            _axis("wf", min=30.0, max=250.0, points=5),
        ],
    )
    ref = run_sweep(config, tmp_path / "ref", workers=1, chunk_size=6)
    out = tmp_path / "cut"
    run_sweep(config, out, workers=1, chunk_size=6)
    path = chunk_path(out, 1)
    path.write_bytes(path.read_bytes()[:40])
    again = run_sweep(config, out, workers=1)
    assert again.computed_chunks == 1 and again.resumed_chunks == ref.plan.n_chunks - 1
    assert load_results(again.plan, out).equals(load_results(ref.plan, tmp_path / "ref"))
