"""Benchmark: kembla's covariance side by side with COLMAP's (pycolmap's BA covariance).

The two problems of ``bench/bench_peers.py`` (the simulated 41k self-calibrating network,
pinhole with c, xp, yp free, and the synthetic BAL problem, f free per image), solved
from the same approximations by kembla and by COLMAP's bundle adjuster, then their
covariances: kembla's every point marginal (3×3, total error propagation, Marshall
1989 eq. 4.13) and the full covariance of the image parameters; COLMAP's
``estimate_ba_covariance`` with ``params = ALL`` and every block read out (a 3×3 per
point, a pose block per image, the intrinsics). Paired runs, one thread each (BLAS and
OpenMP held to one thread, Ceres' ``num_threads = 1``); medians of the times and of the
per-repeat ratios.

What COLMAP computes (``colmap/estimators/covariance.cc``, 4.2): it Schur-eliminates the
points, H_aa − H_ap H_pp⁻¹ H_pa, and inverts that for the poses and intrinsics, which
are therefore marginals; a point's covariance is the inverse of its own 3×3 Hessian
block, "conditioned on all other variables set constant" — kembla's limiting error
propagation N2_j⁻¹ (Marshall eq. 4.20), not the marginal. The pose part needs a gauge
(a rank-deficient Schur complement is refused), so COLMAP solves with its
``TWO_CAMS_FROM_WORLD`` gauge: one image's pose held and one camera-frame translation
component of a second. Its Jacobian is in pixels with unit weights: its covariances
are multiplied by σ² (the observations' σ, px) to compare with kembla's a priori σ² Q.

The covariances are compared in one gauge. A datum defined by camera parameters
alone leaves a point's private part alone: with E_j = −N2_j⁻¹ N̄_jᵀ and M_j = N2_j⁻¹,
Q(j, j) = E_j Q11 E_jᵀ + M_j in every such datum, Q11 the camera cofactors in it
(the S-transformation S = I − G (CᵀG)⁻¹ Cᵀ with C zero on the points leaves M alone;
Marshall §8.2). So kembla's cofactors are S-transformed into COLMAP's gauge,
C the seven linearised conditions δ(pose of the held image) = 0 and δt_k = 0 of the
second, which are checked against COLMAP's pose and intrinsics covariances; the point
marginals in that gauge follow. Printed per point, as ratios of RMS positional σ
(√trace):

- COLMAP's conditional against kembla's limiting N2_j⁻¹ (the same quantity: ≈ 1);
- kembla's marginal in COLMAP's gauge against COLMAP's conditional (COLMAP's
  understatement in its own gauge);
- kembla's marginal in its free-network datum (inner constraints over all points, the
  least trace of the point covariances) against COLMAP's conditional (the least
  understatement any datum gives on the whole).

Both solutions are brought into kembla's output frame by a similarity (a 3×3 point
covariance turns with it; they differ by ~1e-3 in scale and attitude, the
approximations' perturbation).

    .venv/bin/python bench/bench_covariance.py [--repeat 3] [--only network|bal]

Runs kembla alone (and says so) when pycolmap is not installed: ``pip install -e .[bench]``.
"""

from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")  # before numpy loads its BLAS

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_peers import (FLIP, _iterations, bal_problem, colmap_options, colmap_reconstruction,  # noqa: E402
                         pinhole_problem, self_calibrating_problem)

from kembla.adjust.blas_threads import set_threads  # noqa: E402
from kembla.adjust.bundle import SolverOptions, solve_bundle  # noqa: E402
from kembla.adjust.datum import DatumSpec, helmert_fit  # noqa: E402
from kembla.adjust.rotation import skew  # noqa: E402


# -- kembla ------------------------------------------------------------------------------
def kembla_run(net, st) -> dict:
    """Solve (free network, inner constraints over all points) and form the full
    covariance: every point's 3×3 marginal and the X1 (image parameter) matrix, σ² Q."""
    t0 = time.perf_counter()
    sol = solve_bundle(net, st, options=SolverOptions(max_iterations=100))
    t1 = time.perf_counter()
    cov = sol.covariance_a_priori
    points, params = cov.points(), cov.parameters()
    t2 = time.perf_counter()
    return {"solve": t1 - t0, "covariance": t2 - t1, "seconds": t2 - t0, "sol": sol, "initial": st,
            "points": points, "params": params, "conditional": cov.limiting_points()}


