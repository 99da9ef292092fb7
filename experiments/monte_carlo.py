"""Monte Carlo over sensor noise (``kembla study --draws N``, docs/study.md).

The study is rendered once; each draw exposes the same noiseless radiance with its own
seeded sensor noise (``render.study.noise_seed``), measures, adjusts and compares with
truth, exactly as the main run does (``experiments.study.measure_and_adjust``). What a
draw keeps (its aligned point errors, predicted covariances and NEES) is written to
``DIR/draws/draw-NNNN.npz`` as soon as it arrives, atomically, so an interrupted run
resumes with the draws still missing.

Draws run on Dask distributed: on an embedded ``LocalCluster`` (one single-threaded
worker process per core) by default, or on the cluster at ``--scheduler ADDRESS``. The
study context and the radiance are scattered to the workers, so they need the kembla
package but no shared file system.

Summary: per coordinate, the ratio of the empirical variance of the aligned errors over
the draws to the mean predicted variance (pooled over the points seen in every draw,
Σᵢ s²ᵢ / Σᵢ σ²ᵢ; expected 1), the mean NEES per draw and its distribution against
χ²(3).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def one_draw(ctx, radiance: dict, sensor, draw: int) -> dict:
    """Expose, measure, adjust and compare draw ``draw`` (runs on a worker)."""
    from render.study import noise_seed
    from .study import measure_and_adjust
    images = {}
    for j, image_id in enumerate(ctx.image_ids):  # a loop over images
        rng = np.random.default_rng(noise_seed(ctx.seed, j, draw))
        images[image_id], _ = sensor.expose(np.asarray(radiance[image_id], dtype=np.float64), rng)
    res = measure_and_adjust(ctx, images, rng=np.random.default_rng([ctx.seed, 77, draw]))
    a, s = res.arrays, res.summary
    return {"draw": draw, "point_ids": a["point_ids"].astype(str), "errors": a["errors"], "cov": a["cov"],
            "nees": a["nees"], "sigma0": s["sigma0"], "mean_nees": s["mean_nees"], "coverage_95": s["coverage_95"],
            "io_z": np.array([s["io_z_scores"][k] for k in sorted(s["io_z_scores"])]),
            "io_names": np.array(sorted(s["io_z_scores"])), "verdict": s["verdict"]}


def study_key(ctx, radiance_files: dict) -> str:
    """What a kept draw must match: the study file's bytes and the renders (their cache
    names are hashes of everything that made their pixels)."""
    import hashlib
    h = hashlib.sha256(Path(ctx.path).read_bytes())
    for i in ctx.image_ids:
        h.update(Path(radiance_files[i]).name.encode())
    return h.hexdigest()[:24]


def _kept(path: Path, key: str) -> bool:
    if not path.exists():
        return False
    try:
        with np.load(path, allow_pickle=False) as z:
            return "study_key" in z.files and str(z["study_key"]) == key
    except (OSError, ValueError):
        return False  # a damaged file is drawn again


def _save(path: Path, result: dict):
    tmp = path.with_name(f".{path.stem}.tmp.npz")
    with open(tmp, "wb") as fh:
        np.savez(fh, **result)
    os.replace(tmp, path)


def _load(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def summarise(results: list) -> dict:
    """Empirical against predicted covariance over the draws (module docstring)."""
    from scipy import stats
    common = set(results[0]["point_ids"].tolist())
    for r in results[1:]:
        common &= set(r["point_ids"].tolist())
    ids = sorted(common)
    E, V = [], []
    for r in results:  # a loop over draws
        where = {p: k for k, p in enumerate(r["point_ids"].tolist())}
        k = np.array([where[p] for p in ids])
        E.append(r["errors"][k])
        V.append(np.einsum("kii->ki", r["cov"][k]))
    E, V = np.array(E), np.array(V)                  # (draws, points, 3)
    emp = E.var(axis=0, ddof=1)                      # per point and coordinate
    pred = V.mean(axis=0)
    ratio = emp.sum(axis=0) / pred.sum(axis=0)
    n = len(results)
    # the ratio's sampling spread: each point's variance has (n - 1) degrees of freedom
    nees_all = np.concatenate([r["nees"] for r in results])
    mean_nees = np.array([float(r["mean_nees"]) for r in results])
    ks = stats.kstest(nees_all, stats.chi2(3).cdf)
    return {"draws": n, "points_in_every_draw": len(ids),
            "variance_ratio": dict(zip("xyz", ratio.tolist())),
            "mean_nees_per_draw": mean_nees.tolist(),
            "mean_nees": float(mean_nees.mean()),
            "nees_fraction_in_95": float((nees_all <= stats.chi2.ppf(0.95, 3)).mean()),
            "nees_ks_statistic": float(ks.statistic),
            "sigma0_per_draw": [float(r["sigma0"]) for r in results],
            "consistent_draws": int(sum(str(r["verdict"]).startswith("predicted") for r in results)),
            "ratio_within_0.8_1.25": bool(np.all((ratio > 0.8) & (ratio < 1.25)))}


def run_draws(ctx, radiance_files: dict, folder: Path, n: int, scheduler: str | None = None,
              workers: int | None = None, progress=lambda *a: None, say=lambda *a: None) -> dict:
    """Run the draws still missing in ``folder``; returns the summary and the results."""
    from render.sensor_model import SensorModel
    from render.study import load_settings
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path_of = {k: folder / f"draw-{k:04d}.npz" for k in range(n)}
    key = study_key(ctx, radiance_files)
    todo = [k for k in range(n) if not _kept(path_of[k], key)]
    if len(todo) < n:
        say(f"  Monte Carlo: {n - len(todo)} of {n} draws kept from an earlier run")
    sensor = SensorModel.from_dict(load_settings(Path(ctx.path)).sensor)
    if todo:
        from distributed import Client, LocalCluster, as_completed
        cluster = None
        if scheduler:
            client = Client(scheduler)
            where = scheduler
        else:
            nw = workers or max(1, min(os.cpu_count() or 1, len(todo)))
            cluster = LocalCluster(n_workers=nw, threads_per_worker=1, processes=True, dashboard_address=None,
                                   silence_logs=40)
            client = Client(cluster)
            where = f"a local cluster of {nw} worker(s)"
        say(f"  Monte Carlo: {len(todo)} draws on {where}")
        try:
            radiance = {i: np.load(radiance_files[i]) for i in ctx.image_ids}
            ctx_f = client.scatter(ctx, broadcast=True)
            rad_f = client.scatter(radiance, broadcast=True)
            futures = [client.submit(one_draw, ctx_f, rad_f, sensor, k, pure=False, key=f"kembla-draw-{k}")
                       for k in todo]
            done = 0
            for fut in as_completed(futures):
                r = fut.result()
                r["study_key"] = np.array(key)
                _save(path_of[int(r["draw"])], r)
                done += 1
                progress(done, len(todo), f"draw {int(r['draw'])}", f"mean NEES {float(r['mean_nees']):.2f}")
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    results = [_load(path_of[k]) for k in range(n)]
    s = summarise(results)
    say("  Monte Carlo: empirical / predicted variance x/y/z = "
        + "/".join(f"{s['variance_ratio'][a]:.3f}" for a in "xyz") + f", mean NEES {s['mean_nees']:.2f}")
    return {"summary": s, "results": results}
