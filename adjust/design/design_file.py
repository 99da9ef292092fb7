"""The design file of ``kembla design`` (TOML, docs/design-file.md): object, targets,
cameras, stations, visibility limits, datum and analysis options. Relative paths are
relative to the file; every problem raises InputError naming file and field."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import trimesh

from ..camera import IO_NAMES
from ..errors import InputError
from ..tables import read_table
from ..toml_fields import TomlFields, load_toml
from . import objects, stations as st_gen
from .catalogue import CATALOGUE, CatalogueCamera, digital_camera
from .intersect import points_inside
from .targets import Targets, cube_array, grid_targets, random_targets, spread_subset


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

    @property
    def triangles(self) -> np.ndarray:
        meshes = [self.object_mesh] + self.obstructions
        return np.concatenate([m.triangles for m in meshes], axis=0)


def _camera(ctx, t, where) -> CatalogueCamera:
    if "catalogue" in t:
        name = t["catalogue"]
        if name not in CATALOGUE:
            ctx.fail(f"{where} field 'catalogue'", f"unknown camera '{name}' (known: {', '.join(CATALOGUE)})")
        cam = CATALOGUE[name]
        if "sigma_image_um" in t:
            cam = replace(cam, sigma_image_mm=ctx.number(t, "sigma_image_um", where, positive=True) / 1000)
    else:
        cam = digital_camera(str(t.get("id", "camera")), ctx.number(t, "c", where, positive=True),
                             int(ctx.number(t, "width_px", where, positive=True)),
                             int(ctx.number(t, "height_px", where, positive=True)),
                             ctx.number(t, "pixel_pitch_mm", where, positive=True),
                             ctx.number(t, "sigma_px", where, 0.1, positive=True))
    if "id" in t:
        cam = replace(cam, camera=replace(cam.camera, id=str(t["id"])))
    # interior orientation of the simulated camera: principal point and lens distortion
    io = {n: ctx.number(t, n, where) for n in IO_NAMES[1:] if n in t}
    if io:
        cam = replace(cam, camera=replace(cam.camera, **io))
    return cam


def _markers(ctx, doc) -> list:
    """``[[marker]]``: coded AprilTag 36h11 markers (id, centre, normal, up, size: the
    side of the black square, object units) placed on the object by the renderer."""
    out = []
    for k, m in enumerate(doc.get("marker", [])):
        w = f"[[marker]] #{k + 1}"
        n = ctx.vector(m, "normal", w)
        up = ctx.vector(m, "up", w, default=[0.0, 0.0, 1.0])
        if np.linalg.norm(n) == 0 or np.linalg.norm(np.cross(n, up)) < 1e-6:
            ctx.fail(w, "'normal' must be non-zero and not parallel to 'up'")
        out.append({"id": int(ctx.number(m, "id", w)), "centre": ctx.vector(m, "centre", w),
                    "normal": n / np.linalg.norm(n), "up": up, "size": ctx.number(m, "size", w, positive=True)})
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


def load_design(path) -> Design:
    path = Path(path)
    doc = load_toml(path)
    ctx = TomlFields(path)
    meta = doc.get("design", {})
    seed = int(meta.get("seed", 1))
    # cameras
    cam_tables = doc.get("camera")
    if cam_tables is None:
        ctx.fail("[camera]", "a camera is required")
    cam_tables = cam_tables if isinstance(cam_tables, list) else [cam_tables]
    cameras = {}
    for i, t in enumerate(cam_tables):
        c = _camera(ctx, t, f"[camera] #{i + 1}")
        cameras[c.camera.id] = c
    default_cam = next(iter(cameras))
    selfcal = tuple(doc.get("analysis", {}).get("self_calibration", []))
    if any(n not in IO_NAMES for n in selfcal):
        ctx.fail("[analysis] field 'self_calibration'", f"names must be from {', '.join(IO_NAMES)}")
    # object and obstructions
    if "object" not in doc:
        ctx.fail("[object]", "section is missing")
    mesh = objects.build(doc["object"], f"{path}: [object]", path.parent)
    obstructions = [objects.build(o, f"{path}: [[obstruction]] #{k + 1}", path.parent)
                    for k, o in enumerate(doc.get("obstruction", []))]
    # targets
    tt = doc.get("targets", {})
    diameter = ctx.number(tt, "diameter", "[targets]", positive=True)
    layout = tt.get("layout", "grid")
    if layout == "grid":
        xyz, nrm = grid_targets(mesh, ctx.number(tt, "spacing", "[targets]", positive=True),
                                float(tt.get("margin", diameter)), tt.get("facing"),
                                float(tt.get("max_angle_deg", 30.0)))
        ids = [str(i + 1) for i in range(len(xyz))]
    elif layout == "cube_array":
        xyz, nrm = cube_array(ctx.number(tt, "size", "[targets]", positive=True),
                              ctx.vector(tt, "centre", "[targets]", default=[0, 0, 0]), bool(tt.get("with_centre", True)))
        ids = [str(i + 1) for i in range(len(xyz))]
    elif layout == "random":
        xyz, nrm = random_targets(mesh, int(ctx.number(tt, "count", "[targets]", positive=True)), seed)
        ids = [str(i + 1) for i in range(len(xyz))]
    elif layout == "file":
        f = (path.parent / str(tt.get("file", ""))).resolve()
        tab = read_table(f, [("id", "id"), ("X", "float"), ("Y", "float"), ("Z", "float"),
                             ("nx", "float"), ("ny", "float"), ("nz", "float")])
        ids = list(tab["id"])
        xyz = np.stack([tab["X"], tab["Y"], tab["Z"]], 1)
        nrm = np.stack([tab["nx"], tab["ny"], tab["nz"]], 1)
        lens = np.linalg.norm(nrm, axis=1)
        if np.any(lens < 1e-9):
            raise InputError(f"{f}: fields 'nx, ny, nz': a target normal is zero")
        nrm = nrm / lens[:, None]
    else:
        ctx.fail("[targets] field 'layout'", f"must be grid, cube_array, random or file, got {layout!r}")
    if len(xyz) == 0:
        ctx.fail("[targets]", "the layout gives no targets (spacing larger than the faces?)")
    targets = Targets(ids, xyz, nrm, diameter)
    centre = xyz.mean(axis=0)
    # stations
    stations = []
    for k, r in enumerate(doc.get("ring", [])):
        w = f"[[ring]] #{k + 1}"
        stations += st_gen.ring(int(ctx.number(r, "n", w, positive=True)),
                                ctx.number(r, "convergence_deg", w, lo=0.0, hi=180.0),
                                ctx.number(r, "distance", w, positive=True),
                                ctx.vector(r, "centre", w, default=list(centre)), ctx.vector(r, "axis", w, default=[0, -1, 0]),
                                float(r.get("start_deg", 0.0)), r.get("kappa_deg", []), r.get("camera", default_cam),
                                f"R{k + 1}.")
    for k, r in enumerate(doc.get("normal", [])):
        w = f"[[normal]] #{k + 1}"
        stations += st_gen.normal_strip(int(ctx.number(r, "n", w, 2, positive=True)),
                                        ctx.number(r, "base_distance_ratio", w, positive=True),
                                        ctx.number(r, "distance", w, positive=True),
                                        ctx.vector(r, "centre", w, default=list(centre)),
                                        ctx.vector(r, "axis", w, default=[0, -1, 0]), r.get("kappa_deg", []),
                                        r.get("camera", default_cam), f"N{k + 1}.",
                                        ctx.vector(r, "direction", w) if "direction" in r else None)
    if "aerial" in doc:
        a = doc["aerial"]
        w = "[aerial]"
        cam = cameras[a.get("camera", default_cam)].camera
        H = ctx.number(a, "flying_height", w, positive=True)
        fw, fh = cam.format_mm
        ext = np.ptp(xyz, axis=0)
        stations += st_gen.aerial_block(ctx.vector(a, "centre", w, default=list(centre)), H,
                                        a.get("ground_size", [float(ext[0]), float(ext[1])]),
                                        (fw * H / cam.c, fh * H / cam.c), ctx.number(a, "overlap", w, 0.6, lo=0, hi=1),
                                        ctx.number(a, "sidelap", w, 0.2, lo=-1, hi=1), a.get("kappa_deg", []),
                                        a.get("camera", default_cam), "A")
    for k, s in enumerate(doc.get("station", [])):
        w = f"[[station]] #{k + 1}"
        if not any(key in s for key in ("atk_deg", "opk_deg", "look_at")):
            ctx.fail(w, "give 'atk_deg', 'opk_deg' or 'look_at'")
        stations.append(st_gen.explicit(ctx.vector(s, "position", w), s.get("camera", default_cam),
                                        s.get("atk_deg"), s.get("opk_deg"),
                                        s.get("look_at"), float(s.get("kappa_deg", 0.0)), s.get("label", f"S{k + 1}")))
    if not stations:
        ctx.fail("stations", "no stations: give [[ring]], [[normal]], [aerial] or [[station]]")
    for s in stations:
        if s.camera not in cameras:
            ctx.fail(f"station {s.label} field 'camera'", f"unknown camera '{s.camera}'")
    X0 = np.array([s.X0 for s in stations])
    meshes = [mesh] + obstructions
    far = 10 * float(np.ptp(np.concatenate([X0, xyz]), axis=0).max() + 1)
    for m in meshes:
        inside = points_inside(X0, m.triangles, far)
        if inside.any():
            ctx.fail(f"station {stations[int(np.argmax(inside))].label}", "lies inside the object or an obstruction")
    # control and scale bars
    ct = doc.get("control", {})
    index = {t: k for k, t in enumerate(ids)}
    if "points" in ct:
        bad = [p for p in ct["points"] if str(p) not in index]
        if bad:
            ctx.fail("[control] field 'points'", f"unknown target '{bad[0]}'")
        control = np.array([index[str(p)] for p in ct["points"]], dtype=int)
    elif "count" in ct:
        control = spread_subset(xyz, int(ctx.number(ct, "count", "[control]", positive=True)))
    else:
        control = np.zeros(0, int)
    control_sigma = None if ct.get("fixed", False) else (ctx.number(ct, "sigma", "[control]", positive=True)
                                                          if len(control) else None)
    bars = []
    for k, b in enumerate(doc.get("scale_bar", [])):
        w = f"[[scale_bar]] #{k + 1}"
        for end in ("from", "to"):
            if str(b.get(end, "")) not in index:
                ctx.fail(f"{w} field '{end}'", f"unknown target '{b.get(end)}'")
        bars.append((index[str(b["from"])], index[str(b["to"])], ctx.number(b, "sigma", w, positive=True)))
    an = doc.get("analysis", {})
    datum = an.get("datum", "control" if len(control) else "free")
    if datum not in ("free", "minimal", "control"):
        ctx.fail("[analysis] field 'datum'", "must be free, minimal or control")
    if datum == "control" and not len(control) and not bars:
        ctx.fail("[analysis] field 'datum'", "'control' needs [control] points or scale bars")
    fixed = []
    for entry in an.get("fixed", []):
        if not (isinstance(entry, list) and len(entry) == 2 and str(entry[0]) in index
                and str(entry[1]) and set(str(entry[1])) <= set("XYZ")):
            ctx.fail("[analysis] field 'fixed'", f"entries must be [target id, 'XYZ'], got {entry!r}")
        fixed.append((index[str(entry[0])], str(entry[1])))
    inner = None
    if "inner_points" in an:
        bad = [p for p in an["inner_points"] if str(p) not in index]
        if bad:
            ctx.fail("[analysis] field 'inner_points'", f"unknown target '{bad[0]}'")
        inner = np.array([index[str(p)] for p in an["inner_points"]], dtype=int)
    subsets = {}
    for name, pts in an.get("subsets", {}).items():
        bad = [p for p in pts if str(p) not in index]
        if bad:
            ctx.fail(f"[analysis.subsets] field '{name}'", f"unknown target '{bad[0]}'")
        subsets[name] = np.array([index[str(p)] for p in pts], dtype=int)
    if fixed and datum == "free":
        ctx.fail("[analysis] field 'fixed'", "held coordinates need datum 'minimal' or 'control'")
    vis = doc.get("visibility", {})
    for key in ("margin_px", "min_diameter_px"):
        if key in vis and ctx.number(vis, key, "[visibility]") < 0:
            ctx.fail(f"[visibility] field '{key}'", f"must not be negative, got {vis[key]!r}")
    if "max_incidence_deg" in vis:
        ctx.number(vis, "max_incidence_deg", "[visibility]", lo=0.0, hi=180.0)
    diameter_D = ctx.number(an, "diameter", "[analysis]", positive=True) if "diameter" in an else None
    cands = []
    opt = doc.get("optimise", {})
    for k, r in enumerate(opt.get("candidate_ring", [])):
        w = f"[[optimise.candidate_ring]] #{k + 1}"
        cands += st_gen.ring(int(ctx.number(r, "n", w, positive=True)), ctx.number(r, "convergence_deg", w, lo=0, hi=180),
                             ctx.number(r, "distance", w, positive=True), ctx.vector(r, "centre", w, default=list(centre)),
                             ctx.vector(r, "axis", w, default=[0, -1, 0]), float(r.get("start_deg", 0.0)),
                             r.get("kappa_deg", []), r.get("camera", default_cam), f"C{k + 1}.")
    criterion = {"measure": opt.get("measure", "sigma_c_mm"), "target": opt.get("target")}
    if criterion["measure"] not in ("sigma_c_mm", "worst_point_mm", "lambda_max"):
        ctx.fail("[optimise] field 'measure'", "must be sigma_c_mm, worst_point_mm or lambda_max")
    return Design(path, str(meta.get("name", path.stem)), str(meta.get("units", "m")), seed, cameras, selfcal,
                  mesh, obstructions, targets, stations, control, control_sigma, bars, datum,
                  float(vis.get("margin_px", 10.0)), float(vis.get("max_incidence_deg", 75.0)),
                  float(vis.get("min_diameter_px", 0.0)), bool(vis.get("all_visible", False)),
                  bool(an.get("noise", True)), fixed, inner, subsets, cands, criterion, diameter_D,
                  _markers(ctx, doc))
