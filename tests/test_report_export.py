"""``droopdesign report RUN_DIR``: HTML (checked in headless Chromium), Markdown, PDF (pages
rendered by poppler's pdftoppm), JSON and CSV, from real analyze and simulate runs and from
design and sweep records; bad run folders exit 2; user strings are escaped."""

from __future__ import annotations

import csv
import hashlib
import html
import html.parser
import io
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from droopdesign.cli.main import main as cli_main
from droopdesign.config import load_config
from droopdesign.errors import InputError
from droopdesign.pipeline import analyze_file, run_simulation
from droopdesign.report import analysis_dict, dumps, write_atomic, write_report, write_simulation
from droopdesign.report.export import find_runs
from droopdesign.report.paper import PUBLISHED
from droopdesign.report.pdf import CHROMIUM_FLAGS
from droopdesign.report.render import CSP

ROOT = Path(__file__).resolve().parents[1]
CASE1 = ROOT / "configs" / "paper_case1.toml"
CHROMIUM = "/usr/bin/chromium"
EVIL = '<script>alert("x")</script> & "co"'


# ---------------------------------------------------------------------------------------------
# fixtures: real runs, and design and sweep records in their documented form


def _png(path: Path, seed: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot(np.random.default_rng(seed).standard_normal(20))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=60)
    plt.close(fig)
    write_atomic(path, buf.getvalue())


def _analyze(config: Path, out: Path) -> None:
    write_atomic(out / "analysis.json", dumps(analysis_dict(analyze_file(config))))


def _design_record(cfg_text: str) -> dict:
    eig = [
        {"re": -40.1, "im": 90.2, "damping": 0.406, "freq_hz": 14.36, "label": "droop"},
        {"re": -40.1, "im": -90.2, "damping": 0.406, "freq_hz": 14.36, "label": "droop"},
        {"re": 0.0, "im": 0.0, "damping": None, "structural": True, "counted": False},
        {"re": -75.4, "im": 0.0, "damping": 1.0, "freq_hz": 0.0, "counted": True},
    ]
    return {
        "config": {
            "path": "configs/paper_case1.toml",
            "sha256": hashlib.sha256(cfg_text.encode()).hexdigest(),
            "text": cfg_text,
        },
        "version": "0.1.0",
        "system": "Paper case I",
        "status": "ok",
        "method": "ipopt",
        "objective": {"name": "max_damping", "loss": -0.406},
        "inverters": ["DG1", "DG2", "DG3"],
        "gains": {"kp": [5e-4] * 3, "kv": [5e-4] * 3, "wf": [120.0, 131.0, 140.5]},
        "gains_before": {"kp": [5e-4] * 3, "kv": [5e-4] * 3, "wf": [75.4] * 3},
        "eigenvalues": eig,
        "margins": {"after": {"dynamic_network": {"min_damping_counted": 0.406}}},
        "specifications": [{"name": "frequency deviation", "value": 0.1, "limit": 0.5, "ok": True}],
        "sharing": {"after": {"q_sharing_error": 0.02}},
        "validation": {"phasor": {"backend": "phasor/cvodes", "verdict": "pass", "reasons": []}},
        "timings": {"total_s": 3.2},
        "a_future_key": {"nested": [1, 2, 3]},
    }


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """results/paper_case1-like folder: analyze + phasor simulate (real), design + sweep."""
    d = tmp_path_factory.mktemp("paper_case1")
    _analyze(CASE1, d)
    sim = run_simulation(load_config(CASE1), backend="phasor")
    write_simulation(sim, d / "simulate_phasor")
    text = CASE1.read_text()
    write_atomic(d / "design" / "design.json", dumps(_design_record(text)))
    _png(d / "design" / "eigenvalues_before_after.png", 1)
    manifest = {
        "format": "droopdesign-sweep/1",
        "total_points": 8,
        "n_chunks": 2,
        "complete": False,
    }
    manifest["axes"] = [{"name": "wf", "param": "wf", "target": "*", "unit": "rad/s"}]
    write_atomic(d / "sweep" / "manifest.json", dumps(manifest))
    write_atomic(d / "sweep" / "chunks" / "chunk-000000.parquet", b"PAR1")
    write_atomic(d / "sweep" / "summary.json", dumps({"stable_points": 5, "best": {"kp": 3e-4}}))
    _png(d / "sweep" / "stability_map.png", 2)
    return d


