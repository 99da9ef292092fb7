"""Aerial triangulation by several methods on the same photographs, each compared with
the truth (docs/aerial.md).

Every method takes the same network (image observations, the calibrated camera,
weighted control) and the strips (photographs in flight order):

- ``bundle``: kembla's adjustment (``adjust.run.run_adjustment``), started from strips
  formed of the models and adjusted by polynomials (``adjust.aerial.network_models
  .strip_start``, Faig 1976 §7.2); ``bundle_self_calibration`` the same with the
  additional parameters of the study free;
- ``pat_m7`` and ``pat_m43``: the block adjustment of the stereo models
  (``adjust.aerial.independent_models``);
- ``strips_uscgs`` and ``strips_schut``: the models connected into strips and the strips
  adjusted by polynomials (``adjust.aerial.polynomial_strips``).

Each gives the adjusted ground points with its own a posteriori covariance; the
comparison takes the check points (control candidates not used as control) for the
published table and every point with a known truth for the predicted-versus-achieved
verdict.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from kembla.adjust.aerial.independent_models import pat_m7, pat_m43
from kembla.adjust.aerial.network_models import network_models, strip_start, strips_from_labels
from kembla.adjust.aerial.polynomial_strips import strip_adjustment
from kembla.adjust.aerial.transformation_block import Control
from kembla.adjust.network import CameraSetup, Network

METHODS = ("bundle", "bundle_self_calibration", "pat_m7", "pat_m43", "strips_uscgs", "strips_schut")
LABELS = {"bundle": "bundle", "bundle_self_calibration": "bundle, self-calibrating",
          "pat_m7": "independent models, 7 parameters (PAT-M-7 / SPACE-M)",
          "pat_m43": "independent models, plan-height (PAT-M43)",
          "strips_uscgs": "polynomial strips (USC&GS)", "strips_schut": "polynomial strips (Schut)"}


@dataclass
class MethodResult:
    method: str
    point_ids: np.ndarray
    xyz: np.ndarray                 # (n, 3) adjusted ground points
    covariance: np.ndarray          # (n, 3, 3) a posteriori
    joint: object                   # callable: point indices -> (3k, 3k) a posteriori covariance
    redundancy: int
    sigma0: float
    seconds: float
    notes: list = field(default_factory=list)

    def index(self, ids) -> np.ndarray:
        where = {str(p): k for k, p in enumerate(self.point_ids)}
        return np.array([where[str(p)] for p in ids], int)

    def has(self, ids) -> list:
        """The ids among ``ids`` this method adjusted (a point in no stereo model, seen
        only from two strips, is not in the independent models' or the strips' results)."""
        known = set(map(str, self.point_ids))
        return [p for p in ids if str(p) in known]


@dataclass(frozen=True)
class SelfCalibration:
    """The additional parameters of ``bundle_self_calibration``: Fraser's terms of the
    calibrated camera, or Ebner's twelve (``model = "ebner"``, grid spacing
    ``ap_spacing_mm``, the image base) added to it."""
    model: str = "fraser"
    free: tuple = ()
    ap_spacing_mm: float = 0.0

    def setup(self, camera) -> CameraSetup:
        if self.model == "ebner":
            from kembla.adjust.camera import camera_of_model
            camera = camera_of_model("ebner", [camera.c, camera.xp, camera.yp] + [0.0] * 12, like=camera,
                                     ap_spacing_mm=self.ap_spacing_mm)
        return CameraSetup.self_calibrating(camera, free=self.free)


def control_network(net: Network, control: Control, calibration: SelfCalibration | None = None) -> Network:
    """The network with ``control`` as its weighted control (infinite sigmas: components
    not observed) and ``calibration``'s interior parameters free."""
    from dataclasses import replace
    index = {str(p): k for k, p in enumerate(net.point_ids)}
    cov = np.einsum("ka,ab->kab", np.asarray(control.sigma, float) ** 2, np.eye(3))
    setup = calibration.setup(net.cameras[0].camera) if calibration and calibration.free else net.cameras[0]
    return replace(net, cameras=[setup], control_point=np.array([index[str(p)] for p in control.point_ids], int),
                   control_xyz=np.asarray(control.xyz, float), control_cov=cov)