# -- COLMAP ------------------------------------------------------------------------------
def colmap_run(pp, pycolmap) -> dict:
    """COLMAP's bundle adjuster with its TWO_CAMS_FROM_WORLD gauge, then
    ``estimate_ba_covariance`` (params ALL) and every block read out, scaled by σ²."""
    rec = colmap_reconstruction(pp, pycolmap)
    start_t = {j: rec.images[j].cam_from_world().translation.copy() for j in rec.images}
    options = colmap_options(pp, pycolmap)
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.reg_image_ids():
        config.add_image(image_id)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    adjuster = pycolmap.create_default_ceres_bundle_adjuster(options, config, rec)
    t0 = time.perf_counter()
    summary = adjuster.solve()
    t1 = time.perf_counter()
    cov = pycolmap.estimate_ba_covariance(pycolmap.BACovarianceOptions(), rec, adjuster)
    if cov is None:
        raise RuntimeError("COLMAP's covariance estimation failed")
    ids = np.array(sorted(rec.images))
    pids = np.array(sorted(rec.points3D))
    var = pp.sigma_px ** 2
    points = np.stack([cov.get_point_cov(int(i)) for i in pids]) * var  # the API answers one point a call
    poses = [cov.get_cam_cov_from_world(int(j)) for j in ids]
    intrinsics = [cov.get_other_params_cov(rec.cameras[b + 1].params) for b in range(len(pp.intrinsics))]
    t2 = time.perf_counter()
    held = [k for k, c in enumerate(poses) if c is None]
    partial = [k for k, c in enumerate(poses) if c is not None and c.shape != (6, 6)]
    fixed_axis, lever = None, None
    if partial:
        j = int(ids[partial[0]])
        unchanged = np.flatnonzero(rec.images[j].cam_from_world().translation == start_t[j])
        fixed_axis = int(unchanged[0])
        # what holds scale: the held image's centre in the second's frame, along the held axis
        c1 = rec.images[int(ids[held[0]])].projection_center()
        b = rec.images[j].cam_from_world() * c1
        lever = (abs(b[fixed_axis]), float(np.linalg.norm(b)))
    xyz = np.empty_like(pp.xyz)
    xyz[pids - 1] = np.stack([rec.points3D[int(i)].xyz for i in pids])
    return {"solve": t1 - t0, "covariance": t2 - t1, "seconds": t2 - t0, "points": points,
            "poses": [None if c is None else c * var for c in poses],
            "intrinsics": [None if c is None else c * var for c in intrinsics],
            "held": held, "partial": partial, "fixed_axis": fixed_axis, "lever": lever, "xyz": xyz,
            "iterations": _iterations(summary.brief_report())}


# -- one gauge -----------------------------------------------------------------------------
def pose_map(R: np.ndarray, X0: np.ndarray) -> np.ndarray:
    """(n, 6, 6) J mapping kembla's exterior increments (δθ, δX0) of every image to
    COLMAP's pose tangent (δc, δt): R_c = FLIP R, t = −R_c X0, COLMAP's rotation
    increment on the left, R_c ← exp([δc]×) R_c, as kembla's R ← exp([δθ]×) R
    (adjust.rotation), so δc = FLIP δθ and δt = −[t]× δc − R_c δX0."""
    Rc = FLIP @ R
    t = -np.einsum("jab,jb->ja", Rc, X0)
    J = np.zeros((len(R), 6, 6))
    J[:, :3, :3] = 0.5 * FLIP
    J[:, 3:, :3] = -skew(t) @ FLIP
    J[:, 3:, 3:] = -Rc
    return J