@pytest.fixture(scope="module")
def report(run_dir) -> Path:
    res = write_report(run_dir, ("html", "md", "json", "csv"))
    assert res.out_dir == run_dir / "report" and not res.notes, res.notes
    return res.out_dir


@pytest.fixture(scope="session")
def chromium() -> str:
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        pytest.skip(
            f"{CHROMIUM} not found: install Debian's package chromium (.ci/run does it where "
            "apt-get works); the browser test is skipped"
        )
    return CHROMIUM


def _pngs(d: Path) -> list[Path]:
    return sorted(p for p in d.rglob("*.png") if "report" not in p.relative_to(d).parts)


# ---------------------------------------------------------------------------------------------
# the browser harness


HARNESS = (
    "<script>window.addEventListener('load', function () {"
    " var im = [].slice.call(document.images);"
    " var ok = im.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;"
    " document.title = 'harness:' + ok + '/' + im.length + '/' + document.scripts.length;"
    "});</script>"
)


def open_in_chromium(page: Path, chromium: str, shot: Path | None = None) -> tuple[str, list]:
    """Load `page` (a copy with the harness script) headless: the DOM after the load event and
    the console messages; optionally a screenshot."""
    text = page.read_text(encoding="utf-8")
    csp = html.escape(CSP, quote=True)
    if csp in text:  # allow the harness's own inline script, nothing else
        text = text.replace(csp, html.escape(CSP + "; script-src 'unsafe-inline'", quote=True))
    harness = page.with_name(page.stem + ".harness.html")
    harness.write_text(text.replace("</body>", HARNESS + "</body>"), encoding="utf-8")
    with tempfile.TemporaryDirectory() as profile:
        cmd = [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}"]
        cmd += ["--enable-logging=stderr", "--v=0", "--virtual-time-budget=5000"]
        cmd += [f"--screenshot={shot}", "--window-size=1200,1600"] if shot else ["--dump-dom"]
        r = subprocess.run(cmd + [harness.as_uri()], capture_output=True, text=True, timeout=90)
    console = [ln for ln in r.stderr.splitlines() if ":CONSOLE" in ln]
    return r.stdout, console


