"""Epoch 2 of a monitoring survey: an object deformed by a displacement field
(``adjust.design.deformed``) and rendered (``render.photographs.render_design``).

Checked against truth that does not come from the code under test: the box's faces
(closed form), a bulge's surface normal from its analytic gradient, the projection of
the displaced centres through the camera model, distances computed pair by pair, and
the epoch-1 render of the same design with the same seed."""

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust.design.deformed import (PATCH_REACH, deformed_design, frame_origin, patch_field,
                                           subdivided_mesh, zero_field)
from kembla.adjust.design.design_file import load_design
from kembla.adjust.design.mesh_points import insert_points
from kembla.adjust.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "cube-render.toml"   # a 1 m box (z from 0 to 1), 60 mm targets on five faces
SHIFT = np.array([0.004, -0.003, 0.002])        # a rigid translation, metres
BUMP_CENTRE, BUMP_RADIUS, BUMP_HEIGHT = np.array([0.15, 0.15]), 0.45, 0.005


def bump_height(xy):
    """A smooth bulge of the top face, h = A (1 − s)³ with s = |xy − c|² / R² < 1, zero
    beyond R (continuous with its first two derivatives), and its gradient."""
    d = xy - BUMP_CENTRE
    s = (d ** 2).sum(axis=1) / BUMP_RADIUS ** 2
    q = np.maximum(1.0 - s, 0.0)
    return BUMP_HEIGHT * q ** 3, (-6.0 * BUMP_HEIGHT * q ** 2 / BUMP_RADIUS ** 2)[:, None] * d


def bulge(points):
    """The bulge, normal to the top face (z = 1): only the top face moves."""
    u = np.zeros_like(points)
    top = points[:, 2] > 1.0 - 1e-3
    u[top, 2] = bump_height(points[top, :2])[0]
    return u


def translation(points):
    return np.broadcast_to(SHIFT, points.shape).copy()


@pytest.fixture(scope="module")
def design():
    return load_design(STUDY)


# -- the mesh: points made vertices, subdivision ---------------------------------------
def test_points_inside_faces_on_edges_and_at_vertices_become_vertices():
    import trimesh
    box = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    points = np.array([[0.5, 0.1, 0.2],      # inside a face of the +x side
                       [0.5, 0.3, -0.3],     # another
                       [0.5, 0.0, 0.0],      # on the diagonal edge of the +x side
                       [0.5, 0.5, 0.5],      # a corner
                       [0.2, -0.5, 0.5],     # on the box's edge between two sides
                       [0.5, 0.12, 0.2],     # a second point in the first point's face
                       [0.7, 0.0, 0.0]])     # off the surface
    v, f, off = insert_points(box.vertices, box.faces, points, 1e-9)
    m = trimesh.Trimesh(v, f, process=False)
    nearest = np.linalg.norm(v[None, :, :] - points[:, None, :], axis=2).min(axis=1)
    np.testing.assert_array_equal(off, [False] * 6 + [True])
    assert np.all(nearest[:6] == 0.0) and nearest[6] > 0.1
    assert m.is_watertight and m.is_winding_consistent
    assert m.area == pytest.approx(6.0, abs=1e-12) and m.volume == pytest.approx(1.0, abs=1e-12)
    assert np.all(m.area_faces > 0)


def test_subdivision_keeps_the_surface_and_bounds_the_edges(design):
    m = subdivided_mesh(design.object_mesh, 0.03, design.targets.xyz)
    on_face = np.abs(m.vertices - [0.0, 0.0, 0.5]).max(axis=1)
    np.testing.assert_allclose(on_face, 0.5, atol=1e-15)  # every vertex on a face of the box
    assert m.edges_unique_length.max() <= 0.03
    assert m.area == pytest.approx(6.0, abs=1e-9) and m.volume == pytest.approx(1.0, abs=1e-9)
    assert m.is_watertight and m.is_winding_consistent
    nearest = np.linalg.norm(m.vertices[None] - design.targets.xyz[:, None], axis=2).min(axis=1)
    assert nearest.max() == 0.0  # every target centre is a vertex


