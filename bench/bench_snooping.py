"""Benchmark: data snooping on a simulated network shaped like an industrial one
(115 images, 150 points, nearly every point in every image: about 17,000 image
observations), 2 % of the observations displaced by 5-50 px in random directions.

Snoops it one observation per readjustment (``per_round="one"``) and several per
readjustment (``per_round="per_point"``, the default of ``adjust.snooping.snoop``),
side by side from the same approximations, and prints the time and the number of
readjustments of each, their ratio, the blunders found and whether the two rejected
sets are equal. Target: the fast snooping under 30 s on a 2-core machine.

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_snooping.py \
        [--images 115] [--points 150] [--fraction 0.02] [--seed 1] [--fast-only]
"""

import argparse
import os
import platform
import time
from dataclasses import replace

import numpy as np

from kembla.adjust.bundle import SolverOptions
from kembla.adjust.datum import DatumSpec
from kembla.adjust.simulate import convergent_network
from kembla.adjust.snooping import snoop


def with_blunders(net, rng, fraction, lo_px=5.0, hi_px=50.0):
    """``net`` with ``fraction`` of its observations displaced by ``lo_px``-``hi_px`` in
    random directions; (network, indices of the displaced observations)."""
    bad = rng.choice(len(net.obs_point), int(round(fraction * len(net.obs_point))), replace=False)
    size = rng.uniform(lo_px, hi_px, len(bad))
    ang = rng.uniform(0.0, 2 * np.pi, len(bad))
    uv = net.obs_uv.copy()
    uv[bad] += size[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return replace(net, obs_uv=uv), bad


def timed_snoop(net, initial, per_round, limit):
    """``adjust.snooping.snoop`` of the free network with Baarda's test at α0 = 0.001;
    (result, seconds)."""
    t0 = time.perf_counter()
    res = snoop(net, initial, DatumSpec("free"), SolverOptions(), max_rejections=limit, per_round=per_round)
    return res, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=115)
    ap.add_argument("--points", type=int, default=150)
    ap.add_argument("--fraction", type=float, default=0.02)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--fast-only", action="store_true", help="skip the one-at-a-time snooping")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    sim = convergent_network(rng, n_images=args.images, n_points=args.points)
    net, bad = with_blunders(sim.net, rng, args.fraction)
    limit = 2 * len(bad) + 50
    print(f"{platform.node()} ({os.cpu_count()} cores), OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '-')}")
    print(f"network: {net.n_images} images, {net.n_points} points, {len(net.obs_point)} observations, "
          f"{len(bad)} blunders of 5-50 px")
    key = lambda r: (r.image, r.point)   # noqa: E731
    injected = {(net.image_ids[net.obs_image[i]], net.point_ids[net.obs_point[i]]) for i in bad}
    runs = {}
    for how in (("per_point",) if args.fast_only else ("per_point", "one")):
        res, seconds = timed_snoop(net, sim.initial, how, limit)
        got = {key(r) for r in res.rejected}
        runs[how] = (res, seconds, got)
        print(f"per_round={how:9s}: {seconds:7.1f} s, {res.adjustments:4d} readjustments, "
              f"{len(got)} rejected, {len(got & injected)} of {len(injected)} blunders found, "
              f"stopped: {res.stopped}")
    if "one" in runs:
        (fast, t_fast, s_fast), (slow, t_slow, s_slow) = runs["per_point"], runs["one"]
        print(f"one-at-a-time / per_point: time {t_slow / t_fast:.1f}x, readjustments "
              f"{slow.adjustments / max(fast.adjustments, 1):.1f}x; rejected sets equal: {s_fast == s_slow}"
              + ("" if s_fast == s_slow else f" (only per_point: {sorted(s_fast - s_slow)}, "
                                             f"only one: {sorted(s_slow - s_fast)})"))
    print(f"target: per_point under 30 s: {'met' if runs['per_point'][1] < 30 else 'NOT met'}")


if __name__ == "__main__":
    main()
