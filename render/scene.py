"""The Mitsuba scene of a study: the object (trimesh -> PLY) with its targets drawn on
its surface (``render.target_surface``), obstructions, coded markers, the flash at the
projection centre and optional ambient light.

Target materials (``material``):

* ``retro`` — retro-reflective sheeting on a dark matte object: a retro lobe around the
  direction back to the flash, falling off with the entrance angle
  (``render.retro_sheeting``, fitted to ASTM D4956);
* ``printed`` — printed dark dots (reflectance ``dot_reflectance``) on a white matte
  surface (``object_reflectance``), lit by the flash and the ambient light, like the
  calibration sheet of examples/dbat-camcal.

Everything is placed in a frame shifted by ``origin`` (the centre of the targets), so
that float32 keeps its precision on objects far from the world origin.

Meshes keep flat faces flat: they are split at creases sharper than 30° and written with
vertex normals, so a box renders with its face normals and a cylinder smooth.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

CREASE_DEG = 30.0      # faces meeting at a sharper angle are shaded apart
MARKER_HEIGHT = 2e-5   # coded markers over the surface (scene units): below Mitsuba's ray
                       # epsilon of at least 8.9e-5, so that no shadow ray starts under one


def scene_origin(design) -> np.ndarray:
    """The world point at the scene frame's origin: the middle of the targets' bounds,
    or the design's own ``scene_frame_origin`` where it has one (a deformed design,
    ``adjust.design.deformed.frame_origin``, keeps the frame of the design it came
    from, so that float32 rounds the unmoved parts of both epochs alike and renders
    them to the same pixels)."""
    from kembla.adjust.design.deformed import frame_origin
    return frame_origin(design)


def _mesh_file(mesh, folder: Path, name: str, origin) -> str:
    """The mesh in the scene frame as PLY with vertex normals; creases split
    (``trimesh.graph.smooth_shade``), so that flat faces keep their own normal."""
    import trimesh
    m = mesh.copy()
    m.apply_translation(-np.asarray(origin, float))
    shaded = trimesh.graph.smooth_shade(m, angle=np.radians(CREASE_DEG), facet_minarea=None)
    path = folder / f"{name}.ply"
    path.write_bytes(trimesh.exchange.ply.export_ply(shaded, vertex_normal=True))
    return str(path)


MARKER_BORDER = 0.25  # white margin around the black square, as a fraction of its side


def _marker_shape(mi, m, folder: Path, origin) -> dict:
    """A coded marker: a rectangle with the AprilTag 36h11 image as its reflectance. With
    to_world = look_at(c, c + n, up) @ scale(-h, h, 1) the image is not mirrored (checked
    by detection in tests/test_measure.py)."""
    import cv2
    side = 240
    tag = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11),
                                        int(m["id"]), side)
    pad = int(round(MARKER_BORDER * side))
    img = np.full((side + 2 * pad, side + 2 * pad), 255, np.uint8)
    img[pad:pad + side, pad:pad + side] = tag
    path = folder / f"marker{int(m['id'])}.png"
    cv2.imwrite(str(path), img)
    h = 0.5 * m["size"] * (1 + 2 * MARKER_BORDER)
    c, n = np.asarray(m["centre"], float) - origin, np.asarray(m["normal"], float)
    T = mi.ScalarTransform4f().look_at(origin=list(map(float, c + MARKER_HEIGHT * n)), target=list(map(float, c + n)),
                                       up=list(map(float, m["up"])))
    return {"type": "rectangle", "to_world": T @ mi.ScalarTransform4f().scale([-h, h, 1.0]),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "bitmap", "filename": str(path),
                                                        "filter_type": "nearest", "raw": True}}}


def surface_materials(settings):
    """The object's materials from ``[render]`` (``render.target_surface``)."""
    from .retro_sheeting import RetroSheeting
    from .target_surface import SurfaceMaterials
    retro = settings.material == "retro"
    return SurfaceMaterials(settings.material, settings.dark_reflectance if retro else settings.object_reflectance,
                            settings.dot_reflectance, settings.ring_reflectance,
                            RetroSheeting(coefficient=settings.retro_coefficient))


def scene_dict(design, settings, sensor_props: dict, folder: Path | None = None, key: str = "default",
               origin=None) -> dict:
    """The scene dictionary for ``mi.load_dict``: everything in the frame shifted by
    ``origin`` (default :func:`scene_origin`); the object's targets registered under
    ``key`` for its ``kembla_targets`` BSDF."""
    import mitsuba as mi
    from . import target_surface
    folder = Path(folder or tempfile.mkdtemp(prefix="kembla-scene-"))
    folder.mkdir(parents=True, exist_ok=True)
    origin = scene_origin(design) if origin is None else np.asarray(origin, float)
    t = design.targets
    core = 0.5 * t.diameter
    outer = max(core, 0.5 * settings.ring_diameter)
    target_surface.register()
    target_surface.register_surface(key, target_surface.target_layout(t.xyz - origin, t.normal, core, outer),
                                    surface_materials(settings))
    d = {"type": "scene",
         "integrator": {"type": "direct"},  # emitter and BSDF samples, MIS (ambient light needs both)
         "sensor": sensor_props,
         "object": {"type": "ply", "filename": _mesh_file(design.object_mesh, folder, "object", origin),
                    "bsdf": {"type": "kembla_targets", "key": key}},
         "flash": {"type": "point", "position": [0.0, 0.0, 0.0],
                   "intensity": {"type": "uniform", "value": settings.flash_intensity}}}
    for k, m in enumerate(design.obstructions):
        d[f"obstruction{k}"] = {"type": "ply", "filename": _mesh_file(m, folder, f"obstruction{k}", origin),
                                "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform", "value": 0.3}}}
    if settings.ambient > 0:
        d["ambient"] = {"type": "constant", "radiance": {"type": "uniform", "value": settings.ambient}}
    for k, m in enumerate(getattr(design, "markers", [])):
        d[f"marker{k}"] = _marker_shape(mi, m, folder, origin)
    return d
