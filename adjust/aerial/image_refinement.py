"""Image refinement of vertical aerial photographs: atmospheric refraction and earth
curvature (Faig 1976 ch. 1.5 and §7.2), each switchable, each with its forward effect so
that a simulation can impose it and the correction can be shown to remove it.

Both are radial displacements about the nadir point of a *vertical* photograph, which is
taken to be the principal point: image coordinates here are reduced coordinates x̄, ȳ in
mm (docs/conventions.md), already corrected for lens distortion. Tilt is neglected: for a
tilted photograph the displacements are radial about the nadir point, not the principal
point, and their size depends on the ray's angle to the vertical, not to the camera axis.

**Atmospheric refraction.** A ray from the ground to the camera bends in the layered
atmosphere, so the image is displaced *outward* (away from the nadir point) by

    Δr = K (r + r³/c²)

with K (radians) the refraction angle per unit tan α of the ray's nadir angle α: δα = K tan α,
and c sec²α dα = (1 + r²/c²) dα the image's radial change per angle. K is Bertram's (1969)
fit to a model atmosphere, in the form the ASPRS *Manual of Photogrammetry* (4th ed., 1980)
and Wolf & DeWitt, *Elements of Photogrammetry* (ch. 4) give, H the flying height and h the
ground height above sea level in km:

    K = [2410 H / (H² − 6H + 250) − 2410 h / (h² − 6h + 250) · h / H] × 10⁻⁶

(the books were not at hand: the form was taken from independent implementations of it
and checked against a ray integration through the ICAO standard atmosphere, which it
matches to 0.5 % for cameras at 15-20 km over sea-level ground, but gives 13-25 % too
little for cameras at 0.5-3 km over sea-level ground and 18-44 % too much over ground 1-2 km
high; tests/test_image_refinement.py, docs/image-refinement.md).
:func:`standard_atmosphere_refraction_constant` gives K of that integration, the physical
value for a simulation's truth:

    K = 1/(H − h) ∫_h^H (n(z) − n(H)) dz

(Snell's law in horizontal layers to first order in n − 1: the ray leaves the ground at
a nadir angle smaller than the one the camera sees, by K tan α).

**Earth curvature.** Only where the object frame is a map projection with heights (Faig:
"non existent if geocentric coordinates are used"): a point at map height Z lies below the
plane Z by about s²/2R at distance s from the nadir point, so its image lies *inward*
(toward the nadir point) of where a flat-earth projection puts it by

    Δr = H' r³ / (2 R c²)

H' the flying height above the ground, R the earth's radius: the image of s²/2R of drop
seen from H' at the nadir angle α is c (s²/2R) tan α / H' = H' r³ / (2 R c²) with
s = r H'/c. The neglected relative terms are of order H'/R and s²/(2RH'), both below
10⁻³ for aerial photography (tested against the exact projection of the curved earth).
"""

from __future__ import annotations

import numpy as np

from kembla.adjust.errors import InputError

EARTH_RADIUS_M = 6371000.0           # mean radius of the earth (sphere of equal volume, rounded)
SEA_LEVEL_REFRACTIVITY = 2.78e-4     # n − 1 of dry air at 15 °C, 101.325 kPa, 550 nm (Edlén 1966)
# ICAO standard atmosphere (ISO 2533): 288.15 K at sea level, −6.5 K/km to 11 km, then
# 216.65 K isothermal to 20 km; density ρ/ρ0 = (T/T0)^(g/(R·L) − 1) below 11 km.
_ISA_T0_K, _ISA_LAPSE_K_PER_M, _ISA_TROPOPAUSE_M, _ISA_TOP_M = 288.15, 0.0065, 11000.0, 20000.0
_ISA_G_OVER_R = 9.80665 / 287.05287  # g / R_air, K per metre
_QUADRATURE_NODES, _QUADRATURE_WEIGHTS = np.polynomial.legendre.leggauss(24)
_FIXED_POINT_TOLERANCE_MM = 1e-13    # the inverse of a forward effect stops below this change
_FIXED_POINT_ITERATIONS = 30


def _positive(name: str, value) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(array)) or np.any(array <= 0):
        raise InputError(f"{name} must be a finite number > 0, got {value!r}")
    return array


def _image_points(x, y) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise InputError("image coordinates must be finite")
    try:
        return np.broadcast_arrays(x, y)
    except ValueError:
        raise InputError(f"image coordinates x {x.shape} and y {y.shape} do not have the same shape") from None


