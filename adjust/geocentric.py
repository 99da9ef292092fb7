"""The geocentric object frame: control given as geodetic latitude, longitude and
ellipsoidal height or as map-projection easting, northing and ellipsoidal height, and
its covariance, carried into the earth-centred, earth-fixed (ECEF) Cartesian frame of
the same ellipsoid and back (docs/geocentric-frame.md).

Every coordinate transformation is PROJ's (through pyproj), the reference
implementation of the EPSG's geodetic conversions: geodetic to geocentric
(EPSG Guidance Note 7-2, method 9602), the map projections' forward and inverse
formulas. The geocentric frame is the CRS's own datum and ellipsoid: nothing here shifts
a datum or reads a grid, so nothing needs the network.

Covariances are carried by the Jacobian J of the transformation, C_xyz = J C Jᵀ and
back C = J⁻¹ C_xyz J⁻ᵀ. Geodetic control takes its covariance in metres east, north
and up of the local level frame, so J is that frame's rotation (exact). Map-projection
control takes it in the map's metres (easting, northing) and metres of ellipsoidal
height; J is differenced centrally through PROJ (:func:`projected_jacobian`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pyproj
from pyproj.exceptions import CRSError

GEODETIC = "geodetic"
#: central-difference step of the map-projection Jacobian, metres (see projected_jacobian)
JACOBIAN_STEP_M = 20.0
_DEGREE_UNITS = ("degree", "degree (supplier to define representation)")


def rounding_variance(step_m):
    """The variance of a coordinate rounded to a grid of ``step_m``: the rounding error
    is uniform on [−Δ/2, Δ/2], whose variance is Δ²/12 (σ = Δ/√12 ≈ 0.289 Δ; the
    RMS of Ali & Brandenberger's (1981, Table 1) rounded map coordinates, 27-33 m for
    Δ = 100 m). ``step_m``: a number or an array, each finite and >= 0 (0: not rounded)."""
    step = np.asarray(step_m, float)
    if not np.all(np.isfinite(step)) or np.any(step < 0):
        raise ValueError(f"rounding step must be finite metres >= 0, got {step_m!r}")
    return step ** 2 / 12.0


# -- the ellipsoid and the geodetic <-> geocentric conversion -------------------------

def _ellipsoid_of_name(name: str) -> tuple[float, float]:
    """(a, 1/f) of an ellipsoid PROJ knows by name (``pyproj.get_ellps_map``; 1/f = 0
    for a sphere)."""
    known = pyproj.get_ellps_map()
    if not isinstance(name, str) or name not in known:
        raise ValueError(f"unknown ellipsoid {name!r} (PROJ knows e.g. WGS84, GRS80, intl, clrk66, bessel)")
    e = known[name]
    if "rf" in e:
        return float(e["a"]), float(e["rf"])
    a, b = float(e["a"]), float(e["b"])
    return a, (0.0 if a == b else a / (a - b))


@lru_cache(maxsize=16)
def _cartesian(a: float, rf: float) -> pyproj.Transformer:
    """PROJ's geodetic (lon°, lat°, h) -> geocentric conversion on the ellipsoid (a, 1/f)."""
    shape = f"+a={a!r} +rf={rf!r}" if rf else f"+R={a!r}"
    return pyproj.Transformer.from_pipeline(
        f"+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +proj=cart {shape}")


def _radii(lat_deg, a: float, rf: float):
    """The meridian and prime-vertical radii of curvature, M = a(1−e²)/W³ and N = a/W
    with W = √(1 − e² sin²φ) (EPSG Guidance Note 7-2, section 1.2)."""
    e2 = (2.0 - 1.0 / rf) / rf if rf else 0.0
    w = np.sqrt(1.0 - e2 * np.sin(np.radians(lat_deg)) ** 2)
    return a * (1.0 - e2) / w ** 3, a / w