def test_a_mesh_too_fine_for_memory_is_refused(design, monkeypatch):
    monkeypatch.setenv("KEMBLA_MEMORY_LIMIT_GB", "0.001")
    with pytest.raises(InputError, match="max_edge = 0.001 splits 12 faces into about"):
        subdivided_mesh(design.object_mesh, 0.001)


# -- the deformed design ---------------------------------------------------------------
def test_bulge_moves_vertices_targets_and_normals(design):
    dd = deformed_design(design, bulge)
    flat = subdivided_mesh(design.object_mesh, 0.5 * design.targets.diameter, design.targets.xyz)
    np.testing.assert_array_equal(dd.object_mesh.faces, flat.faces)
    np.testing.assert_allclose(dd.object_mesh.vertices, flat.vertices + bulge(flat.vertices), rtol=0, atol=1e-15)
    t0, t = design.targets, dd.targets
    top = t0.xyz[:, 2] > 0.999
    h, grad = bump_height(t0.xyz[:, :2])
    moved = top & (h > 0)
    assert moved.sum() == 4 and h[moved].min() > 0.002
    np.testing.assert_allclose(t.xyz[:, 2] - t0.xyz[:, 2], np.where(top, h, 0.0), atol=1e-15)
    np.testing.assert_array_equal(t.xyz[:, :2], t0.xyz[:, :2])
    # the normal of the surface z = 1 + h(x, y): (−h_x, −h_y, 1) normalised
    n = np.column_stack([-grad, np.ones(len(grad))])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(t.normal[top], n[top], atol=1e-9)
    assert np.degrees(np.arccos(t.normal[moved, 2])).min() > 0.5  # the test can tell a tilt from none
    np.testing.assert_allclose(t.normal[~top], t0.normal[~top], atol=1e-12)


def test_nothing_else_changes(design):
    dd = deformed_design(design, translation)
    assert dd.targets.ids == design.targets.ids and dd.targets.diameter == design.targets.diameter
    for name in ("stations", "cameras", "obstructions", "control", "scale_bars", "datum", "name", "seed", "units",
                 "self_calibration", "margin_px", "max_incidence_deg"):
        assert getattr(dd, name) is getattr(design, name), name
    np.testing.assert_array_equal(dd.targets.xyz, design.targets.xyz + SHIFT)
    np.testing.assert_allclose(dd.targets.normal, design.targets.normal, atol=1e-15)
    np.testing.assert_array_equal(frame_origin(dd), frame_origin(design))  # the scene frame stays


def test_markers_move_with_the_surface(design):
    marker = {"id": 3, "centre": np.array([0.15, 0.0, 1.0]), "normal": np.array([0.0, 0.0, 1.0]),
              "up": np.array([0.0, 1.0, 0.0]), "size": 0.05}
    dd = deformed_design(replace(design, markers=[marker]), bulge)
    h, grad = bump_height(marker["centre"][None, :2])
    m = dd.markers[0]
    np.testing.assert_allclose(m["centre"], marker["centre"] + [0, 0, h[0]], atol=1e-15)
    n = np.array([-grad[0, 0], -grad[0, 1], 1.0])
    np.testing.assert_allclose(m["normal"], n / np.linalg.norm(n), atol=1e-9)
    assert abs(m["up"] @ m["normal"]) < 1e-9 and m["id"] == 3 and m["size"] == 0.05  # up stays in the surface


def test_a_field_of_the_wrong_shape_is_refused(design):
    with pytest.raises(InputError, match="deformation field: returned an array of shape"):
        deformed_design(design, lambda p: p[:, :2])
    with pytest.raises(InputError, match="not finite"):
        deformed_design(design, lambda p: np.full_like(p, np.nan))


