"""The project file of ``kembla adjust`` (TOML, docs/project-file.md).

Builds a :class:`~adjust.network.Network`, approximate values, the datum and solver
options from a project file. The file is validated first against its schema
(``adjust.project_schema``: every table, key and value); the builders below read the
data files it names and check what needs them (ids that exist). Relative paths are
relative to the project file. Every problem raises :class:`~adjust.errors.InputError`
naming the file and the field.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .bundle import SolverOptions
from .camera import camera_of_model
from .datum import DatumSpec
from .errors import InputError
from .network import FIXED, FREE, WEIGHTED, CameraSetup, Network, State
from .project_schema import CameraTable, ProjectFile
from .rotation import rotation_from_atk, rotation_from_opk
from .schema import validate
from .size_limits import check_network_size
from .tables import first_row, is_number, read_table, refuse_repeats, refuse_unknown, shown
from .toml_fields import TomlFields, load_toml


@dataclass
class Project:
    path: Path
    net: Network
    initial_known: np.ndarray        # (n_points, 3) known approximate coordinates
    known: np.ndarray                # (n_points,) bool
    initial_eo: tuple | None         # (R, X0, given) when [exterior] gives some images (given: bool mask)
    datum: DatumSpec
    solver: SolverOptions
    space: str = "image"
    covariance: str = "a_posteriori"
    joint_points: list = field(default_factory=list)
    check_points: dict = field(default_factory=dict)
    units: str = "m"
    distance_pairs: list = field(default_factory=list)
    reliability: dict = field(default_factory=dict)   # [reliability] (docs/project-file.md)
    variance_components: dict | None = None            # [variance_components], None: not estimated
    warnings: list = field(default_factory=list)       # lines about inputs read but not used
    image_paths: dict = field(default_factory=dict)    # image id -> path as the [images] file gives it
    frame: object = None   # adjust.geocentric.ControlFrame of [control] crs: the object frame is geocentric


@dataclass
class Observed:
    """The image observations and the images and points they index."""

    file: Path
    table: dict                    # read_table's columns of the observation file
    cov_px: np.ndarray | None      # (n, 2, 2) when the file gives full covariances
    image_ids: list
    image_camera: np.ndarray       # camera index of each image
    point_ids: list
    point_index: dict              # point id -> index
    obs_image: np.ndarray
    obs_point: np.ndarray

    def index_of(self, ctx: TomlFields, where: str, point_id: str) -> int:
        """The index of an observed point; another id is an error at ``where``."""
        if point_id not in self.point_index:
            ctx.fail(where, f"point '{point_id}' is not observed")
        return self.point_index[point_id]


@dataclass
class ControlConstraints:
    """Weighted control points, held coordinates and check points from [control]."""

    point: np.ndarray
    xyz: np.ndarray
    cov: np.ndarray
    fixed: np.ndarray              # (n_points, 3) bool
    check_points: dict
    warnings: list = field(default_factory=list)


def load_project(path) -> Project:
    """Read and check a project file and the files it names."""
    path = Path(path)
    doc = validate(ProjectFile, load_toml(path), str(path))
    ctx = TomlFields(path)
    setups = [camera_setup(cam, cid) for cam, cid in zip(doc.camera, doc.camera_ids)]
    distorting = [s.camera.id for s in setups if s.camera.distorts]
    if doc.observations.space == "corrected" and distorting:
        ctx.fail("[observations]", f"field 'space': 'corrected' is the correcting models' residual space; camera "
                                   f"{distorting[0]} has a model that predicts the measurement itself (use 'image')")
    ofile, obs, cov_px = read_observations(ctx, doc)
    image_ids, img_cams, image_paths = read_images(ctx, doc, ofile, obs)
    frame = control_frame(doc)
    control = read_control(ctx, doc, frame)
    approx = read_points(ctx, doc, control, ofile, obs, frame)
    seen = index_observations(ofile, obs, cov_px, image_ids, img_cams, doc.camera_ids)
    observations_inside_formats(ofile, obs, seen, setups)
    known, known_xyz = known_coordinates(seen, approx, control)
    held = control_constraints(ctx, doc, control, seen, known_xyz)
    initial_eo, pos, att = exterior_orientation(ctx, doc, seen.image_ids, frame)
    d_pts, d_val, d_sig = distance_observations(ctx, doc, seen)
    datum, fixed = datum_definition(ctx, doc, seen, known, known_xyz, held.fixed, len(d_val) > 0)
    check_image_groups(ctx, doc, setups, seen)
    net = Network(setups, seen.image_ids, seen.image_camera, seen.point_ids, seen.obs_image, seen.obs_point,
                  np.stack([obs["x_px"], obs["y_px"]], 1), obs["sigma_px"] if cov_px is None else cov_px,
                  control_point=held.point, control_xyz=held.xyz, control_cov=held.cov, fixed_coordinates=fixed,
                  position_image=pos[0], position_xyz=pos[1], position_cov=pos[2],
                  attitude_image=att[0], attitude_R=att[1], attitude_sigma=att[2],
                  distance_points=np.array(d_pts, dtype=int).reshape(-1, 2),
                  distance_value=np.array(d_val), distance_sigma=np.array(d_sig),
                  residual_space=doc.observations.space)
    check_network_size(net, str(path))
    joint, pairs = output_points(ctx, doc, seen)
    return Project(path, net, known_xyz, known, initial_eo, datum,
                   SolverOptions(max_iterations=doc.solver.max_iterations, tolerance=doc.solver.tolerance),
                   doc.observations.space, doc.output.covariance, joint, held.check_points, doc.project.units,
                   pairs, doc.reliability.model_dump(), variance_components(doc),
                   unobserved_control(control, seen, doc) + held.warnings, image_paths, frame)


def unobserved_control(control: dict | None, seen: Observed, doc: ProjectFile) -> list[str]:
    """A warning naming the control points no image observes: a control file may list
    more points than a project uses, but a misspelt id costs a control point without a
    word otherwise."""
    if control is None:
        return []
    missing = [p for p in control["id"] if p not in seen.point_index]
    if not missing:
        return []
    more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
    return [f"warning: {len(missing)} control point(s) of {Path(doc.control.file).name} observed in no image: "
            f"{', '.join(missing[:5])}{more}; they take no part in the adjustment"]


def check_image_groups(ctx: TomlFields, doc: ProjectFile, setups: list, seen) -> None:
    """Each image group names images of its camera, and each image of a grouped camera
    is in a group."""
    for k, (t, setup) in enumerate(zip(doc.camera, setups)):
        if setup.image_groups is None:
            continue
        where = f"[[camera]] #{k + 1}"
        mine = {seen.image_ids[j] for j in np.flatnonzero(np.asarray(seen.image_camera) == k)}
        for image, group in setup.image_groups.items():
            if image not in mine:
                ctx.fail(where, f"field 'image_groups': group '{group}': image {image} is no observed image of "
                                f"camera {setup.camera.id}")
        missing = sorted(mine - set(setup.image_groups))
        if missing:
            ctx.fail(where, f"field 'image_groups': image {missing[0]} of camera {setup.camera.id} is in no group "
                            f"({len(missing)} image(s) are not)")


def camera_setup(t: CameraTable, cid: str) -> CameraSetup:
    """A ``[[camera]]`` table as a camera with the status of each interior parameter."""
    cam = camera_of_model(t.model, t.values(), width_px=t.width_px, height_px=t.height_px,
                          pixel_pitch_mm=t.pitch_mm, id=cid, name=t.name, r0_mm=t.r0_mm,
                          ap_spacing_mm=t.ap_spacing_mm or 0.0)
    names = cam.parameter_names
    status = np.full(len(names), FIXED)
    sigma = np.full(len(names), np.inf)
    for n in t.free:
        status[names.index(n)] = FREE
    for n, s in t.weighted.items():
        status[names.index(n)] = WEIGHTED
        sigma[names.index(n)] = s
    return CameraSetup(cam, status, sigma, t.per_image, t.image_groups, dict(t.group_ties))


COVARIANCE_COLUMNS = ("sigma_x_px", "sigma_y_px", "rho_xy")


def read_observations(ctx: TomlFields, doc: ProjectFile):
    """The observation file: its columns, and the 2x2 covariances when it names them."""
    ofile = ctx.existing_file(doc.observations.file, "[observations] field 'file'")
    cols = COVARIANCE_COLUMNS
    obs = read_table(ofile, [("image", "id"), ("point", "id"), ("x_px", "float"), ("y_px", "float"),
                             ("sigma_px", "float")] + [(c, "float") for c in cols],
                     optional=("sigma_px",) + cols, by_name_only=cols,
                     aliases={"x_px": ("x", "u"), "y_px": ("y", "v"), "sigma_px": ("sigma", "sxy")})
    cov_px = observation_covariances(ofile, obs) if any(c in obs for c in cols) else None
    if "sigma_px" in obs and doc.observations.sigma_px is not None:
        ctx.fail("[observations]", f"field 'sigma_px': {ofile.name} has its own sigma column; give one or the other")
    if "sigma_px" not in obs:
        if doc.observations.sigma_px is None:
            ctx.fail("[observations]", "field 'sigma_px' is missing (the file has no sigma column)")
        obs["sigma_px"] = np.full(len(obs["image"]), doc.observations.sigma_px)
    bad = np.flatnonzero(obs["sigma_px"] <= 0)
    if len(bad):
        raise InputError(f"{ofile}:{obs['_line'][bad[0]]}: field 'sigma_px': must be positive, "
                         f"got {obs['sigma_px'][bad[0]]:g}")
    lo, hi = SIGMA_PX_RANGE
    bad = np.flatnonzero((obs["sigma_px"] < lo) | (obs["sigma_px"] > hi))
    if len(bad):
        raise InputError(f"{ofile}:{obs['_line'][bad[0]]}: field 'sigma_px': {obs['sigma_px'][bad[0]]:g} px is not "
                         f"the precision of a measurement (between {lo:g} and {hi:g} px)")
    return ofile, obs, cov_px


SIGMA_PX_RANGE = (1e-6, 1e4)   # image sigmas beyond these are typing errors, not precisions


def observations_inside_formats(ofile, obs, seen, setups) -> None:
    """Every image observation within one format of its image (a measured point lies on
    the photograph: 0 <= u <= width; a format beside it is allowed for extrapolated marks)."""
    formats = np.array([[s.camera.width_px, s.camera.height_px] for s in setups], float)
    size = formats[np.asarray(seen.image_camera)[seen.obs_image]]
    uv = np.stack([obs["x_px"], obs["y_px"]], 1)
    outside = (uv < -size) | (uv > 2 * size)
    if outside.any():
        r, a = np.argwhere(outside)[0]
        field = ("x_px", "y_px")[a]
        raise InputError(f"{ofile}:{obs['_line'][r]}: field '{field}': {uv[r, a]:g} px lies outside image "
                         f"'{seen.image_ids[seen.obs_image[r]]}' (its format is {size[r, 0]:g} x {size[r, 1]:g} px)")


def observation_covariances(ofile: Path, obs: dict) -> np.ndarray:
    """(n, 2, 2) covariances from sigma_x_px, sigma_y_px and rho_xy; sets sigma_px to
    their mean."""
    missing = [c for c in COVARIANCE_COLUMNS if c not in obs]
    if missing:
        raise InputError(f"{ofile}: a 2x2 covariance needs the columns {', '.join(COVARIANCE_COLUMNS)}; "
                         f"missing {', '.join(missing)}")
    sx, sy, rho = obs["sigma_x_px"], obs["sigma_y_px"], obs["rho_xy"]
    bad = np.flatnonzero((sx <= 0) | (sy <= 0) | (np.abs(rho) >= 1))
    if len(bad):
        raise InputError(f"{ofile}:{obs['_line'][bad[0]]}: fields 'sigma_x_px', 'sigma_y_px', "
                         f"'rho_xy': sigmas must be positive and |rho| < 1")
    cov = np.zeros((len(sx), 2, 2))
    cov[:, 0, 0], cov[:, 1, 1] = sx**2, sy**2
    cov[:, 0, 1] = cov[:, 1, 0] = rho * sx * sy
    obs["sigma_px"] = np.sqrt(0.5 * (sx**2 + sy**2))
    return cov


def read_images(ctx: TomlFields, doc: ProjectFile, ofile: Path, obs: dict) -> tuple[list, list]:
    """Image ids, their camera ids and paths: from [images] file (every observed image
    must be listed there, with a camera that exists), else the observed images (no
    paths)."""
    default_cam = doc.images.camera if doc.images.camera is not None else doc.camera_ids[0]
    if doc.images.file is None:
        image_ids = list(dict.fromkeys(obs["image"]))
        return image_ids, [default_cam] * len(image_ids), {}
    ifile = ctx.existing_file(doc.images.file, "[images] field 'file'")
    imgs = read_table(ifile, [("id", "id"), ("path", "text"), ("camera", "id")], optional=("path", "camera"))
    refuse_repeats(ifile, imgs, "id", "image")
    image_ids = list(imgs["id"])
    img_cams = list(imgs.get("camera", [default_cam] * len(image_ids)))
    for k, c in enumerate(img_cams):
        if c not in doc.camera_ids:
            raise InputError(f"{ifile}:{imgs['_line'][k]}: field 'camera': unknown camera '{c}'")
    refuse_unknown(ofile, obs, "image", set(image_ids), lambda i: f"unknown image {shown(i)} (not in {ifile.name})")
    paths = {i: str(p) for i, p in zip(image_ids, imgs["path"]) if str(p)} if "path" in imgs else {}
    return image_ids, img_cams, paths


def control_frame(doc: ProjectFile):
    """The ``adjust.geocentric.ControlFrame`` of [control] crs, or None (Cartesian
    control in object units)."""
    if doc.control is None or doc.control.crs is None:
        return None
    from .geocentric import ControlFrame
    return ControlFrame(doc.control.crs)


def coordinate_aliases(frame, names=("X", "Y", "Z")) -> dict:
    """Header names of the coordinate columns besides X, Y, Z: the control CRS's own
    (lat_deg, lon_deg, h_m or E_m, N_m, h_m, as the points file in it is written)."""
    if frame is None:
        return {}
    spelt = ((("lat_deg", "lat", "latitude"), ("lon_deg", "lon", "longitude"), ("h_m", "h", "height"))
             if not frame.projected else (("E_m", "E", "easting"), ("N_m", "N", "northing"), ("h_m", "h", "height")))
    return dict(zip(names, spelt))


def to_object_frame(path: Path, table: dict, frame, names=("X", "Y", "Z")) -> None:
    """With [control] crs: the coordinate columns of ``table`` (coordinates of
    ``frame``) replaced by geocentric X, Y, Z, and ``_jacobian`` set to each row's
    ∂(X, Y, Z)/∂(the frame's covariance axes) (``adjust.geocentric``)."""
    if frame is None:
        return
    coords = np.stack([table[n] for n in names], 1)
    bad = np.flatnonzero(frame.outside(coords))
    if len(bad):
        k, line = bad[0], table["_line"][bad[0]]
        if not frame.projected:
            raise InputError(f"{path}:{line}: field '{names[0]}': latitude {coords[k, 0]:g}° lies outside "
                             f"[-90°, 90°] (with crs '{frame.name}', {names[0]} is the latitude)")
        raise InputError(f"{path}:{line}: fields '{names[0]}', '{names[1]}': ({coords[k, 0]:g}, {coords[k, 1]:g}) "
                         f"is no point that crs '{frame.name}' can invert")
    xyz, _ = frame.to_geocentric(coords)
    for n, column in zip(names, xyz.T):
        table[n] = column.copy()
    table["_jacobian"] = frame.jacobian(coords)


def read_control(ctx: TomlFields, doc: ProjectFile, frame=None) -> dict | None:
    """The control file's columns (id [, label], X, Y, Z [, sigma]), or None; with
    [control] crs, X, Y, Z converted to the geocentric frame (:func:`to_object_frame`)."""
    if doc.control is None:
        return None
    cfile = ctx.existing_file(doc.control.file, "[control] field 'file'")
    row = first_row(cfile)
    aliases = coordinate_aliases(frame)
    x_names = {"x", *(a.lower() for a in aliases.get("X", ()))}
    has_label = len(row) > 1 and not is_number(row[1]) and not x_names & {f.lower() for f in row}
    cols = [("id", "id")] + ([("label", "text")] if has_label else []) + [
        ("X", "float"), ("Y", "float"), ("Z", "float"), ("sigma", "float")]
    if (not has_label and len(row) == 5 and all(is_number(f) for f in row[1:])
            and doc.control.fixed):  # id, label, X, Y, Z or id, X, Y, Z, sigma?
        raise InputError(f"{cfile}: 5 numeric columns without a header: the second could be a label or the "
                         "fifth a sigma; name them in a header line (id, label, X, Y, Z or id, X, Y, Z, sigma)")
    control = read_table(cfile, cols, optional=("label", "sigma"),
                         aliases={"sigma": ("sxyz", "sigma_xyz", "sigma_m"), **aliases})
    refuse_repeats(cfile, control, "id", "control point")
    if "sigma" in control and doc.control.sigma is not None:
        ctx.fail("[control]", f"field 'sigma': {cfile.name} has its own sigma column; give one or the other")
    to_object_frame(cfile, control, frame)
    return control


def read_points(ctx: TomlFields, doc: ProjectFile, control: dict | None, ofile: Path, obs: dict,
                frame=None) -> dict | None:
    """Approximate coordinates from [points] (every observed point listed there or in
    the control file), or None; with [control] crs in that CRS, converted."""
    if doc.points is None:
        return None
    pfile = ctx.existing_file(doc.points.file, "[points] field 'file'")
    approx = read_table(pfile, [("id", "id"), ("X", "float"), ("Y", "float"), ("Z", "float")],
                        aliases={**coordinate_aliases(frame), "id": ("point",)})
    refuse_repeats(pfile, approx, "id", "point")
    to_object_frame(pfile, approx, frame)
    listed = set(approx["id"]) | (set(control["id"]) if control else set())
    unknown = [k for k, p in enumerate(obs["point"]) if p not in listed]
    if unknown:
        k = unknown[0]
        raise InputError(f"{ofile}:{obs['_line'][k]}: field 'point': unknown point {shown(obs['point'][k])} "
                         f"(not in {pfile.name} or the control file)")
    return approx


def index_observations(ofile: Path, obs: dict, cov_px, image_ids: list, img_cams: list, cam_ids: list) -> Observed:
    """Index the observations by image and point; a point observed twice in one image
    is an error; images never observed are left out."""
    image_index = {i: k for k, i in enumerate(image_ids)}
    point_ids = list(dict.fromkeys(obs["point"]))
    point_index = {p: k for k, p in enumerate(point_ids)}
    oi = np.array([image_index[i] for i in obs["image"]], dtype=int)
    op = np.array([point_index[p] for p in obs["point"]], dtype=int)
    pair = oi * len(point_ids) + op
    _, first, counts = np.unique(pair, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = first[np.argmax(counts > 1)]
        k2 = np.flatnonzero(pair == pair[dup])[1]
        raise InputError(f"{ofile}:{obs['_line'][k2]}: duplicated observation of point "
                         f"'{obs['point'][dup]}' in image '{obs['image'][dup]}' (also line {obs['_line'][dup]})")
    observed = np.zeros(len(image_ids), bool)
    observed[oi] = True
    if not observed.all():
        image_ids = [i for i, o in zip(image_ids, observed) if o]
        img_cams = [c for c, o in zip(img_cams, observed) if o]
        oi = (np.cumsum(observed) - 1)[oi]
    image_camera = np.array([cam_ids.index(c) for c in img_cams], dtype=int)
    return Observed(ofile, obs, cov_px, image_ids, image_camera, point_ids, point_index, oi, op)


def known_coordinates(seen: Observed, approx: dict | None, control: dict | None):
    """(known, xyz) of the observed points: from [points], then from the control file."""
    known = np.zeros(len(seen.point_ids), bool)
    xyz = np.zeros((len(seen.point_ids), 3))
    for table in (approx, control):
        if table is None:
            continue
        for k, p in enumerate(table["id"]):
            if p in seen.point_index:
                j = seen.point_index[p]
                known[j] = True
                xyz[j] = (table["X"][k], table["Y"][k], table["Z"][k])
    return known, xyz


def control_constraints(ctx: TomlFields, doc: ProjectFile, control: dict | None, seen: Observed,
                        known_xyz: np.ndarray) -> ControlConstraints:
    """With datum 'control': the observed control points held (fixed) or weighted
    (:func:`control_covariances`); with another datum they are check points."""
    n = len(seen.point_ids)
    out = ControlConstraints(np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((n, 3), bool), {})
    if control is None:
        return out
    sel = [k for k, p in enumerate(control["id"]) if p in seen.point_index]
    idx = np.array([seen.point_index[p] for p in control["id"][sel]], dtype=int)
    if doc.datum_type != "control":
        out.check_points = {seen.point_ids[j]: known_xyz[j] for j in idx}
        return out
    ct = doc.control
    hold = ct.fixed if ct.fixed is not None else ("sigma" not in control and ct.sigma is None
                                                  and ct.rounding_m is None)
    if hold:
        out.fixed[idx] = True
        return out
    out.point, out.xyz = idx, known_xyz[idx]
    out.cov = control_covariances(ctx, doc, control, sel)
    if ct.rounding_m is not None:
        from .units import METRES_PER_UNIT
        per_unit = 1.0 if ct.crs is not None else METRES_PER_UNIT[doc.project.units]
        out.warnings = shared_rounding_warnings(doc, control, sel, np.array(ct.rounding_m) / per_unit, per_unit)
    return out


def control_covariances(ctx: TomlFields, doc: ProjectFile, control: dict, sel: list) -> np.ndarray:
    """(n, 3, 3) covariances of the weighted control rows ``sel``: σ² + Δ²/12 per
    coordinate, independent (σ from the file's column or [control] sigma, Δ from
    rounding_m, ``adjust.geocentric.rounding_variance``), in the control CRS's metres
    and carried to the geocentric frame by each row's Jacobian (C_xyz = J C Jᵀ) when
    [control] crs is given, else in object units."""
    from .geocentric import propagate, rounding_variance
    from .units import METRES_PER_UNIT
    ct = doc.control
    if "sigma" in control:
        s = control["sigma"][sel]
    elif ct.sigma is not None:
        s = np.full(len(sel), ct.sigma)
    elif ct.rounding_m is not None:
        s = np.zeros(len(sel))   # the rounding alone weights the control
    else:
        ctx.fail("[control]", "field 'sigma' is missing (weighted control: the file has no sigma column)")
    rounding = np.zeros(3)
    if ct.rounding_m is not None:
        per_unit = 1.0 if ct.crs is not None else METRES_PER_UNIT[doc.project.units]
        steps = np.array(ct.rounding_m) / per_unit
        rounding = rounding_variance(steps)
    variances = s[:, None] ** 2 + rounding[None, :]
    if (s < 0).any() or (variances <= 0).any():
        ctx.fail("[control]", "control sigmas must be positive")
    local = variances[:, :, None] * np.eye(3)
    return propagate(control["_jacobian"][sel], local) if "_jacobian" in control else local


def control_axes_coordinates(doc: ProjectFile, control: dict, sel: list) -> np.ndarray:
    """The control rows ``sel`` in the axes their sigmas and rounding refer to: object
    coordinates, or with [control] crs the CRS's own, in metres — easting, northing and
    ellipsoidal height of a projection; east and north along the local level frame at
    the rows' mean and the ellipsoidal height for "geodetic" (a chord's up component would
    count the earth's curvature as relief: 0.5 km over 165 km)."""
    xyz = np.stack([control[n][sel] for n in ("X", "Y", "Z")], 1).astype(float)
    frame = control_frame(doc)
    if frame is None:
        return xyz
    coords, _ = frame.from_geocentric(xyz)
    if frame.projected:
        return coords
    J = control["_jacobian"][sel].mean(axis=0)
    level = np.linalg.solve(J, (xyz - xyz.mean(axis=0)).T).T
    return np.column_stack([level[:, :2], coords[:, 2]])


def shared_rounding_warnings(doc: ProjectFile, control: dict, sel: list, steps, per_unit) -> list[str]:
    """A warning per coordinate where many rounded control values share one grid value:
    if the points lie closer together than a step, their rounding errors are largely one
    common offset, which independent weights of step²/12 understate (``adjust.control_rounding``;
    the rounded values cannot show it). ``steps`` in object units."""
    from .control_rounding import largest_shared_value
    local = control_axes_coordinates(doc, control, sel)
    shared = largest_shared_value(local, steps)
    names = ("eastings", "northings", "heights") if doc.control.crs is not None else ("X", "Y", "Z")
    n = len(local)
    return [f"warning: {shared[a]} of the {n} control {names[a]} share one value on the {steps[a] * per_unit:g} m "
            f"rounding grid: where they lie closer together than a step their rounding errors are largely one "
            f"common offset, which weights of step²/12 each understate up to {shared[a]} times for their mean, "
            f"and the predicted precision is then optimistic (docs/geocentric-frame.md)"
            for a in range(3) if shared[a] >= 3 and 4 * shared[a] >= n]


ANGLE_COLUMNS = {"omega_phi_kappa": (("omega_deg", "phi_deg", "kappa_deg"), rotation_from_opk),
                 "azimuth_tilt_kappa": (("azimuth_deg", "tilt_deg", "kappa_deg"), rotation_from_atk)}


def _check_exterior_rows(ctx: TomlFields, efile, eo: dict, image_ids: list, observed_flag: bool) -> None:
    """Every row of the [exterior] file orients an observed image, once; observed
    orientations need their sigma columns."""
    refuse_repeats(efile, eo, "image", "image")
    refuse_unknown(efile, eo, "image", set(image_ids),
                   lambda i: f"image {shown(i)} is not observed (an orientation for no image: a typing error?)")
    if observed_flag and "sigma_xyz" not in eo and "sigma_deg" not in eo:
        ctx.fail("[exterior]", f"field 'observed': true needs the columns sigma_xyz and sigma_deg in {efile.name}")


def exterior_orientation(ctx: TomlFields, doc: ProjectFile, image_ids: list, frame=None):
    """[exterior]: approximate orientations (R, X0, given) of the images the file lists
    (``given`` marks them; the others are resected, ``adjust.initial_values``), and,
    when ``observed``, the weighted position and attitude observations. With [control]
    crs, X0 is in that CRS and the angles relative to the local east-north-up frame at
    the projection centre (:func:`exterior_in_frame`)."""
    pos = (np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3, 3)))
    att = (np.zeros(0, int), np.zeros((0, 3, 3)), np.zeros((0, 3)))
    et = doc.exterior
    if et is None:
        return None, pos, att
    efile = ctx.existing_file(et.file, "[exterior] field 'file'")
    names, to_matrix = ANGLE_COLUMNS[et.angles]
    eo = read_table(efile, [("image", "id"), ("X0", "float"), ("Y0", "float"), ("Z0", "float")]
                    + [(n, "float") for n in names] + [("sigma_xyz", "float"), ("sigma_deg", "float")],
                    optional=("sigma_xyz", "sigma_deg"))
    _check_exterior_rows(ctx, efile, eo, image_ids, et.observed)
    level = exterior_in_frame(efile, eo, frame)
    R = np.tile(np.eye(3), (len(image_ids), 1, 1))
    X0 = np.zeros((len(image_ids), 3))
    local = {i: k for k, i in enumerate(image_ids)}
    rows = [k for k, i in enumerate(eo["image"]) if i in local]
    j = np.array([local[eo["image"][k]] for k in rows], dtype=int)
    X0[j] = np.stack([eo["X0"], eo["Y0"], eo["Z0"]], 1)[rows]
    R[j] = to_matrix(*(np.radians(eo[n][rows]) for n in names)) @ level[rows]
    given = np.zeros(len(image_ids), bool)
    given[j] = True
    initial = (R, X0, given) if given.any() else None
    if et.observed and "sigma_xyz" in eo:
        s = eo["sigma_xyz"][rows]
        if (s <= 0).any():
            raise InputError(f"{efile}: field 'sigma_xyz': must be positive")
        J = eo["_jacobian"][rows] if "_jacobian" in eo else np.broadcast_to(np.eye(3), (len(rows), 3, 3))
        pos = (j, X0[j], s[:, None, None] ** 2 * np.einsum("kab,kcb->kac", J, J))   # σ² J Jᵀ
    if et.observed and "sigma_deg" in eo:
        s = np.radians(eo["sigma_deg"][rows])
        if (s <= 0).any():
            raise InputError(f"{efile}: field 'sigma_deg': must be positive")
        att = (j, R[j], np.repeat(s[:, None], 3, axis=1))
    return initial, pos, att