def _check_geodetic(lat_deg, lon_deg, h_m):
    lat, lon, h = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, float)) for v in (lat_deg, lon_deg, h_m)))
    if lat.ndim != 1:
        raise ValueError(f"latitude, longitude and height must be 1-d arrays, got shape {lat.shape}")
    for name, v in (("latitude", lat), ("longitude", lon), ("height", h)):
        bad = np.flatnonzero(~np.isfinite(v))
        if len(bad):
            raise ValueError(f"{name} of point {bad[0]} is not finite ({v[bad[0]]})")
    bad = np.flatnonzero(np.abs(lat) > 90)
    if len(bad):
        raise ValueError(f"latitude of point {bad[0]} is {lat[bad[0]]:g}°, outside [-90°, 90°]")
    return lat, lon, h


def _geocentric(lat, lon, h, a, rf) -> np.ndarray:
    x, y, z = _cartesian(a, rf).transform(lon, lat, h)
    return np.stack([x, y, z], axis=1)


def _geodetic(xyz, a, rf):
    """PROJ's geocentric -> geodetic conversion refined by Newton steps on PROJ's forward
    conversion. PROJ's inverse (Bowring 1976, non-iterative) drifts with height: 0.1 mm
    at 100 km, 1.5 mm at 400 km, 0.3 m at 40,000 km; each step moves latitude and height
    by the residual r = xyz − forward(φ, λ, h) along the local north and up,
    δφ = n·r / (M + h), δh = u·r (the forward Jacobian's columns, EPSG GN 7-2 §1.2), and
    two steps leave the round trip at the nanometre. Longitude is PROJ's atan2(Y, X)."""
    lon, lat, h = _cartesian(a, rf).transform(xyz[:, 0], xyz[:, 1], xyz[:, 2], direction="INVERSE")
    lon, lat, h = (np.array(v, float) for v in (lon, lat, h))
    for _ in range(2):
        r = xyz - _geocentric(lat, lon, h, a, rf)
        axes = local_axes(lat, lon)
        m = _radii(lat, a, rf)[0] + h
        north, up = np.einsum("ni,ni->n", axes[:, 1], r), np.einsum("ni,ni->n", axes[:, 2], r)
        lat = np.clip(lat + np.degrees(np.where(m > 1.0, north / np.where(m > 1.0, m, 1.0), 0.0)), -90.0, 90.0)
        h = h + up
    return lat, lon, h


def _check_xyz(xyz) -> np.ndarray:
    xyz = np.asarray(xyz, float)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"geocentric coordinates must be an (n, 3) array, got shape {xyz.shape}")
    bad = np.argwhere(~np.isfinite(xyz))
    if len(bad):
        raise ValueError(f"geocentric coordinate {'XYZ'[bad[0, 1]]} of point {bad[0, 0]} is not finite")
    return xyz


def geocentric_from_geodetic(lat_deg, lon_deg, h_m, ellipsoid: str = "WGS84") -> np.ndarray:
    """(n, 3) geocentric X, Y, Z (m) of geodetic latitude, longitude (degrees) and
    ellipsoidal height (m) on ``ellipsoid`` (a PROJ name): X = (N + h) cosφ cosλ,
    Y = (N + h) cosφ sinλ, Z = (N(1 − e²) + h) sinφ (EPSG GN 7-2, method 9602), by PROJ."""
    lat, lon, h = _check_geodetic(lat_deg, lon_deg, h_m)
    return _geocentric(lat, lon, h, *_ellipsoid_of_name(ellipsoid))


def geodetic_from_geocentric(xyz, ellipsoid: str = "WGS84"):
    """(lat_deg, lon_deg, h_m) of (n, 3) geocentric coordinates on ``ellipsoid``: PROJ's
    inverse of EPSG GN 7-2 method 9602, refined to its forward conversion (``_geodetic``)."""
    return _geodetic(_check_xyz(xyz), *_ellipsoid_of_name(ellipsoid))


