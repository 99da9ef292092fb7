"""The geocentric frame (adjust.geocentric): conversions against published and
closed-form values, round trips over the globe, covariance propagation against Monte
Carlo, the exact rotation, PROJ's scale factor and meridian convergence."""

import numpy as np
import pyproj
import pytest

from kembla.adjust.geocentric import (ControlFrame, geocentric_from_geodetic, geodetic_from_geocentric,
                                      local_axes, projected_jacobian, rounding_variance)

WGS84_A, WGS84_RF = 6378137.0, 298.257223563
WGS84_B = WGS84_A * (1 - 1 / WGS84_RF)          # 6356752.314245179 m
WINDSOR = (42.3, -83.0)                          # Windsor, Ontario: UTM zone 17N (central meridian 81° W)
FAR = (42.3, -89.0)                              # 8° from the central meridian, 495 km


def closed_form_geocentric(lat_deg, lon_deg, h, a=WGS84_A, rf=WGS84_RF):
    """EPSG Guidance Note 7-2, method 9602, written here: X = (ν + h) cosφ cosλ,
    Y = (ν + h) cosφ sinλ, Z = ((1 − e²) ν + h) sinφ, ν = a / √(1 − e² sin²φ)."""
    f = 1 / rf
    e2 = 2 * f - f * f
    p, lam = np.radians(lat_deg), np.radians(lon_deg)
    nu = a / np.sqrt(1 - e2 * np.sin(p) ** 2)
    return np.stack([(nu + h) * np.cos(p) * np.cos(lam), (nu + h) * np.cos(p) * np.sin(lam),
                     ((1 - e2) * nu + h) * np.sin(p)], axis=1)


def radii(lat_deg, a=WGS84_A, rf=WGS84_RF):
    """Meridian and prime-vertical radii of curvature."""
    f = 1 / rf
    e2 = 2 * f - f * f
    w2 = 1 - e2 * np.sin(np.radians(lat_deg)) ** 2
    return a * (1 - e2) / w2 ** 1.5, a / np.sqrt(w2)


def enu_rows(lat_deg, lon_deg):
    """East, north, up as rows, from the partial derivatives of the closed form
    (∂X/∂λ, ∂X/∂φ, ∂X/∂h) normalised: an independent route to the local frame."""
    out = []
    for la, lo in zip(np.atleast_1d(lat_deg), np.atleast_1d(lon_deg)):
        d = 1e-3   # degrees: truncation (d in rad)²/6 ≈ 5e-11, rounding ≈ 1e-9 m / 220 m
        dl = closed_form_geocentric(np.array([la, la]), np.array([lo + d, lo - d]), np.zeros(2))
        dp = closed_form_geocentric(np.array([la + d, la - d]), np.array([lo, lo]), np.zeros(2))
        dh = closed_form_geocentric(np.array([la, la]), np.array([lo, lo]), np.array([1.0, -1.0]))
        rows = [v[0] - v[1] for v in (dl, dp, dh)]
        out.append([r / np.linalg.norm(r) for r in rows])
    return np.array(out)


def random_covariances(rng, n, sigmas=(5.0, 3.0, 8.0)):
    """SPD 3x3 matrices with unequal sigmas and correlations up to about 0.7."""
    a = rng.normal(size=(n, 3, 3)) * 0.5 + np.eye(3)
    c = np.einsum("nij,nkj->nik", a, a)
    d = np.sqrt(np.einsum("nii->ni", c))
    s = np.array(sigmas)
    return c / (d[:, :, None] * d[:, None, :]) * s[:, None] * s[None, :]


def correlations(c):
    d = np.sqrt(np.einsum("...ii->...i", c))
    return c / (d[..., :, None] * d[..., None, :])


def assert_monte_carlo(samples, cov):
    """Sample covariance against ``cov``: variances within 3 sqrt(2/n) (3 % at 20,000
    draws), correlations within 3 (1 − ρ²)/√n, the estimators' standard errors."""
    n = len(samples)
    s = np.cov(samples.T)
    np.testing.assert_array_less(np.abs(np.diag(s) / np.diag(cov) - 1), 3 * np.sqrt(2 / n))
    r, rs = correlations(cov), correlations(s)
    iu = np.triu_indices(3, 1)
    np.testing.assert_array_less(np.abs(rs[iu] - r[iu]), 3 * (1 - r[iu] ** 2) / np.sqrt(n))


# -- conversions --------------------------------------------------------------------

