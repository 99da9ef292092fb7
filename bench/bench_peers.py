"""Benchmark: kembla's bundle adjustment side by side with Ceres (pyceres) and COLMAP
(pycolmap's bundle adjuster), on problems where the three minimise the same objective.

Two problems, each solved from the same approximations by every solver, repeated and
paired (every repeat runs all solvers one after the other; medians of the times and of
the per-repeat ratios):

1. the simulated self-calibrating network of ``bench/bench_adjust.py`` (50 images,
   2,000 targets on a cube, ~41k observations), one camera shared by all images with
   c, xp, yp free and every distortion parameter fixed at 0: the pinhole model, which
   Ceres and COLMAP write as SIMPLE_PINHOLE (f, cx, cy);
2. a BAL problem (Agarwal et al. 2010): the file given with ``--bal`` (read by
   ``adjust.bal_file``; BAL's k1, k2 set to 0 with ``--radial zero``, the default, so
   that the models are the same), or a synthetic pinhole one written by this script;
   f free per image, principal point fixed at the image centre.

The objective is the same everywhere: ½ Σ ((predicted − observed) / σ)² over the
image coordinates in pixels (kembla's v'Pv is twice it). Every final state is also
evaluated by one common function here, so the costs compare like with like.

Ceres: pyceres 2.6 cannot take a manifold written in Python, and COLMAP's C++ cost
functions need a quaternion × translation manifold that pyceres does not bind, so the
Ceres problem uses BAL's own parameterisation (angle-axis and translation per image,
as Ceres' simple_bundle_adjuster example), one Python cost function per observation
with its analytic Jacobians (what pyceres' API allows). The Python calls are counted
in Ceres' residual and Jacobian evaluation times; "Ceres' own solver time" is Ceres'
total minus those (its linear algebra and bookkeeping, the part comparable with a
compiled implementation).
"Ceres tuned" and "COLMAP tuned" start as Gauss-Newton (a huge initial trust region) and
stop at a relative cost change of 1e-12: the fewest iterations in which Ceres reaches the
same cost; "COLMAP tuned" is thus Ceres with compiled residuals, tuned.
COLMAP: its own Ceres problem (C++ reprojection cost, quaternion manifold), solved with
its Schur solver choice; the gauge left free by default, as in the Ceres problem
(``--colmap-gauge TWO_CAMS_FROM_WORLD``: fixed minimally by COLMAP, the same minimum;
COLMAP's THREE_POINTS holds nine coordinates, more than the seven of the datum defect,
and is not offered: its minimum is higher).

    .venv/bin/python bench/bench_peers.py [--repeat 3] [--ceres-repeat 1] [--bal FILE] [--radial zero]
                                          [--colmap-gauge UNSPECIFIED] [--only network|bal|hard]

``hard``: the BAL problem with 1 % of its points mirrored behind a camera that observes
them (as wrong matches of a structure-from-motion pipeline leave them): kembla's
refusal naming them, and kembla and COLMAP without those observations.

Runs kembla alone (and says so) when the optional extra ``bench`` (pycolmap, pyceres)
is not installed: ``pip install -e .[bench]``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import re
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_adjust import surface_network  # noqa: E402  (the builder of the 41k network)

from kembla.adjust.bal_file import bal_text, read_bal  # noqa: E402
from kembla.adjust.bundle import SolverOptions, solve_bundle  # noqa: E402
from kembla.adjust.network import CameraSetup, Network, State  # noqa: E402
from kembla.adjust.rotation import rotation_from_vector, vector_from_rotation, skew  # noqa: E402
from kembla.adjust.simulate import look_at, perturbed, simulate_observations  # noqa: E402

FLIP = np.diag([1.0, -1.0, -1.0])  # kembla's camera frame (y up, looking along -z) -> COLMAP's


@dataclass
class PinholeProblem:
    """One problem in the terms every solver shares: pixel observations (u right, v
    down, origin at the corner of the format, kembla's and COLMAP's convention), the
    intrinsics of every IO block in pixels (f, cx, cy) with a mask of the free ones,
    orientations R_cam_world, X0 and points (kembla's frames)."""

    obs_image: np.ndarray
    obs_point: np.ndarray
    uv: np.ndarray
    sigma_px: float
    image_block: np.ndarray
    intrinsics: np.ndarray
    free: np.ndarray
    width: int
    height: int
    R: np.ndarray
    X0: np.ndarray
    xyz: np.ndarray


def pinhole_problem(net: Network, st: State) -> PinholeProblem:
    """The problem of a kembla network with the pinhole model (distortion fixed at 0):
    f = c / px, cx = W/2 + xp / px, cy = H/2 − yp / py (square pixels)."""
    cam = net.cameras[0].camera
    px = cam.pixel_pitch_mm[0]
    assert cam.pixel_pitch_mm[1] == px and len(net.cameras) == 1
    k = np.column_stack([st.io[:, 0] / px, 0.5 * cam.width_px + st.io[:, 1] / px,
                         0.5 * cam.height_px - st.io[:, 2] / px])
    sigma = np.sqrt(net.obs_cov_px[:, 0, 0])
    assert np.all(sigma == sigma[0])
    return PinholeProblem(net.obs_image, net.obs_point, net.obs_uv, float(sigma[0]), net.image_block, k,
                          net.cameras[0].status[:3] == 1, cam.width_px, cam.height_px, st.R, st.X0, st.xyz)


def half_chi2(pp: PinholeProblem, k, R, X0, xyz) -> float:
    """½ Σ ((predicted − observed) / σ)², the common cost of every solver's final state."""
    Xc = np.einsum("mab,mb->ma", R[pp.obs_image], xyz[pp.obs_point] - X0[pp.obs_image])
    kb = k[pp.image_block[pp.obs_image]]
    u = kb[:, 1] - kb[:, 0] * Xc[:, 0] / Xc[:, 2]
    v = kb[:, 2] + kb[:, 0] * Xc[:, 1] / Xc[:, 2]
    r = (np.stack([u, v], axis=1) - pp.uv) / pp.sigma_px
    return 0.5 * float((r * r).sum())


# -- kembla ------------------------------------------------------------------------------
def solve_kembla(net: Network, st: State, pp: PinholeProblem) -> dict:
    t0 = time.perf_counter()
    sol = solve_bundle(net, st, options=SolverOptions(max_iterations=100))
    seconds = time.perf_counter() - t0
    s = sol.state
    cam = net.cameras[0].camera
    px = cam.pixel_pitch_mm[0]
    k = np.column_stack([s.io[:, 0] / px, 0.5 * cam.width_px + s.io[:, 1] / px, 0.5 * cam.height_px - s.io[:, 2] / px])
    return {"seconds": seconds, "iterations": sol.iterations, "cost": 0.5 * sol.cost,
            "common_cost": half_chi2(pp, k, s.R, s.X0, s.xyz), "converged": sol.converged}


#: Ceres tuned: started as Gauss-Newton (initial trust region radius), stopped at this
#: relative cost change (:func:`solve_ceres`, :func:`colmap_options`)
TUNED = (1e12, 1e-12)


# -- Ceres (pyceres) ---------------------------------------------------------------------
def bal_rows(theta, t, k, X, uv, sigma, jacobians):
    """The whitened residual of one observation in BAL's parameterisation (Agarwal et
    al. 2010; Ceres' simple_bundle_adjuster), Xc = R(θ) X + t, u = cx − f Xc/Zc,
    v = cy + f Yc/Zc, and its Jacobians: ∂Xc/∂θ = −[R X]× J_l(θ) with the left Jacobian
    of SO(3), J_l = I + b[θ]× + c[θ]×² (Barfoot 2017 eq. 7.77a), ∂Xc/∂X = R(θ), with
    R = I + a[θ]× + b[θ]×², a = sin φ/φ, b = (1 − cos φ)/φ², c = (φ − sin φ)/φ³.
    Plain floats: one call per observation is what Ceres' Python API allows."""
    t0, t1, t2 = theta
    phi2 = t0 * t0 + t1 * t1 + t2 * t2
    if phi2 < 1e-16:
        a, b, c = 1.0 - phi2 / 6.0, 0.5 - phi2 / 24.0, 1.0 / 6.0 - phi2 / 120.0
    else:
        phi = math.sqrt(phi2)
        s, co = math.sin(phi), math.cos(phi)
        a, b, c = s / phi, (1.0 - co) / phi2, (phi - s) / (phi2 * phi)
    K = ((0.0, -t2, t1), (t2, 0.0, -t0), (-t1, t0, 0.0))
    K2 = tuple(tuple(theta[i] * theta[j] - (phi2 if i == j else 0.0) for j in range(3)) for i in range(3))
    R = [[(1.0 if i == j else 0.0) + a * K[i][j] + b * K2[i][j] for j in range(3)] for i in range(3)]
    y = [R[i][0] * X[0] + R[i][1] * X[1] + R[i][2] * X[2] for i in range(3)]
    xc, yc, zc = y[0] + t[0], y[1] + t[1], y[2] + t[2]
    f, iz = k[0], 1.0 / zc
    ua, vb = xc * iz, yc * iz
    res = ((k[1] - f * ua - uv[0]) / sigma, (k[2] + f * vb - uv[1]) / sigma)
    if not jacobians:
        return res, None
    g = f * iz / sigma
    dP = ((-g, 0.0, g * ua), (0.0, g, -g * vb))
    Jl = [[(1.0 if i == j else 0.0) + b * K[i][j] + c * K2[i][j] for j in range(3)] for i in range(3)]
    Sy = ((0.0, y[2], -y[1]), (-y[2], 0.0, y[0]), (y[1], -y[0], 0.0))  # −[y]×
    dRot = [[sum(Sy[i][n] * Jl[n][j] for n in range(3)) for j in range(3)] for i in range(3)]
    pose = [[sum(dP[r][n] * dRot[n][j] for n in range(3)) for j in range(3)] + list(dP[r]) for r in range(2)]
    pt = [[sum(dP[r][n] * R[n][j] for n in range(3)) for j in range(3)] for r in range(2)]
    intr = [[-ua / sigma, 1.0 / sigma, 0.0], [vb / sigma, 0.0, 1.0 / sigma]]
    return res, (pose, intr, pt)


def solve_ceres(pp: PinholeProblem, tuned: bool = False) -> dict | None:
    """Ceres' Levenberg-Marquardt with the Schur complement solver, one thread; ``tuned``:
    started as Gauss-Newton (initial trust region radius 1e12, as the approximations are
    good) and stopped at a relative cost change of 1e-12, where the final cost agrees with
    the untuned run's to 1e-12: the fewest iterations Ceres needs here."""
    try:
        import pyceres
    except ImportError:
        return None
    poses = np.column_stack([vector_from_rotation(pp.R), -np.einsum("jab,jb->ja", pp.R, pp.X0)])
    k, xyz = pp.intrinsics.copy(), pp.xyz.copy()

    class Observation(pyceres.CostFunction):
        def __init__(self, uv):
            super().__init__()
            self.uv = (float(uv[0]), float(uv[1]))
            self.set_num_residuals(2)
            self.set_parameter_block_sizes([6, 3, 3])

        def Evaluate(self, parameters, residuals, jacobians):
            pose, intr, X = parameters
            res, J = bal_rows(pose[:3], pose[3:], intr, X, self.uv, pp.sigma_px, jacobians is not None)
            residuals[0], residuals[1] = res
            if J is not None:
                for slot, rows in zip(jacobians, J):
                    if slot is not None:
                        slot[:] = np.ravel(rows)
            return True

    problem = pyceres.Problem()
    blocks = (list(poses), list(k), list(xyz))  # row views: Ceres writes into poses, k, xyz
    for i in range(len(pp.obs_point)):  # the API takes one residual block per observation
        problem.add_residual_block(Observation(pp.uv[i]), None, [blocks[0][pp.obs_image[i]],
                                   blocks[1][pp.image_block[pp.obs_image[i]]], blocks[2][pp.obs_point[i]]])
    for row in blocks[1]:
        if not pp.free.any():
            problem.set_parameter_block_constant(row)
        elif not pp.free.all():
            problem.set_manifold(row, pyceres.SubsetManifold(3, np.flatnonzero(~pp.free).tolist()))
    options = pyceres.SolverOptions()
    options.linear_solver_type = (pyceres.LinearSolverType.DENSE_SCHUR if len(poses) <= 200
                                  else pyceres.LinearSolverType.SPARSE_SCHUR)
    options.num_threads = 1
    options.max_num_iterations = 100
    options.function_tolerance = options.gradient_tolerance = options.parameter_tolerance = 1e-14
    if tuned:
        options.initial_trust_region_radius, options.function_tolerance = TUNED
    summary = pyceres.SolverSummary()
    t0 = time.perf_counter()
    pyceres.solve(options, problem, summary)
    seconds = time.perf_counter() - t0
    python = summary.residual_evaluation_time_in_seconds + summary.jacobian_evaluation_time_in_seconds
    R = rotation_from_vector(poses[:, :3])
    X0 = -np.einsum("jba,jb->ja", R, poses[:, 3:])
    return {"seconds": seconds, "solver_seconds": summary.total_time_in_seconds - python,
            "iterations": summary.num_successful_steps + summary.num_unsuccessful_steps,
            "cost": summary.final_cost, "common_cost": half_chi2(pp, k, R, X0, xyz),
            "converged": summary.IsSolutionUsable(), "message": summary.message}


# -- COLMAP (pycolmap) -------------------------------------------------------------------
def colmap_reconstruction(pp: PinholeProblem, pycolmap):
    """The problem as a COLMAP reconstruction: SIMPLE_PINHOLE cameras (one per IO
    block), cam_from_world = (FLIP R, −FLIP R X0) (COLMAP's camera has y down and
    looks along +z), COLMAP's pixel convention being kembla's."""
    rec = pycolmap.Reconstruction()
    for b, (f, cx, cy) in enumerate(pp.intrinsics):
        cam = pycolmap.Camera.create_from_model_id(b + 1, pycolmap.CameraModelId.SIMPLE_PINHOLE, f, pp.width, pp.height)
        cam.params = np.array([f, cx, cy])
        rec.add_camera_with_trivial_rig(cam)
    order = np.lexsort((pp.obs_point, pp.obs_image))
    first = np.searchsorted(pp.obs_image[order], np.arange(len(pp.R) + 1))
    slot = np.empty(len(order), int)
    slot[order] = np.arange(len(order)) - first[pp.obs_image[order]]  # index in its image
    for j in range(len(pp.R)):  # a loop over images
        image = pycolmap.Image(name=f"{j}", keypoints=pp.uv[order[first[j]:first[j + 1]]],
                               camera_id=int(pp.image_block[j]) + 1, image_id=j + 1)
        Rc = FLIP @ pp.R[j]
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(Rc), -Rc @ pp.X0[j]))
    by_point = np.argsort(pp.obs_point, kind="stable")
    starts = np.searchsorted(pp.obs_point[by_point], np.arange(len(pp.xyz) + 1))
    for i in range(len(pp.xyz)):  # the API takes one track per point
        rows = by_point[starts[i]:starts[i + 1]]
        track = pycolmap.Track([pycolmap.TrackElement(int(pp.obs_image[r]) + 1, int(slot[r])) for r in rows])
        rec.add_point3D(pp.xyz[i], track)
    return rec


