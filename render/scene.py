"""The Mitsuba scene of a study: object and obstructions (trimesh -> PLY), circular
targets as thin discs, the flash at the projection centre and optional ambient light.

Target materials (``material``):

* ``retro`` — retro-reflective targets on a dark matte object. A retro-reflector sends
  the flash back towards the camera, so under on-axis illumination the target appears
  uniformly bright, far above the diffuse object; this is modelled as a Lambertian
  *emitting* disc of radiance ``target_radiance`` (the documented approximation: its
  brightness does not fall with incidence angle as a real retro-reflector's does).
* ``printed`` — printed dark dots (reflectance ``dot_reflectance``) on a white matte
  surface (``object_reflectance``), lit by the flash and the ambient light, like the
  calibration sheet of examples/dbat-camcal.

Each disc lies ``offset`` above the surface along its normal so that it is not hidden in
the surface; the truth refers to the disc centre actually rendered (``disc_centres``).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np


def disc_centres(targets, offset: float) -> np.ndarray:
    return targets.xyz + offset * targets.normal


def _mesh_file(mesh, folder: Path, name: str) -> str:
    path = folder / f"{name}.ply"
    mesh.export(path)
    return str(path)


def _disc_transform(mi, centre, normal, radius):
    n = np.asarray(normal, float)
    a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    up = np.cross(n, a)
    up /= np.linalg.norm(up)
    T = mi.ScalarTransform4f().look_at(origin=list(map(float, centre)), target=list(map(float, centre + n)),
                                       up=list(map(float, up)))
    return T @ mi.ScalarTransform4f().scale([radius, radius, 1.0])


MARKER_BORDER = 0.25  # white margin around the black square, as a fraction of its side


def _marker_shape(mi, m, folder: Path) -> dict:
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
    c, n = np.asarray(m["centre"], float), np.asarray(m["normal"], float)
    T = mi.ScalarTransform4f().look_at(origin=list(map(float, c + 1e-4 * n)), target=list(map(float, c + n)),
                                       up=list(map(float, m["up"])))
    return {"type": "rectangle", "to_world": T @ mi.ScalarTransform4f().scale([-h, h, 1.0]),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "bitmap", "filename": str(path),
                                                        "filter_type": "nearest", "raw": True}}}


def scene_dict(design, settings, sensor_props: dict, folder: Path | None = None) -> dict:
    """The scene dictionary for ``mi.load_dict``."""
    import mitsuba as mi
    folder = Path(folder or tempfile.mkdtemp(prefix="kembla-scene-"))
    folder.mkdir(parents=True, exist_ok=True)
    retro = settings.material == "retro"
    obj_refl = settings.object_reflectance if not retro else settings.dark_reflectance
    d = {"type": "scene",
         "integrator": {"type": "direct"},  # emitter and BSDF samples, MIS (ambient light needs both)
         "sensor": sensor_props,
         "object": {"type": "ply", "filename": _mesh_file(design.object_mesh, folder, "object"),
                    "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform", "value": obj_refl}}},
         "flash": {"type": "point", "position": [0.0, 0.0, 0.0],
                   "intensity": {"type": "uniform", "value": settings.flash_intensity}}}
    for k, m in enumerate(design.obstructions):
        d[f"obstruction{k}"] = {"type": "ply", "filename": _mesh_file(m, folder, f"obstruction{k}"),
                                "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform", "value": 0.3}}}
    if settings.ambient > 0:
        d["ambient"] = {"type": "constant", "radiance": {"type": "uniform", "value": settings.ambient}}
    for k, m in enumerate(getattr(design, "markers", [])):
        d[f"marker{k}"] = _marker_shape(mi, m, folder)
    r = 0.5 * design.targets.diameter
    centres = disc_centres(design.targets, settings.offset)
    for k in range(len(centres)):  # one shape per target (a scene description, not pixels)
        shape = {"type": "disk", "to_world": _disc_transform(mi, centres[k], design.targets.normal[k], r)}
        if retro:
            shape["emitter"] = {"type": "area", "radiance": {"type": "uniform", "value": settings.target_radiance}}
            shape["bsdf"] = {"type": "diffuse", "reflectance": {"type": "uniform", "value": 0.0}}
        else:
            shape["bsdf"] = {"type": "diffuse", "reflectance": {"type": "uniform", "value": settings.dot_reflectance}}
        d[f"target{k}"] = shape
    return d
