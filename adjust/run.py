"""One path from a network to a solution: :func:`run_adjustment`.

Every input becomes a :class:`~adjust.network.Network`, approximate values and the
options below: a project file (``adjust.project_file.load_project``, adjusted by
:func:`adjust_project`), a design (``adjust.design.design_network``, the pre-analysis)
and a study (its measured observations put into the design's network).
:func:`run_adjustment` chooses the estimation,

* variance components alternated with data snooping
  (``adjust.variance_components.snoop_with_components``),
* variance components (``adjust.variance_components.estimate_components``),
* data snooping with automatic rejection (``adjust.snooping.snoop``), or
* one adjustment (``adjust.bundle.solve_bundle``),

and names in a warning the points left on weakly intersecting rays
(``adjust.diagnostics.weak_points``; with ``ReliabilityOptions.drop_weak_points`` they
are left out before the adjustment instead), and computes, before anything is
written, the reliability of every observation
(``adjust.reliability``), the residuals and every precision measure
(``adjust.precision.precision_measures``) with the covariance scaled as asked. The
writers (``adjust.results_files``) only format the :class:`AdjustmentResult`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields

import numpy as np

from .bundle import Solution, SolverOptions, solve_bundle
from .covariance import Covariance
from .datum import DatumSpec
from .network import Network, State
from .precision import PrecisionMeasures, precision_measures
from .units import mm_per_unit


@dataclass(frozen=True)
class ReliabilityOptions:
    """Tests of the observations (docs/reliability.md): ``test`` "baarda" (w with the a
    priori σ0), "pope" (τ with the estimated σ0) or "none"; ``alpha`` the level of each
    coordinate's test and ``power`` the β0 of the minimal detectable biases; ``reject``
    data snooping with automatic rejection of at most ``max_rejections`` observations
    (default 5 % of the image observations), after a robust (Huber) pass when
    ``robust``; ``drop_weak_points``: points whose rays are all less than
    ``adjust.diagnostics.WEAK_INTERSECTION_DEG`` apart are left out of the adjustment
    (and data snooping drops those its rejections leave so) instead of being named in a
    warning."""

    test: str = "baarda"
    alpha: float = 0.001
    power: float = 0.8
    reject: bool = False
    max_rejections: int | None = None
    robust: bool = False
    drop_weak_points: bool = False

    def __post_init__(self):
        if self.test not in ("baarda", "pope", "none"):
            raise ValueError(f"test must be 'baarda', 'pope' or 'none', got {self.test!r}")
        if self.reject and self.test == "none":
            raise ValueError("rejection needs a test ('baarda' or 'pope')")

    @classmethod
    def from_dict(cls, options: dict | None) -> "ReliabilityOptions":
        """From a dict with (some of) the field names, e.g. a project file's ``[reliability]``."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in (options or {}).items() if k in names})

    @property
    def uses_tau(self) -> bool:
        return self.test == "pope"


@dataclass(frozen=True)
class VarianceComponentOptions:
    """Variance components of the image observations (docs/variance-components.md): the
    groupings ``by`` ("point", "image", "camera"), the least redundancy a group needs to
    get its own factor, the convergence tolerance and the iteration limit."""

    by: tuple = ("point", "image")
    min_redundancy: float = 5.0
    tolerance: float = 0.01
    max_iterations: int = 30

    @classmethod
    def from_dict(cls, options: dict | None) -> "VarianceComponentOptions | None":
        """From a project file's ``[variance_components]`` (None: not estimated)."""
        if options is None:
            return None
        names = {f.name for f in fields(cls)}
        out = {k: v for k, v in options.items() if k in names}
        if "by" in out:
            out["by"] = tuple(out["by"])
        return cls(**out)


