"""The renderer: our sensor against Mitsuba's own, exact distortion (centroids against
the truth ellipse centres), crop windows against the full frame, variant fallback, and
``kembla render`` end to end. Small images, few samples: CI-sized."""

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from adjust.design.design_file import load_design

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "cube-render.toml"

PLATE = """
[camera]
id = "distorted"
c = 4.0
width_px = 256
height_px = 192
pixel_pitch_mm = 0.01
K1 = 0.065
K2 = -0.002
P1 = 0.002
P2 = -0.0015
B1 = 0.001
[object]
shape = "plate"
width = 1.6
height = 1.2
thickness = 0.01
[targets]
layout = "grid"
spacing = 0.22
diameter = 0.07
facing = [[0, -1, 0]]
[[station]]
position = [0.0, -2.0, 0.0]
look_at = [0.0, 0.0, 0.0]
label = "fronto"
[[station]]
position = [1.3, -1.5, 0.3]
look_at = [0.0, 0.0, 0.0]
kappa_deg = 20
label = "tilted"
[visibility]
margin_px = 8
max_incidence_deg = 80
[analysis]
datum = "free"
"""


@pytest.fixture(scope="module")
def renderer_cls():
    pytest.importorskip("mitsuba")
    from render.renderer import Renderer, RenderSettings
    from render.variant import choose_variant
    if choose_variant().startswith("scalar"):  # ~10x slower: these renders would take many minutes
        pytest.skip("Mitsuba's scalar variant only (no libLLVM >= 16): run `make setup` as root to install libllvm19")
    return Renderer, RenderSettings


def test_our_sensor_equals_mitsubas_perspective_sensor(renderer_cls):
    Renderer, RenderSettings = renderer_cls
    import mitsuba as mi
    from render.reference_sensor import perspective_props
    from render.scene import scene_dict
    d = load_design(STUDY)
    s = RenderSettings(spp=64, crop=False)
    r = Renderer(d, s)
    st = d.stations[1]
    cam = replace(d.cameras["ci256"].camera, xp=0.05, yp=-0.03)  # principal point off centre
    ours = r.render_image(cam, st.R, st.X0, 1)
    again = r.render_image(cam, st.R, st.X0, 2)
    X0 = st.X0 - r.origin  # the scene frame
    sd = scene_dict(d, s, perspective_props(cam, st.R, X0, 64), r.folder, origin=r.origin)
    sd["flash"]["position"] = [float(v) for v in X0]
    ref = np.array(mi.render(mi.load_dict(sd), seed=3, spp=64)).reshape(cam.height_px, cam.width_px, -1).mean(axis=2)
    noise = np.sqrt(np.mean((ours - again) ** 2))  # Monte Carlo noise between two seeds
    assert (ours > 0.5 * ours.max()).sum() > 100
    assert np.sqrt(np.mean((ours - ref) ** 2)) < 1.3 * noise
    shifted = np.roll(ref, 1, axis=1)  # the comparison can fail: one pixel off is far beyond noise
    assert np.sqrt(np.mean((ours - shifted) ** 2)) > 3 * noise


def weighted_centroids(img, centres, half):
    """Intensity-weighted centroids with the window border's median as background."""
    out = []
    for (u, v) in centres:  # a loop over targets (test code)
        u0, v0 = int(round(u)) - half, int(round(v)) - half
        win = img[v0:v0 + 2 * half, u0:u0 + 2 * half]
        border = np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]])
        w = np.maximum(win - np.median(border), 0.0)
        vv, uu = np.mgrid[0:win.shape[0], 0:win.shape[1]]
        out.append(((w * (uu + 0.5)).sum() / w.sum() + u0, (w * (vv + 0.5)).sum() / w.sum() + v0))
    return np.array(out)


