"""Baarda's S-transformation of object-point coordinates onto chosen datum points.

Coordinates estimated from image observations alone are determined up to a rigid
motion (and a scale when no distance is observed). Written as an infinitesimal motion
θ of the points, a vector x of coordinates (or of coordinate differences) in one datum
becomes ``x + G θ`` in another, with G (3n, 6|7) the displacement of every point under
the unit motions (Marshall 1989 §8.2; Caspary 1987 §5). The S-transformation onto the
datum points B,

    S = I − G (Gᵀ E G)⁻¹ Gᵀ E,        x' = S x,    Q' = S Q Sᵀ,

with E the diagonal selector of the coordinates of B, removes from x the motion that
fits B best in the least-squares sense: afterwards Gᵀ E x' = 0 (inner constraints over
B) and S G = 0, so every datum gives the same x' and Q'. Q' is formed from
H = (Gᵀ E G)⁻¹ Gᵀ E as ``Q − G (H Q) − (H Q)ᵀ Gᵀ + G (H Q Hᵀ) Gᵀ``: products with the
k = 6 or 7 columns of G only, never the (3n, 3n) S.
"""

from __future__ import annotations

import numpy as np

from .datum import _motion


def datum_basis(xyz: np.ndarray, scale: bool, centre: np.ndarray | None = None) -> np.ndarray:
    """G (3n, 6|7): the displacements of the points ``xyz`` (n, 3) under three unit
    translations, three infinitesimal rotations about ``centre`` (default the points'
    centroid) and, with ``scale``, a scale change about it (Marshall 1989 §8.2,
    ``adjust.datum._motion``), each column normalised to unit length. The column
    space, which alone matters to the S-transformation, does not depend on the centre."""
    xyz = np.asarray(xyz, dtype=float)
    centre = xyz.mean(axis=0) if centre is None else np.asarray(centre, dtype=float)
    G = _motion(xyz, centre, scale).reshape(3 * len(xyz), 7)[:, :7 if scale else 6]
    norms = np.linalg.norm(G, axis=0)
    return G / np.where(norms > 0, norms, 1.0)


def datum_mask(datum_points, n: int) -> np.ndarray:
    """(n,) bool of the datum points, from a bool mask (n,) or indices."""
    sel = np.asarray(datum_points)
    if sel.dtype == bool:
        if sel.shape != (n,):
            raise ValueError(f"datum_points: a mask must have one entry per point ({n}), got shape {sel.shape}")
        return sel.copy()
    sel = sel.astype(int).ravel()
    if len(sel) and (sel.min() < -n or sel.max() >= n):
        raise ValueError(f"datum_points: indices must lie in 0..{n - 1}")
    mask = np.zeros(n, bool)
    mask[sel] = True
    return mask


def check_datum_points(xyz: np.ndarray, mask: np.ndarray) -> None:
    """Refuse (ValueError) datum points that cannot fix a rigid motion: fewer than three,
    or all on one line (a rotation about it would stay free)."""
    pts = np.asarray(xyz, float)[mask]
    if len(pts) < 3:
        raise ValueError(f"datum_points: an S-transformation needs at least 3 points not on one line, got {len(pts)}")
    spread = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if spread[1] <= 1e-9 * max(spread[0], 1e-300):
        raise ValueError(f"datum_points: the {len(pts)} datum points lie on one line; "
                         "a rotation about it is not fixed")


def s_matrix_parts(xyz: np.ndarray, mask: np.ndarray, scale: bool) -> tuple[np.ndarray, np.ndarray]:
    """(G, H) with S = I − G H: G (3n, k) from :func:`datum_basis` about the datum
    points' centroid, H = (Gᵀ E G)⁻¹ Gᵀ E (k, 3n), zero in the columns of the other points."""
    xyz = np.asarray(xyz, float)
    check_datum_points(xyz, mask)
    G = datum_basis(xyz, scale, centre=xyz[mask].mean(axis=0))
    rows = np.repeat(mask, 3)
    Gb = G[rows]
    H = np.zeros((G.shape[1], G.shape[0]))
    H[:, rows] = np.linalg.solve(Gb.T @ Gb, Gb.T)
    return G, H


def s_transform(x: np.ndarray, Q: np.ndarray | None, xyz: np.ndarray, datum_points,
                scale: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """Baarda's S-transformation onto ``datum_points`` (module docstring).

    ``x``: (3n,) or (n, 3) coordinates relative to an approximation, or differences of
    coordinates, returned in the same shape; ``Q``: their (3n, 3n) cofactors (None: x
    alone); ``xyz`` (n, 3): the approximate coordinates G is formed at; ``datum_points``:
    bool mask (n,) or indices; ``scale``: the datum includes a scale (seven motions).
    Returns (S x, S Q Sᵀ). Raises ValueError for fewer than three datum points or
    collinear ones."""
    xyz = np.asarray(xyz, float)
    n = len(xyz)
    x = np.asarray(x, float)
    if x.size != 3 * n:
        raise ValueError(f"x: expected {3 * n} values (3 per point), got {x.size}")
    G, H = s_matrix_parts(xyz, datum_mask(datum_points, n), scale)
    x_out = transform_vector(G, H, x.reshape(-1)).reshape(x.shape)
    if Q is None:
        return x_out, None
    Q = np.asarray(Q, float)
    if Q.shape != (3 * n, 3 * n):
        raise ValueError(f"Q: expected shape ({3 * n}, {3 * n}), got {Q.shape}")
    return x_out, transform_cofactors(G, H, Q)


def transform_cofactors(G: np.ndarray, H: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """S Q Sᵀ for S = I − G H (:func:`s_matrix_parts`), as
    ``Q − G (H Q) − (H Q)ᵀ Gᵀ + G (H Q Hᵀ) Gᵀ``, symmetrised."""
    HQ = H @ Q
    GHQ = G @ HQ
    out = Q - GHQ - GHQ.T + G @ (HQ @ H.T) @ G.T
    return 0.5 * (out + out.T)


def transform_vector(G: np.ndarray, H: np.ndarray, x: np.ndarray) -> np.ndarray:
    """S x = x − G (H x) for x (3n,)."""
    return x - G @ (H @ x)
