"""The schema of the project file of ``kembla adjust`` (docs/project-file.md): every
table, every key, what it accepts, and the checks between keys that need no data file
(camera ids, one way to give the pixel size, the datum's keys for its type). What needs
the data files (points that exist, images that are observed) is checked by the builders
in ``adjust.project_file``."""

from __future__ import annotations

from pydantic import Field, model_validator

from .camera import IO_NAMES
from .camera_models import MODELS
from .schema import (Bool, Count, Id, IdList, IdPairs, Label, Number, PixelCount, Positive, PositiveInt, Table,
                     Text, choice, field_problem, held_coordinates, names_from, number, problem, value_type,
                     whole)
from .units import UNITS
from .variance_components import GROUPINGS



def distinct_names(noun: str):
    """A list of distinct names (checked against a model by the table)."""
    def check(v):
        if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
            raise problem(f"must be a list of {noun}s", v)
        twice = sorted({x for x in v if v.count(x) > 1})
        if twice:
            raise problem(f"names '{twice[0]}' more than once", v)
        return list(v)
    return value_type(list, check, f"list of {noun}s")


def _parameters(v):
    """``parameters = {name = value, ...}``: the values of a camera model's parameters."""
    if not (isinstance(v, dict) and all(isinstance(k, str) for k in v)):
        raise problem("must be a table of parameter = value", v)
    for k, x in v.items():
        if isinstance(x, bool) or not isinstance(x, (int, float)) or x != x or abs(x) == float("inf"):
            raise problem(f"'{k}' must be a finite number", x)
    return {k: float(x) for k, x in v.items()}


Parameters = value_type(dict, _parameters, "table of parameter = value")


