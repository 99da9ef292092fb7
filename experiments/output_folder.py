"""A command's output folder is replaced whole, and only when the command succeeds.

The run writes into a staging folder beside ``--out``; on success the staging folder
takes the place of the earlier results (so no file of an earlier run is left that this
run did not write), on failure or interruption it is removed and the earlier results
stay as they were. A folder that holds files kembla did not write is never replaced.

Caches (renders, Monte Carlo draws) are carried over from the earlier run into the
staging folder and back again when the run fails. An interrupted run (Ctrl-C) also
puts back what it added to them, creating ``--out`` to hold them if need be, so that a
rerun resumes. A run killed outright (``kill -9``, a power cut) leaves its staging
folder behind: while a run is alive it holds a lock on a file in its staging folder
(``fcntl.flock``, released by the system when the process dies however it dies), and
the next run into the same ``--out`` takes the caches of every staging folder whose lock
is free and removes that folder. Where two hold the same cache file (a draw, a render),
the newer is kept; every cache file is written whole or not at all (a temporary file
renamed), so a killed run leaves no half-written one."""

from __future__ import annotations

import glob
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from kembla.adjust.errors import InputError
from kembla.adjust.tables import INPUTS_READ, new_folder_mode

try:
    import fcntl
except ImportError:  # not POSIX: no locks, so no staging folder is ever taken as abandoned
    fcntl = None

MARKER = ".kembla-output"   # written into every output folder
LOCK = ".kembla-running"    # locked by the run that writes into a staging folder


def _is_kembla_output(folder: Path, keep) -> bool:
    """An earlier run's results, an empty folder, or one that holds only caches of this command."""
    if (folder / MARKER).exists() or (folder / "summary.json").exists():
        return True
    return {p.name for p in folder.iterdir()} <= {Path(rel).parts[0] for rel in keep}