def kembla_in_colmap_gauge(sol, colmap: dict) -> dict:
    """kembla's cofactors S-transformed into COLMAP's TWO_CAMS_FROM_WORLD gauge and frame.

    COLMAP's pose tangent (δc, δt) depends on the world frame (t = −R_c X0 moves with the
    origin), so kembla's increments are first taken into COLMAP's frame by the
    similarity (s, Q, u) from the solver's frame (``sol.lin_state``) to COLMAP's
    solution: δθ stays (camera frame), δX0 → s Q δX0, a point's δX → s Q δX. There C
    holds the six exterior unknowns of COLMAP's held image and the row of δt_k of the
    second; with S = I − G H, H = (CᵀG)⁻¹ Cᵀ (Marshall §8.2) applied to the solver's
    computational base, Q11' = S1 Q11 S1ᵀ and every point
    Q(j, j) = (E_j − G_j H) Q11 (E_j − G_j H)ᵀ + M_j: C is zero on the points, so their
    private parts M_j stay (module docstring); E_j has no columns for the unknowns the
    computational base holds, whose share G_j H brings back. Returns σ² Q (a priori):
    points in COLMAP's frame, poses as (δc, δt) blocks, the interior blocks."""
    cf = sol.cofactors
    ix, st = cf.ix, sol.lin_state
    s, Qr, u = helmert_fit(st.xyz, colmap["xyz"])
    n1 = cf.Q11.shape[0]
    to_colmap = np.zeros((6, 6))
    to_colmap[:3, :3] = np.eye(3)
    to_colmap[3:, 3:] = s * Qr
    J = pose_map(st.R @ Qr.T, s * st.X0 @ Qr.T + u) @ to_colmap
    held, partial, axis = colmap["held"][0], colmap["partial"][0], colmap["fixed_axis"]
    C = np.zeros((n1, 7))
    C[ix.eo[held], np.arange(6)] = 1.0
    C[ix.eo[partial], 6] = J[partial, 3 + axis]
    G1 = cf.G1
    H = np.linalg.solve(C.T @ G1, C.T)
    Q11 = cf.Q11 - G1 @ (H @ cf.Q11)
    Q11 = Q11 - (Q11 @ H.T) @ G1.T  # S Q11 Sᵀ
    A = cf.E - np.einsum("kag,gp->kap", cf.Gp, H)  # rows of S [I; E] for the points
    T = (A.reshape(-1, n1) @ cf.Q11).reshape(A.shape)
    F = s * Qr
    points = F @ (np.einsum("kap,kbp->kab", T, A) + cf.M) @ F.T
    eo = np.stack([Q11[np.ix_(ix.eo[j], ix.eo[j])] for j in range(len(st.R))])  # 6x6 per image
    poses = J @ eo @ np.swapaxes(J, 1, 2)
    io = [Q11[np.ix_(r[r >= 0], r[r >= 0])] for r in ix.io]
    return {"points": points, "poses": poses, "io": io, "constraint": np.abs(C.T @ Q11).max() / np.abs(Q11).max()}


def rms_sigma(P: np.ndarray) -> np.ndarray:
    """√trace of (n, 3, 3) covariances: the RMS positional σ per point (Marshall 6.24)."""
    return np.sqrt(np.einsum("kii->k", P))


def spread(r: np.ndarray) -> str:
    p5, p50, p95 = np.percentile(r, [5, 50, 95])
    return f"median {p50:.3f}, 5-95 % {p5:.3f}-{p95:.3f}"