def colmap_options(pp: PinholeProblem, pycolmap, tuned: bool = False):
    """COLMAP's bundle adjustment options for the problem: the free intrinsics, one
    thread, tolerances 1e-14 (``tuned``: a Gauss-Newton start, as :func:`solve_ceres`)."""
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = bool(pp.free[0])
    options.refine_principal_point = bool(pp.free[1:].any())
    options.refine_extra_params = False
    options.print_summary = False
    so = options.ceres.solver_options
    so.num_threads = 1
    so.max_num_iterations = 100
    so.function_tolerance = so.gradient_tolerance = so.parameter_tolerance = 1e-14
    if tuned:
        so.initial_trust_region_radius, so.function_tolerance = TUNED
    return options


def solve_colmap(pp: PinholeProblem, gauge: str = "UNSPECIFIED", tuned: bool = False) -> dict | None:
    """COLMAP's bundle adjuster (Ceres inside, C++ cost functions), one thread; the
    gauge left to Levenberg-Marquardt ("UNSPECIFIED", as in the Ceres problem) or fixed
    by COLMAP ("TWO_CAMS_FROM_WORLD": a minimal constraint, the same minimum); ``tuned``
    as in :func:`solve_ceres`: Ceres with compiled residuals, tuned."""
    try:
        import pycolmap
    except ImportError:
        return None
    rec = colmap_reconstruction(pp, pycolmap)
    options = colmap_options(pp, pycolmap, tuned)
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.reg_image_ids():
        config.add_image(image_id)
    config.fix_gauge(getattr(pycolmap.BundleAdjustmentGauge, gauge))
    adjuster = pycolmap.create_default_bundle_adjuster(options, config, rec)
    t0 = time.perf_counter()
    summary = adjuster.solve()
    seconds = time.perf_counter() - t0
    ids = np.array(sorted(rec.images))
    R = np.stack([FLIP @ rec.images[int(j)].cam_from_world().rotation.matrix() for j in ids])
    t = np.stack([FLIP @ rec.images[int(j)].cam_from_world().translation for j in ids])
    X0 = -np.einsum("jba,jb->ja", R, t)
    k = np.stack([rec.cameras[b + 1].params for b in range(len(pp.intrinsics))])
    xyz = np.empty_like(pp.xyz)
    xyz[np.array(sorted(rec.points3D)) - 1] = np.stack([rec.points3D[i].xyz for i in sorted(rec.points3D)])
    report = summary.brief_report() if hasattr(summary, "brief_report") else ""
    return {"seconds": seconds, "iterations": _iterations(report), "common_cost": half_chi2(pp, k, R, X0, xyz),
            "cost": None, "converged": True, "message": report}


