"""``kembla measure MEASURE.toml --out DIR``: find, centre and identify the targets of
every image and write ``DIR/observations.csv`` (``image, point, x_px, y_px, sigma_px``,
then quality columns) and ``DIR/summary.json`` (per image: found, matched, flagged,
rejected by reason). docs/measure.md describes the file.

Identification sources: ``design`` (a design or study file: planned stations, camera
and targets), ``truth`` (a ``kembla render`` output folder: true orientations) or
``adjustment`` (a project file of ``kembla adjust``: adjusted orientations and points).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kembla.adjust import size_limits
from kembla.adjust.errors import InputError
from kembla.adjust.schema import validate
from kembla.adjust.tables import (atomic_write_json, atomic_write_text, format_csv, note_input, read_table,
                                  regular_file)
from kembla.adjust.toml_fields import TomlFields, load_toml

from .background import NoiseModel
from .centre import measure_centres
from .detect import detect
from .identify import Approximation, eccentricity, identify, image_shapes
from .measure_schema import CentreTable, IdentificationTable, ImagesTable, MeasureFile, MeasureOptionsTables
from .pixel_locking import pixel_locking


def _approximations(f: TomlFields, ident: IdentificationTable) -> dict:
    """image id -> Approximation, from the validated ``[identification]`` table."""
    source = ident.source
    if source == "coded":  # resolved per image from the markers it shows (coded_approximation)
        from kembla.adjust.design.design_file import load_design
        design = load_design(f.existing_file(ident.design, "[identification] field 'design'"))
        if not design.markers:
            f.fail("[identification] field 'source'", "'coded' needs [[marker]] entries in the design")
        return {"__coded__": design}
    if source in ("design", "truth"):
        from kembla.adjust.design.design_file import load_design
        design = load_design(f.existing_file(ident.design, "[identification] field 'design'"))
        t = design.targets
        out = {}
        if source == "design":
            for s in design.stations:
                out[s.label] = Approximation(design.cameras[s.camera].camera, s.R, s.X0, list(t.ids), t.xyz,
                                             t.normal, t.diameter)
            return out
        folder = (f.path.parent / ident.truth).resolve()
        try:
            cams = json.loads(regular_file(folder / "truth" / "cameras.json").read_text())
        except (OSError, ValueError) as exc:
            f.fail("[identification] field 'truth'", f"cannot read {folder}/truth/cameras.json: {exc}")
        xyz = t.xyz
        from dataclasses import replace
        for im in cams["images"]:
            base = design.cameras[im["camera"]].camera
            cam = replace(base, **im["interior"])
            out[im["id"]] = Approximation(cam, np.array(im["R_cam_world"]), np.array(im["X0"]), list(t.ids), xyz,
                                          t.normal, t.diameter)
        return out
    from kembla.adjust.bundle import solve_bundle
    from kembla.adjust.project_file import initial_state, load_project
    # source 'adjustment': the orientations and points of the adjusted project
    project = load_project(f.existing_file(ident.project, "[identification] field 'project'"))
    sol = solve_bundle(project.net, initial_state(project), project.datum, project.solver)
    net, st = project.net, sol.state
    out = {}
    for j, image_id in enumerate(net.image_ids):
        cam = net.cameras[net.image_camera[j]].camera.with_io(st.io[net.image_block[j]])
        out[image_id] = Approximation(cam, st.R[j], st.X0[j], list(net.point_ids), st.xyz)
    return out


def coded_approximation(img, design, camera):
    """Orientation of an image from the coded markers it shows: AprilTag 36h11 corners
    (``cv2.aruco``), the markers' world corners from the design, ``cv2.solvePnP`` with
    the camera converted to OpenCV's model. Returns None when no marker is decoded."""
    import cv2
    from kembla.adjust.design.design_file import marker_corners
    from kembla.adjust.opencv_model import to_opencv
    a = np.asarray(img, dtype=np.float64)
    lo, hi = np.percentile(a, [1, 99])  # robust range: bright targets must not crush the tags
    a8 = np.clip(255 * (a - lo) / max(hi - lo, 1e-12), 0, 255).astype(np.uint8)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11))
    corners, ids, _ = det.detectMarkers(a8)
    if ids is None or len(ids) == 0:
        return None
    by_id = {m["id"]: m for m in design.markers}
    obj, pix = [], []
    for cset, mid in zip(corners, ids.ravel()):  # a loop over decoded markers (few)
        if int(mid) in by_id:
            obj.append(marker_corners(by_id[int(mid)]))
            pix.append(cset.reshape(4, 2))
    if not obj:
        return None
    ocv = to_opencv(camera)
    ok, rvec, tvec = cv2.solvePnP(np.concatenate(obj), np.concatenate(pix).astype(np.float64), ocv.K, ocv.dist,
                                  flags=cv2.SOLVEPNP_IPPE if len(obj) == 1 else cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    Rcv = cv2.Rodrigues(rvec)[0]
    R = np.diag([1.0, -1.0, -1.0]) @ Rcv  # OpenCV's camera frame is ours with y, z reversed
    X0 = -Rcv.T @ tvec.ravel()
    t = design.targets
    return Approximation(camera, R, X0, list(t.ids), t.xyz, t.normal, t.diameter)


def _image_list(f: TomlFields, it: ImagesTable) -> list[tuple[str, Path]]:
    """(image id, path) of every image: from the ``[images]`` file (id, path), or the
    images of a folder matching the pattern (the file names are the ids)."""
    if it.file is not None:
        path = f.existing_file(it.file, "[images] field 'file'")
        tab = read_table(path, [("id", "id"), ("path", "text")])
        return [(i, (path.parent / p).resolve()) for i, p in zip(tab["id"], tab["path"])]
    folder = (f.path.parent / it.folder).resolve()
    pattern = it.pattern or "*.png"
    files = sorted(p for p in folder.glob(pattern) if not p.name.startswith("."))
    if not files:
        f.fail("[images] field 'folder'", f"no images matching {pattern} in {folder}")
    return [(p.stem, p) for p in files]


def grey(img: np.ndarray) -> np.ndarray:
    """A single channel: the image itself, or the luma of a colour (BGR or BGRA) image."""
    import cv2
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


def read_image(path: Path, camera) -> np.ndarray:
    """One image as a single channel in its native type, checked against the camera's size."""
    from .image_file import decode_image
    note_input(path)
    if not Path(path).is_file():  # a folder called x.png, a FIFO, a missing file
        raise InputError(f"{path}: {'not a regular file' if Path(path).exists() else 'file not found'}")
    img = decode_image(path)  # what the codec says about a damaged file is in the error, not on the terminal
    if img.size == 0:
        raise InputError(f"{path}: the image is empty")
    img = grey(img)
    if img.shape != (camera.height_px, camera.width_px):
        raise InputError(f"{path}: image is {img.shape[1]} x {img.shape[0]} px, the camera "
                         f"{camera.width_px} x {camera.height_px}")
    return img  # native dtype: detection works on it, windows are converted when cut


@dataclass
class MeasureOptions:
    """What ``[detection]``, ``[centre]`` and ``[identification]`` of a measure file say
    (docs/measure.md)."""
    polarity: str = "bright"
    estimator: str = "centroid"
    noise: NoiseModel = field(default_factory=NoiseModel)
    correct_eccentricity: bool = False
    gate_px: float = 8.0
    sigma_floor_px: float = 0.01   # an estimated sigma below this is not credible (model errors)
    block: int = 51
    offset: float | None = None
    min_area: int = 6
    max_area: int = 20000
    min_fill: float = 0.6
    min_contrast: float | None = None
    saturation: float | None = None
    margin_px: int = 4
    background: str | None = None  # median | flat_field; default flat_field for dark targets
    search_px: float | None = None  # identification: the image shift searched before the first match
    flash_shading: float | None = None  # retro targets under a flash at the camera: the sheeting's k

    def background_for(self, polarity: str) -> str:
        return self.background or ("flat_field" if polarity == "dark" else "median")


def _noise_model(cen: CentreTable) -> NoiseModel:
    """The sensor's noise model, as far as ``[centre]`` gives its data sheet."""
    return NoiseModel(**{k: getattr(cen, k) for k in ("gain_dn_per_e", "black_level_dn", "read_noise_dn", "prnu")
                         if getattr(cen, k) is not None})


def measure_options(tables: MeasureOptionsTables | MeasureFile) -> MeasureOptions:
    """The options of the validated ``[detection]``, ``[centre]`` and
    ``[identification]`` tables (of a measure file, or of a study's ``[measure]``)."""
    det, cen, ident = tables.detection, tables.centre, tables.identification
    return MeasureOptions(det.polarity, cen.estimator, _noise_model(cen), cen.correct_eccentricity, ident.gate_px,
                          cen.sigma_floor_px, det.block, det.offset, det.min_area, det.max_area, det.min_fill,
                          det.min_contrast, det.saturation, cen.margin_px, cen.background, ident.search_px,
                          cen.flash_shading)


def measure_image(img: np.ndarray, ap: Approximation, image_id: str, o: MeasureOptions, where: str = ""):
    """Detect, centre and identify the targets of one image. Returns the observation
    rows (dict of arrays, or None when nothing was identified) and the image's summary."""
    img = grey(img)
    args = (o.block, o.offset, o.min_area, o.max_area, o.min_fill, o.min_contrast, o.saturation)
    pol = o.polarity
    if pol == "auto":  # the polarity that gives more target-like blobs
        tries = {p: detect(img, p, *args) for p in ("bright", "dark")}
        pol = max(tries, key=lambda p: len(tries[p].centre))
        blobs = tries[pol]
    else:
        blobs = detect(img, pol, *args)
    if len(blobs.centre):
        # windows sized per blob, in a few size classes (one vectorised pass per class),
        # so that a large blob's window does not take in a small one's neighbours
        need = np.ceil(blobs.bbox[:, 2:].max(axis=1) / 2) + o.margin_px
        classes = np.array([6, 8, 12, 16, 24, 32, 48, 64])
        cls = np.minimum(np.searchsorted(classes, need), len(classes) - 1)
        uv = np.full((len(need), 2), np.nan)
        cov = np.full((len(need), 2, 2), np.nan)
        sig, peak, bg, nz = (np.full(len(need), np.nan) for _ in range(4))
        for q in np.unique(cls):  # a loop over window-size classes
            sel = np.flatnonzero(cls == q)
            check_window_sizes(where, image_id, len(sel), 2 * int(classes[q]))
            with np.errstate(invalid="ignore", divide="ignore"):
                cq = measure_centres(img, blobs.centre[sel], int(classes[q]), o.estimator, pol, o.noise,
                                     o.background_for(pol))
            uv[sel], sig[sel], peak[sel], bg[sel], nz[sel] = cq.uv, cq.sigma, cq.peak, cq.background, cq.noise
            cov[sel] = cq.cov
        from .centre import Centres
        c = Centres(uv, sig, peak, bg, nz, cov)
        valid = np.flatnonzero(np.isfinite(c.uv).all(axis=1) & np.isfinite(c.sigma))
        blobs.rejected["no centre"] = int(len(blobs.centre) - len(valid))
        ident = identify(c.uv[valid], ap, o.gate_px, o.search_px)
        di, ti, dist, flagged, ap_refined = ident
        passes = ident.passes
        di = valid[di]
        ecc = np.zeros((len(di), 2))
        if o.correct_eccentricity:  # the measured centre -> the projected centre of the disc
            if ap.normals is None or ap.diameter is None:
                raise InputError(f"{where}: [centre] field 'correct_eccentricity': needs target normals and "
                                 f"diameter (identification source 'design' or 'truth')")
            ecc = eccentricity(ap_refined, o.estimator, o.flash_shading, ti)
            if o.estimator == "centroid":  # a centroid also locks to the pixel grid (measure.pixel_locking)
                shape = image_shapes(ap_refined, ti)
                lock = pixel_locking(c.uv[di], shape)
                ecc = ecc + pixel_locking(c.uv[di] - lock, shape)
            c.uv[di] -= ecc
    else:
        di = ti = np.zeros(0, int)
        dist, flagged, ecc, passes = np.zeros(0), np.zeros(0, bool), np.zeros((0, 2)), []
    keep = ~flagged
    rows = None
    if len(di):
        # the floor applies to each axis: sigma_x, sigma_y and rho of the 2x2 covariance
        cv = c.cov[di[keep]]
        sx = np.sqrt(np.maximum(cv[:, 0, 0], 0.0))
        sy = np.sqrt(np.maximum(cv[:, 1, 1], 0.0))
        rho = np.clip(cv[:, 0, 1] / np.maximum(sx * sy, 1e-300), -0.999, 0.999)
        fl = o.sigma_floor_px
        rows = {"image": np.full(keep.sum(), image_id, dtype=object),
                "point": np.asarray(ap.point_ids, dtype=object)[ti[keep]],
                "x_px": c.uv[di[keep], 0], "y_px": c.uv[di[keep], 1],
                "sigma_px": np.maximum(c.sigma[di[keep]], o.sigma_floor_px),
                "peak": c.peak[di[keep]], "background": c.background[di[keep]],
                "noise": c.noise[di[keep]], "area_px": blobs.area[di[keep]], "match_px": dist[keep],
                "sigma_x_px": np.maximum(sx, fl), "sigma_y_px": np.maximum(sy, fl), "rho_xy": rho,
                "ecc_u_px": ecc[keep, 0], "ecc_v_px": ecc[keep, 1]}
    summary = {"polarity": pol, "found": int(len(blobs.centre)), "matched": int(keep.sum()),
               "flagged": int(flagged.sum()), "unmatched": int(len(blobs.centre) - len(di)),
               "identified_per_pass": passes, "rejected": blobs.rejected}
    return rows, summary


COLUMNS = ["image", "point", "x_px", "y_px", "sigma_px", "peak", "background", "noise", "area_px", "match_px",
           "sigma_x_px", "sigma_y_px", "rho_xy", "ecc_u_px", "ecc_v_px"]


def observations_csv(rows: list) -> str:
    table = {c: np.concatenate([r[c] for r in rows]) if rows else np.zeros(0) for c in COLUMNS}
    return format_csv(COLUMNS, [table[c].astype(str) if table[c].dtype == object else table[c] for c in COLUMNS])


def _nothing_measured(ipath, img, image_summary: dict) -> str | None:
    """Why an image gave no observation, in one line, or None when it gave some."""
    if image_summary.get("matched", 0):
        return None
    if not image_summary.get("found", 0):
        g = grey(img)
        return (f"{ipath}: no target found (pixel values {float(g.min()):.0f} to {float(g.max()):.0f}): check the "
                f"exposure, [detection] polarity and sizes")
    return (f"{ipath}: {image_summary['found']} blob(s) found, none identified: check the approximate "
            f"orientation and [identification]")


def check_image_sizes(path, images: list, approx: dict, coded) -> None:
    """Refuse, before any image is read, a measurement whose largest image (by the
    camera it is checked against) would exceed the memory limit (``adjust.size_limits``)."""
    cams = [(image_id, next(iter(coded.cameras.values())).camera if coded is not None else approx[image_id].camera)
            for image_id, _ in images if coded is not None or image_id in approx]
    if not cams:
        return
    image_id, cam = max(cams, key=lambda ic: ic[1].width_px * ic[1].height_px)
    size_limits.check_size(size_limits.measure_image_bytes(cam.width_px, cam.height_px),
                           f"image '{image_id}': camera '{cam.id}' of {cam.width_px} x {cam.height_px} px", str(path))


def check_window_sizes(where: str, image_id: str, n_windows: int, window_px: int) -> None:
    """Refuse centring ``n_windows`` detection windows at once when they would exceed the
    memory limit (a noise image with a million blobs)."""
    size_limits.check_size(size_limits.measure_windows_bytes(n_windows, window_px),
                           f"image '{image_id}': {n_windows} detection windows of {window_px} x {window_px} px "
                           f"(check [detection])", where)


def run_measure(path, out, progress=lambda *a: None, say=lambda *a: None) -> int:
    """Measure every image; returns the number of images that could not be measured."""
    path = Path(path)
    doc = validate(MeasureFile, load_toml(path), str(path))
    f = TomlFields(path)
    opts = measure_options(doc)
    images = _image_list(f, doc.images)
    approx = _approximations(f, doc.identification)
    rows, summary, failures = [], {}, 0
    coded = approx.get("__coded__")
    check_image_sizes(path, images, approx, coded)
    for k, (image_id, ipath) in enumerate(images):  # a loop over images
        ap = approx.get(image_id)
        try:
            if coded is not None:
                cam0 = next(iter(coded.cameras.values())).camera
                img = read_image(ipath, cam0)
                ap = coded_approximation(img, coded, cam0)
                if ap is None:
                    raise InputError(f"{ipath}: fewer than one coded marker decoded: no orientation for image "
                                     f"'{image_id}'")
            elif ap is None:
                raise InputError(f"{ipath}: no approximate orientation for image '{image_id}'")
            else:
                img = read_image(ipath, ap.camera)
        except InputError as exc:
            say(f"kembla measure: error: {exc}")
            summary[image_id] = {"error": str(exc)}
            failures += 1
            progress(k + 1, len(images), image_id, "failed")
            continue
        r, summary[image_id] = measure_image(img, ap, image_id, opts, str(path))
        if r is not None:
            rows.append(r)
        empty = _nothing_measured(ipath, img, summary[image_id])
        if empty:  # an image that gives no observation is a failure, not "0 of 0 identified"
            say(f"kembla measure: error: {empty}")
            summary[image_id]["error"] = empty
            failures += 1
        progress(k + 1, len(images), image_id,
                 f"{summary[image_id]['matched']} of {summary[image_id]['found']} identified")
    if failures == len(images):  # nothing measured: the earlier results must stay
        raise InputError("" if len(images) == 1 else
                         f"none of the {len(images)} images could be measured (each said why above)")
    out = Path(out)
    atomic_write_text(out / "observations.csv", observations_csv(rows))
    atomic_write_json(out / "summary.json", {"estimator": opts.estimator, "polarity": opts.polarity,
                                             "images": summary,
                                             "observations": int(sum(len(r["point"]) for r in rows)),
                                             "failed_images": failures})
    return failures
