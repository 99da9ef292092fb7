"""``kembla deformation EPOCH1 EPOCH2 --out DIR`` on two simulated epochs written as
project files: the moved points found against the truth, the files written, bad input
refused in one line."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from epochs import SIGMA_PX, adjust, observe, small_network
from networks import write_project_files

pytestmark = pytest.mark.slow   # each runs the command line: seconds apiece

FREE = ("c", "xp", "yp", "K1", "K2", "P1", "P2")
MOVED = (3, 11, 20)


def kembla(*args):
    return subprocess.run([sys.executable, "-m", "kembla.experiments.cli", *map(str, args)], capture_output=True,
                          text=True)


@pytest.fixture(scope="module")
def epochs(tmp_path_factory):
    """Two project files of the small network; epoch 2 with three points moved by 12 σ
    of their difference (σ from the noiseless design epoch), along Z, X and a diagonal."""
    assert SIGMA_PX == 0.1   # write_project_files weights every observation by 0.1 px
    sim = small_network()
    rng = np.random.default_rng(2)
    design = adjust(sim, observe(sim, None, noise=False))
    directions = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.6, -0.8, 0.0]])
    displacement = np.zeros_like(sim.truth.xyz)
    for j, u in zip(MOVED, directions):
        sigma = np.sqrt(u @ (2 * design.Q[3 * j:3 * j + 3, 3 * j:3 * j + 3]) @ u)
        displacement[j] = 12 * sigma * u
    folder = tmp_path_factory.mktemp("epochs")
    approx = sim.initial.xyz
    p1 = write_project_files(folder / "e1", observe(sim, rng), approx, FREE)
    p2 = write_project_files(folder / "e2", observe(sim, rng, displacement), approx, FREE)
    return sim, displacement, p1, p2, folder


def test_the_moved_points_are_found_and_their_displacements_cover_the_truth(epochs):
    sim, displacement, p1, p2, folder = epochs
    out = folder / "out"
    p = kembla("deformation", p1, p2, "--out", out, "--alpha", "0.01")
    assert p.returncode == 0, p.stderr
    s = json.loads((out / "summary.json").read_text())
    moved_ids = sorted(sim.net.point_ids[j] for j in MOVED)
    assert s["initial_test"]["rejected"] and not s["final_test"]["rejected"]
    assert sorted(s["moved"]) == moved_ids and len(s["stable"]) == len(sim.net.point_ids) - 3
    assert s["options"]["scale_is_datum"]        # free networks, no distance: scale is a datum choice
    mm = 1000.0
    for r in s["points"]:
        j = sim.net.point_ids.index(r["point"])
        error = np.array(r["d_mm"]) - mm * displacement[j]
        if r["status"] == "moved":    # the true displacement inside the 95 % ellipsoid
            assert error @ np.linalg.solve(np.array(r["cov_mm2"]), error) < stats.chi2.ppf(0.999, 3), r["point"]
            assert r["T"] > r["critical"]
    with open(out / "displacements.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["point"] for r in rows] == [r["point"] for r in s["points"]]
    assert {r["status"] for r in rows if r["point"] in moved_ids} == {"moved"}
    assert all(r["T"] == "" for r in rows if r["status"] == "stable")
    assert (out / "deformation.png").stat().st_size > 10_000 and "moved" in (out / "report.html").read_text()
    assert any(line.startswith("  moved ") for line in p.stdout.splitlines())


def test_the_same_epochs_twice_are_congruent(epochs):
    _, _, p1, _, folder = epochs
    p = kembla("deformation", p1, p1, "--out", folder / "same")
    assert p.returncode == 0, p.stderr
    s = json.loads((folder / "same" / "summary.json").read_text())
    assert s["moved"] == [] and s["initial_test"]["omega"] < 1e-6 and not s["initial_test"]["rejected"]


@pytest.mark.parametrize("args, words", [
    (("missing.toml", "{p2}"), "missing.toml"),
    (("{p1}", "{p2}", "--alpha", "0.6"), "--alpha must lie in [1e-10, 0.5]"),
    (("{p1}", "{p2}", "--alpha", "1e-20"), "--alpha must lie in [1e-10, 0.5]"),
    (("{p1}", "{p2}", "--points", "1,2,3,4", "--scale", "observed"), "use --scale datum"),
    (("{p1}", "{p2}", "--points", "1,2"), "at least 3"),
    (("{p1}", "{p2}", "--points", "1,2,nowhere"), "nowhere"),
])
def test_bad_input_is_refused_in_one_line(epochs, args, words):
    _, _, p1, p2, folder = epochs
    args = [a.format(p1=p1, p2=p2) for a in args]
    p = kembla("deformation", *args, "--out", folder / "bad")
    assert p.returncode == 2, p.stdout + p.stderr
    errors = [line for line in p.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and words in errors[0] and p.stderr.strip().endswith(errors[0]), p.stderr
    assert not (folder / "bad").exists()


def _variant(folder, source, datum_lines, control=None):
    """A copy of a project file with another [datum] (and a control file of ``control``:
    id -> (xyz, sigma or None for held))."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("obs.csv", "points.csv"):
        (folder / name).write_text((source.parent / name).read_text())
    text = source.read_text().replace('[datum]\ntype = "free"\n', datum_lines)
    if control:
        held = all(s is None for _, s in control.values())
        rows = ["id, X, Y, Z" + ("" if held else ", sigma")] + [
            f"{p}, {x:.6f}, {y:.6f}, {z:.6f}" + ("" if held else f", {s}") for p, ((x, y, z), s) in control.items()]
        (folder / "control.csv").write_text("\n".join(rows) + "\n")
        text += f'\n[control]\nfile = "control.csv"\nfixed = {"true" if held else "false"}\n'
    (folder / "p.toml").write_text(text)
    return folder / "p.toml"


