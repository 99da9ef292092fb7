"""Points made vertices of a triangle mesh, so that the surface passes through them
exactly once its vertices are moved (``adjust.design.deformed``: a displaced target
centre then lies on the displaced surface, not up to the mesh's linear interpolation).

Each point is found in its face (barycentric coordinates λ of its foot on the face's
plane, Möller & Trumbore's parametrisation) and

* within a face: the face is split in three at the point;
* on an edge (one λ ≈ 0): the edge is split there, and both faces that share it in two;
* on a vertex (one λ ≈ 1): that vertex is the point.

Windings are kept. Points are inserted in rounds, each round vectorised over the points
whose faces no other point of the round touches.
"""

from __future__ import annotations

import numpy as np

#: a barycentric coordinate this close to 0 (or 1) puts the point on an edge (a vertex)
ON_EDGE = 1e-9


def _foot(points, tri):
    """Barycentric coordinates (k, 3) of each point's foot on its triangle's plane and
    its distance from the plane (k,)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2, d = b - a, c - a, points - a
    n = np.cross(e1, e2)
    area2 = np.einsum("ki,ki->k", n, n)
    l1 = np.einsum("ki,ki->k", np.cross(d, e2), n) / area2
    l2 = np.einsum("ki,ki->k", np.cross(e1, d), n) / area2
    return np.stack([1 - l1 - l2, l1, l2], axis=1), np.abs(np.einsum("ki,ki->k", d, n)) / np.sqrt(area2)


def locate(vertices, faces, points, tolerance: float):
    """The face of each point (−1 where it lies farther than ``tolerance`` from the
    surface) and its barycentric coordinates there: candidate faces are those whose
    centroid lies within the mesh's longest edge of the point (scipy's cKDTree)."""
    from scipy.spatial import cKDTree
    tri = vertices[faces]
    reach = float(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max()) + tolerance
    near = cKDTree(tri.mean(axis=1)).query_ball_point(points, reach)
    counts = np.fromiter(map(len, near), int, len(points))
    owner = np.repeat(np.arange(len(points)), counts)
    cand = np.concatenate([np.asarray(n, int) for n in near]) if counts.sum() else np.zeros(0, int)
    lam, dist = _foot(points[owner], tri[cand])
    outside = np.maximum(-lam.min(axis=1), 0.0)
    ok = (outside <= ON_EDGE) & (dist <= tolerance)
    score = np.where(ok, dist + outside, np.inf)
    best = np.full(len(points), np.inf)
    np.minimum.at(best, owner, score)
    face = np.full(len(points), -1)
    bary = np.zeros((len(points), 3))
    win = np.isfinite(score) & (score == best[owner])
    face[owner[win]] = cand[win]
    bary[owner[win]] = lam[win]
    return face, bary


def _edge_table(faces, n_vertices):
    """Every face's edges (slot k from v_k to v_{k+1}) as sorted keys and their
    positions f·3 + k: the faces that share an edge lie next to each other."""
    key = (np.minimum(faces, np.roll(faces, -1, axis=1)) * n_vertices
           + np.maximum(faces, np.roll(faces, -1, axis=1))).ravel()
    order = np.argsort(key, kind="stable")
    return key[order], order


def _neighbour(faces, n_vertices, face, slot):
    """The other face across edge ``slot`` of ``face``, and its slot (−1: a border)."""
    keys, order = _edge_table(faces, n_vertices)
    f = faces[face]
    a, b = f[np.arange(len(face)), slot], f[np.arange(len(face)), (slot + 1) % 3]
    q = np.minimum(a, b) * n_vertices + np.maximum(a, b)
    lo = np.searchsorted(keys, q, "left")
    hi = np.searchsorted(keys, q, "right")
    first, second = order[np.minimum(lo, len(order) - 1)], order[np.minimum(lo + 1, len(order) - 1)]
    own = face * 3 + slot
    other = np.where(first == own, second, first)
    other = np.where(hi - lo == 2, other, -1)
    return np.where(other >= 0, other // 3, -1), np.where(other >= 0, other % 3, -1)


def _split_edge(faces, face, slot, p):
    """Face (v_k, v_k+1, v_k+2) with edge slot k split at vertex p: (v_k, p, v_k+2) in
    its place and (p, v_k+1, v_k+2) new."""
    r = np.arange(len(face))
    f = faces[face]
    a, b, c = f[r, slot], f[r, (slot + 1) % 3], f[r, (slot + 2) % 3]
    faces[face] = np.stack([a, p, c], axis=1)
    return np.stack([p, b, c], axis=1)


def _one_round(vertices, faces, points, tolerance):
    """Insert the points no other point of this round competes with; returns the new
    vertices, faces, which points are done and which are not on the surface."""
    n_v = len(vertices)
    face, lam = locate(vertices, faces, points, tolerance)
    off = face < 0
    corner = np.argmax(lam, axis=1)
    at_vertex = ~off & (lam.max(axis=1) >= 1 - ON_EDGE)
    on_edge = ~off & ~at_vertex & (lam.min(axis=1) <= ON_EDGE)
    inside = ~off & ~at_vertex & ~on_edge
    slot = (np.argmin(lam, axis=1) + 1) % 3  # the edge opposite the vertex with λ ≈ 0
    other, other_slot = np.full(len(points), -1), np.full(len(points), -1)
    if on_edge.any():
        other[on_edge], other_slot[on_edge] = _neighbour(faces, n_v, face[on_edge], slot[on_edge])
    # each face is changed by one point a round: the lowest-numbered point touching it
    touched = np.where(at_vertex | off, -1, face)
    claims = np.concatenate([touched, other])
    who = np.concatenate([np.arange(len(points))] * 2)
    keep = claims >= 0
    first = np.full(len(faces), len(points))
    np.minimum.at(first, claims[keep], who[keep])
    idx = np.arange(len(points))
    wins = ((touched < 0) | (first[np.maximum(touched, 0)] == idx)) & ((other < 0) | (first[np.maximum(other, 0)] == idx))
    done = off | at_vertex | wins
    vertices = vertices.copy()
    snap = at_vertex
    vertices[faces[face[snap], corner[snap]]] = points[snap]
    new = inside & wins
    edge = on_edge & wins
    ids = np.full(len(points), -1)
    ids[new | edge] = n_v + np.arange(int((new | edge).sum()))
    vertices = np.concatenate([vertices, points[new | edge]])
    faces = faces.copy()
    f = faces[face[new]]
    p = ids[new]
    added = [np.stack([f[:, 1], f[:, 2], p], 1), np.stack([f[:, 2], f[:, 0], p], 1)]
    faces[face[new]] = np.stack([f[:, 0], f[:, 1], p], 1)
    added.append(_split_edge(faces, face[edge], slot[edge], ids[edge]))
    across = edge & (other >= 0)
    added.append(_split_edge(faces, other[across], other_slot[across], ids[across]))
    return vertices, np.concatenate([faces, *added]), done, off


def insert_points(vertices, faces, points, tolerance: float):
    """The mesh with every point within ``tolerance`` of its surface made a vertex
    (module docstring); returns vertices, faces and which points lay off the surface
    (those are not inserted)."""
    vertices = np.asarray(vertices, float)
    faces = np.asarray(faces, np.int64)
    points = np.asarray(points, float).reshape(-1, 3)
    todo = np.arange(len(points))
    off_surface = np.zeros(len(points), bool)
    while len(todo):  # rounds: each point waits at most for the points sharing its faces
        vertices, faces, done, off = _one_round(vertices, faces, points[todo], tolerance)
        off_surface[todo[off]] = True
        todo = todo[~done]
    return vertices, faces, off_surface
