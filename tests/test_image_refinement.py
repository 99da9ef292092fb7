"""Image refinement of vertical aerial photographs: the refraction constant against the
published formula worked by hand and against a ray traced through the standard
atmosphere; the earth-curvature displacement against the exact projection of points on
a sphere; the corrections undoing the forward effects; symmetry, shapes, bad input."""

import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from kembla.adjust.aerial.image_refinement import (
    EARTH_RADIUS_M, SEA_LEVEL_REFRACTIVITY, curved_earth_coordinates, curved_earth_image_points,
    earth_curvature_displacement, refine_image_points, refracted_image_points, refraction_constant,
    refraction_displacement, standard_atmosphere_refraction_constant)
from kembla.adjust.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
C_MM = 152.0                       # wide-angle camera, 23 cm format
HALF_FORMAT_MM = 115.0
HEIGHT_ABOVE_GROUND_M = 4180.0     # 1:27,500
GROUND_M = 1100.0
FLYING_M = GROUND_M + HEIGHT_ABOVE_GROUND_M


# --- the refraction constant ---------------------------------------------------------------

def test_the_refraction_constant_is_the_published_formula_worked_by_hand():
    # H = 3 km, h = 0: 2410 * 3 / (9 - 18 + 250) = 7230 / 241 = 30 microradians exactly.
    assert refraction_constant(3000.0, 0.0) == pytest.approx(30.0e-6, rel=1e-12)
    # h = 0.3 km: 30 - 2410 * 0.3 / (0.09 - 1.8 + 250) * (0.3 / 3) = 30 - 0.2911917 = 29.70881.
    assert refraction_constant(3000.0, 300.0) == pytest.approx(29.70881e-6, rel=1e-6)
    # Vectorised: the heights broadcast.
    k = refraction_constant(np.array([3000.0, 3000.0]), np.array([0.0, 300.0]))
    np.testing.assert_allclose(k, [30.0e-6, 29.70881e-6], rtol=1e-6)


def _density_ratio(z_m):
    """ICAO standard atmosphere density from its pressure and temperature (ρ ∝ P/T),
    written independently of the module's form."""
    g, r_air, t0, lapse = 9.80665, 287.05287, 288.15, 0.0065
    if z_m <= 11000.0:
        t = t0 - lapse * z_m
        p = (t / t0) ** (g / (r_air * lapse))
    else:
        t = t0 - lapse * 11000.0
        p = (t / t0) ** (g / (r_air * lapse)) * math.exp(-g * (z_m - 11000.0) / (r_air * t))
    return p * t0 / t


def _refractive_index(z_m):
    return 1.0 + SEA_LEVEL_REFRACTIVITY * _density_ratio(z_m)


def _traced_image_radius(distance_m, ground_m, flying_m, c_mm):
    """The image radius of a ground point at horizontal distance ``distance_m``: the ray is
    traced by Snell's law, n(z) sin θ(z) = n(H) sin θ_H, without linearising in n − 1, and
    the nadir angle θ_H at the camera is solved so that the ray reaches the point."""
    n_camera = _refractive_index(flying_m)
    breaks = [11000.0] if ground_m < 11000.0 < flying_m else None

    def reach(theta):
        invariant = n_camera * math.sin(theta)
        bend = lambda z: invariant / math.sqrt(_refractive_index(z) ** 2 - invariant ** 2) - math.tan(theta)
        integral = quad(bend, ground_m, flying_m, points=breaks, epsabs=1e-12, epsrel=1e-12, limit=200)[0]
        return (flying_m - ground_m) * math.tan(theta) + integral - distance_m

    straight = math.atan(distance_m / (flying_m - ground_m))
    theta = brentq(reach, straight - 1e-3, straight + 1e-3, xtol=1e-15, rtol=1e-15)
    return c_mm * math.tan(theta)


