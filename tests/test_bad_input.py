"""Bad input to ``kembla adjust``: one clear line naming file and field, exit status 2,
no traceback, nothing written (and earlier output left as it was)."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "dbat-camcal"


@pytest.fixture
def project(tmp_path):
    for name in ("project.toml", "markpts.txt", "images.txt", "control-fixed.txt"):
        shutil.copy(EXAMPLE / name, tmp_path / name)
    return tmp_path


def run(project_dir, toml="project.toml"):
    out = project_dir / "out"
    out.mkdir(exist_ok=True)
    (out / "summary.json").write_text("earlier run\n")
    p = subprocess.run([sys.executable, "-m", "kembla.experiments.cli", "adjust", str(project_dir / toml),
                        "--out", str(out)], capture_output=True, text=True,
                       cwd=Path(__file__).resolve().parents[1])
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("kembla adjust: error")]
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert len(lines) == 1, p.stderr
    assert (out / "summary.json").read_text() == "earlier run\n"
    assert sorted(f.name for f in out.iterdir()) == ["summary.json"]
    return lines[0]


def edit(path, old, new):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


def test_malformed_toml(project):
    edit(project / "project.toml", "[images]", "[images")
    assert "project.toml: not valid TOML" in run(project)


def test_malformed_csv(project):
    edit(project / "markpts.txt", " 1,    3, 1217.8557", " 1,    3, 12x7.8557")
    msg = run(project)
    assert "markpts.txt:4: field 'x_px': '12x7.8557' is not a number" in msg


def test_truncated_csv_row(project):
    edit(project / "markpts.txt", " 1,    3, 1217.8557, 1456.1798, 0.1", " 1,    3, 1217.8557")
    assert "markpts.txt:4: 3 fields where the other rows have 5: a missing column?" in run(project)


def test_unknown_image(project):
    edit(project / "markpts.txt", " 1,    3, 1217.8557", "99,    3, 1217.8557")
    assert "markpts.txt:4: field 'image': unknown image '99'" in run(project)


def test_unknown_point(project):
    (project / "points.txt").write_text("# id, X, Y, Z\n2, 0.28, 1.14, 0\n")
    with open(project / "project.toml", "a") as f:
        f.write('\n[points]\nfile = "points.txt"\n')
    assert "field 'point': unknown point '3'" in run(project)


def test_nan_observation(project):
    edit(project / "markpts.txt", "1456.1798", "nan")
    assert "markpts.txt:4: field 'y_px': nan is not finite" in run(project)


def test_negative_sigma(project):
    edit(project / "markpts.txt", "1456.1798, 0.1", "1456.1798, -0.1")
    assert "markpts.txt:4: field 'sigma_px': must be positive" in run(project)


def test_duplicated_observation(project):
    with open(project / "markpts.txt", "a") as f:
        f.write(" 1,    3, 1217.9, 1456.2, 0.1\n")
    assert "duplicated observation of point '3' in image '1'" in run(project)


def test_point_seen_in_one_image(project):
    with open(project / "markpts.txt", "a") as f:
        f.write(" 1, 555, 1000.0, 1000.0, 0.1\n")
    assert "seen in fewer than two images and not controlled: 555" in run(project)


def test_no_datum(project):
    # minimal constraints holding one point only: rotation and scale stay free
    edit(project / "project.toml", 'type = "control"', 'type = "minimal"\nfixed = [["1001", "XYZ"]]')
    assert "datum defect of 4" in run(project)


def test_zero_focal_length(project):
    edit(project / "project.toml", "c = 7.5", "c = 0")
    assert "[[camera]] #1 field 'c': must be positive" in run(project)


def test_missing_observation_file(project):
    (project / "markpts.txt").unlink()
    assert "[observations] field 'file': file not found: markpts.txt" in run(project)


def test_empty_observation_file(project):
    (project / "markpts.txt").write_text("# nothing\n")
    assert "markpts.txt: no data rows" in run(project)


def test_unknown_variance_component_grouping(project):
    edit(project / "project.toml", "[datum]", '[variance_components]\nby = ["point", "photo"]\n\n[datum]')
    assert "[variance_components] field 'by': unknown grouping 'photo' (known: point, image, camera)" in run(project)


def test_unknown_variance_component_field(project):
    edit(project / "project.toml", "[datum]", '[variance_components]\nby = ["image"]\nmin_redundncy = 3\n\n[datum]')
    assert "[variance_components]: unknown field 'min_redundncy' (did you mean 'min_redundancy'?)" in run(project)


def test_an_extra_column_on_one_row_is_reported_on_that_row(project):
    text = (project / "images.txt").read_text().splitlines()
    k = next(i for i, ln in enumerate(text) if ln.strip() and not ln.startswith("#"))
    text[k] += ", C4040Z"
    (project / "images.txt").write_text("\n".join(text) + "\n")
    assert f"images.txt:{k + 1}: 3 fields where the other rows have 2: an extra column?" in run(project)


def test_an_empty_number_field_is_named_as_empty(project):
    edit(project / "markpts.txt", " 1,    3, 1217.8557", " 1,    3, ")
    assert "markpts.txt:4: field 'x_px' is empty" in run(project)
