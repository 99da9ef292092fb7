"""A space-photography study (docs/space.md): Ali & Brandenberger's (1981) Table 2
experiment on a simulated twin of their Skylab model.

Every test adjusts the same photographs with control read from the map and rounded to
its grid (σ² = map error² + Δ²/12 per coordinate, taken to the geocentric frame with
its covariance, ``adjust.geocentric``): the *first method* with the exterior orientation
unknown (kembla's bundle, the control weighted), the *second method* with the camera
parameters observed too and the pass points the only unknowns, by the one-iteration
special solution (``adjust.special_solution``), iterated as well to report how far one
iteration is from the converged solution. The camera parameters of the second method
come from tracking (errors drawn with ``[orbit]``'s sigmas) or, as in the paper's test
12, from a first-method test's solution with its sigmas. Each test gives the RMSE and the
largest error of the control and pass points against the truth in the map's axes
(easting, northing, height), the predicted sigma, and the mean NEES of the pass points;
draws repeat it with image noise, map errors and rounding grids drawn anew, and the
differences between tests are tested for significance (:mod:`.space_significance`).
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass

import numpy as np

from kembla.adjust.errors import AdjustmentError
from kembla.adjust.network import CameraSetup, Network, State

from .space_schema import SpaceFile, load_space_file
from .space_twin import (SpaceSpec, SpaceTwin, build_twin, map_coordinates, observe, rounded_control,
                         tracked_exterior)


def space_spec(f: SpaceFile) -> SpaceSpec:
    s, c = f.space, f.camera
    return SpaceSpec(name=s.name, seed=s.seed, centre_deg=tuple(s.centre_deg), heading_deg=s.heading_deg,
                     orbit_height_m=s.orbit_height_m, overlap=s.overlap, ground_height_m=s.ground_height_m,
                     relief_m=s.relief_m, points=s.points, control=s.control, tilt_sigma_deg=s.tilt_sigma_deg,
                     map_crs=s.map_crs, map_sigma_m=tuple(s.map_sigma_m), refraction=s.refraction,
                     c_mm=c.c_mm, format_mm=c.format_mm, sigma_um=c.sigma_um)


@dataclass
class Estimate:
    """One adjustment's result: points (earth-centred) with their covariance, the
    exterior orientation with its (6, 6) covariance per image (rotation, then centre),
    and notes."""
    xyz: np.ndarray
    cov: np.ndarray
    R: np.ndarray
    X0: np.ndarray
    eo_cov: np.ndarray | None
    sigma0: float
    redundancy: int
    notes: dict


def refined(twin: SpaceTwin, measured_mm: np.ndarray) -> np.ndarray:
    """The measured coordinates with refraction removed (Bertram's K at the orbit's
    height: the textbook model, not the simulation's atmosphere) when the study has
    refraction; earth curvature is in the geocentric geometry itself."""
    if not twin.spec.refraction:
        return measured_mm
    from kembla.adjust.aerial import image_refinement as refinement
    s = twin.spec
    xi, yi = twin.camera.ideal_from_measured(measured_mm[:, 0], measured_mm[:, 1])
    xi, yi = refinement.refine_image_points(xi, yi, s.c_mm, s.orbit_height_m, s.ground_height_m,
                                            refraction=True, earth_curvature=False)
    return np.column_stack(twin.camera.measured_from_ideal(xi, yi))


def control_in_frame(twin: SpaceTwin, map_xyz: np.ndarray, rounding_m: float):
    """Map control (rounded to ``rounding_m``) in the geocentric frame, with its covariance:
    the map's error and the rounding's uniform error, σ² = σ_map² + Δ²/12 per coordinate."""
    from kembla.adjust.geocentric import ControlFrame, rounding_variance
    var = np.asarray(twin.spec.map_sigma_m, float) ** 2 + (rounding_variance(rounding_m) if rounding_m > 0 else 0.0)
    cov = np.broadcast_to(np.diag(var), (len(map_xyz), 3, 3)).copy()
    return ControlFrame(twin.spec.map_crs).to_geocentric(map_xyz, cov)


def twin_network(twin: SpaceTwin, measured_mm: np.ndarray, control_xyz, control_cov, exterior=None) -> Network:
    """The photographs as a network of the calibrated camera, the control weighted, and
    ``exterior`` = (X0, position cov (2,3,3), R, attitude sigma (2,3)) observed if given."""
    cam = twin.camera
    u, v = cam.image_to_pixel(measured_mm[:, 0], measured_mm[:, 1])
    sigma_px = twin.spec.sigma_um / 1000.0 / cam.pixel_pitch_mm[0]
    extra = {}
    if exterior is not None:
        X0, pcov, R, asig = exterior
        extra = dict(position_image=np.arange(2), position_xyz=X0, position_cov=pcov,
                     attitude_image=np.arange(2), attitude_R=R, attitude_sigma=asig)
    return Network([CameraSetup(cam)], list(twin.image_ids), np.zeros(2, int), list(twin.point_ids),
                   twin.pairs_image, twin.pairs_point, np.column_stack([u, v]), np.full(len(u), sigma_px),
                   control_point=np.flatnonzero(twin.is_control), control_xyz=control_xyz, control_cov=control_cov,
                   **extra)


def first_method(net: Network) -> Estimate:
    """Exterior orientation and pass points unknown, control weighted (Ali &
    Brandenberger's first method; kembla's bundle), started by resection from the control."""
    from kembla.adjust.datum import DatumSpec
    from kembla.adjust.initial_values import approximate_orientations
    from kembla.adjust.run import ReliabilityOptions, run_adjustment
    known = np.zeros(net.n_points, bool)
    known[net.control_point] = True
    known_xyz = np.zeros((net.n_points, 3))
    known_xyz[net.control_point] = net.control_xyz
    start = approximate_orientations(net, known_xyz, known, strips_fallback=False)
    res = run_adjustment(net, initial=start, datum=DatumSpec("control"), reliability=ReliabilityOptions(test="none"),
                         covariance="a_priori")
    sol = res.solution
    if not sol.converged:
        raise AdjustmentError(f"the first method did not converge in {sol.iterations} iterations")
    params = res.covariance.parameters()
    eo_cov = np.stack([params[np.ix_(sol.ix.eo[j], sol.ix.eo[j])] for j in range(net.n_images)])
    return Estimate(sol.state.xyz, res.covariance.points(), sol.state.R, sol.state.X0, eo_cov, sol.sigma0,
                    sol.redundancy, {"iterations": sol.iterations})


def observed_start(net: Network) -> State:
    """Pass points intersected from the observed camera parameters; control at its
    observed coordinates: the approximations of the second method."""
    from kembla.adjust.initial_values import intersect, normalised_rays
    io = net.block_prior()[0]
    R = np.empty((net.n_images, 3, 3))
    X0 = np.empty((net.n_images, 3))
    R[net.attitude_image], X0[net.position_image] = net.attitude_R, net.position_xyz
    xyz, ok = intersect(net, R, X0, io, np.ones(net.n_images, bool), normalised_rays(net, io))
    if not ok.all():
        raise AdjustmentError(f"{int((~ok).sum())} points could not be intersected from the observed orbit")
    xyz[net.control_point] = net.control_xyz
    return State.from_network(net, R, X0, xyz)


ROUNDING_FLOOR_SIGMA = 1e-4   # an iteration stopped by the floating-point floor below this has converged


def second_method(net: Network) -> Estimate:
    """Camera parameters, control and photo coordinates observed, the pass points the only
    unknowns: the one-iteration special solution, and the iterated one for comparison."""
    from kembla.adjust.special_solution import special_solution
    start = observed_start(net)
    one = special_solution(net, start, iterations=1)
    converged = special_solution(net, start, iterations=50, tolerance=1e-6)
    if not converged.converged and converged.corrections[-1] > ROUNDING_FLOOR_SIGMA:
        raise AdjustmentError(f"the iterated second method did not converge: its last correction is "
                              f"{converged.corrections[-1]:.2g} sigma")
    xyz, cov = start.xyz.copy(), np.zeros((net.n_points, 3, 3))
    xyz[one.pass_points], cov[one.pass_points] = one.xyz, one.point_cofactors
    xyz[net.control_point] = one.control_xyz
    cov[net.control_point] = rigorous_covariance(net, start)[net.control_point]
    sigma = np.sqrt(np.einsum("kaa->ka", one.point_cofactors))
    gap = np.abs(one.xyz - converged.xyz)
    return Estimate(xyz, cov, one.R, one.X0, None, one.sigma0, one.redundancy,
                    {"iterations_to_converge": converged.iterations,
                     "one_iteration_gap_sigma": float((gap / sigma).max()),
                     "one_iteration_gap_m": float(gap.max())})


def rigorous_covariance(net: Network, start: State) -> np.ndarray:
    """(n, 3, 3) a priori covariance of every point from kembla's bundle with the same
    weighted observations (the iterated second method: the special solution gives the
    pass points' cofactors only)."""
    from kembla.adjust.datum import DatumSpec
    from kembla.adjust.run import ReliabilityOptions, run_adjustment
    res = run_adjustment(net, initial=start, datum=DatumSpec("control"), reliability=ReliabilityOptions(test="none"),
                         covariance="a_priori")
    return res.covariance.points()


def map_errors(twin: SpaceTwin, xyz: np.ndarray, cov: np.ndarray):
    """Errors against the truth and covariances in the map's axes (easting, northing, height)."""
    from kembla.adjust.geocentric import ControlFrame
    coords, mcov = ControlFrame(twin.spec.map_crs).from_geocentric(xyz, cov)
    return coords - twin.map_xyz, mcov


def _rmse(e):
    return np.sqrt(np.mean(e ** 2, axis=0)).tolist()


def figures_of_test(twin: SpaceTwin, est: Estimate) -> dict:
    """Table 2's figures of one test, with the predicted sigma and the pass points' NEES."""
    err, mcov = map_errors(twin, est.xyz, est.cov)
    c, p = twin.is_control, ~twin.is_control
    sigma = np.sqrt(np.einsum("kaa->ka", mcov))
    nees = np.einsum("ka,kab,kb->k", err[p], np.linalg.inv(mcov[p]), err[p]) / 3.0   # 1 when consistent
    return {"control_rmse_m": _rmse(err[c]), "control_avmr_m": np.abs(err[c]).max(axis=0).tolist(),
            "pass_rmse_m": _rmse(err[p]), "pass_avmr_m": np.abs(err[p]).max(axis=0).tolist(),
            "control_sigma_m": _rmse(sigma[c]), "pass_sigma_m": _rmse(sigma[p]),
            "pass_mean_nees": float(nees.mean()), "sigma0": est.sigma0, "redundancy": est.redundancy,
            "notes": est.notes}


def orbit_observations(test, twin: SpaceTwin, f: SpaceFile, first: dict, rng):
    """The camera parameters the second method observes (module doc)."""
    if test.orbit == "first-method":
        est = first[test.rounding_m]
        return (est.X0, est.eo_cov[:, 3:, 3:], est.R, np.sqrt(np.einsum("kaa->ka", est.eo_cov[:, :3, :3])))
    o = f.orbit
    X0, R = tracked_exterior(twin, o.position_sigma_m, o.attitude_sigma_deg, rng)
    return (X0, np.broadcast_to(o.position_sigma_m ** 2 * np.eye(3), (2, 3, 3)).copy(), R,
            np.full((2, 3), np.radians(o.attitude_sigma_deg)))


def run_draw(twin: SpaceTwin, f: SpaceFile, draw: int) -> dict:
    """Every test on one photographing: one image noise and one map, a rounding grid per
    rounding step (tests with the same step share it)."""
    seed = twin.spec.seed
    measured = refined(twin, observe(twin, np.random.default_rng([seed, 1, draw])))
    map_xyz = map_coordinates(twin, np.random.default_rng([seed, 2, draw]))
    grids = {}
    first, out = {}, {}
    for test in f.test:   # draws keyed by rounding step and test name, not by position in the file
        if test.rounding_m not in grids:
            grids[test.rounding_m] = rounded_control(map_xyz, test.rounding_m, np.random.default_rng(
                [seed, 3, draw, int(round(test.rounding_m * 1000))]))
        cxyz, ccov = control_in_frame(twin, grids[test.rounding_m], test.rounding_m)
        if test.method == "first":
            est = first_method(twin_network(twin, measured, cxyz, ccov))
            first.setdefault(test.rounding_m, est)
        else:
            exterior = orbit_observations(test, twin, f, first, np.random.default_rng(
                [seed, 4, draw, zlib.crc32(test.name.encode())]))
            est = second_method(twin_network(twin, measured, cxyz, ccov, exterior))
        out[test.name] = figures_of_test(twin, est)
    return out


def over_draws(runs: list, f: SpaceFile) -> dict:
    """Each test's figures over the draws: mean, 2.5 and 97.5 percentiles."""
    out = {}
    for test in f.test:
        rows = [r[test.name] for r in runs]
        entry = {"draws": len(rows)}
        for key in ("control_rmse_m", "pass_rmse_m", "pass_sigma_m", "control_sigma_m"):
            a = np.array([r[key] for r in rows])
            entry[key] = {"mean": a.mean(axis=0).tolist(), "p2_5": np.percentile(a, 2.5, axis=0).tolist(),
                          "p97_5": np.percentile(a, 97.5, axis=0).tolist()}
        entry["pass_mean_nees"] = float(np.mean([r["pass_mean_nees"] for r in rows]))
        if "one_iteration_gap_m" in rows[0]["notes"]:
            for key in ("one_iteration_gap_m", "one_iteration_gap_sigma"):
                entry[key + "_largest"] = float(max(r["notes"][key] for r in rows))
        out[test.name] = entry
    return out


def rounding_notes(twin: SpaceTwin, f: SpaceFile) -> list[str]:
    """A note per axis where the rounding errors of the control, at its true coordinates,
    are far from independent (``adjust.control_rounding.common_offset_factor`` above 3;
    for points spread over many steps it scatters about 1 by ±0.7 for 28 points):
    mostly one common offset, which independent weights understate."""
    from kembla.adjust.control_rounding import common_offset_factor
    ctrl = twin.map_xyz[twin.is_control]
    steps = sorted({t.rounding_m for t in f.test if t.rounding_m > 0})
    if not steps:
        return []
    factors = np.array([common_offset_factor(ctrl, s) for s in steps])
    span = ctrl.max(axis=0) - ctrl.min(axis=0)
    notes = []
    for a, name in enumerate(("eastings", "northings", "heights")):
        hit = factors[:, a] > 3.0
        if hit.any():
            sel = [s for s, h in zip(steps, hit) if h]
            notes.append(f"the control {name} span {span[a]:.0f} m: rounded to {sel[0]:g} … {sel[-1]:g} m their "
                         f"rounding errors are largely one common offset, and weights of Δ²/12 each understate "
                         f"the variance of their mean {factors[hit, a].min():.1f} … {factors[hit, a].max():.1f} "
                         f"times (the predicted {name} are optimistic)")
    return notes


def run_space_study(path, out, say=print, result=None, draws: int | None = None) -> dict:
    """The space study (module doc); writes ``DIR/summary.json``, ``DIR/report.html``
    and ``DIR/rounding.png``."""
    from pathlib import Path

    from kembla.adjust.tables import atomic_write_json, atomic_write_text
    from .space_report import report_html, rounding_plot, summary_lines
    from .space_significance import significance
    result = result or say
    t0 = time.perf_counter()
    f = load_space_file(path)
    spec = space_spec(f)
    twin = build_twin(spec)
    draws = f.space.draws if draws is None else draws
    say(f"kembla study: {Path(path).name}: 2 photographs 1:{spec.scale_number:,.0f} from {spec.orbit_height_m / 1000:.0f} km, "
        f"base {spec.base_m / 1000:.1f} km, {spec.points} points ({spec.control} control), "
        f"{len(f.test)} tests, {draws} further draws")
    runs = []
    for d in range(draws + 1):
        runs.append(run_draw(twin, f, d))
        if d and (d % 10 == 0 or d == draws):
            say(f"  draw {d}/{draws}")
    summary = {"name": spec.name, "scale_number": spec.scale_number, "orbit_height_m": spec.orbit_height_m,
               "base_m": spec.base_m, "base_height_ratio": spec.base_m / (spec.orbit_height_m - spec.ground_height_m),
               "footprint_m": spec.footprint_m, "points": spec.points, "control": spec.control,
               "sigma_um": spec.sigma_um, "map_sigma_m": list(spec.map_sigma_m), "map_crs": spec.map_crs,
               "refraction_constant": twin.refraction_constant,
               "orbit": f.orbit.model_dump(), "notes": rounding_notes(twin, f),
               "tests": [{"name": t.name, "rounding_m": t.rounding_m, "method": t.method,
                          "orbit": t.orbit if t.method == "second" else None,
                          "draw0": runs[0][t.name]} for t in f.test],
               "over_draws": over_draws(runs, f) if draws else None,
               "significance": significance(runs, f, spec.points - spec.control),
               "published": [r.model_dump() for r in f.published], "source": f.source,
               "timing_s": {"total": time.perf_counter() - t0}}
    out = Path(out)
    atomic_write_json(out / "summary.json", summary)
    atomic_write_text(out / "report.html", report_html(summary))
    rounding_plot(summary, out / "rounding.png")
    for line in summary_lines(summary):
        result(line)
    return summary
