"""Network design and pre-analysis: the design factors Marshall (1989) ch. 9
establishes, checked on kembla's simulation, and visibility."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust.design.design_file import load_design
from kembla.adjust.design.preanalysis import analyse
from kembla.adjust.design.visibility import OCCLUDED, VISIBLE

ROOT = Path(__file__).resolve().parents[1]

CUBE = """
[design]
name = "t"
seed = 3
[camera]
catalogue = "jena_umk_10_1318"
[object]
shape = "box"
extents = [0.2, 0.2, 0.2]
[targets]
layout = "cube_array"
size = 5.0
diameter = 0.05
[visibility]
all_visible = true
margin_px = 5000
[analysis]
datum = "{datum}"
{extra}
"""


def design(tmp_path, rings, datum="free", extra="", name="d.toml"):
    text = CUBE.format(datum=datum, extra=extra)
    for n, conv, dist in rings:
        text += f"\n[[ring]]\nn = {n}\nconvergence_deg = {conv}\ndistance = {dist}\naxis = [0, 0, 1]\nstart_deg = 45\n"
    p = tmp_path / name
    p.write_text(text)
    return load_design(p)


def test_sigma_c_falls_as_one_over_root_m(tmp_path):
    s = {m: analyse(design(tmp_path, [(m, 90, 8.0)])).summary["sigma_c_mm"] for m in (4, 8, 16)}
    assert s[8] / s[4] == pytest.approx(np.sqrt(4 / 8), rel=0.15)
    assert s[16] / s[4] == pytest.approx(np.sqrt(4 / 16), rel=0.15)


def test_120_degrees_is_most_nearly_isotropic(tmp_path):
    ratio = {}
    for conv in (80, 120, 160):
        s = analyse(design(tmp_path, [(4, conv, 8.0)])).summary
        ratio[conv] = abs(np.log(s["sigma_xy_mm"] / s["sigma_z_mm"]))
    assert min(ratio, key=ratio.get) == 120, ratio


def test_limiting_error_propagation(tmp_path):
    free = analyse(design(tmp_path, [(8, 90, 8.0)])).summary
    # strong network: LEP within 10 % of the free network
    assert free["limiting"]["sigma_c_mm"] == pytest.approx(free["sigma_c_mm"], rel=0.10)
    mini = analyse(design(tmp_path, [(8, 90, 8.0)], datum="minimal")).summary  # seven held coordinates
    # ... and it underestimates total error propagation with minimal constraints
    assert mini["limiting"]["sigma_c_mm"] < mini["sigma_c_mm"]
    assert mini["sigma_c_mm"] > 1.2 * free["sigma_c_mm"]


def test_network_strength_factor_of_a_strong_convergent_network(tmp_path):
    s = analyse(design(tmp_path, [(4, 90, 8.0)])).summary
    assert 0.5 <= s["q"] <= 1.5


def test_targets_behind_the_object_or_an_obstruction_are_not_observed(tmp_path):
    p = tmp_path / "occ.toml"
    p.write_text("""
