"""``droopdesign import``: the imported config reproduces pandapower's own power flow, a
MATPOWER case survives the round trip, what cannot be represented is refused by name, and the
shipped CIGRE LV microgrid analyzes without pandapower."""

from __future__ import annotations

import json
import math
import sys

import pytest
from clirun import ROOT, run_cli

from droopdesign.errors import ConfigError
from droopdesign.io import toml
from droopdesign.io.netimport import INSTALL_HINT, ImportFormat, ImportOptions
from droopdesign.io.toml_write import dumps

CIGRE = ROOT / "configs" / "cigre_lv.toml"
MARKER = "# ---- Added by hand below this line"


def _pp():
    return pytest.importorskip("pandapower")


def test_import_reproduces_pandapowers_power_flow(tmp_path):
    pp = _pp()
    from importnets import compare_voltages, mixed_net, user_flow

    from droopdesign.io.netimport import import_network

    net = mixed_net()
    path = tmp_path / "mixed.json"
    pp.to_json(net, str(path))
    result = import_network(str(path), ImportOptions(ext_grid="inverter"))
    ref = user_flow(net)
    dv, dang, op = compare_voltages(result, ref)
    assert dv < 1e-7  # pu; the reference is solved to 1e-10 MVA
    assert dang < 1e-5  # deg, after the transformer's 150° shift
    assert max(abs(op.residual_p_w).max(), abs(op.residual_q_var).max()) < 1e-2  # W, var
    inv = {i["name"]: i for i in result.document["inverters"]}
    assert set(inv) == {"grid", "pv+bat", "diesel"}
    pv_bat = inv["pv+bat"]  # sgen 0.08 MW plus storage discharging 0.02 MW, ratings summed
    assert pv_bat["p_w"] == pytest.approx(0.1e6) and pv_bat["rating_va"] == pytest.approx(0.15e6)
    assert pv_bat["kp"] == pytest.approx(2 * math.pi * 0.5 / 0.15e6)  # 1 % of 50 Hz
    assert any("diesel" in w and "no sn_mva" in w for w in result.warnings)


@pytest.mark.parametrize("suffix", [".mat", ".m"])
def test_matpower_round_trip(tmp_path, suffix):
    pp = _pp()
    import pandapower.networks as pn
    from importnets import compare_voltages, user_flow, write_matpower_m
    from pandapower.converter.matpower import to_mpc

    from droopdesign.io.netimport import import_network

    net = pn.case9()
    pp.runpp(net, numba=False)
    path = tmp_path / f"case9{suffix}"
    if suffix == ".mat":
        to_mpc(net, str(path))
    else:
        pytest.importorskip("matpowercaseframes")
        write_matpower_m(to_mpc(net)["mpc"], path)
    result = import_network(str(path), ImportOptions(ext_grid="inverter"))
    doc = result.document
    assert doc["system"]["voltage_v"] == 345e3 and len(doc["buses"]) == 9
    ohm = sorted(
        (line.r_ohm_per_km * line.length_km, line.x_ohm_per_km * line.length_km)
        for line in net.line.itertuples()
    )
    got = sorted((line["r_ohm"], line["x_ohm"]) for line in doc["lines"])
    assert [v for rx in got for v in rx] == pytest.approx([v for rx in ohm for v in rx], rel=1e-9)
    dv, dang, _ = compare_voltages(result, user_flow(net))
    assert dv < 1e-7 and dang < 1e-5  # pu, deg: the dispatch least squares on a 50:1 referral
    gens = sorted(i["p_w"] for i in doc["inverters"] if "gen" in i["name"])
    assert gens == pytest.approx([85e6, 163e6])  # the case's dispatch


def test_unrepresentable_element_is_named(tmp_path):
    pp = _pp()
    from importnets import mixed_net

    net = mixed_net()
    lv = pp.create_bus(net, 0.4, name="b6")
    mv2 = pp.create_bus(net, 10.0, name="b7")
    pp.create_transformer3w(net, 1, mv2, lv, std_type="63/25/38 MVA 110/20/10 kV", name="T3")
    path = tmp_path / "t3.json"
    pp.to_json(net, str(path))
    out = tmp_path / "t3.toml"
    r = run_cli("import", str(path), "-o", str(out), "--ext-grid", "inverter")
    assert r.returncode == 2 and not out.exists()
    assert r.stderr.strip().splitlines() == [
        f"droopdesign: error: {path}: trafo3w[0] 'T3': a trafo3w element cannot be "
        "represented in a droopdesign config; pass --drop trafo3w to leave it out"
    ]
    from droopdesign.io.pandapower_net import net_to_document

    with pytest.raises(ConfigError, match=r"ext_grid\[0\] 'grid': an external grid has no place"):
        net_to_document(net, ImportOptions(drop=("trafo3w",)), "t3")
    opts = ImportOptions(ext_grid="inverter", drop=("trafo3w",))
    with pytest.raises(ConfigError, match=r"bus\[6\] 'b6': no source supplies this bus and 1 more"):
        net_to_document(net, opts, "t3")
    opts = ImportOptions(ext_grid="inverter", drop=("trafo3w", "isolated_buses"))
    res = net_to_document(net, opts, "t3")
    assert res.warnings[:2] == (
        "left out (--drop trafo3w): trafo3w[0] 'T3'",
        "left out (--drop isolated_buses): bus[6] 'b6', bus[7] 'b7'",
    )
    # T1's magnetizing sits at its star node (pandapower's T model)
    assert {b["name"] for b in res.document["buses"]} == {f"b{k}" for k in range(6)} | {"T1:star"}