def _scalar_if_0d(value: np.ndarray):
    return float(value) if np.ndim(value) == 0 else value


def _heights(flying_height_m, ground_height_m):
    """Flying and ground heights as arrays, finite and the camera above the ground."""
    flying = np.asarray(flying_height_m, dtype=float)
    ground = np.asarray(ground_height_m, dtype=float)
    if not (np.all(np.isfinite(flying)) and np.all(np.isfinite(ground))):
        raise InputError("flying and ground heights must be finite")
    if np.any(flying <= ground):
        raise InputError("the flying height must be above the ground height")
    return flying, ground


def refraction_constant(flying_height_m, ground_height_m):
    """The refraction constant K (radians) of a vertical aerial photograph.

    Bertram's (1969) model atmosphere in the form of the ASPRS Manual of Photogrammetry
    (4th ed., 1980) and Wolf & DeWitt, Elements of Photogrammetry (ch. 4):

        K = [2410 H/(H² − 6H + 250) − 2410 h/(h² − 6h + 250) · h/H] × 10⁻⁶,

    with H and h in km above sea level. A fit: against the ICAO standard atmosphere
    (:func:`standard_atmosphere_refraction_constant`) it is within 0.5 % for cameras at
    15-20 km over sea-level ground, 13-25 % small for cameras at 0.5-3 km over sea-level
    ground, and 18-44 % large over ground 1-2 km high (docs/image-refinement.md).
    The refraction angle of a ray at nadir angle α is K tan α. Vectorised: the heights
    broadcast against each other.

    Parameters
    ----------
    flying_height_m, ground_height_m : float or array
        The projection centre's and the ground's heights above sea level, in metres.

    Returns
    -------
    float or ndarray
        K in radians (about 5 × 10⁻⁵ for a camera 4 km above ground at 1 km).
    """
    flying, ground = _heights(flying_height_m, ground_height_m)
    if np.any(flying <= 0):
        raise InputError("the flying height must be above sea level (the model is in heights above sea level)")
    H, h = flying / 1000.0, ground / 1000.0
    k_microrad = 2410.0 * H / (H * H - 6.0 * H + 250.0) - 2410.0 * h / (h * h - 6.0 * h + 250.0) * h / H
    return _scalar_if_0d(k_microrad * 1e-6)


def standard_atmosphere_density_ratio(height_m):
    """ρ/ρ0 of the ICAO standard atmosphere (ISO 2533) at heights up to 20 km above sea level."""
    z = np.asarray(height_m, dtype=float)
    exponent = _ISA_G_OVER_R / _ISA_LAPSE_K_PER_M - 1.0
    temperature_ratio = (_ISA_T0_K - _ISA_LAPSE_K_PER_M * np.minimum(z, _ISA_TROPOPAUSE_M)) / _ISA_T0_K
    tropopause_temperature = _ISA_T0_K - _ISA_LAPSE_K_PER_M * _ISA_TROPOPAUSE_M
    above = np.maximum(z - _ISA_TROPOPAUSE_M, 0.0)
    return temperature_ratio ** exponent * np.exp(-_ISA_G_OVER_R * above / tropopause_temperature)


def _integrated_refractivity(lower_m, upper_m, refractivity):
    """∫ (n − 1) dz over [lower, upper] (broadcast arrays, lower ≤ upper), by Gauss-Legendre
    on each side of the tropopause, where the density's derivative has its kink."""
    total = np.zeros(np.broadcast(lower_m, upper_m).shape)
    for a, b in ((lower_m, np.minimum(upper_m, _ISA_TROPOPAUSE_M)), (np.maximum(lower_m, _ISA_TROPOPAUSE_M), upper_m)):
        half = np.maximum(b - a, 0.0)[..., None] / 2.0
        nodes = np.asarray(a, dtype=float)[..., None] + half * (1.0 + _QUADRATURE_NODES)
        total += np.sum(half * _QUADRATURE_WEIGHTS * standard_atmosphere_density_ratio(nodes), axis=-1)
    return refractivity * total