def _iterations(report: str):
    """The iteration count of Ceres' brief report ("... Iterations: 12, ...")."""
    m = re.search(r"Iterations:\s*(\d+)", report)
    return int(m.group(1)) if m else None


# -- the problems ------------------------------------------------------------------------
def self_calibrating_problem(images: int, points: int):
    """bench_adjust's 41k network with c, xp, yp free and the distortion fixed at 0; its
    observations simulated again with a pinhole camera (0.1 px) on the builder's
    geometry, so that the model fits the data, and the approximations perturbed again
    as the builder does (1 mm, 1 mrad; c 0.1 % off, xp = yp = 0)."""
    rng = np.random.default_rng(1)
    net, geometry = surface_network(rng, images, points)
    cam = net.cameras[0].camera
    pinhole = cam.with_io([cam.c, cam.xp, cam.yp] + [0.0] * 7)
    net = replace(net, cameras=[CameraSetup.self_calibrating(pinhole, free=("c", "xp", "yp"))])
    truth = State(np.array([pinhole.io_vector()]), geometry.R, geometry.X0, geometry.xyz)
    net, _ = simulate_observations(net, truth, [pinhole], 0.1, rng)
    initial = perturbed(truth, rng, 1e-3, 1.0)
    initial.io[:, 1:] = 0.0
    initial.io[:, 0] = pinhole.c * (1 + 1e-3)
    return "self-calibrating network (bench_adjust), pinhole: c, xp, yp free", net, initial


