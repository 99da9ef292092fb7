"""The design file of ``kembla design`` (TOML, docs/design-file.md): object, targets,
cameras, stations, visibility limits, datum and analysis options. The file is validated
first against its schema (``adjust.design.design_schema``); the builders below turn the
validated tables into meshes, targets and stations and check what needs them (target
ids that exist, stations outside the object). Relative paths are relative to the file;
every problem raises InputError naming file and field."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import trimesh

from ..camera import IO_NAMES
from .. import size_limits
from ..errors import InputError
from ..schema import validate
from ..tables import read_table
from ..toml_fields import TomlFields, load_toml
from . import objects, stations as st_gen
from .catalogue import CATALOGUE, CatalogueCamera, digital_camera
from .design_schema import CameraTable, DesignFile, RingTable
from .intersect import SIGHT_LINE_CHUNK, points_inside
from .sensitivity_design import design_deformations
from .targets import (Targets, cube_array, grid_target_count, grid_targets, plan_grid_count, random_targets,
                      spread_subset, terrain_grid_targets)


@dataclass
class Design:
    path: Path
    name: str
    units: str
    seed: int
    cameras: dict                 # id -> CatalogueCamera
    self_calibration: tuple       # free interior parameters
    object_mesh: trimesh.Trimesh
    obstructions: list
    targets: Targets
    stations: list
    control: np.ndarray           # target indices
    control_sigma: float | None   # None: held fixed
    scale_bars: list              # (i, j, sigma)
    datum: str                    # free | minimal | control
    margin_px: float = 10.0
    max_incidence_deg: float = 75.0
    min_diameter_px: float = 0.0
    all_visible: bool = False     # SIMPAC's assumption: every target in every photograph it frames
    noise: bool = True
    fixed: list = field(default_factory=list)       # (target index, "XYZ") held coordinates
    inner_points: np.ndarray | None = None          # free network over these targets
    subsets: dict = field(default_factory=dict)     # name -> target indices, measures reported
    candidates: list = field(default_factory=list)  # for --optimise
    criterion: dict = field(default_factory=dict)
    diameter: float | None = None   # D of the proportional precision (default: largest distance)
    markers: list = field(default_factory=list)  # coded markers: dicts id, centre, normal, up, size
    adjust_model: str | None = None  # the adjustment's camera model (None: each camera's own)
    one_camera: tuple = ()           # true cameras adjusted as one (the first's start values)
    image_groups: bool = False       # with one_camera: one IO block per true camera
    deformations: list = field(default_factory=list)  # deformation models (adjust.deformation_models)
    sensitivity: object = None       # SensitivityOptions of [sensitivity] (adjust.design.sensitivity_design)

    def adjustment_camera(self, cid: str, truth: bool = False):
        """Camera ``cid`` as the adjustment starts from it: in the adjustment's model,
        the true camera's principal distance and point with no distortion (``truth``:
        the true camera itself where the models agree)."""
        from ..camera import camera_of_model
        from ..camera_models import default_values
        cam = replace(self.cameras[cid].camera, sensor_saddle_mm=0.0)  # a flat sensor: no model has another
        name = self.adjust_model or cam.model
        if truth and name == cam.model:
            return cam
        return camera_of_model(name, default_values(name, cam.c, cam.xp, cam.yp, cam.width_px, cam.height_px,
                                                    cam.pixel_pitch_mm), cam)

    @property
    def triangles(self) -> np.ndarray:
        meshes = [self.object_mesh] + self.obstructions
        return np.concatenate([m.triangles for m in meshes], axis=0)


def load_design(path) -> Design:
    """Read and check a design (or study) file and the mesh and target files it names."""
    path = Path(path)
    doc = validate(DesignFile, load_toml(path), str(path))
    ctx = TomlFields(path)
    cameras = {c.camera.id: c for c in (design_camera(t) for t in doc.camera)}
    mesh = objects.build(doc.object.as_dict(), f"{path}: [object]", path.parent, doc.design.seed)
    obstructions = [objects.build(o.as_dict(), f"{path}: [[obstruction]] #{k + 1}", path.parent, doc.design.seed)
                    for k, o in enumerate(doc.obstruction)]
    targets = design_targets(ctx, doc, mesh, cameras, len(mesh.faces) + sum(len(o.faces) for o in obstructions))
    stations = hand_made_stations(ctx, doc, cameras, targets.xyz)
    stations_outside(ctx, stations, [mesh] + obstructions, targets.xyz)
    index = {t: k for k, t in enumerate(targets.ids)}
    control, control_sigma = control_points(ctx, doc, index, targets.xyz)
    bars = scale_bars(ctx, doc, index)
    datum, fixed, inner, subsets = datum_options(ctx, doc, index, control, bars)
    centre = targets.xyz.mean(axis=0)
    candidates = [s for k, r in enumerate(doc.optimise.candidate_ring)
                  for s in ring_stations(r, centre, next(iter(cameras)), f"C{k + 1}.")]
    vis, an = doc.visibility, doc.analysis
    deformations, sensitivity = design_deformations(ctx, doc, targets, bool(bars), bool(len(control)))
    return Design(path, doc.design.name or path.stem, doc.design.units, doc.design.seed, cameras,
                  tuple(an.self_calibration), mesh, obstructions, targets, stations, control, control_sigma, bars,
                  datum, vis.margin_px, vis.max_incidence_deg, vis.min_diameter_px, vis.all_visible, an.noise, fixed,
                  inner, subsets, candidates, criterion(doc), an.diameter, markers(doc), an.model,
                  tuple(an.one_camera), an.image_groups, deformations, sensitivity)


def criterion(doc: DesignFile) -> dict:
    """``[optimise]``: the measure, its target and the deformation model it reads."""
    o = doc.optimise
    return {"measure": o.measure, "target": o.target, "deformation": o.deformation}


def design_camera(t: CameraTable) -> CatalogueCamera:
    """A ``[camera]`` table: a catalogue camera (optionally with its own image precision)
    or a digital camera by pixel count and pitch, with the true interior orientation of
    the simulated camera."""
    if t.catalogue is not None:
        cam = CATALOGUE[t.catalogue]
        if t.sigma_image_um is not None:
            cam = replace(cam, sigma_image_mm=t.sigma_image_um / 1000)
    else:
        cam = digital_camera(t.camera_id, t.c, t.width_px, t.height_px, t.pixel_pitch_mm, t.sigma_px)
    io = {n: getattr(t, n) for n in IO_NAMES[1:] if getattr(t, n) is not None}
    fraser = replace(cam.camera, id=t.camera_id, **io)
    if t.model == "fraser":
        return replace(cam, camera=replace(fraser, sensor_saddle_mm=t.sensor_saddle_mm))
    from ..camera import camera_of_model
    from ..camera_models import default_values, model
    values = default_values(t.model, fraser.c, fraser.xp, fraser.yp, fraser.width_px, fraser.height_px,
                            fraser.pixel_pitch_mm)
    names = model(t.model).parameters
    for n, v in (t.parameters or {}).items():
        values[names.index(n)] = v
    return replace(cam, camera=camera_of_model(t.model, values, fraser, r0_mm=t.r0_mm,
                                               ap_spacing_mm=t.ap_spacing_mm or 0.0))


def design_targets(ctx: TomlFields, doc: DesignFile, mesh: trimesh.Trimesh, cameras: dict,
                   n_triangles: int = 0) -> Targets:
    """The targets of ``[targets]``: a grid on the faces, a plan grid dropped onto a
    terrain, Marshall's cube array, random points on the surface, or a file of id, X, Y,
    Z, nx, ny, nz. Their number is known (or estimated from the face areas) before they
    are made, and a design whose targets x stations would not fit in memory is refused
    first (:func:`check_design_size`)."""
    tt = doc.targets
    if tt.layout == "file":
        f = (ctx.path.parent / tt.file).resolve()
        tab = read_table(f, [("id", "id"), ("X", "float"), ("Y", "float"), ("Z", "float"),
                             ("nx", "float"), ("ny", "float"), ("nz", "float")])
        check_design_size(ctx, doc, mesh, cameras, len(tab["id"]), n_triangles, f"[targets] file '{tt.file}'")
        xyz = np.stack([tab["X"], tab["Y"], tab["Z"]], 1)
        nrm = np.stack([tab["nx"], tab["ny"], tab["nz"]], 1)
        lens = np.linalg.norm(nrm, axis=1)
        if np.any(lens < 1e-9):
            raise InputError(f"{f}: fields 'nx, ny, nz': a target normal is zero")
        return Targets(list(tab["id"]), xyz, nrm / lens[:, None], tt.diameter)
    if tt.layout == "grid":
        max_angle = 30.0 if tt.max_angle_deg is None else tt.max_angle_deg
        margin = tt.diameter if tt.margin is None else tt.margin
        check_design_size(ctx, doc, mesh, cameras, grid_target_count(mesh, tt.spacing, margin, tt.facing, max_angle),
                          n_triangles, f"[targets] spacing = {tt.spacing!r} {doc.design.units}")
        xyz, nrm = grid_targets(mesh, tt.spacing, margin, tt.facing, max_angle)
    elif tt.layout == "terrain_grid":
        margin = tt.diameter if tt.margin is None else tt.margin
        check_design_size(ctx, doc, mesh, cameras, plan_grid_count(mesh, tt.spacing, margin), n_triangles,
                          f"[targets] spacing = {tt.spacing!r} {doc.design.units}")
        xyz, nrm, too_small = terrain_grid_targets(mesh, tt.spacing, margin, tt.diameter)
        if too_small:
            ctx.fail("[targets] field 'diameter'", f"{too_small} targets are larger than the face they lie on "
                                                   "(a disc must lie on one flat face): make the object's faces "
                                                   f"larger (a terrain's resolution lower), got {tt.diameter!r}")
    elif tt.layout == "cube_array":
        xyz, nrm = cube_array(tt.size, tt.centre or [0.0, 0.0, 0.0], tt.with_centre is not False)
        check_design_size(ctx, doc, mesh, cameras, len(xyz), n_triangles, "[targets] layout = 'cube_array'")
    else:
        check_design_size(ctx, doc, mesh, cameras, tt.count, n_triangles, f"[targets] count = {tt.count}")
        xyz, nrm = random_targets(mesh, tt.count, doc.design.seed)
    if len(xyz) == 0:
        ctx.fail("[targets]", "the layout gives no targets (spacing larger than the faces?)")
    return Targets([str(i + 1) for i in range(len(xyz))], xyz, nrm, tt.diameter)


def planned_station_count(doc: DesignFile, cameras: dict, mesh: trimesh.Trimesh) -> int:
    """How many stations ``[[ring]]``, ``[[normal]]``, ``[aerial]`` and ``[[station]]``
    make, counted before they are made (an aerial block over the object's extent: the
    targets lie on it, so theirs is no larger)."""
    n = sum(r.n for r in doc.ring) + sum(r.n for r in doc.normal) + len(doc.station)
    if doc.aerial is not None:
        a = doc.aerial
        cam = cameras[a.camera or next(iter(cameras))].camera
        fw, fh = cam.format_mm
        ext = np.ptp(mesh.vertices, axis=0)
        H = a.flying_height
        nx, ny, _, _ = st_gen.aerial_grid(a.ground_size or [float(ext[0]), float(ext[1])],
                                          (fw * H / cam.c, fh * H / cam.c), a.overlap, a.sidelap)
        n += nx * ny
    return n


def check_design_size(ctx: TomlFields, doc: DesignFile, mesh: trimesh.Trimesh, cameras: dict, n_targets: float,
                      n_triangles: int, source: str) -> None:
    """Refuse a design whose targets or visibility (targets x stations) would exceed
    the memory limit (``adjust.size_limits``), before any of it is allocated. (The
    pre-analysis checks its adjustment once it knows which targets are seen.)"""
    n_st = planned_station_count(doc, cameras, mesh)
    vis = size_limits.visibility_bytes(n_st, n_targets, n_triangles, SIGHT_LINE_CHUNK)
    size_limits.check_size({"the targets": size_limits.targets_bytes(n_targets), "visibility": vis},
                           f"{source} gives {size_limits.format_count(n_targets)} targets x {n_st} stations",
                           str(ctx.path))


def ring_stations(r: RingTable, centre, default_camera: str, label: str) -> list:
    """The stations of one ``[[ring]]`` (or candidate ring)."""
    return st_gen.ring(r.n, r.convergence_deg, r.distance, r.centre or list(centre), r.axis, r.start_deg,
                       r.kappa_deg, r.camera or default_camera, label)


def hand_made_stations(ctx: TomlFields, doc: DesignFile, cameras: dict, xyz: np.ndarray) -> list:
    """The stations of every ``[[ring]]``, ``[[normal]]``, ``[aerial]`` and ``[[station]]``."""
    default = next(iter(cameras))
    centre = list(xyz.mean(axis=0))
    distances_apart(ctx, doc, centre)
    stations = [s for k, r in enumerate(doc.ring) for s in ring_stations(r, centre, default, f"R{k + 1}.")]
    for k, r in enumerate(doc.normal):
        stations += st_gen.normal_strip(r.n, r.base_distance_ratio, r.distance, r.centre or centre, r.axis,
                                        r.kappa_deg, r.camera or default, f"N{k + 1}.", r.direction)
    if doc.aerial is not None:
        a = doc.aerial
        cam = cameras[a.camera or default].camera
        fw, fh = cam.format_mm
        ext = np.ptp(xyz, axis=0)
        H = a.flying_height
        stations += st_gen.aerial_block(a.centre or centre, H, a.ground_size or [float(ext[0]), float(ext[1])],
                                        (fw * H / cam.c, fh * H / cam.c), a.overlap, a.sidelap, a.kappa_deg,
                                        a.camera or default, "A")
    for k, s in enumerate(doc.station):
        stations.append(st_gen.explicit(s.position, s.camera or default, s.atk_deg, s.opk_deg, s.look_at,
                                        s.kappa_deg or 0.0, s.label or f"S{k + 1}"))
    if not stations:
        ctx.fail("stations", "no stations: give [[ring]], [[normal]], [aerial] or [[station]]")
    return stations


def distances_apart(ctx: TomlFields, doc: DesignFile, centre) -> None:
    """A ring's or strip's stations lie ``distance`` from the point they look at: one so
    small beside the centre's coordinates that they coincide gives no direction."""
    tables = [("[[ring]]", doc.ring), ("[[normal]]", doc.normal),
              ("[[optimise.candidate_ring]]", doc.optimise.candidate_ring)]
    for name, rows in tables:
        for k, t in enumerate(rows):
            c = np.asarray(centre if t.centre is None else t.centre, float)
            if t.distance <= 1e-12 * max(float(np.linalg.norm(c)), 1.0):
                ctx.fail(f"{name} #{k + 1} field 'distance'", "too small to set the stations apart from the "
                                                              f"centre they look at, got {t.distance!r}")


