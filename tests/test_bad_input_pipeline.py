"""Bad input and degenerate networks across the pipeline (the table is in
docs/bad-input.md): each gives one clear line and exit status 2, writes nothing, and a
property-based test feeds random malformed project files to ``kembla adjust``, which
must never raise anything but its own errors."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs

sys.path.insert(0, str(Path(__file__).resolve().parent))
from networks import ring, write_project  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def run(*args):
    out = Path(args[-1])
    p = subprocess.run([sys.executable, "-m", "kembla.experiments.cli", *map(str, args)], capture_output=True, text=True,
                       cwd=ROOT, timeout=300)
    lines = [ln for ln in p.stderr.splitlines() if ": error: " in ln]
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and len(lines) == 1, p.stderr
    assert not out.exists() or not any(out.iterdir())
    return lines[0]


def test_wrong_column_names(tmp_path):
    p = write_project(tmp_path / "p", ring(), np.random.default_rng(2).uniform(-0.5, 0.5, (30, 3)), [])
    obs = p.parent / "obs.csv"
    obs.write_text(obs.read_text().replace("image, point, x_px", "img, pt, x_px", 1))
    assert "header has no column 'image'" in run("adjust", p, "--out", tmp_path / "out")


NASTY = ["", "0", "-1", "1e400", "nan", "inf", '"text"', "[]", "[1, 2]", "true", "{}", '"', "[[", "0.0000001",
         '["c", "xp", "nonsense"]', '"free"', '"minimal"', '"control"', "999999999999"]


@pytest.fixture(scope="module")
def small_project(tmp_path_factory):
    folder = tmp_path_factory.mktemp("small")
    toml = write_project(folder, ring(), np.random.default_rng(4).uniform(-0.5, 0.5, (25, 3)), ["c", "xp", "yp", "K1"])
    # so that the random edits reach the variance components' fields too
    toml.write_text(toml.read_text() + '\n[variance_components]\nby = ["image"]\nmin_redundancy = 5\n')
    return folder


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=hs.data())
def test_random_malformed_project_files_never_give_a_traceback(small_project, data, tmp_path_factory):
    """Random edits of a valid project: a value replaced by a nasty one, a line dropped
    or duplicated, the file cut short, a CSV row mangled. ``kembla adjust`` returns 0,
    1 or 2 and raises nothing."""
    import shutil
    from kembla.experiments.cli import main
    work = tmp_path_factory.mktemp("fuzz")
    for f in small_project.iterdir():
        shutil.copy(f, work / f.name)
    lines = (work / "p.toml").read_text().splitlines()
    what = data.draw(hs.sampled_from(["value", "drop", "duplicate", "cut", "csv"]))
    k = data.draw(hs.integers(0, len(lines) - 1))
    if what == "value" and "=" in lines[k]:
        lines[k] = lines[k].split("=")[0] + "= " + data.draw(hs.sampled_from(NASTY))
    elif what == "drop":
        del lines[k]
    elif what == "duplicate":
        lines.insert(k, lines[k])
    elif what == "cut":
        lines = lines[:k]
    (work / "p.toml").write_text("\n".join(lines) + "\n")
    if what == "csv":
        target = data.draw(hs.sampled_from(["obs.csv", "points.csv"]))
        rows = (work / target).read_text().splitlines()
        j = data.draw(hs.integers(0, len(rows) - 1))
        fields = rows[j].split(",")
        q = data.draw(hs.integers(0, len(fields) - 1))
        fields[q] = data.draw(hs.sampled_from(["", "x", "nan", "-0.1", "1e999", "0", "\"", "  "]))
        rows[j] = ",".join(fields)
        (work / target).write_text("\n".join(rows) + "\n")
    rc = main(["adjust", str(work / "p.toml"), "--out", str(work / "out"), "--quiet"])
    assert rc in (0, 1, 2)
