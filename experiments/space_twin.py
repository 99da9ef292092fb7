"""A simulated stereo model photographed from orbit: the twin of Ali & Brandenberger's
(1981) Skylab S-190A model of the Windsor area (docs/space.md).

Two near-vertical photographs from a circular orbit at ``orbit_height_m`` over the
ellipsoid, ``overlap`` apart along a ground track of azimuth ``heading_deg`` through the
model's centre; ground points in the stereo overlap on gently rolling terrain, the
control among them chosen spread out (farthest-point order from a corner). The geometry
is built on the WGS 84 ellipsoid with PROJ (pyproj) directly, apart from kembla's own
geocentric module, so that the truth does not share its code: points and stations are
placed in geodetic coordinates and taken to earth-centred coordinates, every camera
looks along the ellipsoid normal at its nadir (turned by its seeded attitude error),
and with ``refraction`` the rays are bent by the standard atmosphere below 20 km. The
map coordinates of every point (``map_crs``, ellipsoidal heights) are what control is
read from: with the map's own error, then rounded to a grid (:func:`rounded_control`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kembla.adjust.aerial import image_refinement as refinement
from kembla.adjust.camera import Camera
from kembla.adjust.errors import AdjustmentError, InputError
from kembla.adjust.rotation import rotation_from_vector

PIXEL_MM = 0.001            # the comparator's least count: the unit of the observations handed to the bundle
ATMOSPHERE_TOP_M = 20_000.0  # the standard atmosphere of the refraction (image_refinement) ends here


@dataclass
class SpaceSpec:
    """What a space study file's ``[space]`` and ``[camera]`` say (experiments/space_schema.py)."""
    name: str = "space"
    seed: int = 1
    centre_deg: tuple = (42.25, -82.95)
    heading_deg: float = 55.0
    orbit_height_m: float = 435_000.0
    overlap: float = 0.6
    ground_height_m: float = 150.0
    relief_m: float = 60.0
    points: int = 76
    control: int = 28
    tilt_sigma_deg: float = 0.5
    map_crs: str = "EPSG:32617"
    map_sigma_m: tuple = (5.0, 5.0, 3.0)
    refraction: bool = False
    c_mm: float = 152.0
    format_mm: float = 57.0
    sigma_um: float = 15.0

    @property
    def scale_number(self) -> float:
        return (self.orbit_height_m - self.ground_height_m) / (self.c_mm / 1000.0)

    @property
    def footprint_m(self) -> float:
        """The side of a photograph's footprint on the ground."""
        return self.format_mm / 1000.0 * self.scale_number

    @property
    def base_m(self) -> float:
        return (1.0 - self.overlap) * self.footprint_m


@dataclass
class SpaceTwin:
    spec: SpaceSpec
    camera: Camera
    image_ids: list
    X0: np.ndarray          # (2, 3) projection centres, earth-centred (WGS 84), m
    R: np.ndarray           # (2, 3, 3) R_cam_world
    point_ids: np.ndarray
    xyz: np.ndarray         # (n, 3) earth-centred
    geodetic: np.ndarray    # (n, 3) latitude, longitude (degrees), ellipsoidal height (m)
    map_xyz: np.ndarray     # (n, 3) easting, northing in map_crs, ellipsoidal height
    is_control: np.ndarray  # (n,) bool
    pairs_image: np.ndarray
    pairs_point: np.ndarray
    exact_mm: np.ndarray    # (m, 2) noiseless measured image coordinates

    @property
    def refraction_constant(self) -> float:
        """K of the simulated atmosphere (0 without refraction)."""
        return exoatmospheric_refraction_constant(self.spec) if self.spec.refraction else 0.0


def check_crs(source: str, crs: str, centre_deg) -> None:
    """A map CRS that kembla's control frame accepts (``adjust.geocentric.ControlFrame``),
    projected (easting, northing in metres), whose area of use holds the model's centre."""
    from kembla.adjust.geocentric import ControlFrame
    field = "[space] field 'map_crs'"
    try:
        frame = ControlFrame(crs)
    except ValueError as e:
        raise InputError(f"{source}: {field}: {e}") from None
    if not frame.projected:
        raise InputError(f"{source}: {field}: '{crs}' is not a projected CRS (easting, northing)")
    area = frame.crs.area_of_use
    lat, lon = centre_deg
    if area is not None and not (area.south <= lat <= area.north and _within_longitudes(lon, area.west, area.east)):
        raise InputError(f"{source}: {field}: the model's centre ({lat:g}, {lon:g}) lies outside the area of use "
                         f"of '{crs}' (latitude {area.south:g} … {area.north:g}, longitude {area.west:g} … "
                         f"{area.east:g})")


