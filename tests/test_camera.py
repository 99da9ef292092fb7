"""The camera model: inverse correction, pixel conversion, rotation conventions."""

import numpy as np
import pytest

from kembla.adjust.camera import Camera, correction, remove_correction
from kembla.adjust.rotation import (atk_from_rotation, opk_from_rotation, rotation_from_atk,
                             rotation_from_opk, rotation_from_vector, vector_from_rotation)

# DBAT camcal-level distortion: 0.37 mm (116 px) at the corner of a 7.25 x 5.44 mm format
DBAT_LIKE = Camera(c=7.457, width_px=2272, height_px=1704, pixel_pitch_mm=(0.0031911, 0.0031911),
                   xp=-0.0096, yp=0.1054, K1=4.59e-3, K2=-4.49e-5, K3=-2.07e-6, P1=-6.1e-5,
                   P2=-4.4e-5, B1=4.1e-4, B2=2e-5)


def format_grid(cam, n=41):
    u, v = np.meshgrid(np.linspace(0, cam.width_px, n), np.linspace(0, cam.height_px, n))
    return cam.pixel_to_image(u.ravel(), v.ravel())


STRONG = Camera(c=7.457, width_px=2272, height_px=1704, pixel_pitch_mm=(0.0031911, 0.0031911),
                 K1=1.0e-2, P1=1e-4, B1=1e-3)  # correction ~20 % of the radius at the corner


@pytest.mark.parametrize("cam, least", [(DBAT_LIKE, 0.25), (STRONG, 0.8)])
def test_inverse_correction_reaches_stated_tolerance(cam, least):
    x, y = format_grid(cam)
    xi, yi = cam.ideal_from_measured(x, y)
    xr, yr = cam.measured_from_ideal(xi, yi)
    assert np.abs(xr - x).max() < 1e-12 and np.abs(yr - y).max() < 1e-12
    # the correction is large here (mm), so the test is not trivial
    assert np.hypot(xi - (x - cam.xp), yi - (y - cam.yp)).max() > least


def test_correction_formula_against_written_out_terms():
    xb, yb = 1.3, -2.1
    K1, K2, K3, P1, P2, B1, B2 = 1e-3, -2e-5, 3e-7, 4e-5, -5e-5, 6e-4, -7e-4
    r2 = xb**2 + yb**2
    dx = xb * (K1 * r2 + K2 * r2**2 + K3 * r2**3) + P1 * (r2 + 2 * xb**2) + 2 * P2 * xb * yb + B1 * xb + B2 * yb
    dy = yb * (K1 * r2 + K2 * r2**2 + K3 * r2**3) + P2 * (r2 + 2 * yb**2) + 2 * P1 * xb * yb
    assert correction(xb, yb, K1, K2, K3, P1, P2, B1, B2) == pytest.approx((dx, dy), rel=1e-14)


def test_plain_arithmetic_runs_on_python_floats():
    xb, yb = remove_correction(1.0, 0.5, 1e-3, 0, 0, 0, 0, 0, 0)
    assert isinstance(xb, float)
    assert xb + correction(xb, yb, 1e-3, 0, 0, 0, 0, 0, 0)[0] == pytest.approx(1.0, abs=1e-14)


def test_correction_runs_on_drjit_arrays():
    pytest.importorskip("drjit")
    from drjit.scalar import ArrayXf64 as Arr  # CPU, no LLVM needed
    cam = DBAT_LIKE
    x = np.array([0.3, -2.0, 3.4])
    y = np.array([-1.2, 2.2, 2.5])
    k = cam.io_vector()[3:]
    xd, yd = remove_correction(Arr(x), Arr(y), *[float(v) for v in k])
    xn, yn = remove_correction(x, y, *k)
    assert np.allclose(np.array(xd), xn, atol=1e-12) and np.allclose(np.array(yd), yn, atol=1e-12)


def test_pixel_image_conventions():
    cam = Camera(c=10, width_px=100, height_px=80, pixel_pitch_mm=(0.01, 0.02))
    # the centre of the upper-left pixel is (0.5, 0.5); the format centre is (50, 40)
    assert cam.pixel_to_image(50.0, 40.0) == (0.0, 0.0)
    x, y = cam.pixel_to_image(0.5, 0.5)
    assert x == pytest.approx(-0.495) and y == pytest.approx(0.79)  # y up
    assert cam.image_to_pixel(x, y) == pytest.approx((0.5, 0.5))
    # a point straight ahead (camera looks along -z) images at the principal point
    uv = cam.project(np.array([[0.0, 0.0, -5.0]]))
    assert uv[0] == pytest.approx([50.0, 40.0])
    # a point to the right and up images right of and above the centre
    uv = cam.project(np.array([[1.0, 1.0, -5.0]]))
    assert uv[0, 0] > 50 and uv[0, 1] < 40


def test_rotation_vector_round_trip(rng):
    theta = rng.normal(size=(50, 3))
    theta *= (rng.uniform(0, np.pi - 1e-3, 50) / np.linalg.norm(theta, axis=1))[:, None]
    R = rotation_from_vector(theta)
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(vector_from_rotation(R), theta, atol=1e-9)


def test_omega_phi_kappa_round_trip(rng):
    o, p, k = rng.uniform(-3, 3, 20), rng.uniform(-1.5, 1.5, 20), rng.uniform(-3, 3, 20)
    R = rotation_from_opk(o, p, k)
    assert np.allclose(np.stack(opk_from_rotation(R)), np.stack([o, p, k]))
    # omega alone is a rotation about the X axis
    assert np.allclose(rotation_from_opk(0.3, 0, 0) @ [1, 0, 0], [1, 0, 0])


def test_azimuth_tilt_kappa_matches_marshall():
    # Marshall (1989) eq. 2.10: zero azimuth, tilt and kappa
    assert np.allclose(rotation_from_atk(0, 0, 0), [[1, 0, 0], [0, 0, 1], [0, -1, 0]])
    # azimuth 90° clockwise from +Y looks along +X; tilt 30° raises the axis
    R = rotation_from_atk(np.radians(90), np.radians(30), 0.0)
    axis = R.T @ [0, 0, -1]
    assert np.allclose(axis, [np.cos(np.radians(30)), 0, np.sin(np.radians(30))], atol=1e-12)
    a, t, k = np.radians([123.0, -20.0, 45.0])
    assert np.allclose(atk_from_rotation(rotation_from_atk(a, t, k)), (a, t, k))