def synthetic_bal_text(rng: np.random.Generator, images=50, points=2000, sigma_px=0.5) -> str:
    """A BAL problem in the manner of the BAL files: a ring of images 6 units from the
    centre of a cloud of points (a 4-unit cube), f ~ 800 px, a 400 × 300 px field,
    pinhole (k1 = k2 = 0), observations with noise, the approximations perturbed
    (2 % of the scene's size, 10 mrad, 2 % of f)."""
    xyz = rng.uniform(-2.0, 2.0, (points, 3))
    az = np.linspace(0, 2 * np.pi, images, endpoint=False)
    X0 = np.stack([6 * np.cos(az), 6 * np.sin(az), rng.uniform(-1.0, 1.0, images)], axis=1)
    R = np.stack([look_at(X0[j], rng.normal(0, 0.2, 3)) for j in range(images)])
    f = rng.uniform(700.0, 900.0, images)
    Xc = np.einsum("jab,jpb->jpa", R, xyz[None] - X0[:, None])
    xy = -f[:, None, None] * Xc[..., :2] / Xc[..., 2:3]
    seen = (np.abs(xy[..., 0]) < 200) & (np.abs(xy[..., 1]) < 150) & (Xc[..., 2] < 0)
    seen &= seen.sum(axis=0) >= 3  # points on fewer than three rays left out, as in the BAL files
    keep = np.flatnonzero(seen.any(axis=0))
    img, pt = np.nonzero(seen[:, keep])
    obs = xy[img, keep[pt]] + rng.normal(0, sigma_px, (len(img), 2))
    start = perturbed(State(np.zeros((images, 10)), R, X0, xyz[keep]), rng, 0.01, 2.0)
    t = -np.einsum("jab,jb->ja", start.R, start.X0)
    return bal_text(img, pt, obs, vector_from_rotation(start.R), t, f * (1 + rng.normal(0, 0.02, images)),
                    np.zeros((images, 2)), start.xyz)


