"""Conversion to and from OpenCV's camera model, checked against OpenCV itself and
against our own projection (Camera.project), never against stored numbers."""

from dataclasses import replace

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from kembla.adjust.camera import Camera  # noqa: E402
from kembla.adjust.opencv_model import from_opencv, project_opencv, to_opencv  # noqa: E402
from kembla.adjust.rotation import rotation_from_opk  # noqa: E402

R_CV = np.diag([1.0, -1.0, -1.0])  # OpenCV's camera frame from ours
CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-13)

PINHOLE = Camera(c=12.0, width_px=1600, height_px=1200, pixel_pitch_mm=(0.005, 0.0052),
                 xp=0.07, yp=-0.045, B1=3e-4)
MODERATE = Camera(c=12.0, width_px=1600, height_px=1200, pixel_pitch_mm=(0.005, 0.005),
                  K1=-2e-4, K2=1e-6, P1=1e-5, P2=-8e-6)
# DBAT camcal-level distortion (tests/test_camera.py): 116 px at the corner
LARGE = Camera(c=7.457, width_px=2272, height_px=1704, pixel_pitch_mm=(0.0031911, 0.0031911),
               xp=-0.0096, yp=0.1054, K1=4.59e-3, K2=-4.49e-5, K3=-2.07e-6, P1=-6.1e-5,
               P2=-4.4e-5, B1=4.1e-4, B2=2e-5)


def cv_project(points_cam, K, dist, R=np.eye(3), t=np.zeros(3)):
    """cv2.projectPoints of points given in our camera frame (or world, with pose R, t
    of ours), returned in our pixel convention."""
    rvec = cv2.Rodrigues(R_CV @ R)[0]
    tvec = -R_CV @ R @ t
    uv = cv2.projectPoints(np.asarray(points_cam, float).reshape(-1, 1, 3), rvec, tvec, K, dist)[0]
    return uv.reshape(-1, 2) + 0.5


def cv_rays(cam, K, dist, u, v):
    """OpenCV's ideal rays (our camera frame) through our pixels (u, v), by cv2.undistortPoints."""
    src = np.stack([u - 0.5, v - 0.5], -1).reshape(-1, 1, 2)
    n = cv2.undistortPoints(src, K, dist, criteria=CRITERIA).reshape(-1, 2)
    rays = np.stack([n[:, 0], -n[:, 1], -np.ones(len(n))], -1)
    # cv2 converged: its rays project back onto the pixels
    assert np.abs(cv_project(rays, K, dist) - np.stack([u, v], -1)).max() < 1e-7
    return rays


def our_rays(cam, u, v):
    xi, yi = cam.ideal_from_measured(*cam.pixel_to_image(u, v))
    return np.stack([xi, yi, -np.full_like(xi, cam.c)], -1)


def dense_grid(cam, n=(161, 121)):
    """A grid that contains the 41 x 31 grid of the module, and more."""
    u, v = np.meshgrid(np.linspace(0, cam.width_px, n[0]), np.linspace(0, cam.height_px, n[1]))
    return u.ravel(), v.ravel()


def stats(a, b):
    d = np.hypot(*(a - b).T)
    return d.max(), np.sqrt(np.mean(d**2))


def world_scene(cam, rng, n=2000):
    """A pose, world points and the same in our camera frame, whose images (our projection) lie inside the format."""
    R = rotation_from_opk(0.3, -0.2, 1.1)
    X0 = np.array([100.0, -50.0, 2000.0])
    half = 0.6 * np.array(cam.format_mm) / cam.c
    z = rng.uniform(800.0, 4000.0, n)
    pc = np.stack([rng.uniform(-1, 1, n) * half[0] * z, rng.uniform(-1, 1, n) * half[1] * z, -z], -1)
    Xw = pc @ R + X0  # Xc = R (X - X0)
    pc = (Xw - X0) @ R.T
    uv = cam.project(pc)
    inside = (uv[:, 0] > 0) & (uv[:, 0] < cam.width_px) & (uv[:, 1] > 0) & (uv[:, 1] < cam.height_px)
    assert inside.sum() > n // 2
    return R, X0, Xw[inside], pc[inside], uv[inside]