def run_bundle(net: Network, strips: dict, control: Control, calibration: SelfCalibration | None = None,
               name: str = "bundle") -> MethodResult:
    from kembla.adjust.datum import DatumSpec
    from kembla.adjust.run import ReliabilityOptions, run_adjustment
    t0 = time.perf_counter()
    adjusted_net = control_network(net, control, calibration)
    start = strip_start(adjusted_net, strips, control)
    adjusted = run_adjustment(adjusted_net, initial=start, datum=DatumSpec("control"),
                              reliability=ReliabilityOptions(test="none"))
    sol = adjusted.solution
    return MethodResult(name, np.array(net.point_ids, object), sol.state.xyz, adjusted.precision.points.covariance,
                        lambda k: adjusted.covariance.joint(np.asarray(k, int)), sol.redundancy, sol.sigma0,
                        time.perf_counter() - t0, [f"{sol.iterations} iterations from the polynomial strips' start"])


def run_block_method(method: str, models, control: Control, degrees=(2, 2)) -> MethodResult:
    t0 = time.perf_counter()
    if method == "pat_m7":
        sol = pat_m7(models, control)
    elif method == "pat_m43":
        sol = pat_m43(models, control)
    else:
        sol = strip_adjustment(models, control, method.split("_", 1)[1], *degrees)
    return MethodResult(method, sol.point_ids, sol.xyz, sol.covariance, sol.joint_covariance, sol.redundancy,
                        sol.sigma0, time.perf_counter() - t0, [f"{sol.iterations} iterations"])


def centre_control(net: Network) -> Control:
    """The network's observed projection centres (GNSS) as control of the models'
    centres (``point_sets.centre_id``)."""
    from kembla.adjust.aerial.point_sets import centre_id
    ids = np.array([centre_id(net.image_ids[j]) for j in net.position_image], object)
    sigma = np.sqrt(np.einsum("kaa->ka", net.position_cov)) if len(ids) else np.zeros((0, 3))
    return Control(ids, np.asarray(net.position_xyz, float).reshape(-1, 3), sigma)


def run_methods(net: Network, strips: dict, control: Control, methods=METHODS,
                calibration: SelfCalibration | None = None, degrees=(2, 2)) -> dict:
    """Every method on the same photographs and control: method -> ``MethodResult``.
    Observed projection centres (GNSS) and attitudes in the network go into the bundle;
    the centres are control of the models' centres for the other methods."""
    out, models = {}, None
    centres = centre_control(net)
    block_control = Control(np.concatenate([control.point_ids, centres.point_ids]),
                            np.vstack([control.xyz, centres.xyz]), np.vstack([control.sigma, centres.sigma]))
    for m in methods:   # the methods: a handful
        if m.startswith("bundle"):
            out[m] = run_bundle(net, strips, control, calibration if m == "bundle_self_calibration" else None, m)
            continue
        if models is None:
            t0 = time.perf_counter()
            models = network_models(net, strips)
            formation = time.perf_counter() - t0
        out[m] = run_block_method(m, models, block_control, degrees)
        out[m].seconds += formation
    return out


def network_control(net: Network) -> Control:
    """The network's weighted control as the block methods take it (its sigmas from the
    diagonal of each control covariance; held coordinates are refused by the caller)."""
    ids = np.array([net.point_ids[k] for k in net.control_point], object)
    sigma = np.sqrt(np.einsum("kaa->ka", net.control_cov)) if len(ids) else np.zeros((0, 3))
    return Control(ids, np.asarray(net.control_xyz, float), sigma)


