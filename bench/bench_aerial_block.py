"""Benchmark: a simulated aerial block of 1,000 images and 100,000 points.

Nadir images in 25 strips of 40 (24 mm lens, 6000 x 4000 px of 6 µm, 100 m above
gently rolling ground: a footprint of 150 m x 100 m, 50 m between exposures and 40 m
between strips), 100,000 ground points each seen in every image whose frame it falls
in (6-10 rays per point), one camera with K1 and K2 free (a nadir block over nearly flat
ground cannot separate c, xp and yp from the heights and tilts), free network
(inner constraints over all points). Times ``adjust.run.run_adjustment`` with the full
covariance of every point (total error propagation, Marshall 1989 eq. 4.13) and the
precision measures, and the peak memory of a fresh process (maximum resident set
size). Target: adjusted with full point covariance in under 4 GiB.

    .venv/bin/python bench/bench_aerial_block.py [--strips 25] [--per-strip 40] [--points 100000]
                                                  [--reliability baarda]
    .venv/bin/python bench/bench_aerial_block.py --strips 12 --per-strip 25 --points 30000 --draws 20
"""

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import numpy as np

from kembla.adjust.camera import Camera
from kembla.adjust.network import CameraSetup, Network, State
from kembla.adjust.simulate import perturbed, simulate_observations

HEIGHT = 100.0       # m above the mean ground
BASE = 50.0          # m between exposures along a strip
STRIP_SPACING = 40.0  # m between strips


def nadir(kappa: float = 0.0) -> np.ndarray:
    """R (camera from world) of a camera looking straight down (camera z up, so the
    object lies at negative camera z, as ``adjust.collinearity`` expects)."""
    c, s = np.cos(kappa), np.sin(kappa)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def aerial_block(rng, strips: int, per_strip: int, n_points: int, sigma_px: float = 0.3, perturb: float = 1e-3):
    """The block's network and approximations (the truth perturbed)."""
    cam = Camera(c=24.0, width_px=6000, height_px=4000, pixel_pitch_mm=(0.006, 0.006),
                 xp=0.02, yp=-0.01, K1=-8e-5, K2=1e-7, id="aerial")
    col, row = np.meshgrid(np.arange(per_strip), np.arange(strips))
    col, row = col.ravel(), row.ravel()
    n_images = len(col)
    X0 = np.stack([col * BASE, row * STRIP_SPACING, np.full(n_images, HEIGHT)], axis=1)
    X0 += rng.normal(0.0, [1.0, 1.0, 0.5], X0.shape)
    R = np.stack([nadir(np.radians(rng.normal(0.0, 1.0))) for _ in range(n_images)])
    x = rng.uniform(0.0, (per_strip - 1) * BASE, n_points)
    y = rng.uniform(0.0, (strips - 1) * STRIP_SPACING, n_points)
    z = 5.0 * np.sin(x / 300.0) * np.cos(y / 200.0) + rng.normal(0.0, 0.5, n_points)
    xyz = np.stack([x, y, z], axis=1)
    # candidate images by grid arithmetic (the 4 x 4 exposures around each point), kept
    # where the point projects into the frame with a margin
    c0 = np.floor(x / BASE).astype(int) - 1
    r0 = np.floor(y / STRIP_SPACING).astype(int) - 1
    dc, dr = np.meshgrid(np.arange(4), np.arange(4))
    cc = c0[:, None] + dc.ravel()[None]
    rr = r0[:, None] + dr.ravel()[None]
    ok = (cc >= 0) & (cc < per_strip) & (rr >= 0) & (rr < strips)
    pt = np.broadcast_to(np.arange(n_points)[:, None], cc.shape)[ok]
    img = (rr * per_strip + cc)[ok]
    Xc = np.einsum("mab,mb->ma", R[img], xyz[pt] - X0[img])
    u = -cam.c * Xc[:, 0] / Xc[:, 2]
    v = -cam.c * Xc[:, 1] / Xc[:, 2]
    half_w, half_h = 0.95 * 18.0, 0.95 * 12.0
    seen = (np.abs(u) < half_w) & (np.abs(v) < half_h)
    img, pt = img[seen], pt[seen]
    keep = np.bincount(pt, minlength=n_points) >= 3
    new_index = np.cumsum(keep) - 1
    sel = keep[pt]
    img, pt = img[sel], new_index[pt[sel]]
    xyz = xyz[keep]
    order = np.lexsort((pt, img))
    img, pt = img[order], pt[order]
    setup = CameraSetup.self_calibrating(cam, free=("K1", "K2"))
    template = Network([setup], [f"{j + 1}" for j in range(n_images)], np.zeros(n_images, int),
                       [f"{i + 1}" for i in range(len(xyz))], img, pt, np.zeros((len(img), 2)),
                       np.full(len(img), float(sigma_px)))
    truth = State.from_network(template, R, X0, xyz)
    net, _ = simulate_observations(template, truth, [cam], sigma_px, rng)
    initial = perturbed(truth, rng, perturb, 2.0)
    return net, initial, truth


