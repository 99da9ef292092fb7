"""The study report (``DIR/report.html``, docs/report.md) on the demo: the photograph
with its identifications, the exterior-orientation table, the interior parameters'
correlations (checked against the adjustment's covariance file), the worst points, the
3-D view, scale bars, labels, the total timing, and one line instead of a section when
its data is missing. The page is self-contained."""

import contextlib
import copy
import io
import re
from html.parser import HTMLParser

import numpy as np
import pytest


class _Tables(HTMLParser):
    """The cells (text) of every table with an id: id -> {"body": rows, "foot": rows}."""

    def __init__(self):
        super().__init__()
        self.tables, self._id, self._part, self._row, self._cell = {}, None, None, None, None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table" and a.get("id"):
            self._id = a["id"]
            self.tables[self._id] = {"head": [], "body": [], "foot": []}
        elif self._id and tag in ("thead", "tbody", "tfoot"):
            self._part = tag[1:]
        elif self._id and tag == "tr":
            self._row = []
        elif self._id and tag in ("td", "th"):
            self._cell = ""

    def handle_endtag(self, tag):
        if tag == "table":
            self._id = None
        elif self._id and tag in ("td", "th") and self._cell is not None:
            self._row.append(self._cell.strip())
            self._cell = None
        elif self._id and tag == "tr" and self._row is not None:
            self.tables[self._id][self._part].append(self._row)
            self._row = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data


def tables(page: str) -> dict:
    p = _Tables()
    p.feed(page)
    return p.tables


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """``kembla demo`` run once in this process; the report's arguments are kept for
    rebuilding the page with pieces missing."""
    pytest.importorskip("mitsuba")
    from kembla.render.variant import choose_variant
    if choose_variant().startswith("scalar"):
        pytest.skip("Mitsuba's scalar variant only: too slow for this test")
    import kembla.experiments.report as report
    from kembla.experiments.cli import main
    out = tmp_path_factory.mktemp("demo")
    kept = {}
    original = report.write_report

    def keep(path, ctx, res, mc=None, out_dir=None):
        kept.update(ctx=ctx, res=res, mc=mc, out_dir=out_dir)  # the staging folder; "out" is the final one
        return original(path, ctx, res, mc, out_dir)
    err = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stderr(err):
        mp.setattr(report, "write_report", keep)
        assert main(["demo", "--out", str(out)]) == 0
    page = (out / "report.html").read_text(encoding="utf-8")
    return {"out": out, "page": page, "stderr": err.getvalue(), "tables": tables(page), **kept}


def test_page_is_self_contained_and_modest(demo):
    page = demo["page"]
    assert not re.search(r'(src|href)\s*=\s*["\'](?!data:)', page)
    assert "url(" not in page
    assert len(page.encode()) < 10e6


def test_photograph_with_detections_and_thumbnails(demo):
    page, res = demo["page"], demo["res"]
    first = res.arrays["image_ids"][0]
    m = re.search(r'<figure id="photograph"><img src="data:image/png;base64,[^"]+" alt="([^"]+)"', page)
    assert m and f"Photograph {first}" in m.group(1) and "labelled with their point id" in m.group(1)
    assert "not identified (red squares)" in m.group(1)
    assert re.search(r'<figure id="thumbnails"><img src="data:image/png;base64,', page)


def test_exterior_orientation_table_has_a_row_per_image(demo):
    t = demo["tables"]["eo-table"]
    ids = list(demo["res"].arrays["image_ids"])
    assert [r[0] for r in t["body"]] == ids
    err = demo["res"].arrays["eo_position_error_mm"]
    for row, e in zip(t["body"], err):
        cells = row[1:7]
        assert all("±" in c for c in cells)
        got = np.array([float(c.split("±")[0]) for c in cells[:3]])
        assert np.allclose(got, e, atol=6e-4)
    assert t["foot"][0][0] == "RMS"
    assert 'id="eo-figure"' in demo["page"]


