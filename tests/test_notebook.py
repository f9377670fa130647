"""The example notebook runs as written (nbclient, the notebook's own kernel), and what it
shows agrees with the command line on the same network: its imported case analyzes to the
margins of the shipped configs/cigre_lv.toml (imported by the same rules), and its design is
validated."""

from __future__ import annotations

import re

import numpy as np
import pytest
from conftest import ROOT

NOTEBOOK = ROOT / "examples" / "quickstart.ipynb"


@pytest.mark.slow
def test_the_quickstart_notebook_runs(tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    monkeypatch.setenv("PYTHONPATH", str(ROOT))  # the kernel imports this checkout
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})  # fmt: skip
    client.execute()
    outputs = {
        k: "".join(o.get("text", "") + o.get("data", {}).get("text/plain", "") for o in c.outputs)
        for k, c in enumerate(nb.cells)
        if c.cell_type == "code"
    }
    text = "\n".join(outputs.values())
    assert "<Design 'CIGRE LV microgrid (islanded)': success" in text
    assert re.search(r"<Run 'CIGRE LV microgrid \(islanded\)': phasor.* PASS>", text)
    assert "Figure" in text and "# Designed by droopdesign" in text
    # the notebook's import is the shipped config's (droopdesign import cigre_lv --coupling-x-pu 0.1)
    import droopdesign as dd
    from droopdesign.io.cigre import cigre_lv_microgrid

    mine = dd.analyze(dd.from_pandapower(cigre_lv_microgrid(), coupling_x_pu=0.1))
    shipped = dd.analyze(ROOT / "configs" / "cigre_lv.toml")
    cols = ["min_damping", "decay_rate_1_s", "min_damping_all", "decay_rate_all_1_s"]
    assert np.allclose(mine.margins[cols], shipped.margins[cols], rtol=1e-9)
