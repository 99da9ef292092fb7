"""The schema of the design file of ``kembla design`` (docs/design-file.md), which is
also the body of a study file: every table, every key, what it accepts, and the checks
between keys that need no mesh or target file (a shape's own parameters, a layout's,
one way to aim a station, cameras that exist). A study file's ``[render]``,
``[measure]`` and ``[study]`` sections are validated by the commands that read them
(``render.settings_schema``, ``measure.measure_schema``, ``experiments.study_schema``);
here they only have to be tables. What needs the targets (ids that exist) is checked by
the builders in ``adjust.design.design_file``."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field, field_validator, model_validator

from ..camera import IO_NAMES
from ..camera_models import MODELS
from ..deformation_models import KINDS as DEFORMATION_KINDS
from ..project_schema import Parameters, check_model_keys, distinct_names
from ..schema import (Bool, Count, Direction, Elsewhere, Id, IdList, Number, NonNegative, NumberList, PixelCount,
                      Positive, PositiveInt, Table, Text, Vector3, choice, field_problem, held_coordinates, names_from,
                      number, problem, value_type, vector, whole)
from ..units import UNITS
from .catalogue import CATALOGUE

Stations = whole(1, most=10_000)  # stations of a ring or strip: more is a mistake

SHAPES = {  # shape -> (required parameters, optional parameters)
    "box": (("extents",), ("centre",)),
    "cylinder": (("radius", "height"), ("centre",)),
    "plate": (("width", "height"), ("thickness", "centre")),
    "frame": ((), ("length", "depth", "height", "bays", "levels", "section", "centre")),
    "terrain": (("size", "relief", "wavelength"), ("resolution", "centre")),
    "wall": (("start", "end", "height"), ("thickness",)),
    "pole": (("at", "height"), ("radius",)),
    "file": (("path",), ()),
}

LAYOUTS = {  # target layout -> (required parameters, optional parameters)
    "grid": (("spacing",), ("margin", "facing", "max_angle_deg")),
    "cube_array": (("size",), ("centre", "with_centre")),
    "random": (("count",), ()),
    "terrain_grid": (("spacing",), ("margin",)),
    "file": (("file",), ()),
}


def _point(v):
    """A wall's end: [X, Y] or [X, Y, Z]."""
    if not (isinstance(v, list) and len(v) in (2, 3) and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and abs(x) < float("inf") for x in v)):
        raise problem("must be a list of 2 or 3 numbers", v)
    return [float(x) for x in v]


PlanPoint = value_type(list, _point, "list of 2 or 3 numbers")


def _directions(v):
    """``facing``: one or more non-zero directions."""
    if not (isinstance(v, list) and v and all(
            isinstance(d, list) and len(d) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        and abs(x) < float("inf") for x in d) and any(d) for d in v)):
        raise problem("must be a list of directions [x, y, z], not all zero", v)
    return [[float(x) for x in d] for d in v]


Directions = value_type(list, _directions, "list of directions [x, y, z]")


def shape_parameters(table: Table, kinds: dict, key: str, common=()):
    """The parameters a shape or layout needs are given, and none it does not use
    (besides the ``common`` ones of every kind)."""
    kind = getattr(table, key)
    needed, optional = kinds[kind]
    given = table.given() - {key} - set(common)
    for name in needed:
        if name not in given:
            raise field_problem((), f"{key} '{kind}' needs field '{name}'")
    for name in sorted(given - set(needed) - set(optional)):
        takes = ", ".join(needed + optional) or "nothing else"
        raise field_problem((name,), f"not used by {key} '{kind}' (it takes {takes})")


class DesignTable(Table):
    name: Text = Field(None, description="the design's name (default: the file name)")
    units: choice(UNITS) = Field("m", description="object units")
    seed: Count = Field(1, description="every random draw (noise, random targets) comes from it")


