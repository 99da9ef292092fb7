"""Monte Carlo over the noise of the photographs (``kembla study --draws N``,
docs/study.md).

Each draw renders the study's images again with its own sampler seed
(``render.photographs.render_seed``), so that the renderer's sampling noise is a random error
like any other and not the same in every draw (frozen, it showed as a significant mean
error at most points), and exposes them with its own seeded sensor noise and its own
fixed-pattern maps (PRNU, DSNU: fixed for one camera, random over cameras); then
measures, adjusts and compares with truth, exactly as the main run does
(``experiments.measure_adjust.measure_and_adjust``: the network in memory, no file
written). ``[study] redraw_render = false`` keeps the
study's one render for every draw (faster; the sampling noise is then frozen, and the
summary says so). What a draw keeps (its aligned point errors, predicted covariances and
NEES) is written to ``DIR/draws/draw-NNNN.npz`` as soon as it arrives, atomically, so an
interrupted run resumes with the draws still missing.

Draws run on Dask distributed: on an embedded ``LocalCluster`` (one single-threaded
worker process per core) by default, or on the cluster at ``--scheduler ADDRESS``. The
study context, the render plan and the radiance are scattered to the workers, so they
need the kembla package but no shared file system. When the study's images were
rendered and measured on a cluster (``--scheduler``, or ``--workers`` above 1), the
draws use its client (:func:`dask_client`, :func:`dask_map`: one task per item, few in
flight).

Summary, per coordinate and pooled over the points seen in every draw (Σᵢ / Σᵢ σ²ᵢ,
expected 1): the empirical variance of the aligned errors over the draws against the
mean predicted variance, the mean squared error against it, and the bias part (the
squared mean error less its sampling variance); the share of points whose mean error is significant at 5 % (N ēᵀ C̄⁻¹ ē
against χ²(3), C̄ the mean predicted covariance; expected 5 %); the verdict's false
alarms against its nominal rate; the NEES over all draws against χ²(3); and the
renderer's sampling noise as a share of the sensor's noise variance.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from contextlib import contextmanager, nullcontext
from itertools import islice
from pathlib import Path

import numpy as np

from .measure_adjust import measure_and_adjust


def _renderer(plan):
    """One Mitsuba scene per worker process and study (``render.photographs.worker_renderer``)."""
    from kembla.render.photographs import worker_renderer
    return worker_renderer(plan)


def draw_radiance(plan, radiance: dict, ctx, draw: int):
    """The images of draw ``draw`` rendered anew with its own sampler seed, and the
    sampling noise's variance as a share of the sensor's noise variance, over the
    rendered pixels (half the mean squared difference to the study's own render)."""
    from kembla.render.sensor_model import SensorModel
    from kembla.render.photographs import render_seed
    sensor = SensorModel.from_dict(plan.settings.sensor)
    to_e = sensor.quantum_efficiency * sensor.photons_per_radiance
    r = _renderer(plan)
    out, num, den = {}, 0.0, 0.0
    for j, image_id in enumerate(ctx.image_ids):  # a loop over images
        new = plan.render(r, j, render_seed(plan.settings.seed, j, draw))
        old = np.asarray(radiance[image_id])
        lit = (old > 0) | (new > 0)
        num += 0.5 * float((((new - old)[lit] * to_e) ** 2).sum())
        den += float((np.maximum(old[lit], 0) * to_e + sensor.read_noise_e ** 2).sum())
        out[image_id] = new
    return out, num / max(den, 1e-300)


def one_draw(ctx, radiance: dict, sensor, draw: int, plan, redraw: bool = True) -> dict:
    """Render (with ``redraw``), expose, measure, adjust and compare draw ``draw`` (runs
    on a worker)."""
    from dataclasses import replace
    from kembla.render.photographs import noise_seed
    render_noise = np.nan
    if redraw:
        radiance, render_noise = draw_radiance(plan, radiance, ctx, draw)
    camera = replace(sensor, pattern_seed=int(sensor.pattern_seed) * 7919 + 1 + int(draw))  # another camera's patterns
    images = {}
    for j, image_id in enumerate(ctx.image_ids):  # a loop over images
        rng = np.random.default_rng(noise_seed(ctx.seed, j, draw))
        images[image_id], _ = camera.expose(plan.on_sensor(j, radiance[image_id]), rng)
    res = measure_and_adjust(ctx, images, rng=np.random.default_rng([ctx.seed, 77, draw]))
    a, s = res.arrays, res.summary
    return {"draw": draw, "point_ids": a["point_ids"].astype(str), "errors": a["errors"], "cov": a["cov"],
            "nees": a["nees"], "sigma0": s["sigma0"], "mean_nees": s["mean_nees"], "coverage_95": s["coverage_95"],
            "io_z": np.array([s["io_z_scores"][k] for k in sorted(s["io_z_scores"])]),
            "io_names": np.array(sorted(s["io_z_scores"])), "verdict": s["verdict"],
            "nominal_false_alarm": s["verdict_nominal_false_alarm"], "render_noise_share": render_noise}


def _draw_task(shared, key, draw: int) -> dict:
    """One draw on a worker (:func:`dask_map`'s task)."""
    ctx, radiance, sensor, plan, redraw = shared
    return one_draw(ctx, radiance, sensor, draw, plan, redraw)


def study_key(ctx, radiance_files: dict, redraw: bool = True) -> str:
    """What a kept draw must match: the study file's bytes, the renders (their cache
    names are hashes of everything that made their pixels) and whether draws render
    anew."""
    import hashlib
    h = hashlib.sha256(Path(ctx.path).read_bytes())
    for i in ctx.image_ids:
        h.update(Path(radiance_files[i]).name.encode())
    h.update(b"redraw" if redraw else b"frozen")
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
    E, C = [], []
    for r in results:  # a loop over draws
        where = {p: k for k, p in enumerate(r["point_ids"].tolist())}
        k = np.array([where[p] for p in ids])
        E.append(r["errors"][k])
        C.append(r["cov"][k])
    E, C = np.array(E), np.array(C)                  # (draws, points, 3), (draws, points, 3, 3)
    n = len(results)
    pred = np.einsum("dkii->ki", C) / n              # mean predicted variance per point and coordinate
    emp = E.var(axis=0, ddof=1)
    mse = (E ** 2).mean(axis=0)
    mean = E.mean(axis=0)
    ratio = emp.sum(axis=0) / pred.sum(axis=0)
    # a point's mean error against its mean predicted covariance / n: χ²(3) without bias
    Cm = C.mean(axis=0)
    t2 = n * np.einsum("ka,kab,kb->k", mean, np.linalg.inv(Cm), mean)
    significant = t2 > stats.chi2.ppf(0.95, 3)
    nees_all = np.concatenate([r["nees"] for r in results])
    mean_nees = np.array([float(r["mean_nees"]) for r in results])
    ks = stats.kstest(nees_all, stats.chi2(3).cdf)
    consistent = sum(str(r["verdict"]).startswith("predicted") for r in results)
    nominal = float(np.mean([float(r["nominal_false_alarm"]) for r in results])) \
        if "nominal_false_alarm" in results[0] else None
    share = np.array([float(r.get("render_noise_share", np.nan)) for r in results])
    return {"draws": n, "points_in_every_draw": len(ids),
            "variance_ratio": dict(zip("xyz", ratio.tolist())),
            "mse_ratio": dict(zip("xyz", (mse.sum(axis=0) / pred.sum(axis=0)).tolist())),
            # the squared mean error less its own sampling variance (emp / n): the bias's share
            "bias_part": dict(zip("xyz", ((mean ** 2 - emp / n).sum(axis=0) / pred.sum(axis=0)).tolist())),
            "significant_mean_errors": {"points": int(significant.sum()), "of": len(ids),
                                        "share": float(significant.mean()), "expected_share": 0.05},
            "mean_nees_per_draw": mean_nees.tolist(),
            "mean_nees": float(mean_nees.mean()),
            "nees_fraction_in_95": float((nees_all <= stats.chi2.ppf(0.95, 3)).mean()),
            "nees_ks_statistic": float(ks.statistic),
            "sigma0_per_draw": [float(r["sigma0"]) for r in results],
            "consistent_draws": int(consistent),
            "false_alarm_rate": float(1 - consistent / n), "nominal_false_alarm_rate": nominal,
            "render_noise_share": None if np.isnan(share).all() else float(np.nanmedian(share)),
            "ratio_within_0.8_1.25": bool(np.all((ratio > 0.8) & (ratio < 1.25)))}


def check_scheduler(address: str, timeout_s: float = 5.0) -> None:
    """Refuse a Dask scheduler address that cannot be reached, before any work is done
    (Dask itself found out only after the study's own run, after a 30 s wait)."""
    import socket
    from urllib.parse import urlsplit
    from kembla.adjust.errors import InputError
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    if parts.scheme not in ("tcp", "tls"):  # other transports (inproc, ucx): Dask checks them itself
        return
    try:
        host, port = parts.hostname, parts.port or 8786
    except ValueError:
        raise InputError(f"--scheduler {address}: not an address (tcp://host:port)") from None
    if not host:
        raise InputError(f"--scheduler {address}: not an address (tcp://host:port)")
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        raise InputError(f"--scheduler {address}: cannot connect ({exc.strerror or exc})") from None


@contextmanager
def _sigint_for_this_process_only():
    """While the cluster starts, SIGINT is blocked in this thread and a Ctrl-C only
    noted: the threads it starts and the worker processes they spawn inherit the blocked
    signal (POSIX: a new thread, fork and exec keep the signal mask), so a Ctrl-C, which
    the terminal sends to every process of its group, reaches the main process only and
    no worker prints a KeyboardInterrupt traceback. A Ctrl-C during the start is raised
    when the start is over, so that the cluster is there to be shut down.

    Python's multiprocessing resource tracker, started with the first spawned process,
    unblocks SIGINT in the thread that starts it (``resource_tracker.ensure_running``):
    it is started here first."""
    if not hasattr(signal, "pthread_sigmask"):  # not POSIX
        yield
        return
    from multiprocessing import resource_tracker
    resource_tracker.ensure_running()
    noted = []
    main = threading.current_thread() is threading.main_thread()
    handler = signal.signal(signal.SIGINT, lambda *a: noted.append(1)) if main else None
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        if main:  # None: a handler set outside Python
            signal.signal(signal.SIGINT, signal.SIG_DFL if handler is None else handler)
    if noted:
        raise KeyboardInterrupt


def _connect(scheduler: str | None, n_workers: int):
    """A client of the cluster at ``scheduler``, or of a new local cluster of
    ``n_workers`` single-threaded worker processes; (client, cluster or None, where)."""
    import dask
    from distributed import Client, LocalCluster
    if scheduler:
        return Client(scheduler), None, scheduler
    # Dask's nannies give their workers MALLOC_TRIM_THRESHOLD_, which also fixes glibc's
    # mmap threshold: every large temporary array is then mapped and faulted in anew,
    # and the truth and the exposure of an image took half as long again. Not set here.
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
    try:
        return Client(cluster), cluster, f"a local cluster of {n_workers} worker(s)"
    except BaseException:
        cluster.close()
        raise


@contextmanager
def _logs_silenced(silence: bool = True, names=("distributed", "tornado", "asyncio")):
    """With ``silence``, no log record of these loggers (this process) inside the block."""
    loggers = [logging.getLogger(name) for name in names] if silence else []
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def _disconnect(client, cluster) -> None:
    if client is not None:
        client.close()
    if cluster is not None:
        cluster.close()


def wants_cluster(scheduler: str | None, workers: int | None) -> bool:
    """Whether a study's images are rendered and measured on Dask: with ``--scheduler``,
    or ``--workers N`` above 1. Without either, they are done in this process (no
    cluster start-up for a small run); the Monte Carlo draws use Dask whichever."""
    return bool(scheduler) or (workers is not None and workers > 1)


@contextmanager
def dask_client(scheduler: str | None, n_workers: int):
    """A client of the cluster at ``scheduler``, or of a new local cluster of
    ``n_workers`` single-threaded worker processes, shut down on leaving: (client,
    where). The cluster starts with SIGINT for this process only
    (:func:`_sigint_for_this_process_only`); after a Ctrl-C the notes on workers stopped
    mid-task are silenced."""
    client = cluster = None
    interrupted = False
    try:
        with _sigint_for_this_process_only():
            client, cluster, where = _connect(scheduler, n_workers)
        yield client, where
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        with _logs_silenced(interrupted):  # notes on workers stopped mid-task are expected then
            _disconnect(client, cluster)


def dask_map(client, fn, shared, items, limit: int | None = None):
    """``fn(shared, key, item)`` on the cluster for every ``(key, item)`` of ``items``
    (a dict, or an iterable of pairs, read only as tasks are submitted); yields ``(key,
    result)`` in the order they finish. ``shared`` is scattered to every worker once; an
    array item is scattered when its task is submitted, and at most ``limit`` tasks
    (default four per worker thread) are in flight, so that neither the cluster nor this
    process holds every item and every result at once. A result is released on the
    cluster as soon as it is here. Tasks are not pure: each runs once per call, nothing
    is taken from an earlier call's results."""
    from distributed import as_completed
    pending = iter(items.items() if isinstance(items, dict) else items)
    limit = limit or 4 * max(1, sum(client.nthreads().values()))
    shared_f = None
    key_of = {}

    def submit(key, item):
        big = isinstance(item, np.ndarray) and item.nbytes >= 100_000   # not inside the task's message
        fut = client.submit(fn, shared_f, key, client.scatter(item, hash=False) if big else item, pure=False)
        key_of[fut.key] = key
        return fut

    first = list(islice(pending, limit))
    if not first:
        return
    shared_f = client.scatter(shared, broadcast=True, hash=False)
    running = as_completed([submit(k, v) for k, v in first])
    del first
    for fut in running:  # a loop over finished tasks
        result = fut.result()
        key = key_of.pop(fut.key)
        fut.release()
        for k, v in islice(pending, 1):
            running.add(submit(k, v))
        yield key, result


def run_draws(ctx, radiance_files: dict, folder: Path, n: int, scheduler: str | None = None,
              workers: int | None = None, progress=lambda *a: None, say=lambda *a: None, result=None,
              cluster: tuple | None = None) -> dict:
    """Run the draws still missing in ``folder``; returns the summary and the results
    (``say``: progress and notes; ``result``: the summary line, default ``say``;
    ``cluster``: the (client, where) of :func:`dask_client` that the study's images ran
    on, for the draws too, instead of a cluster of their own)."""
    from kembla.render.sensor_model import SensorModel
    from kembla.render.photographs import RenderPlan, load_settings
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path_of = {k: folder / f"draw-{k:04d}.npz" for k in range(n)}
    redraw = bool(ctx.options.get("redraw_render", True))
    key = study_key(ctx, radiance_files, redraw)
    todo = [k for k in range(n) if not _kept(path_of[k], key)]
    if len(todo) < n:
        say(f"  Monte Carlo: {n - len(todo)} of {n} draws kept from an earlier run")
    sensor = SensorModel.from_dict(load_settings(Path(ctx.path)).sensor)
    if todo:
        with (nullcontext(cluster) if cluster is not None else
              dask_client(scheduler, workers or max(1, min(os.cpu_count() or 1, len(todo))))) as (client, where):
            say(f"  Monte Carlo: {len(todo)} draws on {where}")
            radiance = {i: np.load(radiance_files[i]) for i in ctx.image_ids}
            shared = (ctx, radiance, sensor, RenderPlan.from_study(ctx.path), redraw)
            done = 0
            for _, r in dask_map(client, _draw_task, shared, {k: k for k in todo}):
                r["study_key"] = np.array(key)
                _save(path_of[int(r["draw"])], r)
                done += 1
                progress(done, len(todo), f"draw {int(r['draw'])}", f"mean NEES {float(r['mean_nees']):.2f}")
    results = [_load(path_of[k]) for k in range(n)]
    s = summarise(results)
    s["render_redrawn"] = redraw
    (result or say)("  Monte Carlo: empirical / predicted variance x/y/z = "
        + "/".join(f"{s['variance_ratio'][a]:.3f}" for a in "xyz") + f", mean NEES {s['mean_nees']:.2f}, "
        f"{s['significant_mean_errors']['points']} of {s['significant_mean_errors']['of']} points with a significant "
        f"mean error (5 % expected), false alarms {100 * s['false_alarm_rate']:.0f} % (nominal "
        f"{100 * (s['nominal_false_alarm_rate'] or 0):.0f} %)")
    return {"summary": s, "results": results}
