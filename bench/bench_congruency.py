"""Benchmark: the two-epoch comparison (``adjust.congruency``) against the network size.

Two epochs of a simulated convergent network (8 images, self-calibration, 0.1 px) with
50, 200 and 400 points, adjusted as free networks; three points of epoch 2 moved by
10 σ. Timed side by side in one run, BLAS on one thread, median of the repeats: the
epochs' joint cofactors (``epoch_from_result``), the global test (``congruency_test``),
the localisation (``localise``, one pseudo-inverse per step) and, for scale, one dense
pseudo-inverse of Q_dd (what a localisation without the partition formula would pay per
candidate and step).

    .venv/bin/python bench/bench_congruency.py [--repeats 3] [--sizes 50 200 400]
"""

import argparse
import platform
import time
import numpy as np

from kembla.adjust.blas_threads import blas_threads
from kembla.adjust.congruency import congruency_test, epoch_from_result, localise, pseudo_inverse
from kembla.adjust.datum import DatumSpec
from kembla.adjust.run import run_adjustment
from kembla.adjust.simulate import convergent_network, simulate_observations


def epochs(n_points: int, rng):
    """(epoch 1, epoch 2, moved ids, seconds for the cofactors of both)."""
    sim = convergent_network(rng, n_images=8, n_points=n_points, sigma_px=0.1)
    cams = [sim.net.cameras[0].camera]

    def epoch(displacement):
        truth = sim.truth.copy()
        truth.xyz = truth.xyz + displacement
        net = simulate_observations(sim.net, truth, cams, 0.1, rng)[0]
        res = run_adjustment(net, initial=sim.initial, datum=DatumSpec("free"), reliability=None,
                             covariance="a_priori")
        t0 = time.perf_counter()
        e = epoch_from_result(res)
        return e, time.perf_counter() - t0

    e1, t1 = epoch(np.zeros_like(sim.truth.xyz))
    moved = rng.choice(n_points, 3, replace=False)
    d = np.zeros_like(sim.truth.xyz)
    for j in moved:
        sigma = np.sqrt(2 * np.trace(e1.Q[3 * j:3 * j + 3, 3 * j:3 * j + 3]) / 3)
        d[j] = 10 * sigma * rng.normal(size=3) / np.sqrt(3)
    e2, t2 = epoch(d)
    return e1, e2, sorted(sim.net.point_ids[j] for j in moved), t1 + t2


def _median(f, repeats):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sizes", type=int, nargs="+", default=[50, 200, 400])
    args = ap.parse_args()
    print(f"two-epoch comparison; {platform.machine()}, {args.repeats} repeats, median, BLAS on one thread")
    print(f"  {'points':>6} {'cofactors':>10} {'global test':>12} {'localise':>9} {'steps':>5} "
          f"{'found':>6} {'one pinv(Q_dd)':>15}")
    rng = np.random.default_rng(4)
    with blas_threads(1):
        for n in args.sizes:
            e1, e2, moved, t_cof = epochs(n, rng)
            t_test, _ = _median(lambda: congruency_test(e1, e2, scale=True), args.repeats)
            t_loc, loc = _median(lambda: localise(e1, e2, scale=True), args.repeats)
            Q = e1.Q + e2.Q
            t_pinv, _ = _median(lambda: pseudo_inverse(Q), args.repeats)
            found = "yes" if sorted(loc.moved) == moved else "no"
            print(f"  {n:>6} {t_cof:9.3f}s {t_test:11.3f}s {t_loc:8.3f}s {len(loc.steps):>5} {found:>6} "
                  f"{t_pinv:14.3f}s")


if __name__ == "__main__":
    main()