def test_published_geocentric_coordinates():
    """EPSG Guidance Note 7-2's example of method 9602 (WGS 84, 53°48'33.820" N,
    2°07'46.380" E, h 73.0 m: X 3771793.97, Y 140253.34, Z 5124304.35 m, to the cm), and
    the semi-axes on the equator and at the poles."""
    lat, lon = 53 + 48 / 60 + 33.820 / 3600, 2 + 7 / 60 + 46.380 / 3600
    xyz = geocentric_from_geodetic(lat, lon, 73.0)
    np.testing.assert_allclose(xyz[0], [3771793.97, 140253.34, 5124304.35], atol=0.005)
    axes = geocentric_from_geodetic([0, 0, 0, 90, -90], [0, 90, 180, 0, 0], [0, 0, 0, 0, 0])
    np.testing.assert_allclose(axes, [[WGS84_A, 0, 0], [0, WGS84_A, 0], [-WGS84_A, 0, 0], [0, 0, WGS84_B],
                                      [0, 0, -WGS84_B]], atol=1e-6)
    lat, lon, h = geodetic_from_geocentric(np.array([[0, 0, WGS84_B + 1000.0], [0, -WGS84_A - 5.0, 0]]))
    np.testing.assert_allclose(lat, [90, 0], atol=1e-12)
    np.testing.assert_allclose(h, [1000, 5], atol=1e-6)
    assert lon[1] == pytest.approx(-90)


@pytest.mark.parametrize("ellipsoid, a, rf", [("WGS84", WGS84_A, WGS84_RF), ("GRS80", 6378137.0, 298.257222101),
                                              ("intl", 6378388.0, 297.0), ("airy", 6377563.396, 299.3249646)])
def test_the_closed_form_prime_vertical_formula(rng, ellipsoid, a, rf):
    lat, lon = rng.uniform(-90, 90, 500), rng.uniform(-180, 180, 500)
    h = rng.choice([-11000.0, 0.0, 400e3, 40e6], 500) + rng.uniform(-100, 100, 500)
    xyz = geocentric_from_geodetic(lat, lon, h, ellipsoid)
    np.testing.assert_allclose(xyz, closed_form_geocentric(lat, lon, h, a, rf), atol=1e-6, rtol=0)
    la, lo, hh = geodetic_from_geocentric(closed_form_geocentric(lat, lon, h, a, rf), ellipsoid)
    np.testing.assert_allclose(la, lat, atol=1e-9)
    np.testing.assert_allclose(hh, h, atol=1e-3)


def test_round_trip_over_the_whole_globe():
    """Poles, ±180°, heights from the Mariana Trench to 40,000 km: below 1 mm and 1e-9°
    (PROJ's own inverse alone misses by 0.3 m at 40,000 km)."""
    lat, lon, h = (v.ravel() for v in np.meshgrid(np.linspace(-90, 90, 37), np.linspace(-180, 180, 37),
                                                   [-11000.0, 0.0, 8848.0, 400e3, 36e6, 40e6], indexing="ij"))
    xyz = geocentric_from_geodetic(lat, lon, h)
    la, lo, hh = geodetic_from_geocentric(xyz)
    assert np.abs(la - lat).max() < 1e-9
    assert np.abs(hh - h).max() < 1e-3
    off_pole = np.abs(lat) < 90   # at a pole every longitude is the same point
    assert np.abs((lo - lon + 180) % 360 - 180)[off_pole].max() < 1e-9
    assert np.linalg.norm(geocentric_from_geodetic(la, lo, hh) - xyz, axis=1).max() < 1e-3


@pytest.mark.parametrize("where", [WINDSOR, FAR])
def test_projected_round_trip(where):
    frame = ControlFrame("EPSG:32617")
    lat = where[0] + np.linspace(-1, 1, 9)
    lon = where[1] + np.linspace(-1, 1, 9)
    h = np.linspace(-50, 9000, 9)
    enh = frame.coordinates(lat, lon, h)
    xyz, _ = frame.to_geocentric(enh)
    np.testing.assert_allclose(xyz, closed_form_geocentric(lat, lon, h), atol=1e-6)
    back, _ = frame.from_geocentric(xyz)
    assert np.abs(back - enh).max() < 1e-3