@pytest.mark.parametrize("ground_m, flying_m", [(GROUND_M, FLYING_M), (0.0, 15000.0), (200.0, 1700.0)])
def test_refraction_displacement_matches_a_ray_traced_through_the_standard_atmosphere(ground_m, flying_m):
    k = standard_atmosphere_refraction_constant(flying_m, ground_m)
    for r_mm in (30.0, 80.0, 150.0):
        distance_m = r_mm / C_MM * (flying_m - ground_m)
        traced = _traced_image_radius(distance_m, ground_m, flying_m, C_MM) - r_mm
        dx, dy = refraction_displacement(r_mm, 0.0, C_MM, k)
        assert traced > 0 and dy == 0.0                       # outward, radial
        assert dx == pytest.approx(traced, rel=1e-3), (r_mm, dx, traced)   # found: 2.5e-4


def test_bertrams_fit_against_the_standard_atmosphere():
    """Where the published fit agrees with the ICAO atmosphere and where it does not (the
    figures docs/image-refinement.md reports)."""
    ratio = lambda flying, ground: refraction_constant(flying, ground) / standard_atmosphere_refraction_constant(
        flying, ground)
    for flying in (15000.0, 20000.0):
        assert ratio(flying, 0.0) == pytest.approx(1.0, abs=0.01)
    assert 0.72 < ratio(1000.0, 0.0) < 0.82                    # low camera: the fit is small (0.77)
    assert 1.15 < ratio(FLYING_M, GROUND_M) < 1.25             # high ground: the fit is large (1.19)


def test_the_standard_atmosphere_constant_is_the_mean_refractivity_excess():
    """The module's fixed Gauss-Legendre quadrature against scipy's adaptive one, over the
    tropopause, on the independently written atmosphere."""
    flying, ground = 12000.0, 500.0
    n_minus_1 = lambda z: SEA_LEVEL_REFRACTIVITY * _density_ratio(z)
    mean = quad(n_minus_1, ground, flying, points=[11000.0], epsrel=1e-13)[0] / (flying - ground)
    expected = mean - n_minus_1(flying)
    assert standard_atmosphere_refraction_constant(flying, ground) == pytest.approx(expected, rel=1e-9)


# --- earth curvature ----------------------------------------------------------------------

def _pinhole(xyz, camera_xyz, c_mm):
    """A vertical photograph: camera axis down, x east, y north (mm)."""
    d = np.asarray(xyz) - camera_xyz
    return c_mm * d[:, 0] / -d[:, 2], c_mm * d[:, 1] / -d[:, 2]


def _map_grid(ground_height_m, half_width_m=3000.0, step_m=250.0):
    e, n = np.meshgrid(np.arange(-half_width_m, half_width_m + 1, step_m), np.arange(-half_width_m, half_width_m + 1,
                                                                                     step_m))
    return np.column_stack([e.ravel(), n.ravel(), np.full(e.size, ground_height_m)])


@pytest.mark.parametrize("ground_height_m", [0.0, GROUND_M])
def test_earth_curvature_displacement_matches_the_exact_projection_of_the_sphere(ground_height_m):
    """Points on the map grid, projected exactly from their places on the sphere and as if
    the map were flat. Above the sphere the map's distances (arcs at height 0) are short of
    the ground's by (R + h)/R, a uniform scale the exterior orientation absorbs like a change
    of flying height, so the flat reference is the map scaled by it."""
    points = _map_grid(ground_height_m)
    camera = np.array([0.0, 0.0, ground_height_m + HEIGHT_ABOVE_GROUND_M])
    height_scale = (EARTH_RADIUS_M + ground_height_m) / EARTH_RADIUS_M
    x_flat, y_flat = _pinhole(points * [height_scale, height_scale, 1.0], camera, C_MM)
    x_phys, y_phys = _pinhole(curved_earth_coordinates(points, (0.0, 0.0), EARTH_RADIUS_M), camera, C_MM)
    dx, dy = earth_curvature_displacement(x_flat, y_flat, C_MM, HEIGHT_ABOVE_GROUND_M)
    actual_x, actual_y = x_phys - x_flat, y_phys - y_flat
    size = np.hypot(dx, dy)
    assert np.all(np.hypot(actual_x - dx, actual_y - dy) <= 0.005 * size + 1e-12)   # found: 3e-4
    corners = size >= size.max() * 0.999
    assert corners.sum() == 4 and np.all(size[corners] > 0.04)   # about 44 µm at the corners
    r = np.hypot(x_flat, y_flat)
    outside = r > 1.0
    radial = (actual_x * x_flat + actual_y * y_flat)[outside] / r[outside]
    tangential = (actual_x * y_flat - actual_y * x_flat)[outside] / r[outside]
    assert np.all(radial < 0)                                    # inward
    assert np.all(np.abs(tangential) <= 1e-9 * np.abs(radial))   # along the radius


