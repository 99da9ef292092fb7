"""Pictures of ``kembla design``: every file a readable PNG, one picture per station, and
the plotted data the data of the analysis (not merely some picture)."""

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from kembla.adjust.design.design_file import load_design
from kembla.adjust.design.preanalysis import analyse
from kembla.experiments import design_plots as dp

STUDY = Path(__file__).resolve().parents[1] / "studies" / "cube-ring.toml"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def cube_ring():
    design = load_design(STUDY)
    return design, analyse(design)


def _collection(fig, gid, ax=0):
    hits = [c for c in fig.axes[ax].collections if c.get_gid() == gid]
    assert len(hits) == 1, f"one collection '{gid}' expected, found {len(hits)}"
    return hits[0]


def _rows(a):
    """The rows of ``a`` in lexical order: the same rows in any order compare equal."""
    return a[np.lexsort(a.T)]


def test_draw_all_writes_png_files(cube_ring, tmp_path):
    design, result = cube_ring
    out = tmp_path / "new" / "dir"  # created if missing
    files = dp.draw_all(design, result, out)
    names = [f.name for f in files]
    assert names[0] == "plan.png" and names[-1] == "ellipsoids.png"
    stations = [n for n in names if n.startswith("station_")]
    assert len(design.stations) == 8
    assert stations == [f"station_{s.label}.png" for s in design.stations]
    for f in files:
        assert f.parent == out and f.is_file()
        assert f.read_bytes()[:8] == PNG_SIGNATURE
        img = mpimg.imread(f)
        assert min(img.shape[:2]) > 100
        assert img[..., :3].std() > 0.01  # not a blank picture
    assert sorted(p.name for p in out.iterdir()) == sorted(names)  # no temporary files left


def test_station_points_are_the_projections_of_the_visible_targets(cube_ring):
    design, result = cube_ring
    vis = result.visibility.visible
    for j in (0, 3):
        st = design.stations[j]
        cam = design.cameras[st.camera].camera
        uv = cam.project((design.targets.xyz - st.X0) @ st.R.T)  # independent projection
        expected = uv[vis[j]]
        got = dp.station_points(design, result, j)
        assert got.shape == (vis[j].sum(), 2) and 0 < len(got) < len(design.targets.ids)
        np.testing.assert_allclose(got, expected, atol=1e-6)
        assert np.all((got > 0) & (got < [cam.width_px, cam.height_px]))
        fig = dp.draw_station(design, result, j)
        np.testing.assert_allclose(_collection(fig, "visible").get_offsets(), expected, atol=1e-6)
        ax = fig.axes[0]
        assert ax.get_ylim()[0] > ax.get_ylim()[1]  # v down
        assert f"{vis[j].sum()} targets visible" in ax.get_title()
        # grey: in front of the camera and inside the format, but rejected by the check
        front = ((design.targets.xyz - st.X0) @ st.R.T)[:, 2] < 0
        inside = (uv > 0).all(axis=1) & (uv < [cam.width_px, cam.height_px]).all(axis=1)
        np.testing.assert_allclose(_collection(fig, "rejected").get_offsets(), uv[~vis[j] & front & inside],
                                   atol=1e-6)


def test_plan_colours_targets_by_their_rays(cube_ring):
    design, result = cube_ring
    fig = dp.draw_plan(design, result)
    sc = _collection(fig, "targets")
    rays = result.visibility.rays_per_target()
    plotted = np.column_stack([sc.get_offsets(), sc.get_array()])
    expected = np.column_stack([design.targets.xyz[:, :2], rays])
    assert len(design.control) == 0 and len(plotted) == len(expected)
    np.testing.assert_allclose(_rows(plotted), _rows(expected))
    assert len(np.unique(rays)) > 1
    assert f"{len(design.stations)} stations" in fig.axes[0].get_title()


def test_field_of_view_wedge_contains_the_viewing_axis(cube_ring):
    design, _ = cube_ring
    for st in design.stations:
        kind, t1, t2 = dp.field_of_view(design, st)
        assert kind == "wedge"
        axis = -st.R[2]
        az = np.degrees(np.arctan2(axis[1], axis[0]))
        assert t1 < az < t2
        cam = design.cameras[st.camera].camera
        half = np.degrees(np.arctan(max(cam.format_mm) / 2 / cam.c))
        assert half < (t2 - t1) < 4 * half  # tilted down: wider than the level half-angles


def test_ellipses_are_the_covariance_blocks_exaggerated(cube_ring):
    design, result = cube_ring
    xyz, ell, k = dp.ellipse_data(design, result)
    Q = result.cofactors.point_blocks()
    assert len(xyz) == len(result.observed_targets) == len(Q)
    for plane, idx in (("XY", [0, 1]), ("XZ", [0, 2])):
        semi, angle = ell[plane]
        C = Q[:, idx][:, :, idx]
        # semi-axes² are the eigenvalues; the major axis is an eigenvector
        np.testing.assert_allclose(semi[:, 0] ** 2 + semi[:, 1] ** 2, np.trace(C, axis1=1, axis2=2), rtol=1e-9)
        np.testing.assert_allclose(semi[:, 0] * semi[:, 1], np.sqrt(np.linalg.det(C)), rtol=1e-6)
        t = np.radians(angle)
        e = np.stack([np.cos(t), np.sin(t)], 1)
        np.testing.assert_allclose(np.einsum("kab,kb->ka", C, e), semi[:, :1] ** 2 * e, atol=1e-12)
    biggest = max(ell["XY"][0].max(), ell["XZ"][0].max())
    assert 0.045 <= k * biggest / 1.0 <= 0.05  # the cube is 1 m across
    fig = dp.draw_ellipses(design, result)
    for ax, plane in zip(fig.axes, ("XY", "XZ")):
        coll = _collection(fig, f"ellipses_{plane}", fig.axes.index(ax))
        assert len(coll.get_offsets()) == len(xyz)
    assert f"× {k:g}" in fig.get_suptitle()


def test_exaggeration_rounds_down_to_two_figures():
    assert dp.exaggeration(1e-4, 1.0) == 500
    assert dp.exaggeration(1.03e-4, 1.0) == 480
    assert dp.exaggeration(0.0, 1.0) == 1.0
