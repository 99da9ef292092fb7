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


def rim_points(camera, R, X0, centres, normals, radius, n: int = 512) -> np.ndarray:
    """The rim of every disc projected through the lens model point by point: (k, n, 2)
    pixels (exact through distortion, unlike the ellipse of the conic)."""
    e1, e2 = plane_basis(normals)
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    rim = centres[:, None, :] + radius * (np.cos(th)[None, :, None] * e1[:, None, :]
                                          + np.sin(th)[None, :, None] * e2[:, None, :])
    Xc = (rim - X0) @ R.T
    return camera.project(Xc.reshape(-1, 3)).reshape(len(centres), n, 2)


def area_centroid(rim: np.ndarray) -> np.ndarray:
    """Area centroid (k, 2) of the polygons ``rim`` (k, n, 2) (shoelace formula; error
    O(n⁻²)): what a perfect centroid of a uniform target image measures. Under strong
    distortion it differs from the distorted ellipse centre by a second-order term,
    about ½ ∂²Δ · ρ²/4 for an image of radius ρ."""
    x, y = rim[..., 0], rim[..., 1]
    xn, yn = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum(axis=1)
    return np.stack([((x + xn) * cross).sum(axis=1) / (6 * area), ((y + yn) * cross).sum(axis=1) / (6 * area)], 1)


def _smallest_singular_vector(A: np.ndarray) -> np.ndarray:
    """The right singular vector of each (n, 6) design matrix's smallest singular value
    (the thin SVD: the left vectors of a 512-point rim are not needed)."""
    return np.linalg.svd(A, full_matrices=False)[2][:, -1, :]


def rim_ellipse_shape(rim: np.ndarray):
    """Centre (k, 2) and shape (k, 2, 2) of the least-squares ellipse through the rim
    points: (p − c)ᵀ M (p − c) = 1 (the conic of :func:`rim_ellipse_centre`)."""
    m = rim.mean(axis=1, keepdims=True)
    x, y = (rim - m)[..., 0], (rim - m)[..., 1]
    A = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=2)
    a, b, c, d, e, f = np.moveaxis(_smallest_singular_vector(A), 1, 0)
    det = 4 * a * c - b * b
    x0, y0 = (b * e - 2 * c * d) / det, (b * d - 2 * a * e) / det
    F0 = a * x0 * x0 + b * x0 * y0 + c * y0 * y0 + d * x0 + e * y0 + f
    M = np.stack([np.stack([a, 0.5 * b], -1), np.stack([0.5 * b, c], -1)], -2) / (-F0)[:, None, None]
    return m[:, 0, :] + np.stack([x0, y0], axis=1), M


def rim_ellipse_centre(rim: np.ndarray) -> np.ndarray:
    """Centre (k, 2) of the least-squares ellipse through the rim points: what an
    ellipse fitted to the image's edge (or a template of a uniform ellipse) measures.
    The conic a x² + b xy + c y² + d x + e y + f = 0 is the smallest right singular
    vector of the points' design matrix, in coordinates about each rim's mean."""
    m = rim.mean(axis=1, keepdims=True)
    x, y = (rim - m)[..., 0], (rim - m)[..., 1]
    A = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=2)
    a, b, c, d, e, _ = np.moveaxis(_smallest_singular_vector(A), 1, 0)
    det = 4 * a * c - b * b
    return m[:, 0, :] + np.stack([(b * e - 2 * c * d) / det, (b * d - 2 * a * e) / det], axis=1)