def _within_longitudes(lon: float, west: float, east: float) -> bool:
    """Whether ``lon`` lies in the range from ``west`` eastwards to ``east`` (which may
    cross the antimeridian)."""
    span = (east - west) % 360.0 or 360.0
    return (lon - west) % 360.0 <= span + 1e-9


def _transformers(spec: SpaceSpec):
    import pyproj
    lat0, lon0 = spec.centre_deg
    local = pyproj.CRS.from_proj4(f"+proj=aeqd +lat_0={lat0} +lon_0={lon0} +ellps=WGS84 +units=m")
    lonlat = pyproj.CRS.from_epsg(4326)
    to_lonlat = pyproj.Transformer.from_crs(local, lonlat, always_xy=True)
    to_map = pyproj.Transformer.from_crs(lonlat, pyproj.CRS.from_user_input(spec.map_crs), always_xy=True)
    to_ecef = pyproj.Transformer.from_crs(pyproj.CRS.from_epsg(4979), pyproj.CRS.from_epsg(4978), always_xy=True)
    return to_lonlat, to_map, to_ecef


def _track_axes(spec: SpaceSpec):
    """Unit vectors (east, north) along the track and to its left, at the centre."""
    a = np.radians(spec.heading_deg)
    along = np.array([np.sin(a), np.cos(a)])
    return along, np.array([-along[1], along[0]])


def east_north_up(lat_deg, lon_deg) -> np.ndarray:
    """(n, 3, 3) rows east, north, up (the ellipsoid normal) in earth-centred axes."""
    la, lo = np.radians(lat_deg), np.radians(lon_deg)
    e = np.stack([-np.sin(lo), np.cos(lo), np.zeros_like(lo)], axis=-1)
    n = np.stack([-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)], axis=-1)
    u = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], axis=-1)
    return np.stack([e, n, u], axis=-2)


def stations(spec: SpaceSpec, rng, to_lonlat, to_ecef):
    """Projection centres and true attitudes of the two photographs."""
    import pyproj
    along, _ = _track_axes(spec)
    s = np.array([-0.5, 0.5]) * spec.base_m
    lon, lat = to_lonlat.transform(s * along[0], s * along[1])
    X0 = np.column_stack(to_ecef.transform(lon, lat, np.full(2, spec.orbit_height_m)))
    fwd, back, _ = pyproj.Geod(ellps="WGS84").inv(lon[0], lat[0], lon[1], lat[1])
    azimuth = np.radians([fwd, back + 180.0])
    enu = east_north_up(lat, lon)
    x = np.sin(azimuth)[:, None] * enu[:, 0] + np.cos(azimuth)[:, None] * enu[:, 1]
    z = enu[:, 2]
    nominal = np.stack([x, np.cross(z, x), z], axis=1)      # camera x along the track, looking down
    turn = rotation_from_vector(rng.normal(0.0, np.radians(spec.tilt_sigma_deg), (2, 3)))
    return X0, turn @ nominal


def spread_order(xy: np.ndarray) -> np.ndarray:
    """The points in farthest-point order, starting from the one nearest the first corner."""
    start = int(np.argmin(np.linalg.norm(xy - xy.min(axis=0), axis=1)))
    order, d = [start], np.linalg.norm(xy - xy[start], axis=1)
    for _ in range(len(xy) - 1):
        k = int(np.argmax(d))
        order.append(k)
        d = np.minimum(d, np.linalg.norm(xy - xy[k], axis=1))
    return np.array(order)


def ground_points(spec: SpaceSpec, rng, to_lonlat):
    """Geodetic coordinates of the model's points (control first) and the control mask."""
    along, left = _track_axes(spec)
    half_along = 0.5 * (spec.footprint_m - spec.base_m) * 0.85
    half_across = 0.5 * spec.footprint_m * 0.85
    a = rng.uniform(-half_along, half_along, spec.points)
    c = rng.uniform(-half_across, half_across, spec.points)
    order = spread_order(np.column_stack([a, c]))
    a, c = a[order], c[order]
    e, n = a * along[0] + c * left[0], a * along[1] + c * left[1]
    lon, lat = to_lonlat.transform(e, n)
    waves = rng.uniform(0, 2 * np.pi, 2)
    wavelength = 0.6 * spec.footprint_m
    h = spec.ground_height_m + 0.5 * spec.relief_m * np.sin(2 * np.pi * e / wavelength + waves[0]) \
        * np.cos(2 * np.pi * n / wavelength + waves[1])
    return np.column_stack([lat, lon, h]), np.arange(spec.points) < spec.control