def test_interior_correlations_match_the_covariance_file(demo):
    t = demo["tables"]["io-correlation-0"]
    names = t["head"][0][1:]
    R = np.array([[float(c) for c in row[1:]] for row in t["body"]])
    assert [row[0] for row in t["body"]] == names
    assert np.allclose(R, R.T) and np.allclose(np.diag(R), 1.0)
    # independently: the adjustment's covariance of its unknowns, by label
    z = np.load(demo["out"] / "adjust" / "covariance.npz")
    labels = list(z["labels"])
    cam = next(iter(demo["ctx"].free_io))
    k = [labels.index(f"io:{cam}:{n}") for n in names]
    C = z["parameters"][np.ix_(k, k)]
    sd = np.sqrt(np.diag(C))
    assert np.allclose(R, C / np.outer(sd, sd), atol=6e-4)
    assert set(names) == set(demo["ctx"].free_io[cam])


def test_ten_worst_points_sorted_by_nees(demo):
    rows = demo["tables"]["worst-points"]["body"]
    nees = np.array([float(r[7]) for r in rows])
    a = demo["res"].arrays
    assert len(rows) == min(10, len(a["nees"]))
    assert np.all(np.diff(nees) <= 0)
    assert np.allclose(nees, np.sort(a["nees"])[::-1][:len(rows)], rtol=1e-3)
    top = int(np.argmax(a["nees"]))
    assert rows[0][0] == str(a["point_ids"][top])
    assert np.allclose([float(c) for c in rows[0][1:4]], a["errors"][top] * demo["ctx"].mm, atol=6e-5)


def test_3d_view_reliability_and_scale_bars(demo):
    page = demo["page"]
    assert re.search(r'<figure id="view-3d"><img src="data:image/png;base64,', page)
    rel = demo["tables"]["reliability"]["body"]
    assert any(r[0] == "redundancy number: median" for r in rel)
    assert any(r[0].startswith("MDB: median") for r in rel)
    for fig, unit in (("errors-ellipses", "mm"), ("residuals-format", "px")):
        cap = re.search(rf'<figure id="{fig}">.*?<figcaption>(.*?)</figcaption>', page, re.S).group(1)
        assert re.search(rf"exaggerated \d+(\.\d+)?x; the scale bar is [\d.]+ {unit}", cap), cap


def test_labels_and_the_total_timing(demo):
    page = demo["page"]
    assert "a priori variance factor" not in page
    assert "test of the a priori measurement sigmas" in page and "χ²(r)/r" in page
    assert "<em>a priori</em> image sigma of the design" in page and "<em>a posteriori</em>" in page
    # no empty column in the global precision table
    t = demo["tables"]["global-precision"]
    assert all(h for h in t["head"][0])
    assert all(any(r[c] for r in t["body"]) for c in range(len(t["head"][0])))
    # the headline total is what the command line prints
    cli = float(re.search(r"wrote .*report\.html and summary\.json in ([\d.]+) s", demo["stderr"]).group(1))
    shown = float(re.search(r"Total wall time: ([\d.]+) s</b> \(the time the command line prints\)", page).group(1))
    assert abs(shown - cli) <= 0.11
    assert "Breakdown: rendering" in page and "this report" in page


def test_missing_pieces_say_so_in_one_line(demo, tmp_path):
    from kembla.experiments.report import build_html
    res = copy.copy(demo["res"])
    res.arrays = {k: v for k, v in res.arrays.items() if not k.startswith("eo_")}
    res.summary = {k: v for k, v in res.summary.items() if k != "timing_s"}
    page = build_html(demo["ctx"], res, None, None, None, tmp_path)
    for line in ("render/images/", "adjust/residuals.csv is absent", "The exterior-orientation errors are not in",
                 "No Monte Carlo draws", "No timings", "no pictures of the network"):
        assert line in page, line
    assert 'id="eo-table"' not in page and 'id="photograph"' not in page
