"""Benchmark: every aerial triangulation method on the Calgary twin, side by side.

The twin of ``studies/aerial/calgary.toml`` (151 photographs, 714 points, 2,502 image
points), photographed once, adjusted under the configuration with four bands of vertical
control by each method, three times in turn (the median is printed), BLAS on one thread.
The formation of the stereo models (relative orientation of all 142 pairs at once) is
timed on its own; the methods on models include it.

    .venv/bin/python bench/bench_aerial_methods.py [--repeats 3]
"""

import argparse
import platform
import time

import numpy as np

from kembla.adjust.aerial.network_models import network_models
from kembla.adjust.blas_threads import blas_threads
from kembla.experiments.block_schema import load_block_file
from kembla.experiments.block_study import block_spec, configuration, self_calibration, twin_network, twin_strips
from kembla.experiments.block_twin import build_twin, observe, refined
from kembla.experiments.triangulation import METHODS, run_methods
from kembla.shipped import shipped_path


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    f = load_block_file(shipped_path("studies", "aerial", "calgary.toml"))
    spec = block_spec(f)
    twin = build_twin(spec)
    obs = refined(twin, observe(twin, np.random.default_rng(1)), True, True)
    net, strips = twin_network(twin, obs), twin_strips(twin)
    conf = configuration(twin, f.configuration[1], np.random.default_rng(2))
    times = {m: [] for m in ("model formation",) + METHODS}
    with blas_threads(1):
        for _ in range(args.repeats):   # alternated, so drift hits every method alike
            t0 = time.perf_counter()
            network_models(net, strips)
            times["model formation"].append(time.perf_counter() - t0)
            for m in METHODS:
                t0 = time.perf_counter()
                run_methods(net, strips, conf.control, (m,), self_calibration(f, spec))
                times[m].append(time.perf_counter() - t0)
    print(f"Calgary twin: {net.n_images} photographs, {net.n_points} points, {len(net.obs_point)} image points; "
          f"{platform.machine()}, {args.repeats} repeats, median")
    for m, t in times.items():
        print(f"  {m:<26} {np.median(t):6.2f} s")


if __name__ == "__main__":
    main()
