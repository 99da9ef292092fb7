"""Exact truth of every target image: the projected disc centre and the centre of its
image ellipse (``adjust.target_image``: conic, then the lens model), their difference
(the eccentricity), and the exact area centroid of the distorted image.
"""

from __future__ import annotations

import numpy as np

from adjust.design.visibility import REASONS
from adjust.target_image import plane_basis, target_images


def target_truth(camera, R, X0, centres, normals, radius):
    """Projected centre, ellipse centre and semi-axes (pixels): ``adjust.target_image``."""
    return target_images(camera, R, X0, centres, normals, radius)


def image_centroid(camera, R, X0, centres, normals, radius, n: int = 512):
    """Exact area centroid (pixels) of each disc's image through the lens model: the
    disc rim is projected and distorted point by point and the polygon's centroid taken
    (shoelace formula; error O(n⁻²)). Under strong distortion it differs from the
    distorted ellipse centre by a second-order term, about ½ ∂²Δ · ρ²/4 for an image of
    radius ρ: what a perfect centroid of the rendered image measures."""
    e1, e2 = plane_basis(normals)
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    rim = centres[:, None, :] + radius * (np.cos(th)[None, :, None] * e1[:, None, :]
                                          + np.sin(th)[None, :, None] * e2[:, None, :])
    Xc = (rim - X0) @ R.T
    uv = camera.project(Xc.reshape(-1, 3)).reshape(len(centres), n, 2)
    x, y = uv[..., 0], uv[..., 1]
    xn, yn = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum(axis=1)
    cx = ((x + xn) * cross).sum(axis=1) / (6 * area)
    cy = ((y + yn) * cross).sum(axis=1) / (6 * area)
    return np.stack([cx, cy], axis=1)


def truth_rows(image_id, point_ids, proj, ell, axes_px, vis_reason, incidence, saturated, centroid):
    """Rows of truth/targets.csv for one image (columns of ../shared/DESIGN.md plus
    semi-axes and saturation)."""
    return {
        "image": np.full(len(point_ids), image_id, dtype=object), "point": np.asarray(point_ids, dtype=object),
        "proj_u": proj[:, 0], "proj_v": proj[:, 1], "ellipse_u": ell[:, 0], "ellipse_v": ell[:, 1],
        "ecc_u": ell[:, 0] - proj[:, 0], "ecc_v": ell[:, 1] - proj[:, 1],
        "visible": (vis_reason == 0).astype(int), "reason": np.array([REASONS[r] for r in vis_reason], dtype=object),
        "radius_px": np.sqrt(axes_px[:, 0] * axes_px[:, 1]), "incidence_deg": incidence,
        "semi_major_px": axes_px[:, 0], "semi_minor_px": axes_px[:, 1], "saturated": saturated.astype(int),
        "centroid_u": centroid[:, 0], "centroid_v": centroid[:, 1],
    }
