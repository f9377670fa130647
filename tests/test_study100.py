"""The 100-inverter study's feeder (benchmarks/feeder100_net.py): its import reproduces
pandapower's own power flow bus by bus at 100 inverters, with the coupling impedances the
study gives; the designed config (benchmarks/feeder100.py) carries the design record's gains."""

from __future__ import annotations

import math
import sys

import pytest
from clirun import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))


def test_feeder100_import_matches_pandapower_power_flow(tmp_path):
    pp = pytest.importorskip("pandapower")
    from feeder100_net import feeder_net
    from importnets import compare_voltages, constant_impedance_flow

    from droopdesign.io.netimport import ImportOptions, import_network

    net = feeder_net(100)
    opts = ImportOptions(coupling_x_pu=0.06, coupling_r_pu=0.015)
    path = tmp_path / "feeder100.json"
    pp.to_json(net, str(path))
    result = import_network(str(path), opts)
    doc = result.document
    assert len(doc["inverters"]) == 100 and len(doc["buses"]) == 133
    dv, dang, op = compare_voltages(result, constant_impedance_flow(net))
    assert dv < 1e-7  # pu, pandapower solved to 1e-9 MVA
    assert dang < 1e-5  # deg
    # the coupling impedance of each site, per unit of its own rating at 20 kV
    for inv in doc["inverters"]:
        z_base = 20e3**2 / inv["rating_va"]
        assert inv["coupling_x_ohm"] == pytest.approx(0.06 * z_base, rel=1e-12)
        assert inv["coupling_r_ohm"] == pytest.approx(0.015 * z_base, rel=1e-12)
        assert inv["kp"] == pytest.approx(2 * math.pi * 0.5 / inv["rating_va"], rel=1e-12)
    # the dispatch: every site the same share of its rating, the slack battery the rest
    shares = [
        inv["p_w"] / inv["rating_va"] for inv in doc["inverters"] if inv["name"].startswith("PV")
    ]
    assert max(shares) - min(shares) < 1e-9
    ref = constant_impedance_flow(net)
    total_p = sum(inv["p_w"] for inv in doc["inverters"])
    assert total_p == pytest.approx((ref.res_sgen.p_mw.sum() + ref.res_gen.p_mw.sum()) * 1e6)
    total_load = sum(b["load"]["p_w"] for b in doc["buses"] if "load" in b)
    assert abs(total_p / total_load - 1) < 0.02  # loads at nominal voltage, plus the losses
