"""A command's output folder is replaced whole, and only when the command succeeds.

The run writes into a staging folder beside ``--out``; on success the staging folder
takes the place of the earlier results (so no file of an earlier run is left that this
run did not write), on failure or interruption it is removed and the earlier results
stay as they were. Caches (renders, Monte Carlo draws) are carried over from the
earlier run and back again on failure. A folder that holds files kembla did not write
is never replaced."""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from kembla.adjust.errors import InputError
from kembla.adjust.tables import new_folder_mode

MARKER = ".kembla-output"   # written into every output folder


def _is_kembla_output(folder: Path, keep) -> bool:
    """An earlier run's results, an empty folder, or one that holds only caches of this command."""
    if (folder / MARKER).exists() or (folder / "summary.json").exists():
        return True
    return {p.name for p in folder.iterdir()} <= {Path(rel).parts[0] for rel in keep}


def _move(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    os.replace(src, dst)


@contextmanager
def staged_output(out, keep=()):
    """Yield the staging folder for a run whose results belong in ``out``; ``keep``:
    paths inside ``out`` (caches) that the run reuses."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and not _is_kembla_output(out, keep):
        raise InputError(f"--out {out}: holds files kembla did not write; give a new or an empty folder")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.staging-", dir=out.parent))
    except OSError as exc:
        raise InputError(f"--out {out}: cannot write there: {exc.strerror or exc}") from None
    carried = [rel for rel in keep if (out / rel).exists()]
    for rel in carried:
        _move(out / rel, stage / rel)
    try:
        yield stage
    except BaseException:
        for rel in carried:
            if (stage / rel).exists():
                _move(stage / rel, out / rel)
        shutil.rmtree(stage, ignore_errors=True)
        raise
    (stage / MARKER).write_text("written by kembla; replaced whole by the next run into this folder\n")
    os.chmod(stage, new_folder_mode())  # mkdtemp makes 0700
    if out.exists():
        old = out.parent / f".{out.name}.old-{stage.name.rsplit('-', 1)[-1]}"
        os.replace(out, old)
        os.replace(stage, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(stage, out)

