"""The network corpus (benchmarks/networks.py, docs/networks.md): every net imports with the
options the import suggests, and its operating point is pandapower's own ``runpp`` of the
net (solved here, independently of the import) to 1e-6 pu in |V|, 1e-6 rad in angle and 1e-6
of the largest branch flow. Islands: a net with several is refused in one line naming them,
one is picked with --island, and an island without a slack is imported in droop mode."""

from __future__ import annotations

import math
import sys
from dataclasses import replace

import pytest
from clirun import ROOT, run_cli

sys.path.insert(0, str(ROOT / "benchmarks"))

pytest.importorskip("pandapower")
from networks import (  # noqa: E402
    CORPUS,
    compare,
    dense_eigenvalues,
    design_table,
    reference_net,
    write_source,
)

from droopdesign.io.netimport import ImportOptions, import_network  # noqa: E402

#: The corpus's criterion (issue 24): |V| (pu), angle (rad) and flows (of the largest).
TOL = 1e-6


def _params():
    for case in CORPUS:
        marks = [pytest.mark.slow] if case.slow else []
        if case.name.startswith("SimBench"):
            marks.append(pytest.mark.skipif(_no_simbench(), reason="simbench not installed"))
        yield pytest.param(case, id=case.name, marks=marks)


def _no_simbench() -> bool:
    try:
        import simbench  # noqa: F401
    except ImportError:
        return True
    return False


@pytest.mark.parametrize("case", list(_params()))
def test_corpus_net_reproduces_runpp(case, tmp_path):
    source = write_source(case, tmp_path)
    result = import_network(source, ImportOptions(**case.import_options()))
    d = compare(result, reference_net(case, source))
    assert d["dv_pu"] < TOL, d
    assert math.radians(d["dangle_deg"]) < TOL, d
    assert d["dflow_rel"] < TOL, d


def _imported_config(case, tmp_path):
    from droopdesign.config import build_config
    from droopdesign.io import toml
    from droopdesign.io.netimport import render

    result = import_network(write_source(case, tmp_path), ImportOptions(**case.import_options()))
    return build_config(toml.loads(render(result, "corpus")), "corpus"), result


@pytest.mark.parametrize("case", list(_params()))
def test_corpus_analyze_agrees_with_dense_eigenvalues(case, tmp_path):
    """``analyze``'s path at the default level (dense up to ``dense_max_states``, else the
    certified few modes) against LAPACK's eigenvalues of the level's A built densely: every
    mode it returns is one of A's and its decay rate is A's, to 1e-8 of A's spectral radius
    (a backward-stable eigenvalue is exact for A + E, ‖E‖ ≈ 1e-16·‖A‖; the few-modes path
    certifies its residuals far below this)."""
    import numpy as np

    from droopdesign.analysis.levels import level_analysis
    from droopdesign.model import system_from_config

    config, _ = _imported_config(case, tmp_path)
    modes = level_analysis(config, system_from_config(config), config.model.fidelity).modes
    dense = dense_eigenvalues(config)
    tol = 1e-8 * np.abs(dense).max()
    lam = np.asarray(modes.eigenvalues)
    near = np.array([int(np.argmin(np.abs(dense - z))) for z in lam])
    assert np.abs(dense[near] - lam).max() <= tol
    keep = np.ones(dense.size, bool)
    keep[near[np.asarray(modes.structural)]] = False
    assert modes.decay_rate == pytest.approx(-dense.real[keep].max(), abs=tol)


def _design_params():
    for case in CORPUS:
        marks = [pytest.mark.slow]
        if case.design is None:
            marks.append(pytest.mark.skip(reason=f"not designed in the tests: {case.why}"))
        if case.name.startswith("SimBench"):
            marks.append(pytest.mark.skipif(_no_simbench(), reason="simbench not installed"))
        yield pytest.param(case, id=case.name, marks=marks)


@pytest.mark.parametrize("case", list(_design_params()))
def test_corpus_design_ends_as_the_table_says(case, tmp_path):
    """The real CLI's design of the row (benchmarks/networks.py `design_table`: Δf and wf for
    the best damping at the default level, validated by phasor and EMT runs) ends in the
    table's status: a success passes both validations and improves the damping it designs
    for; a failure is the physics the row names (e.g. the lossless loops of case14)."""
    import json

    from droopdesign.io.netimport import render

    source = write_source(case, tmp_path)
    result = import_network(source, ImportOptions(**case.import_options()))
    cfg = tmp_path / "net.toml"
    cfg.write_text(render(result, "corpus"), encoding="utf-8")
    cfg.write_text(cfg.read_text(encoding="utf-8") + design_table(cfg), encoding="utf-8")
    out = tmp_path / "out"
    r = run_cli("design", str(cfg), "--json", "--figures", "none", "--out", str(out), timeout=900)
    assert r.stdout.strip(), r.stderr
    doc = json.loads(r.stdout)
    assert doc["status"] == case.design, (doc["reasons"], case.why)
    level = doc["objective"]["fidelity"]
    before, after = doc["margins"]["before"][level], doc["margins"]["after"][level]
    if case.design == "success":
        assert {k: v["verdict"] for k, v in doc["validation"].items()} == {
            "phasor": "pass",
            "emt": "pass",
        }
        assert after["min_damping_counted"] >= before["min_damping_counted"] - 1e-9
        assert after["decay_rate_all_1_s"] > 0
    elif case.design == "unstable_dynamic":
        assert after["decay_rate_all_1_s"] <= 0