class CameraTable(Table):
    catalogue: choice(CATALOGUE, "named", "camera") = Field(None, description="a camera of the catalogue")
    sigma_image_um: Positive = Field(None, description="image precision of a catalogue camera, µm")
    id: Id = Field(None, description="camera id (default: the catalogue name, or 'camera')")
    c: Positive = Field(None, description="principal distance of a digital camera, mm")
    width_px: PixelCount = Field(None, description="format width of a digital camera, pixels")
    height_px: PixelCount = Field(None, description="format height of a digital camera, pixels")
    pixel_pitch_mm: Positive = Field(None, description="pixel size of a digital camera, mm")
    sigma_px: Positive = Field(0.1, description="image precision of a digital camera, pixels")
    xp: Number = Field(None, description="true principal point x of the simulated camera, mm")
    yp: Number = Field(None, description="true principal point y, mm")
    K1: Number = Field(None, description="true radial distortion, mm^-2")
    K2: Number = Field(None, description="mm^-4")
    K3: Number = Field(None, description="mm^-6")
    P1: Number = Field(None, description="true decentring distortion")
    P2: Number = Field(None, description="true decentring distortion")
    B1: Number = Field(None, description="true affinity")
    B2: Number = Field(None, description="true shear")
    model: choice(tuple(MODELS), "named", "camera model") = Field(
        "fraser", description="the true camera's model (docs/camera-models.md)")
    parameters: Parameters = Field(None, description="true values of a model other than fraser's, by name (the "
                                   "rest from c, xp, yp and zero)",
                                   json_schema_extra={"accepts": "table of parameter = value"})
    r0_mm: number(0, 1e5, lo_open=False) = Field(0.0, description="aicon: radius where the radial terms vanish, mm")
    ap_spacing_mm: number(0, 1e5) = Field(None, description="ebner, gruen: the grid spacing b, mm (default 0.4 of "
                                          "the shorter format side)")
    sensor_saddle_mm: Number = Field(0.0, description="the true sensor's unflatness: height of a saddle (x² - y²) "
                                     "at the corners' radius, mm (fraser cameras; no model has it)")

    DIGITAL: ClassVar[tuple] = ("c", "width_px", "height_px", "pixel_pitch_mm")

    @model_validator(mode="after")
    def _catalogue_or_digital(self):
        given = self.given()
        check_model_keys(self, given, [n for n in IO_NAMES[1:] if n in given], need_focal=False)
        if "sensor_saddle_mm" in given and self.model != "fraser":
            raise field_problem(("sensor_saddle_mm",), "is for fraser cameras")
        if self.catalogue is not None:
            for name in self.DIGITAL + ("sigma_px",):
                if name in given:
                    raise field_problem((name,), f"not used with 'catalogue' (the catalogue camera "
                                                 f"'{self.catalogue}' sets it)")
            return self
        if "sigma_image_um" in given:
            raise field_problem(("sigma_image_um",), "is for a catalogue camera (a digital camera takes sigma_px)")
        for name in self.DIGITAL:
            if name not in given:
                raise field_problem((), f"field '{name}' is missing (give 'catalogue', or a digital camera's "
                                        f"{', '.join(self.DIGITAL)})")
        return self

    @property
    def camera_id(self) -> str:
        return self.id if self.id is not None else (self.catalogue or "camera")


class ObjectTable(Table):
    shape: choice(SHAPES) = Field(description="the primitive, or a mesh file")
    extents: vector(3, positive=True) = Field(None, description="box: sizes along X, Y, Z")
    centre: Vector3 = Field(None, description="box, cylinder, plate, frame, terrain: centre ([0, 0, 0])")
    radius: Positive = Field(None, description="cylinder, pole (pole: 0.1)")
    height: Positive = Field(None, description="cylinder, plate, frame, wall, pole")
    width: Positive = Field(None, description="plate: along X")
    thickness: Positive = Field(None, description="plate (0.01), wall (0.2)")
    length: Positive = Field(None, description="frame: along X (50)")
    depth: Positive = Field(None, description="frame: along Y (10)")
    bays: whole(1, most=1000) = Field(None, description="frame: bays along X (4)")
    levels: whole(1, most=1000) = Field(None, description="frame: storeys (4)")
    section: Positive = Field(None, description="frame: member size (0.8)")
    start: PlanPoint = Field(None, description="wall: one end [X, Y (, Z of its foot)]")
    end: PlanPoint = Field(None, description="wall: the other end")
    at: Vector3 = Field(None, description="pole: its foot")
    path: Text = Field(None, description="file: an OBJ, PLY or STL mesh")
    size: vector(2, positive=True) = Field(None, description="terrain: [length along X, width along Y]")
    relief: NonNegative = Field(None, description="terrain: peak-to-peak height range")
    wavelength: Positive = Field(None, description="terrain: of the seeded sinusoids summed into its surface")
    resolution: whole(1, most=2000) = Field(None, description="terrain: grid cells along the longer side (64)")

    @model_validator(mode="after")
    def _shape_parameters(self):
        shape_parameters(self, SHAPES, "shape")
        return self