def compare_covariances(k: dict, c: dict) -> dict:
    """Every comparison in COLMAP's frame (module docstring); returns the ratios."""
    sol = k["sol"]
    s, R, _ = helmert_fit(sol.state.xyz, c["xyz"])  # kembla's output frame -> COLMAP's
    F = s * R
    free_pts, limiting = F @ k["points"] @ F.T, F @ k["conditional"] @ F.T
    held, partial = c["held"], c["partial"]
    print(f"  COLMAP's gauge: image {held[0] + 1} held and t[{c['fixed_axis']}] of image {partial[0] + 1}; "
          f"the baseline has {c['lever'][0]:.3g} of its {c['lever'][1]:.3g} along that axis; "
          f"COLMAP's solution is kembla's scaled by {s:.3g}, {c['iterations']} iterations")
    g = kembla_in_colmap_gauge(sol, c)
    free = [j for j in range(len(c["poses"])) if j not in held + partial]
    rot = np.array([np.trace(g["poses"][j][:3, :3]) / np.trace(c["poses"][j][:3, :3]) for j in free])
    tra = np.array([np.trace(g["poses"][j][3:, 3:]) / np.trace(c["poses"][j][3:, 3:]) for j in free])
    dif = max(np.abs(g["poses"][j] - c["poses"][j]).max() / np.abs(c["poses"][j]).max() for j in free)
    px = sol.net.cameras[0].camera.pixel_pitch_mm[0]  # kembla's interior in mm, COLMAP's in px
    io = np.concatenate([np.sqrt(np.diag(a) / px ** 2 / np.diag(b)) for a, b in zip(g["io"], c["intrinsics"])])
    print(f"  image parameters, kembla in COLMAP's gauge / COLMAP: pose rotation traces {spread(rot)}, "
          f"translation traces {spread(tra)}; largest pose difference {dif:.1e} of the block; "
          f"intrinsics sigmas {spread(io)} (kembla's |C^T Q'| {g['constraint']:.0e})")
    out = {"conditional": rms_sigma(c["points"]) / rms_sigma(limiting),
           "gauge": rms_sigma(g["points"]) / rms_sigma(c["points"]),
           "free": rms_sigma(free_pts) / rms_sigma(c["points"])}
    print(f"  points, RMS sigma ratios: COLMAP's conditional / kembla's limiting N2^-1: {spread(out['conditional'])}")
    print(f"    kembla's marginal in COLMAP's gauge / COLMAP's: {spread(out['gauge'])}")
    print(f"    kembla's marginal, free network (least trace) / COLMAP's: {spread(out['free'])}; "
          f"sum of traces {np.einsum('kii->', free_pts) / np.einsum('kii->', c['points']):.3f}")
    held_sol = solve_bundle(sol.net, k["initial"], DatumSpec("image"), SolverOptions(max_iterations=100))
    sh, Rh, _ = helmert_fit(held_sol.state.xyz, c["xyz"])
    held_pts = (sh * Rh) @ held_sol.covariance_a_priori.points() @ (sh * Rh).T
    out["held image"] = rms_sigma(held_pts) / rms_sigma(c["points"])
    print(f"    kembla's marginal, held-image datum (the image of most rays, one X0 coordinate of the "
          f"farthest: adjust.datum) / COLMAP's: {spread(out['held image'])}")
    sig = np.sqrt(np.einsum("kii->ki", free_pts) / np.einsum("kii->ki", c["points"]))
    print(f"    per axis, free network / COLMAP's: X {spread(sig[:, 0])}; Y {spread(sig[:, 1])}; Z {spread(sig[:, 2])}")
    return out


def side_by_side(label, net, st, repeat: int) -> None:
    pp = pinhole_problem(net, st)
    print(f"\n{label}: {net.n_images} images, {net.n_points} points, {len(net.obs_point)} observations, "
          f"sigma {pp.sigma_px:g} px")
    try:
        import pycolmap
    except ImportError:
        pycolmap = None
    runs = {"kembla": [], "COLMAP": []}
    kembla_run(net, st)  # loading the compiled kernels is once per process, not part of a solve
    for _ in range(repeat):  # paired: both once per repeat
        runs["kembla"].append(kembla_run(net, st))
        if pycolmap is not None:
            runs["COLMAP"].append(colmap_run(pp, pycolmap))
    for name, rows in runs.items():
        if rows:
            med = {key: np.median([r[key] for r in rows]) for key in ("solve", "covariance", "seconds")}
            print(f"  {name:7s} solve {med['solve']:.3f} s + covariance {med['covariance']:.3f} s = "
                  f"{med['seconds']:.3f} s (medians of {len(rows)})")
    if pycolmap is None:
        print("  pycolmap not installed (pip install -e .[bench]): kembla alone")
        return
    for key in ("solve", "covariance", "seconds"):
        ratio = [a[key] / b[key] for a, b in zip(runs["kembla"], runs["COLMAP"])]
        print(f"  kembla / COLMAP {key}: median {np.median(ratio):.2f} (paired, {len(ratio)} repeats)")
    compare_covariances(runs["kembla"][-1], runs["COLMAP"][-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--images", type=int, default=50)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--only", choices=("network", "bal"), default=None)
    args = ap.parse_args()
    set_threads(1)
    try:
        import pycolmap
        version = f"pycolmap {pycolmap.__version__}"
    except ImportError:
        version = "pycolmap not installed"
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numpy {np.__version__}, {version}; one thread (BLAS, OpenMP, Ceres)")
    if args.only != "bal":
        side_by_side(*self_calibrating_problem(args.images, args.points), args.repeat)
    if args.only != "network":
        side_by_side(*bal_problem(None, "zero"), args.repeat)


if __name__ == "__main__":
    main()
