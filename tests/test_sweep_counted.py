"""Counted-mode margins: the batched evaluator's droop/voltage shares and counted margins equal
per-design modal analyses, a ``margins = "counted"`` sweep stores them, and bad keys are named.

A mode counts when the droop and voltage states carry at least ``count_min_share`` of its
participation (`Modes.selected`); the batch computes that from its own eigenvectors. The
references here are `modal_analysis` of each design's A (scipy's left and right vectors) and an
independent participation computation written below (numpy's eig on the full A, left vectors by
inversion, the polar states built here).
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from droopdesign.analysis import BatchEvaluator, modal_analysis
from droopdesign.analysis.levels import level_analysis
from droopdesign.config import parse_config
from droopdesign.errors import ConfigError, InputError
from droopdesign.model import Gains, operating_point, state_matrix, system_from_config
from droopdesign.model.dynamic import build_dynamic_model, dynamic_network
from droopdesign.pipeline import load_results, plan_sweep, run_sweep
from droopdesign.pipeline.sweep import COUNTED_COLUMNS

ROOT = Path(__file__).resolve().parents[1]


def _base(name: str) -> str:
    text = (ROOT / "configs" / name).read_text()
    return text[: text.index("\n[simulation]\n") + 1]


CASE1 = _base("paper_case1.toml")
COUPLING = _base("paper_case1_coupling.toml")
SHARE = 0.1


def _gains(seed: int, batch: int, n: int = 3):
    rng = np.random.default_rng(seed)
    kp = 10 ** rng.uniform(-4.0, -3.0, (batch, n))
    kv = 10 ** rng.uniform(-4.0, -3.0, (batch, n))
    wf = rng.uniform(20.0, 200.0, (batch, n))
    return kp, kv, wf


def _reference_shares(a: np.ndarray, e: np.ndarray, v0: np.ndarray) -> tuple:
    """Eigenvalues and droop+voltage shares of A, computed here from scratch.

    Right vectors by numpy's eig of the full A, left ones by inversion; the first 3n states are
    rewritten as [ω, angle, |e|] per inverter (angle = atan2(e_q, e_d), linearized), and the
    structural mode (most aligned with v0) is dropped.
    """
    lam, vr = np.linalg.eig(a)
    wl = np.linalg.inv(vr)  # rows: left vectors
    n = e.size
    t = np.eye(a.shape[0])
    for i in range(n):
        mag, c, s = abs(e[i]), e[i].real / abs(e[i]), e[i].imag / abs(e[i])
        d, q = 3 * i + 1, 3 * i + 2
        t[d, d], t[d, q] = -s / mag, c / mag  # Δangle
        t[q, d], t[q, q] = c, s  # Δ|e|
    p = np.abs((wl @ np.linalg.inv(t)).T * (t @ vr))  # [state, mode]
    share = p[: 3 * n].sum(axis=0) / p.sum(axis=0)
    align = np.abs(vr.conj().T @ v0) / np.linalg.norm(vr, axis=0)
    keep = np.arange(lam.size) != np.argmax(align)
    return lam[keep], share[keep]


def _matched(lam_batch: np.ndarray, lam_ref: np.ndarray) -> np.ndarray:
    """Index into `lam_batch` of the nearest eigenvalue to each of `lam_ref` (one to one)."""
    idx = np.array([int(np.argmin(np.abs(lam_batch - x))) for x in lam_ref])
    assert np.unique(idx).size == idx.size
    return idx


def _check_design(res, b: int, modes, a: np.ndarray, e: np.ndarray, v0: np.ndarray) -> None:
    """Batch design `b` against `modal_analysis` (`modes`) and the from-scratch shares."""
    zeta, decay = modes.margins(min_share=SHARE)
    assert res.min_damping_counted[b] == pytest.approx(zeta, rel=1e-8, abs=1e-10)
    assert res.decay_rate_counted[b] == pytest.approx(decay, rel=1e-8, abs=1e-8)
    lam = np.asarray(modes.eigenvalues)
    sel = modes.selected(min_share=SHARE)
    least = lam[sel][np.argmax(lam[sel].real)]
    assert res.least_counted[b].real == pytest.approx(least.real, rel=1e-8, abs=1e-8)
    assert res.least_counted[b].imag == pytest.approx(abs(least.imag), rel=1e-8, abs=1e-6)
    # every mode's share, against modal_analysis and against the independent computation
    ns = ~np.asarray(modes.structural)
    want = np.asarray(modes.group_participation)[ns, :2].sum(axis=1)
    got = np.asarray(res.droop_share)[b, 1:][_matched(res.eigenvalues[b, 1:], lam[ns])]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    lam_r, share_r = _reference_shares(a, e, v0)
    got = np.asarray(res.droop_share)[b, 1:][_matched(res.eigenvalues[b, 1:], lam_r)]
    np.testing.assert_allclose(got, share_r, rtol=0, atol=1e-8)
    assert np.isnan(res.droop_share[b, 0])  # the structural mode has none


@pytest.mark.parametrize("text", [CASE1, COUPLING], ids=["case1", "coupling"])
def test_dynamic_dispatch_counted_equals_modal_analysis(text):
    config = parse_config(text)
    system = system_from_config(config)
    dm = build_dynamic_model(config, system, node_capacitance_f=config.model.node_capacitance_f)
    ev = BatchEvaluator.prepare(system, dynamic=dm)
    kp, kv, wf = _gains(3, 8)
    res = ev.evaluate(kp, kv, wf, return_a=False, count_min_share=SHARE)
    plain = ev.evaluate(kp, kv, wf, return_a=False)
    assert plain.count_min_share is None and plain.min_damping_counted is None
    assert res.count_min_share == SHARE
    np.testing.assert_allclose(res.min_damping, plain.min_damping, rtol=1e-9)
    n = system.n
    for b in range(kp.shape[0]):
        a = dm.state_matrix(Gains(kp=kp[b], kv=kv[b], wf=wf[b]))
        modes = modal_analysis(
            a,
            dm.op.e,
            system.network.inverter_names,
            structural=dm.structural_vector(),
            extra_states=dm.state_names[3 * n :],
        )
        _check_design(res, b, modes, a, dm.op.e, dm.structural_vector())


def test_epll_level_counted_equals_modal_analysis():
    """At dynamic_network_epll the E-PLL states count as measurement, not droop/voltage."""
    from droopdesign.model.dynamic_epll import build_epll_model

    config = parse_config(CASE1)
    system = system_from_config(config)
    em = build_epll_model(config, system)
    kp, kv, wf = _gains(9, 4)
    res = BatchEvaluator.prepare(system, dynamic=em).evaluate(kp, kv, wf, count_min_share=SHARE)
    n = system.n
    for b in range(kp.shape[0]):
        a = np.asarray(res.a[b])
        modes = modal_analysis(
            a,
            em.op.e,
            system.network.inverter_names,
            structural=em.structural_vector(),
            extra_states=em.state_names[3 * n :],
        )
        _check_design(res, b, modes, a, em.op.e, em.structural_vector())


def test_coupling_counted_differs_from_all_modes():
    """With a coupling impedance and the 1 µF node capacitance at the PCCs, its resonances
    (ζ ≈ 0.001 near 43 000 rad/s) set the all-mode damping; the counted margin is the droop
    modes' (ζ ≈ 0.33 at the config)."""
    config = parse_config(COUPLING)
    system = system_from_config(config)
    dm = build_dynamic_model(config, system, node_capacitance_f=1e-6)
    g = system.gains
    res = BatchEvaluator.prepare(system, dynamic=dm).evaluate(
        g.kp[None], g.kv[None], g.wf[None], count_min_share=SHARE
    )
    assert res.min_damping[0] < 0.002
    assert abs(res.eigenvalues[0]).max() > 4e4
    assert res.min_damping_counted[0] == pytest.approx(0.3337, abs=5e-4)
    assert res.decay_rate_counted[0] == pytest.approx(35.035, abs=5e-3)
    assert abs(res.least_counted[0] - (-35.035 + 98.979j)) < 5e-3


