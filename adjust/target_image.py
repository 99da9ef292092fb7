"""Where a circular target images: the projected centre of the disc and the centre of
its image ellipse, both through the lens model; their difference is the eccentricity
(the bias a perfect centre measurement still has). Used by the renderer for the truth
and by the measurement for its optional eccentricity correction.

The image of a circle under a pinhole is the conic A = M⁻ᵀ diag(1, 1, −r²) M⁻¹ with
M = diag(−c, −c, 1) R [e1 e2 (C − X0)] the homography from the disc plane to ideal
image coordinates; its centre solves A₂₂ x = −a (a the last column) and is then taken
through the lens model (``Camera.measured_from_ideal``) into pixels.
"""

from __future__ import annotations

import numpy as np


def plane_basis(normals: np.ndarray):
    a = np.where(np.abs(normals[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(normals, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(normals, e1)


def target_images(camera, R, X0, centres, normals, radius):
    """Per target: projected centre (u, v), ellipse centre (u, v) and the ellipse's
    semi-axes (px, largest first) in image (R, X0) of ``camera``."""
    Xc = (centres - X0) @ R.T
    proj = camera.project(Xc)
    e1, e2 = plane_basis(normals)
    cols = np.stack([e1 @ R.T, e2 @ R.T, Xc], axis=2)  # (n, 3, 3): R e1, R e2, R (C - X0)
    M = np.diag([-camera.c, -camera.c, 1.0]) @ cols
    Mi = np.linalg.inv(M)
    Q = np.diag([1.0, 1.0, -radius**2])
    A = np.swapaxes(Mi, 1, 2) @ Q @ Mi
    A2 = A[:, :2, :2]
    centre = -np.linalg.solve(A2, A[:, :2, 2][..., None])[..., 0]  # ideal, relative to the pp
    k = np.einsum("ka,kab,kb->k", centre, A2, centre) - A[:, 2, 2]
    w = np.linalg.eigvalsh(A2)
    axes_mm = np.sqrt(np.abs(k[:, None] / w))
    x, y = camera.measured_from_ideal(centre[:, 0], centre[:, 1])
    ell = np.stack(camera.image_to_pixel(x, y), axis=1)
    axes_px = axes_mm / camera.pixel_pitch_mm[0]
    return proj, ell, np.sort(axes_px, axis=1)[:, ::-1]
