"""Data snooping with automatic rejection (Baarda 1968; Pope 1976; Marshall 1989 §6.3;
Faig 1976 ch. 7, blunder rejection).

Iterate: adjust, test every image observation (``adjust.reliability``: Baarda's w with
the a priori σ0, or Pope's τ with the estimated one), remove the single worst
observation above the boundary, readjust from the last solution, until none is above it
or the limit is reached. Only one observation goes per iteration because one blunder
spreads into the residuals of its neighbours. A point the rejection leaves without an
intersection — fewer than two rays, or rays all less than ``min_intersection_deg`` apart
(``adjust.diagnostics.intersection_angle_deg``; default the refusal threshold
``MIN_INTERSECTION_DEG``) — is dropped from the network with its remaining rays (unless
control, a held coordinate or a distance holds it): it is recorded in
``SnoopingResult.removed_points`` with the reason, its rays among the rejected
observations, and the snooping goes on. An image left with fewer than three points is not
allowed to lose more (the rejection stops there, and says so); so does a rejection after
which the network cannot be adjusted (the observation is then kept, and the solution is
the one before it).

Optionally a first pass of robust reweighting (Huber's ψ on the whitened residuals,
iteratively reweighted least squares) brings badly contaminated data near the right
solution before the tests, which need a solution not already bent by the blunders.

Rejected observations are never dropped silently: each is returned with its image,
point, pixel coordinates, test value, boundary and MDB at the time it was rejected. The
rejected list is exactly the set of observations missing from the final solution's
network.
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
    reason: str = "test"   # test | point dropped (the rays of a point that could no longer be intersected)
    redundancy: float = float("nan")   # the deciding coordinate's redundancy number at the time

    def as_dict(self) -> dict:
        return {"image": self.image, "point": self.point, "x_px": self.x_px, "y_px": self.y_px, "w": self.w,
                "critical": self.critical, "mdb_px": self.mdb_px, "iteration": self.iteration,
                "reason": self.reason}


@dataclass
class RemovedPoint:
    """A point dropped because a rejection left it without an intersection."""

    point: str
    why: str              # "fewer than two rays left" | "its rays are less than 0.2° apart"
    images: list          # the images of its rays left out with it
    after: str            # the rejected observation, image/point ("": before the adjustment)
    iteration: int        # the rejection's iteration (0: before the adjustment)

    def line(self) -> str:
        rays = f"its ray(s) in image(s) {', '.join(self.images)} left out" if self.images else "no rays left"
        after = f"after rejecting {self.after} " if self.after else ""
        return f"dropped point {self.point}: {after}{self.why}; {rays}"

    def as_dict(self) -> dict:
        return {"point": self.point, "why": self.why, "images": list(self.images), "after": self.after,
                "iteration": self.iteration}


@dataclass
class SnoopingResult:
    solution: object
    rejected: list = field(default_factory=list)
    stopped: str = ""        # why the iteration ended
    removed_points: list = field(default_factory=list)   # RemovedPoint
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


def unintersectable_points(net, st, drop: np.ndarray, min_intersection_deg: float) -> tuple[np.ndarray, list]:
    """The points that the observations kept (``~drop``) no longer intersect: fewer than
    two rays, or all rays less than ``min_intersection_deg`` apart; points held by
    control, a held coordinate or a distance are exempt. Returns (indices, reasons)."""
    from .diagnostics import held_points, intersection_angle_deg
    keep = ~drop
    rays = np.bincount(net.obs_point[keep], minlength=net.n_points)
    lost_rays = np.bincount(net.obs_point[drop], minlength=net.n_points) > 0
    angle = intersection_angle_deg(net, st, keep)
    few, narrow = rays < 2, (rays >= 2) & (angle < min_intersection_deg)
    lost = np.flatnonzero(lost_rays & (few | narrow) & ~held_points(net))
    why = ["fewer than two rays are left" if few[p] else
           f"its rays are less than {min_intersection_deg:g}° apart ({angle[p]:.3g}°)" for p in lost]
    return lost, why


def _rejection(cur, rel, stat_coord, critical, i, value, iteration, reason="test") -> Rejection:
    """The record of rejecting observation ``i`` of the network ``cur``."""
    pitch = cur.pixel_pitch()[cur.obs_image[i]]
    a = int(np.argmax(stat_coord[i]))
    return Rejection(cur.image_ids[cur.obs_image[i]], cur.point_ids[cur.obs_point[i]], float(cur.obs_uv[i, 0]),
                     float(cur.obs_uv[i, 1]), float(value), critical, float(np.nanmax(rel.mdb_mm[i] / pitch)),
                     iteration, reason, float(rel.redundancy[i, a]))


def snoop(net, initial, datum=None, solver: SolverOptions | None = None, alpha0: float = 0.001,
          beta0: float = 0.8, test: str = "baarda", max_rejections: int | None = None, robust: bool = False,
          progress=lambda *a: None, min_intersection_deg: float | None = None,
          dropping=lambda removed: None) -> SnoopingResult:
    """Data snooping with iterative rejection (module docstring). ``test``: "baarda"
    (w, a priori σ0 = 1) or "pope" (τ = w / σ̂0). ``max_rejections``: default 5 % of
    the observations. ``progress(k, rejection)`` after each rejection, ``dropping(removed
    point)`` for each point dropped; ``min_intersection_deg``: a point whose rays come
    closer than this is dropped (default ``adjust.diagnostics.MIN_INTERSECTION_DEG``)."""
    from .diagnostics import MIN_INTERSECTION_DEG
    from .reliability import reliability
    if test not in ("baarda", "pope"):
        raise ValueError(f"test must be 'baarda' or 'pope', got {test!r}")
    solver = solver or SolverOptions()
    min_deg = MIN_INTERSECTION_DEG if min_intersection_deg is None else float(min_intersection_deg)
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
        stat_coord = rel.statistic(use_tau=test == "pope")   # 0 where not testable
        critical = rel.tau_critical if test == "pope" else rel.w_critical
        if value <= critical:
            break
        if it == limit:
            stopped = f"the limit of {limit} rejections was reached"
            break
        cur = sol.net
        drop = np.zeros(len(cur.obs_point), bool)
        drop[i] = True
        lost, why = unintersectable_points(cur, sol.state, drop, min_deg)
        drop |= np.isin(cur.obs_point, lost)
        # an image must keep three points
        imgs, counts = np.unique(cur.obs_image[~drop], return_counts=True)
        name = f"{cur.image_ids[cur.obs_image[i]]}/{cur.point_ids[cur.obs_point[i]]}"
        if len(imgs) < cur.n_images or (counts < 3).any():
            stopped = f"rejecting observation {name} would leave an image with fewer than three points"
            break
        net2, st2, datum2, _ = without_observations_and_datum(cur, sol.state, datum, drop)
        try:
            new = solve_bundle(net2, st2, datum2, solver)
        except AdjustmentError as exc:   # the observation stays: the rejected list is what was removed
            stopped = (f"the adjustment failed after rejecting observation {name} (kept, with the solution before "
                       f"it): {exc}")
            break
        stat = stat_coord.max(axis=1)
        rejected.append(_rejection(cur, rel, stat_coord, critical, i, value, it + 1))
        progress(it + 1, rejected[-1])
        for p, reason in zip(lost, why):
            rays = np.flatnonzero((cur.obs_point == p) & (np.arange(len(drop)) != i))
            rejected += [_rejection(cur, rel, stat_coord, critical, j, stat[j], it + 1, "point dropped") for j in rays]
            removed = RemovedPoint(cur.point_ids[p], reason, [cur.image_ids[cur.obs_image[j]] for j in rays], name,
                                   it + 1)
            removed_points.append(removed)
            dropping(removed)
        sol, datum = new, datum2
    return SnoopingResult(sol, rejected, stopped, removed_points, rel)