def exterior_in_frame(efile: Path, eo: dict, frame) -> np.ndarray:
    """With [control] crs: X0, Y0, Z0 of the [exterior] rows converted to the geocentric
    frame (:func:`to_object_frame`), and each row's local level frame A (rows east,
    north, up at the projection centre, ``adjust.geocentric.local_axes``): the file's
    angles give R_cam_local, and R_cam_world = R_cam_local A. Without crs, identities."""
    if frame is None:
        return np.broadcast_to(np.eye(3), (len(eo["image"]), 3, 3))
    from .geocentric import local_axes
    given = np.stack([eo["X0"], eo["Y0"], eo["Z0"]], 1)
    to_object_frame(efile, eo, frame, ("X0", "Y0", "Z0"))   # refuses what is no point of the CRS
    lat, lon, _ = frame.geodetic(given)
    return local_axes(lat, lon)


def distance_observations(ctx: TomlFields, doc: ProjectFile, seen: Observed):
    """[[distance]]: scale bars between observed points: (point pairs, lengths, sigmas)."""
    pts, val, sig = [], [], []
    for k, d in enumerate(doc.distance):
        where = f"[[distance]] #{k + 1}"
        if d.from_ == d.to:
            ctx.fail(where, f"field 'to': '{d.to}' is also 'from': a distance needs two points")
        pts.append((seen.index_of(ctx, f"{where} field 'from'", d.from_),
                    seen.index_of(ctx, f"{where} field 'to'", d.to)))
        val.append(d.length)
        sig.append(d.sigma)
    return pts, val, sig


