"""The schema of a space-photography study file (docs/space.md): a simulated stereo
model photographed from orbit, its camera, the orbit's observations, the tests (control
rounded to a grid, the first or second bundle method of Ali & Brandenberger 1981) and
the published figures to print beside kembla's."""

from __future__ import annotations

from pydantic import Field

from kembla.adjust.errors import InputError

from .block_schema import three_metres
from kembla.adjust.schema import (Bool, Count, NonNegative, Positive, Table, Text, choice, number, problem, validate,
                                  value_type, whole)

METHODS = ("first", "second")
ORBITS = ("tracking", "first-method")


def _latitude_longitude(v):
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        for x in v) and abs(v[0]) <= 80 and abs(v[1]) <= 180):
        raise problem("must be [latitude, longitude] in degrees, |latitude| <= 80", v)
    return [float(x) for x in v]


Three = value_type(list, three_metres, "[X, Y, Z] in m")
LatitudeLongitude = value_type(list, _latitude_longitude, "[latitude, longitude]")


class SpaceTable(Table):
    name: Text = Field("space", description="the study's name")
    seed: Count = Field(1, description="every random draw comes from it")
    centre_deg: LatitudeLongitude = Field(
        [42.25, -82.95], description="the model's centre, geodetic latitude and longitude, degrees")
    heading_deg: number(-360, 360) = Field(55.0, description="azimuth of the ground track, degrees from north")
    orbit_height_m: number(50_000, 2_000_000) = Field(435_000.0, description="the stations' ellipsoidal height, m")
    overlap: number(0.2, 0.9) = Field(0.6, description="forward overlap of the two photographs")
    ground_height_m: number(-500, 8000, lo_open=False) = Field(150.0, description="mean ellipsoidal height of the ground, m")
    relief_m: NonNegative = Field(60.0, description="peak-to-peak relief of the terrain, m")
    points: whole(8, most=5000) = Field(76, description="ground points measured in both photographs")
    control: whole(4, most=5000) = Field(28, description="of them control points (spread over the model)")
    tilt_sigma_deg: number(0, 10, lo_open=False) = Field(0.5, description="scatter of the attitudes about nadir, degrees")
    map_crs: Text = Field("EPSG:32617", description="the map projection the control is read in (with ellipsoidal heights)")
    map_sigma_m: Three = Field([5.0, 5.0, 3.0], description="the map's own error (easting, northing, height), m")
    draws: Count = Field(0, description="further photographings (image noise, map errors and rounding grids drawn "
                         "anew) for each test's distribution; --draws overrides")
    refraction: Bool = Field(False, description="the rays are bent by the atmosphere and the images refined for it")


class CameraTable(Table):
    c_mm: Positive = Field(152.0, description="principal distance, mm")
    format_mm: Positive = Field(57.0, description="side of the square format, mm")
    sigma_um: Positive = Field(15.0, description="image noise per coordinate, micrometres")


class OrbitTable(Table):
    position_sigma_m: Positive = Field(100.0, description="sigma of each coordinate of a tracked projection centre, m")
    attitude_sigma_deg: Positive = Field(0.01, description="sigma of a tracked attitude about each camera axis, degrees")


class TestRow(Table):
    name: Text = Field(description="as the report prints it (the paper's test number)")
    rounding_m: number(0, 5000, lo_open=False, hi_open=False) = Field(
        0.0, description="control coordinates rounded to this grid, m (0: not rounded; at most 5000)")
    method: choice(METHODS) = Field("first", description="first: exterior orientation unknown; second: observed "
                                    "too, the pass points the only unknowns (one-iteration special solution)")
    orbit: choice(ORBITS) = Field("tracking", description="second method: the camera parameters observed by "
                                  "tracking, or taken with their sigmas from the first method's solution "
                                  "(the paper's test 12)")


class PublishedRow(Table):
    test: Text = Field(description="a test's name")
    control_rmse_m: Three = Field(description="RMSE X, Y, Z of the control points, m")
    control_avmr_m: Three = Field(description="largest absolute residual X, Y, Z of the control points, m")
    pass_rmse_m: Three = Field(description="RMSE X, Y, Z of the pass points, m")
    pass_avmr_m: Three = Field(description="largest absolute error X, Y, Z of the pass points, m")


class SpaceFile(Table):
    SECTIONS = True
    space: SpaceTable = SpaceTable()
    camera: CameraTable = CameraTable()
    orbit: OrbitTable = OrbitTable()
    test: list[TestRow] = Field(min_length=1)
    published: list[PublishedRow] = []
    source: Text = Field("", description="where the published figures come from")


def load_space_file(path) -> SpaceFile:
    """The validated study file; one clear line for anything wrong (exit code 2)."""
    from kembla.adjust.toml_fields import load_toml
    out = validate(SpaceFile, load_toml(path), str(path))
    s = out.space
    if s.control >= s.points:
        raise InputError(f"{path}: [space] field 'control': {s.control} of {s.points} points leaves no pass point")
    names = [t.name for t in out.test]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(f"{path}: [[test]] name '{twice[0]}' is given more than once")
    for k, t in enumerate(out.test):
        if t.method == "first" and t.orbit != "tracking":
            raise InputError(f"{path}: [[test]] {t.name} field 'orbit': the first method observes no orbit "
                             "(method = \"second\")")
        if t.orbit == "first-method" and not any(u.method == "first" and u.rounding_m == t.rounding_m
                                                 for u in out.test[:k]):
            raise InputError(f"{path}: [[test]] {t.name} field 'orbit': 'first-method' takes the camera parameters "
                             f"of an earlier first-method test with rounding_m = {t.rounding_m:g}; there is none")
    for row in out.published:
        if row.test not in names:
            raise InputError(f"{path}: [[published]] test '{row.test}' is not a test (known: {', '.join(names)})")
    from .space_twin import check_crs
    check_crs(str(path), s.map_crs, s.centre_deg)
    return out


def is_space_file(doc: dict) -> bool:
    """A study file of this kind has a ``[space]`` table."""
    return "space" in doc
