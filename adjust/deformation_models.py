"""Deformation models: the known form g of a critical movement, d_A = a g (Marshall 1989
eq. 6.32), as a displacement of each object point in object units, scaled by the unknown
factor a. Three shapes:

* :class:`RigidMotion`: a small rigid motion (translation and rotation) of a named group
  of points, zero elsewhere. It has no smooth field: a renderer moves the group's patches.
* :class:`BeamBending`: a beam between two supports deflecting as a half sine wave.
* :class:`BulgeField`: a Gaussian bulge about a centre, cut to zero beyond three radii.

The beam and the bulge are smooth fields (:meth:`field` at any coordinates, for a
renderer that displaces a mesh); :meth:`at_points` gives g at named object points for
every model. ``direction`` and ``translation`` carry the size of the shape (object units),
so doubling them doubles g and halves the scale a of a given deformation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

KINDS = ("rigid", "beam", "bulge")
BULGE_CUT_RADII = 3.0   # the bulge is cut to zero beyond this many radii


def _ids_in(ids, group) -> np.ndarray:
    """(n,) bool: which of ``ids`` belong to ``group``."""
    members = {str(i) for i in group}
    return np.array([str(i) in members for i in ids], dtype=bool)


@dataclass(frozen=True)
class RigidMotion:
    """A small rigid motion of the points ``points``: g = t + ω × (X − c) for a point of
    the group (translation t, rotation ω = rotation_deg in radians about the axes X, Y, Z,
    linearised: a small rotation), zero elsewhere. c is ``centre``, or the centroid of the
    group's points where it is None."""

    name: str
    points: tuple
    translation: np.ndarray
    rotation_deg: np.ndarray
    centre: np.ndarray | None = None
    kind: ClassVar[str] = "rigid"
    smooth: ClassVar[bool] = False

    def at_points(self, ids, xyz) -> np.ndarray:
        """g (n, 3) at the points ``ids`` with coordinates ``xyz`` (n, 3)."""
        xyz = np.asarray(xyz, float)
        inside = _ids_in(ids, self.points)
        g = np.zeros_like(xyz)
        if not inside.any():
            return g
        c = xyz[inside].mean(axis=0) if self.centre is None else np.asarray(self.centre, float)
        omega = np.radians(np.asarray(self.rotation_deg, float))
        g[inside] = np.asarray(self.translation, float) + np.cross(omega, xyz[inside] - c)
        return g


@dataclass(frozen=True)
class BeamBending:
    """Bending of a beam between the supports ``start`` and ``end``: g = sin(π s) ·
    direction, s ∈ [0, 1] the position of the point's projection on the axis start → end,
    zero outside the span, so the deflection is ``direction`` at mid-span and zero at the
    supports. The beam is the points ``points`` (ids), or every point within ``radius``
    of the axis (the field: every point of the span where both are None)."""

    name: str
    start: np.ndarray
    end: np.ndarray
    direction: np.ndarray
    points: tuple | None = None
    radius: float | None = None
    kind: ClassVar[str] = "beam"
    smooth: ClassVar[bool] = True

    def span_position(self, xyz) -> tuple[np.ndarray, np.ndarray]:
        """(s, distance from the axis) of points ``xyz`` (n, 3)."""
        a, b = np.asarray(self.start, float), np.asarray(self.end, float)
        rel = np.asarray(xyz, float) - a
        axis = b - a
        s = rel @ axis / (axis @ axis)
        off = rel - s[:, None] * axis
        return s, np.linalg.norm(off, axis=1)

    def field(self, xyz) -> np.ndarray:
        """g (n, 3) at any coordinates: the half sine over the span (within ``radius`` of
        the axis where it is given), zero elsewhere."""
        s, dist = self.span_position(np.atleast_2d(xyz))
        on = (s >= 0.0) & (s <= 1.0)
        if self.radius is not None:
            on &= dist <= self.radius
        w = np.where(on, np.sin(np.pi * np.clip(s, 0.0, 1.0)), 0.0)
        return w[:, None] * np.asarray(self.direction, float)

    def at_points(self, ids, xyz) -> np.ndarray:
        """g (n, 3) at the points ``ids``: the field, on the named points only where the
        beam is named by its points."""
        g = self.field(xyz)
        if self.points is not None:
            g *= _ids_in(ids, self.points)[:, None]
        return g


@dataclass(frozen=True)
class BulgeField:
    """A bulge g = exp(−|X − c|² / (2 ρ²)) · direction about ``centre`` c with ``radius``
    ρ, cut to zero beyond 3 ρ: ``direction`` at the centre, exp(−1/2) of it at ρ."""

    name: str
    centre: np.ndarray
    radius: float
    direction: np.ndarray
    kind: ClassVar[str] = "bulge"
    smooth: ClassVar[bool] = True

    def field(self, xyz) -> np.ndarray:
        """g (n, 3) at any coordinates."""
        d2 = np.sum((np.atleast_2d(np.asarray(xyz, float)) - np.asarray(self.centre, float)) ** 2, axis=1)
        rho2 = float(self.radius) ** 2
        w = np.where(d2 <= BULGE_CUT_RADII ** 2 * rho2, np.exp(-0.5 * d2 / rho2), 0.0)
        return w[:, None] * np.asarray(self.direction, float)

    def at_points(self, ids, xyz) -> np.ndarray:
        """g (n, 3) at the points ``ids`` with coordinates ``xyz``."""
        return self.field(xyz)


def _vector(values: dict, key: str, default=None):
    v = values.get(key, default)
    return None if v is None else np.asarray(v, float)


def deformation_model(values: dict):
    """The model of one ``[[deformation]]`` row (its TOML keys, already validated):
    ``kind`` picks the class, the kind's own keys its parameters."""
    kind, name = values["kind"], values["name"]
    ids = values.get("points")
    ids = None if ids is None else tuple(str(i) for i in ids)
    if kind == "rigid":
        return RigidMotion(name, ids, _vector(values, "translation", [0.0, 0.0, 0.0]),
                           _vector(values, "rotation_deg", [0.0, 0.0, 0.0]), _vector(values, "centre"))
    if kind == "beam":
        return BeamBending(name, _vector(values, "start"), _vector(values, "end"), _vector(values, "direction"),
                           ids, values.get("radius"))
    if kind == "bulge":
        return BulgeField(name, _vector(values, "centre"), float(values["radius"]), _vector(values, "direction"))
    raise ValueError(f"unknown deformation kind {kind!r} (known: {', '.join(KINDS)})")


def moved(g: np.ndarray) -> np.ndarray:
    """(n,) bool: the points a shape g (n, 3) moves."""
    return np.linalg.norm(np.asarray(g, float), axis=1) > 0.0