def test_patch_field_moves_the_surface_within_reach_with_its_target(design):
    t = design.targets
    group = np.zeros(len(t.ids), bool)
    group[[0, 5, 20]] = True
    d = np.where(group[:, None], np.array([0.001, 0.002, -0.003]) + 0.001 * np.arange(len(t.ids))[:, None], 0.0)
    field = patch_field(t.xyz, d, diameter=t.diameter)
    reach = PATCH_REACH * t.diameter
    assert field.reach == reach and field.max_edge == pytest.approx(reach - 0.5 * t.diameter)
    dd = deformed_design(design, field)
    flat = subdivided_mesh(design.object_mesh, field.max_edge, t.xyz)
    moved = dd.object_mesh.vertices - flat.vertices
    dist = np.linalg.norm(flat.vertices[:, None, :] - t.xyz[None, :, :], axis=2)  # pair by pair
    nearest = dist.argmin(axis=1)
    within = dist.min(axis=1) <= reach
    expect = np.where(within[:, None], d[nearest], 0.0)
    np.testing.assert_allclose(moved, expect, rtol=0, atol=1e-15)
    assert (within & group[nearest]).sum() > 50 and np.all(moved[~within] == 0.0)  # the rest not at all
    np.testing.assert_array_equal(dd.targets.xyz, t.xyz + d)
    # every triangle that reaches into a displaced target's disc lies wholly on its plate
    tri = flat.triangles
    centre = tri.mean(axis=1)
    for k in np.flatnonzero(group):  # three targets
        corner_far = np.linalg.norm(tri - t.xyz[k], axis=2).min(axis=1) <= 0.5 * t.diameter
        inside = np.linalg.norm(centre - t.xyz[k], axis=1) <= 0.5 * t.diameter
        touches = corner_far | inside
        shift = moved[flat.faces[touches]]
        np.testing.assert_allclose(shift, np.broadcast_to(d[k], shift.shape), rtol=0, atol=1e-15)


def test_patch_field_needs_a_reach_that_covers_the_disc():
    with pytest.raises(InputError, match="give the reach"):
        patch_field(np.zeros((1, 3)), np.zeros((1, 3)))
    with pytest.raises(InputError, match="does not cover"):
        patch_field(np.zeros((1, 3)), np.zeros((1, 3)), reach=0.02, diameter=0.06)
    with pytest.raises(InputError, match="one per target centre"):
        patch_field(np.zeros((2, 3)), np.zeros((1, 3)), diameter=0.06)


# -- rendered: epoch 1 and epoch 2 -----------------------------------------------------
def _truth(folder: Path) -> dict:
    rows = csv.DictReader((folder / "truth" / "targets.csv").open())
    return {(r["image"], r["point"]): r for r in rows}


def _measured(folder: Path, truth: dict) -> dict:
    """Intensity-weighted centroids (``measure.centre``) of the visible targets near
    their true image positions, as a study measures them."""
    import cv2
    from kembla.measure.centre import measure_centres
    out = {}
    for image in sorted({k[0] for k, r in truth.items() if r["visible"] == "1"}):
        keys = [k for k, r in truth.items() if k[0] == image and r["visible"] == "1"]
        rough = np.array([[float(truth[k]["intensity_u"]), float(truth[k]["intensity_v"])] for k in keys])
        img = cv2.imread(str(folder / "images" / f"{image}.png"), cv2.IMREAD_UNCHANGED).astype(float)
        out.update(zip(keys, measure_centres(img, rough, 8).uv))
    return out


def _intensity(truth: dict, keys) -> np.ndarray:
    return np.array([[float(truth[k]["intensity_u"]), float(truth[k]["intensity_v"])] for k in keys])