def _pixel_pitch(v):
    """One positive number (square pixels) or [px, py]; returned as (px, py)."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        v = [v, v]
    if not (isinstance(v, list) and len(v) == 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and 0 < x < float("inf") for x in v)):
        raise problem("must be a positive number or [px, py]", v)
    return (float(v[0]), float(v[1]))


PixelPitch = value_type(tuple, _pixel_pitch, "positive number or [px, py], mm")


def _sensor_mm(v):
    if not (isinstance(v, list) and len(v) == 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and 0 < x < float("inf") for x in v)):
        raise problem("must be [width, height] in mm", v)
    return (float(v[0]), float(v[1]))


SensorSize = value_type(tuple, _sensor_mm, "[width, height], mm")


def _groupings(v):
    """``by``: one grouping or a list of distinct ones."""
    v = [v] if isinstance(v, str) else v
    if not (isinstance(v, list) and v and all(isinstance(g, str) for g in v)):
        raise problem(f"must be a list of groupings ({', '.join(GROUPINGS)})", v)
    for g in v:
        if g not in GROUPINGS:
            raise problem(f"unknown grouping '{g}' (known: {', '.join(GROUPINGS)})", v)
    if len(set(v)) < len(v):
        raise problem("a grouping is named twice", v)
    return tuple(v)


Groupings = value_type(tuple, _groupings, "list of " + ", ".join(GROUPINGS))


def _not_of_model(name: str, m) -> str:
    of = "" if m.name == "fraser" else f" of the {m.name} model"
    return f"unknown parameter '{name}'{of} (known: {', '.join(m.parameters)})"


def check_model_keys(table, given, fraser_keys: list, need_focal: bool) -> None:
    """A camera table's keys for its ``model``: fraser's values as keys of the table,
    every other model's in ``parameters`` (names of that model; with ``need_focal`` its
    focal length among them), ``r0_mm`` for aicon only."""
    m = MODELS[table.model]
    if table.model == "fraser":
        if "parameters" in given:
            raise field_problem(("parameters",), "is for models other than fraser (give c, xp, ... as keys)")
    else:
        if fraser_keys:
            raise field_problem((fraser_keys[0],), f"is a parameter of the fraser model; the {table.model} "
                                                   f"model's values go in 'parameters'")
        values = table.parameters or {}
        for k in values:
            if k not in m.parameters:
                raise field_problem(("parameters",), _not_of_model(k, m))
        need = [n for n in m.parameters[:m.pinhole_size] if n in ("Ck", "fx", "fy", "f", "c") and n not in values]
        if need and need_focal:
            raise field_problem(("parameters",), f"'{need[0]}' is missing (the {table.model} model's focal length)")
        for n in ("Ck", "fx", "fy", "f", "c"):
            if n in values and (values[n] >= 0 if n == "Ck" else values[n] <= 0):
                sign = "negative (AICON's camera constant is -c)" if n == "Ck" else "positive"
                raise field_problem(("parameters",), f"'{n}' must be {sign}, got {values[n]:g}")
    if "r0_mm" in given and table.model != "aicon":
        raise field_problem(("r0_mm",), "is a constant of the aicon model only")
    if "ap_spacing_mm" in given and table.model not in ("ebner", "gruen"):
        raise field_problem(("ap_spacing_mm",), "is a constant of the ebner and gruen models only")


def _image_groups(v):
    """``image_groups = { name = [image ids], ... }``: every image in one group only."""
    if not (isinstance(v, dict) and v and all(isinstance(ids, list) and ids for ids in v.values())):
        raise problem("must be a table of group name = [image ids] (each list non-empty)", v)
    seen = {}
    for name, ids in v.items():
        for i in ids:
            if not isinstance(i, (str, int)) or isinstance(i, bool):
                raise problem(f"group '{name}': image ids are text or whole numbers", i)
            if str(i) in seen:
                raise problem(f"image {i} is in groups '{seen[str(i)]}' and '{name}'", v)
            seen[str(i)] = name
    return {str(i): name for name, ids in v.items() for i in ids}


class ProjectTable(Table):
    units: choice(UNITS) = Field("m", description="object-space unit")


class CameraTable(Table):
    id: Id = Field(None, description="camera id (default camera1, camera2, ...)")
    name: Label = Field("", description="a description")
    width_px: PixelCount = Field(description="format width in pixels")
    height_px: PixelCount = Field(description="format height in pixels")
    pixel_pitch_mm: PixelPitch = Field(None, description="pixel size (or give sensor_mm)")
    sensor_mm: SensorSize = Field(None, description="the format in mm (or give pixel_pitch_mm)")
    model: choice(tuple(MODELS), "named", "camera model") = Field(
        "fraser", description="camera model (docs/camera-models.md)")
    parameters: Parameters = Field(None, description="the values of a model other than fraser's, by name "
                                   "(the focal length required, the other terms 0 unless named)", json_schema_extra={"accepts": "table of parameter = value"})
    r0_mm: number(0, 1e5, lo_open=False) = Field(0.0, description="aicon: radius where the radial terms vanish, mm")
    ap_spacing_mm: number(0, 1e5) = Field(None, description="ebner, gruen: the grid spacing b, mm (default 0.4 of "
                                          "the shorter format side)")
    c: number(0, 1e5) = Field(None, description="principal distance, mm (below 100 m; fraser)")
    xp: Number = Field(0.0, description="principal point x, mm from the format centre")
    yp: Number = Field(0.0, description="principal point y, mm (y up)")
    K1: Number = Field(0.0, description="radial distortion, mm^-2 (start or prior value)")
    K2: Number = Field(0.0, description="radial distortion, mm^-4")
    K3: Number = Field(0.0, description="radial distortion, mm^-6")
    P1: Number = Field(0.0, description="decentring distortion, mm^-1")
    P2: Number = Field(0.0, description="decentring distortion, mm^-1")
    B1: Number = Field(0.0, description="affinity")
    B2: Number = Field(0.0, description="shear")
    free: distinct_names("parameter") = Field([], description="interior parameters estimated freely (names of "
                                               "the camera's model)")
    weighted: dict[str, Positive] = Field({}, description="name -> sigma: parameters with a prior",
                                             json_schema_extra={"accepts": "table of parameter = sigma > 0"})
    per_image: Bool = Field(False, description="interior orientation free per image")
    image_groups: value_type(dict, _image_groups, "table of group = [image ids]") = Field(
        None, description="interior orientation per group of images (a focus or zoom setting)")
    group_ties: dict[str, Positive] = Field({}, description="parameter -> sigma of its difference between "
                                            "consecutive image groups", json_schema_extra={
                                                "accepts": "table of parameter = sigma > 0"})

    @model_validator(mode="after")
    def _one_pixel_size(self):
        given = self.given()
        if "pixel_pitch_mm" in given and "sensor_mm" in given:
            raise field_problem(("sensor_mm",), "give 'pixel_pitch_mm' or 'sensor_mm', not both")
        if not given & {"pixel_pitch_mm", "sensor_mm"}:
            raise field_problem((), "give 'pixel_pitch_mm' or 'sensor_mm'")
        both = [n for n in self.free if n in self.weighted]
        if both:
            raise field_problem(("weighted",), f"'{both[0]}' is also in 'free': a parameter is free or weighted")
        self._check_model(given)
        if self.per_image and self.image_groups is not None:
            raise field_problem(("image_groups",), "give 'per_image' or 'image_groups', not both")
        if self.group_ties and self.image_groups is None:
            raise field_problem(("group_ties",), "ties parameters between image groups: give 'image_groups'")
        for k in self.group_ties:
            if k not in MODELS[self.model].parameters:
                raise field_problem(("group_ties", k), _not_of_model(k, MODELS[self.model]))
        return self

    def _check_model(self, given):
        """The keys of the camera's model (:func:`check_model_keys`); ``free`` and
        ``weighted`` name that model's parameters."""
        m = MODELS[self.model]
        if self.model == "fraser" and "c" not in given:
            raise field_problem((), "field 'c' is missing (the principal distance of the fraser model)")
        check_model_keys(self, given, [n for n in IO_NAMES if n in given], need_focal=True)
        for where, names in (("free", self.free), ("weighted", list(self.weighted))):
            for k in names:
                if k not in m.parameters:
                    raise field_problem((where,) if where == "free" else (where, k), _not_of_model(k, m))

    def values(self) -> list[float]:
        """The model's parameter vector (``camera_models.MODELS`` order)."""
        if self.model == "fraser":
            return [self.c] + [getattr(self, n) for n in IO_NAMES[1:]]
        return [float((self.parameters or {}).get(n, 0.0)) for n in MODELS[self.model].parameters]

    @property
    def pitch_mm(self) -> tuple[float, float]:
        """(px, py) from pixel_pitch_mm or from sensor_mm and the pixel counts."""
        if self.pixel_pitch_mm is not None:
            return self.pixel_pitch_mm
        return (self.sensor_mm[0] / self.width_px, self.sensor_mm[1] / self.height_px)


