"""The faster paths of issue 26, each against the path it replaced: a sweep chunk's columns
built from numpy buffers (no pandas) against pyarrow's own conversion, the mode sort against
the two-key lexsort, the single-precision screen of a design's starts against the double one,
and the polish of only the starts near the best against polishing every start."""

from __future__ import annotations

import sys

import numpy as np
import pyarrow as pa
import pytest
from netgen import random_network_doc, to_toml

from droopdesign.config.loader import parse_config
from droopdesign.design.base import latin_hypercube
from droopdesign.design.ipopt import IpoptMethod
from droopdesign.design.problem import design_problem
from droopdesign.pipeline.sweep.chunk import _sorted_modes
from droopdesign.pipeline.sweep.store import arrow_column, arrow_table

DESIGN = (
    '\n[design]\nkp = [0.0002, 0.001]\nwf = [20.0, 300.0]\nper_inverter = ["kp", "wf"]\n'
    'fidelity = "quasi_static"\nstarts = 2\n'
)


def _problem(seed: int, n_inv: int):
    doc = random_network_doc(np.random.default_rng(seed), "dispatch", n_inv)
    return design_problem(parse_config(to_toml(doc) + DESIGN, "random"))


@pytest.mark.parametrize(
    "values",
    [
        np.array([1.0 / 3.0, -0.0, np.nan, np.inf, -np.inf, 5e-324, 1e300]),
        np.arange(-3, 7, dtype=np.int64),
        np.array([True, False, True, True, False, False, False, True, True]),
        np.array(["ok", "", "no_operating_point", 'ü, "x"', "ok", ""], dtype=object),
        np.array(["ok"] * 7, dtype=object),
        np.array([], dtype=object),
    ],
)
def test_buffer_columns_equal_pyarrows_conversion(values):
    """Every column type a chunk writes (float64 with nan, ±inf, −0, int64, bool across a byte
    boundary, texts with commas, quotes and non-ASCII, one repeated text, none) equals what
    ``pa.array`` makes of it, bit for bit."""
    got = arrow_column(values)
    ref = pa.array(values.tolist(), pa.string()) if values.dtype == object else pa.array(values)
    assert got.type == ref.type and got.null_count == ref.null_count == 0
    if values.dtype == float:  # NaN is not equal to itself: compare the bits
        back = got.to_numpy(zero_copy_only=False)
        assert np.array_equal(back.view(np.uint64), values.view(np.uint64))
    else:
        assert got.equals(ref)


def test_a_chunk_table_needs_no_pandas(tmp_path):
    """A chunk's table and its Parquet file from numpy columns, in a fresh process: pandas (a
    0.3-0.5 s import in every pool worker) is never loaded."""
    import subprocess

    code = (
        "import sys, numpy as np\n"
        "from droopdesign.pipeline.sweep.store import arrow_table, write_chunk\n"
        "t = arrow_table({'point': np.arange(5), 'ok': np.ones(5, bool),"
        " 'status': np.array(['ok'] * 5, dtype=object), 're_0': np.linspace(0, 1, 5)})\n"
        f"write_chunk({str(tmp_path)!r}, 0, t)\n"
        "print('pandas' in sys.modules)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
    table = arrow_table({"a": np.arange(3.0), "s": np.array(["x", "y", "x"], dtype=object)})
    assert table.column_names == ["a", "s"] and table.column("s").to_pylist() == ["x", "y", "x"]


def test_mode_sort_equals_the_two_key_lexsort():
    """The sort of −λ (numpy orders complex numbers by real, then imaginary part) against the
    lexsort it replaced: the same order bit for bit, ties (rounded values), −0 and a row of
    NaN (a point without an operating point) included; column 0 (structural) kept."""
    rng = np.random.default_rng(11)
    lam = np.round(rng.standard_normal((500, 9)), 1) + 1j * np.round(
        rng.standard_normal((500, 9)), 1
    )
    lam[3] = np.nan
    lam[7, 4] = -0.0 + 0.0j
    lam[8, 2:5] = 0.5 - 0.5j
    rest = lam[:, 1:]
    order = np.lexsort((-rest.imag, -rest.real), axis=-1)
    ref = lam.copy()
    ref[:, 1:] = np.take_along_axis(rest, order, axis=1)
    assert np.array_equal(_sorted_modes(lam).view(np.uint64), ref.view(np.uint64))


def test_single_precision_screen_ranks_as_the_double():
    """The screen of a design's candidate starts in single precision against the double
    evaluation of the same 64 designs (30 inverters, 90 states): every loss within 1e-4 (ζ;
    sgeev's eigenvalues carry ~1e-7 relative error times their condition) and the same best
    design picked."""
    problem = _problem(37, 30)
    pool = latin_hypercube(64, problem.d, np.random.default_rng(0))
    double = problem.evaluate(pool).loss
    single = problem.evaluate(pool, screen=True).loss
    assert np.max(np.abs(single - double)) < 1e-4
    assert int(np.argmin(single)) == int(np.argmin(double))


def test_only_the_starts_near_the_best_are_polished():
    """A 10-inverter design (every start stalls): with the margin, a start further behind
    than it is not polished (and says so), the others are, the result is the polish-every-
    start result whenever that came from a polished start; with a margin of 1 (every start
    near) the result equals polishing every start (``polish_within = 0``)."""
    problem = _problem(17, 10)
    every = IpoptMethod(polish_within=0.0).solve(problem)
    near = IpoptMethod().solve(problem)
    wide = IpoptMethod(polish_within=1.0).solve(problem)
    assert wide.loss == every.loss and np.array_equal(wide.z, every.z)
    behind = [s.endswith("(not polished: behind the best start)") for s in near.info["statuses"]]
    assert not all(behind)
    best_every = int(np.argmin(every.info["start_losses"]))
    if not behind[best_every]:
        assert near.loss == pytest.approx(every.loss, abs=1e-12)
    for k, skipped in enumerate(behind):
        if skipped:  # not polished: its loss is its IPOPT best, more than the margin behind
            assert near.info["start_losses"][k] > near.loss + IpoptMethod.polish_within
