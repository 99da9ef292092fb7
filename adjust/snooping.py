"""Data snooping with automatic rejection (Baarda 1968; Pope 1976; Marshall 1989 §6.3;
Faig 1976 ch. 7, blunder rejection).

Iterate: adjust, test every image observation (``adjust.reliability``: Baarda's w with
the a priori σ0, or Pope's τ with the estimated one), remove the worst observations
above the boundary, readjust from the last solution, until none is above it or the limit
is reached. One blunder spreads into the residuals of its neighbours — the rays of its
point and the observations of its image, whose tests are correlated with its own — so
the classical snooping (``per_round="one"``) removes only the single worst per
readjustment. The default (``per_round="per_point"``, ``batch_to_reject``) removes in
one readjustment every observation above the boundary that is the worst of its point
and of its image: two such observations share neither a point nor an exterior
orientation (at most the interior orientation of a camera, which the observations of
many images determine), and their tests are correlated only weakly, through the rest of
the network (Förstner 1983). When none is left
above the boundary, every observation rejected so far whose test, were it alone put
back, is no longer above it (``adjust.reliability.readmission_tests``) is put back, and
the snooping goes on one at a time; so the rejected set is the one the one-at-a-time
snooping finds (tests/test_snooping_speed.py), in a few readjustments instead of one per
rejection (bench/bench_snooping.py). A batch that cannot be rejected together (an image
would keep too few points, the adjustment fails) is retried as its worst observation
alone, which then decides as in the one-at-a-time snooping.

A point a rejection leaves without an intersection — fewer than two rays, or rays all
less than ``min_intersection_deg`` apart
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


READMISSION_PASSES = 5   # at most this many times observations are put back (``snoop``)
READMISSION_BAND = 0.02  # and, once each, those this fraction above the boundary (``_readmit``)


@dataclass
class Rejection:
    image: str
    point: str
    x_px: float
    y_px: float
    w: float            # the statistic that decided (w or τ), largest over the two coordinates
    critical: float
    mdb_px: float       # the larger coordinate's MDB at the time, px
    iteration: int      # the readjustment that left it out (1: the first after the adjustment)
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
    adjustments: int = 0     # the readjustments after the first adjustment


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


def batch_to_reject(net, stat: np.ndarray, critical: float, per_round: str) -> np.ndarray:
    """The observations to reject together, worst first: with ``per_round`` "one" the
    single worst above the boundary; with "per_point" every observation above it whose
    statistic is the largest of all those above it both in its point and in its image.

    Baarda's w-tests of two observations are correlated through R_ij = −J_i Q J_jᵀ
    (Förstner 1983: the correlation of the tests, ρ_ij = (P Q_v P)_ij / sqrt((P Q_v P)_ii
    (P Q_v P)_jj)): strongly between the rays of one point (its three coordinates are
    shared by a handful of rays) and between the observations of one image (its camera is
    shared), only through the network's other unknowns otherwise — of the order of one
    over the number of observations of an image or a point. A blunder shows in its
    neighbours of the same point and image, so only the largest of each goes in a round;
    the others are tested again after the readjustment."""
    above = np.flatnonzero(stat > critical)
    order = above[np.argsort(-stat[above], kind="stable")]
    if per_round == "one" or len(order) <= 1:
        return order[:1]
    first_of_point = np.unique(net.obs_point[order], return_index=True)[1]
    first_of_image = np.unique(net.obs_image[order], return_index=True)[1]
    return order[np.intersect1d(first_of_point, first_of_image)]


@dataclass
class _Snooping:
    """The snooping between rounds: the solution, its datum, the original index of each
    of its observations, and what has been rejected (with the original index of each
    tested rejection)."""

    sol: object
    datum: object
    origin: np.ndarray
    rejected: list = field(default_factory=list)
    rejected_origin: list = field(default_factory=list)
    removed_points: list = field(default_factory=list)
    adjustments: int = 0
    tested: int = 0
    readmitted: set = field(default_factory=set)   # original indices of the observations put back


def _try_rejecting(run: _Snooping, batch: np.ndarray, solver, min_deg: float):
    """Readjust without the observations ``batch`` of ``run.sol`` (and the rays of the
    points this leaves unintersected): (solution, datum, drop mask, lost points, their
    reasons), or the reason it cannot be done (an image would keep fewer than three
    points, or the adjustment fails)."""
    cur, sol = run.sol.net, run.sol
    drop = np.zeros(len(cur.obs_point), bool)
    drop[batch] = True
    lost, why = unintersectable_points(cur, sol.state, drop, min_deg)
    drop |= np.isin(cur.obs_point, lost)
    imgs, counts = np.unique(cur.obs_image[~drop], return_counts=True)
    i = batch[0]
    name = f"{cur.image_ids[cur.obs_image[i]]}/{cur.point_ids[cur.obs_point[i]]}"
    if len(imgs) < cur.n_images or (counts < 3).any():
        return f"rejecting observation {name} would leave an image with fewer than three points"
    net2, st2, datum2, _ = without_observations_and_datum(cur, sol.state, run.datum, drop)
    run.adjustments += 1
    try:
        new = solve_bundle(net2, st2, datum2, solver)
    except AdjustmentError as exc:   # the observation stays: the rejected list is what was removed
        return (f"the adjustment failed after rejecting observation {name} (kept, with the solution before "
                f"it): {exc}")
    return new, datum2, drop, lost, why


def _record(run: _Snooping, rel, stat_coord, critical, batch, drop, lost, why, iteration, progress, dropping):
    """Append the rejections of ``batch`` (and the rays of the points ``lost`` with them)
    to ``run``; at most one observation of each point is in a batch."""
    cur = run.sol.net
    stat = stat_coord.max(axis=1)
    for i in batch:   # a loop over the round's rejections, at most one per point
        run.rejected.append(_rejection(cur, rel, stat_coord, critical, i, stat[i], iteration))
        run.rejected_origin.append(int(run.origin[i]))
        run.tested += 1
        progress(run.tested, run.rejected[-1])
    rejected_of_point = dict(zip(cur.obs_point[batch].tolist(), batch.tolist()))
    for p, reason in zip(lost, why):   # a loop over the points dropped
        i = rejected_of_point[int(p)]
        name = f"{cur.image_ids[cur.obs_image[i]]}/{cur.point_ids[p]}"
        rays = np.flatnonzero((cur.obs_point == p) & (np.arange(len(drop)) != i))
        run.rejected += [_rejection(cur, rel, stat_coord, critical, j, stat[j], iteration, "point dropped")
                         for j in rays]
        run.rejected_origin += [-1] * len(rays)
        removed = RemovedPoint(cur.point_ids[p], reason, [cur.image_ids[cur.obs_image[j]] for j in rays], name,
                               iteration)
        run.removed_points.append(removed)
        dropping(removed)
    run.origin = run.origin[~drop]


def _rejection_rounds(run: _Snooping, solver, test, alpha0, beta0, limit, per_round, min_deg, progress, dropping):
    """Test, reject (``batch_to_reject``), readjust from the last solution, until no
    observation is above the boundary or the rejection must stop. A batch that cannot be
    rejected together is retried as its worst observation alone, which decides as the
    one-at-a-time snooping does. Returns (why it stopped, reliability of ``run.sol``)."""
    from .reliability import reliability
    use_tau = test == "pope"
    while True:
        rel = reliability(run.sol, alpha0=alpha0, beta0=beta0, estimated_sigma0=use_tau)
        stat_coord = rel.statistic(use_tau=use_tau)   # 0 where not testable
        critical = rel.tau_critical if use_tau else rel.w_critical
        batch = batch_to_reject(run.sol.net, stat_coord.max(axis=1), critical, per_round)
        if not len(batch):
            return "no observation above the boundary", rel
        if run.tested >= limit:
            return f"the limit of {limit} rejections was reached", rel
        batch = batch[:limit - run.tested]
        outcome = _try_rejecting(run, batch, solver, min_deg)
        if isinstance(outcome, str) and len(batch) > 1:
            batch = batch[:1]
            outcome = _try_rejecting(run, batch, solver, min_deg)
        if isinstance(outcome, str):
            return outcome, rel
        new, datum2, drop, lost, why = outcome
        _record(run, rel, stat_coord, critical, batch, drop, lost, why, run.adjustments, progress, dropping)
        run.sol, run.datum = new, datum2


def _readmit(run: _Snooping, net, solver, test, alpha0, beta0) -> bool:
    """Put back every observation rejected by its test whose point is still adjusted and
    whose test, were it alone added back, is no longer above the boundary
    (``adjust.reliability.readmission_tests``), and, once each, those within
    ``READMISSION_BAND`` of it: two observations rejected in different rounds may each
    stay above it while the other is out and both fall below it together (the order of
    the one-at-a-time snooping keeps both), and the test put back is a first-order one.
    The one-at-a-time rounds that follow reject again those still above it. Readjust;
    True when any was put back."""
    from .reliability import readmission_tests
    cur = run.sol.net
    where = {p: k for k, p in enumerate(cur.point_ids)}
    cand = [k for k, (r, o) in enumerate(zip(run.rejected, run.rejected_origin)) if o >= 0 and r.point in where]
    if not cand:
        return False
    orig = np.array([run.rejected_origin[k] for k in cand])
    pts = np.array([where[net.point_ids[p]] for p in net.obs_point[orig]])
    excluded = replace(cur, obs_image=net.obs_image[orig], obs_point=pts, obs_uv=net.obs_uv[orig],
                       obs_cov_px=net.obs_cov_px[orig])
    stat, critical = readmission_tests(run.sol, excluded, alpha0=alpha0, beta0=beta0,
                                       estimated_sigma0=test == "pope")
    again = np.isin(orig, list(run.readmitted))
    back = (stat.max(axis=1) <= critical) | ((stat.max(axis=1) <= critical * (1 + READMISSION_BAND)) & ~again)
    if not back.any():
        return False
    origin = np.concatenate([run.origin, orig[back]])
    order = np.argsort(origin, kind="stable")   # the original order of the observations
    cat = lambda a, b: np.concatenate([a, b])[order]   # noqa: E731
    net2 = replace(cur, obs_image=cat(cur.obs_image, excluded.obs_image[back]),
                   obs_point=cat(cur.obs_point, pts[back]), obs_uv=cat(cur.obs_uv, excluded.obs_uv[back]),
                   obs_cov_px=cat(cur.obs_cov_px, excluded.obs_cov_px[back]))
    run.adjustments += 1
    try:
        new = solve_bundle(net2, run.sol.state, run.datum, solver)
    except AdjustmentError:   # keep them out: the rejected list stays what was removed
        return False
    gone = {cand[k] for k in np.flatnonzero(back)}
    run.readmitted |= set(orig[back].tolist())
    run.rejected = [r for k, r in enumerate(run.rejected) if k not in gone]
    run.rejected_origin = [o for k, o in enumerate(run.rejected_origin) if k not in gone]
    run.tested -= len(gone)
    run.sol, run.origin = new, origin[order]
    return True


def snoop(net, initial, datum=None, solver: SolverOptions | None = None, alpha0: float = 0.001,
          beta0: float = 0.8, test: str = "baarda", max_rejections: int | None = None, robust: bool = False,
          progress=lambda *a: None, min_intersection_deg: float | None = None,
          dropping=lambda removed: None, per_round: str = "per_point") -> SnoopingResult:
    """Data snooping with iterative rejection (module docstring). ``test``: "baarda"
    (w, a priori σ0 = 1) or "pope" (τ = w / σ̂0). ``max_rejections``: default 5 % of
    the observations. ``progress(k, rejection)`` after each rejection, ``dropping(removed
    point)`` for each point dropped; ``min_intersection_deg``: a point whose rays come
    closer than this is dropped (default ``adjust.diagnostics.MIN_INTERSECTION_DEG``).
    ``per_round``: "one" rejects one observation per readjustment; "per_point" (default)
    several (``batch_to_reject``), then puts back those whose test, with the others out,
    is no longer above the boundary (``_readmit``), and finishes one at a time."""
    from .diagnostics import MIN_INTERSECTION_DEG
    if test not in ("baarda", "pope"):
        raise ValueError(f"test must be 'baarda' or 'pope', got {test!r}")
    if per_round not in ("one", "per_point"):
        raise ValueError(f"per_round must be 'one' or 'per_point', got {per_round!r}")
    solver = solver or SolverOptions()
    min_deg = MIN_INTERSECTION_DEG if min_intersection_deg is None else float(min_intersection_deg)
    limit = int(0.05 * len(net.obs_point)) if max_rejections is None else int(max_rejections)
    start = initial
    if robust:
        start = robust_reweighting(net, initial, datum, solver).state
    run = _Snooping(solve_bundle(net, start, datum, solver), datum, np.arange(len(net.obs_point)))
    rounds = lambda how: _rejection_rounds(run, solver, test, alpha0, beta0, limit, how, min_deg,  # noqa: E731
                                           progress, dropping)
    stopped, rel = rounds(per_round)
    for _ in range(READMISSION_PASSES if per_round != "one" else 0):   # a few passes, until none is put back
        if stopped != "no observation above the boundary" or not _readmit(run, net, solver, test, alpha0, beta0):
            break
        stopped, rel = rounds("one")
    return SnoopingResult(run.sol, run.rejected, stopped, run.removed_points, rel, run.adjustments)