class _Tables(html.parser.HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tables: list[tuple[str, int]] = []  # (class, body rows)
        self.imgs: list[str] = []
        self.h1 = ""
        self._in_h1 = False
        self._tbody = False

    def handle_starttag(self, tag, attrs):  # noqa: ANN001
        a = dict(attrs)
        if tag == "table":
            self.tables.append((a.get("class") or "", 0))
        elif tag == "tbody":
            self._tbody = True
        elif tag == "tr" and self._tbody and self.tables:
            cls, n = self.tables[-1]
            self.tables[-1] = (cls, n + 1)
        elif tag == "img":
            self.imgs.append(a.get("src") or "")
        self._in_h1 = self._in_h1 or tag == "h1"

    def handle_endtag(self, tag):  # noqa: ANN001
        self._tbody = self._tbody and tag != "tbody"
        self._in_h1 = self._in_h1 and tag != "h1"

    def handle_data(self, data):  # noqa: ANN001
        if self._in_h1:
            self.h1 += data


def test_harness_sees_console_errors_and_broken_images(tmp_path, chromium):
    """The negative control: the harness does catch what it is meant to catch."""
    page = tmp_path / "bad.html"
    page.write_text(
        '<html><head><meta http-equiv="Content-Security-Policy" '
        f'content="{html.escape(CSP)}"></head><body>'
        '<img src="data:image/png;base64,AAAA"><script>console.error("boom")</script></body></html>'
    )
    dom, console = open_in_chromium(page, chromium)
    assert any("boom" in c for c in console), console
    assert "harness:0/1/" in dom


def test_html_report_in_headless_chromium(run_dir, report, chromium, tmp_path):
    page = report / "report.html"
    raw = page.read_text(encoding="utf-8")
    assert "<script" not in raw and not re.search(r"""(src|href)=["']?(https?:)?//""", raw)
    assert html.escape(CSP, quote=True) in raw  # nothing may be loaded, nothing may run
    dom, console = open_in_chromium(page, chromium)
    assert not console, console  # no console errors or warnings (CSP violations included)
    n_png = len(_pngs(run_dir)) + 1  # the simulate's loads.png, drawn by the report
    assert n_png == 4  # 1 simulate (response.png) + 1 design + 1 sweep + the report's
    assert (report / "figures" / "simulate_phasor" / "loads.png").is_file()
    assert f"harness:{n_png}/{n_png}/1" in dom  # every figure decoded; no script but ours
    p = _Tables()
    p.feed(dom)
    assert all(src.startswith("data:image/png;base64,") for src in p.imgs) and len(p.imgs) == n_png
    eig = [n for cls, n in p.tables if "eigenvalues" in cls.split()]
    assert eig[:2] == [21, 9]  # dynamic_network, then quasi_static
    assert "-28.7187 + 145.8290j" in dom and "-36.4876 + 132.0356j" in dom
    for text in ("Fidelity check", "Paper comparison", "Table II", "Design record", "Sweep"):
        assert text in dom, text
    dom_shot = tmp_path / "shot.png"
    open_in_chromium(page, chromium, shot=dom_shot)
    import matplotlib.image as mpimg

    img = mpimg.imread(dom_shot)
    assert img.shape[0] == 1600 and img[..., :3].std() > 0.05  # rendered, not blank


def test_script_in_system_name_is_escaped(tmp_path, chromium):
    cfg = tmp_path / "evil.toml"
    text = CASE1.read_text().replace('name = "Paper case I"', f"name = '{EVIL}'")
    cfg.write_text(text[: text.index("[simulation]")])
    run = tmp_path / "evil"
    _analyze(cfg, run)
    write_report(run, ("html", "md"))
    raw = (run / "report" / "report.html").read_text()
    assert "<script>alert" not in raw and "&lt;script&gt;alert(&quot;x&quot;)" in raw
    md = (run / "report" / "report.md").read_text()
    outside_code = re.sub(r"(?ms)^(`{3,})toml\n.*?^\1$", "", md)  # the config listing is code
    assert "<script>" not in outside_code and "&lt;script&gt;" in outside_code.splitlines()[0]
    dom, console = open_in_chromium(run / "report" / "report.html", chromium)
    assert not console, console
    assert "/1" in dom.split("<title>")[1].split("</title>")[0]  # only the harness script
    p = _Tables()
    p.feed(dom)
    assert EVIL in p.h1  # shown as text
    assert "Paper comparison" not in dom  # not a paper case by name


# ---------------------------------------------------------------------------------------------
# PDF


@pytest.mark.parametrize("engine", ["matplotlib", "chromium"])
def test_pdf_pages_render(run_dir, tmp_path, engine):
    if engine == "chromium" and not os.path.isfile(CHROMIUM):
        pytest.skip(f"{CHROMIUM} not found (Debian package chromium): chromium PDF skipped")
    if not shutil.which("pdftoppm"):
        pytest.skip("pdftoppm not found (Debian package poppler-utils): PDF rendering skipped")
    res = write_report(run_dir, ("pdf",), out=tmp_path / engine, pdf_engine=engine)
    assert res.pdf_engine == engine
    pdf = tmp_path / engine / "report.pdf"
    assert pdf.read_bytes()[:5] == b"%PDF-"
    r = subprocess.run(
        ["pdftoppm", "-r", "24", "-gray", pdf, tmp_path / "page"], capture_output=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    pages = sorted(tmp_path.glob("page-*.pgm"))
    assert len(pages) >= 4
    for pg in pages:
        assert _pgm(pg).min() < 128, pg.name  # something is printed on every page


def _pgm(path: Path) -> np.ndarray:
    """Pixels of a binary PGM (P5, 8 bit) as pdftoppm -gray writes it."""
    data = path.read_bytes()
    m = re.match(rb"P5\s+(\d+)\s+(\d+)\s+(\d+)\s", data)
    assert m and int(m.group(3)) == 255, data[:20]
    w, h = int(m.group(1)), int(m.group(2))
    return np.frombuffer(data[m.end() : m.end() + w * h], dtype=np.uint8).reshape(h, w)


# ---------------------------------------------------------------------------------------------
# contents


def test_markdown_json_csv(run_dir, report):
    md = (report / "report.md").read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert len(links) == 4 and all((report / link).is_file() for link in links)
    assert "| λ2 | -28.7187 + 145.8290j | 0.1932 |" in md
    data = json.loads((report / "report.json").read_text())
    kinds = [(r["kind"], r["folder"]) for r in data["runs"]]
    assert kinds == [
        ("analyze", "."),
        ("design", "design"),
        ("simulate", "simulate_phasor"),
        ("sweep", "sweep"),
    ]
    assert (
        data["runs"][0]["data"]["config"]["sha256"]
        == hashlib.sha256(CASE1.read_bytes()).hexdigest()
    )
    rows = list(csv.DictReader(io.StringIO((report / "eigenvalues.csv").read_text())))
    levels = {(r["run"], r["level"]) for r in rows if r["table"] == "eigenvalues"}
    assert {(".", "dynamic_network"), (".", "quasi_static"), ("design", "design")} <= levels
    lam = next(r for r in rows if r["level"] == "dynamic_network" and r["mode"] == "2")
    assert float(lam["re"]) == pytest.approx(-28.7187, abs=1e-3)
    assert float(lam["damping"]) == pytest.approx(0.1932, abs=1e-3)
    assert "DG1.angle" in lam["dominant_states"]
    html_text = (report / "report.html").read_text()
    assert hashlib.sha256(CASE1.read_bytes()).hexdigest() in html_text
    assert "a_future_key" in html_text  # unknown keys are shown, not dropped
    assert "1 of 2 chunk files present" in html_text
    assert "Sweep summary" in html_text and "best.kp" in html_text  # the sweep's summary.json


def test_paper_values_equal_the_docs():
    sys.path.insert(0, str(ROOT / "docs"))
    from paper_reconstruction import PUBLISHED as DOCS

    for case, name in (("paper_case1", "Paper case I"), ("paper_case2", "Paper case II")):
        assert np.allclose(np.sort_complex(DOCS[case]), np.sort_complex(PUBLISHED[name][1]))


def test_odd_records_never_crash(tmp_path):
    d = tmp_path / "odd"
    write_atomic(d / "analysis.json", json.dumps({"eigenvalues": [{"re": "x"}, 3], "trust": 5}))
    write_atomic(d / "sim" / "verdict.json", "{not json")
    write_atomic(d / "design" / "design.json", json.dumps({"gains": [1, 2], "validation": 7}))
    write_atomic(d / "sweep" / "manifest.json", json.dumps({"n_chunks": "many", "axes": [1]}))
    res = write_report(d, ("html", "md", "json", "csv"))
    text = (res.out_dir / "report.html").read_text()
    assert "not valid JSON" in text and "no operating point recorded" in text
    assert len(res.runs) == 4


def test_bad_run_dir_exits_2_with_one_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    write_atomic(tmp_path / "junk" / "notes.txt", "x")
    write_atomic(tmp_path / "bad" / "analysis.json", "[1, 2]")
    for where, rule in (
        (tmp_path / "missing", "no such folder"),
        (tmp_path / "empty", "no run results found"),
        (tmp_path / "junk", "no run results found"),
        (tmp_path / "bad", "no readable run result (analysis.json: not a JSON object"),
        (tmp_path / "junk" / "notes.txt", "not a folder"),
    ):
        assert cli_main(["report", str(where)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(where) in err[0] and rule in err[0], err
    assert cli_main(["report", str(tmp_path), "--format", "html,docx"]) == 2
    assert "unknown format 'docx'" in capsys.readouterr().err
    with pytest.raises(InputError):
        find_runs(tmp_path / "empty")


def test_cli_report_command(run_dir, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = tmp_path / "cli"
    r = subprocess.run(
        [sys.executable, "-m", "droopdesign", "report", str(run_dir), "--format", "html,csv"]
        + ["--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "wrote report.html, eigenvalues.csv" in r.stdout
    assert sorted(p.name for p in out.iterdir()) == ["eigenvalues.csv", "figures", "report.html"]
    # figures/: only what the report drew itself (the simulate run's loads)
    assert [p.relative_to(out).as_posix() for p in out.rglob("*.png")] == [
        "figures/simulate_phasor/loads.png"
    ]


def test_readme_links_the_example_report():
    readme = (ROOT / "README.md").read_text()
    assert "## Reports" in (ROOT / "docs" / "cli.md").read_text()  # the command's reference
    for link in ("docs/example_report/report.html", "docs/example_report/report.md"):
        assert f"({link})" in readme and (ROOT / link).is_file()
    md = (ROOT / "docs" / "example_report" / "report.md").read_text()
    for img in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md):
        assert (ROOT / "docs" / "example_report" / img).is_file(), img
    assert "data:image/png;base64," in (ROOT / "docs/example_report/report.html").read_text()


def test_figures_draw_decimated_series_that_keep_every_extreme():
    """A long series is drawn from at most FIGURE_POINTS points, in time order, with each
    bucket's minimum and maximum: the peak of an overshoot and the global extremes survive."""
    from droopdesign.report.figures import FIGURE_POINTS, decimated

    t = np.linspace(0.0, 1.0, 10_001)
    y = np.exp(-5.0 * t) * np.sin(150.0 * t)
    y[3333] = 7.0  # a one-sample spike
    td, yd = decimated(t, y)
    assert td.size <= FIGURE_POINTS and np.all(np.diff(td) > 0)
    assert yd.max() == 7.0 and yd.min() == y.min()
    assert set(td) <= set(t)
    short_t, short_y = decimated(t[:500], y[:500])
    assert short_t.size == 500 and np.array_equal(short_y, y[:500])


def test_dominant_states_with_commas_stay_whole_in_the_csv_rows():
    # a state name may itself hold ", " (a user's inverter name): the CSV cell separates the
    # states by "; " without splitting inside a name
    from droopdesign.report.blocks import Run, _eigen_table

    run = Run(kind="analyze", folder=Path("."), rel=".", file=None, data={})
    eig = {
        "re": -1.0,
        "im": 2.0,
        "damping": 0.4472,
        "freq_hz": 0.3183,
        "dominant_states": [
            {"state": "G1, west.angle", "participation": 0.6},
            {"state": "G2.p_filt", "participation": 0.3},
        ],
    }
    sink: list[dict] = []
    _eigen_table([eig], "modes", run, "quasi_static", sink)
    assert sink[0]["dominant_states"] == "G1, west.angle 0.60; G2.p_filt 0.30"


STICKY_HARNESS = (
    "<script>window.addEventListener('load', function () {"
    " [].slice.call(document.querySelectorAll('details')).forEach(function (d) { d.open = true; });"
    " var t = document.querySelector('table.participation'), box = t.parentElement;"
    " box.scrollLeft = box.scrollWidth;"
    " var row = t.querySelector('tbody tr'), b = box.getBoundingClientRect();"
    " var c1 = row.cells[0].getBoundingClientRect(), c2 = row.cells[1].getBoundingClientRect();"
    " var last = row.cells[row.cells.length - 1].getBoundingClientRect();"
    " document.title = 'sticky:' + [box.scrollLeft, c1.left - b.left, c2.left - c1.right,"
    "   b.right - last.right, row.cells.length].map(Math.round).join(',');"
    "});</script>"
)


def test_wide_tables_keep_their_row_labels_in_view(report, chromium, tmp_path):
    """The participation table (a column per state) scrolled to its last column in a narrow
    window: its mode and eigenvalue columns stay at the left edge, the last column is in view."""
    text = (report / "report.html").read_text(encoding="utf-8")
    csp = html.escape(CSP, quote=True)
    text = text.replace(csp, html.escape(CSP + "; script-src 'unsafe-inline'", quote=True))
    page = tmp_path / "sticky.html"
    page.write_text(text.replace("</body>", STICKY_HARNESS + "</body>"), encoding="utf-8")
    with tempfile.TemporaryDirectory() as profile:
        cmd = [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--window-size=700,900"]
        cmd += ["--virtual-time-budget=5000", "--dump-dom", page.as_uri()]
        dom = subprocess.run(cmd, capture_output=True, text=True, timeout=90).stdout
    m = re.search(r"<title>sticky:(-?\d+),(-?\d+),(-?\d+),(-?\d+),(\d+)</title>", dom)
    assert m, dom[:300]
    scrolled, label_left, gap, last_right, n_cells = map(int, m.groups())
    assert n_cells > 20 and scrolled > 200  # wider than the window: it did scroll
    assert abs(label_left) <= 1  # the mode column at the box's left edge
    assert abs(gap) <= 2  # the eigenvalue column right beside it
    assert last_right >= -1  # and the last column in view