@pytest.mark.parametrize("mode", ["dispatch", "droop"])
def test_quasi_static_counted_equals_modal_analysis(mode):
    config = parse_config(CASE1.replace('mode = "dispatch"', f'mode = "{mode}"'))
    system = system_from_config(config)
    kp, kv, wf = _gains(5, 6)
    res = BatchEvaluator.prepare(system).evaluate(kp, kv, wf, count_min_share=SHARE)
    assert res.ok.all()
    for b in range(kp.shape[0]):
        s = system.with_gains(Gains(kp=kp[b], kv=kv[b], wf=wf[b]))
        op = operating_point(s)
        a = state_matrix(
            op.e, s.network.y_reduced, kp[b], kv[b] / s.basis_scale, wf[b], s.network.measure
        )
        modes = modal_analysis(a, op.e, s.network.inverter_names)
        v0 = np.zeros(a.shape[0])
        v0[1::3], v0[2::3] = -op.e.imag, op.e.real
        _check_design(res, b, modes, a, op.e, v0)


def test_dynamic_droop_counted_equals_modal_analysis_and_failures_are_nan():
    config = parse_config(CASE1.replace('mode = "dispatch"', 'mode = "droop"'))
    # Q0 = 0: each inverter's Q is kvar away from its set-point, so a large kv fails
    config = replace(config, inverters=tuple(replace(i, q_var=0.0) for i in config.inverters))
    system = system_from_config(config)
    ev = BatchEvaluator.prepare(system, dynamic=dynamic_network(config))
    kp, kv, wf = _gains(7, 4)
    kv[1] = 5.0  # collapses the voltage: no operating point
    res = ev.evaluate(kp, kv, wf, count_min_share=SHARE)
    assert res.ok.tolist() == [True, False, True, True]
    assert np.isnan(res.min_damping_counted[1]) and np.isnan(res.decay_rate_counted[1])
    assert np.isnan(res.least_counted[1]) and np.isnan(res.droop_share[1]).all()
    for b in (0, 2, 3):
        cfg = replace(
            config,
            inverters=tuple(
                replace(inv, kp=kp[b, j], kv=kv[b, j], wf=wf[b, j])
                for j, inv in enumerate(config.inverters)
            ),
        )
        dyn = level_analysis(cfg, system_from_config(cfg), "dynamic_network")
        dm = dyn.model
        _check_design(res, b, dyn.modes, dm.state_matrix(), dm.op.e, dm.structural_vector())