def test_off_nominal_tap_is_an_ideal_transformer():
    """A tap off neutral: the transformer's line carries the ratio and the operating point is
    pandapower's with the tap; with --nominal-taps the tap is set to neutral before the power
    flow (warned), so the dispatch is the flow of the network the config holds."""
    _pp()
    from importnets import compare_voltages, mixed_net, user_flow

    from droopdesign.io.pandapower_net import net_to_document

    net = mixed_net()
    cols = ["tap_side", "tap_neutral", "tap_pos", "tap_step_percent", "tap_changer_type"]
    net.trafo.loc[0, cols] = ["hv", 0, 2, 2.5, "Ratio"]
    res = net_to_document(net, ImportOptions(ext_grid="inverter"), "x")
    (t1,) = [ln for ln in res.document["lines"] if ln["name"] == "T1"]
    assert t1["ratio"] == pytest.approx(1.05, rel=1e-12)  # (20·1.05/20)/(0.4/0.4)
    dv, dang, op = compare_voltages(res, user_flow(net))
    assert dv < 1e-7 and dang < 1e-5  # pu, deg: the dispatch least squares on a 50:1 referral
    res = net_to_document(net, ImportOptions(ext_grid="inverter", nominal_taps=True), "x")
    assert any("T1" in w and "neutral" in w for w in res.warnings)
    assert all("ratio" not in ln for ln in res.document["lines"])
    net.trafo.loc[0, "tap_pos"] = 0
    dv, dang, op = compare_voltages(res, user_flow(net))
    assert dv < 1e-7 and dang < 1e-5  # pu, deg: the dispatch least squares on a 50:1 referral
    s_max = max(abs(complex(i["p_w"], i["q_var"])) for i in res.document["inverters"])
    assert max(abs(op.residual_p_w).max(), abs(op.residual_q_var).max()) < 1e-7 * s_max


def test_zip_loads_are_sized_at_their_solved_voltage():
    """Loads with pandapower's ZIP fractions: the config's constant impedance draws, at the
    power-flow voltage (v_v), what pandapower's solution draws there, so the operating point
    is pandapower's. For a load alone at its bus (b2) that is ``res_load``; beside a source
    (b3: pv and bat) pandapower combines the fractions over the bus's net injection, which
    the import follows and warns about."""
    pp = _pp()
    from importnets import compare_voltages, mixed_net, user_flow

    from droopdesign.io.pandapower_net import net_to_document

    net = mixed_net()
    zip_ = {
        "const_z_p_percent": 30,
        "const_i_p_percent": 20,
        "const_z_q_percent": 50,
        "const_i_q_percent": 10,
    }
    pp.create_load(net, 2, p_mw=0.03, q_mvar=0.01, name="zip2", **zip_)
    pp.create_load(net, 3, p_mw=0.03, q_mvar=0.01, name="zip3", **zip_)
    res = net_to_document(net, ImportOptions(ext_grid="inverter"), "x")
    ref = user_flow(net)
    dv, dang, _ = compare_voltages(res, ref)
    assert dv < 1e-7 and dang < 1e-5  # pu, deg
    b2 = next(b for b in res.document["buses"] if b["name"] == "b2")
    v2 = float(ref.res_bus.vm_pu[2])
    assert b2["load"]["v_v"] == pytest.approx(v2 * 400.0, rel=1e-12)
    (i2,) = ref.load.index[ref.load.name == "zip2"]
    drawn = complex(ref.res_load.p_mw[i2], ref.res_load.q_mvar[i2]) * 1e6
    assert complex(b2["load"]["p_w"], b2["load"]["q_var"]) == pytest.approx(drawn, rel=1e-9)
    assert any(w.startswith("bus[3] 'b3': pandapower applies its loads' ZIP") for w in res.warnings)
    assert not any(w.startswith("bus[2]") for w in res.warnings)