@dataclass
class Residuals:
    """Residuals of a solution: image residuals in pixels (u right, v down) and
    normalised (the norm of the whitened 2-vector), the RMS of every observation group,
    control points (estimated minus observed) and exterior orientation observations
    (estimated minus observed; NaN where an image has only one of the two kinds)."""

    image_px: np.ndarray          # (m, 2)
    image_normalised: np.ndarray  # (m,)
    groups: dict                  # group name -> {"n", "rms_normalised"[, "rms_px"]}
    control: np.ndarray           # (k, 3), object units
    exterior_images: np.ndarray   # (e,) indices of images with observed orientation
    position: np.ndarray          # (e, 3) object units
    attitude_deg: np.ndarray      # (e, 3) rotation vector of R_est R_obsᵀ


@dataclass
class AdjustmentResult:
    """A solution with everything computed about it: the covariance as chosen (σ0² Q
    a posteriori, or Q a priori), the precision measures, the residuals, the
    reliability (None with test "none"), the observations rejected by data snooping
    and why it stopped, the points left out (``removed_points``: weak ones dropped
    before the adjustment, and those data snooping dropped, ``adjust.snooping.RemovedPoint``),
    the ids of the points left on weakly intersecting rays (``weak_points``), the variance
    components and how far their weights moved the solution, and the timings."""

    solution: Solution
    covariance: Covariance
    precision: PrecisionMeasures
    residuals: Residuals
    reliability: object | None            # adjust.reliability.Reliability
    reliability_options: ReliabilityOptions
    rejected: list                        # adjust.snooping.Rejection
    snooping_stopped: str | None
    variance_components: object | None    # adjust.variance_components.VarianceComponents
    weight_sensitivity: dict | None
    units: str
    timing_s: dict
    removed_points: list = field(default_factory=list)
    weak_points: list = field(default_factory=list)

    @property
    def network(self) -> Network:
        """The adjusted network (without the observations data snooping rejected)."""
        return self.solution.net

    @property
    def state(self) -> State:
        return self.solution.state

    @property
    def sigma0(self) -> float:
        return self.solution.sigma0

    @property
    def converged(self) -> bool:
        return self.solution.converged


@dataclass
class _Estimate:
    solution: Solution
    reliability: object | None = None
    rejected: tuple = ()
    stopped: str | None = None
    components: object | None = None
    removed_points: tuple = ()


def describe_sigma_factors(components) -> str:
    """"point sigma factors 0.81-1.30; image sigma factors ..." of variance components."""
    groups = components.as_dict()["groups"]
    return "; ".join(f"{g} sigma factors {lo:.2f}-{hi:.2f}" for g in components.by
                     for lo, hi in [groups[g]["sigma_factor_range"] or (1.0, 1.0)])


def _snooping_line(ro: ReliabilityOptions) -> str:
    return f"data snooping: {ro.test}, alpha {ro.alpha} per coordinate, power {ro.power}"


def _snoop_with_components(network, initial, datum, solver, ro, vc, log) -> _Estimate:
    from .variance_components import snoop_with_components
    log(_snooping_line(ro) + ", alternated with the variance components")
    result, comp = snoop_with_components(
        network, initial, datum, solver, vc.by, ro.alpha, ro.power, ro.test, ro.max_rejections, ro.robust,
        vc.min_redundancy, vc.tolerance, vc.max_iterations,
        progress=lambda k, n, c: log(f"round {k}: {n} observation(s) rejected with {describe_sigma_factors(c)}"),
        min_intersection_deg=_min_intersection_deg(ro))
    for removed in result.removed_points:
        log(removed.line())
    log(_rejected_line(result))
    return _Estimate(result.solution, result.reliability, tuple(result.rejected), result.stopped, comp,
                     tuple(result.removed_points))


def _components(network, initial, datum, solver, vc, log) -> _Estimate:
    from .variance_components import estimate_components
    comp, sol = estimate_components(
        network, initial, datum, solver, vc.by, None, vc.min_redundancy, vc.tolerance, vc.max_iterations,
        progress=lambda k, change: log(f"variance components, iteration {k}: largest change {change:.3f}"))
    return _Estimate(sol, components=comp)