def disc_mesh(centres, normals, radius, rings: int = 16, sectors: int = 64):
    """Each disc cut into triangles: world vertices (k, v, 3) on equal-area rings and the
    triangles' vertex indices (t, 3)."""
    e1, e2 = plane_basis(normals)
    r = radius * np.sqrt(np.arange(1, rings + 1) / rings)
    th = np.linspace(0.0, 2 * np.pi, sectors, endpoint=False)
    ring = (r[:, None, None] * np.stack([np.cos(th), np.sin(th)], -1)[None]).reshape(-1, 2)
    local = np.concatenate([[[0.0, 0.0]], ring])
    j = np.arange(sectors)
    jn = (j + 1) % sectors
    fan = np.stack([np.zeros(sectors, int), 1 + j, 1 + jn], 1)
    i = np.arange(rings - 1)[:, None]
    a0, b0 = 1 + i * sectors, 1 + (i + 1) * sectors
    quads = np.concatenate([np.stack(np.broadcast_arrays(a0 + j, b0 + j, b0 + jn), -1),
                            np.stack(np.broadcast_arrays(a0 + j, b0 + jn, a0 + jn), -1)], axis=1).reshape(-1, 3)
    world = centres[:, None, :] + local[None, :, :1] * e1[:, None, :] + local[None, :, 1:] * e2[:, None, :]
    return world, np.concatenate([fan, quads])


def weighted_centroid(camera, R, X0, centres, normals, radius, weight) -> np.ndarray:
    """Radiance-weighted image centroid (k, 2) px of each disc: its triangles
    (:func:`disc_mesh`) projected through the lens model, each weighted by its image
    area times ``weight(points (k, t, 3), normals (k, 3)) -> (k, t)`` at its centre;
    with a uniform weight, the area centroid (O(h²))."""
    world, tri = disc_mesh(centres, normals, radius)
    uv = camera.project(((world - X0) @ R.T).reshape(-1, 3)).reshape(len(centres), -1, 2)
    p = uv[:, tri]                                               # (k, t, 3, 2)
    area = 0.5 * np.abs((p[:, :, 1, 0] - p[:, :, 0, 0]) * (p[:, :, 2, 1] - p[:, :, 0, 1])
                        - (p[:, :, 2, 0] - p[:, :, 0, 0]) * (p[:, :, 1, 1] - p[:, :, 0, 1]))
    w = area * weight(world[:, tri].mean(axis=2), normals)
    with np.errstate(invalid="ignore", divide="ignore"):  # a disc turned away has no weight: NaN
        return np.einsum("kt,kta->ka", w, p.mean(axis=2)) / w.sum(axis=1)[:, None]


def flash_shading(X0, exponent: float):
    """The relative radiance of retro-reflective targets under a flash at the projection
    centre X0, as a weight for :func:`weighted_centroid`: R_A ∝ cos^k β with the entrance
    angle β equal to the viewing angle, and L = R_A E⊥ / cos θ_v with E⊥ ∝ 1/d², so
    L ∝ cos^(k−1) θ / d² (render.retro_sheeting)."""
    def weight(points, normals):
        v = X0 - points
        d2 = np.einsum("kta,kta->kt", v, v)
        cos = np.einsum("kta,ka->kt", v, normals) / np.sqrt(d2)
        return np.maximum(cos, 0.0) ** (exponent - 1.0) / d2
    return weight


#: what each kind of centre estimator measures of a target's image
ESTIMATED_CENTRE = {"area": area_centroid, "ellipse": rim_ellipse_centre}


def measured_centres(camera, R, X0, centres, normals, radius, kind: str = "area",
                     flash_shading_exponent: float | None = None) -> np.ndarray:
    """The image point a perfect estimator of ``kind`` (``area``: centroids; ``ellipse``:
    edge and template fits) measures for each disc (k, 2) pixels. With
    ``flash_shading_exponent`` k, a centroid measures the radiance-weighted centroid of
    retro targets lit by a flash at the camera (:func:`flash_shading`): brighter on
    their nearer, more head-on side."""
    if kind == "area" and flash_shading_exponent is not None:
        return weighted_centroid(camera, R, X0, centres, normals, radius, flash_shading(X0, flash_shading_exponent))
    return ESTIMATED_CENTRE[kind](rim_points(camera, R, X0, centres, normals, radius))
