"""kembla: rendered synthetic-photography verification of close-range photogrammetric
networks (design, render, measure, self-calibrating bundle adjustment, predicted
precision against achieved accuracy).

The installed package is one namespace: ``kembla.adjust`` (the core), ``kembla.render``,
``kembla.measure`` and ``kembla.experiments``; the shipped studies and example data are
found with :func:`kembla.shipped.shipped_path`. The public API is in ``kembla.api``
(docs/api.md).
"""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("kembla")
except PackageNotFoundError:  # run from a checkout without installing
    __version__ = "0+unknown"