def one_run(strips: int, per_strip: int, n_points: int, seed: int, reliability: str) -> dict:
    """One adjustment with the full point covariance; times and the peak RSS."""
    from kembla.adjust.run import ReliabilityOptions, run_adjustment
    net, initial, truth = aerial_block(np.random.default_rng(seed), strips, per_strip, n_points)
    t0 = time.perf_counter()
    result = run_adjustment(net, initial=initial, reliability=ReliabilityOptions(test=reliability))
    total = time.perf_counter() - t0
    sol = result.solution
    cov = result.precision.points.covariance
    # the achieved errors against the predicted covariance (after a Helmert fit of the
    # free network's datum onto the truth): a check that the block is adjusted right
    from kembla.adjust.datum import helmert_fit
    xyz = sol.state.xyz
    sc, Rf, t = helmert_fit(truth.xyz, xyz)
    err = xyz - (sc * truth.xyz @ Rf.T + t)
    nees = np.einsum("ka,ka->k", err, np.linalg.solve(cov, err[:, :, None])[:, :, 0])
    rays = np.bincount(net.obs_point)
    return {"images": net.n_images, "points": net.n_points, "observations": int(len(net.obs_point)),
            "rays_min": int(rays.min()), "rays_max": int(rays.max()), "rays_mean": float(rays.mean()),
            "adjustment_s": result.timing_s["adjustment"],
            "covariance_s": result.timing_s["covariance_and_measures"], "total_s": total,
            "iterations": sol.iterations, "sigma0": sol.sigma0, "n1": int(sol.ix.n1),
            "sigma_c": result.precision.global_measures["sigma_c"],
            "point_covariances": int(len(cov)), "mean_nees": float(nees.mean()),
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def nees_draws(strips: int, per_strip: int, n_points: int, seed: int, draws: int) -> None:
    """Monte Carlo of the predicted point covariance: the same block and approximations,
    ``draws`` sets of image noise; per draw the mean NEES of the points against the truth
    (after a Helmert fit: the free network's datum), and over the draws their mean, which
    is 3 where the covariance is right (within a draw the points' errors are correlated
    through the cameras, so one draw's mean scatters widely)."""
    from kembla.adjust.datum import helmert_fit
    from kembla.adjust.run import ReliabilityOptions, run_adjustment
    net0, initial, truth = aerial_block(np.random.default_rng(seed), strips, per_strip, n_points)
    means = []
    for d in range(draws):  # a loop over draws
        net, _ = simulate_observations(net0, truth, [net0.cameras[0].camera], 0.3, np.random.default_rng([seed, d]))
        result = run_adjustment(net, initial=initial, reliability=ReliabilityOptions(test="none"))
        cov = result.precision.points.covariance
        xyz = result.solution.state.xyz
        sc, Rf, t = helmert_fit(truth.xyz, xyz)
        err = xyz - (sc * truth.xyz @ Rf.T + t)
        means.append(float(np.einsum("ka,ka->k", err, np.linalg.solve(cov, err[:, :, None])[:, :, 0]).mean()))
        print(f"  draw {d + 1}: mean NEES {means[-1]:.3f} ({type(result.solution._cho).__name__})", flush=True)
    m = np.asarray(means)
    print(f"  {draws} draws: mean NEES {m.mean():.3f} ± {m.std(ddof=1) / np.sqrt(draws):.3f} (3 expected), "
          f"spread of one draw's mean {m.std(ddof=1):.3f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--strips", type=int, default=25)
    ap.add_argument("--per-strip", type=int, default=40)
    ap.add_argument("--points", type=int, default=100000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--reliability", default="none", choices=("none", "baarda"),
                    help="Baarda's test too (redundancy numbers and MDBs of every observation)")
    ap.add_argument("--draws", type=int, default=0,
                    help="Monte Carlo of the point covariance instead: N noise draws of the block")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.draws:
        nees_draws(args.strips, args.per_strip, args.points, args.seed, args.draws)
        return
    if args.child:
        print(json.dumps(one_run(args.strips, args.per_strip, args.points, args.seed, args.reliability)))
        return
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numpy {np.__version__}, OMP/OPENBLAS threads {os.environ.get('OPENBLAS_NUM_THREADS', 'default')}")
    child = [sys.executable, __file__, "--child", "--strips", str(args.strips), "--per-strip", str(args.per_strip),
             "--points", str(args.points), "--seed", str(args.seed), "--reliability", args.reliability]
    out = subprocess.run(child, check=True, capture_output=True, text=True)
    row = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"{row['images']} images, {row['points']} points, {row['observations']} image observations "
          f"({row['rays_min']}-{row['rays_max']} rays per point, mean {row['rays_mean']:.1f}), K1 K2 free, "
          f"free network, {row['n1']} reduced unknowns, reliability {args.reliability}")
    print(f"  adjustment {row['adjustment_s']:.1f} s ({row['iterations']} iterations), covariance of every point "
          f"and measures {row['covariance_s']:.1f} s, total {row['total_s']:.1f} s, peak RSS "
          f"{row['peak_rss_mib']:.0f} MiB (target < 4096 MiB); sigma0 {row['sigma0']:.4f}, "
          f"sigma_c {row['sigma_c']:.3e}")
    print(f"  {row['point_covariances']} point covariances; errors against the truth (Helmert fit): mean NEES "
          f"{row['mean_nees']:.3f} (3 expected)")


if __name__ == "__main__":
    main()
