"""Benchmark: a simulated 50-image, 2,000-point self-calibrating network.

Times the adjustment (from perturbed approximations to convergence) and the full
covariance output (every point's 3x3 by total and limiting error propagation, the
interior/exterior covariance, Marshall's global measures with lambda_max, all tables),
and prints the figures. Target: under 1 s of wall time on a 2-core machine.

    .venv/bin/python bench/bench_adjust.py [--images 50] [--points 2000] [--repeat 3]
"""

import argparse
import os
import platform
import time

import numpy as np

from kembla.adjust.results_files import build_results
from kembla.adjust.run import ReliabilityOptions, run_adjustment
from kembla.adjust.simulate import convergent_network


def surface_network(rng, n_images, n_points):
    """Targets on five faces of a 1 m cube (not the bottom), each seen only by the
    stations it faces (incidence angle below 75°), targets with fewer than three rays
    dropped: as on a real object."""
    from dataclasses import replace
    from kembla.adjust.network import State
    from kembla.adjust.simulate import simulate_observations
    sim = convergent_network(rng, n_images=n_images, n_points=n_points, sigma_px=0.1,
                             perturb=1e-3, tilt_deg=25.0)
    face = rng.integers(0, 5, n_points)  # +x -x +y -y +z
    normal = np.zeros((n_points, 3))
    axis = np.array([0, 0, 1, 1, 2])[face]
    sign = np.array([1, -1, 1, -1, 1])[face]
    normal[np.arange(n_points), axis] = sign
    xyz = rng.uniform(-0.45, 0.45, (n_points, 3))
    xyz[np.arange(n_points), axis] = 0.5 * sign
    truth = State(sim.truth.io, sim.truth.R, sim.truth.X0, xyz)
    from kembla.adjust.simulate import visible_pairs
    cam = sim.net.cameras[0].camera
    img, pt = visible_pairs(cam, truth.R, truth.X0, xyz, margin_px=10)
    ray = truth.X0[img] - xyz[pt]
    cosine = (ray * normal[pt]).sum(axis=1) / np.linalg.norm(ray, axis=1)
    ok = cosine > np.cos(np.radians(75))
    rays = np.bincount(pt[ok], minlength=n_points)
    ok &= rays[pt] >= 3  # a target seen fewer than three times would not be kept in a survey
    keep = np.flatnonzero(rays >= 3)
    remap = np.full(n_points, -1)
    remap[keep] = np.arange(len(keep))
    img, pt = img[ok], remap[pt[ok]]
    xyz = xyz[keep]
    truth = State(sim.truth.io, sim.truth.R, sim.truth.X0, xyz)
    ok = np.ones(len(img), bool)
    template = replace(sim.net, point_ids=[f"{i + 1}" for i in range(len(keep))], obs_image=img[ok], obs_point=pt[ok], obs_uv=np.zeros((ok.sum(), 2)),
                       obs_cov_px=np.full(ok.sum(), 0.1))
    net, _ = simulate_observations(template, truth, [cam], 0.1, rng)
    initial = sim.initial.copy()
    initial.xyz = xyz + rng.normal(0, 1e-3, xyz.shape)
    return net, initial


RELIABILITY = "baarda"  # --no-reliability: "none"


def run(label, net, initial, repeat):
    print(f"{label}: {net.n_images} images, {net.n_points} points, {len(net.obs_point)} image "
          f"observations ({len(net.obs_point) / net.n_points:.1f} rays per point), 10 interior "
          f"parameters free, free network")
    best, totals = None, []
    for r in range(repeat):
        t0 = time.perf_counter()
        result = run_adjustment(net, initial=initial, reliability=ReliabilityOptions(test=RELIABILITY))
        build_results(result)
        t2 = time.perf_counter()
        sol, t1 = result.solution, t0 + result.timing_s["adjustment"]
        row = (t1 - t0, t2 - t1, t2 - t0, sol.iterations)
        best = row if best is None or row[2] < best[2] else best
        totals.append(row[2])
        print(f"  run {r + 1}: adjustment {row[0]:.3f} s ({row[3]} iterations), covariance and "
              f"measures {row[1]:.3f} s, total {row[2]:.3f} s")
    print(f"  best: total {best[2]:.3f} s, median {np.median(totals):.3f} s (target < 1 s); sigma0 = {sol.sigma0:.4f}, "
          f"redundancy {sol.redundancy}, unknowns {sol.n_unknowns}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=50)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-reliability", action="store_true", help="skip the redundancy numbers, w-tests and MDBs")
    args = ap.parse_args()
    global RELIABILITY
    RELIABILITY = "none" if args.no_reliability else "baarda"
    rng = np.random.default_rng(1)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numpy {np.__version__}")
    net, initial = surface_network(rng, args.images, args.points)
    run("targets on an object", net, initial, args.repeat)
    sim = convergent_network(rng, n_images=args.images, n_points=args.points, sigma_px=0.1,
                             perturb=1e-3, tilt_deg=25.0)
    run("worst case, every target in every image", sim.net, sim.initial, args.repeat)


if __name__ == "__main__":
    main()
