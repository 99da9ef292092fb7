"""The study file of ``kembla study`` (docs/study.md) and what one run needs from it.

A study file is a design file (docs/design-file.md) with ``[render]`` (docs/render.md)
and two optional sections: ``[measure]``, holding the ``[detection]``, ``[centre]`` and
``[identification]`` tables of a measure file (docs/measure.md), and ``[study]``.
:func:`build_context` reads it, with the truth its render wrote, into a picklable
:class:`StudyContext`; :func:`project_toml` writes the adjustment's project file.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from kembla.adjust.camera import IO_NAMES
from kembla.adjust.results_files import MM_PER_UNIT
from kembla.adjust.tables import format_csv, read_table
from kembla.adjust.toml_fields import TomlFields, load_toml

STUDY_FIELDS = {"initial_camera": "nominal", "approximation_sigma": None, "station_sigma": None,
                "attitude_sigma_deg": 0.5, "space": "image",
                "compare_eccentricity_correction": False, "draws": 0, "redraw_render": True, "reject_blunders": False,
                "alpha": 0.001, "inject_blunders": 0, "blunder_px": [0.5, 2.0]}


@dataclass
class StudyContext:
    """What measuring and adjusting one set of images of a study needs (picklable)."""
    name: str
    path: str
    units: str
    seed: int
    image_ids: list
    image_camera: dict            # image id -> true Camera
    approximations: dict          # image id -> measure.identify.Approximation
    measure: object               # measure.run.MeasureOptions
    project_toml: str             # the adjustment's project file (observations.csv, points.csv)
    points_csv: str               # approximate coordinates of every target
    point_ids: list
    truth_xyz: np.ndarray         # (n_targets, 3) disc centres, object units
    truth_io: dict                # camera id -> {name: value}
    free_io: dict                 # camera id -> list of free names
    datum: str
    datum_points: list | None     # free network: inner constraints over these ids (None: all)
    truth_keys: np.ndarray = field(default_factory=lambda: np.zeros(0, object))  # "image\x1fpoint"
    truth_proj: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    truth_ellipse: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    truth_centre: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))   # what the estimator measures
    options: dict = field(default_factory=dict)
    images_csv: str = ""
    control_csv: str = ""
    truth_R: dict = field(default_factory=dict)    # image id -> true R_cam_world
    truth_X0: dict = field(default_factory=dict)   # image id -> true projection centre

    @property
    def reliability(self) -> dict:
        return {"alpha": self.options.get("alpha", 0.001), "reject": self.options.get("reject_blunders", False)}

    @property
    def mm(self) -> float:
        return MM_PER_UNIT.get(self.units, 1000.0)


def study_options(path: Path, doc: dict) -> dict:
    f = TomlFields(path)
    s = dict(doc.get("study", {}))
    for k in s:
        if k not in STUDY_FIELDS:
            f.fail(f"[study] field '{k}'", f"unknown (known: {', '.join(STUDY_FIELDS)})")
    out = {**STUDY_FIELDS, **s}
    if out["initial_camera"] not in ("nominal", "truth"):
        f.fail("[study] field 'initial_camera'", "must be 'nominal' (distortion zero) or 'truth'")
    if out["space"] not in ("image", "corrected"):
        f.fail("[study] field 'space'", "must be 'image' or 'corrected'")
    for k in ("approximation_sigma", "station_sigma"):
        if out[k] is not None:
            out[k] = f.number(s, k, "[study]")
            if out[k] < 0:
                f.fail(f"[study] field '{k}'", f"must not be negative, got {out[k]!r}")
    out["attitude_sigma_deg"] = f.number(out, "attitude_sigma_deg", "[study]")
    if not 0 <= out["attitude_sigma_deg"] < 90:
        f.fail("[study] field 'attitude_sigma_deg'", f"must be at least 0 and below 90, got {out['attitude_sigma_deg']!r}")
    if not isinstance(out["redraw_render"], bool):
        f.fail("[study] field 'redraw_render'", f"must be true or false, got {out['redraw_render']!r}")
    if not isinstance(out["reject_blunders"], bool):
        f.fail("[study] field 'reject_blunders'", f"must be true or false, got {out['reject_blunders']!r}")
    out["alpha"] = f.number(out, "alpha", "[study]", 0.001, positive=True)
    if not out["alpha"] < 0.5:
        f.fail("[study] field 'alpha'", f"must be between 0 and 0.5, got {out['alpha']}")
    nb = out["inject_blunders"]
    if isinstance(nb, bool) or not isinstance(nb, int) or nb < 0:
        f.fail("[study] field 'inject_blunders'", f"must be a whole number >= 0, got {nb!r}")
    bp = out["blunder_px"]
    if not (isinstance(bp, list) and len(bp) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                           for x in bp) and 0 < bp[0] <= bp[1]):
        f.fail("[study] field 'blunder_px'", f"must be [smallest, largest] in px, 0 < smallest <= largest, got {bp!r}")
    if not isinstance(out["draws"], int) or out["draws"] < 0:
        f.fail("[study] field 'draws'", f"must be a whole number >= 0, got {out['draws']!r}")
    return out


def _toml_value(v) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def project_toml(design, opts: dict, point_ids: list) -> str:
    """The adjustment's project file (docs/project-file.md): the design's cameras with
    their nominal interior orientation (distortion zero, unless ``initial_camera =
    "truth"``), the study's self-calibration, the measured observations, the design's
    target coordinates as approximations, and the design's datum."""
    lines = ["# written by kembla study: rerun with  kembla adjust project.toml --out DIR",
             "[project]", f"units = {_toml_value(design.units)}", ""]
    for cid, cc in design.cameras.items():
        cam = cc.camera
        io = initial_camera(cam, opts).io_vector()
        lines += ["[[camera]]", f"id = {_toml_value(cid)}", f"width_px = {cam.width_px}",
                  f"height_px = {cam.height_px}", f"pixel_pitch_mm = {_toml_value([float(p) for p in cam.pixel_pitch_mm])}"]
        lines += [f"{n} = {float(v)!r}" for n, v in zip(IO_NAMES, io)]
        lines += [f"free = {_toml_value(list(design.self_calibration))}", ""]
    lines += ["[images]", 'file = "input/images.csv"', "", "[observations]", 'file = "input/observations.csv"',
              f"space = {_toml_value(opts['space'])}", "", "[points]", 'file = "input/points.csv"', ""]
    t = design.targets
    if design.datum == "free":
        lines += ["[datum]", 'type = "free"']
        if design.inner_points is not None:
            lines.append(f"points = {_toml_value([t.ids[k] for k in design.inner_points])}")
    elif design.datum == "control":
        lines += ["[control]", 'file = "input/control.csv"', f"fixed = {_toml_value(design.control_sigma is None)}"]
        if design.control_sigma is not None:
            lines.append(f"sigma = {float(design.control_sigma)!r}")
        lines += ["", "[datum]", 'type = "control"']
    else:
        lines += ["[datum]", 'type = "minimal"']
        if design.fixed:
            lines.append("fixed = " + _toml_value([[t.ids[k], ax] for k, ax in design.fixed]))
    lines += ["", "[output]", 'covariance = "a_posteriori"', "",
              "[reliability]", 'test = "baarda"', f"alpha = {float(opts['alpha'])!r}",
              f"reject = {_toml_value(bool(opts['reject_blunders']))}", ""]
    return "\n".join(lines)


