"""Pre-analysis of a designed network: simulate, adjust, read the expected precision
(SIMPAC, Marshall 1989 ch. 7).

The designed stations see the targets the visibility check lets through; image
observations are the exact projections plus seeded noise of the camera's image
precision, put into the design's network by the builder a study uses too
(``adjust.design.design_network``); ``adjust.run.run_adjustment`` adjusts it with the
design's datum and self-calibration, and the
precision is propagated with the a priori variance factor (design precision, not the
scatter of one noise draw). Total and limiting error propagation (Marshall eq. 4.13,
4.20) are both reported, and datum-invariant measures from the free network besides.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .. import size_limits
from ..bundle import SolverOptions
from ..covariance import Cofactors
from ..datum import computational_base
from ..errors import InputError
from ..network import FIXED, Network, State
from ..normals import linearise, reduce_normals
from ..precision import distance_sigma, global_measures
from ..run import run_adjustment
from ..simulate import project_state
from ..units import mm_per_unit
from ..unknowns import build_unknown_index, unknown_name
from .design_network import TargetObservations, design_network
from .sensitivity_design import sensitivity_summary
from .targets import spread_subset
from .visibility import REASONS, Visibility, visibility

PREANALYSIS_SOLVER = SolverOptions(tolerance=1e-8)


@dataclass
class Analysis:
    net: Network
    truth: State
    visibility: Visibility
    observed_targets: np.ndarray   # indices of targets in the adjustment (>= 2 rays)
    solution: object
    cofactors: Cofactors
    summary: dict
    adjustment: object = None      # adjust.run.AdjustmentResult


def simulated_observations(design, stations, vis: Visibility, keep: np.ndarray,
                           rng: np.random.Generator) -> tuple[TargetObservations, State]:
    """The exact projections of the visible targets ``keep`` through the design's true
    cameras plus seeded noise of each camera's image precision (Marshall 1989 ch. 7),
    and the true state."""
    cam_ids = list(design.cameras)
    img, tgt = np.nonzero(vis.visible[:, keep])
    sig = np.array([design.cameras[s.camera].sigma_px for s in stations])[img]
    exact = TargetObservations(img, keep[tgt], np.zeros((len(img), 2)), sig)
    template = design_network(design, exact, stations=stations, datum="free", scale_bars=False).network
    truth = State.from_network(template, np.array([s.R for s in stations]), np.array([s.X0 for s in stations]),
                               design.targets.xyz[keep])
    uv, _ = project_state(template, truth, [design.cameras[c].camera for c in cam_ids], state_interior=False)
    noise = rng.normal(0.0, 1.0, size=uv.shape) * sig[:, None] if design.noise else 0.0
    return TargetObservations(img, keep[tgt], uv + noise, sig), truth


#: an eigenvalue of the reduced normals, Jacobi-scaled by the diagonal of the unreduced
#: normals, below this fraction of the largest is a direction the observations do not
#: determine (c of vertical photographs at one height leaves 1e-29; the weakest
#: determined direction of the shipped self-calibrating studies lies at 1e-5)
UNDETERMINED_EIGENVALUE = 1e-10


def undetermined_interior(net: Network, truth: State) -> list[tuple]:
    """The labels (``adjust.unknowns``) of the interior parameters that the image
    observations of ``net`` under inner constraints cannot determine.

    The reduced normals S = N1 - N̄ N2⁻¹ N̄ᵀ (Marshall 1989 eq. 4.11) at the truth, in the
    free network's computational base (``adjust.datum.computational_base``, which
    removes the seven similarity motions), are Jacobi-scaled by the diagonal of N1; any
    eigenvalue left near zero (``UNDETERMINED_EIGENVALUE``) is a motion the images do not
    see. Holding an X1 unknown deletes its row and column of S, so the interior
    parameter with the largest share of that null space is held and the rest tested
    again, until no null direction is left or none involves an interior parameter (that
    defect is the adjustment's to name). With vertical photographs at one height, c is
    one such parameter: a change of c is a change of the depth scale below the flight
    plane, which only control at different heights fixes (in the bundle's collinearity
    equations, Faig 1976 ch. 7, c and the depths enter as their ratio only)."""
    fixed_eo = computational_base(net, truth, len(net.distance_value) > 0)
    ix = build_unknown_index(net, fixed_eo)
    is_io = np.array([label[0] == "io" for label in ix.labels], bool)
    if not is_io.any():
        return []
    lin = linearise(net, truth, ix, *net.observations_mm())
    d = np.sqrt(np.diag(lin.N1))
    d[d <= 0] = 1.0
    S = reduce_normals(lin).S / d[:, None] / d[None, :]
    keep, held = np.ones(ix.n1, bool), []
    for _ in range(int(is_io.sum())):  # one interior parameter held a round, a handful at most
        w, V = np.linalg.eigh(S[np.ix_(keep, keep)])
        null = w < UNDETERMINED_EIGENVALUE * w.max()
        share = np.where(is_io[keep], (V[:, null] ** 2).sum(axis=1), 0.0)
        if not null.any() or share.max() < 0.01:
            break
        k = int(np.flatnonzero(keep)[np.argmax(share)])
        keep[k] = False
        held.append(ix.labels[k])
    return held


def holding_interior(net: Network, labels: list[tuple]) -> Network:
    """``net`` with the interior parameters ``labels`` held (FIXED) in their cameras."""
    setups = list(net.cameras)
    for _, block, name in labels:
        c = int(net.block_camera[block])
        status = setups[c].status.copy()
        status[setups[c].camera.parameter_names.index(name)] = FIXED
        setups[c] = replace(setups[c], status=status)
    return replace(net, cameras=setups)


def free_network_solution(design, observations: TargetObservations, stations, truth: State):
    """The free network of the image observations alone (inner constraints, no control,
    no scale bars; Marshall 1989 §8.2), for datum-invariant measures, and the names of
    the interior parameters held in it because without the control it cannot determine
    them (:func:`undetermined_interior`): holding them is said in the report, where
    adjusting them anyway would fail or give a precision of nothing."""
    image_only = design_network(design, observations, stations=stations, datum="free", scale_bars=False)
    net = image_only.network
    held = undetermined_interior(net, truth)
    sol = run_adjustment(holding_interior(net, held), initial=truth, datum=image_only.datum,
                         solver=PREANALYSIS_SOLVER, reliability=None, covariance="a_priori",
                         units=design.units).solution
    return sol, [unknown_name(label, net) for label in held]


def _measures(sol, Q, lep, net, mm, sigma_image_mm, diameter=None, free=None):
    """Marshall's global measures by total and limiting error propagation, with the
    scale number S = mean(|Zc| / c) and the design's image precision (eq. 6.24–6.29)."""
    free = ~net.fixed_coordinates if free is None else free
    zc = np.abs(sol.lin.image["zc"])
    c = sol.state.io[net.image_block[net.obs_image], 0]
    S = float(np.mean(zc * mm / c))
    tep_m = global_measures(Q, sol.state.xyz, free, S, sigma_image_mm / mm)
    lep_m = global_measures(lep, sol.state.xyz, free, S, sigma_image_mm / mm)
    if diameter:
        for m in (tep_m, lep_m):
            m["diameter"] = diameter
            m["proportional_precision"] = diameter / m["sigma_c"]
    return tep_m, lep_m, S


def _mm(m: dict, mm: float) -> dict:
    """Means and ranges in mm, with q and the proportional precision."""
    out = {f"{k}_mm": m[k] * mm for k in ("sigma_c", "sigma_xy", "sigma_z", "range_xy", "range_z")}
    out["q"] = m.get("q")
    out["proportional_precision"] = m["proportional_precision"]
    return out


def analyse(design, stations=None, rng: np.random.Generator | None = None, datum: str | None = None) -> Analysis:
    """Visibility, simulation, adjustment and precision of ``design`` (or of the given
    subset of stations)."""
    stations = design.stations if stations is None else stations
    rng = np.random.default_rng(design.seed) if rng is None else rng
    cams = [design.cameras[s.camera].camera for s in stations]
    R = np.array([s.R for s in stations])
    X0 = np.array([s.X0 for s in stations])
    t = design.targets
    vis = visibility(cams, R, X0, t.xyz, t.normal, t.diameter, design.triangles, design.margin_px,
                     design.max_incidence_deg, design.min_diameter_px, design.all_visible)
    keep = np.flatnonzero(vis.rays_per_target() >= 2)
    if len(keep) < 4:
        raise InputError(f"{design.path}: no target is visible in two images (only {len(keep)} are): "
                         f"check stations, camera and visibility limits")
    n_obs = int(vis.visible[:, keep].sum())  # the adjustment's size, known before it is built
    n1 = size_limits.camera_unknowns(len(stations), len(design.cameras))
    size_limits.check_size(size_limits.adjustment_bytes(n_obs, n1, len(keep)),
                           f"the pre-analysis of {n_obs} observations of {len(keep)} targets in {len(stations)} images",
                           str(design.path))
    observations, truth = simulated_observations(design, stations, vis, keep, rng)
    datum = datum or design.datum
    built = design_network(design, observations, stations=stations, datum=datum)
    net = built.network
    # design precision: the a priori variance factor, not the scatter of one noise draw
    result = run_adjustment(net, initial=truth, datum=built.datum, solver=PREANALYSIS_SOLVER, reliability=None,
                            covariance="a_priori", units=design.units)
    sol, cf = result.solution, result.solution.cofactors
    remap = np.full(len(t.ids), -1)
    remap[built.targets] = np.arange(len(built.targets))
    mm = mm_per_unit(design.units)
    sig_img = float(np.mean([design.cameras[s.camera].sigma_image_mm for s in stations]))
    Q, lep = result.precision.points.covariance, result.precision.points.limiting_covariance
    tep_m, lep_m, S = _measures(sol, Q, lep, net, mm, sig_img, design.diameter)
    sd = np.sqrt(np.maximum(np.einsum("kii->ki", Q), 0)) * mm
    sl = np.sqrt(np.maximum(np.einsum("kii->ki", lep), 0)) * mm
    counts = {REASONS[k]: int((vis.reason == k).sum()) for k in range(len(REASONS))}
    summary = {
        "name": design.name,
        "n_stations": len(stations),
        "n_targets": len(t.ids),
        "n_targets_adjusted": int(len(keep)),
        "n_observations": int(len(net.obs_point)),
        "datum": datum,
        "self_calibration": list(design.self_calibration),
        "sigma_image_mm": sig_img,
        "scale_number": S,
        "sigma_c_mm": tep_m["sigma_c"] * mm,
        "sigma_xy_mm": tep_m["sigma_xy"] * mm,
        "sigma_z_mm": tep_m["sigma_z"] * mm,
        "range_xy_mm": tep_m["range_xy"] * mm,
        "range_z_mm": tep_m["range_z"] * mm,
        "q": tep_m["q"],
        "proportional_precision": tep_m["proportional_precision"],
        "lambda_max_mm2": result.precision.global_measures["lambda_max"] * mm * mm,
        "limiting": _mm(lep_m, mm),
        "sigma0_simulated": sol.sigma0,
        "visibility": {"reasons": counts,
                       "rays_per_target": {t.ids[k]: int(n) for k, n in enumerate(vis.rays_per_target())},
                       "targets_per_image": {s.label: int(n) for s, n in zip(stations, vis.targets_per_image())}},
        "points": [{"id": net.point_ids[i], "sigma_x_mm": sd[i, 0], "sigma_y_mm": sd[i, 1], "sigma_z_mm": sd[i, 2],
                    "lep_sigma_x_mm": sl[i, 0], "lep_sigma_y_mm": sl[i, 1], "lep_sigma_z_mm": sl[i, 2],
                    "rays": int(r)} for i, r in enumerate(net.rays_per_point())],
    }
    # datum-invariant measures (Marshall §11.2): the free network, and distances
    free_sol, held_interior = (sol, []) if datum == "free" else free_network_solution(design, observations,
                                                                                       stations, truth)
    Qf = free_sol.covariance_a_priori.points()
    fm = global_measures(Qf, free_sol.state.xyz, None, S, sig_img / mm)
    if design.diameter:
        fm["proportional_precision"] = design.diameter / fm["sigma_c"]
    pairs = spread_subset(truth.xyz, min(4, net.n_points))
    dist = []
    for a in range(len(pairs)):
        for b in range(a + 1, len(pairs)):
            i, k = int(pairs[a]), int(pairs[b])
            dist.append({"from": net.point_ids[i], "to": net.point_ids[k],
                         "length": float(np.linalg.norm(truth.xyz[i] - truth.xyz[k])),
                         "sigma_mm": distance_sigma(cf.joint([i, k]), sol.state.xyz[i], sol.state.xyz[k]) * mm})
    if net.fixed_coordinates.any():
        # Marshall's tables count held coordinates, at zero variance, in their means
        allc = np.ones_like(net.fixed_coordinates)
        t_all, l_all, _ = _measures(sol, Q, lep, net, mm, sig_img, design.diameter, allc)
        summary["with_held_coordinates"] = {"total": _mm(t_all, mm), "limiting": _mm(l_all, mm)}
    summary["subsets"] = {}
    for name, idx in design.subsets.items():
        k = remap[idx]
        k = k[k >= 0]
        gm = global_measures(Q[k], sol.state.xyz[k], ~net.fixed_coordinates[k])
        sk = sd[k]
        summary["subsets"][name] = {"n": int(len(k)), "sigma_c_mm": gm["sigma_c"] * mm,
                                    "sigma_xy_mm": gm["sigma_xy"] * mm, "sigma_z_mm": gm["sigma_z"] * mm,
                                    "range_xy_mm": gm["range_xy"] * mm, "range_z_mm": gm["range_z"] * mm,
                                    "max_sigma_mm": sk.max(axis=0).tolist() if len(k) else []}
    summary["free_network"] = _mm(fm, mm)
    summary["free_network"]["held_interior"] = held_interior
    if held_interior:
        summary["free_network"]["note"] = (
            f"the free network (inner constraints, without the control) cannot determine "
            f"{', '.join(held_interior)}: held at the true value there, so its measures are those of a "
            f"network whose {'parameters are' if len(held_interior) > 1 else 'parameter is'} known")
    summary["distances"] = dist
    if design.deformations:  # Marshall §6.4: the minimum detectable deformation of each model
        summary["sensitivity"] = sensitivity_summary(design, net, truth.xyz, cf, sol.redundancy)
    return Analysis(net, truth, vis, keep, sol, cf, summary, result)
