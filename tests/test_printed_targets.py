"""Printed dark dots on a lit sheet: rendered without artefacts anywhere in the scene,
centred by the flat-field model, and with sigmas that match the scatter of noise draws.

The sheet spans the world origin out to 1.35 m, as the calibration sheet does: a disc
lifted over the paper once rendered the dots near the origin 0.05 px off (Mitsuba's ray
epsilon grows with the distance from the origin, docs/render.md)."""

import numpy as np
import pytest

from kembla.adjust.design.design_file import load_design

SHEET = """
[design]
units = "m"
[camera]
id = "sheet"
c = 8.0
width_px = 1024
height_px = 768
pixel_pitch_mm = 0.006
K1 = 2e-3
P1 = -5e-5
[object]
shape = "box"
extents = [1.5, 1.5, 0.01]
centre = [0.6, 0.6, -0.005]
[targets]
layout = "grid"
spacing = 0.15
diameter = 0.04
margin = 0.06
facing = [[0, 0, 1]]
[[station]]
label = "fronto"
position = [0.6, 0.6, 2.6]
look_at = [0.6, 0.6, 0.0]
[[station]]
label = "oblique"
position = [-0.9, 0.6, 2.1]
look_at = [0.6, 0.6, 0.0]
kappa_deg = 90
[visibility]
margin_px = 30
max_incidence_deg = 75
[analysis]
datum = "free"
"""


@pytest.fixture(scope="module")
def sheet(tmp_path_factory):
    pytest.importorskip("mitsuba")
    from kembla.render.renderer import Renderer, RenderSettings
    from kembla.render.photographs import windows_for
    from kembla.render.truth import image_centroid, rim_ellipse, target_truth
    from kembla.render.variant import choose_variant
    if choose_variant().startswith("scalar"):
        pytest.skip("Mitsuba's scalar variant only: too slow for this test")
    tmp = tmp_path_factory.mktemp("sheet")
    (tmp / "sheet.toml").write_text(SHEET)
    d = load_design(tmp / "sheet.toml")
    cam = d.cameras["sheet"].camera
    t = d.targets
    s = RenderSettings(spp=256, material="printed", flash_intensity=3.0, ambient=0.3)
    r = Renderer(d, s, tmp / "scene")
    out = []
    for st in d.stations:
        proj, ell, axes = target_truth(cam, st.R, st.X0, t.xyz, t.normal, 0.5 * t.diameter)
        half = int(np.ceil(axes[:, 0].max())) + 6
        ok = ((ell > half + 2) & (ell < np.array([cam.width_px, cam.height_px]) - half - 2)).all(axis=1)
        wins = windows_for(ell, axes, ok, 2 * half + 8, cam.width_px, cam.height_px)
        img = r.render_image(cam, st.R, st.X0, 7, wins)
        truth = {"area": image_centroid(cam, st.R, st.X0, t.xyz, t.normal, 0.5 * t.diameter),
                 "ellipse": rim_ellipse(cam, st.R, st.X0, t.xyz, t.normal, 0.5 * t.diameter)}
        out.append((st, img, ok, ell, half, truth))
    return d, cam, out


def test_printed_dots_are_unbiased_near_and_far_from_the_origin(sheet):
    """Noiseless, 256 spp: the flat-field centroid against the exact area centroid and
    the ellipse fit against the ellipse through the exact rim, in every region of the
    sheet: |mean| < 0.005 px."""
    from kembla.measure.centre import measure_centres
    d, cam, renders = sheet
    xyz = d.targets.xyz
    near = np.abs(xyz[:, :2]).max(axis=1) < 0.44        # where the lifted discs were shifted
    centre = np.linalg.norm(xyz - 0.5 * (xyz.min(0) + xyz.max(0)), axis=1) < 0.44  # the scene frame's origin
    for estimator, kind in (("centroid", "area"), ("ellipse", "ellipse")):
        err, idx = [], []
        for st, img, ok, ell, half, truth in renders:
            k = np.flatnonzero(ok)
            c = measure_centres(img, ell[k], half, estimator, "dark", background="flat_field")
            err.append(c.uv - truth[kind][k])
            idx.append(k)
        err, idx = np.concatenate(err), np.concatenate(idx)
        for name, region in (("near the world origin", near), ("far from it", ~near),
                             ("near the scene's centre", centre), ("far from it", ~centre)):
            m = region[idx]
            mean = err[m].mean(axis=0)
            print(f"{estimator} {name}: {m.sum()} dots, mean error {mean.round(4)} px, "
                  f"RMS {np.sqrt((err[m] ** 2).mean()):.4f} px")
            assert m.sum() >= 10 and np.abs(mean).max() < 0.005


def test_dark_dot_sigmas_match_their_scatter(sheet):
    """EMVA sensor noise drawn 30 times on the noiseless render: the reported sigma of the
    flat-field centroid and of the ellipse fit, from the sensor's own noise model
    K (I − black) + read noise², agree with the scatter of the centres within 20 %
    (the darkest pixels, a dot's inside, have the smallest variance)."""
    from kembla.measure.background import NoiseModel
    from kembla.measure.centre import measure_centres
    from kembla.render.sensor_model import SensorModel
    d, cam, renders = sheet
    st, img, ok, ell, half, _ = renders[1]
    m = SensorModel(photons_per_radiance=1500, read_noise_e=8, gain_dn_per_e=0.5, full_well_e=40000)
    noise = NoiseModel(m.gain_dn_per_e, m.black_level_dn, m.dark_noise_dn, m.prnu)
    k = np.flatnonzero(ok)
    rng = np.random.default_rng(5)
    frames = [m.expose(img, rng)[0].astype(float) for _ in range(30)]
    for estimator in ("centroid", "ellipse"):
        uv, sig = [], []
        for f in frames:
            c = measure_centres(f, ell[k], half, estimator, "dark", noise, "flat_field")
            uv.append(c.uv)
            sig.append(c.sigma)
        spread = np.sqrt(np.array(uv).var(axis=0, ddof=1).mean(axis=1))
        ratio = np.median(np.mean(sig, axis=0) / spread)
        print(f"{estimator}: reported / actual sigma {ratio:.2f}, actual {np.median(spread):.4f} px")
        assert 0.8 < ratio < 1.2


def test_clipped_sigma_of_integer_pixels():
    """The median absolute deviation of integer pixels is an integer: 1.4826 MAD put a
    4 DN noise at 2.97 or 4.45 DN. The clipped standard deviation does not."""
    from kembla.measure.background import clipped_sigma
    rng = np.random.default_rng(3)
    x = np.round(100 + rng.normal(0, 4.0, (200, 120)))
    x[:, :5] = 10.0  # a few pixels of a neighbouring target
    s = clipped_sigma(x)
    assert np.abs(np.median(s) / 4.0 - 1) < 0.03
