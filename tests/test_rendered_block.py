"""The rendered aerial block (studies/aerial/rendered-block.toml): the terrain object
(a seeded heightfield facing up), the terrain grid of signalised targets (flat on the
surface, each disc wholly on one face), and the whole study rendered, measured and
adjusted to a consistent verdict."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from kembla.adjust.design import objects
from kembla.adjust.design.design_file import load_design
from kembla.adjust.design.design_schema import DesignFile
from kembla.adjust.design.targets import drop_onto_surface, inset_in_triangles, plan_grid, terrain_grid_targets
from kembla.adjust.errors import InputError
from kembla.adjust.schema import validate

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "aerial" / "rendered-block.toml"


# --- the terrain ------------------------------------------------------------------------

def test_terrain_faces_up_spans_its_size_and_has_its_relief():
    centre = np.array([120.0, -40.0, 310.0])
    m = objects.terrain([180.0, 150.0], 24.0, 150.0, 32, centre, seed=3)
    # the winding gives the normals: every face looks up
    assert (m.face_normals[:, 2] > 0).all()
    np.testing.assert_allclose(m.bounds[:, :2], [centre[:2] - [90, 75], centre[:2] + [90, 75]], atol=1e-9)
    z = m.vertices[:, 2]
    assert np.ptp(z) == pytest.approx(24.0, rel=1e-12)
    assert 0.5 * (z.min() + z.max()) == pytest.approx(centre[2], abs=1e-9)
    # square-ish cells: 32 along the 180 m side, 27 along the 150 m side
    assert len(m.faces) == 2 * 32 * 27 and len(m.vertices) == 33 * 28
    # a heightfield: one vertex per plan position, Z up, no face seen edge-on
    assert len(np.unique(np.round(m.vertices[:, :2], 6), axis=0)) == len(m.vertices)


def test_terrain_is_reproducible_from_its_seed():
    a = objects.terrain([100.0, 100.0], 10.0, 60.0, 16, seed=5)
    b = objects.terrain([100.0, 100.0], 10.0, 60.0, 16, seed=5)
    c = objects.terrain([100.0, 100.0], 10.0, 60.0, 16, seed=6)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert np.abs(a.vertices[:, 2] - c.vertices[:, 2]).max() > 1.0
    assert np.ptp(objects.terrain([100.0, 100.0], 0.0, 60.0, 8).vertices[:, 2]) == 0.0


def test_terrain_heights_have_the_wavelength_asked_for():
    """The surface's spectrum lies in the band of its sinusoids' wavelengths, λ·[0.75,
    1.25]: measured by a 2-D FFT over many wavelengths, not from the code's formula."""
    n, size, wavelength = 512, 4000.0, 150.0
    x, y = np.meshgrid(np.arange(n) * size / n, np.arange(n) * size / n)
    z = objects.terrain_heights(x, y, 10.0, wavelength, np.random.default_rng(2))
    power = np.abs(np.fft.fft2(z * np.outer(np.hanning(n), np.hanning(n)))) ** 2
    k = 2 * np.pi * np.fft.fftfreq(n, size / n)
    kk = np.hypot(*np.meshgrid(k, k))
    band = (kk > 0.8 * 2 * np.pi / (1.25 * wavelength)) & (kk < 1.2 * 2 * np.pi / (0.75 * wavelength))
    assert power[band].sum() / power[kk > 0].sum() > 0.95


# --- the targets on it ------------------------------------------------------------------

def _edge_distances(points, tri):
    """In-plane distance of each point (n, 3) to the three edge lines of its triangle."""
    out = []
    for a, b in ((0, 1), (1, 2), (2, 0)):  # the three edges
        e = tri[:, b] - tri[:, a]
        d = points - tri[:, a]
        out.append(np.linalg.norm(np.cross(e, d), axis=1) / np.linalg.norm(e, axis=1))
    return np.stack(out, axis=1)


def test_terrain_grid_targets_lie_flat_on_the_surface_each_on_one_face():
    m = objects.terrain([180.0, 150.0], 24.0, 150.0, 64, [0.0, 0.0, 50.0], seed=3)
    diameter = 0.8
    xyz, normal, too_small = terrain_grid_targets(m, 18.0, 10.0, diameter)
    assert too_small == 0 and len(xyz) == 9 * 8
    # distance to the mesh, face by face (brute force: every target against every face)
    n, t = len(xyz), len(m.faces)
    closest = trimesh.triangles.closest_point(np.tile(m.triangles, (n, 1, 1)), np.repeat(xyz, t, axis=0))
    dist = np.linalg.norm(closest - np.repeat(xyz, t, axis=0), axis=1).reshape(n, t)
    assert dist.min(axis=1).max() < 1e-6 * 180.0
    on = dist < 1e-9 * 180.0
    face = np.argmax(on, axis=1)
    # the normal is that of a face the centre lies on, and the whole disc lies on it
    agree = np.abs(m.face_normals[None] - normal[:, None]).max(axis=2) < 1e-12
    assert (agree & on).any(axis=1).all()
    assert (_edge_distances(xyz, m.triangles[face]) >= 0.5 * diameter - 1e-9).all()
    # near the plan grid: moved within the face by at most r / sin(22.5°) (the sharpest
    # corner of these cells' triangles is 45°)
    moved = np.linalg.norm(xyz[:, :2] - plan_grid(m, 18.0, 10.0), axis=1)
    assert moved.max() <= 0.5 * diameter / np.sin(np.radians(22.5)) + 1e-9