def local_axes(lat_deg, lon_deg) -> np.ndarray:
    """(n, 3, 3): rows east, north, up, the unit vectors of the local level frame at
    geodetic latitude φ and longitude λ in the geocentric frame (up is the ellipsoid's
    normal): e = (−sinλ, cosλ, 0), n = (−sinφ cosλ, −sinφ sinλ, cosφ),
    u = (cosφ cosλ, cosφ sinλ, sinφ) (EPSG GN 7-2, method 9836). A vector v of the
    geocentric frame has local components A v, A the returned matrix."""
    lat, lon = np.broadcast_arrays(np.atleast_1d(np.radians(np.asarray(lat_deg, float))),
                                   np.atleast_1d(np.radians(np.asarray(lon_deg, float))))
    sp, cp, sl, cl = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    zero = np.zeros_like(lat)
    return np.stack([np.stack([-sl, cl, zero], -1),
                     np.stack([-sp * cl, -sp * sl, cp], -1),
                     np.stack([cp * cl, cp * sl, sp], -1)], axis=-2)


# -- covariance -----------------------------------------------------------------------

def check_covariance(cov, n: int, what: str = "covariance") -> np.ndarray:
    """An (n, 3, 3) array of finite, symmetric, positive-definite matrices."""
    cov = np.asarray(cov, float)
    if cov.shape != (n, 3, 3):
        raise ValueError(f"{what} must be an ({n}, 3, 3) array, got shape {cov.shape}")
    bad = np.flatnonzero(~np.isfinite(cov).all(axis=(1, 2)))
    if len(bad):
        raise ValueError(f"{what} of point {bad[0]} is not finite")
    scale = np.abs(cov).max(axis=(1, 2))
    bad = np.flatnonzero(np.abs(cov - cov.transpose(0, 2, 1)).max(axis=(1, 2)) > 1e-9 * scale)
    if len(bad):
        raise ValueError(f"{what} of point {bad[0]} is not symmetric")
    bad = np.flatnonzero(np.linalg.eigvalsh(cov)[:, 0] <= 1e-15 * scale)
    if len(bad):
        raise ValueError(f"{what} of point {bad[0]} is not positive definite")
    return cov


