"""Exact truth of every target image: where the disc centre projects, where the centre
of its image ellipse lies, and the difference (the eccentricity a perfect centroid
still has).

The image of a circle under a pinhole is the conic A = M⁻ᵀ diag(1, 1, −r²) M⁻¹ with
M = diag(−c, −c, 1) R [e1 e2 (C − X0)] the homography from the disc plane to ideal
image coordinates; its centre solves A₂₂ x = −a (a the last column). The centre is then
taken through the lens model (``Camera.measured_from_ideal``) into pixels, as the
projected disc centre is.
"""

from __future__ import annotations

import numpy as np

from adjust.design.visibility import REASONS


def _plane_basis(n):
    a = np.where(np.abs(n[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(n, e1)


def target_truth(camera, R, X0, centres, normals, radius):
    """Per target: projected centre (u, v), ellipse centre (u, v), semi-axes (px),
    all in pixels of ``camera`` for the image (R, X0)."""
    Xc = (centres - X0) @ R.T
    proj = camera.project(Xc)
    e1, e2 = _plane_basis(normals)
    cols = np.stack([e1 @ R.T, e2 @ R.T, Xc], axis=2)  # (n, 3, 3): R e1, R e2, R (C - X0)
    M = np.diag([-camera.c, -camera.c, 1.0]) @ cols
    Mi = np.linalg.inv(M)
    Q = np.diag([1.0, 1.0, -radius**2])
    A = np.swapaxes(Mi, 1, 2) @ Q @ Mi
    A2 = A[:, :2, :2]
    centre = -np.linalg.solve(A2, A[:, :2, 2][..., None])[..., 0]  # ideal, relative to the pp
    # semi-axes of the ideal ellipse (mm): x'A2x = k with k = c0'A2c0 - A33
    k = np.einsum("ka,kab,kb->k", centre, A2, centre) - A[:, 2, 2]
    w = np.linalg.eigvalsh(A2)
    axes_mm = np.sqrt(np.abs(k[:, None] / w))
    x, y = camera.measured_from_ideal(centre[:, 0], centre[:, 1])
    ell = np.stack(camera.image_to_pixel(x, y), axis=1)
    axes_px = axes_mm / camera.pixel_pitch_mm[0]
    return proj, ell, np.sort(axes_px, axis=1)[:, ::-1]


def image_centroid(camera, R, X0, centres, normals, radius, n: int = 512):
    """Exact area centroid (pixels) of each disc's image through the lens model: the
    disc rim is projected and distorted point by point and the polygon's centroid taken
    (shoelace formula; error O(n⁻²)). Under strong distortion it differs from the
    distorted ellipse centre by a second-order term, about ½ ∂²Δ · ρ²/4 for an image of
    radius ρ: what a perfect centroid of the rendered image measures."""
    e1, e2 = _plane_basis(normals)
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
