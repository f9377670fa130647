"""Sweeps at the ``dynamic_network_epll`` level: the batched (deflated) eigenvalues of the E-PLL
model equal ``np.linalg.eigvals`` of a freshly built model at sampled points, the structural
deflation holds for its basis, the per-point simulation is EMT with the level's E-PLLs, and the
combinations the level does not support are configuration errors naming the key."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from refmodel import match

from droopdesign.config import LoadSpec, parse_config
from droopdesign.errors import ConfigError
from droopdesign.model import system_from_config
from droopdesign.model.dynamic_epll import build_epll_model, epll_spec
from droopdesign.pipeline import load_results, plan_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[1]
SWEEP_CASE = (ROOT / "configs" / "paper_case1_sweep.toml").read_text()
BASE = SWEEP_CASE[: SWEEP_CASE.index("\n[sweep]\n") + 1]
CASE1 = (ROOT / "configs" / "paper_case1.toml").read_text().split("[design]")[0]
AXES = """
[[sweep.axes]]
param = "load_scale"
bus = "2"
values = [1.0, 1.2]

[[sweep.axes]]
param = "kp"
min = 2e-4
max = 1.5e-3
points = 4
spacing = "log"

[[sweep.axes]]
param = "wf"
inverter = "DG2"
min = 20.0
max = 300.0
points = 3
spacing = "log"
"""


def _config(sweep: str, base: str = BASE, axes: str = AXES):
    return parse_config(base + "[sweep]\n" + sweep + "\n" + axes, "sweep-epll.toml")


def _reference_a(config, row: dict) -> np.ndarray:
    """A of a point's config built here: bus 2's load scaled, the gains set, a fresh model."""
    scale = row["load_scale@2"]
    buses = tuple(
        replace(b, load=LoadSpec(b.load.p_w * scale, b.load.q_var * scale)) if b.name == "2" else b
        for b in config.buses
    )
    invs = tuple(
        replace(i, kp=row["kp"], wf=row["wf@DG2"] if i.name == "DG2" else i.wf)
        for i in config.inverters
    )
    cfg = replace(config, buses=buses, inverters=invs)
    system = system_from_config(cfg)
    em = build_epll_model(cfg, system, node_capacitance_f=cfg.model.node_capacitance_f)
    return em.state_matrix()


def test_epll_sweep_eigenvalues_equal_eigvals_of_a_fresh_model(tmp_path):
    config = _config('fidelity = "dynamic_network_epll"')
    run = run_sweep(config, tmp_path / "s", workers=1, chunk_size=9)
    assert run.plan.n_modes == 75
    table = load_results(run.plan, tmp_path / "s")
    rows = table.to_pylist()
    assert len(rows) == 24 and all(r["status"] == "ok" for r in rows)
    # the two load levels are prepared once each (the outer axis), a chunk spans both
    assert [r["load_scale@2"] for r in rows[:12]] == [1.0] * 12
    stable = [r["stable"] for r in rows]
    assert any(stable) and not all(stable)  # the sample crosses the level's stability edge
    for row in rows[::5]:
        a = _reference_a(config, row)
        want = np.linalg.eigvals(a)
        got = np.array([complex(row[f"re_{k}"], row[f"im_{k}"]) for k in range(75)])
        assert got[0] == 0  # the deflated structural mode
        g, w = match(got, want)
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-9 * np.max(np.abs(want)))
        rest = np.delete(want, np.argmin(np.abs(want)))
        assert row["decay_rate"] == pytest.approx(-np.max(rest.real), rel=1e-8, abs=1e-8)
        assert row["min_damping"] == pytest.approx(
            np.min(-rest.real / np.abs(rest)), rel=1e-8, abs=1e-10
        )


def test_structural_deflation_holds_for_the_epll_basis():
    config = _config('fidelity = "dynamic_network_epll"')
    system = system_from_config(config)
    em = build_epll_model(config, system, node_capacitance_f=config.model.node_capacitance_f)
    v0 = em.structural_vector()
    basis = np.asarray(em.affine().basis)
    for b in basis:  # every part of A maps the common rotation to 0, whatever the gains
        assert np.linalg.norm(b @ v0) <= 1e-12 * max(np.linalg.norm(b), 1.0) * np.linalg.norm(v0)
    # ... so A(gains)·v0 = 0 at random gains, and eig(A) = {0} ∪ eig of the deflated block
    rng = np.random.default_rng(3)
    from droopdesign.analysis import BatchEvaluator
    from droopdesign.model.system import Gains

    kp = rng.uniform(1e-4, 2e-3, (3, 3))
    kv = rng.uniform(1e-4, 2e-3, (3, 3))
    wf = rng.uniform(10.0, 500.0, (3, 3))
    res = BatchEvaluator.prepare(em.system, dynamic=em).evaluate(kp, kv, wf)
    for b in range(3):
        a = em.state_matrix(Gains(kp=kp[b], kv=kv[b], wf=wf[b]))
        assert np.linalg.norm(a @ v0) <= 1e-12 * np.linalg.norm(a) * np.linalg.norm(v0)
        want = np.linalg.eigvals(a)
        g, w = match(np.asarray(res.eigenvalues)[b], want)
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-9 * np.max(np.abs(want)))


def test_epll_sweep_simulates_with_emt_and_the_levels_eplls():
    base = CASE1.replace('measurement = "epll"', 'measurement = "lowpass"')
    sweep = 'fidelity = "dynamic_network_epll"\nsimulate = true\nsimulate_backend = "emt"'
    plan = plan_sweep(_config(sweep, base=base))
    sc = plan.scenario
    assert (sc.backend, sc.measurement, sc.fidelity) == ("emt", "epll", "dynamic_network_epll")
    assert sc.epll == epll_spec(plan.config)
    # below the E-PLL level EMT measures with the low-pass, as the sweep's A assumes
    low = plan_sweep(_config(sweep.replace("_epll", ""), base=CASE1)).scenario
    assert (low.backend, low.measurement) == ("emt", "lowpass")
    assert plan.digest != plan_sweep(_config(sweep.replace("_epll", ""), base=base)).digest
    # the phasor backend integrates the E-PLL level with the same E-PLLs
    ph = plan_sweep(_config(sweep.replace('simulate_backend = "emt"', ""), base=base)).scenario
    assert (ph.backend, ph.measurement, ph.fidelity) == ("phasor", "epll", "dynamic_network_epll")
    assert ph.epll == epll_spec(plan.config)


@pytest.mark.parametrize(
    ("sweep", "base", "key"),
    [
        (
            'fidelity = "dynamic_network_epll"',
            BASE.replace('"dispatch"', '"droop"'),
            "sweep.fidelity",
        ),
        ('fidelity = "dynamic_network_eppl"', BASE, "sweep.fidelity"),
    ],
)
def test_bad_epll_sweeps_name_the_key(sweep, base, key):
    with pytest.raises(ConfigError) as exc:
        plan_sweep(_config(sweep, base=base))
    assert exc.value.key == key and "dynamic_network_epll" in exc.value.rule


def test_the_levels_eplls_are_part_of_the_sweep_definition():
    sweep = 'fidelity = "dynamic_network_epll"'
    faster = BASE.replace(
        "[operating_point]",
        '[model]\nfidelity = "dynamic_network_epll"\nepll = { k1 = 400.0 }\n\n[operating_point]',
    )
    h0 = BASE.replace(
        "[operating_point]",
        '[model]\nfidelity = "dynamic_network_epll"\nepll_harmonics = 0\n\n[operating_point]',
    )
    plans = [plan_sweep(_config(sweep, base=b)) for b in (BASE, faster, h0)]
    assert len({p.digest for p in plans}) == 3
    assert [p.n_modes for p in plans] == [75, 75, 39]
    # so a sweep resumed with other E-PLLs is refused (its digest differs), not mixed
    assert plans[0].definition["epll"]["k1"] == 200.0 and plans[1].definition["epll"]["k1"] == 400.0
