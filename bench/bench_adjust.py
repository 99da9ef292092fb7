"""Benchmark: a simulated 50-image, 2,000-point self-calibrating network.

Times the adjustment (from perturbed approximations to convergence) and the full
covariance output (every point's 3x3 by total and limiting error propagation, the
interior/exterior covariance, Marshall's global measures with lambda_max, all tables),
and prints the figures. Target: under 1 s of wall time on a 2-core machine.

It then compares, on the object network (about 41,000 image observations with the
defaults), the step control that judges trial steps by their residuals alone with the
former one that linearised every trial point: linearisations and residual-only
evaluations per solve, and the solve times side by side (paired runs, medians), from
good approximations and from poor ones (errors of 0.3 of the object's size, where
Marquardt's damping rejects steps). ``--threads 1,2`` times the adjustment with
each number of BLAS threads side by side for networks of 25 to 150 images, the
measurements behind the rule of ``adjust.blas_threads``.

    .venv/bin/python bench/bench_adjust.py [--images 50] [--points 2000] [--repeat 3]
    .venv/bin/python bench/bench_adjust.py --only-trial-steps
    .venv/bin/python bench/bench_adjust.py --only-threads --threads 1,2
"""

import argparse
import os
import platform
import time

from dataclasses import replace

import numpy as np

from kembla.adjust.blas_threads import set_threads
from kembla.adjust.bundle import SolverOptions, solve_bundle
from kembla.adjust.results_files import build_results
from kembla.adjust.run import ReliabilityOptions, run_adjustment
from kembla.adjust.simulate import convergent_network


def surface_network(rng, n_images, n_points, perturb=1e-3):
    """Targets on five faces of a 1 m cube (not the bottom), each seen only by the
    stations it faces (incidence angle below 75°), targets with fewer than three rays
    dropped: as on a real object. ``perturb``: the errors of the approximations
    (relative, ``adjust.simulate.perturbed``; the points' in metres)."""
    from kembla.adjust.network import State
    from kembla.adjust.simulate import simulate_observations
    sim = convergent_network(rng, n_images=n_images, n_points=n_points, sigma_px=0.1,
                             perturb=perturb, tilt_deg=25.0)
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
    initial.xyz = xyz + rng.normal(0, perturb, xyz.shape)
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


def compare_trial_steps(label, net, initial, repeat, options):
    """Solve with the residual-only trial steps and with the former linearised ones,
    alternating, and print the work of each and the paired ratio of their times."""
    ways = {"residuals at trial steps": options,
            "linearised trial steps": replace(options, _linearise_trials=True)}
    times, solved = {name: [] for name in ways}, {}
    for r in range(repeat):
        for name in list(ways)[::(-1) ** r]:  # alternating which goes first
            opts = ways[name]
            t0 = time.perf_counter()
            solved[name] = solve_bundle(net, initial, options=opts)
            times[name].append(time.perf_counter() - t0)
    sol = solved[next(iter(ways))]
    print(f"{label}: {len(net.obs_point)} image observations, {sol.iterations} iterations"
          f"{'' if sol.converged else ' (not converged)'}")
    for name in ways:
        ev = solved[name].evaluations
        print(f"  {name}: {ev['linearisations']} linearisations, {ev['residual_evaluations']} residual-only "
              f"evaluations; solve median {np.median(times[name]):.3f} s")
    new, old = (np.array(t) for t in times.values())
    print(f"  time linearised / residuals: {np.median(old / new):.2f} (median of {repeat} paired ratios; "
          f"above 1: the residual-only trial steps are faster)")


def compare_threads(counts, repeat, images=(25, 50, 100, 150)):
    """The adjustment (solve and cofactors) with each number of BLAS threads, side by
    side, for networks of several sizes; the size that matters is the reduced normals'."""
    for n_images in images:
        net, initial = surface_network(np.random.default_rng(2), n_images, 2000)
        times = {n: [] for n in counts}
        for r in range(repeat):
            for n in counts[::(-1) ** r]:  # alternating which goes first
                set_threads(n)
                t0 = time.perf_counter()
                sol = solve_bundle(net, initial)
                sol.cofactors
                times[n].append(time.perf_counter() - t0)
        set_threads(None)
        base = np.array(times[counts[0]])
        print(f"  {n_images} images, {len(net.obs_point)} observations, reduced normals {sol.ix.n1}: "
              + ", ".join(f"{n} thread(s) {np.median(times[n]):.3f} s" for n in counts) + "; "
              + ", ".join(f"{n}/{counts[0]} {np.median(np.array(times[n]) / base):.2f}" for n in counts[1:]))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=50)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-reliability", action="store_true", help="skip the redundancy numbers, w-tests and MDBs")
    ap.add_argument("--only-trial-steps", action="store_true", help="only the comparison of the step controls")
    ap.add_argument("--only-threads", action="store_true", help="only the comparison of BLAS threads")
    ap.add_argument("--threads", default="", metavar="N,M", help="compare these numbers of BLAS threads")
    ap.add_argument("--thread-images", default="25,50,100,150", metavar="N,M",
                    help="the networks' numbers of images for --threads")
    args = ap.parse_args()
    global RELIABILITY
    RELIABILITY = "none" if args.no_reliability else "baarda"
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numpy {np.__version__}")
    if not (args.only_trial_steps or args.only_threads):
        rng = np.random.default_rng(1)
        net, initial = surface_network(rng, args.images, args.points)
        run("targets on an object", net, initial, args.repeat)
        sim = convergent_network(rng, n_images=args.images, n_points=args.points, sigma_px=0.1,
                                 perturb=1e-3, tilt_deg=25.0)
        run("worst case, every target in every image", sim.net, sim.initial, args.repeat)
    if not args.only_threads:
        net, initial = surface_network(np.random.default_rng(1), args.images, args.points)
        compare_trial_steps("trial steps, good approximations", net, initial, args.repeat, SolverOptions())
        net, initial = surface_network(np.random.default_rng(1), args.images, args.points, perturb=0.3)
        compare_trial_steps("trial steps, poor approximations", net, initial, max(1, args.repeat // 3),
                            SolverOptions(max_iterations=80))
    if args.threads:
        counts = [int(n) for n in args.threads.split(",")]
        print(f"BLAS threads {counts} (adjust.blas_threads.SIZE_FOR_MORE_THREADS from these):")
        compare_threads(counts, args.repeat, [int(n) for n in args.thread_images.split(",")])


if __name__ == "__main__":
    main()
