"""Exact truth of every target image: the projected disc centre and the centre of its
image ellipse (``adjust.target_image``: conic, then the lens model), their difference
(the eccentricity), and the exact area centroid of the distorted image.
"""

from __future__ import annotations

import numpy as np

from kembla.adjust.design.visibility import REASONS
from kembla.adjust.target_image import area_centroid, rim_ellipse_centre, rim_points, target_images, weighted_centroid


def target_truth(camera, R, X0, centres, normals, radius):
    """Projected centre, ellipse centre and semi-axes (pixels): ``adjust.target_image``."""
    return target_images(camera, R, X0, centres, normals, radius)


def image_centroid(camera, R, X0, centres, normals, radius, n: int = 512):
    """Exact area centroid (pixels) of each disc's image through the lens model
    (``adjust.target_image.area_centroid`` of the rim projected point by point)."""
    return area_centroid(rim_points(camera, R, X0, centres, normals, radius, n))


def rim_ellipse(camera, R, X0, centres, normals, radius, n: int = 512):
    """Centre (pixels) of the ellipse fitted to each disc's exact distorted rim
    (``adjust.target_image.rim_ellipse_centre``)."""
    return rim_ellipse_centre(rim_points(camera, R, X0, centres, normals, radius, n))


def intensity_centroid(camera, R, X0, centres, normals, radius, radiance):
    """Radiance-weighted image centroid (pixels) of each disc: what a perfect
    intensity-weighted centroid of the rendered image measures, shading included
    (``adjust.target_image.weighted_centroid``; ``radiance(points (k, m, 3), normals
    (k, 3)) -> (k, m)``, world points)."""
    return weighted_centroid(camera, R, X0, centres, normals, radius, radiance)


def retro_radiance(sheeting, camera_position, flash_position, intensity: float = 1.0):
    """Radiance of retro-reflective sheeting seen from ``camera_position`` under a point
    flash (``render.retro_sheeting``): R_A(α, β) · I / d² / cos θ_v. A function for
    :func:`intensity_centroid`."""
    def radiance(points, normals):
        v = camera_position - points
        ell = flash_position - points
        dv, dl = np.linalg.norm(v, axis=-1), np.linalg.norm(ell, axis=-1)
        cos_v = np.einsum("kma,ka->km", v, normals) / dv
        cos_b = np.einsum("kma,ka->km", ell, normals) / dl
        alpha = np.degrees(2 * np.arcsin(np.clip(0.5 * np.linalg.norm(v / dv[..., None] - ell / dl[..., None], axis=-1),
                                                 0, 1)))
        beta = np.degrees(np.arccos(np.clip(np.sqrt(np.maximum(cos_v * cos_b, 0)), -1, 1)))  # as the BSDF: symmetric
        return sheeting.coefficient_of_retroreflection(alpha, beta) * intensity / dl**2 / cos_v
    return radiance


def printed_signal(settings, flash_position):
    """The dark signal of a printed dot, (ρ_paper − ρ_dot)/π · E: what a centroid with a
    subtracted (not divided) background weights, E the irradiance of the flash and the
    ambient light (an unoccluded surface). A function for :func:`intensity_centroid`."""
    def signal(points, normals):
        ell = flash_position - points
        dl = np.linalg.norm(ell, axis=-1)
        cos_b = np.maximum(np.einsum("kma,ka->km", ell, normals) / dl, 0.0)
        E = settings.flash_intensity * cos_b / dl**2 + np.pi * settings.ambient
        return (settings.object_reflectance - settings.dot_reflectance) / np.pi * E
    return signal


def target_signal(settings, camera_position, flash_position):
    """The signal of a target the renderer draws, as a weight over its surface."""
    from .scene import surface_materials
    if settings.material == "retro":
        return retro_radiance(surface_materials(settings).retro, camera_position, flash_position,
                              settings.flash_intensity)
    return printed_signal(settings, flash_position)


def truth_rows(image_id, point_ids, proj, ell, axes_px, vis_reason, incidence, saturated, centroid, rim, intensity):
    """Rows of truth/targets.csv for one image (its columns in docs/render.md)."""
    return {
        "image": np.full(len(point_ids), image_id, dtype=object), "point": np.asarray(point_ids, dtype=object),
        "proj_u": proj[:, 0], "proj_v": proj[:, 1], "ellipse_u": ell[:, 0], "ellipse_v": ell[:, 1],
        "ecc_u": ell[:, 0] - proj[:, 0], "ecc_v": ell[:, 1] - proj[:, 1],
        "visible": (vis_reason == 0).astype(int), "reason": np.array([REASONS[r] for r in vis_reason], dtype=object),
        "radius_px": np.sqrt(axes_px[:, 0] * axes_px[:, 1]), "incidence_deg": incidence,
        "semi_major_px": axes_px[:, 0], "semi_minor_px": axes_px[:, 1], "saturated": saturated.astype(int),
        "centroid_u": centroid[:, 0], "centroid_v": centroid[:, 1], "rim_ellipse_u": rim[:, 0],
        "rim_ellipse_v": rim[:, 1], "intensity_u": intensity[:, 0], "intensity_v": intensity[:, 1],
    }
