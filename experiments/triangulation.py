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
from kembla.adjust.aerial.network_models import network_models, strip_start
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


def control_network(net: Network, control: Control, free: tuple = ()) -> Network:
    """The network with ``control`` as its weighted control (infinite sigmas: components
    not observed) and the named interior parameters free."""
    from dataclasses import replace
    index = {str(p): k for k, p in enumerate(net.point_ids)}
    cov = np.einsum("ka,ab->kab", np.asarray(control.sigma, float) ** 2, np.eye(3))
    setup = CameraSetup.self_calibrating(net.cameras[0].camera, free=free) if free else net.cameras[0]
    return replace(net, cameras=[setup], control_point=np.array([index[str(p)] for p in control.point_ids], int),
                   control_xyz=np.asarray(control.xyz, float), control_cov=cov)


def run_bundle(net: Network, strips: dict, control: Control, free: tuple = (), name: str = "bundle") -> MethodResult:
    from kembla.adjust.datum import DatumSpec
    from kembla.adjust.run import ReliabilityOptions, run_adjustment
    t0 = time.perf_counter()
    start = strip_start(net, strips, control)
    adjusted = run_adjustment(control_network(net, control, free), initial=start, datum=DatumSpec("control"),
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


def run_methods(net: Network, strips: dict, control: Control, methods=METHODS, free: tuple = (),
                degrees=(2, 2)) -> dict:
    """Every method on the same photographs and control: method -> ``MethodResult``."""
    out, models = {}, None
    for m in methods:   # the methods: a handful
        if m.startswith("bundle"):
            out[m] = run_bundle(net, strips, control, free if m == "bundle_self_calibration" else (), m)
            continue
        if models is None:
            t0 = time.perf_counter()
            models = network_models(net, strips)
            formation = time.perf_counter() - t0
        out[m] = run_block_method(m, models, control, degrees)
        out[m].seconds += formation
    return out
