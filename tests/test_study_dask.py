"""A study's images rendered and measured as Dask tasks (docs/study.md: scale-out).

On a local cluster of two worker processes, reached by its address as a remote
scheduler would be, the small rendered study ``studies/cube-render.toml`` gives the
sequential run's results: the same observations.csv byte for byte, the same
summary.json but for its timings, the same Monte Carlo draws, the same renders and
photographs; one client serves the render, the measurement and the draws. A rerun after
some renders were removed renders only those (the tasks the scheduler ran are counted),
and a render stopped part way keeps the images it finished."""

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "cube-render.toml"   # 8 images of 256 x 192 px in crop windows
DRAWS = 2


def needs_fast_renderer():
    pytest.importorskip("mitsuba")
    pytest.importorskip("distributed")
    from kembla.render.variant import choose_variant
    if choose_variant().startswith("scalar"):
        pytest.skip("Mitsuba's scalar variant only: too slow for this test")


@pytest.fixture(scope="module")
def cluster():
    needs_fast_renderer()
    from distributed import Client, LocalCluster
    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                     silence_logs=logging.ERROR)
    client = Client(c)   # the test's own client: it watches the tasks that the study's client runs
    yield c, client
    client.close()
    c.close()


def _run(out, progress=None, **kw):
    from kembla.experiments.study import run_study
    lines = []
    s = run_study(STUDY, out, progress=lambda *a: lines.append(a), report=False, **kw)
    return s, lines


def _tasks(stream, name: str) -> int:
    """How many tasks of function ``name`` the scheduler ran (a task's key starts with it)."""
    return sum(str(t["key"]).startswith(name) for t in stream)


def _without_timings(path: Path) -> dict:
    s = json.loads(path.read_text())
    s.pop("timing_s")
    return s


@pytest.fixture(scope="module")
def sequential(tmp_path_factory):
    """The study rendered and measured in this process (one worker: no cluster for
    them), its draws on a cluster of their own."""
    needs_fast_renderer()
    out = tmp_path_factory.mktemp("sequential") / "out"
    s, lines = _run(out, draws=DRAWS, workers=1)
    return out, lines


@pytest.fixture(scope="module")
def on_cluster(tmp_path_factory, cluster):
    """The same study at the cluster's address: (folder, progress lines, task stream,
    clients made)."""
    from distributed import get_task_stream
    from kembla.experiments import monte_carlo
    out = tmp_path_factory.mktemp("cluster") / "out"
    connect, made = monte_carlo._connect, []

    def counted(*a):
        made.append(a)
        return connect(*a)
    with pytest.MonkeyPatch.context() as mp, get_task_stream(cluster[1]) as ts:
        mp.setattr(monte_carlo, "_connect", counted)
        _, lines = _run(out, draws=DRAWS, scheduler=cluster[0].scheduler_address)
    return out, lines, ts.data, made


def test_the_cluster_gives_the_sequential_results_to_the_bit(sequential, on_cluster):
    seq, cl = sequential[0], on_cluster[0]
    assert (cl / "measure" / "observations.csv").read_bytes() == (seq / "measure" / "observations.csv").read_bytes()
    assert (cl / "measure" / "summary.json").read_bytes() == (seq / "measure" / "summary.json").read_bytes()
    assert (cl / "adjust" / "project.toml").read_bytes() == (seq / "adjust" / "project.toml").read_bytes()
    a, b = _without_timings(seq / "summary.json"), _without_timings(cl / "summary.json")
    assert b["monte_carlo"]["draws"] == DRAWS
    assert a == b
    for k in range(DRAWS):  # the draws' arrays, on one worker and on two
        with np.load(seq / "draws" / f"draw-{k:04d}.npz") as za, np.load(cl / "draws" / f"draw-{k:04d}.npz") as zb:
            assert za.files == zb.files
            for name in za.files:
                assert np.array_equal(za[name], zb[name]), name


def test_one_client_runs_every_image_and_draw_as_its_own_task(on_cluster):
    _, lines, stream, made = on_cluster
    assert len(made) == 1   # render, measure and draws on one client: no cluster of the draws' own
    assert _tasks(stream, "photograph_task") == 8
    assert _tasks(stream, "measure_one") == 8
    assert _tasks(stream, "_draw_task") == DRAWS
    renders = [ln for ln in lines if ln[2].startswith("R1.")]   # (k, n, image, how); the draws' are "draw k"
    assert sorted(ln[2] for ln in renders) == [f"R1.{k}" for k in range(1, 9)]
    assert [ln[0] for ln in renders] == list(range(1, 9)) and all(ln[1] == 8 for ln in renders)
    assert all(ln[3].startswith("rendered (") for ln in renders)