def standard_atmosphere_refraction_constant(flying_height_m, ground_height_m,
                                            sea_level_refractivity=SEA_LEVEL_REFRACTIVITY):
    """K (radians) of a vertical photograph through the ICAO standard atmosphere.

    K = 1/(H − h) ∫_h^H (n(z) − n(H)) dz, with n − 1 proportional to the density
    (Gladstone-Dale) of the ICAO standard atmosphere (ISO 2533) and ``sea_level_refractivity``
    its value at sea level: Snell's law in horizontal layers to first order in n − 1 (the
    layers' curvature neglected, a relative 10⁻³). The physical counterpart of
    :func:`refraction_constant`, for a simulation's truth; heights up to 20 km.

    Parameters
    ----------
    flying_height_m, ground_height_m : float or array
        Heights above sea level in metres (broadcast against each other).
    sea_level_refractivity : float
        n − 1 at sea level (2.78 × 10⁻⁴: dry air, 15 °C, 101.325 kPa, 550 nm).
    """
    flying, ground = _heights(flying_height_m, ground_height_m)
    if np.any(flying > _ISA_TOP_M) or np.any(ground < -1000.0):
        raise InputError("the standard atmosphere is modelled from 1 km below sea level to 20 km above it")
    n_minus_1_at_camera = sea_level_refractivity * standard_atmosphere_density_ratio(flying)
    mean = _integrated_refractivity(ground, flying, sea_level_refractivity) / (flying - ground)
    return _scalar_if_0d(mean - n_minus_1_at_camera)


def refraction_displacement(x, y, c, K):
    """The image displacement (dx, dy) in mm caused by atmospheric refraction.

    Radial, *outward* from the nadir point of a vertical photograph:
    Δr = K (r + r³/c²) (the module's first equation), i.e. (dx, dy) = K (1 + r²/c²) (x, y).

    Parameters
    ----------
    x, y : array_like
        Reduced image coordinates in mm (any matching shapes).
    c : float
        Principal distance in mm.
    K : float
        Refraction constant in radians (:func:`refraction_constant`).
    """
    x, y = _image_points(x, y)
    c = _positive("principal distance c", c)
    scale = np.asarray(K, dtype=float) * (1.0 + (x * x + y * y) / (c * c))
    return scale * x, scale * y


def earth_curvature_displacement(x, y, c, height_above_ground_m, radius_m=EARTH_RADIUS_M):
    """The image displacement (dx, dy) in mm caused by earth curvature, in a map frame.

    Radial, *inward* toward the nadir point: Δr = H' r³ / (2 R c²) (the module's second
    equation), i.e. (dx, dy) = −H' r² / (2 R c²) (x, y): the difference between the image of a
    point on the curved earth and the image of its map coordinates (east, north, height)
    taken as a flat frame. Zero in geocentric or local cartesian frames (Faig 1976 §7.2).

    Parameters
    ----------
    x, y : array_like
        Reduced image coordinates in mm.
    c : float
        Principal distance in mm.
    height_above_ground_m : float
        H', the flying height above the ground, in metres.
    radius_m : float
        The earth's radius R in metres.
    """
    x, y = _image_points(x, y)
    c = _positive("principal distance c", c)
    height = _positive("height above ground", height_above_ground_m)
    radius = _positive("earth radius", radius_m)
    scale = -height * (x * x + y * y) / (2.0 * radius * c * c)
    return scale * x, scale * y


def refracted_image_points(x, y, c, K):
    """The forward effect of refraction for a simulation: (x, y) + the displacement.

    ``x, y`` are the images of straight rays (a pinhole projection); the result is where the
    refracted rays image, x + Δx(x, y) with Δ from :func:`refraction_displacement`.
    :func:`refine_image_points` inverts it to below 10⁻¹² mm by iteration.
    """
    dx, dy = refraction_displacement(x, y, c, K)
    x, y = _image_points(x, y)
    return x + dx, y + dy


def curved_earth_image_points(x, y, c, height_above_ground_m, radius_m=EARTH_RADIUS_M):
    """The first-order forward effect of earth curvature: (x, y) + the displacement.

    ``x, y`` are the flat-frame images of map coordinates; the result approximates the
    images of the physical points (the exact ones come from projecting
    :func:`curved_earth_coordinates`). :func:`refine_image_points` inverts this map exactly.
    """
    dx, dy = earth_curvature_displacement(x, y, c, height_above_ground_m, radius_m)
    x, y = _image_points(x, y)
    return x + dx, y + dy


def _undo(forward, x_obs, y_obs):
    """Solve forward(x, y) = (x_obs, y_obs) for a small radial effect by fixed-point iteration
    x ← x_obs − Δ(x): it contracts by about |dΔ/dr| (below 10⁻³ for these effects)."""
    x, y = x_obs.copy(), y_obs.copy()
    for _ in range(_FIXED_POINT_ITERATIONS):
        x_fwd, y_fwd = forward(x, y)
        x_new, y_new = x - (x_fwd - x_obs), y - (y_fwd - y_obs)
        change = max(np.max(np.abs(x_new - x), initial=0.0), np.max(np.abs(y_new - y), initial=0.0))
        x, y = x_new, y_new
        if change < _FIXED_POINT_TOLERANCE_MM:
            return x, y
    raise InputError("the refinement did not converge: the displacements are too large for a vertical photograph")


