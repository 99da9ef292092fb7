"""Benchmark: a simulated network with few rays per point, shaped like a real survey.

60 images of 5616 x 3744 px on a ring around an object, 26,000 points each seen in 3
or 4 neighbouring images (about 90,000 image observations), one camera with c, xp,
yp, K1 and K2 free, free network. Such a network makes the reduced normals' coupling
N̄ (camera unknowns x point coordinates, Marshall 1989 eq. 4.10) mostly zeros.

Times ``adjust.run.run_adjustment`` as ``kembla adjust`` calls it (Baarda's test, the
full covariance and the precision measures), split into the adjustment and the
covariance and measures (its own ``timing_s``), and the peak memory of each run as
the maximum resident set size of a fresh subprocess. Target: adjustment plus full
covariance under 3 s and 1 GiB.

    .venv/bin/python bench/bench_sparse_network.py [--points 26000] [--repeat 3] [--no-reliability]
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
from kembla.adjust.simulate import look_at, perturbed, simulate_observations


def few_rays_network(rng, n_images=60, n_points=26000, sigma_px=0.2, perturb=1e-3):
    """A ring of ``n_images`` convergent images (alternating heights and kappa 0/90°)
    around a volume of points; each point is seen by the 3 or 4 consecutive images
    nearest its azimuth. Returns the network and approximations (the truth perturbed)."""
    cam = Camera(c=24.0, width_px=5616, height_px=3744, pixel_pitch_mm=(0.0064, 0.0064),
                 xp=0.05, yp=-0.03, K1=-1.5e-4, K2=2.0e-7, id="full frame")
    az = np.linspace(0.0, 2 * np.pi, n_images, endpoint=False)
    height = np.where(np.arange(n_images) % 2 == 0, 0.8, -0.4)
    X0 = np.stack([3.0 * np.cos(az), 3.0 * np.sin(az), height], axis=1)
    R = np.stack([look_at(X0[j], np.zeros(3), kappa=np.radians(90.0 * (j % 2))) for j in range(n_images)])
    rays = rng.integers(3, 5, n_points)
    first = rng.integers(0, n_images, n_points)
    # the point's azimuth in the middle of its images, its radius and height in the volume
    theta = az[first] + (rays - 1) / 2 * (2 * np.pi / n_images) + rng.uniform(-0.03, 0.03, n_points)
    r = rng.uniform(0.2, 1.0, n_points)
    xyz = np.stack([r * np.cos(theta), r * np.sin(theta), rng.uniform(-0.5, 0.5, n_points)], axis=1)
    pt = np.repeat(np.arange(n_points), rays)
    offset = np.arange(len(pt)) - np.repeat(np.cumsum(rays) - rays, rays)
    img = (first[pt] + offset) % n_images
    order = np.lexsort((pt, img))
    img, pt = img[order], pt[order]
    setup = CameraSetup.self_calibrating(cam, free=("c", "xp", "yp", "K1", "K2"))
    template = Network([setup], [f"{j + 1}" for j in range(n_images)], np.zeros(n_images, int),
                       [f"{i + 1}" for i in range(n_points)], img, pt, np.zeros((len(img), 2)),
                       np.full(len(img), float(sigma_px)))
    truth = State.from_network(template, R, X0, xyz)
    net, _ = simulate_observations(template, truth, [cam], sigma_px, rng)
    initial = perturbed(truth, rng, perturb, 2.0)
    return net, initial


def one_run(n_points: int, seed: int, reliability: str) -> dict:
    """One adjustment with its covariance and measures; times and the peak RSS."""
    from kembla.adjust.run import ReliabilityOptions, run_adjustment
    net, initial = few_rays_network(np.random.default_rng(seed), n_points=n_points)
    t0 = time.perf_counter()
    result = run_adjustment(net, initial=initial, reliability=ReliabilityOptions(test=reliability))
    total = time.perf_counter() - t0
    sol = result.solution
    return {"images": net.n_images, "points": net.n_points, "observations": int(len(net.obs_point)),
            "adjustment_s": result.timing_s["adjustment"],
            "covariance_s": result.timing_s["covariance_and_measures"], "total_s": total,
            "iterations": sol.iterations, "sigma0": sol.sigma0, "n1": int(sol.ix.n1),
            "sigma_c": result.precision.global_measures["sigma_c"],
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=26000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-reliability", action="store_true", help="without Baarda's test (redundancy numbers, MDBs)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(one_run(args.points, args.seed, "none" if args.no_reliability else "baarda")))
        return
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numpy {np.__version__}, OMP/OPENBLAS threads {os.environ.get('OPENBLAS_NUM_THREADS', 'default')}")
    rows = []
    for r in range(args.repeat):  # every run in a fresh process: its own peak memory
        child = [sys.executable, __file__, "--child", "--points", str(args.points), "--seed", str(args.seed)]
        child += ["--no-reliability"] * args.no_reliability
        out = subprocess.run(child, check=True, capture_output=True, text=True)
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        if r == 0:
            print(f"{row['images']} images, {row['points']} points, {row['observations']} image observations "
                  f"({row['observations'] / row['points']:.2f} rays per point), c xp yp K1 K2 free, free network, "
                  f"{row['n1']} reduced unknowns")
        print(f"  run {r + 1}: adjustment {row['adjustment_s']:.2f} s ({row['iterations']} iterations), covariance "
              f"and measures {row['covariance_s']:.2f} s, total {row['total_s']:.2f} s, peak RSS "
              f"{row['peak_rss_mib']:.0f} MiB; sigma0 {row['sigma0']:.4f}, sigma_c {row['sigma_c']:.3e}")
    med = {k: float(np.median([row[k] for row in rows]))
           for k in ("adjustment_s", "covariance_s", "total_s", "peak_rss_mib")}
    print(f"  median: adjustment {med['adjustment_s']:.2f} s, covariance and measures {med['covariance_s']:.2f} s, "
          f"total {med['total_s']:.2f} s (target < 3 s), peak RSS {med['peak_rss_mib']:.0f} MiB (target < 1024 MiB)")


if __name__ == "__main__":
    main()