def datum_definition(ctx: TomlFields, doc: ProjectFile, seen: Observed, known: np.ndarray, known_xyz: np.ndarray,
                     fixed: np.ndarray, scale_defined: bool) -> tuple[DatumSpec, np.ndarray]:
    """The datum: inner constraints (over [datum] points, or all), the held
    coordinates of minimal constraints ([datum] fixed, or chosen), added to ``fixed``,
    or a held image (``held_image_datum``)."""
    dt, kind = doc.datum, doc.datum_type
    inner = None
    if kind == "free" and dt.points is not None:
        inner = np.array([seen.index_of(ctx, "[datum] field 'points'", p) for p in dt.points], dtype=int)
    if kind == "minimal" and dt.fixed is None:
        fixed = fixed | auto_minimal_constraints(known_xyz, known, seen.obs_point, scale_defined)
    elif kind == "minimal":
        fixed = fixed.copy()
        for pid, axes in dt.fixed:
            j = seen.index_of(ctx, "[datum] field 'fixed'", pid)
            for ax in axes:
                fixed[j, "XYZ".index(ax)] = True
        if not known[fixed.any(axis=1)].all():
            ctx.fail("[datum] field 'fixed'", "fixed points need coordinates ([points] or [control])")
    if kind == "image":
        return held_image_datum(ctx, doc, seen), fixed
    return DatumSpec("free" if kind == "free" else "control", inner), fixed