class TargetsTable(Table):
    layout: choice(LAYOUTS) = Field("grid", description="how the targets are placed")
    diameter: Positive = Field(description="target diameter, object units")
    spacing: Positive = Field(None, description="grid: spacing on every planar face; terrain_grid: in plan (XY)")
    margin: NonNegative = Field(None, description="grid: kept inside the face edges; terrain_grid: inside the "
                                "object's plan extent (default: the diameter)")
    facing: Directions = Field(None, description="grid: only faces whose normal is near one of these")
    max_angle_deg: number(0, 180, hi_open=False) = Field(None, description="grid: how near (30)")
    size: Positive = Field(None, description="cube_array: side of Marshall's 21-target cube")
    centre: Vector3 = Field(None, description="cube_array: its centre ([0, 0, 0])")
    with_centre: Bool = Field(None, description="cube_array: with the centre target (true)")
    count: whole(1, most=1_000_000) = Field(None, description="random: how many")
    file: Text = Field(None, description="file: CSV of id, X, Y, Z, nx, ny, nz")

    @model_validator(mode="after")
    def _layout_parameters(self):
        shape_parameters(self, LAYOUTS, "layout", common=("diameter",))
        return self

    @model_validator(mode="after")
    def _targets_apart(self):
        """A grid's neighbours are ``spacing`` apart, centre to centre (the margin keeps
        them off the face edges only; a terrain grid's are at least that far apart on the
        surface): closer than a diameter, the discs overlap."""
        if self.layout in ("grid", "terrain_grid") and self.spacing < self.diameter:
            raise field_problem(("spacing",), f"must be at least 'diameter' ({self.diameter!r}) or the "
                                              f"targets overlap, got {self.spacing!r}")
        return self


class ControlTable(Table):
    points: IdList = Field(None, description="control targets by id")
    count: PositiveInt = Field(None, description="or this many, spread over the array")
    fixed: Bool = Field(False, description="held fixed; false: weighted with sigma")
    sigma: Positive = Field(None, description="object units (weighted control)")

    @model_validator(mode="after")
    def _one_choice_and_a_weight(self):
        if self.points is not None and self.count is not None:
            raise field_problem(("count",), "give 'points' or 'count', not both")
        chosen = bool(self.points) or self.count is not None
        if self.fixed and self.sigma is not None:
            raise field_problem(("sigma",), "held control (fixed = true) takes no sigma")
        if chosen and not self.fixed and self.sigma is None:
            raise field_problem((), "field 'sigma' is missing (weighted control; or fixed = true)")
        return self


class MarkerTable(Table):
    id: whole(0, 586) = Field(description="AprilTag 36h11 id")
    centre: Vector3 = Field(description="object coordinates")
    normal: Direction = Field(description="the side it faces")
    up: Direction = Field([0.0, 0.0, 1.0], description="the marker's up direction")
    size: Positive = Field(description="side of the black square, object units")

    @model_validator(mode="after")
    def _not_parallel(self):
        n, up = np.asarray(self.normal), np.asarray(self.up)
        if np.linalg.norm(np.cross(n, up)) < 1e-6 * np.linalg.norm(n) * np.linalg.norm(up):
            raise field_problem(("normal",), "must not be parallel to 'up'")
        return self


class ScaleBarTable(Table):
    from_: Id = Field(alias="from", description="target id")
    to: Id = Field(description="target id")
    sigma: Positive = Field(description="object units")


class RingTable(Table):
    n: Stations = Field(description="stations on the ring")
    convergence_deg: number(0.0, 180.0) = Field(description="apex angle of the cone through the stations")
    distance: Positive = Field(description="from the centre, object units")
    centre: Vector3 = Field(None, description="default: the centroid of the targets")
    axis: Direction = Field([0.0, -1.0, 0.0], description="cone axis, from the centre towards the stations")
    start_deg: Number = Field(0.0, description="azimuth of the first station about the axis")
    kappa_deg: NumberList = Field([], description="cycled over the stations")
    camera: Id = Field(None, description="camera id (default: the first camera)")


