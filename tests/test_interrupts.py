"""Interrupted studies: Ctrl-C during the Monte Carlo draws stops cleanly (no traceback
from the workers, the earlier results kept, the finished draws kept for the rerun), and
``kill -9`` at random moments loses nothing: the rerun's summary.json is, but for its
timings, byte for byte that of a run that was never interrupted.

Each run is ``python -m kembla.experiments.cli study`` in a process group of its own, as
a shell runs a command: Ctrl-C is SIGINT to the whole group (the terminal sends it to
every process of the foreground group, Dask's workers too), ``kill -9`` SIGKILL to it.
The staging folder's rules for caches (experiments.output_folder) are tested on their
own first, with folders made by hand."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "cube-render.toml"   # 8 images of 256 x 192 px: about 10 s a run here
DRAWS = 4
EARLIER = "earlier run\n"


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # as a shell starts a command, even if ours ignores it


def _start(out: Path) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", "kembla.experiments.cli", "study", str(STUDY), "--out", str(out),
                             "--draws", str(DRAWS), "--workers", "1"], cwd=out.parent, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=_default_sigint)


def _finish(out: Path) -> subprocess.CompletedProcess:
    p = _start(out)
    stdout, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    return subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr)


def _without_timings(summary: bytes) -> bytes:
    """summary.json less its one run-dependent field, the ``timing_s`` block (the
    study writes it indented by two, its values on lines of their own)."""
    cut, n = re.subn(rb'\n  "timing_s": \{[^{}]*\},?', b"", summary)
    assert n == 1, "no timing_s block in summary.json"
    return cut


def _no_leftovers(folder: Path) -> bool:
    return not [p.name for p in folder.iterdir() if ".staging-" in p.name or ".old-" in p.name]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """A run of the study into a new folder: (summary.json, wall time)."""
    out = tmp_path_factory.mktemp("uninterrupted") / "out"
    t0 = time.monotonic()
    _finish(out)
    return (out / "summary.json").read_bytes(), time.monotonic() - t0


def _stage_draws(out: Path) -> list:
    return list(out.parent.glob(f".{out.name}.staging-*/draws/draw-*.npz"))


@pytest.mark.slow
def test_ctrl_c_during_the_draws_stops_cleanly_and_keeps_them(tmp_path, uninterrupted):
    out = tmp_path / "out"
    out.mkdir()  # an earlier run's results, which an interrupted run must leave alone
    (out / ".kembla-output").write_text("")
    (out / "summary.json").write_text(EARLIER)
    p = _start(out)
    deadline = time.monotonic() + 120
    while not _stage_draws(out) and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert p.poll() is None, "the study ended before its first draw was written: " + p.stderr.read()
    os.killpg(p.pid, signal.SIGINT)
    t0 = time.monotonic()
    _, stderr = p.communicate(timeout=30)
    lines = stderr.splitlines()
    assert p.returncode == 130, stderr
    assert time.monotonic() - t0 < 30
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    assert not [ln for ln in lines if "distributed." in ln or "Exception" in ln or "Error" in ln], stderr
    assert lines[-1] == "kembla study: interrupted", stderr
    # the earlier results as they were, the finished draws kept beside them, nothing else
    assert (out / "summary.json").read_text() == EARLIER
    assert sorted(p.name for p in out.iterdir()) == [".kembla-output", "draws", "render", "summary.json"]
    kept = sorted(out.glob("draws/draw-*.npz"))
    assert 1 <= len(kept) < DRAWS
    for f in kept:
        with np.load(f) as z:
            assert "study_key" in z.files and z["errors"].shape[1] == 3
    assert _no_leftovers(tmp_path)
    rerun = _finish(out)
    assert f"{len(kept)} of {DRAWS} draws kept from an earlier run" in rerun.stderr
    assert "R1.1: cached" in rerun.stderr
    assert _without_timings((out / "summary.json").read_bytes()) == _without_timings(uninterrupted[0])


@pytest.mark.slow
def test_kill_9_at_random_moments_loses_nothing(tmp_path, uninterrupted):
    """Three SIGKILLs of the whole process group at times drawn over the run's length
    (rendering, measuring, the cluster's start, the draws, the report), then a rerun to
    the end: its summary.json equals the uninterrupted run's byte for byte, but for the
    timings, and no staging folder of the killed runs is left."""
    summary, wall_s = uninterrupted
    rng = np.random.default_rng(20261216)
    out = tmp_path / "out"
    where = []
    for kill_at in rng.uniform(0.1, 0.7, size=3) * wall_s:
        p = _start(out)
        try:
            p.wait(timeout=kill_at)
            where.append(f"finished before {kill_at:.1f} s")
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            last = (p.communicate(timeout=30)[1].strip().splitlines() or [""])[-1]
            where.append(f"killed at {kill_at:.1f} s, after {last.strip()!r}")
        p.communicate(timeout=30)
    rerun = _finish(out)
    assert _without_timings((out / "summary.json").read_bytes()) == _without_timings(summary), where
    assert _no_leftovers(tmp_path), (where, sorted(p.name for p in tmp_path.iterdir()))
    assert "Traceback" not in rerun.stderr
    print("\n".join(where))


# --- the staging folder's caches, with folders made by hand (experiments.output_folder)

KEEP = ("draws", "render/cache")


def _write(path: Path, text: str, mtime: float | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    if mtime is not None:
        os.utime(path, (mtime, mtime))


def _abandoned_stage(out: Path, suffix: str, files: dict) -> Path:
    """A staging folder as a run killed with kill -9 leaves it: its lock file, unlocked."""
    from kembla.experiments.output_folder import LOCK
    stage = out.parent / f".{out.name}.staging-{suffix}"
    _write(stage / LOCK, "")
    for rel, (text, mtime) in files.items():
        _write(stage / rel, text, mtime)
    return stage


def _tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_text() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_killed_runs_caches_are_taken_and_its_staging_folder_removed(tmp_path):
    from kembla.experiments.output_folder import MARKER, staged_output
    out = tmp_path / "out"
    _write(out / "summary.json", "earlier\n")
    _write(out / "draws" / "draw-0000.npz", "earlier 0", mtime=1000)
    _write(out / "draws" / "draw-0001.npz", "earlier 1", mtime=3000)
    old = _abandoned_stage(out, "aaaa1111", {"draws/draw-0001.npz": ("killed 1", 2000),   # older: not taken
                                             "draws/draw-0002.npz": ("killed 2", 2000),
                                             "draws/.draw-0003.tmp.npz": ("half written", 2000),
                                             "render/cache/abc.npy": ("render", 2000),
                                             "report.html": ("not a cache", 2000)})
    with staged_output(out, KEEP) as stage:
        assert _tree(stage) == {"draws/draw-0000.npz": "earlier 0", "draws/draw-0001.npz": "earlier 1",
                                "draws/draw-0002.npz": "killed 2", "render/cache/abc.npy": "render",
                                ".kembla-running": ""}
        _write(stage / "summary.json", "new\n")
    assert not old.exists() and _no_leftovers(tmp_path)
    assert _tree(out) == {MARKER: (out / MARKER).read_text(), "draws/draw-0000.npz": "earlier 0",
                          "draws/draw-0001.npz": "earlier 1", "draws/draw-0002.npz": "killed 2",
                          "render/cache/abc.npy": "render", "summary.json": "new\n"}


def test_the_staging_folder_of_a_run_still_going_is_left_alone(tmp_path):
    import fcntl
    from kembla.experiments.output_folder import LOCK, staged_output
    out = tmp_path / "out"
    live = _abandoned_stage(out, "bbbb2222", {"draws/draw-0005.npz": ("running", None)})
    with open(live / LOCK) as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)   # as the running process holds it
        with staged_output(out, KEEP) as stage:
            assert not (stage / "draws").exists()
            _write(stage / "summary.json", "new\n")
    assert _tree(live) == {LOCK: "", "draws/draw-0005.npz": "running"}
    assert (out / "summary.json").read_text() == "new\n"


def test_an_interrupted_run_puts_its_caches_into_out(tmp_path):
    from kembla.experiments.output_folder import staged_output
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        with staged_output(out, KEEP) as stage:
            _write(stage / "draws" / "draw-0000.npz", "draw 0")
            _write(stage / "summary.json", "unfinished\n")
            raise KeyboardInterrupt
    assert _tree(out) == {"draws/draw-0000.npz": "draw 0"} and _no_leftovers(tmp_path)
    with pytest.raises(KeyboardInterrupt):   # nothing cached yet: no folder made
        with staged_output(tmp_path / "other", KEEP):
            raise KeyboardInterrupt
    assert not (tmp_path / "other").exists()


def test_a_failed_run_puts_back_the_earlier_caches_and_adds_nothing(tmp_path):
    from kembla.experiments.output_folder import staged_output
    out = tmp_path / "out"
    _write(out / "summary.json", "earlier\n")
    _write(out / "draws" / "draw-0000.npz", "earlier 0")
    with pytest.raises(ValueError):
        with staged_output(out, KEEP) as stage:
            _write(stage / "draws" / "draw-0001.npz", "draw 1")     # in a cache the earlier run had: kept
            _write(stage / "render" / "cache" / "abc.npy", "new")   # a cache it had not: dropped
            raise ValueError("a failure")
    assert _tree(out) == {"draws/draw-0000.npz": "earlier 0", "draws/draw-0001.npz": "draw 1",
                          "summary.json": "earlier\n"}
    assert _no_leftovers(tmp_path)