def bal_problem(path, radial: str):
    if path is None:
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "synthetic-bal.txt"
            path.write_text(synthetic_bal_text(np.random.default_rng(2)))
            net, st = read_bal(path)
        return "synthetic BAL problem, pinhole: f free per image", net, st
    net, st = read_bal(path, radial=radial)
    return f"BAL file {Path(path).name} (radial={radial}): f free per image", net, st


# -- the side-by-side runs ---------------------------------------------------------------
def compare(label: str, net: Network, st: State, repeat: int, ceres_repeat: int, gauge: str) -> None:
    pp = pinhole_problem(net, st)
    print(f"\n{label}: {net.n_images} images, {net.n_points} points, {len(net.obs_point)} observations, "
          f"sigma {pp.sigma_px:g} px; initial cost {half_chi2(pp, pp.intrinsics, pp.R, pp.X0, pp.xyz):.6g}")
    solvers = {"kembla": lambda: solve_kembla(net, st, pp), "Ceres": lambda: solve_ceres(pp),
               "Ceres tuned": lambda: solve_ceres(pp, tuned=True), "COLMAP": lambda: solve_colmap(pp, gauge),
               "COLMAP tuned": lambda: solve_colmap(pp, gauge, tuned=True)}
    runs = {name: [] for name in solvers}
    solvers["kembla"]()  # once before timing: loads kembla's compiled kernels (numba's cache), once per process
    for r in range(repeat):  # paired: every solver once per repeat (Ceres in the first few)
        for name, solve in solvers.items():
            out = solve() if not name.startswith("Ceres") or r < ceres_repeat else None
            if out is not None:
                runs[name].append(out)
    runs = {name: rows for name, rows in runs.items() if rows}
    if set(runs) == {"kembla"}:
        print("  peers not installed (pip install -e .[bench] for pycolmap and pyceres): kembla alone")
    ref = runs["kembla"][-1]["common_cost"]
    for name, rows in runs.items():
        last = rows[-1]
        per = f" ({np.median([x['seconds'] for x in rows]) / last['iterations']:.3f} s each)" if last["iterations"] else ""
        line = (f"  {name:12s} median {np.median([x['seconds'] for x in rows]):7.3f} s, "
                f"{last['iterations']} iterations{per}, final cost {last['common_cost']:.12g} "
                f"(relative to kembla {last['common_cost'] / ref - 1:+.1e})")
        if "solver_seconds" in last:
            line += f"; Ceres' own solver time (without Python residuals) {np.median([x['solver_seconds'] for x in rows]):.3f} s"
        print(line)
        if name != "kembla":
            ratio = [k["seconds"] / p["seconds"] for k, p in zip(runs["kembla"], rows)]
            extra = ""
            if "solver_seconds" in last:
                own = [k["seconds"] / p["solver_seconds"] for k, p in zip(runs["kembla"], rows)]
                extra = f", kembla / Ceres' own solver time {np.median(own):.2f}"
            print(f"          kembla / {name} time: median {np.median(ratio):.2f} (paired, {len(ratio)} repeats){extra}")
            if last.get("message"):
                print(f"          {name}: {last['message'].strip().splitlines()[0][:150]}")