class NormalTable(Table):
    n: Stations = Field(2, description="stations of the strip")
    base_distance_ratio: Positive = Field(description="base over distance")
    distance: Positive = Field(description="object units")
    centre: Vector3 = Field(None, description="default: the centroid of the targets")
    axis: Direction = Field([0.0, -1.0, 0.0], description="the cameras look along -axis")
    direction: Direction = Field(None, description="the baseline direction (default: across the axis)")
    kappa_deg: NumberList = Field([], description="cycled over the stations")
    camera: Id = Field(None, description="camera id (default: the first camera)")


class AerialTable(Table):
    flying_height: Positive = Field(description="above the centre, object units")
    overlap: number(0, 1) = Field(0.6, description="forward overlap")
    sidelap: number(-1, 1) = Field(0.2, description="side overlap")
    centre: Vector3 = Field(None, description="default: the centroid of the targets")
    ground_size: vector(2) = Field(None, description="[length, width] (default: the XY extent of the targets)")
    kappa_deg: NumberList = Field([], description="cycled over the stations")
    camera: Id = Field(None, description="camera id (default: the first camera)")

    @field_validator("ground_size")
    @classmethod
    def _ground(cls, v):
        if v is not None and not (v[0] > 0 and v[1] >= 0):
            raise problem("must be [length > 0, width >= 0]", v)
        return v