def held_image_datum(ctx: TomlFields, doc: ProjectFile, seen: Observed) -> DatumSpec:
    """[datum] type "image": the held image and the image and coordinate held for
    scale (``adjust.datum.held_exterior``), the ids among the observed images."""
    from .schema import nearest
    where = {i: k for k, i in enumerate(seen.image_ids)}

    def index(name):
        image = getattr(doc.datum, name)
        if image is None:
            return None
        if image not in where:
            near = nearest(image, seen.image_ids)
            hint = f"did you mean '{near}'?" if near else f"observed: {', '.join(seen.image_ids[:5])}" + \
                (f" and {len(seen.image_ids) - 5} more" if len(seen.image_ids) > 5 else "")
            ctx.fail(f"[datum] field '{name}'", f"image '{image}' is not observed ({hint})")
        return where[image]
    axis = doc.datum.scale_coordinate
    return DatumSpec("image", image=index("image"), scale_image=index("scale_image"),
                     scale_axis=None if axis is None else "XYZ".index(axis))


def output_points(ctx: TomlFields, doc: ProjectFile, seen: Observed) -> tuple[list, list]:
    """[output]: the points whose joint covariance is written, and the point pairs whose
    adjusted distances are."""
    joint = [p for p in doc.output.joint_points if seen.index_of(ctx, "[output] field 'joint_points'", p) >= 0]
    same = [a for a, b in doc.output.distances if a == b]
    if same:
        ctx.fail("[output]", f"field 'distances': ['{same[0]}', '{same[0]}'] is one point, not a distance")
    pairs = [(seen.index_of(ctx, "[output] field 'distances'", a), seen.index_of(ctx, "[output] field 'distances'", b))
             for a, b in doc.output.distances]
    return joint, pairs


