"""Exact truth of every target image: the projected disc centre and the centre of its
image ellipse (``adjust.target_image``: conic, then the lens model), their difference
(the eccentricity), and the exact area centroid of the distorted image.
"""

from __future__ import annotations

import numpy as np

from adjust.design.visibility import REASONS
from adjust.target_image import area_centroid, plane_basis, rim_ellipse_centre, rim_points, target_images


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


def intensity_centroid(camera, R, X0, centres, normals, radius, radiance, rings: int = 24, sectors: int = 96):
    """Radiance-weighted image centroid (pixels) of each disc: what a perfect
    intensity-weighted centroid of the rendered image measures, shading included.

    The disc is cut into a polar mesh of triangles; each is projected through the lens
    model and weighted by its image area times ``radiance`` at its centre
    (``radiance(points (k, m, 3), normals (k, 3)) -> (k, m)``, world points). With a
    uniform radiance this is the area centroid (O(h²))."""
    e1, e2 = plane_basis(normals)
    r = radius * np.sqrt(np.arange(1, rings + 1) / rings)  # equal-area rings
    th = np.linspace(0.0, 2 * np.pi, sectors, endpoint=False)
    local = np.concatenate([[[0.0, 0.0]], (r[:, None, None] * np.stack([np.cos(th), np.sin(th)], -1)[None]).reshape(-1, 2)])
    tri = [(0, 1 + j, 1 + (j + 1) % sectors) for j in range(sectors)]  # the inner fan
    for i in range(rings - 1):  # a loop over rings (mesh set-up, not pixels)
        a0, b0 = 1 + i * sectors, 1 + (i + 1) * sectors
        for j in range(sectors):
            jn = (j + 1) % sectors
            tri += [(a0 + j, b0 + j, b0 + jn), (a0 + j, b0 + jn, a0 + jn)]
    tri = np.array(tri)
    world = centres[:, None, :] + local[None, :, :1] * e1[:, None, :] + local[None, :, 1:] * e2[:, None, :]
    uv = camera.project(((world - X0) @ R.T).reshape(-1, 3)).reshape(len(centres), -1, 2)
    p = uv[:, tri]                                               # (k, t, 3, 2)
    area = 0.5 * np.abs((p[:, :, 1, 0] - p[:, :, 0, 0]) * (p[:, :, 2, 1] - p[:, :, 0, 1])
                        - (p[:, :, 2, 0] - p[:, :, 0, 0]) * (p[:, :, 1, 1] - p[:, :, 0, 1]))
    w = area * radiance(world[:, tri].mean(axis=2), normals)
    return np.einsum("kt,kta->ka", w, p.mean(axis=2)) / w.sum(axis=1)[:, None]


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


def truth_rows(image_id, point_ids, proj, ell, axes_px, vis_reason, incidence, saturated, centroid, rim):
    """Rows of truth/targets.csv for one image (columns of ../shared/DESIGN.md plus
    semi-axes and saturation)."""
    return {
        "image": np.full(len(point_ids), image_id, dtype=object), "point": np.asarray(point_ids, dtype=object),
        "proj_u": proj[:, 0], "proj_v": proj[:, 1], "ellipse_u": ell[:, 0], "ellipse_v": ell[:, 1],
        "ecc_u": ell[:, 0] - proj[:, 0], "ecc_v": ell[:, 1] - proj[:, 1],
        "visible": (vis_reason == 0).astype(int), "reason": np.array([REASONS[r] for r in vis_reason], dtype=object),
        "radius_px": np.sqrt(axes_px[:, 0] * axes_px[:, 1]), "incidence_deg": incidence,
        "semi_major_px": axes_px[:, 0], "semi_minor_px": axes_px[:, 1], "saturated": saturated.astype(int),
        "centroid_u": centroid[:, 0], "centroid_v": centroid[:, 1], "rim_ellipse_u": rim[:, 0],
        "rim_ellipse_v": rim[:, 1],
    }