def _min_intersection_deg(ro: ReliabilityOptions) -> float:
    """Below which intersection angle data snooping drops a point its rejections leave."""
    from .diagnostics import MIN_INTERSECTION_DEG, WEAK_INTERSECTION_DEG
    return WEAK_INTERSECTION_DEG if ro.drop_weak_points else MIN_INTERSECTION_DEG


def _rejected_line(result) -> str:
    """"12 observation(s) rejected; 1 point(s) dropped with 2 more; stopped: ..." of a
    ``adjust.snooping.SnoopingResult``."""
    tested = sum(r.reason == "test" for r in result.rejected)
    more = len(result.rejected) - tested
    dropped = (f"; {len(result.removed_points)} point(s) dropped with their {more} other observation(s)"
               if result.removed_points else "")
    return f"{tested} observation(s) rejected{dropped}; stopped: {result.stopped}"


def _snoop(network, initial, datum, solver, ro, log) -> _Estimate:
    from .snooping import snoop

    def rejecting(k, r):
        log(f"rejected {r.image}/{r.point}: {'tau' if ro.uses_tau else 'w'} = {r.w:.2f} > {r.critical:.2f} "
            f"(MDB {r.mdb_px:.3f} px)")
    log(_snooping_line(ro) + (", after a robust (Huber) pass" if ro.robust else ""))
    result = snoop(network, initial, datum, solver, ro.alpha, ro.power, ro.test, ro.max_rejections, ro.robust,
                   rejecting, _min_intersection_deg(ro), lambda removed: log(removed.line()))
    log(_rejected_line(result))
    return _Estimate(result.solution, result.reliability, tuple(result.rejected), result.stopped,
                     removed_points=tuple(result.removed_points))


def _one_adjustment(network, initial, datum, solver, log) -> _Estimate:
    def progress(i, cost, step):
        log(f"iteration {i:2d}: v'Pv = {cost:.6g}, step = {step:.2e} sigma")
    return _Estimate(solve_bundle(network, initial, datum, solver, progress=progress))


def _estimate(network, initial, datum, solver, ro: ReliabilityOptions, vc, log) -> _Estimate:
    """The choice of estimation (module docstring)."""
    if vc is not None:
        log(f"variance components by {' x '.join(vc.by)} (groups with redundancy >= {vc.min_redundancy:g})")
        if ro.reject:
            return _snoop_with_components(network, initial, datum, solver, ro, vc, log)
        return _components(network, initial, datum, solver, vc, log)
    if ro.reject:
        return _snoop(network, initial, datum, solver, ro, log)
    return _one_adjustment(network, initial, datum, solver, log)


def image_residuals_px(sol: Solution) -> np.ndarray:
    """(m, 2) image residuals in pixels, u right and v down (the solver's are in mm, y up)."""
    v = sol.lin.image["v"]
    pitch = sol.net.pixel_pitch()[sol.net.obs_image]
    return np.stack([v[:, 0] / pitch[:, 0], -v[:, 1] / pitch[:, 1]], axis=1)


def _residual_groups(sol: Solution, v_px: np.ndarray) -> dict:
    img = sol.lin.image
    groups = {"image": {"n": int(len(v_px)), "rms_px": float(np.sqrt((v_px ** 2).mean())),
                        "rms_normalised": float(np.sqrt((img["e"] ** 2).mean()))}}
    for g in sol.lin.groups:
        groups[g.name] = {"n": int(len(g.e)), "rms_normalised": float(np.sqrt((g.e ** 2).mean()))}
    if len(sol.lin.control_e):
        groups["control"] = {"n": int(len(sol.lin.control_e)),
                             "rms_normalised": float(np.sqrt((sol.lin.control_e ** 2).mean()))}
    return groups