def test_count_min_share_out_of_range():
    system = system_from_config(parse_config(CASE1))
    ev = BatchEvaluator.prepare(system)
    with pytest.raises(ValueError, match="count_min_share"):
        ev.evaluate(np.full(1, 5e-4), np.full(1, 5e-4), np.full(1, 75.4), count_min_share=0.0)


# -- sweeps ------------------------------------------------------------------------------------

SWEEP = """[sweep]
method = "grid"
fidelity = "dynamic_network"
eigenvalues = false
{extra}
[[sweep.axes]]
param = "kp"
values = [3e-4, 1e-3, 2.5e-3]

[[sweep.axes]]
param = "wf"
values = [40.0, 120.0]
"""


# the sweeps below test the margins where the 1 µF node capacitance at the PCCs sets the all-mode
# damping (its resonances; with the PCCs eliminated, the default, there are none)
COUPLING_1UF = COUPLING + "\n[model]\nnode_capacitance_f = 1e-6\n"


def _sweep_config(extra: str, base: str = COUPLING_1UF):
    return parse_config(base + SWEEP.format(extra=extra), "sweep.toml")


def test_counted_sweep_columns_equal_per_point_analysis(tmp_path):
    config = _sweep_config('margins = "counted"\ncount_min_share = 0.2')
    run = run_sweep(config, tmp_path / "s", workers=1)
    plan = run.plan
    assert plan.spec.count_min_share == 0.2
    cols = list(plan.columns)
    assert cols[cols.index("least_im") + 1 :][:4] == list(COUNTED_COLUMNS)
    t = load_results(plan, tmp_path / "s")
    assert t.num_rows == 6
    data = {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}
    assert data["ok"].all()
    for k in range(t.num_rows):
        cfg = replace(
            config,
            sweep=None,
            inverters=tuple(
                replace(i, kp=float(data["kp"][k]), wf=float(data["wf"][k]))
                for i in config.inverters
            ),
        )
        modes = level_analysis(cfg, system_from_config(cfg), "dynamic_network").modes
        zeta, decay = modes.margins(min_share=0.2)
        assert data["min_damping_counted"][k] == pytest.approx(zeta, rel=1e-8)
        assert data["decay_rate_counted"][k] == pytest.approx(decay, rel=1e-8)
        lam = np.asarray(modes.eigenvalues)
        sel = modes.selected(min_share=0.2)
        least = lam[sel][np.argmax(lam[sel].real)]
        assert data["least_counted_re"][k] == pytest.approx(least.real, rel=1e-8)
        assert data["least_counted_im"][k] == pytest.approx(abs(least.imag), rel=1e-8, abs=1e-6)
        assert data["min_damping"][k] == pytest.approx(modes.min_damping, rel=1e-6)
        # a subset's minimum; at kp ≤ 1e-3 the all-mode margin is a node resonance's (ζ < 0.01),
        # far below the droop modes' (at kp = 2.5e-3 a droop pair is unstable: both negative)
        assert data["min_damping"][k] <= data["min_damping_counted"][k]
        if data["kp"][k] <= 1e-3:
            assert data["min_damping"][k] < 0.01 < 0.1 < data["min_damping_counted"][k]
        else:
            assert data["min_damping_counted"][k] < 0 and not data["stable"][k]

    from droopdesign.report.sweep import sweep_summary, write_sweep_report

    paths = write_sweep_report(plan, tmp_path / "s")
    assert (tmp_path / "s" / "stability_map.png") in paths
    summary = json.loads((tmp_path / "s" / "summary.json").read_text())
    assert summary["margins"] == "counted" and summary["count_min_share"] == 0.2
    best = summary["best_min_damping_counted"]
    assert best["min_damping_counted"] == pytest.approx(np.max(data["min_damping_counted"]))
    assert sweep_summary(plan, tmp_path / "s")["best_decay_rate_counted"]["decay_rate_counted"] == (
        pytest.approx(np.max(data["decay_rate_counted"]))
    )