def _projected(design, keys, xyz) -> np.ndarray:
    """Centres projected through each station's camera (``adjust.camera``)."""
    index = {p: i for i, p in enumerate(design.targets.ids)}
    station = {s.label: s for s in design.stations}
    uv = []
    for image, point in keys:  # a loop over image points, for clarity in a test
        s = station[image]
        cam = design.cameras[s.camera].camera
        uv.append(cam.project(((xyz[index[point]] - s.X0) @ np.asarray(s.R).T)[None])[0])
    return np.array(uv)


@pytest.fixture(scope="module")
def epochs(tmp_path_factory, design):
    """The cube rendered as designed, with a zero field, translated and bulged (same
    seed): truth, measured centres and the noiseless radiance of each."""
    pytest.importorskip("mitsuba")
    from kembla.render.photographs import load_settings, render_design
    from kembla.render.variant import choose_variant
    if choose_variant().startswith("scalar"):
        pytest.skip("Mitsuba's scalar variant only (no libLLVM >= 16): run `make setup` as root to install libllvm19")
    settings = load_settings(STUDY)
    out = tmp_path_factory.mktemp("epochs")
    runs = {"designed": None, "zero": zero_field, "translated": translation, "bulged": bulge}
    res = {}
    for name, field in runs.items():
        info = render_design(design, settings, out / name, field=field)
        truth = _truth(out / name)
        res[name] = {"truth": truth, "measured": _measured(out / name, truth), "folder": out / name,
                     "radiance": {k: np.load(v) for k, v in info["radiance_files"].items()}}
    return res


@pytest.mark.slow
def test_zero_field_renders_the_designed_images(epochs):
    """A zero field changes nothing but the triangulation: the same truth, the same
    noiseless radiance to float32 (the subdivided mesh is hit at points rounded
    otherwise: relative differences up to 2e-6) but for the odd pixel where a sample
    falls on a disc's rim, and the same measured centres."""
    a, b = epochs["designed"], epochs["zero"]
    assert a["truth"].keys() == b["truth"].keys()
    for k, r in a["truth"].items():
        for c, v in r.items():
            try:
                assert float(v) == pytest.approx(float(b["truth"][k][c]), abs=1e-9), (k, c)
            except ValueError:  # image, point, reason
                assert v == b["truth"][k][c], (k, c)
    x = np.concatenate([a["radiance"][i].ravel() for i in sorted(a["radiance"])])
    y = np.concatenate([b["radiance"][i].ravel() for i in sorted(a["radiance"])])
    rendered = x > 0
    off = np.abs(x - y) > 1e-5 * x  # float32 rounding of the hit points gives at most 2e-6
    assert rendered.sum() > 50_000 and off.sum() < 1e-4 * rendered.sum()
    keys = sorted(a["measured"])
    d = np.array([a["measured"][k] - b["measured"][k] for k in keys])
    assert np.abs(d).max() < 0.01 and np.sqrt((d ** 2).mean()) < 0.001


@pytest.mark.slow
def test_translated_targets_move_as_their_projected_centres(epochs, design):
    a, b = epochs["designed"], epochs["translated"]
    keys = sorted(set(a["measured"]) & set(b["measured"]))
    assert len(keys) > 100
    predicted = _projected(design, keys, design.targets.xyz + SHIFT) - _projected(design, keys, design.targets.xyz)
    measured = np.array([b["measured"][k] - a["measured"][k] for k in keys])
    assert np.abs(predicted).max() > 0.5  # the shift is many times the measuring noise
    # the truth of epoch 2 is the projection of the displaced centres
    np.testing.assert_allclose(np.array([[float(b["truth"][k]["proj_u"]), float(b["truth"][k]["proj_v"])]
                                         for k in keys]),
                               _projected(design, keys, design.targets.xyz + SHIFT), atol=1e-6)
    slope = np.sum(measured * predicted) / np.sum(predicted ** 2)
    assert abs(slope - 1) < 0.03
    assert np.sqrt(np.mean((measured - predicted) ** 2)) < 0.04
    # measured minus truth as small as for the designed object
    err = {n: np.array([e["measured"][k] for k in keys]) - _intensity(e["truth"], keys) for n, e in
           (("designed", a), ("translated", b))}
    rms = {n: np.sqrt(np.mean(e ** 2)) for n, e in err.items()}
    assert rms["translated"] < 1.2 * rms["designed"] + 0.002, rms