@pytest.mark.parametrize("diameter, truth, limit", [
    (0.03, "ellipse", 0.01),    # CI-sized targets (radius 3 px): the criterion
    (0.07, "centroid", 0.005),  # radius 7 px: exact against the distorted image's centroid
])
def test_distorted_target_centroids_match_the_truth(tmp_path, renderer_cls, diameter, truth, limit):
    Renderer, RenderSettings = renderer_cls
    from adjust.design.visibility import visibility
    from render.truth import image_centroid, target_truth
    p = tmp_path / "plate.toml"
    p.write_text(PLATE.replace("diameter = 0.07", f"diameter = {diameter}"))
    d = load_design(p)
    cam = d.cameras["distorted"].camera
    x, y = cam.pixel_to_image(0.0, 0.0)
    assert np.hypot(*cam.ideal_from_measured(x, y)) - np.hypot(x, y) > 0.2  # ≥ 20 px at the corner
    # bright discs of uniform radiance on a black object, lit by a uniform environment only:
    # the test is of the rendered geometry, not of lighting or background removal
    s = RenderSettings(spp=256, material="printed", dot_reflectance=0.8, object_reflectance=0.0,
                       flash_intensity=0.0, ambient=1.0)
    r = Renderer(d, s, tmp_path / "scene")
    t = d.targets
    centres = t.xyz
    errs, ecc = [], []
    for st in d.stations:
        vis = visibility([cam], st.R[None], st.X0[None], centres, t.normal, t.diameter, d.triangles, 8.0, 80.0)
        proj, ell, axes = target_truth(cam, st.R, st.X0, centres, t.normal, 0.5 * t.diameter)
        ok = vis.visible[0] & (axes[:, 1] > 1.0)
        half = int(np.ceil(axes[ok, 0].max())) + 4
        ok &= (ell[:, 0] > half + 1) & (ell[:, 0] < cam.width_px - half - 1)
        ok &= (ell[:, 1] > half + 1) & (ell[:, 1] < cam.height_px - half - 1)
        wins = np.stack([np.round(ell[ok, 0]).astype(int) - half, np.round(ell[ok, 1]).astype(int) - half,
                         np.full(ok.sum(), 2 * half), np.full(ok.sum(), 2 * half)], 1)
        img = r.render_image(cam, st.R, st.X0, 5, wins)
        # windows that reach past the plate see the environment (radiance 1 > the discs' 0.8)
        on_plate = np.array([img[v0:v0 + h, u0:u0 + w].max() < 0.9 for u0, v0, w, h in wins])
        ok[ok] = on_plate
        c = weighted_centroids(img, ell[ok], half)
        ref = ell[ok] if truth == "ellipse" else image_centroid(cam, st.R, st.X0, centres[ok], t.normal[ok],
                                                                 0.5 * t.diameter)
        errs.append(c - ref)
        ecc.append(ell[ok] - proj[ok])
    err = np.concatenate(errs)
    assert len(err) >= 20
    rms = np.sqrt(np.mean(err**2))
    print(f"centroid RMS against the {truth}: {rms:.4f} px over {len(err)} targets")
    assert rms < limit, rms
    # the tilted view has a real eccentricity, larger than the error: the test tells the
    # ellipse centre from the projected disc centre
    assert np.abs(np.concatenate(ecc)).max() > 2 * rms


def test_crop_windows_equal_the_full_frame(renderer_cls):
    Renderer, RenderSettings = renderer_cls
    from render.study import windows_for
    from render.truth import target_truth
    d = load_design(STUDY)
    s = RenderSettings(spp=64)
    r = Renderer(d, s)
    cam, st = d.cameras["ci256"].camera, d.stations[0]
    full = r.render_image(cam, st.R, st.X0, 11)
    full2 = r.render_image(cam, st.R, st.X0, 12)
    _, ell, axes = target_truth(cam, st.R, st.X0, d.targets.xyz, d.targets.normal,
                                0.5 * d.targets.diameter)
    inside = (ell[:, 0] > 12) & (ell[:, 0] < cam.width_px - 12) & (ell[:, 1] > 12) & (ell[:, 1] < cam.height_px - 12)
    wins = windows_for(ell, axes, inside, 24, cam.width_px, cam.height_px)
    crop = r.render_image(cam, st.R, st.X0, 13, wins)
    mask = np.zeros(full.shape, bool)
    for u0, v0, w, h in wins:
        mask[v0:v0 + h, u0:u0 + w] = True
    noise = np.sqrt(np.mean((full - full2)[mask] ** 2))
    assert mask.sum() > 1000 and (crop[mask] > 0.5 * crop.max()).sum() > 50
    assert np.sqrt(np.mean((crop - full)[mask] ** 2)) < 1.3 * noise
    assert np.all(crop[~mask] == 0)