def _same_point(a, b) -> bool:
    """Two points too close for the direction between them (relative to their size)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return bool(np.linalg.norm(a - b) <= 1e-12 * max(np.linalg.norm(a), np.linalg.norm(b), 1.0))


class StationTable(Table):
    position: Vector3 = Field(description="projection centre")
    atk_deg: Vector3 = Field(None, description="azimuth, tilt, kappa (Marshall eq. 2.5-2.9)")
    opk_deg: Vector3 = Field(None, description="or omega, phi, kappa")
    look_at: Vector3 = Field(None, description="or a point to aim at")
    kappa_deg: Number = Field(None, description="with look_at: the swing (0)")
    label: Text = Field(None, description="the image id (default S1, S2, ...)")
    camera: Id = Field(None, description="camera id (default: the first camera)")

    @model_validator(mode="after")
    def _one_aim(self):
        aims = [k for k in ("atk_deg", "opk_deg", "look_at") if k in self.given()]
        if not aims:
            raise field_problem((), "give 'atk_deg', 'opk_deg' or 'look_at'")
        if len(aims) > 1:
            raise field_problem((aims[1],), f"give only one of 'atk_deg', 'opk_deg' and 'look_at' "
                                            f"(also given: '{aims[0]}')")
        if self.kappa_deg is not None and aims[0] != "look_at":
            raise field_problem(("kappa_deg",), f"is for look_at ({aims[0]} holds its own kappa)")
        if aims[0] == "look_at" and _same_point(self.look_at, self.position):
            raise field_problem(("look_at",), "equals 'position': a camera needs a direction to look along")
        return self


class VisibilityTable(Table):
    margin_px: NonNegative = Field(10.0, description="keep this far inside the format")
    max_incidence_deg: number(0.0, 180.0) = Field(75.0, description="angle between target normal and sight line")
    min_diameter_px: NonNegative = Field(0.0, description="smallest target image (minor axis)")
    all_visible: Bool = Field(False, description="SIMPAC's every target on every photograph")


def _subsets(v):
    if not (isinstance(v, dict) and all(isinstance(ids, list) and ids and all(
            isinstance(x, (str, int)) and not isinstance(x, bool) for x in ids) for ids in v.values())):
        raise problem("must be a table of name = [target ids]", v)
    return {name: [str(x) for x in ids] for name, ids in v.items()}


class AnalysisTable(Table):
    datum: choice(("free", "minimal", "control")) = Field(None, description="default: control if there is any")
    model: choice(tuple(MODELS), "named", "camera model") = Field(
        None, description="the adjustment's camera model (default: the camera's own)")
    self_calibration: distinct_names("parameter") = Field([], description="free interior parameters (names of "
                                                          "the adjustment's model)")
    one_camera: IdList = Field([], description="true cameras (e.g. two focus settings) the adjustment takes as "
                                               "one, starting from the first's values")
    image_groups: Bool = Field(False, description="with one_camera: one interior orientation per true camera, "
                                                  "as image groups of the one camera")
    fixed: held_coordinates("target id") = Field([], description="held coordinates (minimal, control)")
    inner_points: IdList = Field(None, description="free network over a subset")
    subsets: value_type(dict, _subsets, "table of name = [target ids]") = Field(
        {}, description="measures of subsets of targets")
    diameter: Positive = Field(None, description="D of the proportional precision (default: largest distance)")
    noise: Bool = Field(True, description="simulate observations with noise")


DEFORMATIONS = {  # deformation kind -> (required parameters, optional parameters)
    "rigid": (("points",), ("translation", "rotation_deg", "centre")),
    "beam": (("start", "end", "direction"), ("points", "radius")),
    "bulge": (("centre", "radius", "direction"), ()),
}
assert tuple(DEFORMATIONS) == DEFORMATION_KINDS


class DeformationTable(Table):
    """One deformation model g (adjust.deformation_models; Marshall 1989 eq. 6.32)."""

    name: Text = Field(description="the model's name")
    kind: choice(DEFORMATIONS) = Field(description="rigid (a group's motion), beam (a half sine between "
                                                    "supports) or bulge (a Gaussian about a centre)")
    points: IdList = Field(None, description="rigid: the group's targets; beam: the beam's targets (or radius)")
    translation: Vector3 = Field(None, description="rigid: [X, Y, Z], object units")
    rotation_deg: Vector3 = Field(None, description="rigid: small rotation about X, Y, Z, degrees")
    centre: Vector3 = Field(None, description="rigid: of the rotation (default: the group's centroid); bulge: "
                                              "its centre")
    start: Vector3 = Field(None, description="beam: one support")
    end: Vector3 = Field(None, description="beam: the other support")
    direction: Direction = Field(None, description="beam: deflection at mid-span; bulge: at the centre (object "
                                                   "units: its length is the shape's size)")
    radius: Positive = Field(None, description="beam: targets within this distance of the axis (or points); "
                                               "bulge: its radius (cut to 0 beyond 3 radii)")

    @model_validator(mode="after")
    def _kind_parameters(self):
        shape_parameters(self, DEFORMATIONS, "kind", common=("name",))
        given = self.given()
        if self.kind == "rigid":
            if not given & {"translation", "rotation_deg"}:
                raise field_problem((), "kind 'rigid' needs field 'translation' or 'rotation_deg'")
            if not any(self.translation or []) and not any(self.rotation_deg or []):
                raise field_problem(("translation",) if "translation" in given else ("rotation_deg",),
                                    "the shape is zero: give a translation or rotation that is not")
        if self.kind == "beam":
            if len(given & {"points", "radius"}) != 1:
                raise field_problem((), "kind 'beam' needs field 'points' or 'radius' (one of them)")
            if _same_point(self.start, self.end):
                raise field_problem(("end",), "equals 'start': a beam needs a span")
        return self


class SensitivityTable(Table):
    alpha: number(0, 1) = Field(0.05, description="significance level of the congruency test")
    beta: number(0, 1) = Field(0.20, description="its type II error (power 1 - beta)")
    variance: choice(("pooled", "a_priori")) = Field(
        "pooled", description="pooled: the F test with f = 2 x the design's redundancy; a_priori: the chi-square "
                              "test with sigma0 known")
    scale: Bool = Field(None, description="the S-transform's datum includes scale (default: true only without "
                                          "scale bars and control)")


class OptimiseTable(Table):
    measure: choice(("sigma_c_mm", "worst_point_mm", "lambda_max", "deformation_mm")) = Field(
        "sigma_c_mm", description="the criterion")
    target: Positive = Field(None, description="default: the hand-made network's value")
    deformation: Text = Field(None, description="deformation_mm: the model whose largest minimum detectable "
                                                "deformation counts (default: the worst over all)")
    candidate_ring: list[RingTable] = Field([], description="candidate stations")


class DesignFile(Table):
    """A design file (or the design part of a study file): the top-level tables."""

    SECTIONS = True
    design: DesignTable = DesignTable()
    camera: list[CameraTable] = Field(min_length=1)
    object: ObjectTable
    obstruction: list[ObjectTable] = []
    targets: TargetsTable
    control: ControlTable = ControlTable()
    marker: list[MarkerTable] = []
    scale_bar: list[ScaleBarTable] = []
    ring: list[RingTable] = []
    normal: list[NormalTable] = []
    aerial: AerialTable = None
    station: list[StationTable] = []
    visibility: VisibilityTable = VisibilityTable()
    analysis: AnalysisTable = AnalysisTable()
    deformation: list[DeformationTable] = []
    sensitivity: SensitivityTable = SensitivityTable()
    optimise: OptimiseTable = OptimiseTable()
    render: Elsewhere = Field(None, description="docs/render.md")
    measure: Elsewhere = Field(None, description="docs/study.md")
    study: Elsewhere = Field(None, description="docs/study.md")
    monitoring: Elsewhere = Field(None, description="docs/deformation.md")

    @field_validator("camera", mode="before")
    @classmethod
    def _one_or_many(cls, v):
        return [v] if isinstance(v, dict) else v

    @model_validator(mode="after")
    def _self_calibration_of_the_model(self):
        """``[analysis] self_calibration`` names parameters of the adjustment's model
        (``[analysis] model``, default each camera's own)."""
        for cam in self.camera:
            m = MODELS[self.analysis.model or cam.model]
            for n in self.analysis.self_calibration:
                if n not in m.parameters:
                    of = "" if m.name == "fraser" else f" of the {m.name} model"
                    raise field_problem(("analysis", "self_calibration"),
                                        f"unknown parameter '{n}'{of} (known: {', '.join(m.parameters)})")
        return self

    @model_validator(mode="after")
    def _deformations_named(self):
        """Distinct model names; ``[sensitivity]`` and the optimiser's deformation
        measure need models, and ``[optimise] deformation`` names one of them."""
        names = [d.name for d in self.deformation]
        again = next((k for k, n in enumerate(names) if n in names[:k]), None)
        if again is not None:
            raise field_problem(("deformation", again, "name"), f"deformation '{names[again]}' is given twice")
        if "sensitivity" in self.model_fields_set and not names:
            raise field_problem(("sensitivity",), "no [[deformation]] to test: give one or drop [sensitivity]")
        opt = self.optimise
        if opt.measure == "deformation_mm" and not names:
            raise field_problem(("optimise", "measure"), "'deformation_mm' needs a [[deformation]]")
        if opt.deformation is not None:
            if opt.measure != "deformation_mm":
                raise field_problem(("optimise", "deformation"), "is for measure = 'deformation_mm'")
            if opt.deformation not in names:
                raise field_problem(("optimise", "deformation"),
                                    f"unknown deformation '{opt.deformation}' (known: {', '.join(names)})")
        return self

    @model_validator(mode="after")
    def _cameras_exist(self):
        ids = [c.camera_id for c in self.camera]
        again = next((k for k, i in enumerate(ids) if i in ids[:k]), None)
        if again is not None:
            raise field_problem(("camera", again, "id"), f"camera id '{ids[again]}' is given twice")
        users = [("ring", k, t) for k, t in enumerate(self.ring)] + [
            ("normal", k, t) for k, t in enumerate(self.normal)] + [
            ("station", k, t) for k, t in enumerate(self.station)] + [
            ("optimise", "candidate_ring", k, t) for k, t in enumerate(self.optimise.candidate_ring)]
        users += [("aerial", self.aerial)] if self.aerial is not None else []
        for *at, t in users:
            if t.camera is not None and t.camera not in ids:
                raise field_problem((*at, "camera"), f"unknown camera '{t.camera}' (known: {', '.join(ids)})")
        self._one_camera(ids)
        return self

    def _one_camera(self, ids):
        """``[analysis] one_camera``: two or more known cameras of one format and model."""
        one = self.analysis.one_camera
        if self.analysis.image_groups and not one:
            raise field_problem(("analysis", "image_groups"), "groups the images of 'one_camera': give it")
        if not one:
            return
        for i in one:
            if i not in ids:
                raise field_problem(("analysis", "one_camera"), f"unknown camera '{i}' (known: {', '.join(ids)})")
        if len(set(one)) < 2:
            raise field_problem(("analysis", "one_camera"), "names two or more different cameras")
        tables = [self.camera[ids.index(i)] for i in one]
        keys = {(t.catalogue, t.width_px, t.height_px, t.pixel_pitch_mm, t.model) for t in tables}
        if len(keys) > 1:
            raise field_problem(("analysis", "one_camera"), "the cameras taken as one must share the catalogue "
                                                            "or format and the model")
