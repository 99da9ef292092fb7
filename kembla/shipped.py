"""The data shipped with kembla: the studies (``studies/``) and the example projects
(``examples/``), installed as the package data ``kembla.studies`` and ``kembla.examples``."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def shipped_path(kind: str, *parts: str) -> Path:
    """The path of a shipped file: ``shipped_path("studies", "cube-ring.toml")`` or
    ``shipped_path("examples", "dbat-camcal", "project.toml")``."""
    if kind not in ("studies", "examples"):
        raise ValueError(f"no shipped data called {kind!r} (studies, examples)")
    return Path(str(files(f"kembla.{kind}"))).joinpath(*parts)
