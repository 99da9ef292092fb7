"""Measurement (first part): detection and centring of rendered targets against
the renderer's truth, identification by driveback, and the command line."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust.design.design_file import load_design

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def plate_render(tmp_path_factory):
    pytest.importorskip("mitsuba")
    from kembla.render.renderer import Renderer, RenderSettings
    from kembla.render.variant import choose_variant
    if choose_variant().startswith("scalar"):
        pytest.skip("Mitsuba's scalar variant only: too slow for this test")
    sys.path.insert(0, str(ROOT / "tests"))
    from test_render import PLATE
    from kembla.adjust.design.visibility import visibility
    from kembla.render.retro_sheeting import RetroSheeting
    from kembla.render.truth import intensity_centroid, retro_radiance, rim_ellipse, target_truth
    tmp = tmp_path_factory.mktemp("plate")
    p = tmp / "plate.toml"
    p.write_text(PLATE.replace("diameter = 0.07", "diameter = 0.03"))
    d = load_design(p)
    cam = d.cameras["distorted"].camera
    s = RenderSettings(spp=256, crop=False, dark_reflectance=0.05)
    r = Renderer(d, s, tmp / "scene")
    t = d.targets
    centres = t.xyz
    out = []
    for st in d.stations:
        img = r.render_image(cam, st.R, st.X0, 3)
        vis = visibility([cam], st.R[None], st.X0[None], centres, t.normal, t.diameter, d.triangles, 8.0, 80.0)
        proj, ell, axes = target_truth(cam, st.R, st.X0, centres, t.normal, 0.5 * t.diameter)
        # what each estimator measures: the intensity-weighted centroid of the rendered
        # retro targets (their shading included) and the ellipse through the exact rim
        truth = {"centroid": intensity_centroid(cam, st.R, st.X0, centres, t.normal, 0.5 * t.diameter,
                                                retro_radiance(RetroSheeting(), st.X0, st.X0)),
                 "ellipse": rim_ellipse(cam, st.R, st.X0, centres, t.normal, 0.5 * t.diameter)}
        truth["squared"] = truth["centroid"]
        out.append((st, img, vis.visible[0], ell, axes, truth))
    return d, cam, centres, out


@pytest.mark.parametrize("estimator, limit", [("centroid", 0.01), ("squared", 0.05), ("ellipse", 0.05)])
def test_estimators_on_noiseless_renders(plate_render, estimator, limit):
    from kembla.measure.centre import measure_centres
    from kembla.measure.detect import detect
    from kembla.measure.identify import Approximation, identify
    d, cam, centres, renders = plate_render
    errs = []
    for st, img, visible, ell, axes, truth in renders:
        blobs = detect(img, "bright")
        half = int(np.ceil(axes[visible].max())) + 4
        c = measure_centres(img, blobs.centre, half, estimator)
        ap = Approximation(cam, st.R, st.X0, list(d.targets.ids), centres)
        i, j, dist, flagged, _ = identify(c.uv, ap, gate=3.0)
        assert not flagged.any()
        assert len(i) >= 0.9 * visible.sum()  # nearly every visible target found and identified
        inside = np.flatnonzero((ell[:, 0] > 0) & (ell[:, 0] < cam.width_px) & (ell[:, 1] > 0) & (ell[:, 1] < cam.height_px))
        assert set(j) <= set(inside)  # only targets that are in the image (some near the edge too)
        v = visible[j]
        errs.append(c.uv[i[v]] - truth[estimator][j[v]])
    err = np.concatenate(errs)
    rms = np.sqrt(np.mean(err**2))
    print(f"{estimator}: {rms:.4f} px RMS against what it measures ({len(err)} targets)")
    assert rms < limit


def test_identification_survives_perturbed_approximations(plate_render):
    from kembla.adjust.rotation import rotation_from_vector
    from kembla.measure.centre import measure_centres
    from kembla.measure.detect import detect
    from kembla.measure.identify import Approximation, identify
    d, cam, centres, renders = plate_render
    st, img, visible, ell, axes, _ = renders[0]
    blobs = detect(img, "bright")
    c = measure_centres(img, blobs.centre, int(np.ceil(axes[visible].max())) + 4)
    rng = np.random.default_rng(4)
    bad = Approximation(cam, rotation_from_vector(rng.normal(0, 0.004, 3)) @ st.R, st.X0 + rng.normal(0, 0.01, 3),
                        list(d.targets.ids), centres)
    i, j, dist, flagged, _ = identify(c.uv, bad, gate=8.0)
    kept = ~flagged
    truth_j = np.argmin(np.linalg.norm(c.uv[i][:, None] - ell[None], axis=2), axis=1)
    assert np.all(j[kept] == truth_j[kept])  # no wrong identification survives unflagged
    assert kept.sum() >= 0.8 * visible.sum()


def render_study(study, out):
    """``kembla render`` a study (skipped where only Mitsuba's slow scalar variant exists)."""
    pytest.importorskip("mitsuba")
    from kembla.render.variant import choose_variant
    if choose_variant().startswith("scalar"):
        pytest.skip("Mitsuba's scalar variant only: too slow for this test")
    r = subprocess.run([sys.executable, "-m", "kembla.experiments.cli", "render", str(study), "--out", str(out), "--quiet"],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr


def test_kembla_measure_on_a_render_with_one_bad_image(tmp_path):
    study = ROOT / "studies" / "cube-render.toml"
    out = tmp_path / "render"
    render_study(study, out)
    (out / "images" / "R1.3.png").write_bytes(b"not a png")
    import cv2
    cv2.imwrite(str(out / "images" / "R1.5.png"), np.zeros((100, 120), np.uint16))  # wrong size
    cv2.imwrite(str(out / "images" / "R1.6.png"), np.zeros((192, 256), np.uint16))  # black: nothing to measure
    m = tmp_path / "measure.toml"
    m.write_text(f"""
[images]
folder = "{out / 'images'}"
[detection]
polarity = "auto"
[identification]
source = "truth"
design = "{study}"
truth = "{out}"
gate_px = 4
""")
    p = subprocess.run([sys.executable, "-m", "kembla.experiments.cli", "measure", str(m), "--out", str(tmp_path / "m"),
                        "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    errors = [ln for ln in p.stderr.splitlines() if "error" in ln]
    assert p.returncode == 2 and len(errors) == 3, p.stderr  # one line per bad image
    assert "R1.3.png: cannot read the image" in errors[0]
    assert "R1.5.png: image is 120 x 100 px, the camera 256 x 192" in errors[1]
    assert "R1.6.png: no target found (pixel values 0 to 0)" in errors[2]
    s = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert all("error" in s["images"][k] for k in ("R1.3", "R1.5", "R1.6"))
    good = [k for k in s["images"] if k not in ("R1.3", "R1.5", "R1.6")]
    assert all(s["images"][k]["polarity"] == "bright" for k in good)  # detected: bright targets
    assert all(s["images"][k]["matched"] >= 0.9 * s["images"][k]["found"] for k in good)
    truth = {}
    for line in (out / "truth" / "targets.csv").read_text().splitlines()[1:]:
        f = [x.strip() for x in line.split(",")]
        truth[(f[0], f[1])] = (float(f[4]), float(f[5]))
    rows = [ln.split(",") for ln in (tmp_path / "m" / "observations.csv").read_text().splitlines()[1:]]
    assert len(rows) > 80 and not any(r[0].strip() in ("R1.3", "R1.5", "R1.6") for r in rows)
    d = np.array([[float(r[2]) - truth[(r[0].strip(), r[1].strip())][0],
                   float(r[3]) - truth[(r[0].strip(), r[1].strip())][1]] for r in rows])
    assert np.sqrt(np.mean(d**2)) < 0.1  # noisy 16-bit images, 16 spp: well within a tenth of a pixel


def disc_rims(camera, R, X0, centres, normals, radius, n=1 << 14):
    """The rim of every disc's image (k, n, 2) px: n points of the circle projected and
    distorted one by one (as ``render.truth.image_centroid``), so exact through the lens."""
    from kembla.adjust.target_image import plane_basis
    e1, e2 = plane_basis(normals)
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    rim = centres[:, None, :] + radius * (np.cos(th)[None, :, None] * e1[:, None, :]
                                          + np.sin(th)[None, :, None] * e2[:, None, :])
    return camera.project(((rim - X0) @ R.T).reshape(-1, 3)).reshape(len(centres), n, 2)


def cramer_rao(mean_dn, var_dn, rims, centres, half):
    """Numerical Cramér–Rao bound of a target's position (px, per coordinate) from its
    noiseless image and the exact geometry of its rim: F = Σ ∂μ/∂c ∂μ/∂cᵀ / σ² over the
    window of 2·half pixels around ``centres``, c the target image's position, σ² the
    pixel variances of the noise model (read, shot and quantisation noise, Gaussian).

    Without blur the pixel value is μ = b + A·(area of the pixel inside the image of the
    disc), so moving the image by δc changes it by A ∮ n·δc ds along the part of the rim
    inside that pixel (n the outward normal: n ds = (dv, −du) along a counter-clockwise
    rim). That line integral is accumulated per pixel from the densely sampled distorted
    rim (``disc_rims``: 16384 segments); A = Σ(μ − b)/area from the noiseless render, b
    the median of the window border. Checked against finite differences of exact area
    fractions (1e-4 relative). The shape, A and b are taken as known: with them unknown
    too (the template's eight parameters) the bound is 1-3 % larger (median).

    An earlier version took ∂μ/∂c from the image by central differences (np.gradient).
    On a sharp, pixel-integrated edge the derivative lies only in the pixels the rim
    crosses; central differences spread it over their neighbours (in 1-D they give
    A²/4 · (1 + t² + (1 − t)²) instead of A² per edge, t the edge's place in its pixel).
    At low signal (uniform variances) that understated the information, and the bound
    was 1.17x too large; at high signal it put derivative on the quiet background pixels
    (σ² ~100x below the disc's), overstated the information, and the bound was 0.70x
    the correct one."""
    k, n, _ = rims.shape
    S = 2 * half
    u0 = centres[:, 0].astype(int) - half
    v0 = centres[:, 1].astype(int) - half
    r = np.arange(S)
    mu = mean_dn[v0[:, None, None] + r[None, :, None], u0[:, None, None] + r[None, None, :]]
    var = var_dn[v0[:, None, None] + r[None, :, None], u0[:, None, None] + r[None, None, :]]
    x, y = rims[..., 0], rims[..., 1]
    xn, yn = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    area = 0.5 * (x * yn - xn * y).sum(axis=1)  # shoelace: > 0 counter-clockwise in (u, v)
    sgn = np.sign(area)[:, None]
    nu, nv = sgn * (yn - y), -sgn * (xn - x)  # outward normal times segment length
    iu = np.floor(0.5 * (x + xn) - u0[:, None]).astype(int)  # pixel of each segment's midpoint
    iv = np.floor(0.5 * (y + yn) - v0[:, None]).astype(int)
    assert ((iu >= 0) & (iu < S) & (iv >= 0) & (iv < S)).all()  # the rim lies inside the window
    idx = ((np.arange(k)[:, None] * S + iv) * S + iu).ravel()
    border = np.concatenate([mu[:, 0], mu[:, -1], mu[:, 1:-1, 0], mu[:, 1:-1, -1]], axis=1)
    b = np.median(border, axis=1)
    A = (mu - b[:, None, None]).sum(axis=(1, 2)) / np.abs(area)
    gu = A[:, None] * np.bincount(idx, nu.ravel(), k * S * S).reshape(k, -1)
    gv = A[:, None] * np.bincount(idx, nv.ravel(), k * S * S).reshape(k, -1)
    w = 1.0 / var.reshape(k, -1)
    F = np.stack([np.stack([(gu * gu * w).sum(1), (gu * gv * w).sum(1)], -1),
                  np.stack([(gu * gv * w).sum(1), (gv * gv * w).sum(1)], -1)], -2)
    return np.sqrt(0.5 * np.trace(np.linalg.inv(F), axis1=1, axis2=2))


@pytest.mark.parametrize("level", [0.05, 0.2, 0.6, 2.0])
def test_noisy_renders_against_the_cramer_rao_bound(plate_render, level):
    """EMVA sensor noise on one noiseless render, 30 draws: the noise-induced error of the
    template matching is within 1.5x the Cramér–Rao bound, and the reported sigmas of
    both estimators agree with the actual scatter within 20 %."""
    from kembla.measure.background import NoiseModel
    from kembla.measure.centre import measure_centres
    from kembla.render.sensor_model import SensorModel
    d, cam, centres, renders = plate_render
    st, img, visible, ell, axes, _ = renders[0]
    img = img / img.max()  # the brightest target at 1: the levels are fractions of 40000 photons
    m = SensorModel(photons_per_radiance=40000 * level, gain_dn_per_e=0.5, read_noise_e=10, full_well_e=1e9,
                    prnu=0.0, dsnu_e=0.0, dark_current_e_s=0.0, offset_dn=100)
    mean_dn = m.gain_dn_per_e * m.quantum_efficiency * m.photons_per_radiance * img + m.offset_dn
    var_dn = m.gain_dn_per_e * (mean_dn - m.offset_dn) + (m.gain_dn_per_e * m.read_noise_e) ** 2 + 1 / 12
    half = int(np.ceil(axes[visible].max())) + 4
    inside = visible & (ell[:, 0] > half + 1) & (ell[:, 0] < cam.width_px - half - 1) \
        & (ell[:, 1] > half + 1) & (ell[:, 1] < cam.height_px - half - 1)
    pts = ell[inside]
    rims = disc_rims(cam, st.R, st.X0, centres[inside], d.targets.normal[inside], 0.5 * d.targets.diameter)
    crb = cramer_rao(mean_dn, var_dn, rims, pts, half)
    checks = (("lsm", 1.5, 0.2), ("centroid", None, 0.2), ("ellipse", None, 0.2))
    for estimator, efficiency, tol in checks:
        rng = np.random.default_rng(11)
        errs, sig = [], []
        for _ in range(30):
            dn, _ = m.expose(img, rng)
            c = measure_centres(dn.astype(float), pts, half, estimator, noise=NoiseModel(gain_dn_per_e=m.gain_dn_per_e))
            errs.append(c.uv - pts)
            sig.append(c.sigma)
        e = np.array(errs)
        spread = np.sqrt(e.var(axis=0, ddof=1).mean(axis=1))  # the noise-induced part, per coordinate
        ratio = np.median(np.mean(sig, axis=0) / spread)
        print(f"{estimator} at {level}: noise error / CRB = {np.median(spread / crb):.2f}, "
              f"reported / actual sigma = {ratio:.2f}")
        assert 1 - tol < ratio < 1 + tol
        if efficiency:
            assert np.median(spread / crb) < efficiency


def test_eccentricity_correction_moves_centres_to_the_projected_disc_centres(plate_render):
    """With the target diameter, its normal and the orientation known, the measured
    centre (the area centroid of the image, for a centroid) is corrected to the
    projected disc centre (what the collinearity equations model)."""
    from kembla.adjust.target_image import measured_centres, target_images
    from kembla.measure.centre import measure_centres
    from kembla.measure.detect import detect
    from kembla.measure.identify import Approximation, eccentricity, identify
    d, cam, centres, renders = plate_render
    st, img, visible, ell, axes, _ = renders[1]  # the tilted view: real eccentricities
    blobs = detect(img, "bright")
    c = measure_centres(img, blobs.centre, int(np.ceil(axes[visible].max())) + 4)
    ap = Approximation(cam, st.R, st.X0, list(d.targets.ids), centres, d.targets.normal, d.targets.diameter)
    i, j, _, flagged, ap2 = identify(c.uv, ap, gate=3.0)
    proj, _, _ = target_images(cam, st.R, st.X0, centres, d.targets.normal, 0.5 * d.targets.diameter)
    area = measured_centres(cam, st.R, st.X0, centres, d.targets.normal, 0.5 * d.targets.diameter, "area")
    true_ecc = (area - proj)[j]
    predicted = eccentricity(ap2)[j]  # from the orientation resected out of the measurements
    assert np.abs(true_ecc).max() > 0.005
    assert np.abs(predicted - true_ecc).max() < 0.1 * np.abs(true_ecc).max()
    raw = c.uv[i] - proj[j]
    fixed = c.uv[i] - predicted - proj[j]
    assert np.sqrt(np.mean(fixed**2)) < np.sqrt(np.mean(raw**2))  # closer to the disc centres


def test_coded_markers_identify_without_approximations(tmp_path):
    """AprilTag markers placed by the renderer give each image's orientation (solvePnP);
    the uncoded targets are then identified by driveback, with no approximations given."""
    study = ROOT / "studies" / "cube-coded.toml"
    out = tmp_path / "render"
    render_study(study, out)
    m = tmp_path / "measure.toml"
    m.write_text(f'[images]\nfolder = "{out / "images"}"\n[identification]\nsource = "coded"\n'
                 f'design = "{study}"\ngate_px = 6\n')
    from kembla.measure.run import run_measure
    assert run_measure(m, tmp_path / "m") == 0
    truth = {}
    for line in (out / "truth" / "targets.csv").read_text().splitlines()[1:]:
        f = [x.strip() for x in line.split(",")]
        truth.setdefault(f[0], {})[f[1]] = (float(f[4]), float(f[5]), f[8] == "1")
    rows = [[x.strip() for x in ln.split(",")] for ln in (tmp_path / "m" / "observations.csv").read_text().splitlines()[1:]]
    visible = sum(v[2] for img in truth.values() for v in img.values())
    assert len(rows) >= 0.9 * visible
    for img, pid, u, v, *_ in rows:  # every id is that of the nearest true target image
        ids = list(truth[img])
        P = np.array([truth[img][i][:2] for i in ids])
        assert ids[int(np.nanargmin(np.hypot(P[:, 0] - float(u), P[:, 1] - float(v))))] == pid


def test_pixel_locking_of_the_centroid():
    """Uniform ellipses 4-6 px across at random sub-pixel places, rasterised independently
    (64 x 64 samples a pixel): their pixel centroid is off the true centre by up to
    0.01 px (the S-curve), and measure.pixel_locking predicts that bias from the
    measured centroid to a tenth of it."""
    from kembla.measure.pixel_locking import pixel_locking
    rng = np.random.default_rng(2)
    k, half, ss = 40, 6, 64
    c = 20 + rng.uniform(0, 1, (k, 2))
    a, b, th = rng.uniform(2.0, 3.0, k), rng.uniform(1.0, 2.0, k), rng.uniform(0, np.pi, k)
    Rm = np.stack([np.stack([np.cos(th), -np.sin(th)], -1), np.stack([np.sin(th), np.cos(th)], -1)], -2)
    M = Rm @ (np.eye(2)[None] / np.stack([a, b], 1)[:, :, None] ** 2) @ np.swapaxes(Rm, 1, 2)
    g = (np.arange(2 * half * ss) + 0.5) / ss                           # sample positions in the window
    corner = np.floor(c) - half
    du = corner[:, 0, None, None] + g[None, None, :] - c[:, 0, None, None]
    dv = corner[:, 1, None, None] + g[None, :, None] - c[:, 1, None, None]
    inside = (M[:, 0, 0, None, None] * du * du + 2 * M[:, 0, 1, None, None] * du * dv
              + M[:, 1, 1, None, None] * dv * dv) <= 1
    img = inside.reshape(k, 2 * half, ss, 2 * half, ss).mean(axis=(2, 4))   # pixel integration
    p = np.arange(2 * half) + 0.5
    cen = np.stack([(img * p[None, None, :]).sum((1, 2)), (img * p[None, :, None]).sum((1, 2))], 1) / img.sum((1, 2))[:, None]
    bias = cen + corner - c
    lock = pixel_locking(cen + corner, M)
    predicted = pixel_locking(cen + corner - lock, M)
    print(f"pixel locking: RMS {np.sqrt((bias ** 2).mean()):.4f} px, max {np.abs(bias).max():.4f}; left after the "
          f"correction {np.sqrt(((bias - predicted) ** 2).mean()):.5f} px")
    assert np.abs(bias).max() > 0.003
    assert np.sqrt(((bias - predicted) ** 2).mean()) < 0.1 * np.sqrt((bias ** 2).mean())


def test_identification_from_what_a_user_has(plate_render):
    """Identification from a nominal camera (no distortion: the test camera's is over
    20 px at the corners), stations displaced by 3 cm and turned by 0.5°: nearly every
    detected target is identified, none wrongly, and the passes show the resection
    taking the matches outwards."""
    from dataclasses import replace
    from kembla.adjust.rotation import rotation_from_vector
    from kembla.measure.centre import measure_centres
    from kembla.measure.detect import detect
    from kembla.measure.identify import Approximation, identify
    d, cam, centres, renders = plate_render
    nominal = replace(cam, K1=0.0, K2=0.0, P1=0.0, P2=0.0, B1=0.0)
    rng = np.random.default_rng(12)
    for st, img, visible, ell, axes, _ in renders:
        blobs = detect(img, "bright")
        c = measure_centres(img, blobs.centre, int(np.ceil(axes[visible].max())) + 4)
        ap = Approximation(nominal, rotation_from_vector(rng.normal(0, np.radians(0.5), 3)) @ st.R,
                           st.X0 + rng.normal(0, 0.03, 3), list(d.targets.ids), centres, d.targets.normal,
                           d.targets.diameter)
        ident = identify(c.uv, ap, gate=4.0)
        kept = ~ident.flagged
        nearest = np.argmin(np.linalg.norm(c.uv[ident.detection][:, None] - ell[None], axis=2), axis=1)
        print(f"{st.label}: {len(c.uv)} detected, identified per pass {ident.passes}, kept {kept.sum()}")
        assert np.all(ident.target[kept] == nearest[kept])          # no wrong identification
        assert kept.sum() >= 0.95 * len(c.uv)
        assert len(ident.passes) >= 2