def test_pinhole_is_exact_and_matches_cv2(rng):
    ocv = to_opencv(PINHOLE)
    assert ocv.max_error_px < 1e-9 and ocv.rms_error_px <= ocv.max_error_px
    R, X0, Xw, pc, ours = world_scene(PINHOLE, rng)
    assert np.abs(cv_project(Xw, ocv.K, ocv.dist, R, X0) - ours).max() < 1e-8
    assert np.abs(cv_project(pc, ocv.K, ocv.dist) - ours).max() < 1e-8
    assert np.abs(project_opencv(ocv, pc) - ours).max() < 1e-8
    back, max_err, rms_err = from_opencv(ocv.K, ocv.dist, ocv.width_px, ocv.height_px,
                                         PINHOLE.pixel_pitch_mm)
    assert max_err < 1e-9 and rms_err <= max_err
    for name in ("c", "xp", "yp", "B1", "B2"):
        a, b = getattr(back, name), getattr(PINHOLE, name)
        assert abs(a - b) <= 1e-10 * abs(b), name
    assert np.abs(back.project(pc) - ours).max() < 1e-8


def test_from_opencv_pinhole_with_unequal_focal_lengths(rng):
    K = np.array([[2410.0, 0.0, 790.7], [0.0, 2385.0, 612.3], [0.0, 0.0, 1.0]])
    cam, max_err, _ = from_opencv(K, np.zeros(4), 1600, 1200, 0.005)
    assert max_err < 1e-9 and cam.B1 != 0 and cam.xp != 0 and cam.yp != 0
    R, X0, Xw, _, ours = world_scene(cam, rng)
    assert np.abs(cv_project(Xw, K, np.zeros(5), R, X0) - ours).max() < 1e-8


def test_skew_is_exact_in_the_formula_but_ignored_by_opencv(rng):
    cam = replace(PINHOLE, B2=-2e-4)
    ocv = to_opencv(cam, skew=True)
    assert ocv.max_error_px < 1e-9 and ocv.K[0, 1] != 0
    _, _, _, pc, ours = world_scene(cam, rng)
    assert np.abs(project_opencv(ocv, pc) - ours).max() < 1e-8
    back, max_err, _ = from_opencv(ocv.K, ocv.dist, ocv.width_px, ocv.height_px, cam.pixel_pitch_mm)
    assert max_err < 1e-9 and abs(back.B2 - cam.B2) <= 1e-10 * abs(cam.B2)
    # cv2.projectPoints drops K[0, 1]: what it gives is the model without skew
    no_skew = replace(ocv, K=ocv.K * [[1, 0, 1], [1, 1, 1], [1, 1, 1]])
    cv = cv_project(pc, ocv.K, ocv.dist)
    assert np.abs(cv - project_opencv(no_skew, pc)).max() < 1e-8
    assert np.abs(cv - ours).max() > 0.05


def test_b2_without_skew_is_inexact_and_reported(rng):
    cam = Camera(c=12.0, width_px=1600, height_px=1200, pixel_pitch_mm=(0.005, 0.0052),
                 B1=3e-4, B2=-2e-4)
    ocv = to_opencv(cam)
    assert ocv.K[0, 1] == 0
    # the shear B2 ȳ / (1 + B1) px (pixels in u) cannot be represented; the fitted
    # distortion terms change it by well under 1 %
    ybar = np.linspace(-0.5, 0.5, 31) * cam.format_mm[1]
    shear = np.abs(cam.B2 * ybar) / ((1 + cam.B1) * cam.pixel_pitch_mm[0])
    assert ocv.max_error_px == pytest.approx(shear.max(), rel=0.01)
    assert ocv.rms_error_px == pytest.approx(np.sqrt(np.mean(shear**2)), rel=0.01)
    u, v = dense_grid(cam)
    dense_max, dense_rms = stats(cv_project(our_rays(cam, u, v), ocv.K, ocv.dist), np.stack([u, v], -1))
    assert ocv.max_error_px * (1 - 1e-9) <= dense_max <= 1.5 * ocv.max_error_px
    assert dense_rms == pytest.approx(ocv.rms_error_px, rel=0.1)
    R, X0, Xw, _, ours = world_scene(cam, rng)
    assert stats(cv_project(Xw, ocv.K, ocv.dist, R, X0), ours)[0] <= 1.5 * ocv.max_error_px