class ImagesTable(Table):
    file: Text = Field(None, description="table of id, path [, camera]; default: the observed images")
    camera: Id = Field(None, description="camera of images that name none (default: the first)")


class ObservationsTable(Table):
    file: Text = Field(description="table of image, point, x_px, y_px [, sigma_px]")
    sigma_px: Positive = Field(None, description="sigma of every coordinate when the file has none")
    space: choice(("image", "corrected")) = Field("image", description="residuals in the image (rigorous) "
                                                  "or in corrected coordinates (DBAT's form)")


def _control_crs(v):
    """``crs``: "geodetic" or a geographic or projected CRS that PROJ knows
    (``adjust.geocentric.ControlFrame`` says what it refuses)."""
    from .geocentric import ControlFrame
    if not isinstance(v, str):
        raise problem("must be 'geodetic' or a CRS PROJ knows, in quotes (e.g. 'EPSG:32617')", v)
    try:
        ControlFrame(v)
    except ValueError as exc:
        raise field_problem((), str(exc).removeprefix("crs ")) from None
    return v


def _positive_finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and 0 < x < float("inf")


def _step(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and 0 <= x < float("inf")


def _rounding_m(v):
    """``rounding_m``: the grid step of the control coordinates, one for all three or
    [first, second, third] (0: that coordinate not rounded); returned as three."""
    if _positive_finite(v):
        return (float(v),) * 3
    if isinstance(v, list) and len(v) == 3 and all(_step(x) for x in v) and any(x > 0 for x in v):
        return tuple(float(x) for x in v)
    raise problem("must be a positive number of metres or a list of three (one per coordinate, 0: not rounded)", v)


ControlCrs = value_type(str, _control_crs, '"geodetic" or a CRS PROJ knows')
RoundingSteps = value_type(tuple, _rounding_m, "number > 0 or [three numbers >= 0], m")


class ControlTable(Table):
    file: Text = Field(description="table of id [, label], X, Y, Z [, sigma]")
    fixed: Bool = Field(None, description="hold the coordinates (default: when there is no sigma and no "
                        "rounding_m)")
    sigma: Positive = Field(None, description="sigma in object units when the file has none")
    crs: ControlCrs = Field(
        None, description="the control's CRS: X, Y, Z are latitude°, longitude°, ellipsoidal height m, or "
        "easting, northing, ellipsoidal height m; the object frame is then geocentric (docs/geocentric-frame.md)")
    rounding_m: RoundingSteps = Field(
        None, description="the grid the coordinates were rounded to: adds step²/12 to each coordinate's "
        "variance (m east/north/up or of the map with crs)")

    @model_validator(mode="after")
    def _fixed_or_weighted(self):
        if self.fixed and self.sigma is not None:
            raise field_problem(("sigma",), "held control (fixed = true) takes no sigma")
        if self.fixed and self.rounding_m is not None:
            raise field_problem(("rounding_m",), "held control (fixed = true) takes no rounding: rounded "
                                "coordinates are weighted by step²/12")
        return self


class PointsTable(Table):
    file: Text = Field(description="table of id, X, Y, Z: approximate coordinates")


class ExteriorTable(Table):
    file: Text = Field(description="table of image, X0, Y0, Z0, three angles [, sigma_xyz, sigma_deg]")
    angles: choice(("omega_phi_kappa", "azimuth_tilt_kappa")) = Field(
        "omega_phi_kappa", description="the angle columns' convention")
    observed: Bool = Field(False, description="the sigmas make them weighted observations")


class DistanceTable(Table):
    from_: Id = Field(alias="from", description="point id")
    to: Id = Field(description="point id")
    length: Positive = Field(description="object units")
    sigma: Positive = Field(description="object units")


class DatumTable(Table):
    type: choice(("free", "minimal", "control", "image")) = Field(
        None, description="default: control when there is a [control] table, else free")
    points: IdList = Field(None, description="free: inner constraints over these points only")
    fixed: held_coordinates() = Field(None, description="minimal: held coordinates (default: chosen)")
    image: Id = Field(None, description="image: the image whose exterior orientation is held "
                      "(default: the one with most observations)")
    scale_image: Id = Field(None, description="image: the image one of whose projection-centre coordinates "
                            "is held for scale (default: the farthest from the held image)")
    scale_coordinate: choice(("X", "Y", "Z")) = Field(
        None, description="image: that coordinate (default: the largest of the baseline between the two)")


class SolverTable(Table):
    max_iterations: PositiveInt = Field(30, description="iteration limit")
    tolerance: Positive = Field(1e-5, description="converged when the step is below this fraction of the sigmas")


class OutputTable(Table):
    covariance: choice(("a_posteriori", "a_priori")) = Field(
        "a_posteriori", description="scale covariances by sigma0 squared, or not")
    joint_points: IdList = Field([], description="write the joint covariance of these points")
    distances: IdPairs = Field([], description="adjusted distances and their standard errors")


class ReliabilityTable(Table):
    test: choice(("baarda", "pope", "none")) = Field("baarda", description="the data-snooping test")
    alpha: number(0, 0.5) = Field(0.001, description="level of each coordinate's test")
    power: number(0.5, 1, lo_open=False) = Field(0.8, description="beta0 of the minimal detectable biases")
    reject: Bool = Field(False, description="data snooping with automatic rejection")
    max_rejections: Count = Field(None, description="default 5 % of the image observations")
    robust: Bool = Field(False, description="a Huber reweighting pass before the tests")
    drop_weak_points: Bool = Field(False, description="leave out points whose rays are all less than 2° apart "
                                   "(default: name them in a warning)")

    @model_validator(mode="after")
    def _rejection_needs_a_test(self):
        if self.reject and self.test == "none":
            raise field_problem(("reject",), "rejection needs a test ('baarda' or 'pope')")
        return self


class VarianceComponentsTable(Table):
    by: Groupings = Field(("point", "image"), description="the groupings whose variance factors are estimated")
    min_redundancy: Positive = Field(5.0, description="groups with less redundancy keep factor 1")
    tolerance: number(0, 1) = Field(0.01, description="convergence of the factors")
    max_iterations: whole(1) = Field(30, description="iteration limit")


class ProjectFile(Table):
    """A project file: the top-level tables."""

    SECTIONS = True
    project: ProjectTable = ProjectTable()
    camera: list[CameraTable] = Field(min_length=1)
    images: ImagesTable = ImagesTable()
    observations: ObservationsTable
    control: ControlTable = None
    points: PointsTable = None
    exterior: ExteriorTable = None
    distance: list[DistanceTable] = []
    datum: DatumTable = DatumTable()
    solver: SolverTable = SolverTable()
    output: OutputTable = OutputTable()
    reliability: ReliabilityTable = ReliabilityTable()
    variance_components: VarianceComponentsTable = None

    @model_validator(mode="after")
    def _cameras_and_datum(self):
        ids = self.camera_ids
        again = next((k for k, i in enumerate(ids) if i in ids[:k]), None)
        if again is not None:
            raise field_problem(("camera", again, "id"), f"camera id '{ids[again]}' is given twice: ids must be unique")
        if self.images.camera is not None and self.images.camera not in ids:
            raise field_problem(("images", "camera"),
                                f"unknown camera '{self.images.camera}' (known: {', '.join(ids)})")
        self._check_datum()
        if self.control is not None and self.control.crs is not None and self.project.units != "m":
            raise field_problem(("control", "crs"), f"the geocentric frame is in metres: [project] units must be "
                                f"\"m\", not \"{self.project.units}\"")
        return self

    def _check_datum(self):
        kind = self.datum_type
        if self.datum.points is not None and kind != "free":
            raise field_problem(("datum", "points"), f"inner constraints over points need type 'free', not '{kind}'")
        if self.datum.fixed is not None and kind != "minimal":
            raise field_problem(("datum", "fixed"), f"held coordinates need type 'minimal', not '{kind}'")
        for name in ("image", "scale_image", "scale_coordinate"):
            if getattr(self.datum, name) is not None and kind != "image":
                raise field_problem(("datum", name), f"a held image needs type 'image', not '{kind}'")
        if self.datum.image is not None and self.datum.image == self.datum.scale_image:
            raise field_problem(("datum", "scale_image"), f"'{self.datum.image}' is the held image itself: "
                                "scale needs a second image")

    @property
    def camera_ids(self) -> list[str]:
        """Each camera's id, camera1, camera2, ... where none is given."""
        return [c.id if c.id is not None else f"camera{k + 1}" for k, c in enumerate(self.camera)]

    @property
    def datum_type(self) -> str:
        """[datum] type, or its default: control with a [control] table, else free."""
        if self.datum.type is not None:
            return self.datum.type
        return "control" if self.control is not None else "free"

