"""Interrupted studies: Ctrl-C during the Monte Carlo draws stops cleanly (no traceback
from the workers, the earlier results kept, the finished draws kept for the rerun), and
``kill -9`` at random moments loses nothing: the rerun's summary.json is, but for its
timings, byte for byte that of a run that was never interrupted.

Each run is ``python -m kembla.experiments.cli study`` in a process group of its own, as
a shell runs a command: Ctrl-C is SIGINT to the whole group (the terminal sends it to
every process of the foreground group, Dask's workers too), ``kill -9`` SIGKILL to it."""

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

pytestmark = pytest.mark.slow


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
