"""The one rotation convention of kembla.

Orientation is stored as ``R_cam_world`` (3x3), mapping world vectors into the camera
frame: ``Xc = R_cam_world @ (X - X0)``. The camera frame has x right, y up and the
camera looking along -z (Marshall 1989 eq. 2.11). The solver updates a rotation by a
small rotation vector δθ expressed in the camera frame::

    R_new = exp([δθ]×) R_old

Angles are read and written only at the edges, in two forms:

* omega-phi-kappa (sequential rotations about the world X, then Y, then Z axes,
  ``R = R3(κ) R2(φ) R1(ω)`` with R1, R2, R3 the "passive" rotation matrices used in
  aerial photogrammetry, Faig (1976) ch. 2);
* Marshall's azimuth-tilt-kappa, ``M = Mκ Mθ Mα`` (Marshall 1989 eq. 2.5-2.9).
"""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """The cross-product matrix [v]× of vectors (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    return np.stack([
        np.stack([z, -v[..., 2], v[..., 1]], axis=-1),
        np.stack([v[..., 2], z, -v[..., 0]], axis=-1),
        np.stack([-v[..., 1], v[..., 0], z], axis=-1),
    ], axis=-2)


def rotation_from_vector(theta: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: exp([θ]×) for rotation vectors (..., 3)."""
    theta = np.asarray(theta, dtype=float)
    angle = np.linalg.norm(theta, axis=-1)[..., None, None]
    K = skew(theta)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0 - angle**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def vector_from_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation vector θ with exp([θ]×) = R, for R (..., 3, 3); |θ| ≤ π."""
    R = np.asarray(R, dtype=float)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    sin = np.sin(angle)
    small = sin < 1e-6
    near_pi = small & (cos < 0)
    scale = np.where(small, 0.5 * (1 + angle**2 / 6.0), angle / (2.0 * np.where(small, 1.0, sin)))
    theta = w * scale[..., None]
    if np.any(near_pi):  # rotation by ~π: axis from the largest column of R + I
        Rp = R[near_pi] + np.eye(3)
        col = np.argmax(np.linalg.norm(Rp, axis=-2), axis=-1)
        axis = Rp[np.arange(len(col)), :, col]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        theta[near_pi] = axis * angle[near_pi][..., None]
    return theta


def _r1(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, s], -1), np.stack([z, -s, c], -1)], -2)


def _r2(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, -s], -1), np.stack([z, o, z], -1), np.stack([s, z, c], -1)], -2)


def _r3(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, s, z], -1), np.stack([-s, c, z], -1), np.stack([z, z, o], -1)], -2)


def rotation_from_opk(omega, phi, kappa) -> np.ndarray:
    """R_cam_world from omega, phi, kappa in radians: R3(κ) R2(φ) R1(ω)."""
    omega, phi, kappa = (np.asarray(a, dtype=float) for a in (omega, phi, kappa))
    return _r3(kappa) @ _r2(phi) @ _r1(omega)


def opk_from_rotation(R: np.ndarray):
    """Omega, phi, kappa (radians) of R_cam_world = R3(κ) R2(φ) R1(ω); φ in [-π/2, π/2]."""
    R = np.asarray(R, dtype=float)
    phi = np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    omega = np.arctan2(-R[..., 2, 1], R[..., 2, 2])
    kappa = np.arctan2(-R[..., 1, 0], R[..., 0, 0])
    return omega, phi, kappa


def rotation_from_atk(azimuth, tilt, kappa) -> np.ndarray:
    """R_cam_world from Marshall's azimuth, tilt, kappa in radians: M = Mκ Mθ Mα
    (Marshall 1989 eq. 2.5-2.9). Azimuth is measured clockwise from +Y towards +X,
    tilt is the elevation of the camera axis above the XY plane."""
    a, t, k = (np.asarray(x, dtype=float) for x in (azimuth, tilt, kappa))
    ca, sa, ct, st, ck, sk = np.cos(a), np.sin(a), np.cos(t), np.sin(t), np.cos(k), np.sin(k)
    return np.stack([
        np.stack([ck * ca - sk * st * sa, -ck * sa - sk * st * ca, sk * ct], -1),
        np.stack([-sk * ca - ck * st * sa, sk * sa - ck * st * ca, ck * ct], -1),
        np.stack([-ct * sa, -ct * ca, -st], -1),
    ], -2)


def atk_from_rotation(R: np.ndarray):
    """Azimuth, tilt, kappa (radians) of a rotation built by :func:`rotation_from_atk`."""
    R = np.asarray(R, dtype=float)
    tilt = np.arcsin(np.clip(-R[..., 2, 2], -1.0, 1.0))
    azimuth = np.arctan2(-R[..., 2, 0], -R[..., 2, 1])
    kappa = np.arctan2(R[..., 0, 2], R[..., 1, 2])
    return azimuth, tilt, kappa


def orthonormalise(M: np.ndarray) -> np.ndarray:
    """The proper rotation nearest to M (polar decomposition by SVD)."""
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, -1] *= np.asarray(d)[..., None]
    return U @ Vt