def test_published_transverse_mercator_example():
    """EPSG GN 7-2's British National Grid example (Airy 1830): E 577274.99,
    N 69740.50 m is 50°30' N, 0°30' E. The example's JHS series and PROJ's Krüger
    series (Poder-Engsager) differ by 8 mm there; the geocentric point is the closed
    form's on Airy's ellipsoid."""
    frame = ControlFrame("EPSG:27700")
    lat, lon, h = frame.geodetic(np.array([[577274.99, 69740.50, 100.0]]))
    assert abs(lat[0] - 50.5) * 111e3 < 0.01 and abs(lon[0] - 0.5) * 71e3 < 0.01 and h[0] == 100.0
    xyz, _ = frame.to_geocentric(np.array([[577274.99, 69740.50, 100.0]]))
    np.testing.assert_allclose(xyz, closed_form_geocentric(lat, lon, h, 6377563.396, 299.3249646), atol=1e-6)


def test_local_axes_are_the_closed_forms_derivatives():
    lat = np.array([0.0, 42.3, -33.9, 89.0, -89.5, 10.0])
    lon = np.array([0.0, -83.0, 151.2, 179.9, -180.0, 90.0])
    A = local_axes(lat, lon)
    np.testing.assert_allclose(A, enu_rows(lat, lon), atol=1e-10)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", A, A), np.broadcast_to(np.eye(3), A.shape), atol=1e-15)
    np.testing.assert_allclose(np.cross(A[:, 0], A[:, 1]), A[:, 2], atol=1e-15)   # right-handed


# -- covariances ------------------------------------------------------------------------

def test_geodetic_covariance_is_the_local_rotation(rng):
    frame = ControlFrame("geodetic")
    lat, lon, h = rng.uniform(-89, 89, 50), rng.uniform(-180, 180, 50), rng.uniform(0, 4000, 50)
    cov = random_covariances(rng, 50)
    _, cxyz = frame.to_geocentric(np.stack([lat, lon, h], 1), cov)
    R = enu_rows(lat, lon)            # rows east, north, up: v_local = R v_xyz
    np.testing.assert_allclose(cxyz, np.einsum("nji,njk,nkl->nil", R, cov, R), atol=1e-6 * 64)


def test_geodetic_covariance_against_monte_carlo(rng):
    """Draws of metres east, north, up turned into degrees by the radii of curvature
    (1 m north = 1/(M + h) rad, 1 m east = 1/((N + h) cosφ) rad), then converted by PROJ."""
    frame = ControlFrame("geodetic")
    lat, lon, h = 42.3, -83.0, 180.0
    cov = random_covariances(rng, 1)[0]
    _, cxyz = frame.to_geocentric(np.array([[lat, lon, h]]), cov[None])
    d = rng.multivariate_normal(np.zeros(3), cov, 20000)
    M, N = radii(lat)
    draws = np.stack([lat + np.degrees(d[:, 1] / (M + h)),
                      lon + np.degrees(d[:, 0] / ((N + h) * np.cos(np.radians(lat)))), h + d[:, 2]], 1)
    assert_monte_carlo(frame.to_geocentric(draws)[0], cxyz[0])


@pytest.mark.parametrize("where", [WINDSOR, FAR])
def test_projected_covariance_against_monte_carlo(rng, where):
    frame = ControlFrame("EPSG:32617")
    enh = frame.coordinates(np.array([where[0]]), np.array([where[1]]), np.array([180.0]))
    cov = random_covariances(rng, 1, sigmas=(20.0, 12.0, 30.0))
    _, cxyz = frame.to_geocentric(enh, cov)
    draws = enh[0] + rng.multivariate_normal(np.zeros(3), cov[0], 20000)
    assert_monte_carlo(frame.to_geocentric(draws)[0], cxyz[0])


@pytest.mark.parametrize("where", [WINDSOR, FAR, (-33.9, 151.2)])
def test_projected_covariance_is_rotated_by_the_convergence_and_scaled(rng, where):
    """In the local frame the map's horizontal covariance is turned by the meridian
    convergence γ (grid north at azimuth γ) and divided by the point scale k, both from
    PROJ's get_factors, and lifted by (M + h)/M, (N + h)/N to the point's height; h
    stays up. The central-difference Jacobian meets this to 1e-9 (measured 1e-10)."""
    crs = "EPSG:32617" if where[1] < 0 else "EPSG:32756"
    frame = ControlFrame(crs)
    lat, lon, h = np.array([where[0]]), np.array([where[1]]), np.array([2500.0])
    enh = frame.coordinates(lat, lon, h)
    fac = pyproj.Proj(crs).get_factors(lon, lat)
    k, g = fac.meridional_scale[0], np.radians(fac.meridian_convergence[0])
    M, N = radii(lat[0])
    S = np.array([[np.cos(g) * (N + h[0]) / N, np.sin(g) * (N + h[0]) / N, 0],
                  [-np.sin(g) * (M + h[0]) / M, np.cos(g) * (M + h[0]) / M, 0], [0, 0, k]]) / k
    # ∂(east, north, up)/∂(E, N, h): grid east at azimuth 90° + γ, grid north at γ
    R = enu_rows(lat, lon)[0]
    np.testing.assert_allclose(R @ projected_jacobian(frame, enh)[0], S, atol=1e-9)
    cov = random_covariances(rng, 1)
    _, cxyz = frame.to_geocentric(enh, cov)
    np.testing.assert_allclose(R @ cxyz[0] @ R.T, S @ cov[0] @ S.T, rtol=0, atol=2e-9 * 64)