def _window_sees(design, image, uv_centre, half_px, points) -> bool:
    """Does any of ``points`` project into the window of ``half_px`` around ``uv_centre``?"""
    s = next(s for s in design.stations if s.label == image)
    cam = design.cameras[s.camera].camera
    Xc = (points - s.X0) @ np.asarray(s.R).T
    uv = cam.project(Xc[Xc[:, 2] < 0])
    return bool(np.any(np.abs(uv - uv_centre).max(axis=1) <= half_px))


@pytest.mark.slow
def test_bulged_targets_move_and_the_rest_render_the_same_pixels(epochs, design):
    """Against epoch 1 on the same mesh (the zero field, as a monitoring study renders
    it): the targets under the bulge move by the projection of their displacement;
    where a window sees nothing that moved, the noiseless radiance is bit for bit the
    same (the scene frame and the sampler are shared)."""
    a, b = epochs["zero"], epochs["bulged"]
    keys = sorted(set(a["measured"]) & set(b["measured"]))
    moved_xyz = deformed_design(design, bulge).targets.xyz
    predicted = _projected(design, keys, moved_xyz) - _projected(design, keys, design.targets.xyz)
    measured = np.array([b["measured"][k] - a["measured"][k] for k in keys])
    under = np.abs(predicted).max(axis=1) > 1e-3
    assert under.sum() >= 8 and np.abs(predicted[under]).max() > 0.25
    assert np.abs(measured[under] - predicted[under]).max() < 0.1
    assert np.sqrt(np.mean((measured[under] - predicted[under]) ** 2)) < 0.04
    # targets whose windows see no moved vertex: bit-identical radiance, identical centres
    flat = subdivided_mesh(design.object_mesh, 0.5 * design.targets.diameter, design.targets.xyz)
    lifted = flat.vertices[bulge(flat.vertices)[:, 2] > 0]
    size = 24  # the crop windows of this study
    clear = [i for i, k in enumerate(keys)
             if not _window_sees(design, k[0], _intensity(a["truth"], [k])[0], size, lifted)]
    assert len(clear) > 60
    for i in clear:
        image = keys[i][0]
        u, v = np.round(_intensity(a["truth"], [keys[i]])[0]).astype(int)
        win = np.s_[max(v - 8, 0):v + 8, max(u - 8, 0):u + 8]
        np.testing.assert_array_equal(b["radiance"][image][win], a["radiance"][image][win])


@pytest.mark.slow
def test_epoch_2_is_not_served_from_epoch_1s_cache(tmp_path, design):
    """Rendered into the same folder, the deformed design gets renders of its own (the
    cache key counts the moved mesh and targets) and its own truth."""
    pytest.importorskip("mitsuba")
    from kembla.render.photographs import load_settings, render_design
    small = replace(design, stations=design.stations[:2])
    settings = load_settings(STUDY)
    said = []
    first = render_design(small, settings, tmp_path, field=zero_field, progress=lambda *a: said.append(a[-1]))
    before = _truth(tmp_path)
    second = render_design(small, settings, tmp_path, field=translation, progress=lambda *a: said.append(a[-1]))
    after = _truth(tmp_path)
    assert all(s.startswith("rendered") for s in said)
    assert set(first["radiance_files"].values()).isdisjoint(second["radiance_files"].values())
    k = next(k for k, r in before.items() if r["visible"] == "1")
    assert float(after[k]["proj_u"]) != float(before[k]["proj_u"])
    render_design(small, settings, tmp_path, field=translation, progress=lambda *a: said.append(a[-1]))
    assert said[-2:] == ["cached", "cached"]  # the same deformation again: its own cache