def stations_outside(ctx: TomlFields, stations: list, meshes: list, xyz: np.ndarray):
    """No station may lie inside the object or an obstruction."""
    X0 = np.array([s.X0 for s in stations])
    far = 10 * float(np.ptp(np.concatenate([X0, xyz]), axis=0).max() + 1)
    for m in meshes:
        inside = points_inside(X0, m.triangles, far)
        if inside.any():
            ctx.fail(f"station {stations[int(np.argmax(inside))].label}", "lies inside the object or an obstruction")


def target_indices(ctx: TomlFields, where: str, ids: list, index: dict) -> np.ndarray:
    """Indices of target ids; an id that is not a target is an error at ``where``."""
    bad = [p for p in ids if p not in index]
    if bad:
        ctx.fail(where, f"unknown target '{bad[0]}'")
    return np.array([index[p] for p in ids], dtype=int)


def control_points(ctx: TomlFields, doc: DesignFile, index: dict, xyz: np.ndarray):
    """``[control]``: the control targets (by id, or spread over the array) and their
    sigma (None: held fixed)."""
    ct = doc.control
    if ct.points is not None:
        control = target_indices(ctx, "[control] field 'points'", ct.points, index)
    elif ct.count is not None:
        if ct.count > len(xyz):
            ctx.fail("[control] field 'count'", f"there are only {len(xyz)} targets, got {ct.count}")
        control = spread_subset(xyz, ct.count)
    else:
        control = np.zeros(0, int)
    return control, (None if ct.fixed or not len(control) else ct.sigma)