def initial_camera(camera, opts: dict):
    """The camera a user starts from: the design's c, xp, yp with no distortion
    (``initial_camera = "nominal"``), or the true one."""
    from dataclasses import replace as with_
    if opts["initial_camera"] == "truth":
        return camera
    return with_(camera, **{n: 0.0 for n in IO_NAMES[3:]})


def identification_approximations(design, opts: dict, approx_xyz: np.ndarray) -> dict:
    """What identification starts from, image id -> ``Approximation``: what a user has,
    never the truth the images were rendered from: the initial camera, the stations
    displaced by ``station_sigma`` (default 1 % of the median distance to the targets)
    and turned by ``attitude_sigma_deg`` (seeded), and the approximate coordinates."""
    from kembla.adjust.rotation import rotation_from_vector
    from kembla.measure.identify import Approximation
    t = design.targets
    rng = np.random.default_rng([design.seed, 4243])
    X0 = np.array([s.X0 for s in design.stations])
    dist = np.median(np.linalg.norm(X0[:, None] - t.xyz[None], axis=2))
    sx = opts["station_sigma"] if opts["station_sigma"] is not None else 0.01 * dist
    sa = np.radians(opts["attitude_sigma_deg"])
    out = {}
    for s in design.stations:  # a loop over images
        R = rotation_from_vector(rng.normal(0.0, sa, 3)) @ s.R
        out[s.label] = Approximation(initial_camera(design.cameras[s.camera].camera, opts), R,
                                     s.X0 + rng.normal(0.0, sx, 3), list(t.ids), approx_xyz, t.normal, t.diameter)
    return out


def study_measure_options(path: Path, doc: dict):
    """The study's ``[measure]`` section as ``measure.run.MeasureOptions`` (checked)."""
    from kembla.measure.run import measure_options
    mdoc = doc.get("measure", {})
    for k in mdoc:
        if k not in ("detection", "centre", "identification"):
            TomlFields(path).fail(f"[measure] field '{k}'", "must be a table detection, centre or identification")
    return measure_options(TomlFields(path), mdoc)