def _exterior_residuals(sol: Solution):
    """Images with observed orientation, and their position and attitude residuals."""
    from .rotation import vector_from_rotation
    net, st = sol.net, sol.state
    rows = np.unique(np.concatenate([net.position_image, net.attitude_image])).astype(int)
    where = np.full(net.n_images, -1)
    where[rows] = np.arange(len(rows))
    dpos = np.full((len(rows), 3), np.nan)
    datt = np.full((len(rows), 3), np.nan)
    dpos[where[net.position_image]] = st.X0[net.position_image] - net.position_xyz
    if len(net.attitude_image):
        psi = vector_from_rotation(st.R[net.attitude_image] @ np.swapaxes(net.attitude_R, 1, 2))
        datt[where[net.attitude_image]] = np.degrees(psi)
    return rows, dpos, datt


def solution_residuals(sol: Solution) -> Residuals:
    """:class:`Residuals` of a solution."""
    v_px = image_residuals_px(sol)
    rows, dpos, datt = _exterior_residuals(sol)
    return Residuals(v_px, np.linalg.norm(sol.lin.image["e"], axis=1), _residual_groups(sol, v_px),
                     sol.state.xyz[sol.net.control_point] - sol.net.control_xyz, rows, dpos, datt)


def _pairs_in(solution_net: Network, network: Network, pairs) -> list:
    """Point-index pairs of ``network`` renumbered for the solution's network (data
    snooping may have removed points; pairs with a removed point are left out)."""
    where = {p: k for k, p in enumerate(solution_net.point_ids)}
    ids = [(network.point_ids[a], network.point_ids[b]) for a, b in pairs]
    return [(where[a], where[b]) for a, b in ids if a in where and b in where]


def drop_weak_points(network: Network, initial: State, datum: DatumSpec | None, log):
    """The network, approximate values and datum without the points on weakly
    intersecting rays (``adjust.diagnostics.weak_points``), said in one line; and the
    points dropped (``adjust.snooping.RemovedPoint``)."""
    from .diagnostics import WEAK_INTERSECTION_DEG, describe_points, weak_points
    from .snooping import RemovedPoint, without_observations_and_datum
    weak = weak_points(network, initial)
    if not len(weak):
        return network, initial, datum, []
    log(f"dropped {len(weak)} point(s) on weakly intersecting rays (less than {WEAK_INTERSECTION_DEG:g}° apart): "
        f"{describe_points(network, weak)} ([reliability] drop_weak_points)")
    images = [[network.image_ids[j] for j in network.obs_image[network.obs_point == p]] for p in weak]
    removed = [RemovedPoint(network.point_ids[p], f"its rays are less than {WEAK_INTERSECTION_DEG:g}° apart", imgs,
                            "", 0) for p, imgs in zip(weak, images)]
    net, st, datum, _ = without_observations_and_datum(network, initial, datum, np.isin(network.obs_point, weak))
    return net, st, datum, removed


def warn_weak_points(sol: Solution, ro: ReliabilityOptions, log) -> list:
    """Name the points of the solution on weakly intersecting rays in a warning line;
    their ids."""
    from .diagnostics import WEAK_INTERSECTION_DEG, describe_points, weak_points
    weak = weak_points(sol.net, sol.state)
    if len(weak):
        hint = "" if ro.drop_weak_points else "; [reliability] drop_weak_points = true drops them"
        log(f"warning: {len(weak)} point(s) on weakly intersecting rays (less than {WEAK_INTERSECTION_DEG:g}° "
            f"apart): {describe_points(sol.net, weak)}; their coordinates are poorly determined{hint}")
    return [sol.net.point_ids[p] for p in weak]