def compare_with_truth(res: MethodResult, point_ids, truth_xyz: np.ndarray, leave_out, mm: float) -> dict:
    """Every point of ``point_ids`` the method adjusted, but those in ``leave_out``
    (control): its error against the method's own covariance
    (``truth_comparison.compare_points`` with the joint intervals) and the verdict: the
    mean NEES and the coverage inside their 95 % intervals."""
    from .truth_comparison import compare_points
    where = {str(p): k for k, p in enumerate(point_ids)}
    skip = set(map(str, leave_out))
    ids = res.has([str(p) for p in point_ids if str(p) not in skip])
    k = res.index(ids)
    s = compare_points(res.xyz[k], res.covariance[k], np.asarray(truth_xyz)[[where[p] for p in ids]], False, mm,
                       joint_cov=res.joint(k), redundancy=res.redundancy).summary
    failed = []
    lo, hi = s["mean_nees_interval"]
    if not lo <= s["mean_nees"] <= hi:
        failed.append(f"mean NEES {s['mean_nees']:.2f} outside [{lo:.2f}, {hi:.2f}]")
    lo, hi = s["coverage_interval"]
    if not lo <= s["coverage_95"] <= hi:
        failed.append(f"coverage {100 * s['coverage_95']:.1f} % outside [{100 * lo:.1f}, {100 * hi:.1f}] %")
    keep = ("n_points_compared", "rmse_mm", "mean_sigma_mm", "rmse_over_sigma", "mean_nees", "mean_nees_interval",
            "coverage_95", "coverage_interval")
    return {**{key: s[key] for key in keep},
            "verdict": "consistent" if not failed else "inconsistent: " + "; ".join(failed)}


def study_methods(ctx, res, methods, say=lambda line: None) -> dict:
    """The aerial methods on a rendered study's measured photographs: the network the
    study adjusted (its measured observations and control), the strips from the station
    labels, and the true camera as the calibrated one (what a calibration certificate
    would give; ``bundle_self_calibration`` frees the study's parameters); each method
    against the truth."""
    from dataclasses import replace
    net = res.adjustment.result.solution.net
    true = ctx.image_camera[net.image_ids[0]]
    if len(net.cameras) != 1 or any(ctx.image_camera[i] != true for i in net.image_ids):
        from kembla.adjust.errors import InputError
        raise InputError(f"{ctx.path}: the aerial methods take one camera for all photographs")
    net = replace(net, cameras=[CameraSetup(true)])
    control = network_control(net)
    held = np.flatnonzero(net.fixed_coordinates.any(axis=1))
    if len(held):
        raise_held(net, held)
    strips = strips_from_labels(net.image_ids)
    if strips is None:
        from kembla.adjust.errors import InputError
        raise InputError(f"{ctx.path}: the aerial methods need images named '<strip>.<number>' in strips of two or "
                         "more (as [aerial] names its stations)")
    results = run_methods(net, strips, control, methods, SelfCalibration("fraser", tuple(ctx.free_io.get(true.id, ()))))
    truth_ids = list(ctx.point_ids)
    out = {}
    for name, r in results.items():
        out[name] = {"label": LABELS[name], "sigma0": r.sigma0, "seconds": r.seconds,
                     **compare_with_truth(r, truth_ids, ctx.truth_xyz, control.point_ids, ctx.mm)}
        say(f"  {LABELS[name]}: RMSE x/y/z = " + "/".join(f"{out[name]['rmse_mm'][a]:.2f}" for a in "xyz")
            + " mm against sigma " + "/".join(f"{out[name]['mean_sigma_mm'][a]:.2f}" for a in "xyz")
            + f" mm; {out[name]['verdict']}")
    return out


def raise_held(net, held) -> None:
    from kembla.adjust.errors import InputError
    raise InputError(f"point {net.point_ids[held[0]]} has held coordinates: the aerial methods take weighted "
                     "control only ([control] fixed = false)")