def with_points_behind(net: Network, st: State, rng: np.random.Generator, fraction: float = 0.01):
    """Approximations with ``fraction`` of the points mirrored through the projection
    centre of one image that observes them: behind that camera, on the same ray, as a
    point triangulated from a wrong match of a structure-from-motion pipeline; and the
    mirrored points' indices."""
    out = st.copy()
    chosen = np.sort(rng.choice(net.n_points, max(1, int(fraction * net.n_points)), replace=False))
    for p in chosen:  # a loop over the few mirrored points
        j = net.obs_image[net.obs_point == p][0]
        out.xyz[p] = 2 * st.X0[j] - st.xyz[p]
    return out, chosen


def hard_problem(net: Network, st: State, gauge: str) -> None:
    """The synthetic BAL problem with points behind their cameras: kembla's refusals,
    COLMAP on the whole problem, and both without the mirrored points."""
    from kembla.adjust.diagnostics import drop_observations_behind
    from kembla.adjust.errors import AdjustmentError
    from kembla.adjust.snooping import without_observations
    bad, mirrored = with_points_behind(net, st, np.random.default_rng(5))
    print(f"\nthe synthetic BAL problem with {len(mirrored)} of its points mirrored behind a camera that observes them:")
    for label, (n, s0) in (("as given", (net, bad)), ("without the observations behind",
                                                     drop_observations_behind(net, bad)[:2])):
        try:
            solve_bundle(n, s0)
            print(f"  kembla, {label}: adjusted")
        except AdjustmentError as exc:
            print(f"  kembla, {label}: refused: {exc}")
    whole = solve_colmap(pinhole_problem(net, bad), gauge)
    if whole is not None:
        print(f"  COLMAP on the whole problem: final cost {whole['common_cost']:.9g}, {whole['iterations']} iterations")
    clean, start, _, _ = without_observations(net, bad, np.isin(net.obs_point, mirrored))
    pp = pinhole_problem(clean, start)
    ours = solve_kembla(clean, start, pp)
    print(f"  without the mirrored points: kembla final cost {ours['common_cost']:.9g} ({ours['iterations']} iterations)")
    theirs = solve_colmap(pp, gauge)
    if theirs is not None:
        print(f"  COLMAP on the same: final cost {theirs['common_cost']:.9g} "
              f"(relative to kembla {theirs['common_cost'] / ours['common_cost'] - 1:+.1e})")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--ceres-repeat", type=int, default=1,
                    help="repeats of Ceres through pyceres (its Python residuals take about a minute)")
    ap.add_argument("--images", type=int, default=50)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--bal", default=None, help="a BAL problem file (default: a synthetic one)")
    ap.add_argument("--radial", default="zero", choices=("zero", "refuse", "series"),
                    help="BAL's k1, k2: zero (the pinhole variant, the same model in every solver), "
                         "refuse, or series (kembla's K1..K3: the peers then solve another model)")
    ap.add_argument("--colmap-gauge", default="UNSPECIFIED", choices=("UNSPECIFIED", "TWO_CAMS_FROM_WORLD"),
                    help="COLMAP's gauge: left free (as kembla's inner constraints and the Ceres problem "
                         "leave the minimum) or fixed minimally (the same minimum, more iterations)")
    ap.add_argument("--only", choices=("network", "bal", "hard"), default=None)
    args = ap.parse_args()
    versions = []
    for name in ("pyceres", "pycolmap"):
        try:
            versions.append(f"{name} {__import__(name).__version__}")
        except ImportError:
            versions.append(f"{name} not installed")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numpy {np.__version__}, {', '.join(versions)}; "
          f"OMP/OPENBLAS threads {os.environ.get('OMP_NUM_THREADS', '-')}/{os.environ.get('OPENBLAS_NUM_THREADS', '-')}")
    if args.only != "bal":
        compare(*self_calibrating_problem(args.images, args.points), args.repeat, args.ceres_repeat, args.colmap_gauge)
    if args.only in (None, "bal"):
        compare(*bal_problem(args.bal, args.radial), args.repeat, args.ceres_repeat, args.colmap_gauge)
    if args.only in (None, "hard"):
        hard_problem(*bal_problem(args.bal, args.radial)[1:], args.colmap_gauge)


if __name__ == "__main__":
    main()