def test_images_rendered_on_workers_equal_those_rendered_here(sequential, on_cluster):
    seq, cl = sequential[0], on_cluster[0]
    here = sorted((seq / "render" / "cache").glob("*.npy"))
    there = sorted((cl / "render" / "cache").glob("*.npy"))
    assert [p.name for p in here] == [p.name for p in there] and len(here) == 8
    for a, b in zip(here, there):  # the noiseless radiance, float32
        assert a.read_bytes() == b.read_bytes()
        assert np.load(a).any()
    for png in sorted((seq / "render" / "images").glob("*.png")):
        assert png.read_bytes() == (cl / "render" / "images" / png.name).read_bytes()
    for f in ("targets.csv", "cameras.json"):
        assert (seq / "render" / "truth" / f).read_bytes() == (cl / "render" / "truth" / f).read_bytes()


def test_a_rerun_renders_only_the_removed_images(tmp_path, sequential, on_cluster, cluster):
    from distributed import get_task_stream
    out = tmp_path / "out"
    shutil.copytree(on_cluster[0] / "render" / "cache", out / "render" / "cache")
    files = sorted((out / "render" / "cache").glob("*.npy"))
    removed = {p.name: p.read_bytes() for p in files[1:7:2]}
    for name in removed:
        (out / "render" / "cache" / name).unlink()
    kept = {p.name: p.stat().st_mtime_ns for p in files if p.name not in removed}
    with get_task_stream(cluster[1]) as ts:
        _, lines = _run(out, scheduler=cluster[0].scheduler_address)
    assert _tasks(ts.data, "photograph_task") == 8   # every image exposed there, the cached ones sent with it
    hows = {ln[2]: ln[3] for ln in lines}
    assert sum(h.startswith("rendered") for h in hows.values()) == len(removed)
    assert sum(h == "cached" for h in hows.values()) == 8 - len(removed)
    assert {p.name: p.stat().st_mtime_ns for p in files if p.name in kept} == kept
    for name, data in removed.items():
        assert (out / "render" / "cache" / name).read_bytes() == data
    seq = sequential[0]
    assert (out / "measure" / "observations.csv").read_bytes() == (seq / "measure" / "observations.csv").read_bytes()


def test_a_render_stopped_part_way_keeps_the_images_it_finished(tmp_path, sequential):
    """A ``task_map`` that delivers three images and is then interrupted (as Ctrl-C
    stops the loop over a cluster's results); the rerun renders only the rest."""
    from kembla.render.photographs import render_study

    def three_then_stop(task, shared, items):
        for n, (j, item) in enumerate(items):
            if n == 3:
                raise KeyboardInterrupt
            yield j, task(shared, j, item)

    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        render_study(STUDY, out, task_map=three_then_stop)
    cache = out / "cache"
    finished = sorted(cache.glob("*.npy"))
    assert len(finished) == 3 and not list(cache.glob(".*"))
    for p in finished:
        assert p.read_bytes() == (sequential[0] / "render" / "cache" / p.name).read_bytes()
    rendered = []

    def the_rest(task, shared, items):
        for j, item in items:
            if item is None:
                rendered.append(j)
            yield j, task(shared, j, item)
    lines = []
    info = render_study(STUDY, out, task_map=the_rest, progress=lambda *a: lines.append(a))
    assert rendered == list(range(3, 8)) and info["images"] == 8
    assert [ln[3] for ln in lines[:3]] == ["cached"] * 3
    assert all(ln[3].startswith("rendered (") for ln in lines[3:])
    for png in sorted((sequential[0] / "render" / "images").glob("*.png")):
        assert png.read_bytes() == (out / "images" / png.name).read_bytes()


def test_dask_map_runs_every_item_once_with_few_in_flight(cluster):
    """Arrays large enough to be scattered and small items, at most two tasks in
    flight: every key comes back once with its own result."""
    from kembla.experiments.monte_carlo import dask_map

    def scaled(shared, key, item):
        return key, shared * np.asarray(item)
    rng = np.random.default_rng(11)
    items = {k: rng.normal(size=20_000 if k % 2 else 3) for k in range(7)}
    got = dict(dask_map(cluster[1], scaled, 2.5, items, limit=2))
    assert sorted(got) == list(range(7))
    for k, (key, value) in got.items():
        assert key == k and np.array_equal(value, 2.5 * items[k])


def test_a_cluster_only_with_a_scheduler_or_several_workers():
    from kembla.experiments.monte_carlo import wants_cluster
    assert not wants_cluster(None, None) and not wants_cluster(None, 1)
    assert wants_cluster(None, 2) and wants_cluster("tcp://127.0.0.1:8786", None)
