"""Blunder injection on the real DBAT marks: repeated random injections of 20
blunders of 1-5 px into PhotoModeler's marks, snooped with the stochastic model of
examples/dbat-camcal/snooping.toml (weighted control, variance components by point and
image, Pope's test). Prints, per injection, the blunders found and the real marks
rejected, then the detection rate against the blunder's size in MDBs (the MDBs of the
clean solution) and the false-rejection rate against α0.

    .venv/bin/python bench/bench_dbat_blunders.py [--injections 20] [--first-seed 100]

About 8 s per injection on a 2-core machine.
"""

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from kembla.adjust.project_file import initial_state, load_project
from kembla.adjust.variance_components import snoop_with_components

PROJECT = Path(__file__).resolve().parents[1] / "examples" / "dbat-camcal" / "snooping.toml"


def inject(net, seed, n=20, lo=1.0, hi=5.0):
    """n blunders of lo-hi px in random directions (the injection of tests/test_blunders_dbat.py)."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(net.obs_point), n, replace=False)
    size = rng.uniform(lo, hi, n)
    ang = rng.uniform(0, 2 * np.pi, n)
    uv = net.obs_uv.copy()
    d = np.stack([size * np.cos(ang), size * np.sin(ang)], axis=1)
    uv[idx] += d
    return replace(net, obs_uv=uv), idx, d


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--injections", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=100)
    args = ap.parse_args()
    pr = load_project(PROJECT)
    vc, ro = pr.variance_components, pr.reliability
    net = pr.net

    def run(n):
        return snoop_with_components(n, initial_state(pr), pr.datum, pr.solver, vc["by"], ro["alpha"], ro["power"],
                                     ro["test"], ro["max_rejections"], ro["robust"], vc["min_redundancy"])
    t0 = time.perf_counter()
    clean, _ = run(net)
    cn = clean.solution.net
    mdb_clean = clean.reliability.mdb_mm / cn.pixel_pitch()[cn.obs_image]   # (m, 2) px
    clean_keys = zip(np.array(cn.image_ids)[cn.obs_image], np.array(cn.point_ids)[cn.obs_point])
    where = {k: i for i, k in enumerate(clean_keys)}
    keys = list(zip(np.array(net.image_ids)[net.obs_image], np.array(net.point_ids)[net.obs_point]))
    mdb = np.array([mdb_clean[where[k]] if k in where else [np.nan, np.nan] for k in keys])
    print(f"clean marks: {len(clean.rejected)} rejected ({time.perf_counter() - t0:.1f} s)")
    ks, found, real = [], [], []
    for seed in range(args.first_seed, args.first_seed + args.injections):
        t = time.perf_counter()
        bad, idx, d = inject(net, seed)
        res, comp = run(bad)
        got = {(r.image, r.point) for r in res.rejected}
        hit = np.array([keys[i] in got for i in idx])
        ks.append(np.max(np.abs(d) / mdb[idx], axis=1))
        found.append(hit)
        real.append(len(got - {keys[i] for i in idx}))
        print(f"seed {seed}: {hit.sum()} of {len(idx)} found, {real[-1]} real marks rejected, "
              f"{comp.outer_iterations} rounds, {time.perf_counter() - t:.1f} s", flush=True)
    ks, found = np.concatenate(ks), np.concatenate(found)
    print(f"\n{found.sum()} of {len(found)} blunders found")
    for lo, hi in [(0, 1), (1, 2), (2, 3), (3, np.inf)]:
        s = (ks >= lo) & (ks < hi)
        print(f"  {lo}-{hi} MDB: {s.sum()} blunders, {found[s].sum()} found")
    tests = 2 * len(net.obs_point) * args.injections
    print(f"real marks rejected: {sum(real)} in {tests} coordinate tests = {sum(real) / tests:.4%} "
          f"(alpha0 {ro['alpha']:.3%}), at most {max(real)} in one injection")


if __name__ == "__main__":
    main()