def run_adjustment(network: Network, *, initial: State, datum: DatumSpec | None = None,
                   solver: SolverOptions | None = None, reliability: ReliabilityOptions | None = ReliabilityOptions(),
                   variance_components: VarianceComponentOptions | None = None,
                   covariance: str = "a_posteriori", units: str = "m", distance_pairs=(), joint_points=(),
                   log=None) -> AdjustmentResult:
    """Adjust ``network`` from ``initial`` with ``datum`` (default free) and compute
    everything about the solution (module docstring).

    ``reliability``: the tests and data snooping (default Baarda's test at α0 = 0.001,
    no rejection; None or test "none": no reliability); ``variance_components``:
    estimate the observations' variance factors (None: the a priori weights);
    ``covariance``: "a_posteriori" (σ0² Q) or "a_priori" (Q) for the precision
    measures; ``units``: the object units (for the scale number and the measures in
    mm); ``distance_pairs``: extra (point index, point index) pairs whose adjusted
    distance and standard error are reported; ``joint_points``: point ids whose joint
    covariance is kept; ``log``: a callable taking one line of progress (a line
    that starts with "warning:" is a warning, e.g. points on weakly intersecting rays)."""
    if covariance not in ("a_posteriori", "a_priori"):
        raise ValueError(f"covariance must be 'a_posteriori' or 'a_priori', got {covariance!r}")
    log = log or (lambda line: None)
    ro = reliability if reliability is not None else ReliabilityOptions(test="none")
    t0 = time.perf_counter()
    given, removed = network, []
    if ro.drop_weak_points:
        network, initial, datum, removed = drop_weak_points(network, initial, datum, log)
    est = _estimate(network, initial, datum, solver or SolverOptions(), ro, variance_components, log)
    t1 = time.perf_counter()
    sol = est.solution
    weak = warn_weak_points(sol, ro, log)
    rel = est.reliability
    if rel is None and ro.test != "none":
        from .reliability import reliability as compute_reliability
        rel = compute_reliability(sol, sol.cofactors, ro.alpha, ro.power, ro.uses_tau)
    cov = sol.covariance_a_posteriori if covariance == "a_posteriori" else sol.covariance_a_priori
    kept = set(sol.net.point_ids)
    measures = precision_measures(sol, cov, mm_per_unit(units), _pairs_in(sol.net, given, distance_pairs),
                                  [p for p in joint_points if p in kept])
    sensitivity = None
    if est.components is not None:
        from .variance_components import weight_sensitivity
        sensitivity = weight_sensitivity(sol, est.components, solver, cf=sol.cofactors)
    timing = {"adjustment": t1 - t0, "covariance_and_measures": time.perf_counter() - t1}
    return AdjustmentResult(sol, cov, measures, solution_residuals(sol), rel, ro, list(est.rejected), est.stopped,
                            est.components, sensitivity, units, timing, removed + list(est.removed_points), weak)


def approximate_values(network: Network, known_xyz: np.ndarray, known: np.ndarray | None = None) -> State:
    """Approximate values by resection and intersection from the points whose
    coordinates are known (``known``, default all of ``known_xyz``), as
    ``kembla adjust`` finds them for a project file without exterior orientations."""
    from .diagnostics import structural_check
    from .initial_values import approximate_orientations
    structural_check(network)
    known = np.ones(network.n_points, bool) if known is None else np.asarray(known, bool)
    return approximate_orientations(network, np.asarray(known_xyz, float), known, network.block_prior()[0])


def adjust_project(project, *, log=None) -> AdjustmentResult:
    """A project file (its path, or an ``adjust.project_file.Project``) adjusted:
    approximate values (``initial_state``) and :func:`run_adjustment` with the file's
    datum, solver, reliability, variance component and output options."""
    from .project_file import Project, initial_state, load_project
    if not isinstance(project, Project):
        project = load_project(project)
    log = log or (lambda line: None)
    t0 = time.perf_counter()
    state = initial_state(project)
    log(f"approximate values: {time.perf_counter() - t0:.2f} s")
    return run_adjustment(project.net, initial=state, datum=project.datum, solver=project.solver,
                          reliability=ReliabilityOptions.from_dict(project.reliability),
                          variance_components=VarianceComponentOptions.from_dict(project.variance_components),
                          covariance=project.covariance, units=project.units,
                          distance_pairs=project.distance_pairs, joint_points=project.joint_points, log=log)