def refine_image_points(x, y, c, flying_height_m, ground_height_m, refraction=True, earth_curvature=True,
                        radius_m=EARTH_RADIUS_M):
    """Refined image coordinates: atmospheric refraction and earth curvature removed.

    The observed point is modelled as the flat-frame image, displaced by earth curvature
    (:func:`curved_earth_image_points`, inward), then by refraction
    (:func:`refracted_image_points`, outward). Refinement undoes them in reverse order, each
    by fixed-point iteration to below 10⁻¹² mm, so it inverts that model exactly; the
    model itself is first order (neglected relative terms of order K and H'/R).

    Assumes a vertical photograph: the displacements are radial about the principal point,
    taken as the nadir point (tilt neglected), and ``x, y`` are reduced coordinates in mm,
    already corrected for lens distortion. Use ``earth_curvature=True`` only when the object
    frame is a map projection with heights; in geocentric or local cartesian frames there
    is no earth-curvature displacement (Faig 1976 §7.2).

    Parameters
    ----------
    x, y : array_like
        Reduced image coordinates in mm.
    c : float
        Principal distance in mm.
    flying_height_m, ground_height_m : float
        The projection centre's and the (mean) ground's heights above sea level, in m.
    refraction, earth_curvature : bool
        Which effects to remove.
    radius_m : float
        The earth's radius in metres.

    Returns
    -------
    (ndarray, ndarray)
        The refined coordinates, the shape of ``x, y`` broadcast together.
    """
    x, y = _image_points(x, y)
    _positive("principal distance c", c)
    if np.ndim(flying_height_m) or np.ndim(ground_height_m):
        raise InputError("refine_image_points takes one flying height and one ground height (one photograph)")
    K = refraction_constant(flying_height_m, ground_height_m)
    height_above_ground = float(flying_height_m) - float(ground_height_m)
    if refraction:
        x, y = _undo(lambda u, v: refracted_image_points(u, v, c, K), x, y)
    if earth_curvature:
        x, y = _undo(lambda u, v: curved_earth_image_points(u, v, c, height_above_ground, radius_m), x, y)
    return x, y


def curved_earth_coordinates(east_north_height, centre_en, radius_m=EARTH_RADIUS_M) -> np.ndarray:
    """The physical positions of points given in a map projection with heights.

    The earth is a sphere of radius R; the map is the azimuthal equidistant projection
    about ``centre_en``: a point at map distance s from the centre along azimuth (ê, n̂)
    lies at the angle t = s/R from the centre, at horizontal distance (R + h) sin t along
    that azimuth and at (R + h) cos t − R above the tangent plane.

    Parameters
    ----------
    east_north_height : (n, 3) array
        Map coordinates east, north and height above the sphere, in metres.
    centre_en : (2,) array
        The map coordinates of the tangent point.
    radius_m : float
        The sphere's radius R in metres.

    Returns
    -------
    (n, 3) ndarray
        Cartesian coordinates in the frame tangent at the centre: x east, y north, z up,
        origin on the sphere (height 0) below the centre.
    """
    points = np.asarray(east_north_height, dtype=float)
    centre = np.asarray(centre_en, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"map coordinates must be an (n, 3) array of east, north, height; got shape {points.shape}")
    if centre.shape != (2,):
        raise InputError(f"the centre must be (east, north); got shape {centre.shape}")
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(centre))):
        raise InputError("map coordinates must be finite")
    radius = float(_positive("earth radius", radius_m))
    d_east, d_north = points[:, 0] - centre[0], points[:, 1] - centre[1]
    angle = np.hypot(d_east, d_north) / radius
    distance_from_centre_of_earth = radius + points[:, 2]
    # (R + h) sin t along the azimuth d/s, with sin(t)/s = sinc(t)/R, finite at s = 0
    horizontal_per_map_metre = distance_from_centre_of_earth * np.sinc(angle / np.pi) / radius
    return np.column_stack([d_east * horizontal_per_map_metre, d_north * horizontal_per_map_metre,
                            distance_from_centre_of_earth * np.cos(angle) - radius])