def _two_islands():
    """A grid-fed feeder and, apart from it, a DER island without a slack: two sgens and a
    storage unit carrying its loads."""
    import pandapower as pp

    net = pp.create_empty_network(name="two islands")
    a = [pp.create_bus(net, 0.4, name=f"a{k}") for k in range(3)]
    b = [pp.create_bus(net, 0.4, name=f"b{k}") for k in range(4)]
    pp.create_ext_grid(net, a[0], name="grid")
    for f, t in ((0, 1), (1, 2)):
        pp.create_line_from_parameters(net, a[f], a[t], 0.2, 0.2, 0.08, 0.0, 0.3)
    for f, t in ((0, 1), (1, 2), (1, 3)):
        pp.create_line_from_parameters(net, b[f], b[t], 0.15, 0.2, 0.08, 0.0, 0.3)
    pp.create_load(net, a[2], p_mw=0.02, q_mvar=0.005)
    pp.create_load(net, b[2], p_mw=0.03, q_mvar=0.01)
    pp.create_load(net, b[3], p_mw=0.02, q_mvar=0.005)
    pp.create_sgen(net, b[0], p_mw=0.02, q_mvar=0.0, sn_mva=0.04, name="pv0")
    pp.create_sgen(net, b[3], p_mw=0.015, q_mvar=0.0, sn_mva=0.03, name="pv3")
    pp.create_storage(net, b[1], p_mw=-0.01, max_e_mwh=0.1, sn_mva=0.03, name="bat")
    return net


def test_two_islands_are_refused_in_one_line(tmp_path):
    import pandapower as pp

    path = tmp_path / "two.json"
    pp.to_json(_two_islands(), str(path))
    r = run_cli("import", str(path), "-o", str(tmp_path / "x.toml"), "--ext-grid", "inverter")
    assert r.returncode == 2
    (line,) = r.stderr.strip().splitlines()
    assert "the net has 2 islands with sources" in line and "--island K (1 to 2)" in line
    r = run_cli(
        "import",
        str(path),
        "-o",
        str(tmp_path / "a.toml"),
        "--ext-grid",
        "inverter",
        "--island",
        "1",
    )
    assert r.returncode == 0, r.stderr
    assert "operating point against pandapower's power flow" in r.stdout


def test_an_island_without_a_slack_is_droop_dispatched():
    """Island 2 (no ext_grid, no slack gen) becomes a droop-mode config: the set-points are
    the sgens' and the storage's p_mw, and the droop power flow shares the rest by kp: at
    the common frequency kp_i·(P_i − P0_i) is the same for every inverter, and the inverters
    supply the loads and the losses."""
    import numpy as np

    from droopdesign.config import build_config
    from droopdesign.io.pandapower_net import net_to_document
    from droopdesign.model import operating_point, system_from_config

    res = net_to_document(_two_islands(), ImportOptions(ext_grid="inverter", island=2), "x")
    doc = res.document
    assert doc["operating_point"] == {"mode": "droop"} and res.reference == {}
    assert {b["name"] for b in doc["buses"]} == {"b0", "b1", "b2", "b3"}
    p0 = {i["name"]: i["p_w"] for i in doc["inverters"]}
    assert p0 == pytest.approx({"pv0": 2e4, "bat": 1e4, "pv3": 1.5e4})
    assert any("no slack" in w for w in res.warnings)
    system = system_from_config(build_config(doc, "x"))
    op = operating_point(system)
    kp = np.array([i["kp"] for i in doc["inverters"]])
    shift = kp * (op.p_w - np.array([i["p_w"] for i in doc["inverters"]]))
    assert np.ptp(shift) < 1e-9 * 2 * np.pi * 50.0  # one frequency for all (rad/s, of ω0)
    y = np.asarray(system.network.load_admittance)
    load_p = float(np.sum(np.abs(op.bus_voltages) ** 2 * y.real))  # at their voltages
    assert load_p < op.p_w.sum() < 1.05 * load_p  # the loads plus the lines' losses


def test_stiff_sites_are_named_and_the_suggested_coupling_stabilizes_them(tmp_path):
    """CIGRE MV with its DER: 20-30 kVA inverters straight on 20 kV buses. The import names
    them (`droopdesign.io.stiff_sites`) and the default level is unstable there; with the
    coupling the hint suggests (0.1 pu, 0.01 pu) every mode is stable. case9's generators,
    on their own transformers' reactances, are not named."""
    import numpy as np

    from droopdesign.io.stiff_sites import stiff_sites_warning

    net = [c for c in CORPUS if c.name == "CIGRE MV, all DER"][0]
    bare = replace(net, options={"ext_grid": "inverter"})
    config, result = _imported_config(bare, tmp_path)
    (hint,) = [w for w in result.warnings if "stiff bus" in w]
    assert hint.startswith("9 of 10 inverters") and "--coupling-x-pu 0.1" in hint
    assert dense_eigenvalues(config).real.max() > 100.0  # unstable, far from marginal
    assert net.options["coupling_x_pu"] == 0.1 and net.options["coupling_r_pu"] == 0.01
    config, result = _imported_config(net, tmp_path)
    assert stiff_sites_warning(result.document) is None
    lam = dense_eigenvalues(config)
    structural = np.abs(lam) < 1e-9 * np.abs(lam).max()
    assert structural.sum() == 1 and lam.real[~structural].max() < -1e-3
    case9 = [c for c in CORPUS if c.name == "case9"][0]
    assert stiff_sites_warning(_imported_config(case9, tmp_path)[1].document) is None
