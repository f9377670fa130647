"""The contract every registered import format must meet (parametrized from the registry):
it claims its sample, its sample imports into a config the tool's reader accepts, whose
operating point is pandapower's power flow of the same net bus by bus, deterministically, and
an element no config key represents is refused by name. A new format registers a sample here.
"""

from __future__ import annotations

import pytest

from droopdesign.errors import ConfigError
from droopdesign.io.netimport import IMPORT_FORMATS, ImportOptions, import_format_for


def _json(tmp_path):
    import pandapower as pp
    from importnets import mixed_net

    path = tmp_path / "mixed.json"
    pp.to_json(mixed_net(), str(path))
    return str(path)


def _matpower(tmp_path):
    import pandapower as pp
    import pandapower.networks as pn
    from pandapower.converter.matpower import to_mpc

    net = pn.case4gs()
    pp.runpp(net, numba=False)
    path = tmp_path / "case4gs.mat"
    to_mpc(net, str(path))
    return str(path)


#: A sample source of every registered format.
SAMPLES = {"pandapower_json": _json, "matpower": _matpower, "builtin": lambda _: "cigre_lv"}

OPTS = ImportOptions(ext_grid="inverter")


def test_every_format_has_a_sample():
    assert set(SAMPLES) == set(IMPORT_FORMATS)


@pytest.mark.parametrize("name", tuple(IMPORT_FORMATS))
def test_import_format_contract(name, tmp_path):
    pp = pytest.importorskip("pandapower")
    from importnets import compare_voltages, user_flow

    from droopdesign.io.netimport import import_network
    from droopdesign.io.pandapower_net import net_to_document

    source = SAMPLES[name](tmp_path)
    fmt = import_format_for(source)
    assert fmt is IMPORT_FORMATS[name]
    result = import_network(source, OPTS)
    net = fmt.load(source)
    dv, dang, op = compare_voltages(result, user_flow(net))
    assert dv < 1e-7 and dang < 1e-5  # pu, deg
    s_max = max(abs(complex(i["p_w"], i["q_var"])) for i in result.document["inverters"])
    # the dispatch least squares behind coupling reactances (cigre_lv): 4e-8 of s_max measured
    assert max(abs(op.residual_p_w).max(), abs(op.residual_q_var).max()) < 1e-7 * s_max
    assert import_network(source, OPTS).document == result.document
    b = int(net.bus.index[0])
    hv = pp.create_bus(net, 20.0, name="t3 mv")
    lv = pp.create_bus(net, 0.4, name="t3 lv")
    pp.create_transformer3w(net, b, hv, lv, std_type="63/25/38 MVA 110/20/10 kV", name="T3")
    with pytest.raises(ConfigError, match=r"trafo3w\[0\] 'T3': a trafo3w element cannot be"):
        net_to_document(net, OPTS, name)