@pytest.mark.parametrize("crs", ["geodetic", "EPSG:32617", "EPSG:4269"])
def test_back_transformation_recovers_the_covariance(rng, crs):
    frame = ControlFrame(crs)
    lat, lon, h = 42.3 + rng.uniform(-2, 2, 30), -83 + rng.uniform(-5, 5, 30), rng.uniform(-100, 3e5, 30)
    coords = frame.coordinates(lat, lon, h)
    cov = random_covariances(rng, 30)
    xyz, cxyz = frame.to_geocentric(coords, cov)
    back, cback = frame.from_geocentric(xyz, cxyz)
    assert np.abs(back - coords)[:, 2].max() < 1e-6
    scale = np.sqrt(np.einsum("nii,njj->nij", cov, cov))
    assert np.abs((cback - cov) / scale).max() < 1e-9


def test_rounding_variance_is_that_of_rounded_coordinates(rng):
    assert rounding_variance(100.0) == pytest.approx(10000 / 12)
    np.testing.assert_allclose(rounding_variance([100.0, 200.0, 12.0]), [10000 / 12, 40000 / 12, 12.0])
    x = rng.uniform(0, 1e6, 200000)
    err = np.round(x / 500.0) * 500.0 - x
    assert np.var(err) == pytest.approx(rounding_variance(500.0), rel=3 * np.sqrt(0.8 / len(x)))


# -- refusals ------------------------------------------------------------------------

@pytest.mark.parametrize("crs, says", [
    ("EPSG:99999", "not a coordinate reference system PROJ knows"),
    ("utm17", "not a coordinate reference system PROJ knows"),
    ("", "crs must be"),
    ("EPSG:4978", "Geocentric CRS"),
    ("EPSG:5703", "Vertical CRS"),
    ("EPSG:32617+5703", "Compound CRS"),
    ("EPSG:2227", "US survey foot, not metres"),
    ("EPSG:27572", "prime meridian Paris"),
    ("EPSG:2053", "axes towards west, south"),
])
def test_refused_crs(crs, says):
    with pytest.raises(ValueError, match=says) as e:
        ControlFrame(crs)
    assert "\n" not in str(e.value)


def test_refused_coordinates_and_covariances():
    frame = ControlFrame("geodetic")
    good = np.array([[42.3, -83.0, 180.0]])
    bad_cases = [
        (lambda: geocentric_from_geodetic(91.0, 0.0, 0.0), "latitude of point 0 is 91°"),
        (lambda: geocentric_from_geodetic([0.0, np.nan], 0.0, 0.0), "latitude of point 1 is not finite"),
        (lambda: geocentric_from_geodetic(0.0, np.inf, 0.0), "longitude of point 0 is not finite"),
        (lambda: geodetic_from_geocentric(np.array([[1.0, np.nan, 0.0]])), "coordinate Y of point 0"),
        (lambda: geocentric_from_geodetic(0.0, 0.0, 0.0, "WGS-84"), "unknown ellipsoid 'WGS-84'"),
        (lambda: frame.to_geocentric(good, np.diag([1.0, -1.0, 1.0])[None]), "not positive definite"),
        (lambda: frame.to_geocentric(good, np.array([[[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]])), "not symmetric"),
        (lambda: frame.to_geocentric(good, np.eye(3)), r"must be an \(1, 3, 3\) array"),
        (lambda: frame.from_geocentric(np.zeros((1, 3)) + 6e6, np.full((1, 3, 3), np.nan)), "not finite"),
        (lambda: ControlFrame("EPSG:32617").to_geocentric(np.array([[5e5, np.nan, 0.0]])), "N_m of point 0"),
        (lambda: rounding_variance(-1.0), "rounding step must be finite metres >= 0"),
        (lambda: rounding_variance([1.0, np.inf]), "rounding step must be finite metres >= 0"),
    ]
    for call, says in bad_cases:
        with pytest.raises(ValueError, match=says) as e:
            call()
        assert "\n" not in str(e.value)