def test_llvm_detection(tmp_path):
    from render.variant import suitable_llvm
    (tmp_path / "libLLVM-14.so").write_bytes(b"")
    (tmp_path / "libLLVM-15.so.1").write_bytes(b"")
    assert suitable_llvm([str(tmp_path)]) is None  # old LLVM only: never offered to Dr.Jit
    (tmp_path / "libLLVM.so.19.1").write_bytes(b"")
    assert suitable_llvm([str(tmp_path)]).endswith("libLLVM.so.19.1")


def test_scalar_fallback_renders(tmp_path):
    pytest.importorskip("mitsuba")
    code = ("import numpy as np; from adjust.design.design_file import load_design; "
            "from render.renderer import Renderer, RenderSettings; "
            f"d = load_design({str(STUDY)!r}); r = Renderer(d, RenderSettings(spp=4, variant='scalar')); "
            "st = d.stations[0]; cam = d.cameras['ci256'].camera; "
            "img = r.render_window(cam, st.R, st.X0, 100, 80, 16, 12, 1); print(r.variant, img.shape)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "KEMBLA_VARIANT": "scalar"}, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "scalar_rgb (12, 16)" in p.stdout


def test_kembla_render_files_cache_and_determinism(tmp_path):
    pytest.importorskip("mitsuba")
    import cv2
    out = tmp_path / "out"

    def run(*extra):
        return subprocess.run([sys.executable, "-m", "experiments.cli", "render", str(STUDY), "--out", str(out),
                               *extra], capture_output=True, text=True, cwd=ROOT, timeout=600)
    p = run()
    assert p.returncode == 0, p.stderr
    images = sorted((out / "images").glob("*.png"))
    assert len(images) == 8
    first = images[0].read_bytes()
    img = cv2.imread(str(images[0]), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16 and img.shape == (192, 256)
    header = (out / "truth" / "targets.csv").read_text().splitlines()[0]
    assert header.startswith("image, point, proj_u, proj_v, ellipse_u, ellipse_v, ecc_u, ecc_v, visible, reason, "
                             "radius_px, incidence_deg")
    p2 = run()
    assert "cached" in p2.stderr and images[0].read_bytes() == first  # same inputs: same bytes
    p3 = run("--noiseless")
    assert p3.returncode == 0 and images[0].read_bytes() != first


def test_thin_lens_defocus_blurs_what_is_out_of_focus(renderer_cls):
    Renderer, RenderSettings = renderer_cls
    d = load_design(STUDY)
    cam, st = d.cameras["ci256"].camera, d.stations[0]
    dist = float(np.linalg.norm(st.X0 - d.targets.xyz.mean(axis=0)))
    images = {}
    for name, focus in (("pinhole", 0.0), ("in focus", dist), ("out of focus", 0.15 * dist)):
        # f/0.5: a blur circle of about 6 px for the out-of-focus case
        s = RenderSettings(spp=64, crop=False, f_number=0.5 if focus else 0.0, focus_distance=focus)
        images[name] = Renderer(d, s).render_image(cam, st.R, st.X0, 3)
    top = 0.9 * images["pinhole"].max()
    peaks = {k: ((img > top).sum(), img.sum()) for k, img in images.items()}  # bright (sharp) pixels, total light
    # the lens rim sees the retro lobe under a larger observation angle (up to 0.07° here):
    # in focus, the targets are a few per cent darker, not blurred
    focused = images["in focus"]
    peaks["in focus"] = ((focused > 0.9 * focused.max()).sum(), focused.sum())
    # the total light is the same; defocus spreads it (few fully bright pixels left),
    # focus keeps it sharp
    assert peaks["out of focus"][1] == pytest.approx(peaks["pinhole"][1], rel=0.05)
    assert peaks["out of focus"][0] < 0.2 * peaks["pinhole"][0]
    assert peaks["in focus"][0] > 0.9 * peaks["pinhole"][0]


@pytest.mark.parametrize("line, message", [
    ("spp = 0", "field 'spp': must be a positive whole number"),
    ('spp = 16\nmaterial = "velvet"', "field 'material': must be 'retro' or 'printed'"),
    ("colour = 3", "unknown field 'colour'"),
])
def test_bad_render_sections(tmp_path, line, message):
    text = STUDY.read_text().replace('material = "retro"\n', "").replace("spp = 16", line)
    p = tmp_path / "s.toml"
    p.write_text(text)
    r = subprocess.run([sys.executable, "-m", "experiments.cli", "render", str(p), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert message in r.stderr


def test_printed_dots_are_dark_on_a_white_surface(renderer_cls):
    Renderer, RenderSettings = renderer_cls
    from render.truth import target_truth
    d = load_design(STUDY)
    s = RenderSettings(spp=16, crop=False, material="printed", ambient=0.2)
    r = Renderer(d, s)
    cam, st = d.cameras["ci256"].camera, d.stations[0]
    img = r.render_image(cam, st.R, st.X0, 1)
    _, ell, axes = target_truth(cam, st.R, st.X0, d.targets.xyz, d.targets.normal,
                                0.5 * d.targets.diameter)
    facing = d.targets.normal @ (st.X0 - d.targets.xyz.mean(axis=0)) > 0
    inside = facing & (ell[:, 0] > 5) & (ell[:, 0] < cam.width_px - 5) & (ell[:, 1] > 5) & (ell[:, 1] < cam.height_px - 5)
    inside &= axes[:, 1] > 1.5
    u, v = np.floor(ell[inside]).astype(int).T  # pixel i covers [i, i + 1)
    dots = img[v, u]
    side = np.minimum(u + np.ceil(axes[inside, 0]).astype(int) + 2, cam.width_px - 1)
    ring = img[v, side]
    assert len(dots) >= 5
    # dark dots, bright paper beside them (a few neighbours fall on another dot or the edge)
    assert np.mean(dots < 0.3 * ring) > 0.8 and np.all(dots < 0.3 * np.median(ring))


def test_point_spread_function_keeps_the_light(renderer_cls):
    Renderer, RenderSettings = renderer_cls
    d = load_design(STUDY)
    cam, st = d.cameras["ci256"].camera, d.stations[0]
    sharp = Renderer(d, RenderSettings(spp=16, crop=False)).render_image(cam, st.R, st.X0, 1)
    blurred = Renderer(d, RenderSettings(spp=16, crop=False, psf_sigma_px=1.5)).render_image(cam, st.R, st.X0, 1)
    assert blurred.sum() == pytest.approx(sharp.sum(), rel=0.01)
    top = 0.9 * sharp.max()
    assert (blurred > top).sum() < 0.2 * (sharp > top).sum()  # spread: few bright pixels left


def test_jpeg_compression_changes_the_image(rng):
    from render.sensor_model import SensorModel
    flat = np.zeros((64, 64))
    flat[20:40, 20:40] = 1.0
    plain, _ = SensorModel(bits=8, gain_dn_per_e=0.01).expose(flat, np.random.default_rng(1))
    jpeg, _ = SensorModel(bits=8, gain_dn_per_e=0.01, jpeg_quality=30).expose(flat, np.random.default_rng(1))
    assert jpeg.shape == plain.shape and jpeg.max() <= 255 and not np.array_equal(jpeg, plain)
    assert np.abs(jpeg.astype(float) - plain).mean() < 10  # compressed, not destroyed


def test_exr_output(tmp_path):
    pytest.importorskip("mitsuba")
    text = STUDY.read_text().replace("crop = true", "crop = true\nexr = true").replace("n = 8", "n = 2")
    p = tmp_path / "s.toml"
    p.write_text(text)
    r = subprocess.run([sys.executable, "-m", "experiments.cli", "render", str(p), "--out", str(tmp_path / "o"),
                        "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    exr = sorted((tmp_path / "o" / "images").glob("*.exr"))
    assert len(exr) == 2 and exr[0].read_bytes()[:4] == b"\x76\x2f\x31\x01"  # OpenEXR magic number
