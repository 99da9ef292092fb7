"""The study file of ``kembla study`` (docs/study.md) and what one run needs from it.

A study file is a design file (docs/design-file.md) with ``[render]`` (docs/render.md)
and two optional sections: ``[measure]``, holding the ``[detection]``, ``[centre]`` and
``[identification]`` tables of a measure file (docs/measure.md), and ``[study]``.
:func:`build_context` reads it, with the truth its render wrote, into a picklable
:class:`StudyContext`: the design (whose network builder, ``adjust.design.design_network``,
takes the measured observations), the approximations, the measurement options and the
truth to compare with.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from kembla.adjust.tables import read_table
from kembla.adjust.toml_fields import load_toml
from kembla.adjust.units import mm_per_unit

STUDY_FIELDS = {"initial_camera": "nominal", "approximation_sigma": None, "station_sigma": None,
                "attitude_sigma_deg": 0.5, "space": "image",
                "compare_eccentricity_correction": False, "draws": 0, "redraw_render": True, "reject_blunders": False,
                "alpha": 0.001, "inject_blunders": 0, "blunder_px": [0.5, 2.0], "aerial_methods": []}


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
    design: object                # adjust.design.design_file.Design: the network's cameras, datum, scale bars
    approx_xyz: np.ndarray        # (n_targets, 3) approximate coordinates of every target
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
    truth_R: dict = field(default_factory=dict)    # image id -> true R_cam_world
    truth_X0: dict = field(default_factory=dict)   # image id -> true projection centre

    @property
    def reliability(self) -> dict:
        return {"alpha": self.options.get("alpha", 0.001), "reject": self.options.get("reject_blunders", False)}

    @property
    def mm(self) -> float:
        return mm_per_unit(self.units)


def study_options(path: Path, doc: dict) -> dict:
    """``[study]`` of a parsed study file (``experiments.study_schema``): every key of
    ``STUDY_FIELDS`` with the file's value or the default."""
    from .study_schema import study_sections
    return study_sections(path, doc).study.model_dump()


def initial_camera(design, cid: str, opts: dict):
    """The camera a user starts from, in the adjustment's model (``[analysis] model``):
    the design's c, xp, yp with no distortion (``initial_camera = "nominal"``), or the
    true one where the adjustment has the true camera's model."""
    return design.adjustment_camera(cid, truth=opts["initial_camera"] == "truth")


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
        out[s.label] = Approximation(initial_camera(design, s.camera, opts), R,
                                     s.X0 + rng.normal(0.0, sx, 3), list(t.ids), approx_xyz, t.normal, t.diameter)
    return out


def study_measure_options(path: Path, doc: dict):
    """The study's ``[measure]`` section as ``measure.run.MeasureOptions`` (checked by
    ``experiments.study_schema``)."""
    from kembla.measure.run import measure_options
    from .study_schema import study_sections
    return measure_options(study_sections(path, doc).measure)


def measured_truth(options) -> str:
    """Which truth column a measurement estimates: the centre of the ellipse through the
    rim (edge and template fits), the area centroid (centroids of the contrast of a flat
    field, uniform over a printed dot), or the radiance-weighted centroid of the target's
    signal (centroids of a subtracted background: shading included)."""
    from kembla.measure.identify import CENTRE_KIND
    if CENTRE_KIND[options.estimator] == "ellipse":
        return "rim_ellipse"
    return "centroid" if options.background_for(options.polarity) == "flat_field" else "intensity"


def design_context(design, opts: dict, measure, seed: int, path) -> StudyContext:
    """What a study takes from its design: the approximations (the design's coordinates
    jittered by ``approximation_sigma``, seeded; the stations identification starts
    from), the true cameras, orientations and coordinates, the datum. Without the
    render's truth of the image observations (:func:`build_context` adds it)."""
    t = design.targets
    truth = t.xyz.copy()  # targets are drawn on the surface
    rng = np.random.default_rng([design.seed, 4242])
    approx_xyz = truth.copy()
    if opts["approximation_sigma"]:
        approx_xyz = approx_xyz + rng.normal(0.0, opts["approximation_sigma"], truth.shape)
    return StudyContext(
        name=design.name, path=str(path), units=design.units, seed=int(seed),
        image_ids=[s.label for s in design.stations],
        image_camera={s.label: design.cameras[s.camera].camera for s in design.stations},
        approximations=identification_approximations(design, opts, approx_xyz), measure=measure, design=design,
        approx_xyz=approx_xyz, point_ids=list(t.ids), truth_xyz=truth,
        truth_io={cid: dict(zip(cc.camera.parameter_names, cc.camera.io_vector().tolist()))
                  for cid, cc in design.cameras.items()},
        free_io={cid: list(design.self_calibration) for cid in design.cameras}, datum=design.datum,
        datum_points=None if design.inner_points is None else [t.ids[k] for k in design.inner_points],
        options=opts, truth_R={s.label: np.asarray(s.R) for s in design.stations},
        truth_X0={s.label: np.asarray(s.X0, float) for s in design.stations})


def build_context(study_path, render_dir) -> StudyContext:
    """Read the study and the truth its render wrote."""
    from kembla.adjust.design.design_file import load_design
    from kembla.measure.background import NoiseModel
    from kembla.render.photographs import load_settings
    from kembla.render.sensor_model import SensorModel
    study_path = Path(study_path)
    design = load_design(study_path)
    settings = load_settings(study_path)
    doc = load_toml(study_path)
    opts = study_options(study_path, doc)
    mo = study_measure_options(study_path, doc)
    sm = SensorModel.from_dict(settings.sensor)
    if mo.noise == NoiseModel() and sm.linear:
        # the camera's data sheet is known (EMVA 1288) and its photographs are linear:
        # the pixel noise model (after a mosaic, a tone curve or JPEG it no longer holds)
        mo = replace(mo, noise=NoiseModel(sm.gain_dn_per_e, sm.black_level_dn, sm.dark_noise_dn, sm.prnu))
    ctx = design_context(design, opts, mo, settings.seed, study_path)
    tab = read_table(Path(render_dir) / "truth" / "targets.csv",
                     [("image", "id"), ("point", "id"), ("proj_u", "float"), ("proj_v", "float"),
                      ("ellipse_u", "float"), ("ellipse_v", "float"), ("centroid_u", "float"), ("centroid_v", "float"),
                      ("rim_ellipse_u", "float"), ("rim_ellipse_v", "float"), ("intensity_u", "float"),
                      ("intensity_v", "float")])
    what = measured_truth(mo)
    ctx.truth_keys = np.array([f"{a}\x1f{b}" for a, b in zip(tab["image"], tab["point"])], dtype=object)
    ctx.truth_proj = np.stack([tab["proj_u"], tab["proj_v"]], 1)
    ctx.truth_ellipse = np.stack([tab["ellipse_u"], tab["ellipse_v"]], 1)
    ctx.truth_centre = np.stack([tab[f"{what}_u"], tab[f"{what}_v"]], 1)
    return ctx
