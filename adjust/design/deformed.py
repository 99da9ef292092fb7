"""A design whose object has moved: epoch 2 of a deformation-monitoring survey.

A displacement field ``field(points (m, 3)) -> (m, 3)`` (object coordinates and
units, callable from anywhere: a model, an interpolation, :func:`patch_field`) moves

* the object's surface: its mesh is subdivided until no edge is longer than
  ``max_edge`` (``trimesh.remesh.subdivide_to_size``: midpoints on the faces, so the
  surface is the same before it moves), the target centres are made vertices of it
  (``adjust.design.mesh_points``), and every vertex v goes to v + u(v);
* every target centre c to c + u(c), and its normal n with the surface: with the
  deformation gradient F = I + ∂u/∂x (central differences), a surface normal maps to
  F⁻ᵀ n, normalised (Nanson's formula n da = J F⁻ᵀ N dA, e.g. Holzapfel 2000,
  *Nonlinear solid mechanics*, §2.2);
* coded markers, which lie on the surface, likewise (their ``up`` as a tangent, F·up).

Nothing else changes: target ids, cameras, stations, datum, control, obstructions, the
design's name and seed, and the origin of the renderer's scene frame (``scene_frame_origin``,
the middle of the undeformed targets: float32 then rounds the unmoved parts of both
epochs alike). Epoch 1 and epoch 2 then differ only by the deformation.
Render epoch 1 as ``deformed_design(design, zero_field)`` (the same subdivided mesh,
unmoved) so that even the triangulation is common to both.

The mesh between vertices is linear: between them a smooth field is followed to
h² |∂²u| / 8 with edges h (at the target centres exactly, since they are vertices),
and a field that jumps (:func:`patch_field`) is blurred over one edge.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import trimesh

from .. import size_limits
from ..errors import InputError

#: peak bytes per face of the subdivided mesh (``tracemalloc`` of subdivide_to_size on
#: a box refined to 49,152 and 196,608 faces: 338 bytes per face both times)
BYTES_PER_FACE = 350
#: central-difference step of the deformation gradient, in target diameters
GRADIENT_STEP = 1e-3
#: a target centre this close to the surface (in object sizes) is made a mesh vertex
ON_SURFACE = 1e-6
#: the default reach of a patch, in target diameters (:func:`patch_field`)
PATCH_REACH = 0.75


def zero_field(points: np.ndarray) -> np.ndarray:
    """No displacement anywhere: epoch 1 rendered on epoch 2's mesh."""
    return np.zeros_like(np.asarray(points, float))


def displacements(field, points: np.ndarray) -> np.ndarray:
    """``field(points)`` checked: finite, one displacement (3,) per point."""
    points = np.asarray(points, float).reshape(-1, 3)
    u = np.asarray(field(points), float)
    if u.shape != points.shape:
        raise InputError(f"deformation field: returned an array of shape {u.shape} for {len(points)} points "
                         f"(it must return one displacement X, Y, Z per point, shape {points.shape})")
    if not np.isfinite(u).all():
        raise InputError(f"deformation field: returned {int((~np.isfinite(u).any(axis=1)).sum())} displacements "
                         "that are not finite")
    return u


def deformation_gradient(field, points: np.ndarray, step: float) -> np.ndarray:
    """F = I + ∂u/∂x at each point (k, 3, 3), by central differences of half-width
    ``step``: F_ij = δ_ij + (u_i(x + h e_j) − u_i(x − h e_j)) / 2h (one call of the field)."""
    points = np.asarray(points, float).reshape(-1, 3)
    offsets = step * np.eye(3)
    probes = np.concatenate([points[:, None, :] + offsets, points[:, None, :] - offsets], axis=1)  # (k, 6, 3)
    u = displacements(field, probes.reshape(-1, 3)).reshape(len(points), 6, 3)
    grad = (u[:, :3, :] - u[:, 3:, :]) / (2.0 * step)  # grad[k, j, i] = ∂u_i/∂x_j
    return np.eye(3) + grad.transpose(0, 2, 1)