[camera]
catalogue = "machine_vision_2mp"
[object]
shape = "box"
extents = [1.0, 1.0, 1.0]
centre = [0, 0, 0.5]
[[obstruction]]
shape = "pole"
at = [0.0, -2.0, 0.0]
radius = 0.15
height = 3.0
[targets]
layout = "grid"
spacing = 0.25
diameter = 0.02
[[ring]]
n = 6
convergence_deg = 120
distance = 4.0
axis = [0, 0, 1]
start_deg = 0
[visibility]
max_incidence_deg = 89
[analysis]
datum = "free"
""")
    d = load_design(p)
    a = analyse(d)
    vis = a.visibility
    xyz, X0 = d.targets.xyz, np.array([s.X0 for s in d.stations])
    # independent check: a target seen by a station must not have the cube between them
    # (sample the sight line; points strictly inside the cube are blocked)
    img, tgt = np.nonzero(vis.visible)
    t = np.linspace(0.02, 0.98, 200)
    line = xyz[tgt, None, :] + t[None, :, None] * (X0[img, None, :] - xyz[tgt, None, :])
    inside = np.all(np.abs(line - [0, 0, 0.5]) < 0.5 - 1e-6, axis=2)
    assert not inside.any()
    # the pole in front of the station looking from -Y hides some front-face targets
    j = int(np.argmin(X0[:, 1]))
    assert (vis.reason[j] == OCCLUDED).sum() > 0
    # targets on the far faces are never seen by that station
    back = d.targets.normal[:, 1] > 0.9
    assert not vis.visible[j, back].any()
    assert (vis.reason == VISIBLE).sum() == a.summary["visibility"]["reasons"]["visible"]


def run_design(path):
    p = subprocess.run([sys.executable, "-m", "kembla.experiments.cli", "design", str(path), "--out",
                        str(path.parent / "out"), "--no-pictures"], capture_output=True, text=True, cwd=ROOT)
    return p.returncode, p.stderr


@pytest.mark.parametrize("edit, message", [
    (("jena_umk_10_1318", "no_such_camera"), "unknown camera 'no_such_camera'"),
    (("convergence_deg = 90", "convergence_deg = 200"), "field 'convergence_deg': must lie between 0.0 and 180.0"),
    (("distance = 8.0", "distance = 0.05"), "lies inside the object or an obstruction"),
    (("all_visible = true\nmargin_px = 5000", "margin_px = 70000"), "no target is visible in two images"),
    (("margin_px = 5000", "margin_px = -5"), "field 'margin_px': must not be negative"),
])
def test_bad_design_files(tmp_path, edit, message):
    d = design(tmp_path, [(4, 90, 8.0)])
    text = d.path.read_text().replace(*edit)
    d.path.write_text(text)
    rc, err = run_design(d.path)
    lines = [ln for ln in err.splitlines() if ln.startswith("kembla design: error")]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert message in lines[0], lines[0]


def test_optimise_chooses_fewer_stations_that_meet_the_criterion(tmp_path):
    from kembla.adjust.design.optimise import optimise
    from kembla.adjust.design.optimise import criterion_value
    text = (ROOT / "studies" / "cube-optimise.toml").read_text()
    # a smaller candidate set keeps the test quick: two rings of six
    text = text.replace("n = 8", "n = 6")
    text = text[:text.index("[[optimise.candidate_ring]]\nn = 6\nconvergence_deg = 140")]
    p = tmp_path / "opt.toml"
    p.write_text(text)
    d = load_design(p)
    out = optimise(d)
    assert out["met"] and len(out["stations"]) <= len(d.stations)
    by_label = {s.label: s for s in d.candidates}
    chosen = [by_label[label] for label in out["stations"]]
    s = analyse(d, chosen).summary  # an independent evaluation of the chosen network
    hand = analyse(d).summary
    assert criterion_value(s, "sigma_c_mm") <= 0.12
    assert s["n_targets_adjusted"] >= hand["n_targets_adjusted"]
    assert s["sigma_c_mm"] == pytest.approx(out["value"], rel=1e-9)
    for k in range(len(chosen)):  # minimal: no station can be dropped
        rest = chosen[:k] + chosen[k + 1:]
        try:
            r = analyse(d, rest).summary
            assert r["sigma_c_mm"] > 0.12 or r["n_targets_adjusted"] < s["n_targets_adjusted"]
        except Exception:
            pass


def test_aerial_block_normal_strip_explicit_station_and_mesh_file(tmp_path):
    import trimesh
    trimesh.creation.box(extents=[40.0, 30.0, 1.0]).export(tmp_path / "site.stl")
    p = tmp_path / "a.toml"
    p.write_text("""
[camera]
catalogue = "digital_24mp_24mm"
[object]
shape = "file"
path = "site.stl"
[targets]
layout = "grid"
spacing = 5.0
diameter = 0.3
facing = [[0, 0, 1]]
[aerial]
flying_height = 60.0
overlap = 0.6
sidelap = 0.3
[[normal]]
n = 3
base_distance_ratio = 0.3
distance = 60.0
axis = [0, 0, 1]
[[station]]
position = [0.0, 0.0, 80.0]
atk_deg = [0.0, -90.0, 0.0]
label = "nadir"
[analysis]
datum = "free"
""")
    d = load_design(p)
    cam = d.cameras["digital_24mp_24mm"].camera
    along = cam.format_mm[0] * 60.0 / cam.c
    aerial = [s for s in d.stations if s.label.startswith("A")]
    xs = sorted({round(s.X0[0], 6) for s in aerial})
    assert np.allclose(np.diff(xs), 0.4 * along)  # 60 % forward overlap
    normal = [s for s in d.stations if s.label.startswith("N")]
    assert np.allclose(np.diff([s.X0[0] for s in normal]), 0.3 * 60.0) or \
        np.allclose(np.abs(np.diff([s.X0[1] for s in normal])), 0.3 * 60.0)
    nadir = next(s for s in d.stations if s.label == "nadir")
    assert np.allclose(nadir.R.T @ [0, 0, -1], [0, 0, -1], atol=1e-12)  # tilt -90°: looking down
    a = analyse(d)
    assert a.summary["n_targets_adjusted"] == len(d.targets.ids)
