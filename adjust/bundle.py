"""Self-calibrating bundle adjustment: Gauss-Newton with Levenberg-Marquardt fallback.

Each iteration forms the partitioned normal equations (``adjust.normals``), eliminates
the point blocks (Brown's algorithm, Marshall 1989 eq. 4.10-4.12; Ali & Brandenberger
1981 eq. 29-32), solves the reduced system by Cholesky after Jacobi scaling and
back-substitutes the points.

Step control: a full Gauss-Newton step is tried first; if it does not lower v'Pv the
step is recomputed with Marquardt damping λ·diag(N) (λ from 1e-4, ×10 per rejection,
÷10 after each accepted step, dropping to 0 below 1e-8). A trial step is judged by its
residuals alone (``adjust.normals.evaluate_residuals``); the Jacobians and normal
equations are formed only at an accepted step, from those same residuals.

Convergence: the iteration stops when the unknowns have settled to within
``tolerance`` of their standard deviations. The size of a step is measured as
``sqrt(Δᵀ N Δ / u)`` (Δ the step, u the number of unknowns; ΔᵀNΔ is the decrease of
v'Pv the step predicts), and the iteration has converged when

* the last step was below ``tolerance``; or
* the steps are contracting (each below half the one before, the last below 1e-2) and
  the next step extrapolated from the observed rate, step_k² / step_(k-1), is below
  ``tolerance`` (Gauss-Newton on a noisy problem converges linearly, at a rate set by
  the residuals); or
* the step no longer lowers v'Pv in double precision (by less than 1e-15 of it, or v'Pv
  rose within the step acceptance's rounding allowance), the decrease it predicts is
  below 1e-10 of v'Pv, and the step is below 1e3·``tolerance`` (the rounding floor of
  the problem).

After ``max_iterations`` it stops with ``converged`` false. The step size is an RMS over
the unknowns in the metric of N, so the default tolerance 1e-5 bounds the remaining
distance to the minimum in that RMS sense. A single unknown can remain farther, up to
√u times, and the extrapolation assumes the last rate of convergence holds: measured on
simulated networks, the largest remaining error of any unknown was 3e-3 of its standard
deviation.

A free network is solved in a computational base (``adjust.datum.computational_base``),
moved at the end by the similarity transformation that fits the chosen points to their
approximate coordinates, and its cofactors are S-transformed to inner constraints
(``adjust.covariance``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .auxiliary_observations import apply_attitude_update
from .blas_threads import blas_threads
from .datum import DatumSpec, computational_base, held_exterior, helmert_fit, transform_state
from .network import Network, State
from .diagnostics import depths, explain_ill_conditioning, explain_singular, outlying_images, precheck
from .errors import AdjustmentError
from .reduced_factor import SingularReducedNormals, factor_scaled
from .normals import (Linearisation, Reduced, SingularPointBlocks, back_substitute,
                      evaluate_residuals, linearise, reduce_normals, singular_point_blocks)
from .unknowns import UnknownIndex, build_unknown_index


@dataclass
class SolverOptions:
    """The iteration's limits: ``max_iterations``, the convergence ``tolerance`` (a step
    below this fraction of the standard deviations) and Marquardt ``damping``."""

    max_iterations: int = 30
    tolerance: float = 1e-5
    damping: bool = True
    # the former step control, every trial step linearised: the reference of tests and benchmarks
    _linearise_trials: bool = field(default=False, repr=False)


@dataclass
class Solution:
    """The adjusted network: the state, the final linearisation and its factorisation.

    The reduced normals and their Cholesky factor (``_red``, ``_cho``, ``_scale``) are
    the solver's own; read the precision through :attr:`covariance_a_posteriori`
    (σ0² Q), :attr:`covariance_a_priori` (Q) or the blockwise :attr:`cofactors`."""

    net: Network
    state: State
    initial: State
    ix: UnknownIndex
    datum: DatumSpec
    _lin: object            # the Linearisation at ``lin_state``, or its Residuals until it is first needed
    _factors: tuple | None  # (reduced normals, factor, scale) at ``lin``; None: formed on first use
    iterations: int
    converged: bool
    cost: float
    redundancy: int
    n_observations: int
    n_unknowns: int
    datum_defect: int
    history: list = field(default_factory=list)
    lin_state: State | None = None   # the state ``lin`` was formed at (computational frame)
    frame: np.ndarray = field(default_factory=lambda: np.eye(3))  # s·R: lin_state -> state
    # work done: normal equations formed, and trial points judged by their residuals alone
    evaluations: dict = field(default_factory=lambda: {"linearisations": 0, "residual_evaluations": 0})
    _cofactors: object = field(default=None, repr=False, compare=False)

    @property
    def lin(self) -> Linearisation:
        """The normal equations at the solution (``lin_state``), formed on first use: the
        solve ends on the residuals of its last step (``adjust.normals.Residuals``)."""
        if not isinstance(self._lin, Linearisation):
            obs_xy, obs_cov = self.net.observations_mm()
            self._lin = linearise(self.net, self.lin_state, self.ix, obs_xy, obs_cov, residuals=self._lin)
            self.evaluations["linearisations"] = self.evaluations.get("linearisations", 0) + 1
        return self._lin

    def _final(self) -> tuple:
        """The reduced normals at the solution, their factor (``adjust.reduced_factor``)
        and Jacobi scale: formed when the covariance or a test first needs them, not by
        the solve (its state does not depend on them)."""
        if self._factors is None:
            with blas_threads(self.ix.n1):
                red, cho, d, _, _ = _solve(self.lin, self.ix, self.net, 0.0, "final solution")
            self._factors = (red, cho, d)
        return self._factors

    @property
    def _red(self) -> Reduced:
        return self._final()[0]

    @property
    def _cho(self):
        return self._final()[1]

    @property
    def _scale(self) -> np.ndarray:
        return self._final()[2]

    @property
    def sigma0(self) -> float:
        """A posteriori standard deviation of unit weight, sqrt(v'Pv / r)."""
        return float(np.sqrt(self.cost / self.redundancy)) if self.redundancy > 0 else float("nan")

    @property
    def cofactors(self):
        """The blockwise cofactors Q of the unknowns (``adjust.covariance.Cofactors``),
        formed once, in the datum and frame of the solution."""
        if self._cofactors is None:
            from .covariance import Cofactors
            with blas_threads(self.ix.n1):
                self._cofactors = Cofactors(self)
        return self._cofactors

    @property
    def covariance_a_posteriori(self):
        """σ0² Q: the covariance scaled by the a posteriori variance factor
        (``adjust.covariance.Covariance``)."""
        from .covariance import Covariance
        return Covariance(self.cofactors, self.sigma0 ** 2, "a_posteriori")

    @property
    def covariance_a_priori(self):
        """Q: the covariance with the a priori variance factor 1."""
        from .covariance import Covariance
        return Covariance(self.cofactors, 1.0, "a_priori")


def count_observations(net: Network) -> int:
    from .auxiliary_observations import observed_control_components
    from .network import WEIGHTED
    n = 2 * len(net.obs_point) + observed_control_components(net.control_cov) + 3 * len(net.position_image)
    n += 3 * len(net.attitude_image) + len(net.distance_value) + 3 * len(net.orbit_windows()[0])
    n += int((net.block_status() == WEIGHTED).sum()) + len(net.group_ties()[0])
    return n


def apply_step(st: State, ix: UnknownIndex, dx1: np.ndarray, dx2: np.ndarray) -> State:
    out = st.copy()
    sel = ix.io >= 0
    out.io[sel] += dx1[ix.io[sel]]
    d_eo = np.zeros((len(st.R), 6))
    sel = ix.eo >= 0
    d_eo[sel] = dx1[ix.eo[sel]]
    out.R = apply_attitude_update(st.R, d_eo[:, :3])
    out.X0 = st.X0 + d_eo[:, 3:]
    sel = ix.point_x1 >= 0
    out.xyz[sel] += dx1[ix.point_x1[sel]]
    slots = ix.slot_points
    step = dx2 * (~ix.point_fixed[slots])
    out.xyz[slots] += step
    return out


def factor(S: np.ndarray, ix: UnknownIndex, net: Network, what: str):
    """Cholesky factor of the Jacobi-scaled reduced normals (``adjust.reduced_factor``:
    dense, or CHOLMOD's where S is large and sparse) and the scale d, or a clear error."""
    d = np.sqrt(np.maximum(np.diag(S), 0.0))
    if np.any(d <= 1e-300) or not np.all(np.isfinite(S)):
        raise AdjustmentError(explain_singular(S, ix, net, what))
    Ss = S / d[:, None]
    Ss /= d[None, :]
    try:
        return factor_scaled(Ss), d
    except SingularReducedNormals:
        raise AdjustmentError(explain_singular(S, ix, net, what)) from None


#: a point block N2_j with a Jacobi-scaled determinant below this carries a condition
#: number of some 1e8 or more into the reduction, where S = N1 - N̄ N2⁻¹ N̄ᵀ then loses
#: its positive definiteness by cancellation: named when the factor of S fails
WEAK_POINT_BLOCK = 1e-8


def _solve(lin: Linearisation, ix, net, damping: float, what: str):
    try:
        red = reduce_normals(lin, damping)
    except SingularPointBlocks as exc:
        ids = [net.point_ids[i] for i in ix.slot_points[exc.slots]]
        more = f" and {len(ids) - 5} more" if len(ids) > 5 else ""
        raise AdjustmentError(f"{what}: the normal equations of point(s) {', '.join(ids[:5])}{more} "
                              f"are singular: their rays are parallel (images taken from the "
                              f"same place?) or too few") from None
    try:
        cho, d = factor(red.S, ix, net, what)
    except AdjustmentError:
        weak = singular_point_blocks(lin.N2, WEAK_POINT_BLOCK)
        if not len(weak):
            raise
        ids = [net.point_ids[i] for i in ix.slot_points[weak]]
        more = f" and {len(ids) - 5} more" if len(ids) > 5 else ""
        raise AdjustmentError(f"{what}: the reduced normal equations are not positive definite in floating point, "
                              f"from the nearly singular normal equations of point(s) {', '.join(ids[:5])}{more}: "
                              f"their rays are nearly parallel, or one ray outweighs the others (a point "
                              f"very close to a camera)") from None
    dx1 = cho.solve(red.k / d) / d
    dx2 = back_substitute(lin, red, dx1)
    return red, cho, d, dx1, dx2


RUNAWAY_FACTOR = 100.0   # a point this many network radii from the network's centre has run away


def check_runaway(net: Network, initial: State, before: State, after: State, iteration: int,
                  after_depths: np.ndarray | None = None) -> None:
    """Name a point that an accepted step sent away: coordinates no longer finite,
    farther than ``RUNAWAY_FACTOR`` network radii from the centre of the approximate
    points (the radius: the largest distance of an approximate point or projection
    centre from that centre), or behind a camera that observes it although its
    approximation was in front of all of them. Such a point has nearly parallel rays,
    or rays that do not meet because it is misidentified (a blunder); the normal
    equations would turn singular on it a few iterations later, or converge to a
    point behind the cameras, with a message about another unknown. ``after_depths``:
    :func:`depths` at ``after`` where they are at hand (the residuals' camera depths)."""
    centre = initial.xyz.mean(axis=0)
    radius = max(np.linalg.norm(initial.xyz - centre, axis=1).max(),
                 np.linalg.norm(initial.X0 - centre, axis=1).max(), 1e-300)
    far = ~np.isfinite(after.xyz).all(axis=1) | (np.linalg.norm(after.xyz - centre, axis=1) > RUNAWAY_FACTOR * radius)
    after_depths = depths(net, after) if after_depths is None else after_depths
    behind_after = np.bincount(net.obs_point, weights=after_depths >= 0, minlength=net.n_points) > 0
    if not (far.any() or behind_after.any()):
        return
    front = np.bincount(net.obs_point, weights=depths(net, initial) >= 0, minlength=net.n_points) == 0
    bad = np.flatnonzero(far | (behind_after & front))
    if not len(bad):
        return
    k = int(bad[np.argmax(np.linalg.norm(np.nan_to_num(after.xyz[bad] - before.xyz[bad], nan=np.inf), axis=1))])
    moved = float(np.linalg.norm(after.xyz[k] - before.xyz[k]))
    obs = np.flatnonzero(net.obs_point == k)
    ahead = obs[after_depths[obs] >= 0]
    where = (f"{moved:.2g} object units in one step, to {np.linalg.norm(after.xyz[k] - centre):.2g} from the "
             f"network's centre" if far[k] else
             f"{moved:.2g} object units in one step, to behind image {net.image_ids[net.obs_image[ahead[0]]]} "
             f"that observes it")
    images = [net.image_ids[j] for j in np.unique(net.obs_image[net.obs_point == k])]
    listed = ", ".join(images[:5]) + (f" and {len(images) - 5} more" if len(images) > 5 else "")
    more = f" (and {len(bad) - 1} other point(s))" if len(bad) > 1 else ""
    raise AdjustmentError(f"point {net.point_ids[k]} ran away during iteration {iteration} (moved {where}; "
                          f"the network's radius is {radius:.2g}){more}: its rays are nearly "
                          f"parallel or it is misidentified in images {listed}")


def solve_bundle(net: Network, initial: State, datum: DatumSpec | None = None,
                 options: SolverOptions | None = None, progress=None) -> Solution:
    """Adjust ``net`` from the approximations ``initial``: the solver alone, without
    reliability, variance components or precision measures (``adjust.run.run_adjustment``
    chooses and adds them).

    ``datum``: free network (inner constraints, default) or "control" (control, fixed coordinates etc.).
    ``progress``: optional callable(iteration, cost, step) for reporting.
    """
    datum = datum or DatumSpec()
    options = options or SolverOptions()
    free = datum.kind == "free"
    scale_defined = len(net.distance_value) > 0
    if free and (len(net.control_point) or net.fixed_coordinates.any()
                 or len(net.position_image) or len(net.attitude_image) or len(net.orbit_image)):
        raise AdjustmentError("datum 'free' (inner constraints) cannot be combined with control, "
                              "fixed coordinates, exterior orientation observations or an orbit model; "
                              "use datum 'control' or remove them")
    if free and datum.inner_points is not None:
        sub = initial.xyz[np.asarray(datum.inner_points)]
        spread = np.linalg.svd(sub - sub.mean(axis=0), compute_uv=False) if len(sub) >= 3 else np.zeros(1)
        if len(sub) < 3 or spread[1] < 1e-9 * max(spread[0], 1e-300):
            raise AdjustmentError("inner constraints need at least three points not on one line "
                                  f"(datum points: {len(sub)})")
    fixed_eo = computational_base(net, initial, scale_defined) if free else held_exterior(net, initial, datum)
    ix = build_unknown_index(net, fixed_eo)
    precheck(net, initial, ix, free, scale_defined)
    with blas_threads(ix.n1):  # one BLAS thread where more would lose (adjust.blas_threads)
        obs_xy, obs_cov = net.observations_mm()
        st = initial.copy()
        lin = linearise(net, st, ix, obs_xy, obs_cov)
        if not np.isfinite(lin.cost):
            raise AdjustmentError("the approximate values put points behind or on the plane of a camera")
        counts = {"linearisations": 1, "residual_evaluations": 0}
        lam = 0.0
        history = [lin.cost]
        steps: list[float] = []
        converged = False
        iterations = 0
        n_unk = max(ix.n_unknowns, 1)
        while iterations < options.max_iterations:
            iterations += 1
            if not isinstance(lin, Linearisation):  # the accepted step's normals, now that another step is needed
                lin = linearise(net, st, ix, obs_xy, obs_cov, residuals=lin)
                counts["linearisations"] += 1
            while True:
                red, cho, d, dx1, dx2 = _solve(lin, ix, net, lam, f"iteration {iterations}")
                new = apply_step(st, ix, dx1, dx2)
                if options._linearise_trials:
                    trial = linearise(net, new, ix, obs_xy, obs_cov)
                    counts["linearisations"] += 1
                else:  # the residuals alone: the normals only once the step is accepted
                    trial = evaluate_residuals(net, new, ix, obs_xy, obs_cov)
                    counts["residual_evaluations"] += 1
                if np.isfinite(trial.cost) and trial.cost <= lin.cost * (1 + 1e-12):
                    break
                if not options.damping or lam > 1e8:
                    start_e = evaluate_residuals(net, initial, ix, obs_xy, obs_cov).image["e"]
                    why = (outlying_images(net, start_e)
                           or explain_ill_conditioning(reduce_normals(lin, 0.0).S, ix, net, initial.xyz))
                    raise AdjustmentError(f"iteration {iterations}: no step lowers the sum of squared residuals "
                                          + (f"({why})" if why else "(diverging; check approximate values)"))
                lam = 1e-4 if lam == 0 else lam * 10
            check_runaway(net, initial, st, new, iterations, trial.image["zc"])
            predicted = float(lin.rhs1 @ dx1 + (lin.rhs2 * dx2).sum())  # ΔᵀNΔ for λ = 0
            step = np.sqrt(max(predicted, 0.0) / n_unk)
            st, lin = new, trial  # the residuals alone: the normals only if another step is needed
            history.append(lin.cost)
            if progress:
                progress(iterations, lin.cost, step)
            lam = 0.0 if lam < 1e-8 else lam / 10
            steps.append(step)
            # the rounding floor: the step did not lower v'Pv, and its predicted decrease is
            # itself too small to be seen in v'Pv's rounding
            floor = (history[-2] - history[-1] <= 1e-15 * history[-2] and predicted <= 1e-10 * history[-2]
                     and step < 1e3 * options.tolerance)
            # the next step, extrapolated from the observed rate of convergence
            remaining = step * step / steps[-2] if len(steps) > 1 and steps[-2] > 0 else np.inf
            contracting = len(steps) > 1 and step < 0.5 * steps[-2] and step < 1e-2
            if lam == 0 and (step < options.tolerance or floor or (contracting and remaining < options.tolerance)):
                converged = True
                break
        factors = None  # the final reduced normals: formed on first use (Solution._final)
        if not converged:  # slow convergence is the mark of an ill-conditioned network: say so
            if not isinstance(lin, Linearisation):
                lin = linearise(net, st, ix, obs_xy, obs_cov, residuals=lin)
                counts["linearisations"] += 1
            red, cho, d, _, _ = _solve(lin, ix, net, 0.0, "final solution")
            factors = (red, cho, d)
            why = explain_ill_conditioning(red.S, ix, net, initial.xyz, limit=0.9999)
            if why:
                raise AdjustmentError(f"not converged in {iterations} iterations: {why}")
    lin_state, frame = st, np.eye(3)
    if free:
        # move the solution onto the approximations of the chosen points; residuals are
        # invariant, cofactors are rotated on output (adjust.covariance)
        pts = np.arange(net.n_points) if datum.inner_points is None else np.asarray(datum.inner_points)
        s, R, t = helmert_fit(st.xyz[pts], initial.xyz[pts], scale=not scale_defined)
        st = transform_state(st, s, R, t)
        frame = s * R
    n_obs = count_observations(net)
    defect = (6 if scale_defined else 7) if free else 0
    n_unknowns = ix.n_unknowns + (int(np.count_nonzero(ix.eo < 0)) if free else 0)
    return Solution(net, st, initial, ix, datum, lin, factors, iterations, converged,
                    lin.cost, n_obs - n_unknowns + defect, n_obs, n_unknowns, defect, history,
                    lin_state, frame, evaluations=counts)

