"""Benchmark: the second method's special solution against the bundle, side by side.

The Skylab twin of ``studies/space/skylab.toml`` with 76, 300 and 1,000 points (28,
100, 300 of them control), control rounded to 500 m, a tracked orbit (100 m, 0.01°)
observed: kembla's bundle with the camera parameters as weighted observations
(``run_adjustment``, a priori covariance, no reliability), the one-iteration special
solution and the iterated one (``adjust.special_solution``: a dense combined
adjustment, M of 2 × image points squared). Three alternated runs each, the median
printed, BLAS on one thread.

    .venv/bin/python bench/bench_special_solution.py [--repeats 3]
"""

import argparse
import platform
import time
from dataclasses import replace

import numpy as np

from kembla.adjust.blas_threads import blas_threads
from kembla.adjust.datum import DatumSpec
from kembla.adjust.run import ReliabilityOptions, run_adjustment
from kembla.adjust.special_solution import special_solution
from kembla.experiments.space_schema import load_space_file
from kembla.experiments.space_study import control_in_frame, observed_start, space_spec, twin_network
from kembla.experiments.space_twin import (build_twin, map_coordinates, observe, rounded_control,
                                           tracked_exterior)
from kembla.shipped import shipped_path


def network(points: int, control: int):
    spec = replace(space_spec(load_space_file(shipped_path("studies", "space", "skylab.toml"))),
                   points=points, control=control)
    twin = build_twin(spec)
    rng = np.random.default_rng(5)
    cxyz, ccov = control_in_frame(twin, rounded_control(map_coordinates(twin, rng), 500.0, rng), 500.0)
    X0, R = tracked_exterior(twin, 100.0, 0.01, rng)
    exterior = (X0, np.broadcast_to(1e4 * np.eye(3), (2, 3, 3)).copy(), R, np.full((2, 3), np.radians(0.01)))
    return twin_network(twin, observe(twin, rng), cxyz, ccov, exterior)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"Skylab twin, second method; {platform.machine()}, {args.repeats} repeats, median, BLAS on one thread")
    print(f"  {'points':>6} {'equations':>9} {'bundle':>8} {'special, 1 it.':>14} {'iterated':>9} "
          f"{'its':>4} {'1 it. vs bundle [σ]':>19}")
    for points, control in ((76, 28), (300, 100), (1000, 300)):
        net = network(points, control)
        start = observed_start(net)
        t = {"bundle": [], "one": [], "iterated": []}
        with blas_threads(1):
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                res = run_adjustment(net, initial=start, datum=DatumSpec("control"), covariance="a_priori",
                                     reliability=ReliabilityOptions(test="none"))
                res.covariance.points()
                t["bundle"].append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                one = special_solution(net, start, iterations=1)
                t["one"].append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                it = special_solution(net, start, iterations=50)
                t["iterated"].append(time.perf_counter() - t0)
        sigma = np.sqrt(np.einsum("kaa->ka", one.point_cofactors))
        gap = (np.abs(one.xyz - res.solution.state.xyz[one.pass_points]) / sigma).max()
        print(f"  {points:>6} {4 * points:>9} {np.median(t['bundle']):7.3f}s {np.median(t['one']):13.3f}s "
              f"{np.median(t['iterated']):8.3f}s {it.iterations:>4} {gap:19.2g}")


if __name__ == "__main__":
    main()