def variance_components(doc: ProjectFile) -> dict | None:
    """[variance_components] (``adjust.variance_components``): the groupings, the least
    redundancy a group needs, the tolerance and the iteration limit; None when absent."""
    v = doc.variance_components
    return None if v is None else {"by": tuple(v.by), "min_redundancy": v.min_redundancy,
                                   "tolerance": v.tolerance, "max_iterations": v.max_iterations}


def auto_minimal_constraints(xyz: np.ndarray, known: np.ndarray, obs_point: np.ndarray,
                             scale_defined: bool) -> np.ndarray:
    """Choose the coordinates to hold for minimal constraints: all of point 1 (the
    known point with most rays), of point 2 (the known point farthest from it: all
    three, or two when a distance observation defines scale) and one coordinate of
    point 3 (farthest from the line 1-2, the axis along the normal of the plane 1-2-3)."""
    rays = np.bincount(obs_point, minlength=len(xyz)) * known
    if known.sum() < 3:
        raise InputError("datum 'minimal' needs approximate coordinates of at least three points")
    p1 = int(np.argmax(rays))
    d = np.linalg.norm(xyz - xyz[p1], axis=1) * known
    p2 = int(np.argmax(d))
    u = (xyz[p2] - xyz[p1]) / np.linalg.norm(xyz[p2] - xyz[p1])
    off = xyz - xyz[p1]
    perp = np.linalg.norm(off - np.outer(off @ u, u), axis=1) * known
    p3 = int(np.argmax(perp))
    fixed = np.zeros((len(xyz), 3), bool)
    fixed[p1] = True
    fixed[p2] = True
    if scale_defined:
        fixed[p2, int(np.argmax(np.abs(u)))] = False
    normal = np.cross(u, xyz[p3] - xyz[p1])
    fixed[p3, int(np.argmax(np.abs(normal)))] = True
    return fixed


def initial_state(project: Project) -> State:
    """Approximate values: the given orientations ([exterior], for all or some images),
    resection of the other images and intersection (``adjust.initial_values``)."""
    from .initial_values import approximate_orientations
    from .diagnostics import structural_check
    net = project.net
    structural_check(net)
    io = net.block_prior()[0]
    return approximate_orientations(net, project.initial_known, project.known, io, given=project.initial_eo)