def test_epochs_with_minimal_constraints_have_their_scale_in_the_datum(epochs):
    """Minimal constraints hold seven coordinates at the approximations: the scale is a
    datum choice, and testing it would call every point moved."""
    sim, displacement, p1, p2, folder = epochs
    minimal = [_variant(folder / f"min{k}", p, '[datum]\ntype = "minimal"\n') for k, p in ((1, p1), (2, p2))]
    p = kembla("deformation", *minimal, "--out", folder / "minimal", "--alpha", "0.01")
    assert p.returncode == 0, p.stderr
    s = json.loads((folder / "minimal" / "summary.json").read_text())
    assert s["options"]["scale_is_datum"]
    assert sorted(s["moved"]) == sorted(sim.net.point_ids[j] for j in MOVED)


def test_held_points_are_refused_and_shared_control_is_warned_about(epochs):
    sim, _, p1, p2, folder = epochs
    truth = {sim.net.point_ids[j]: (sim.truth.xyz[j], None) for j in (0, 5, 9, 14)}
    held = [_variant(folder / f"held{k}", p, "", truth) for k, p in ((1, p1), (2, p2))]
    p = kembla("deformation", *held, "--out", folder / "held")
    errors = [line for line in p.stderr.splitlines() if "error:" in line]
    assert p.returncode == 2 and len(errors) == 1 and "holds 12 coordinates of 4 points" in errors[0], p.stderr
    weighted = {pid: (xyz, 0.0005) for pid, (xyz, _) in truth.items()}
    tied = [_variant(folder / f"tied{k}", p, "", weighted) for k, p in ((1, p1), (2, p2))]
    p = kembla("deformation", *tied, "--out", folder / "tied")
    assert p.returncode == 0, p.stderr
    assert "warning: both epochs are adjusted to weighted control on 4 common points" in p.stderr


def test_object_points_are_tested_against_the_candidates_and_printed(epochs):
    sim, _, p1, p2, folder = epochs
    moved = {sim.net.point_ids[j] for j in MOVED}
    candidates = [p for p in sim.net.point_ids if p not in moved][:10]
    p = kembla("deformation", p1, p2, "--out", folder / "objects", "--points", ",".join(candidates))
    assert p.returncode == 0, p.stderr
    s = json.loads((folder / "objects" / "summary.json").read_text())
    assert sorted(s["stable"]) == sorted(candidates) and s["moved"] == [] and s["readmitted"] == []
    flagged = {r["point"] for r in s["points"] if r["status"] == "object" and r["significant"]}
    assert flagged == moved
    assert all(f"object {pid}:" in p.stdout for pid in moved)
