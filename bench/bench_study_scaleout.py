"""Benchmark: a study's images rendered and measured in this process, and as Dask
tasks on a local cluster (docs/study.md: scale-out).

The demo study (``studies/cube-ring.toml``: 2 Mpx camera, retro targets in crop
windows) with ``--images`` stations on its ring, at ``--spp`` samples per pixel,
optionally in full frames. Each way renders into a new folder (nothing cached) and then
measures the same images: ``render.photographs.render_study`` and
``experiments.measure_adjust.measure_images``, without and with the study's Dask maps
(``experiments.monte_carlo.dask_map``) on ``--workers`` single-threaded worker processes.
The cluster's start is timed on its own; the workers' first task includes their
Mitsuba scene set-up, as the in-process render includes its own. Checks that both ways
give the same renders and the same measurements, and prints the times.

    .venv/bin/python bench/bench_study_scaleout.py [--images 16] [--spp 64] [--full-frame] [--workers 2]
"""

import argparse
import os
import platform
import re
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def study_file(folder: Path, images: int, spp: int, full_frame: bool) -> Path:
    text = (ROOT / "studies" / "cube-ring.toml").read_text()
    text = re.sub(r"(\[\[ring\]\]\s*\nn = )\d+", rf"\g<1>{images}", text, count=1)
    text = re.sub(r"(?m)^spp = \d+", f"spp = {spp}", text, count=1)
    if full_frame:
        text = re.sub(r"(?m)^crop = true", "crop = false", text, count=1)
    path = folder / "scaleout.toml"
    path.write_text(text)
    return path


def run(study: Path, out: Path, client=None):
    """(render s, measure s, observation rows) of one way."""
    from kembla.experiments.measure_adjust import measure_images
    from kembla.experiments.monte_carlo import dask_map
    from kembla.experiments.study import load_images
    from kembla.experiments.study_file import build_context
    from kembla.render.photographs import render_study
    task_map = None if client is None else partial(dask_map, client)
    t0 = time.perf_counter()
    render_study(study, out, task_map=task_map)
    t1 = time.perf_counter()
    ctx = build_context(study, out)
    images = load_images(out / "images", ctx)
    t2 = time.perf_counter()
    rows = measure_images(ctx, images, task_map=task_map)[0]
    return t1 - t0, time.perf_counter() - t2, rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, default=16)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--full-frame", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from kembla.experiments.monte_carlo import _connect, _disconnect
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; {args.images} images, "
          f"{args.spp} spp, {'full frames' if args.full_frame else 'crop windows'}")
    with tempfile.TemporaryDirectory(prefix="kembla-scaleout-") as tmp:
        tmp = Path(tmp)
        study = study_file(tmp, args.images, args.spp, args.full_frame)
        run(study, tmp / "warm-up")   # Dr.Jit's kernel cache on disk, for both ways
        seq = run(study, tmp / "here")
        t0 = time.perf_counter()
        client, cluster, _ = _connect(None, args.workers)   # the study's own local cluster
        start = time.perf_counter() - t0
        try:
            par = run(study, tmp / "cluster", client)
        finally:
            _disconnect(client, cluster)
        same_renders = all((tmp / "here" / "cache" / p.name).read_bytes() == p.read_bytes()
                           for p in (tmp / "cluster" / "cache").glob("*.npy"))
        same_rows = all(a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
                        for a, b in zip(seq[2], par[2])) and len(seq[2]) == len(par[2])
    print(f"in this process:         render {seq[0]:6.2f} s, measure {seq[1]:6.2f} s")
    print(f"{args.workers} local workers:       render {par[0]:6.2f} s, measure {par[1]:6.2f} s "
          f"(cluster start {start:.2f} s, not included)")
    print(f"speed-up: render {seq[0] / par[0]:.2f}x, measure {seq[1] / par[1]:.2f}x; "
          f"same renders: {same_renders}, same measurements: {same_rows}")


if __name__ == "__main__":
    main()