def test_margins_key_is_part_of_the_definition(tmp_path):
    plain = _sweep_config("")
    counted = _sweep_config('margins = "counted"')
    other = _sweep_config('margins = "counted"\ncount_min_share = 0.3')
    explicit_all = _sweep_config('margins = "all"')
    p_plain, p_counted, p_other = (plan_sweep(c) for c in (plain, counted, other))
    assert plan_sweep(explicit_all).digest == p_plain.digest  # stored "all" sweeps resume
    assert len({p_plain.digest, p_counted.digest, p_other.digest}) == 3
    assert not set(COUNTED_COLUMNS) & set(p_plain.columns)
    run_sweep(plain, tmp_path / "s", workers=1)
    with pytest.raises(InputError, match="--restart"):
        run_sweep(counted, tmp_path / "s", workers=1)
    run = run_sweep(counted, tmp_path / "s", workers=1, restart=True)
    assert run.computed_points == 6
    assert set(COUNTED_COLUMNS) <= set(load_results(run.plan, tmp_path / "s").column_names)


@pytest.mark.parametrize(
    ("extra", "key", "rule"),
    [
        ('margins = "droop"', "sweep.margins", "all"),
        ("margins = true", "sweep.margins", ""),
        ('margins = "counted"\ncount_min_share = 0.0', "sweep.count_min_share", "> 0"),
        ('margins = "counted"\ncount_min_share = 1.5', "sweep.count_min_share", "≤ 1"),
        ('margins = "counted"\ncount_min_share = "a"', "sweep.count_min_share", "number"),
        ("count_min_share = 0.2", "sweep.count_min_share", "margins = 'counted'"),
    ],
)
def test_bad_margins_keys_name_the_key(extra, key, rule):
    with pytest.raises(ConfigError) as err:
        _sweep_config(extra)
    assert err.value.key == key
    assert rule in err.value.rule


def test_cli_exit_code_2_names_the_key(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(COUPLING + SWEEP.format(extra='margins = "counted"\ncount_min_share = -1'))
    proc = subprocess.run(
        [sys.executable, "-m", "droopdesign", "sweep", str(path), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "sweep.count_min_share" in proc.stderr
