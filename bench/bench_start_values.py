"""Benchmark: start values (``adjust.initial_values.approximate_orientations``) of an
industrial network of 115 images of 8688 x 5792 px around 175 targets (about 20,000
image observations, every target seen in most images).

Two starts, as a project file gives them: approximate coordinates of every target
(2 mm errors, every image resected in one pass), and six control points (every image
resected from them, the other targets intersected). Each is timed with the images of
a pass resected together (``resect_images_together``, the default) and one by one
(``batched=False``, the former path, kept as the reference), in alternating paired
runs with one BLAS thread; the medians, their ratio and the largest difference of the
two paths' orientations are printed.

The resection holds BLAS to one thread (``adjust.blas_threads``); ``--threads 2`` lets
it use two, as it did before that hold: the one-by-one path then pays for thousands of
small LAPACK calls (least squares of 350 x 6 Jacobians, SVDs) that each wake a second
thread, the batched path for a few dozen batched ones.

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_start_values.py [--repeat 5]
    .venv/bin/python bench/bench_start_values.py --repeat 3 --threads 2
"""

import argparse
import os
import platform
import time

import numpy as np

from kembla.adjust.blas_threads import set_threads
from kembla.adjust.camera import Camera
from kembla.adjust.initial_values import approximate_orientations
from kembla.adjust.network import CameraSetup, Network, State
from kembla.adjust.simulate import look_at, simulate_observations, visible_pairs


def industrial_network(rng, n_images: int = 115, n_points: int = 175, sigma_px: float = 0.3):
    """Targets on and in a 2 x 1 x 1 m object, stations on three rings (20°, 40° and 60°
    above it, 4 to 5 m away) with rolls of 0°, 90°, 180° and 270°: (net, truth)."""
    cam = Camera(c=24.0, width_px=8688, height_px=5792, pixel_pitch_mm=(0.00414, 0.00414), xp=0.04, yp=-0.02,
                 K1=-1.5e-4, K2=2.0e-7, P1=1e-6, P2=-2e-6, id="industrial")
    xyz = rng.uniform(-0.5, 0.5, (n_points, 3)) * np.array([2.0, 1.0, 1.0])
    ring = np.arange(n_images) % 3
    az = rng.uniform(0.0, 2 * np.pi, n_images)
    tilt = np.radians(np.array([20.0, 40.0, 60.0])[ring])
    dist = rng.uniform(4.0, 5.0, n_images)
    X0 = dist[:, None] * np.stack([np.cos(az) * np.cos(tilt), np.sin(az) * np.cos(tilt), np.sin(tilt)], 1)
    R = np.stack([look_at(X0[j], rng.normal(0, 0.05, 3), kappa=np.radians(90.0 * (j % 4))) for j in range(n_images)])
    img, pt = visible_pairs(cam, R, X0, xyz, margin_px=20)
    keep = rng.random(len(img)) < 0.98  # a few targets missed in each image
    img, pt = img[keep], pt[keep]
    setup = CameraSetup.self_calibrating(cam, free=("c", "xp", "yp", "K1", "K2", "K3", "P1", "P2"))
    template = Network([setup], [f"{j + 1}" for j in range(n_images)], np.zeros(n_images, int),
                       [f"T{i + 1}" for i in range(n_points)], img, pt, np.zeros((len(img), 2)),
                       np.full(len(img), sigma_px))
    truth = State.from_network(template, R, X0, xyz)
    net, _ = simulate_observations(template, truth, [cam], sigma_px, rng)
    return net, truth


def time_start_values(net, known_xyz, known, io, batched):
    t0 = time.perf_counter()
    state = approximate_orientations(net, known_xyz, known, io, batched=batched)
    return time.perf_counter() - t0, state


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=115)
    ap.add_argument("--points", type=int, default=175)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None,
                    help="BLAS threads inside the resection (default: adjust.blas_threads' rule, one)")
    args = ap.parse_args()
    set_threads(args.threads)
    rng = np.random.default_rng(2024)
    net, truth = industrial_network(rng, args.images, args.points)
    io = net.block_prior()[0]
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, "
          f"BLAS threads in the resection: {args.threads or 'one (the rule)'}")
    print(f"network: {net.n_images} images, {net.n_points} points, {len(net.obs_image)} image observations")
    control = np.zeros(net.n_points, bool)
    control[np.argsort(np.linalg.norm(truth.xyz, axis=1))[-6:]] = True  # six targets far apart
    starts = {"approximate coordinates of every target": (truth.xyz + rng.normal(0, 0.002, truth.xyz.shape),
                                                          np.ones(net.n_points, bool)),
              "six control points": (truth.xyz, control)}
    for name, (known_xyz, known) in starts.items():
        times = {True: [], False: []}
        states = {}
        for _ in range(args.repeat):  # alternating, paired
            for batched in (True, False):
                dt, states[batched] = time_start_values(net, known_xyz, known, io, batched)
                times[batched].append(dt)
        new, old = np.median(times[True]), np.median(times[False])
        dX0 = np.abs(states[True].X0 - states[False].X0).max()
        dR = np.abs(states[True].R - states[False].R).max()
        err = np.abs(states[True].X0 - truth.X0).max()
        print(f"{name}:\n  one by one  {old:7.3f} s\n  together    {new:7.3f} s   ratio {old / new:5.1f}x"
              f"   (medians of {args.repeat})\n  largest difference of the two: X0 {dX0:.1e} m, R {dR:.1e}; "
              f"X0 from the truth {err:.1e} m")


if __name__ == "__main__":
    main()