def scale_bars(ctx: TomlFields, doc: DesignFile, index: dict) -> list:
    """``[[scale_bar]]``: (target index, target index, sigma)."""
    bars = []
    for k, b in enumerate(doc.scale_bar):
        w = f"[[scale_bar]] #{k + 1}"
        i = target_indices(ctx, f"{w} field 'from'", [b.from_], index)[0]
        j = target_indices(ctx, f"{w} field 'to'", [b.to], index)[0]
        bars.append((int(i), int(j), b.sigma))
    return bars


def datum_options(ctx: TomlFields, doc: DesignFile, index: dict, control: np.ndarray, bars: list):
    """``[analysis]``: the datum (default control when there is any), held coordinates,
    the targets of inner constraints and the named subsets."""
    an = doc.analysis
    datum = an.datum or ("control" if len(control) else "free")
    if datum == "control" and not len(control) and not bars:
        ctx.fail("[analysis] field 'datum'", "'control' needs [control] points or scale bars")
    fixed = [(int(target_indices(ctx, "[analysis] field 'fixed'", [pid], index)[0]), axes) for pid, axes in an.fixed]
    if fixed and datum == "free":
        ctx.fail("[analysis] field 'fixed'", "held coordinates need datum 'minimal' or 'control'")
    inner = None if an.inner_points is None else target_indices(ctx, "[analysis] field 'inner_points'",
                                                                an.inner_points, index)
    subsets = {name: target_indices(ctx, f"[analysis] field 'subsets.{name}'", ids, index)
               for name, ids in an.subsets.items()}
    return datum, fixed, inner, subsets


def markers(doc: DesignFile) -> list:
    """``[[marker]]``: coded AprilTag 36h11 markers (id, centre, normal, up, size: the
    side of the black square, object units) placed on the object by the renderer."""
    out = []
    for m in doc.marker:
        n = np.asarray(m.normal)
        out.append({"id": m.id, "centre": np.asarray(m.centre), "normal": n / np.linalg.norm(n),
                    "up": np.asarray(m.up), "size": m.size})
    return out


def marker_corners(marker) -> np.ndarray:
    """World coordinates of a marker's four corners in OpenCV's order (top-left,
    top-right, bottom-right, bottom-left of the marker image)."""
    n = marker["normal"]
    right = np.cross(marker["up"], n) * -1.0
    right /= np.linalg.norm(right)
    up = np.cross(n, right)
    h = 0.5 * marker["size"]
    c = marker["centre"]
    return np.array([c - h * right + h * up, c + h * right + h * up, c + h * right - h * up, c - h * right - h * up])
