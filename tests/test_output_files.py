"""Conventional output files (docs/files.md): the CSV tables kembla writes are plain
comma separated, without padding, so ``csv.DictReader`` and ``pandas.read_csv`` read
them without options; padded input (DBAT's style) is still read; and every output file
gets the mode of a newly created file (0644 under umask 022), not mkstemp's 0600."""

import csv
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust.tables import atomic_write_json, atomic_write_text, format_csv, read_table
from kembla.experiments.cli import main

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ROOT / "examples" / "dbat-camcal" / "project.toml"


class umask:
    """Set the process umask for a block, restoring the old one after."""

    def __init__(self, mask):
        self.mask = mask

    def __enter__(self):
        self.old = os.umask(self.mask)

    def __exit__(self, *exc):
        os.umask(self.old)


@pytest.fixture(scope="module")
def adjusted(tmp_path_factory):
    """``kembla adjust`` on the DBAT example (about 2 s), under umask 022."""
    out = tmp_path_factory.mktemp("out") / "adjust"
    with umask(0o022):
        assert main(["adjust", str(PROJECT), "--out", str(out), "--quiet"]) == 0
    return out


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_every_table_is_read_by_dictreader_with_clean_column_names(adjusted):
    tables = sorted(adjusted.glob("*.csv"))
    assert {"points.csv", "images.csv", "residuals.csv", "interior.csv"} <= {p.name for p in tables}
    for path in tables:
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        names = list(rows[0])
        assert all(n == n.strip() and n for n in names), (path.name, names)
        for row in rows:
            assert None not in row and all(v == v.strip() and v for v in row.values()), (path.name, row)
    with (adjusted / "points.csv").open(newline="") as f:
        points = list(csv.DictReader(f))
    assert {"point", "X", "Y", "Z", "sigma_X", "rays", "kind"} <= set(points[0])
    xyz = np.array([[float(r["X"]), float(r["Y"]), float(r["Z"])] for r in points])
    ours = read_table(adjusted / "points.csv", [("point", "id"), ("X", "float"), ("Y", "float"), ("Z", "float")])
    assert np.array_equal(xyz, np.stack([ours["X"], ours["Y"], ours["Z"]], 1))
    assert [r["point"] for r in points] == list(ours["point"])


def test_the_text_is_plain_commas_header_row_and_decimal_points(adjusted):
    text = (adjusted / "residuals.csv").read_text()
    assert ", " not in text and " ," not in text and ";" not in text
    header = text.splitlines()[0].split(",")
    assert header[:6] == ["image", "point", "x_px", "y_px", "vx_px", "vy_px"]
    row = text.splitlines()[1].split(",")
    assert len(row) == len(header) and "." in row[2] and float(row[2]) > 0


def test_pandas_reads_the_tables_without_options(adjusted):
    pd = pytest.importorskip("pandas")
    points = pd.read_csv(adjusted / "points.csv")
    assert list(points.columns[:4]) == ["point", "X", "Y", "Z"]
    assert points["X"].dtype.kind == "f" and points["rays"].dtype.kind == "i"
    interior = pd.read_csv(adjusted / "interior.csv")
    assert list(interior.columns) == ["camera", "parameter", "value", "sigma", "status", "units"]
    assert set(interior["parameter"]) >= {"c", "xp", "yp", "K1"}


def test_format_csv_writes_plain_commas_that_read_back():
    cols = [np.array(["a1", "b2"]), np.array([0.5, np.nan]), np.array([3, 4]), np.array(["free", "partly fixed"])]
    text = format_csv(["id", "x", "n", "kind"], cols)
    assert text == "id,x,n,kind\na1,0.5,3,free\nb2,nan,4,partly fixed\n"
    rows = list(csv.DictReader(text.splitlines()))
    assert rows[1] == {"id": "b2", "x": "nan", "n": "4", "kind": "partly fixed"}
    assert format_csv(["x"], [np.array([0.1])], float_format="%r") == "x\n0.1\n"


