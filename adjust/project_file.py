"""The project file of ``kembla adjust`` (TOML, docs/project-file.md).

Builds a :class:`~adjust.network.Network`, approximate values, the datum and solver
options from a project file. Relative paths are relative to the project file. Every
problem raises :class:`~adjust.errors.InputError` naming the file and the field.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .bundle import SolverOptions
from .camera import IO_NAMES, Camera
from .datum import DatumSpec
from .errors import InputError
from .network import FIXED, FREE, WEIGHTED, CameraSetup, Network, State
from .rotation import rotation_from_atk, rotation_from_opk
from .tables import first_row, is_number, read_table
from .toml_fields import TomlFields, load_toml


@dataclass
class Project:
    path: Path
    net: Network
    initial_known: np.ndarray        # (n_points, 3) known approximate coordinates
    known: np.ndarray                # (n_points,) bool
    initial_eo: tuple | None         # (R, X0) when given for every image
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


def _camera(ctx: TomlFields, i: int, t: dict) -> CameraSetup:
    where = f"[[camera]] #{i + 1}"
    cid = str(t.get("id", f"camera{i + 1}"))
    w = ctx.number(t, "width_px", where, positive=True)
    h = ctx.number(t, "height_px", where, positive=True)
    if "pixel_pitch_mm" in t:
        pp = t["pixel_pitch_mm"]
        pp = [pp, pp] if isinstance(pp, (int, float)) else pp
        if not (isinstance(pp, list) and len(pp) == 2 and all(isinstance(x, (int, float)) and x > 0 for x in pp)):
            ctx.fail(f"{where} field 'pixel_pitch_mm'", "must be a positive number or [px, py]")
        pitch = (float(pp[0]), float(pp[1]))
    elif "sensor_mm" in t:
        s = t["sensor_mm"]
        if not (isinstance(s, list) and len(s) == 2 and all(isinstance(x, (int, float)) and x > 0 for x in s)):
            ctx.fail(f"{where} field 'sensor_mm'", "must be [width, height] in mm")
        pitch = (s[0] / w, s[1] / h)
    else:
        ctx.fail(where, "give 'pixel_pitch_mm' or 'sensor_mm'")
    vals = {n: ctx.number(t, n, where, default=0.0) for n in IO_NAMES[1:]}
    c = ctx.number(t, "c", where, positive=True)
    cam = Camera(c=c, width_px=int(w), height_px=int(h), pixel_pitch_mm=pitch, id=cid,
                 name=str(t.get("name", "")), **vals)
    status = np.full(10, FIXED)
    sigma = np.full(10, np.inf)
    free = t.get("free", [])
    if not isinstance(free, list) or any(n not in IO_NAMES for n in free):
        ctx.fail(f"{where} field 'free'", f"must be a list of names from {', '.join(IO_NAMES)}")
    for n in free:
        status[IO_NAMES.index(n)] = FREE
    weighted = t.get("weighted", {})
    if not isinstance(weighted, dict):
        ctx.fail(f"{where} field 'weighted'", "must be a table name -> sigma")
    for n, s in weighted.items():
        if n not in IO_NAMES:
            ctx.fail(f"{where} field 'weighted'", f"unknown parameter '{n}'")
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not s > 0:
            ctx.fail(f"{where} field 'weighted.{n}'", f"sigma must be positive, got {s!r}")
        status[IO_NAMES.index(n)] = WEIGHTED
        sigma[IO_NAMES.index(n)] = float(s)
    return CameraSetup(cam, status, sigma, bool(t.get("per_image", False)))


def load_project(path) -> Project:
    path = Path(path)
    doc = load_toml(path)
    ctx = TomlFields(path)
    cams = doc.get("camera")
    if not isinstance(cams, list) or not cams:
        ctx.fail("[[camera]]", "at least one camera is required")
    setups = [_camera(ctx, i, t) for i, t in enumerate(cams)]
    cam_ids = [s.camera.id for s in setups]
    if len(set(cam_ids)) != len(cam_ids):
        ctx.fail("[[camera]] field 'id'", "camera ids must be unique")

    # observations
    ot = doc.get("observations")
    if not isinstance(ot, dict):
        ctx.fail("[observations]", "section is missing")
    ofile = ctx.file(ot, "file", "[observations]")
    cov_cols = ("sigma_x_px", "sigma_y_px", "rho_xy")
    obs = read_table(ofile, [("image", "id"), ("point", "id"), ("x_px", "float"), ("y_px", "float"),
                             ("sigma_px", "float")] + [(c, "float") for c in cov_cols],
                     optional=("sigma_px",) + cov_cols, by_name_only=cov_cols,
                     aliases={"x_px": ("x", "u"), "y_px": ("y", "v"), "sigma_px": ("sigma", "sxy")})
    cov_px = None
    if any(c in obs for c in cov_cols):
        missing = [c for c in cov_cols if c not in obs]
        if missing:
            raise InputError(f"{ofile}: a 2x2 covariance needs the columns {', '.join(cov_cols)}; "
                             f"missing {', '.join(missing)}")
        sx, sy, rho = obs["sigma_x_px"], obs["sigma_y_px"], obs["rho_xy"]
        bad = np.flatnonzero((sx <= 0) | (sy <= 0) | (np.abs(rho) >= 1))
        if len(bad):
            raise InputError(f"{ofile}:{obs['_line'][bad[0]]}: fields 'sigma_x_px', 'sigma_y_px', "
                             f"'rho_xy': sigmas must be positive and |rho| < 1")
        cov_px = np.zeros((len(sx), 2, 2))
        cov_px[:, 0, 0], cov_px[:, 1, 1] = sx**2, sy**2
        cov_px[:, 0, 1] = cov_px[:, 1, 0] = rho * sx * sy
        obs["sigma_px"] = np.sqrt(0.5 * (sx**2 + sy**2))
    if "sigma_px" not in obs:
        sig = ctx.number(ot, "sigma_px", "[observations]")
        obs["sigma_px"] = np.full(len(obs["image"]), sig)
    bad = np.flatnonzero(obs["sigma_px"] <= 0)
    if len(bad):
        raise InputError(f"{ofile}:{obs['_line'][bad[0]]}: field 'sigma_px': must be positive, "
                         f"got {obs['sigma_px'][bad[0]]:g}")
    space = ot.get("space", "image")
    if space not in ("image", "corrected"):
        ctx.fail("[observations] field 'space'", "must be 'image' or 'corrected'")

    # images
    it = doc.get("images", {})
    default_cam = it.get("camera", cam_ids[0])
    if default_cam not in cam_ids:
        ctx.fail("[images] field 'camera'", f"unknown camera '{default_cam}'")
    if "file" in it:
        ifile = ctx.file(it, "file", "[images]")
        imgs = read_table(ifile, [("id", "id"), ("path", "text"), ("camera", "id")], optional=("path", "camera"))
        image_ids = list(imgs["id"])
        if len(set(image_ids)) != len(image_ids):
            dup = next(i for i in image_ids if image_ids.count(i) > 1)
            raise InputError(f"{ifile}: field 'id': image '{dup}' listed twice")
        img_cams = list(imgs.get("camera", [default_cam] * len(image_ids)))
        for k, c in enumerate(img_cams):
            if c not in cam_ids:
                raise InputError(f"{ifile}:{imgs['_line'][k]}: field 'camera': unknown camera '{c}'")
        known_images = set(image_ids)
        unknown = [k for k, i in enumerate(obs["image"]) if i not in known_images]
        if unknown:
            k = unknown[0]
            raise InputError(f"{ofile}:{obs['_line'][k]}: field 'image': unknown image '{obs['image'][k]}' "
                             f"(not in {ifile.name})")
    else:
        image_ids = list(dict.fromkeys(obs["image"]))
        img_cams = [default_cam] * len(image_ids)
    image_index = {i: k for k, i in enumerate(image_ids)}

    # points: observed ids, control, approximations
    ct = doc.get("control")
    control = None
    if ct is not None:
        cfile = ctx.file(ct, "file", "[control]")
        row = first_row(cfile)
        has_label = len(row) > 1 and not is_number(row[1]) and "x" not in [f.lower() for f in row]
        cols = [("id", "id")] + ([("label", "text")] if has_label else []) + [
            ("X", "float"), ("Y", "float"), ("Z", "float"), ("sigma", "float")]
        control = read_table(cfile, cols, optional=("label", "sigma"),
                             aliases={"sigma": ("sxyz", "sigma_xyz")})
        if len(set(control["id"])) != len(control["id"]):
            raise InputError(f"{cfile}: field 'id': a control point is listed twice")
    pt_approx = None
    pt_table = doc.get("points")
    if pt_table is not None:
        pfile = ctx.file(pt_table, "file", "[points]")
        pt_approx = read_table(pfile, [("id", "id"), ("X", "float"), ("Y", "float"), ("Z", "float")])
        listed = set(pt_approx["id"]) | (set(control["id"]) if control else set())
        unknown = [k for k, p in enumerate(obs["point"]) if p not in listed]
        if unknown:
            k = unknown[0]
            raise InputError(f"{ofile}:{obs['_line'][k]}: field 'point': unknown point '{obs['point'][k]}' "
                             f"(not in {pfile.name} or the control file)")
    point_ids = list(dict.fromkeys(obs["point"]))
    point_index = {p: k for k, p in enumerate(point_ids)}
    oi = np.array([image_index[i] for i in obs["image"]], dtype=int)
    op = np.array([point_index[p] for p in obs["point"]], dtype=int)
    pair = oi * len(point_ids) + op
    uniq, first, counts = np.unique(pair, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = first[np.argmax(counts > 1)]
        k2 = np.flatnonzero(pair == pair[dup])[1]
        raise InputError(f"{ofile}:{obs['_line'][k2]}: duplicated observation of point "
                         f"'{obs['point'][dup]}' in image '{obs['image'][dup]}' (also line {obs['_line'][dup]})")
    observed_images = np.zeros(len(image_ids), bool)
    observed_images[oi] = True
    if not observed_images.all():
        image_ids = [i for i, o in zip(image_ids, observed_images) if o]
        img_cams = [c for c, o in zip(img_cams, observed_images) if o]
        remap = np.cumsum(observed_images) - 1
        oi = remap[oi]
    image_camera = np.array([cam_ids.index(c) for c in img_cams], dtype=int)

    known = np.zeros(len(point_ids), bool)
    known_xyz = np.zeros((len(point_ids), 3))
    if pt_approx is not None:
        for k, p in enumerate(pt_approx["id"]):
            if p in point_index:
                j = point_index[p]
                known[j] = True
                known_xyz[j] = (pt_approx["X"][k], pt_approx["Y"][k], pt_approx["Z"][k])

    dt = doc.get("datum", {"type": "control" if control is not None else "free"})
    dtype = dt.get("type", "control" if control is not None else "free")
    if dtype not in ("free", "minimal", "control"):
        ctx.fail("[datum] field 'type'", "must be 'free', 'minimal' or 'control'")
    c_pts = np.zeros(0, int)
    c_xyz = np.zeros((0, 3))
    c_cov = np.zeros((0, 3, 3))
    fixed = np.zeros((len(point_ids), 3), bool)
    check_points = {}
    if control is not None:
        sel = [k for k, p in enumerate(control["id"]) if p in point_index]
        ids = control["id"][sel]
        xyz = np.stack([control["X"][sel], control["Y"][sel], control["Z"][sel]], 1)
        idx = np.array([point_index[p] for p in ids], dtype=int)
        known[idx] = True
        known_xyz[idx] = xyz
        if dtype == "control":
            hold = bool(ct.get("fixed", "sigma" not in control and "sigma" not in ct))
            if hold:
                fixed[idx] = True
            else:
                if "sigma" in control:
                    s = control["sigma"][sel]
                else:
                    s = np.full(len(sel), ctx.number(ct, "sigma", "[control]", positive=True))
                if (s <= 0).any():
                    ctx.fail("[control]", "control sigmas must be positive")
                c_pts, c_xyz = idx, xyz
                c_cov = s[:, None, None] ** 2 * np.eye(3)
        else:
            check_points = {p: known_xyz[point_index[p]] for p in ids}

    # exterior orientation: approximations and/or observations
    initial_eo = None
    pos = (np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3, 3)))
    att = (np.zeros(0, int), np.zeros((0, 3, 3)), np.zeros((0, 3)))
    et = doc.get("exterior")
    if et is not None:
        efile = ctx.file(et, "file", "[exterior]")
        angles = et.get("angles", "omega_phi_kappa")
        names = {"omega_phi_kappa": ("omega_deg", "phi_deg", "kappa_deg"),
                 "azimuth_tilt_kappa": ("azimuth_deg", "tilt_deg", "kappa_deg")}.get(angles)
        if names is None:
            ctx.fail("[exterior] field 'angles'", "must be 'omega_phi_kappa' or 'azimuth_tilt_kappa'")
        to_matrix = rotation_from_opk if angles == "omega_phi_kappa" else rotation_from_atk
        eo = read_table(efile, [("image", "id"), ("X0", "float"), ("Y0", "float"), ("Z0", "float")]
                        + [(n, "float") for n in names] + [("sigma_xyz", "float"), ("sigma_deg", "float")],
                        optional=("sigma_xyz", "sigma_deg"))
        R = np.tile(np.eye(3), (len(image_ids), 1, 1))
        X0 = np.zeros((len(image_ids), 3))
        have = np.zeros(len(image_ids), bool)
        local = {i: k for k, i in enumerate(image_ids)}
        rows = [k for k, i in enumerate(eo["image"]) if i in local]
        j = np.array([local[eo["image"][k]] for k in rows], dtype=int)
        X0[j] = np.stack([eo["X0"], eo["Y0"], eo["Z0"]], 1)[rows]
        R[j] = to_matrix(*(np.radians(eo[n][rows]) for n in names))
        have[j] = True
        if have.all():
            initial_eo = (R, X0)
        if et.get("observed", False):
            if "sigma_xyz" in eo:
                s = eo["sigma_xyz"][rows]
                if (s <= 0).any():
                    raise InputError(f"{efile}: field 'sigma_xyz': must be positive")
                pos = (j, X0[j], s[:, None, None] ** 2 * np.eye(3))
            if "sigma_deg" in eo:
                s = np.radians(eo["sigma_deg"][rows])
                if (s <= 0).any():
                    raise InputError(f"{efile}: field 'sigma_deg': must be positive")
                att = (j, R[j], np.repeat(s[:, None], 3, axis=1))

    # distances
    d_pts, d_val, d_sig = [], [], []
    for k, d in enumerate(doc.get("distance", [])):
        where = f"[[distance]] #{k + 1}"
        a, b = str(d.get("from", "")), str(d.get("to", ""))
        for end, name in ((a, "from"), (b, "to")):
            if end not in point_index:
                ctx.fail(f"{where} field '{name}'", f"point '{end}' is not observed")
        d_pts.append((point_index[a], point_index[b]))
        d_val.append(ctx.number(d, "length", where, positive=True))
        d_sig.append(ctx.number(d, "sigma", where, positive=True))

    inner = None
    if dtype == "free" and "points" in dt:
        names = dt["points"]
        if not isinstance(names, list) or any(str(p) not in point_index for p in names):
            ctx.fail("[datum] field 'points'", "must list observed point ids")
        inner = np.array([point_index[str(p)] for p in names], dtype=int)
    if dtype == "minimal":
        spec = dt.get("fixed")
        if spec is None:
            fixed |= auto_minimal_constraints(known_xyz, known, op, len(d_val) > 0)
        else:
            for entry in spec:
                if not (isinstance(entry, list) and len(entry) == 2 and str(entry[0]) in point_index
                        and set(str(entry[1])) <= set("XYZ")):
                    ctx.fail("[datum] field 'fixed'", f"entries must be [point id, 'XYZ'], got {entry!r}")
                for ax in str(entry[1]):
                    fixed[point_index[str(entry[0])], "XYZ".index(ax)] = True
            if not known[fixed.any(axis=1)].all():
                ctx.fail("[datum] field 'fixed'", "fixed points need coordinates ([points] or [control])")

    net = Network(setups, image_ids, image_camera, point_ids, oi, op,
                  np.stack([obs["x_px"], obs["y_px"]], 1), obs["sigma_px"] if cov_px is None else cov_px,
                  control_point=c_pts, control_xyz=c_xyz, control_cov=c_cov, fixed_coordinates=fixed,
                  position_image=pos[0], position_xyz=pos[1], position_cov=pos[2],
                  attitude_image=att[0], attitude_R=att[1], attitude_sigma=att[2],
                  distance_points=np.array(d_pts, dtype=int).reshape(-1, 2),
                  distance_value=np.array(d_val), distance_sigma=np.array(d_sig),
                  residual_space=space)
    st = doc.get("solver", {})
    solver = SolverOptions(max_iterations=int(ctx.number(st, "max_iterations", "[solver]", 30, True)),
                           tolerance=ctx.number(st, "tolerance", "[solver]", 1e-5, True))
    out = doc.get("output", {})
    cov = out.get("covariance", "a_posteriori")
    if cov not in ("a_posteriori", "a_priori"):
        ctx.fail("[output] field 'covariance'", "must be 'a_posteriori' or 'a_priori'")
    joint = [str(p) for p in out.get("joint_points", [])]
    for p in joint:
        if p not in point_index:
            ctx.fail("[output] field 'joint_points'", f"point '{p}' is not observed")
    pairs = []
    for entry in out.get("distances", []):
        if not (isinstance(entry, list) and len(entry) == 2 and all(str(e) in point_index for e in entry)):
            ctx.fail("[output] field 'distances'", f"entries must be [point id, point id] of observed points, got {entry!r}")
        pairs.append((point_index[str(entry[0])], point_index[str(entry[1])]))
    units = str(doc.get("project", {}).get("units", "m"))
    return Project(path, net, known_xyz, known, initial_eo, DatumSpec("free" if dtype == "free" else "control", inner),
                   solver, space, cov, joint, check_points, units, pairs, reliability_options(ctx, doc),
                   variance_component_options(ctx, doc))


RELIABILITY_FIELDS = ("test", "alpha", "power", "reject", "max_rejections", "robust")


def reliability_options(ctx: TomlFields, doc: dict) -> dict:
    """``[reliability]``: the data-snooping test (baarda: w with the a priori σ0; pope: τ
    with the estimated one; none), its level α0 per coordinate test and power β0,
    automatic rejection, its limit, and a first robust (Huber) pass."""
    r = doc.get("reliability", {})
    if not isinstance(r, dict):
        ctx.fail("[reliability]", "must be a table")
    for k in r:
        if k not in RELIABILITY_FIELDS:
            ctx.fail(f"[reliability] field '{k}'", f"unknown (known: {', '.join(RELIABILITY_FIELDS)})")
    test = r.get("test", "baarda")
    if test not in ("baarda", "pope", "none"):
        ctx.fail("[reliability] field 'test'", f"must be 'baarda', 'pope' or 'none', got {test!r}")
    alpha = ctx.number(r, "alpha", "[reliability]", 0.001, positive=True)
    power = ctx.number(r, "power", "[reliability]", 0.8, positive=True)
    if not alpha < 0.5:
        ctx.fail("[reliability] field 'alpha'", f"must be between 0 and 0.5, got {alpha}")
    if not 0.5 <= power < 1:
        ctx.fail("[reliability] field 'power'", f"must be at least 0.5 and below 1, got {power}")
    for k in ("reject", "robust"):
        if not isinstance(r.get(k, False), bool):
            ctx.fail(f"[reliability] field '{k}'", f"must be true or false, got {r.get(k)!r}")
    mr = r.get("max_rejections")
    if mr is not None and (isinstance(mr, bool) or not isinstance(mr, int) or mr < 0):
        ctx.fail("[reliability] field 'max_rejections'", f"must be a whole number >= 0, got {mr!r}")
    if r.get("reject", False) and test == "none":
        ctx.fail("[reliability] field 'reject'", "rejection needs a test ('baarda' or 'pope')")
    return {"test": test, "alpha": alpha, "power": power, "reject": bool(r.get("reject", False)),
            "max_rejections": mr, "robust": bool(r.get("robust", False))}


VARIANCE_COMPONENT_FIELDS = ("by", "min_redundancy", "tolerance", "max_iterations")


def variance_component_options(ctx: TomlFields, doc: dict) -> dict | None:
    """``[variance_components]``: the groupings whose variance factors are estimated
    (``adjust.variance_components``), the least redundancy a group needs, the
    convergence tolerance and the iteration limit. None when the section is absent."""
    from .variance_components import GROUPINGS
    if "variance_components" not in doc:
        return None
    v = doc["variance_components"]
    where = "[variance_components]"
    if not isinstance(v, dict):
        ctx.fail(where, "must be a table")
    for k in v:
        if k not in VARIANCE_COMPONENT_FIELDS:
            ctx.fail(f"{where} field '{k}'", f"unknown (known: {', '.join(VARIANCE_COMPONENT_FIELDS)})")
    by = v.get("by", ["point", "image"])
    if isinstance(by, str):
        by = [by]
    if not (isinstance(by, list) and by and all(isinstance(g, str) for g in by)):
        ctx.fail(f"{where} field 'by'", f"must be a list of groupings ({', '.join(GROUPINGS)}), got {by!r}")
    for g in by:
        if g not in GROUPINGS:
            ctx.fail(f"{where} field 'by'", f"unknown grouping '{g}' (known: {', '.join(GROUPINGS)})")
    if len(set(by)) < len(by):
        ctx.fail(f"{where} field 'by'", f"a grouping is named twice: {by!r}")
    min_r = ctx.number(v, "min_redundancy", where, 5.0, positive=True)
    tol = ctx.number(v, "tolerance", where, 0.01, positive=True)
    if not tol < 1:
        ctx.fail(f"{where} field 'tolerance'", f"must be between 0 and 1, got {tol}")
    it = v.get("max_iterations", 30)
    if isinstance(it, bool) or not isinstance(it, int) or it < 1:
        ctx.fail(f"{where} field 'max_iterations'", f"must be a whole number >= 1, got {it!r}")
    return {"by": tuple(by), "min_redundancy": float(min_r), "tolerance": float(tol), "max_iterations": it}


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
    """Approximate values: given orientations, or resection/intersection."""
    from .initial_values import approximate_orientations, intersect, normalised_rays
    from .diagnostics import structural_check
    net = project.net
    structural_check(net)
    io = net.block_prior()[0]
    if project.initial_eo is not None:
        R, X0 = project.initial_eo
        rays = normalised_rays(net, io)
        xyz, ok = intersect(net, R, X0, io, np.ones(net.n_images, bool), rays)
        xyz[project.known] = project.initial_known[project.known]
        if not np.isfinite(xyz).all():
            from .errors import AdjustmentError
            bad = [net.point_ids[i] for i in np.flatnonzero(~np.isfinite(xyz).all(axis=1))][:5]
            raise AdjustmentError(f"cannot intersect point(s) {', '.join(bad)}")
        return State(io.copy(), R.copy(), X0.copy(), xyz)
    return approximate_orientations(net, project.initial_known, project.known, io)