def moved_normals(F: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Unit normals after the deformation: F⁻ᵀ n / |F⁻ᵀ n| (Nanson's formula)."""
    n = np.linalg.solve(np.transpose(F, (0, 2, 1)), np.asarray(normals, float)[..., None])[..., 0]
    length = np.linalg.norm(n, axis=1, keepdims=True)
    if np.any(length < 1e-12):
        raise InputError("deformation field: folds the surface at a target (its deformation gradient is singular)")
    return n / length


def subdivided_mesh(mesh: trimesh.Trimesh, max_edge: float, points=None,
                    where: str = "deformed design") -> trimesh.Trimesh:
    """The mesh split until no edge is longer than ``max_edge`` (same surface, more
    vertices), with ``points`` on its surface (the target centres) made vertices too
    (``adjust.design.mesh_points``), so that the moved surface passes through each
    moved point exactly. Each face of longest edge L is split about log2(L / max_edge)
    times into 4 each time; a mesh that would exceed the memory limit
    (``adjust.size_limits``) is refused first."""
    if not (np.isfinite(max_edge) and max_edge > 0):
        raise InputError(f"{where}: max_edge must be a positive length, got {max_edge!r}")
    tri = mesh.triangles
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    splits = np.ceil(np.log2(np.maximum(longest / max_edge, 1.0)))
    faces = float(np.sum(4.0 ** splits))
    size_limits.check_size({"the subdivided mesh": BYTES_PER_FACE * faces},
                           f"max_edge = {max_edge!r} splits {len(mesh.faces)} faces into about "
                           f"{size_limits.format_count(faces)}", where)
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge, max_iter=int(splits.max()) + 2)
    if points is not None and len(points):
        from .mesh_points import insert_points
        v, f, _ = insert_points(v, f, points, ON_SURFACE * float(np.ptp(mesh.vertices, axis=0).max()))
    return trimesh.Trimesh(v, f, process=False)


def _moved_markers(field, markers: list, step: float) -> list:
    """Coded markers moved with the surface: centre + u, normal F⁻ᵀ n, up F·up."""
    if not markers:
        return []
    centres = np.array([m["centre"] for m in markers], float)
    F = deformation_gradient(field, centres, step)
    normals = moved_normals(F, [m["normal"] for m in markers])
    up = np.einsum("kij,kj->ki", F, np.array([m["up"] for m in markers], float))
    moved = centres + displacements(field, centres)
    return [{**m, "centre": c, "normal": n, "up": a} for m, c, n, a in zip(markers, moved, normals, up)]


def deformed_design(design, field, max_edge: float | None = None):
    """The design with its object deformed by ``field`` (module docstring).

    Parameters
    ----------
    design : the design (``adjust.design.design_file.Design`` or any dataclass with
        ``object_mesh``, ``targets`` and ``markers``).
    field : callable, (m, 3) object coordinates -> (m, 3) displacements, object units.
    max_edge : the longest edge of the subdivided mesh; default half the target
        diameter, or the field's own ``max_edge`` where that is smaller (a
        :class:`PatchField` needs its patches' rims inside its reach).

    Returns a new design of the same kind: mesh subdivided and displaced, target
    centres displaced, normals turned with the surface; everything else shared.
    """
    t = design.targets
    if max_edge is None:
        max_edge = min(0.5 * t.diameter, float(getattr(field, "max_edge", np.inf)))
    mesh = subdivided_mesh(design.object_mesh, max_edge, t.xyz)
    moved = trimesh.Trimesh(mesh.vertices + displacements(field, mesh.vertices), mesh.faces, process=False)
    step = GRADIENT_STEP * t.diameter
    normals = moved_normals(deformation_gradient(field, t.xyz, step), t.normal)
    targets = replace(t, xyz=t.xyz + displacements(field, t.xyz), normal=normals)
    deformed = replace(design, object_mesh=moved, targets=targets,
                       markers=_moved_markers(field, list(getattr(design, "markers", [])), step))
    deformed.scene_frame_origin = frame_origin(design)
    return deformed


def frame_origin(design) -> np.ndarray:
    """The origin of the renderer's scene frame (``render.scene.scene_origin``): the
    middle of the targets' bounds as designed, or the design's ``scene_frame_origin``.
    A deformed design keeps its undeformed design's, so that the epochs' renders
    round their unmoved parts alike."""
    fixed = getattr(design, "scene_frame_origin", None)
    if fixed is not None:
        return np.asarray(fixed, float)
    xyz = design.targets.xyz
    return 0.5 * (xyz.min(axis=0) + xyz.max(axis=0))


@dataclass(frozen=True)
class PatchField:
    """Targets on small plates that moved: a point within ``reach`` of its nearest
    target moves with that target's displacement, any other point stays. A callable
    deformation field (:func:`patch_field`)."""

    centres: np.ndarray        # (n, 3)
    displacement: np.ndarray   # (n, 3)
    reach: float
    max_edge: float            # the mesh edge that keeps each target's disc on its plate

    def __call__(self, points: np.ndarray) -> np.ndarray:
        from scipy.spatial import cKDTree
        points = np.asarray(points, float).reshape(-1, 3)
        distance, nearest = cKDTree(self.centres).query(points, distance_upper_bound=self.reach)
        within = np.isfinite(distance)
        u = np.zeros_like(points)
        u[within] = self.displacement[nearest[within]]
        return u


def patch_field(centres, displacements, reach: float | None = None, diameter: float | None = None) -> PatchField:
    """A deformation given only at targets: ``displacements`` (n, 3) of the targets at
    ``centres`` (n, 3), zero for those that stay. The surface within ``reach`` (default
    ``PATCH_REACH`` = 0.75 target diameters) of a target moves with it (with its
    nearest target), everything else stays: as if the targets were on small plates
    that moved (a rigid motion of a group of targets: each plate translated by its
    target's displacement; the plates do not turn, so the normals stay).

    ``diameter`` (the target diameter) gives the default reach and ``max_edge`` =
    reach − diameter/2, the longest mesh edge at which every triangle under a target's
    disc lies wholly on its plate (a triangle that straddles the plate's rim is
    stretched between the plate and the surface around it)."""
    centres = np.asarray(centres, float).reshape(-1, 3)
    d = np.asarray(displacements, float)
    if d.shape != centres.shape or not np.isfinite(d).all():
        raise InputError(f"patch_field: displacements must be {centres.shape[0]} finite X, Y, Z triples, one per "
                         f"target centre, got shape {d.shape}")
    if reach is None:
        if diameter is None:
            raise InputError("patch_field: give the reach of the patches or the target diameter")
        reach = PATCH_REACH * float(diameter)
    if not (np.isfinite(reach) and reach > 0):
        raise InputError(f"patch_field: reach must be a positive length, got {reach!r}")
    max_edge = np.inf if diameter is None else float(reach) - 0.5 * float(diameter)
    if max_edge <= 0:
        raise InputError(f"patch_field: reach {reach!r} does not cover the target's disc (diameter {diameter!r})")
    return PatchField(centres, d, float(reach), max_edge)
