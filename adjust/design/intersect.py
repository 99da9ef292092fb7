"""Segment–triangle intersection (Möller & Trumbore 1997), vectorised over segments and
triangles, for sight lines and point-in-mesh tests without a spatial index."""

from __future__ import annotations

import numpy as np

#: segment x triangle tests made at once: each takes about 140 bytes of temporaries, so
#: a chunk is 70 MB, large enough for vectorised work, small beside the arrays of a big
#: design's visibility (``adjust.size_limits``)
SIGHT_LINE_CHUNK = 500_000


def crossings(origins: np.ndarray, ends: np.ndarray, triangles: np.ndarray, eps: float = 0.0) -> np.ndarray:
    """(k, t) bool: does segment origin→end (k, 3) cross triangle (t, 3, 3) strictly
    between eps and 1 − eps of its length? Möller & Trumbore (1997): barycentric u, v and
    the segment parameter w from one 3×3 solve by Cramer's rule."""
    v0 = triangles[:, 0][None]
    e1 = triangles[:, 1][None] - v0
    e2 = triangles[:, 2][None] - v0
    o = origins[:, None, :]
    d = (ends - origins)[:, None, :]
    p = np.cross(d, e2)
    det = (e1 * p).sum(-1)
    ok = np.abs(det) > 1e-15
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = o - v0
    u = (tv * p).sum(-1) * inv
    q = np.cross(tv, e1)
    v = (d * q).sum(-1) * inv
    w = (e2 * q).sum(-1) * inv  # segment parameter, 0 at origin, 1 at end
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (w > eps) & (w < 1 - eps)


def segments_hit(origins: np.ndarray, ends: np.ndarray, triangles: np.ndarray,
                 eps: float = 1e-9, chunk: int = SIGHT_LINE_CHUNK) -> np.ndarray:
    """For segments origin→end (k, 3) and triangles (t, 3, 3): does each segment cross
    any triangle strictly between its ends? Returns (k,) bool."""
    k, t = len(origins), len(triangles)
    hit = np.zeros(k, bool)
    if k == 0 or t == 0:
        return hit
    step = max(1, chunk // t)
    for s in range(0, k, step):  # chunks of segments, to bound memory
        hit[s:s + step] = crossings(origins[s:s + step], ends[s:s + step], triangles, eps).any(axis=1)
    return hit


def points_inside(points: np.ndarray, triangles: np.ndarray, far: float, chunk: int = SIGHT_LINE_CHUNK) -> np.ndarray:
    """Point-in-mesh by ray parity along a fixed, slightly skewed direction (closed
    meshes). ``far``: a length beyond the mesh."""
    direction = np.array([0.577215, 0.604823, 0.548814])
    ends = points + far * direction
    counts = np.zeros(len(points), int)
    step = max(1, chunk // max(len(triangles), 1))
    for s in range(0, len(points), step):  # chunks of points, to bound memory
        counts[s:s + step] = crossings(points[s:s + step], ends[s:s + step], triangles).sum(axis=1)
    return counts % 2 == 1