def test_curved_earth_coordinates_lie_on_the_sphere_at_the_angle_of_their_arc():
    radius = 1000.0
    quarter = radius * np.pi / 2
    points = np.array([[0.0, 0.0, 5.0], [quarter, 0.0, 0.0], [3.0, -4.0, 20.0], [-300.0, 400.0, -10.0]])
    centre = np.array([10.0, 20.0])
    xyz = curved_earth_coordinates(points + [*centre, 0.0], centre, radius)
    np.testing.assert_allclose(xyz[0], [0.0, 0.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(xyz[1], [radius, 0.0, -radius], atol=1e-9)
    from_centre_of_sphere = xyz + [0.0, 0.0, radius]
    np.testing.assert_allclose(np.linalg.norm(from_centre_of_sphere, axis=1), radius + points[:, 2], rtol=1e-14)
    arc = np.hypot(points[:, 0], points[:, 1])
    angle = np.arctan2(np.hypot(xyz[:, 0], xyz[:, 1]), from_centre_of_sphere[:, 2])
    np.testing.assert_allclose(angle * radius, arc, atol=1e-9)
    azimuth_kept = xyz[2:, 0] * points[2:, 1] - xyz[2:, 1] * points[2:, 0]
    np.testing.assert_allclose(azimuth_kept, 0.0, atol=1e-9)


# --- the correction undoes the effects ----------------------------------------------------

def _format_points(rng, n=200):
    return rng.uniform(-HALF_FORMAT_MM, HALF_FORMAT_MM, size=(2, n))


@pytest.mark.parametrize("refraction, earth_curvature", [(True, True), (True, False), (False, True)])
def test_refinement_undoes_the_forward_effects(rng, refraction, earth_curvature):
    x, y = _format_points(rng)
    xo, yo = x, y
    if earth_curvature:
        xo, yo = curved_earth_image_points(xo, yo, C_MM, HEIGHT_ABOVE_GROUND_M)
    if refraction:
        xo, yo = refracted_image_points(xo, yo, C_MM, refraction_constant(FLYING_M, GROUND_M))
    assert np.max(np.hypot(xo - x, yo - y)) > 1e-3            # the effects are there to undo
    xr, yr = refine_image_points(xo, yo, C_MM, FLYING_M, GROUND_M, refraction=refraction,
                                 earth_curvature=earth_curvature)
    assert np.max(np.hypot(xr - x, yr - y)) < 1e-9


def test_refinement_of_physically_simulated_photographs_recovers_the_map_frame_images():
    points = _map_grid(0.0)
    camera = np.array([0.0, 0.0, HEIGHT_ABOVE_GROUND_M])
    x_flat, y_flat = _pinhole(points, camera, C_MM)
    x_phys, y_phys = _pinhole(curved_earth_coordinates(points, (0.0, 0.0)), camera, C_MM)
    x_obs, y_obs = refracted_image_points(x_phys, y_phys, C_MM, refraction_constant(FLYING_M, GROUND_M))
    xr, yr = refine_image_points(x_obs, y_obs, C_MM, FLYING_M, GROUND_M)
    curvature = np.hypot(*earth_curvature_displacement(x_flat, y_flat, C_MM, HEIGHT_ABOVE_GROUND_M))
    assert np.all(np.hypot(xr - x_flat, yr - y_flat) <= 0.01 * curvature + 1e-9)


def test_the_corrections_have_the_right_signs():
    x, y = np.array([100.0]), np.array([50.0])
    xr, _ = refine_image_points(x, y, C_MM, FLYING_M, GROUND_M, earth_curvature=False)
    assert xr[0] < x[0]                                       # refraction pushed it out: pull in
    xr, _ = refine_image_points(x, y, C_MM, FLYING_M, GROUND_M, refraction=False)
    assert xr[0] > x[0]                                       # curvature pulled it in: push out
    xr, yr = refine_image_points(x, y, C_MM, FLYING_M, GROUND_M, refraction=False, earth_curvature=False)
    assert xr[0] == x[0] and yr[0] == y[0]


# --- symmetry, shapes, input --------------------------------------------------------------

@pytest.mark.parametrize("displacement", [
    lambda x, y: refraction_displacement(x, y, C_MM, 5e-5),
    lambda x, y: earth_curvature_displacement(x, y, C_MM, HEIGHT_ABOVE_GROUND_M),
])
def test_zero_at_the_principal_point_odd_and_vectorised(rng, displacement):
    assert displacement(0.0, 0.0) == (0.0, 0.0)
    x, y = rng.uniform(-150, 150, size=(2, 5, 4))
    dx, dy = displacement(x, y)
    assert dx.shape == dy.shape == (5, 4)
    mx, my = displacement(-x, -y)
    np.testing.assert_array_equal(mx, -dx)
    np.testing.assert_array_equal(my, -dy)
    sx, sy = displacement(x[1, 2], y[1, 2])
    assert (sx, sy) == (dx[1, 2], dy[1, 2])
    xr, yr = refine_image_points(x, y, C_MM, FLYING_M, GROUND_M)
    assert xr.shape == yr.shape == (5, 4)


@pytest.mark.parametrize("call", [
    lambda: refraction_constant(1000.0, 1000.0),
    lambda: refraction_constant(float("nan"), 0.0),
    lambda: standard_atmosphere_refraction_constant(25000.0, 0.0),
    lambda: refraction_displacement([1.0, 2.0], [1.0, 2.0, 3.0], C_MM, 5e-5),
    lambda: refraction_displacement(1.0, 1.0, 0.0, 5e-5),
    lambda: earth_curvature_displacement(1.0, 1.0, C_MM, -10.0),
    lambda: refine_image_points(1.0, 1.0, C_MM, [FLYING_M, FLYING_M], GROUND_M),
    lambda: curved_earth_coordinates(np.zeros((3, 2)), (0.0, 0.0)),
    lambda: curved_earth_coordinates(np.zeros((3, 3)), (0.0, 0.0, 0.0)),
])
def test_bad_input_is_one_clear_error(call):
    with pytest.raises(InputError):
        call()


# --- the table of docs/image-refinement.md ------------------------------------------------

def test_the_documented_table_is_what_the_functions_give(capsys):
    k_published = refraction_constant(FLYING_M, GROUND_M)
    k_atmosphere = standard_atmosphere_refraction_constant(FLYING_M, GROUND_M)
    rows = {}
    for r in (25.0, 50.0, 100.0, 150.0):
        published_um, atmosphere_um = (1000.0 * refraction_displacement(r, 0.0, C_MM, k)[0]
                                       for k in (k_published, k_atmosphere))
        curvature_um = -1000.0 * earth_curvature_displacement(r, 0.0, C_MM, HEIGHT_ABOVE_GROUND_M)[0]
        rows[int(r)] = tuple(round(float(v), 2) for v in (published_um, atmosphere_um, curvature_um))
    with capsys.disabled():
        print(f"\nK = {k_published * 1e6:.2f} µrad (Bertram), {k_atmosphere * 1e6:.2f} µrad (ICAO); "
              f"r mm: (refraction Bertram, ICAO µm outward, earth curvature µm inward) {rows}")
    text = (ROOT / "docs" / "image-refinement.md").read_text(encoding="utf-8")
    documented = {int(m[0]): (float(m[1]), float(m[2]), float(m[3]))
                  for m in re.findall(r"^\| (\d+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|", text, re.M)}
    assert documented == rows
    assert f"{k_published * 1e6:.2f} µrad" in text and f"{k_atmosphere * 1e6:.2f} µrad" in text