def exoatmospheric_refraction_constant(spec: SpaceSpec) -> float:
    """K (radians) of a vertical photograph from above the atmosphere: the mean of
    n − 1 along the ray, ∫_h^top (n − 1) dz / (H − h), with the ICAO standard atmosphere
    up to 20 km (``image_refinement.standard_atmosphere_refraction_constant``, whose
    K(top, h) = mean(n − 1) − (n(top) − 1)) and none above it (5 % of the air's column)."""
    h, top = spec.ground_height_m, ATMOSPHERE_TOP_M
    n_top = refinement.SEA_LEVEL_REFRACTIVITY * refinement.standard_atmosphere_density_ratio(top)
    column = (refinement.standard_atmosphere_refraction_constant(top, h) + n_top) * (top - h)
    return float(column / (spec.orbit_height_m - h))


def camera(spec: SpaceSpec) -> Camera:
    n = int(round(spec.format_mm / PIXEL_MM))
    return Camera(c=spec.c_mm, width_px=n, height_px=n, pixel_pitch_mm=(PIXEL_MM, PIXEL_MM), id="S190A")


def build_twin(spec: SpaceSpec) -> SpaceTwin:
    """The model's geometry and its noiseless photographs (module doc)."""
    rng = np.random.default_rng(spec.seed)
    to_lonlat, to_map, to_ecef = _transformers(spec)
    X0, R = stations(spec, rng, to_lonlat, to_ecef)
    geodetic, is_control = ground_points(spec, rng, to_lonlat)
    xyz = np.column_stack(to_ecef.transform(geodetic[:, 1], geodetic[:, 0], geodetic[:, 2]))
    E, N = to_map.transform(geodetic[:, 1], geodetic[:, 0])
    u = np.einsum("iab,ipb->ipa", R, xyz[None] - X0[:, None])
    x = -spec.c_mm * u[..., :2] / u[..., 2:]
    outside = ~np.all(np.abs(x) < 0.5 * spec.format_mm, axis=2).all(axis=0)
    if outside.any():
        raise AdjustmentError(f"{int(outside.sum())} of the model's points fall outside a photograph: "
                              "tilt_sigma_deg is too large for the overlap")
    img, pt = np.meshgrid(np.arange(2), np.arange(spec.points), indexing="ij")
    img, pt = img.ravel(), pt.ravel()
    xy = x[img, pt]
    twin = SpaceTwin(spec, camera(spec), ["1", "2"], X0, R, np.array([f"{'C' if c else 'P'}{k + 1}" for k, c in
                                                                      enumerate(is_control)], object),
                     xyz, geodetic, np.column_stack([E, N, geodetic[:, 2]]), is_control, img, pt, xy)
    if spec.refraction:
        xy = np.column_stack(refinement.refracted_image_points(xy[:, 0], xy[:, 1], spec.c_mm,
                                                               twin.refraction_constant))
    mx, my = twin.camera.measured_from_ideal(xy[:, 0], xy[:, 1])
    twin.exact_mm = np.column_stack([mx, my])
    return twin


def observe(twin: SpaceTwin, rng: np.random.Generator) -> np.ndarray:
    """One set of measured image coordinates (mm): the exact ones plus image noise."""
    return twin.exact_mm + rng.normal(0.0, twin.spec.sigma_um / 1000.0, twin.exact_mm.shape)


def map_coordinates(twin: SpaceTwin, rng: np.random.Generator) -> np.ndarray:
    """The control points' coordinates as a map gives them: the truth plus the map's error."""
    k = twin.is_control
    return twin.map_xyz[k] + rng.normal(0.0, 1.0, (int(k.sum()), 3)) * np.asarray(twin.spec.map_sigma_m)


def rounded_control(map_xyz: np.ndarray, step_m: float, rng: np.random.Generator) -> np.ndarray:
    """Map coordinates rounded to the nearest node of a grid of ``step_m`` whose origin
    is drawn uniformly within one cell (the rounding error of each coordinate is then
    uniform on ±step/2, Ali & Brandenberger's Table 1); unchanged for a step of 0."""
    if step_m <= 0:
        return map_xyz.copy()
    origin = rng.uniform(0.0, step_m, 3)
    return step_m * np.round((map_xyz - origin) / step_m) + origin


def tracked_exterior(twin: SpaceTwin, position_sigma_m: float, attitude_sigma_deg: float,
                     rng: np.random.Generator):
    """The orbit's observations: projection centres and attitudes with their errors drawn."""
    X0 = twin.X0 + rng.normal(0.0, position_sigma_m, twin.X0.shape)
    R = rotation_from_vector(rng.normal(0.0, np.radians(attitude_sigma_deg), (2, 3))) @ twin.R
    return X0, R
