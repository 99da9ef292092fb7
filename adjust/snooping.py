"""Data snooping with automatic rejection (Baarda 1968; Pope 1976; Marshall 1989 §6.3;
Faig 1976 ch. 7, blunder rejection).

Iterate: adjust, test every image observation (``adjust.reliability``: Baarda's w with
the a priori σ0, or Pope's τ with the estimated one), remove the single worst
observation above the boundary, readjust from the last solution, until none is above it
or the limit is reached. Only one observation goes per iteration because one blunder
spreads into the residuals of its neighbours. A point left with fewer than two rays (and
no control or distance holding it) goes with it, and so does its last ray; an image left
with fewer than three points is not allowed to lose more (the rejection stops there, and
says so).

Optionally a first pass of robust reweighting (Huber's ψ on the whitened residuals,
iteratively reweighted least squares) brings badly contaminated data near the right
solution before the tests, which need a solution not already bent by the blunders.

Rejected observations are never dropped silently: each is returned with its image,
point, pixel coordinates, test value, boundary and MDB at the time it was rejected.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .bundle import SolverOptions, solve_bundle
from .errors import AdjustmentError


@dataclass
class Rejection:
    image: str
    point: str
    x_px: float
    y_px: float
    w: float            # the statistic that decided (w or τ), largest over the two coordinates
    critical: float
    mdb_px: float       # the larger coordinate's MDB at the time, px
    iteration: int
    reason: str = "test"   # test | last ray of its point
    redundancy: float = float("nan")   # the deciding coordinate's redundancy number at the time

    def as_dict(self) -> dict:
        return {"image": self.image, "point": self.point, "x_px": self.x_px, "y_px": self.y_px, "w": self.w,
                "critical": self.critical, "mdb_px": self.mdb_px, "iteration": self.iteration,
                "reason": self.reason}


@dataclass
class SnoopingResult:
    solution: object
    rejected: list = field(default_factory=list)
    stopped: str = ""        # why the iteration ended
    removed_points: list = field(default_factory=list)
    reliability: object = None   # adjust.reliability.Reliability of ``solution``


def without_observations(net, state, drop: np.ndarray):
    """The network and state without the observations ``drop`` (bool, (m,)) and without
    the points this leaves unobserved. Returns (net, state, kept observation indices,
    kept point indices)."""
    keep_obs = np.flatnonzero(~drop)
    used = np.zeros(net.n_points, bool)
    used[net.obs_point[keep_obs]] = True
    used[net.control_point] = True
    used[net.distance_points.ravel()] = True
    kp = np.flatnonzero(used)
    new_index = np.full(net.n_points, -1)
    new_index[kp] = np.arange(len(kp))
    fixed = None if net.fixed_coordinates is None else net.fixed_coordinates[kp]
    out = replace(net, point_ids=[net.point_ids[i] for i in kp], obs_image=net.obs_image[keep_obs],
                  obs_point=new_index[net.obs_point[keep_obs]], obs_uv=net.obs_uv[keep_obs],
                  obs_cov_px=net.obs_cov_px[keep_obs], control_point=new_index[net.control_point],
                  fixed_coordinates=fixed, distance_points=new_index[net.distance_points])
    st = state.copy()
    st.xyz = state.xyz[kp]
    return out, st, keep_obs, kp


def without_observations_and_datum(net, state, datum, drop: np.ndarray):
    """``without_observations`` and the datum's inner-constraint points renumbered for
    the points kept. Returns (net, state, datum, kept observation indices)."""
    net2, st2, keep_obs, kp = without_observations(net, state, drop)
    if datum is not None and datum.inner_points is not None:
        remap = np.full(net.n_points, -1)
        remap[kp] = np.arange(len(kp))
        pts = remap[np.asarray(datum.inner_points)]
        datum = replace(datum, inner_points=pts[pts >= 0])
    return net2, st2, datum, keep_obs


def robust_reweighting(net, initial, datum, solver, k: float = 1.5, iterations: int = 5):
    """Huber IRLS: observations whose whitened residual norm exceeds ``k`` get their
    covariance inflated by |e|/k (Huber's weight k/|e|); returns the solution of the
    last pass, a state to start the tests from."""
    st, cov = initial, net.obs_cov_px.copy()
    sol = None
    for _ in range(iterations):  # a few reweighting passes
        sol = solve_bundle(replace(net, obs_cov_px=cov), st, datum, solver)
        e = np.linalg.norm(sol.lin.image["e"], axis=1) * np.sqrt(np.einsum("kii->k", cov) /
                                                                np.einsum("kii->k", net.obs_cov_px))
        factor = np.maximum(e / k, 1.0)
        cov = net.obs_cov_px * factor[:, None, None]
        st = sol.state
    return sol


def snoop(net, initial, datum=None, solver: SolverOptions | None = None, alpha0: float = 0.001,
          beta0: float = 0.8, test: str = "baarda", max_rejections: int | None = None, robust: bool = False,
          progress=lambda *a: None) -> SnoopingResult:
    """Data snooping with iterative rejection (module docstring). ``test``: "baarda"
    (w, a priori σ0 = 1) or "pope" (τ = w / σ̂0). ``max_rejections``: default 5 % of
    the observations."""
    from .reliability import reliability
    if test not in ("baarda", "pope"):
        raise ValueError(f"test must be 'baarda' or 'pope', got {test!r}")
    solver = solver or SolverOptions()
    limit = int(0.05 * len(net.obs_point)) if max_rejections is None else int(max_rejections)
    start = initial
    if robust:
        start = robust_reweighting(net, initial, datum, solver).state
    sol = solve_bundle(net, start, datum, solver)
    rejected, removed_points = [], []
    stopped = "no observation above the boundary"
    for it in range(limit + 1):  # one rejection per adjustment
        rel = reliability(sol, alpha0=alpha0, beta0=beta0, estimated_sigma0=test == "pope")
        i, value = rel.worst(use_tau=test == "pope")
        stat_coord = np.abs(rel.tau if test == "pope" else rel.w)
        stat = stat_coord.max(axis=1)
        critical = rel.tau_critical if test == "pope" else rel.w_critical
        if value <= critical:
            break
        if it == limit:
            stopped = f"the limit of {limit} rejections was reached"
            break
        cur = sol.net
        drop = np.zeros(len(cur.obs_point), bool)
        drop[i] = True
        # a point left with one ray goes, with its last ray
        p = cur.obs_point[i]
        held = p in set(cur.control_point.tolist()) | set(cur.distance_points.ravel().tolist())
        rays = np.flatnonzero((cur.obs_point == p) & ~drop)
        last = rays if (len(rays) < 2 and not held) else np.zeros(0, int)
        drop[last] = True
        # an image must keep three points
        imgs, counts = np.unique(cur.obs_image[~drop], return_counts=True)
        if len(imgs) < cur.n_images or (counts < 3).any():
            stopped = f"rejecting observation {cur.image_ids[cur.obs_image[i]]}/{cur.point_ids[p]} would leave an " \
                      f"image with fewer than three points"
            break
        pitch = cur.pixel_pitch()[cur.obs_image[i]]
        mdb_px = float(np.max(rel.mdb_mm[i] / pitch))
        a = int(np.argmax(stat_coord[i]))
        rejected.append(Rejection(cur.image_ids[cur.obs_image[i]], cur.point_ids[p], float(cur.obs_uv[i, 0]),
                                  float(cur.obs_uv[i, 1]), value, critical, mdb_px, it + 1,
                                  redundancy=float(rel.redundancy[i, a])))
        for j in last:
            rejected.append(Rejection(cur.image_ids[cur.obs_image[j]], cur.point_ids[p], float(cur.obs_uv[j, 0]),
                                      float(cur.obs_uv[j, 1]), float(stat[j]), critical,
                                      float(np.max(rel.mdb_mm[j] / cur.pixel_pitch()[cur.obs_image[j]])), it + 1,
                                      "last ray of its point"))
        if len(last):
            removed_points.append(cur.point_ids[p])
        net2, st2, datum2, _ = without_observations_and_datum(cur, sol.state, datum, drop)
        progress(it + 1, rejected[-1 - len(last)])
        try:
            sol = solve_bundle(net2, st2, datum2, solver)
        except AdjustmentError as exc:
            stopped = f"the adjustment failed after rejecting {len(rejected)} observations: {exc}"
            break
        datum = datum2
    return SnoopingResult(sol, rejected, stopped, removed_points, rel)