def test_padded_input_is_still_read(tmp_path):
    """DBAT's padded tables and CSV a person wrote with ', ' read as plain CSV does."""
    cols = [("image", "id"), ("point", "id"), ("x_px", "float"), ("y_px", "float"), ("sigma_px", "float")]
    plain = tmp_path / "plain.csv"
    plain.write_text("image,point,x_px,y_px,sigma_px\n1,2,1429.1871,1456.4278,0.1\n1,3,1217.8557,1456.1798,0.1\n")
    padded = tmp_path / "padded.csv"
    padded.write_text(" image , point,  x_px, y_px,sigma_px \n 1,    2, 1429.1871, 1456.4278, 0.1\n"
                      "1 ,3 ,  1217.8557,1456.1798 , 0.1  \n")
    headerless = tmp_path / "dbat.txt"
    headerless.write_text("# Format: image id, point id, x, y, sxy\n 1,    2, 1429.1871, 1456.4278, 0.1\n"
                          " 1,    3, 1217.8557, 1456.1798, 0.1\n")
    want = read_table(plain, cols)
    for path in (padded, headerless):
        got = read_table(path, cols)
        for name, _ in cols:
            assert np.array_equal(got[name], want[name]), (path.name, name)
    dbat = read_table(ROOT / "examples" / "dbat-camcal" / "markpts.txt", cols)
    assert dbat["image"][0] == "1" and dbat["point"][0] == "2" and dbat["x_px"][0] == 1429.1871


def test_the_report_reader_reads_kembla_tables_and_padded_ones(tmp_path, adjusted):
    from kembla.experiments.report_figures import read_columns
    ours = read_columns(adjusted / "residuals.csv")
    assert ours["vx_px"].dtype.kind == "f" and len(ours["image"]) == len(ours["vx_px"])
    padded = tmp_path / "padded.csv"
    padded.write_text("image, point, x_px\n 1, 2, 3.5\n")
    assert read_columns(padded)["x_px"].tolist() == [3.5]


def test_output_files_get_0644_under_umask_022(adjusted):
    for path in [adjusted / "summary.json", *adjusted.glob("*.csv")]:
        assert mode(path) == 0o644, (path.name, oct(mode(path)))


@pytest.mark.parametrize("mask, want", [(0o022, 0o644), (0o027, 0o640), (0o002, 0o664), (0o077, 0o600)])
def test_the_atomic_writer_follows_the_umask(tmp_path, mask, want):
    with umask(mask):
        atomic_write_text(tmp_path / "t.csv", "a,b\n1,2\n")
        atomic_write_json(tmp_path / "s.json", {"a": 1})
        (tmp_path / "plain.txt").write_text("x")  # what an ordinary open gives
    assert mode(tmp_path / "plain.txt") == want
    assert mode(tmp_path / "t.csv") == want and mode(tmp_path / "s.json") == want
    assert (tmp_path / "t.csv").read_text() == "a,b\n1,2\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain.txt", "s.json", "t.csv"]  # no temporary left


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    from kembla.adjust.tables import atomic_file
    path = tmp_path / "summary.json"
    atomic_write_text(path, "old\n")
    with pytest.raises(RuntimeError), atomic_file(path, "w", encoding="utf-8") as f:
        f.write("half")
        raise RuntimeError("stopped half way")
    assert path.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["summary.json"]


def test_a_full_disk_is_one_line_and_leaves_the_earlier_results_whole(tmp_path, capsys, monkeypatch):
    """The disk fills up while the tables are written (the second file fails with ENOSPC):
    one line naming the file, exit status 2, the earlier run's results as they were and
    no half-written table anywhere."""
    import errno
    import kembla.adjust.tables as tables
    out = tmp_path / "out"
    assert main(["adjust", str(PROJECT), "--out", str(out), "--quiet"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    opened = []
    real_fdopen = os.fdopen

    def filling_fdopen(fd, *args, **kwargs):
        f = real_fdopen(fd, *args, **kwargs)
        opened.append(f)
        if len(opened) == 2:
            def write(data):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))   # as a write(2) gives it: no file name
            f.write = write
        return f

    monkeypatch.setattr(tables.os, "fdopen", filling_fdopen)
    assert main(["adjust", str(PROJECT), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("kembla adjust: error:") and "No space left on device" in err[0], err
    assert err[0].startswith(f"kembla adjust: error: {out}/") and err[0].endswith(".csv: No space left on device"), err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["out"]   # no staging folder, no temporary file