@pytest.mark.parametrize("cam, least, most", [(MODERATE, 1e-4, 0.05), (LARGE, 0.05, 2.0)])
def test_to_opencv_reports_its_error(cam, least, most, rng):
    ocv = to_opencv(cam)
    assert least < ocv.max_error_px < most and 0 < ocv.rms_error_px < ocv.max_error_px
    R, X0, Xw, pc, ours = world_scene(cam, rng)
    cv = cv_project(Xw, ocv.K, ocv.dist, R, X0)
    assert np.abs(project_opencv(ocv, pc) - cv).max() < 1e-8  # same formula as cv2
    assert stats(cv, ours)[0] <= 1.5 * ocv.max_error_px
    u, v = dense_grid(cam)
    dense_max, dense_rms = stats(cv_project(our_rays(cam, u, v), ocv.K, ocv.dist), np.stack([u, v], -1))
    assert ocv.max_error_px * (1 - 1e-9) <= dense_max <= 1.5 * ocv.max_error_px
    assert dense_rms == pytest.approx(ocv.rms_error_px, rel=0.25)


K_CV = np.array([[2400.0, 0.0, 801.3], [0.0, 2390.0, 598.2], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("dist, least, most", [
    ((-0.06, 0.03, 0.0, 0.0), 1e-4, 0.05),
    ((-0.06, 0.03, 4e-4, -3e-4, -0.01), 1e-4, 0.05),
    ((0.25, -0.3, 3e-4, -4e-4, 0.02), 0.05, 2.0),
])
def test_from_opencv_reports_its_error(dist, least, most, rng):
    dist = np.array(dist)
    cam, max_err, rms_err = from_opencv(K_CV, dist, 1600, 1200, (0.005, 0.005))
    assert least < max_err < most and 0 < rms_err < max_err
    assert cam.c == pytest.approx(K_CV[1, 1] * 0.005, rel=1e-14)
    u, v = dense_grid(cam)
    dense_max, dense_rms = stats(cam.project(cv_rays(cam, K_CV, dist, u, v)), np.stack([u, v], -1))
    assert max_err * (1 - 1e-9) <= dense_max <= 1.5 * max_err
    assert dense_rms == pytest.approx(rms_err, rel=0.25)
    u, v = rng.uniform(0, cam.width_px, 3000), rng.uniform(0, cam.height_px, 3000)
    assert stats(cam.project(cv_rays(cam, K_CV, dist, u, v)), np.stack([u, v], -1))[0] <= 1.5 * max_err


@pytest.mark.parametrize("cam", [MODERATE, LARGE])
def test_round_trip_error_is_bounded_by_the_two_reported_errors(cam, rng):
    ocv = to_opencv(cam)
    back, max_err, _ = from_opencv(ocv.K, ocv.dist, ocv.width_px, ocv.height_px, cam.pixel_pitch_mm)
    _, _, _, pc, ours = world_scene(cam, rng)
    assert stats(back.project(pc), ours)[0] <= 1.5 * (ocv.max_error_px + max_err)


def test_rejects_what_it_cannot_represent():
    with pytest.raises(ValueError):
        from_opencv(K_CV, np.zeros(8), 1600, 1200, 0.005)
    with pytest.raises(ValueError):
        from_opencv(K_CV.T, np.zeros(5), 1600, 1200, 0.005)
