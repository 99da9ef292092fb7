"""Point sets in local frames, the data of the non-bundle aerial methods.

A *point set* is what a stereo model or a strip is to the block adjustment: the
coordinates of points (and of projection centres) in its own frame, with the
covariance of each point. A *transformation* maps a point set's frame to the ground
with parameters θ: X = T(θ, x). The block adjustment (``transformation_block``)
estimates every set's θ and every point's ground coordinates together from the
observation equations v = X_i − T(θ_g, x_ig) (Faig 1976 §6.4 eq. 1a), whatever the
transformation: a 3-D similarity for independent models, a polynomial for strips.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

CENTRE_PREFIX = "centre:"   # point id of an image's projection centre in a point set


def centre_id(image_id) -> str:
    """The point id under which a point set carries the projection centre of an image."""
    return f"{CENTRE_PREFIX}{image_id}"


@dataclass
class PointSet:
    """The coordinates of points in one local frame: a stereo model or a strip.

    ``point_ids`` name ground points (control, tie and pass points) and projection
    centres (``centre_id(image)``); ``cov`` is each point's 3 x 3 covariance in the
    set's own units (correlations between points are not carried)."""
    id: str
    point_ids: np.ndarray          # (n,) object
    xyz: np.ndarray                # (n, 3) coordinates in the set's frame
    cov: np.ndarray                # (n, 3, 3) their covariances, the set's units squared
    images: tuple = ()             # the images the set was formed from, in order
    strip: str = ""                # the strip (line) the set belongs to
    meta: dict = field(default_factory=dict)

    @property
    def is_centre(self) -> np.ndarray:
        return np.array([str(p).startswith(CENTRE_PREFIX) for p in self.point_ids], bool)

    def subset(self, keep: np.ndarray) -> "PointSet":
        return PointSet(self.id, self.point_ids[keep], self.xyz[keep], self.cov[keep], self.images, self.strip,
                        dict(self.meta))


class Transformation(Protocol):
    """A parametric map of a point set's frame to the ground, X = T(θ, x).

    ``update`` applies a solver step δ (additive for linear parameters; a rotation is
    updated multiplicatively, R ← exp([δω]×) R, the one rotation convention)."""
    names: tuple

    @property
    def n_parameters(self) -> int: ...

    def start(self, xyz: np.ndarray, ground: np.ndarray) -> np.ndarray:
        """θ from corresponding local (m, 3) and ground (m, 3) points (m may be small)."""

    def apply(self, theta: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        """Ground coordinates (n, 3) of local points (n, 3)."""

    def jacobian(self, theta: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        """dT/dθ at the local points, (n, 3, p), for the step that ``update`` applies."""

    def update(self, theta: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """θ after a solver step δ."""
