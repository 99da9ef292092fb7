"""Circular targets on the object surface, each with its outward normal.

``grid``: a regular grid on every planar face (facet) of the mesh, optionally only on
faces looking in given directions; ``terrain_grid``: a grid in plan (XY) dropped
vertically onto the object's upper surface, as signalised points over the ground of an
aerial block; ``random``: uniformly over the surface (seeded); ``file``: a CSV of id, X,
Y, Z, nx, ny, nz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass
class Targets:
    ids: list
    xyz: np.ndarray      # (n, 3)
    normal: np.ndarray   # (n, 3) unit outward normals
    diameter: float      # object units


def _facets(mesh: trimesh.Trimesh):
    """Groups of coplanar faces (trimesh's facets plus lone triangles) and their normals."""
    groups = [np.asarray(f) for f in mesh.facets]
    used = np.zeros(len(mesh.faces), bool)
    for g in groups:
        used[g] = True
    groups += [np.array([i]) for i in np.flatnonzero(~used)]
    normals = np.array([mesh.face_normals[g[0]] for g in groups])
    return groups, normals


def _facing_facets(mesh: trimesh.Trimesh, facing: list | None, max_angle_deg: float):
    """The facets (and their normals) whose normal is within ``max_angle_deg`` of one of
    ``facing`` (all when None)."""
    groups, normals = _facets(mesh)
    if facing is None:
        return groups, normals
    dirs = np.asarray(facing, float).reshape(-1, 3)
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    keep = np.any(normals @ dirs.T >= np.cos(np.radians(max_angle_deg)), axis=1)
    return [g for g, k in zip(groups, keep) if k], normals[keep]


def _facet_grid(tri: np.ndarray, n: np.ndarray, spacing: float, margin: float):
    """The plane frame of one facet (its triangles ``tri`` (k, 3, 3), normal ``n``): origin
    o, axes e1, e2, the triangles in (u, v), and the grid's first point and size nu x nv
    (0 x 0 when the margin leaves nothing)."""
    a = np.cross(n, [0.0, 0.0, 1.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(n, [0.0, 1.0, 0.0])
    e1 = a / np.linalg.norm(a)
    e2 = np.cross(n, e1)
    o = tri[0, 0]
    uv = np.stack([(tri - o) @ e1, (tri - o) @ e2], axis=-1)  # (k, 3, 2)
    lo, hi = uv.reshape(-1, 2).min(0) + margin, uv.reshape(-1, 2).max(0) - margin
    if np.any(hi < lo):
        return o, e1, e2, uv, lo, 0, 0
    nu = int(np.floor((hi[0] - lo[0]) / spacing)) + 1
    nv = int(np.floor((hi[1] - lo[1]) / spacing)) + 1
    start = lo + 0.5 * ((hi - lo) - (np.array([nu, nv]) - 1) * spacing)
    return o, e1, e2, uv, start, nu, nv


def grid_target_count(mesh: trimesh.Trimesh, spacing: float, margin: float, facing: list | None = None,
                      max_angle_deg: float = 30.0) -> float:
    """How many grid points :func:`grid_targets` lays out, nu x nv per facet, counted
    without allocating them: the targets it makes (those inside the facet's triangles)
    are at most this many, as many for a rectangular facet."""
    groups, normals = _facing_facets(mesh, facing, max_angle_deg)
    sizes = [_facet_grid(mesh.triangles[g], n, spacing, margin)[5:] for g, n in zip(groups, normals)]
    return float(sum(float(nu) * float(nv) for nu, nv in sizes))  # a loop over faces of the object


def grid_targets(mesh: trimesh.Trimesh, spacing: float, margin: float,
                 facing: list | None = None, max_angle_deg: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """Grid points with ``spacing`` on every facet (kept ``margin`` inside its edges),
    on facets whose normal is within ``max_angle_deg`` of one of ``facing`` (all when None)."""
    groups, normals = _facing_facets(mesh, facing, max_angle_deg)
    pts, nrm = [], []
    for g, n in zip(groups, normals):  # a loop over faces of the object
        o, e1, e2, uv, start, nu, nv = _facet_grid(mesh.triangles[g], n, spacing, margin)
        if nu == 0:
            continue
        su = start[0] + spacing * np.arange(nu)
        sv = start[1] + spacing * np.arange(nv)
        P = np.stack(np.meshgrid(su, sv), -1).reshape(-1, 2)
        inside = np.zeros(len(P), bool)
        for t in uv:  # triangles of this face: barycentric test vectorised over points
            v0, v1, v2 = t
            d = (v1[1] - v2[1]) * (v0[0] - v2[0]) + (v2[0] - v1[0]) * (v0[1] - v2[1])
            if abs(d) < 1e-15:
                continue
            l1 = ((v1[1] - v2[1]) * (P[:, 0] - v2[0]) + (v2[0] - v1[0]) * (P[:, 1] - v2[1])) / d
            l2 = ((v2[1] - v0[1]) * (P[:, 0] - v2[0]) + (v0[0] - v2[0]) * (P[:, 1] - v2[1])) / d
            inside |= (l1 >= -1e-12) & (l2 >= -1e-12) & (1 - l1 - l2 >= -1e-12)
        P = P[inside]
        pts.append(o + P[:, :1] * e1 + P[:, 1:] * e2)
        nrm.append(np.repeat(n[None], len(P), 0))
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3))
    xyz, normal = np.concatenate(pts), np.concatenate(nrm)
    # targets on shared edges of touching parts would coincide: keep one
    _, keep = np.unique(np.round(xyz / (1e-6 * max(spacing, 1e-9))), axis=0, return_index=True)
    keep.sort()
    return xyz[keep], normal[keep]


def plan_grid(mesh: trimesh.Trimesh, spacing: float, margin: float) -> np.ndarray:
    """(n, 2) XY points of a grid with ``spacing`` over the mesh's plan extent, kept
    ``margin`` inside it and centred in it (none when the margin leaves nothing)."""
    lo = mesh.bounds[0, :2] + margin
    hi = mesh.bounds[1, :2] - margin
    if np.any(hi < lo):
        return np.zeros((0, 2))
    n = np.floor((hi - lo) / spacing).astype(int) + 1
    start = lo + 0.5 * ((hi - lo) - (n - 1) * spacing)
    x, y = np.meshgrid(start[0] + spacing * np.arange(n[0]), start[1] + spacing * np.arange(n[1]))
    return np.stack([x.ravel(), y.ravel()], axis=1)


def plan_grid_count(mesh: trimesh.Trimesh, spacing: float, margin: float) -> float:
    """How many points :func:`plan_grid` lays out, counted without allocating them."""
    extent = np.ptp(mesh.bounds[:, :2], axis=0) - 2 * margin
    if np.any(extent < 0):
        return 0.0
    return float(np.prod(np.floor(extent / spacing) + 1))


def drop_onto_surface(triangles: np.ndarray, normals: np.ndarray, xy: np.ndarray,
                      chunk: int = 500_000) -> tuple[np.ndarray, np.ndarray]:
    """The highest point of the upward-facing triangles (t, 3, 3) (unit ``normals``
    (t, 3), n_z > 0) straight below or above each plan point ``xy`` (n, 2): its XYZ and
    the index of the triangle it lies on (-1 where there is none). The height is the
    barycentric interpolation of the triangle's corners (λ from the XY coordinates), so
    the point lies in the triangle's plane."""
    up = np.flatnonzero(normals[:, 2] > 1e-9)
    face = np.full(len(xy), -1)
    if len(up) == 0:
        return np.column_stack([xy, np.zeros(len(xy))]), face
    a, b, c = (triangles[up, k] for k in range(3))
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])  # > 0: facing up
    best_z = np.full(len(xy), -np.inf)
    step = max(1, chunk // len(up))
    for s in range(0, len(xy), step):  # chunks of points, to bound memory
        p = xy[s:s + step, None, :]
        l1 = ((p[..., 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (p[..., 1] - a[:, 1])) / det
        l2 = ((b[:, 0] - a[:, 0]) * (p[..., 1] - a[:, 1]) - (p[..., 0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
        l0 = 1.0 - l1 - l2
        inside = (l0 >= -1e-12) & (l1 >= -1e-12) & (l2 >= -1e-12)
        z = np.where(inside, l0 * a[:, 2] + l1 * b[:, 2] + l2 * c[:, 2], -np.inf)
        k = np.argmax(z, axis=1)
        best_z[s:s + step] = z[np.arange(len(z)), k]
        face[s:s + step] = np.where(np.isfinite(best_z[s:s + step]), up[k], -1)
    return np.column_stack([xy, np.where(face >= 0, best_z, 0.0)]), face


def inset_in_triangles(points: np.ndarray, triangles: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Move each point (n, 3), lying in its triangle (n, 3, 3), towards the triangle's
    incentre just as far as needed for a disc of ``radius`` about it to lie wholly inside
    the triangle; and whether the disc fits at all (the inradius is at least ``radius``).

    The points whose disc fits form the triangle shrunk about its incentre I by
    f = 1 - radius / r_in (its sides moved in by ``radius``). With barycentric
    coordinates λ of the point and μ = (a, b, c) / (a + b + c) of I (a, b, c the sides
    opposite the corners), the ray I + t (p - I) leaves the triangle at
    t_max = min_i μ_i / (μ_i - λ_i) over λ_i < μ_i, and the shrunk one at f t_max: the
    point moves to t = min(1, f t_max). The result stays in the triangle's plane."""
    A, B, C = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    sides = np.stack([np.linalg.norm(C - B, axis=1), np.linalg.norm(A - C, axis=1),
                      np.linalg.norm(B - A, axis=1)], axis=1)
    perimeter = sides.sum(axis=1)
    mu = sides / perimeter[:, None]
    incentre = np.einsum("nk,nka->na", mu, triangles)
    inradius = np.linalg.norm(np.cross(B - A, C - A), axis=1) / perimeter  # 2 · area / perimeter
    v0, v1, v2 = B - A, C - A, points - A
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    denom = d00 * d11 - d01 * d01
    lb, lc = (d11 * d20 - d01 * d21) / denom, (d00 * d21 - d01 * d20) / denom
    lam = np.stack([1.0 - lb - lc, lb, lc], axis=1)
    with np.errstate(divide="ignore"):
        exits = np.where(lam < mu, mu / np.where(lam < mu, mu - lam, 1.0), np.inf)
    f = 1.0 - radius / inradius
    t = np.minimum(1.0, np.maximum(f, 0.0) * exits.min(axis=1))
    return incentre + t[:, None] * (points - incentre), f >= 0


def terrain_grid_targets(mesh: trimesh.Trimesh, spacing: float, margin: float,
                         diameter: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Signalised points on a terrain: a plan grid (:func:`plan_grid`) dropped onto the
    mesh's upper surface (:func:`drop_onto_surface`), each target flat on the face it
    lies on (its normal the face's), moved within that face as far as needed for the
    whole disc to lie on it (:func:`inset_in_triangles`): a disc across a fold of the
    surface would not be the flat disc whose image the truth computes. Points with no
    upward face below are left out. Returns the centres, the normals and how many
    discs are larger than their face's incircle (left out too)."""
    xyz, face = drop_onto_surface(mesh.triangles, mesh.face_normals, plan_grid(mesh, spacing, margin))
    xyz, face = xyz[face >= 0], face[face >= 0]
    xyz, fits = inset_in_triangles(xyz, mesh.triangles[face], 0.5 * diameter)
    return xyz[fits], mesh.face_normals[face[fits]], int((~fits).sum())


def cube_array(size: float, centre, with_centre: bool = True):
    """Marshall's (1989) chapter 8-9 target array: the 8 corners and 12 edge midpoints of
    a cube of side ``size`` (Marshall §9.1, figure 9.1), plus its centre (21 targets).
    Normals point away from the cube centre (such targets are seen from every side)."""
    g = np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij")).reshape(3, -1).T
    zeros = (g == 0).sum(axis=1)
    keep = (zeros <= 1) | ((zeros == 3) & with_centre)
    g = g[keep]
    xyz = np.asarray(centre, float) + 0.5 * size * g
    n = g.astype(float)
    n[(n == 0).all(axis=1)] = (0, 0, 1)
    return xyz, n / np.linalg.norm(n, axis=1, keepdims=True)


def random_targets(mesh: trimesh.Trimesh, count: int, seed: int):
    pts, face = trimesh.sample.sample_surface_even(mesh, count, seed=seed)
    return np.asarray(pts), mesh.face_normals[face]


def spread_subset(xyz: np.ndarray, count: int) -> np.ndarray:
    """Indices of ``count`` points spread over the set (farthest-point sampling from the
    point farthest from the centroid)."""
    first = int(np.argmax(np.linalg.norm(xyz - xyz.mean(0), axis=1)))
    chosen = [first]
    d = np.linalg.norm(xyz - xyz[first], axis=1)
    for _ in range(count - 1):  # a loop over chosen points (few)
        nxt = int(np.argmax(d))
        chosen.append(nxt)
        d = np.minimum(d, np.linalg.norm(xyz - xyz[nxt], axis=1))
    return np.array(chosen)