def measured_truth(options) -> str:
    """Which truth column a measurement estimates: the centre of the ellipse through the
    rim (edge and template fits), the area centroid (centroids of the contrast of a flat
    field, uniform over a printed dot), or the radiance-weighted centroid of the target's
    signal (centroids of a subtracted background: shading included)."""
    from kembla.measure.identify import CENTRE_KIND
    if CENTRE_KIND[options.estimator] == "ellipse":
        return "rim_ellipse"
    return "centroid" if options.background_for(options.polarity) == "flat_field" else "intensity"


def build_context(study_path, render_dir) -> StudyContext:
    """Read the study and the truth its render wrote."""
    from kembla.adjust.design.design_file import load_design
    from kembla.measure.identify import Approximation
    from kembla.measure.background import NoiseModel
    from kembla.render.photographs import load_settings
    study_path = Path(study_path)
    design = load_design(study_path)
    settings = load_settings(study_path)
    doc = load_toml(study_path)
    opts = study_options(study_path, doc)
    mo = study_measure_options(study_path, doc)
    from kembla.render.sensor_model import SensorModel
    sm = SensorModel.from_dict(settings.sensor)
    if mo.noise == NoiseModel() and sm.linear:
        # the camera's data sheet is known (EMVA 1288) and its photographs are linear:
        # the pixel noise model (after a mosaic, a tone curve or JPEG it no longer holds)
        mo = replace(mo, noise=NoiseModel(sm.gain_dn_per_e, sm.black_level_dn, sm.dark_noise_dn, sm.prnu))
    t = design.targets
    truth = t.xyz.copy()  # targets are drawn on the surface
    rng = np.random.default_rng([design.seed, 4242])
    approx_xyz = truth.copy()
    if opts["approximation_sigma"]:
        approx_xyz = approx_xyz + rng.normal(0.0, opts["approximation_sigma"], truth.shape)
    points = format_csv(["id", "X", "Y", "Z"], [np.array(t.ids, dtype=object).astype(str), approx_xyz[:, 0],
                                                approx_xyz[:, 1], approx_xyz[:, 2]])
    apx = identification_approximations(design, opts, approx_xyz)
    tab = read_table(Path(render_dir) / "truth" / "targets.csv",
                     [("image", "id"), ("point", "id"), ("proj_u", "float"), ("proj_v", "float"),
                      ("ellipse_u", "float"), ("ellipse_v", "float"), ("centroid_u", "float"), ("centroid_v", "float"),
                      ("rim_ellipse_u", "float"), ("rim_ellipse_v", "float"), ("intensity_u", "float"),
                      ("intensity_v", "float")])
    what = measured_truth(mo)
    keys = np.array([f"{a}\x1f{b}" for a, b in zip(tab["image"], tab["point"])], dtype=object)
    ctx = StudyContext(
        name=design.name, path=str(study_path), units=design.units, seed=int(settings.seed),
        image_ids=[s.label for s in design.stations],
        image_camera={s.label: design.cameras[s.camera].camera for s in design.stations},
        approximations=apx, measure=mo, project_toml=project_toml(design, opts, list(t.ids)), points_csv=points,
        point_ids=list(t.ids), truth_xyz=truth,
        truth_io={cid: dict(zip(IO_NAMES, cc.camera.io_vector().tolist())) for cid, cc in design.cameras.items()},
        free_io={cid: list(design.self_calibration) for cid in design.cameras}, datum=design.datum,
        datum_points=None if design.inner_points is None else [t.ids[k] for k in design.inner_points],
        truth_keys=keys, truth_proj=np.stack([tab["proj_u"], tab["proj_v"]], 1),
        truth_ellipse=np.stack([tab["ellipse_u"], tab["ellipse_v"]], 1),
        truth_centre=np.stack([tab[f"{what}_u"], tab[f"{what}_v"]], 1), options=opts,
        truth_R={s.label: np.asarray(s.R) for s in design.stations},
        truth_X0={s.label: np.asarray(s.X0, float) for s in design.stations})
    ctx.images_csv = format_csv(["id", "path", "camera"],
                                [np.array(ctx.image_ids, dtype=object),
                                 np.array([f"../../render/images/{i}.png" for i in ctx.image_ids], dtype=object),
                                 np.array([s.camera for s in design.stations], dtype=object)])
    if design.datum == "control":
        cp = np.asarray(design.control)
        ctx.control_csv = format_csv(["id", "X", "Y", "Z"], [np.array([t.ids[k] for k in cp], dtype=object),
                                                             truth[cp, 0], truth[cp, 1], truth[cp, 2]])
    return ctx