def test_inset_moves_a_disc_just_inside_its_triangle(rng):
    tri = rng.normal(size=(400, 3, 3)) * 5.0
    lam = rng.dirichlet([1, 1, 1], size=400)
    p = np.einsum("nk,nka->na", lam, tri)
    inradius = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) / sum(
        np.linalg.norm(tri[:, a] - tri[:, b], axis=1) for a, b in ((0, 1), (1, 2), (2, 0)))
    radius = 0.6 * np.median(inradius)
    q, fits = inset_in_triangles(p, tri, radius)
    np.testing.assert_array_equal(fits, inradius >= radius)
    d_before, d_after = _edge_distances(p, tri), _edge_distances(q[fits], tri[fits])
    assert (d_after >= radius - 1e-9).all()
    # in the plane, and unmoved where the disc already fitted
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.abs(np.einsum("na,na->n", q - tri[:, 0], normal / np.linalg.norm(normal, axis=1)[:, None])).max() < 1e-9
    stays = fits & (d_before.min(axis=1) >= radius)
    np.testing.assert_allclose(q[stays], p[stays], atol=1e-12)
    # just far enough: the moved disc touches an edge
    moved = fits & ~stays
    assert moved.sum() > 20
    np.testing.assert_allclose(_edge_distances(q[moved], tri[moved]).min(axis=1), radius, rtol=1e-9)


def test_dropping_onto_a_box_finds_its_top():
    box = objects.box([2.0, 2.0, 1.0], [0.0, 0.0, 0.5])
    xyz, face = drop_onto_surface(box.triangles, box.face_normals, np.array([[0.3, -0.2], [5.0, 5.0]]))
    np.testing.assert_allclose(xyz[0], [0.3, -0.2, 1.0])
    np.testing.assert_allclose(box.face_normals[face[0]], [0, 0, 1], atol=1e-12)
    assert face[1] == -1


# --- the schema -------------------------------------------------------------------------

def _design(**object_table):
    return {"camera": {"id": "c", "c": 24.0, "width_px": 100, "height_px": 100, "pixel_pitch_mm": 0.01},
            "object": {"shape": "terrain", **object_table},
            "targets": {"layout": "terrain_grid", "spacing": 10.0, "diameter": 0.5},
            "aerial": {"flying_height": 100.0}}


@pytest.mark.parametrize("table, message", [
    ({"size": [10.0, 10.0], "wavelength": 5.0}, "[object]: shape 'terrain' needs field 'relief'"),
    ({"size": [10.0, 10.0], "relief": 1.0, "wavelength": 5.0, "extents": [1, 1, 1]},
     "[object] field 'extents': not used by shape 'terrain'"),
    ({"size": [10.0, -1.0], "relief": 1.0, "wavelength": 5.0}, "[object] field 'size'"),
    ({"size": [10.0, 10.0], "relief": -1.0, "wavelength": 5.0}, "[object] field 'relief'"),
    ({"size": [10.0, 10.0], "relief": 1.0, "wavelength": 5.0, "resolution": 0}, "[object] field 'resolution'"),
    ({"size": [10.0, 10.0], "relief": 1.0, "wavelength": 5.0, "reliefs": 1.0},
     "unknown field 'reliefs' (did you mean 'relief'?)"),
])
def test_a_bad_terrain_is_one_line(table, message):
    with pytest.raises(InputError) as err:
        validate(DesignFile, _design(**table), "d.toml")
    line = str(err.value)
    assert message in line and "\n" not in line, line


def test_targets_larger_than_the_terrain_faces_are_refused(tmp_path):
    text = STUDY.read_text().replace("resolution = 64", "resolution = 400")
    path = tmp_path / "fine.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=r"\[targets\] field 'diameter': \d+ targets are larger than the face"):
        load_design(path)


def test_the_shipped_block_has_its_targets_and_photographs():
    d = load_design(STUDY)
    assert 40 <= len(d.targets.ids) <= 80
    assert sorted(s.label for s in d.stations) == [f"A{j}.{i}" for j in (1, 2) for i in (1, 2, 3, 4)]
    assert len(d.control) == 6 and d.control_sigma == 0.0005


# --- the whole study --------------------------------------------------------------------

@pytest.mark.slow
def test_the_block_renders_measures_and_adjusts_consistently(tmp_path):
    pytest.importorskip("mitsuba")
    from kembla.render.variant import choose_variant
    if choose_variant().startswith("scalar"):
        pytest.skip("Mitsuba's scalar variant only: too slow for this test")
    out = tmp_path / "block"
    r = subprocess.run([sys.executable, "-m", "kembla.experiments.cli", "study", str(STUDY), "--out", str(out),
                        "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr
    with open(out / "render" / "truth" / "targets.csv", newline="") as f:
        visible = {(row["image"], row["point"]) for row in csv.DictReader(f) if row["visible"] == "1"}
    with open(out / "measure" / "observations.csv", newline="") as f:
        measured = {(row["image"], row["point"]) for row in csv.DictReader(f)}
    assert len(visible) > 150 and measured == visible
    s = json.loads((out / "summary.json").read_text())
    assert s["verdict"] == "predicted precision is consistent with achieved accuracy", s["verdict"]
    for a in "xyz":
        assert s["rmse_mm"][a] < 1.5 * s["mean_sigma_mm"][a], (a, s["rmse_mm"], s["mean_sigma_mm"])
    assert set(s["io_z_scores"]) == {"c"} and abs(s["io_z_scores"]["c"]) < 3