def _move(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    os.replace(src, dst)


def _cache_files(root: Path, rel: str) -> list[Path]:
    """The files of cache ``rel`` under ``root``, relative to ``root``, without the
    temporary files of writes that did not finish (their names start with '.')."""
    top = root / rel
    if top.is_file():
        return [Path(rel)]
    found = []
    for folder, _, names in os.walk(top):  # a loop over cache files (renders, draws)
        found += [Path(folder, n).relative_to(root) for n in names if not n.startswith(".")]
    return found


def _merge_caches(src: Path, dst: Path, keep) -> None:
    """Move the cache files of ``src`` into ``dst``; where both have a file, the newer
    one is kept."""
    for rel in keep:
        if not (src / rel).exists():
            continue
        if not (dst / rel).exists():
            _move(src / rel, dst / rel)
            continue
        for f in _cache_files(src, rel):
            if not (dst / f).exists() or (src / f).stat().st_mtime > (dst / f).stat().st_mtime:
                _move(src / f, dst / f)


def _try_lock(fd: int) -> bool:
    """Lock the open file ``fd`` unless another process holds it (or the file system
    cannot lock: some network ones)."""
    if fcntl is None:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except OSError:
        return False


def _lock(stage: Path) -> int:
    """Open and lock the stage's lock file; the descriptor (held for the whole run)."""
    fd = os.open(stage / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    _try_lock(fd)  # without a lock the folder is never taken for an abandoned one
    return fd


def _leftovers(out: Path, kind: str) -> list[Path]:
    """The hidden ``.<out>.<kind>-XXXXXXXX`` folders beside ``out`` (staging, old)."""
    prefix = f".{out.name}.{kind}-"
    names = glob.glob(os.path.join(glob.escape(str(out.parent)), glob.escape(prefix) + "*"))
    return [Path(n) for n in names if "." not in Path(n).name[len(prefix):]]


def _abandoned_stages(out: Path) -> list[tuple[Path, int]]:
    """Staging folders of earlier runs into ``out`` whose process is gone (their lock
    was free: it is now held by this run, the descriptor comes with the folder). One
    without a lock file is left alone: it is being created."""
    found = []
    for stage in _leftovers(out, "staging"):
        try:
            fd = os.open(stage / LOCK, os.O_RDWR)
        except OSError:
            continue
        if _try_lock(fd):
            found.append((stage, fd))
        else:
            os.close(fd)  # a run still writing there
    return found


def _salvage(out: Path, stage: Path, keep) -> None:
    """Take the caches of runs into ``out`` that were killed, and remove what they left:
    their staging folders, and an earlier result a finished run had not yet removed."""
    for old, fd in _abandoned_stages(out):
        try:
            _merge_caches(old, stage, keep)
            shutil.rmtree(old, ignore_errors=True)
        finally:
            os.close(fd)
    if out.is_dir():
        for old in _leftovers(out, "old"):
            shutil.rmtree(old, ignore_errors=True)


def _new_stage(out: Path) -> tuple[Path, int]:
    """A locked staging folder beside ``out``: (folder, lock descriptor)."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.staging-", dir=out.parent))
        return stage, _lock(stage)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot write there: {exc.strerror or exc}") from None


def _has_files(root: Path, keep) -> bool:
    return any(_cache_files(root, rel) for rel in keep if (root / rel).exists())


def _refuse_the_working_folder(shown, out: Path) -> None:
    """``--out .`` (or a folder above it): replacing it would leave the shell in a
    deleted folder."""
    here, target = Path.cwd().resolve(), out.resolve()   # the same folder under another name too
    if here == target or target in here.parents:
        raise InputError(f"--out {shown}: is the current folder or holds it; give a folder below it")


def _inputs_inside(out: Path) -> list[str]:
    """The inputs of this run (``adjust.tables.INPUTS_READ``) inside ``out``, relative to
    it; paths compared with their links resolved (an input may be named through one)."""
    out = out.resolve()
    inside = [Path(p).resolve() for p in INPUTS_READ]
    return sorted(os.path.relpath(p, out) for p in inside if p.is_relative_to(out))


@contextmanager
def staged_output(out, keep=()):
    """Yield the staging folder for a run whose results belong in ``out``; ``keep``:
    paths inside ``out`` (caches) that the run reuses."""
    shown, out = out, Path(os.path.abspath(out))
    _refuse_the_working_folder(shown, out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {shown}: exists and is not a folder")
    if out.is_dir() and not _is_kembla_output(out, keep):
        raise InputError(f"--out {shown}: holds files kembla did not write; give a new or an empty folder")
    stage, lock = _new_stage(out)
    carried = [rel for rel in keep if (out / rel).exists()]
    try:
        for rel in carried:
            _move(out / rel, stage / rel)
        _salvage(out, stage, keep)
        yield stage
    except KeyboardInterrupt:
        if _has_files(stage, keep):  # what the interrupted run cached: a rerun resumes
            out.mkdir(exist_ok=True)
            _merge_caches(stage, out, keep)
        _remove(stage, lock)
        raise
    except BaseException:
        _merge_caches(stage, out, carried)  # the earlier caches, with what this run added to them
        _remove(stage, lock)
        raise
    inputs = _inputs_inside(out)
    if inputs:  # replacing the folder would delete what this run read
        _merge_caches(stage, out, carried)
        _remove(stage, lock)
        raise InputError(f"--out {shown}: holds {inputs[0]}, an input of this run; give another folder")
    _replace(out, stage, lock)


def _remove(stage: Path, lock: int) -> None:
    shutil.rmtree(stage, ignore_errors=True)
    os.close(lock)


def _replace(out: Path, stage: Path, lock: int) -> None:
    """The finished staging folder becomes ``out``; the earlier results are removed."""
    (stage / MARKER).write_text("written by kembla; replaced whole by the next run into this folder\n")
    os.chmod(stage, new_folder_mode())  # mkdtemp makes 0700
    os.unlink(stage / LOCK)
    if out.exists():
        old = out.parent / f".{out.name}.old-{stage.name.rsplit('-', 1)[-1]}"
        os.replace(out, old)
        os.replace(stage, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(stage, out)
    os.close(lock)