def propagate(jacobian: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """J C Jᵀ for stacks of (n, 3, 3) matrices."""
    return np.einsum("nij,njk,nlk->nil", jacobian, cov, jacobian)


def propagate_inverse(jacobian: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """J⁻¹ C J⁻ᵀ for stacks of (n, 3, 3) matrices."""
    left = np.linalg.solve(jacobian, cov)
    return np.linalg.solve(jacobian, left.transpose(0, 2, 1)).transpose(0, 2, 1)


# -- the control frame ----------------------------------------------------------------

class ControlFrame:
    """The coordinate reference system of control and approximate coordinates, and its
    link to the geocentric frame of the same ellipsoid.

    ``crs``: ``"geodetic"`` (columns latitude°, longitude°, ellipsoidal height m on
    WGS 84; covariances in metres east, north, up), a geographic CRS PROJ knows (e.g.
    ``"EPSG:4979"``, ``"EPSG:4269"``: the same columns on its ellipsoid; a 2-D one takes
    the heights as ellipsoidal), or a projected CRS (e.g. ``"EPSG:32617"``: easting,
    northing in metres and ellipsoidal height in metres, whatever the CRS's own axis
    order; covariances in those metres). Refused (ValueError): unknown codes, geocentric,
    compound, vertical or engineering CRSs, axes other than degrees or metres towards
    east and north, geographic CRSs that give longitude first (OGC:CRS84), prime
    meridians other than Greenwich."""

    def __init__(self, crs: str):
        if not isinstance(crs, str) or not crs.strip():
            raise ValueError(f"crs must be 'geodetic' or a CRS PROJ knows (e.g. 'EPSG:32617'), got {crs!r}")
        self.name = crs
        self.crs = pyproj.CRS("EPSG:4979") if crs == GEODETIC else _parse_crs(crs)
        _check_kind(self.crs, crs)
        self.projected = bool(self.crs.is_projected)
        ell = self.crs.ellipsoid
        self.a, self.rf = float(ell.semi_major_metre), float(ell.inverse_flattening)
        self._to_geographic = (pyproj.Transformer.from_crs(self.crs.to_3d(), self.crs.geodetic_crs.to_3d(),
                                                           always_xy=True) if self.projected else None)

    def __repr__(self) -> str:
        return f"ControlFrame({self.name!r})"

    @property
    def columns(self) -> tuple[str, str, str]:
        """The names of the three coordinates."""
        return ("E_m", "N_m", "h_m") if self.projected else ("lat_deg", "lon_deg", "h_m")

    @property
    def covariance_axes(self) -> tuple[str, str, str]:
        """The axes of the covariances, in metres: the map's or the local level frame's."""
        return ("E", "N", "h") if self.projected else ("east", "north", "up")

    def outside(self, coords) -> np.ndarray:
        """(n,) bool: the rows of finite (n, 3) coordinates that are no point of this
        frame (a latitude beyond ±90°, map coordinates the projection cannot invert)."""
        c = np.asarray(coords, float)
        if not self.projected:
            return np.abs(c[:, 0]) > 90
        lon, lat, _ = self._to_geographic.transform(c[:, 0], c[:, 1], c[:, 2])
        return ~(np.isfinite(lon) & np.isfinite(lat))

    def geodetic(self, coords):
        """(lat_deg, lon_deg, h_m) of (n, 3) coordinates of this frame."""
        c = np.asarray(coords, float)
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError(f"coordinates must be an (n, 3) array, got shape {c.shape}")
        if not self.projected:
            return _check_geodetic(c[:, 0], c[:, 1], c[:, 2])
        bad = np.argwhere(~np.isfinite(c))
        if len(bad):
            raise ValueError(f"{self.columns[bad[0, 1]]} of point {bad[0, 0]} is not finite")
        lon, lat, h = self._to_geographic.transform(c[:, 0], c[:, 1], c[:, 2])
        bad = np.flatnonzero(~(np.isfinite(lon) & np.isfinite(lat)))
        if len(bad):
            raise ValueError(f"point {bad[0]} (E {c[bad[0], 0]:g}, N {c[bad[0], 1]:g}) lies outside where "
                             f"{self.name} can be inverted")
        return np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float)

    def coordinates(self, lat_deg, lon_deg, h_m) -> np.ndarray:
        """(n, 3) coordinates of this frame of geodetic latitude, longitude and height."""
        if not self.projected:
            return np.stack([lat_deg, lon_deg, h_m], axis=1)
        e, n, h = self._to_geographic.transform(lon_deg, lat_deg, h_m, direction="INVERSE")
        return np.stack([e, n, h], axis=1)

    def jacobian(self, coords) -> np.ndarray:
        """(n, 3, 3) ∂(X, Y, Z)/∂(the covariance axes): the columns east, north, up of
        the local level frame for geodetic coordinates; :func:`projected_jacobian` for
        map coordinates."""
        if self.projected:
            return projected_jacobian(self, np.asarray(coords, float))
        lat, lon, _ = self.geodetic(coords)
        return local_axes(lat, lon).transpose(0, 2, 1)

    def to_geocentric(self, coords, cov=None):
        """(xyz (n, 3), cov_xyz (n, 3, 3) or None) of coordinates of this frame and their
        covariance (in the metres of ``covariance_axes``): C_xyz = J C Jᵀ."""
        lat, lon, h = self.geodetic(coords)
        xyz = _geocentric(lat, lon, h, self.a, self.rf)
        if cov is None:
            return xyz, None
        cov = check_covariance(cov, len(xyz))
        return xyz, propagate(self.jacobian(coords), cov)

    def from_geocentric(self, xyz, cov_xyz=None):
        """(coords (n, 3), cov (n, 3, 3) or None) of geocentric coordinates and their
        covariance: C = J⁻¹ C_xyz J⁻ᵀ, J at the returned coordinates."""
        xyz = _check_xyz(xyz)
        coords = self.coordinates(*_geodetic(xyz, self.a, self.rf))
        if cov_xyz is None:
            return coords, None
        cov_xyz = check_covariance(cov_xyz, len(xyz), "geocentric covariance")
        return coords, propagate_inverse(self.jacobian(coords), cov_xyz)


def projected_jacobian(frame: ControlFrame, coords: np.ndarray, step_m: float = JACOBIAN_STEP_M) -> np.ndarray:
    """(n, 3, 3) ∂(X, Y, Z)/∂(E, N, h) of map coordinates: central differences of PROJ's
    inverse projection and geocentric conversion at ±``step_m`` in E and N, and the
    ellipsoid's normal (exact) for h.

    Central differences rather than ``Proj.get_factors``: they take whatever PROJ does
    for the CRS (axis order, false origins, any projection), and their error is bounded:
    truncation step²/6 |∂³X| ≈ step²/(6 R²) ≈ 1.6e-12 and rounding ≈ 1e-9 m / (2 step)
    ≈ 2.5e-11 of the scale at 20 m (tests/test_geocentric.py compares with
    get_factors' scale and meridian convergence)."""
    n = len(coords)
    offsets = step_m * np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
    shifted = np.concatenate([coords + d for d in offsets])   # four copies, not a loop over points
    xyz = frame.to_geocentric(shifted)[0].reshape(4, n, 3)
    lat, lon, _ = frame.geodetic(coords)
    return np.stack([(xyz[0] - xyz[1]) / (2 * step_m), (xyz[2] - xyz[3]) / (2 * step_m),
                     local_axes(lat, lon)[:, 2]], axis=2)


def _parse_crs(text: str) -> pyproj.CRS:
    try:
        return pyproj.CRS.from_user_input(text)
    except CRSError:
        raise ValueError(f"crs {text!r}: not a coordinate reference system PROJ knows "
                         f"(give 'geodetic' or e.g. 'EPSG:32617')") from None


def _check_kind(crs: pyproj.CRS, text: str) -> None:
    """Geographic or projected, on Greenwich, in degrees or metres east and north."""
    if crs.is_compound or crs.is_geocentric or not (crs.is_geographic or crs.is_projected):
        raise ValueError(f"crs {text!r} is a {crs.type_name}: give 'geodetic', a geographic or a projected CRS "
                         f"(heights are ellipsoidal)")
    if crs.prime_meridian is None or crs.prime_meridian.longitude != 0:
        raise ValueError(f"crs {text!r}: prime meridian {crs.prime_meridian.name}, not Greenwich")
    axes = crs.axis_info[:2]
    if crs.is_geographic:
        if any(a.unit_name not in _DEGREE_UNITS for a in axes):
            raise ValueError(f"crs {text!r}: angles in {axes[0].unit_name}, not degrees")
        if axes[0].direction == "east":
            raise ValueError(f"crs {text!r} gives longitude first; the columns of a geographic CRS are read "
                             f"latitude first: give 'geodetic' or a latitude-first CRS such as 'EPSG:4326'")
        return
    if any(a.unit_name != "metre" for a in axes):
        raise ValueError(f"crs {text!r}: coordinates in {axes[0].unit_name}, not metres")
    if sorted(a.direction for a in axes) != ["east", "north"]:
        raise ValueError(f"crs {text!r}: axes towards {', '.join(a.direction for a in axes)}, "
                         f"not east and north")
    base = crs.geodetic_crs.axis_info[0]
    if base.unit_name not in _DEGREE_UNITS:
        raise ValueError(f"crs {text!r}: its geographic CRS is in {base.unit_name}, not degrees")