def test_repeated_names_stay_unique():
    pp = _pp()
    from importnets import mixed_net

    from droopdesign.config import build_config
    from droopdesign.io.pandapower_net import net_to_document

    net = mixed_net()
    net.line["name"] = "cable"  # every line named alike
    pp.create_bus(net, 0.4, name="b5")  # a second bus named b5, behind a line
    pp.create_line_from_parameters(net, 5, 6, 0.02, 0.2, 0.08, 0.0, 0.2, name="cable")
    res = net_to_document(net, ImportOptions(ext_grid="inverter"), "x")
    names = [line["name"] for line in res.document["lines"]]
    assert names[:3] == ["cable", "cable #2", "cable #3"] and len(set(names)) == len(names)
    assert [b["name"] for b in res.document["buses"]][-3:] == ["b5", "b5 #6", "T1:star"]
    build_config(res.document, "x")


def test_a_file_that_is_no_net_is_bad_input(tmp_path):
    _pp()
    from droopdesign.io.netimport import import_network

    bad = tmp_path / "x.json"
    bad.write_text('{"a": 1}')
    with pytest.raises(ConfigError, match="not a pandapower JSON net"):
        import_network(str(bad))


def test_missing_pandapower_is_one_line(monkeypatch, capsys, tmp_path):
    fmt = ImportFormat("matpower", (".m",), "droopdesign_no_such_module:load", "")
    with pytest.raises(ConfigError, match=r"needs a package that is not installed"):
        fmt.load("case9.m")
    from droopdesign.cli.main import main

    src = tmp_path / "net.json"
    src.write_text("{}")
    monkeypatch.setitem(sys.modules, "pandapower", None)  # import pandapower raises
    assert main(["import", str(src), "-o", str(tmp_path / "x.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and INSTALL_HINT in err[0] and str(src) in err[0]


def test_toml_writer_reads_back():
    doc = {
        "system": {"name": 'a "q" \\ ü\tz', "frequency_hz": 50.0, "voltage_v": 400},
        "buses": [{"name": "x", "load": {"p_w": 1e-05, "q_var": -2.5}}, {"name": "y"}],
    }
    assert toml.loads(dumps(doc, ["header"])) == doc


def test_shipped_cigre_lv_analyzes(tmp_path):
    r = run_cli("analyze", str(CIGRE), "--json", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rec = json.loads(r.stdout)
    op = rec["operating_point"]
    # pandapower's dispatch is a power flow solution of the tool's own model (0.01 W of 690 kW)
    res = [abs(x) for inv in op["inverters"] for x in (inv["residual_p_w"], inv["residual_q_var"])]
    assert len(op["inverters"]) == 8 and max(res) < 0.05
    eig = [e for e in rec["eigenvalues"] if not e["structural"]]
    assert max(e["re"] for e in eig) < -12.0  # stable, least decay 12.9 1/s (docs/import.md)


def _leaves(doc, key=""):
    """(dotted key, value) of every scalar in a document, in order."""
    if isinstance(doc, dict):
        return [leaf for k, v in doc.items() for leaf in _leaves(v, f"{key}.{k}")]
    if isinstance(doc, list):
        return [leaf for i, v in enumerate(doc) for leaf in _leaves(v, f"{key}[{i}]")]
    return [(key, doc)]


def test_shipped_cigre_lv_regenerates():
    _pp()
    from droopdesign.io.netimport import import_network, render

    text = CIGRE.read_text(encoding="utf-8")
    imported = text[: text.index(MARKER)].rstrip("\n") + "\n"
    cmd = imported.splitlines()[0].removeprefix("# Imported by: ")
    assert cmd == "droopdesign import cigre_lv -o configs/cigre_lv.toml --coupling-x-pu 0.1"
    result = import_network("cigre_lv", ImportOptions(coupling_x_pu=0.1))
    fresh_leaves, shipped_leaves = (
        _leaves(toml.loads(render(result, cmd))),
        _leaves(toml.loads(imported)),
    )
    assert [k for k, _ in fresh_leaves] == [k for k, _ in shipped_leaves]
    for (key, a), (_, b) in zip(fresh_leaves, shipped_leaves, strict=True):
        # the dispatch comes from pandapower's Newton solve: equal to its tolerance, not bit for bit
        assert a == (pytest.approx(b, rel=1e-9, abs=1e-3) if isinstance(b, float) else b), key
    from importnets import compare_voltages, user_flow

    from droopdesign.io.cigre import cigre_lv_microgrid

    # the coupling reactances leave the bus voltages pandapower's (the PCCs are the buses)
    dv, dang, _ = compare_voltages(result, user_flow(cigre_lv_microgrid()))
    assert dv < 1e-7 and dang < 1e-5
