"""Stereo models by dependent relative orientation (Faig 1976 ch. 1.5, 6.1).

A model is formed from the two photographs of a pair: the left camera's frame is the
model frame (its projection centre the origin, its axes the model's), the right camera
is rotated by R and displaced by the base b, whose largest component is held at ±1 (the
model's scale is arbitrary). R, the two free base components and the model coordinates
of every point seen in both photographs are the least-squares solution of the four
collinearity equations of each point (Faig §7.1 eq. 1, 2) in ideal image coordinates
(the camera model's corrections applied): a two-photograph bundle with the left camera
held. All models are solved together, vectorised: the points are eliminated per point
(3 x 3) and each model's 5 x 5 reduced normals solved in one batch.

The model coordinates carry each point's 3 x 3 covariance from that solution (the
correlations between points are not carried, as the independent-model programs assume,
Faig §6.4 eq. 1c). Both projection centres carry the covariance of the free base
components, isotropic: what the position of a centre relative to the model's points is
known to (the left one is the model's origin by definition).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import AdjustmentError
from ..rotation import rotation_from_vector, skew
from .point_sets import PointSet, centre_id

ITERATIONS = 50


@dataclass
class StereoPairs:
    """The ideal image coordinates (mm) of the points common to each pair of photographs."""
    model: np.ndarray          # (m,) model index of each common point
    point_ids: np.ndarray      # (m,)
    left: np.ndarray           # (m, 2) ideal coordinates in the left photograph
    right: np.ndarray          # (m, 2) ... in the right one
    sigma: np.ndarray          # (m,) image sigma, mm
    c_left: np.ndarray         # (n_models,) principal distances
    c_right: np.ndarray
    images: list               # (n_models,) (left id, right id)
    strips: list               # (n_models,) strip (line) of each model


def _derivatives(u, c):
    """d(x, y)/du of x = −c u₁/u₃, y = −c u₂/u₃, (m, 2, 3)."""
    D = np.zeros(u.shape[:-1] + (2, 3))
    D[..., 0, 0] = D[..., 1, 1] = -c / u[..., 2]
    D[..., 0, 2] = c * u[..., 0] / u[..., 2] ** 2
    D[..., 1, 2] = c * u[..., 1] / u[..., 2] ** 2
    return D


def _project(u, c):
    return -c[:, None] * u[:, :2] / u[:, 2:3]


def _start(pairs: StereoPairs, n: int):
    """The right photograph turned about its axis by the angle of the plane similarity
    that maps the left image points onto the right ones, the base along the parallax
    that remains (x_left minus the turned-back x_right: (c/H) b for vertical
    photographs); the held base component is the larger of its x and y."""
    k = pairs.model
    count = np.bincount(k, minlength=n)[:, None]
    mean_l = np.zeros((n, 2))
    mean_r = np.zeros((n, 2))
    np.add.at(mean_l, k, pairs.left)
    np.add.at(mean_r, k, pairs.right)
    l, r = pairs.left - (mean_l / count)[k], pairs.right - (mean_r / count)[k]
    cos, sin = np.zeros(n), np.zeros(n)
    np.add.at(cos, k, (l * r).sum(axis=1))
    np.add.at(sin, k, l[:, 0] * r[:, 1] - l[:, 1] * r[:, 0])
    kappa = np.arctan2(sin, cos)
    c, s_ = np.cos(kappa)[k], np.sin(kappa)[k]
    back = np.column_stack([c * pairs.right[:, 0] + s_ * pairs.right[:, 1], -s_ * pairs.right[:, 0] + c * pairs.right[:, 1]])
    par = np.zeros((n, 2))
    np.add.at(par, k, pairs.left - back)
    axis = np.argmax(np.abs(par), axis=1)
    b = np.zeros((n, 3))
    b[np.arange(n), axis] = np.sign(par[np.arange(n), axis])
    return np.column_stack([np.zeros((n, 2)), kappa]), b, axis


def _intersect(pairs, R, b):
    """Model coordinates of each point: the least-squares intersection of the two rays."""
    k = pairs.model
    dl = np.column_stack([pairs.left, -pairs.c_left[k]])
    dr = np.einsum("mba,mb->ma", R[k], np.column_stack([pairs.right, -pairs.c_right[k]]))
    dl /= np.linalg.norm(dl, axis=1, keepdims=True)
    dr /= np.linalg.norm(dr, axis=1, keepdims=True)
    A = 2 * np.eye(3) - np.einsum("ma,mb->mab", dl, dl) - np.einsum("ma,mb->mab", dr, dr)
    rhs = (np.eye(3) - np.einsum("ma,mb->mab", dr, dr)) @ b[k][:, :, None]
    return np.linalg.solve(A, rhs)[:, :, 0]


def _free_columns(axis):
    return np.array([[j for j in range(3) if j != a] for a in axis])


def _linearised(pairs: StereoPairs, omega, b, X, free):
    """Misclosures (m, 4) and the Jacobians of the four image coordinates of each
    point: by its model coordinates (m, 4, 3) and by the right photograph's rotation
    step and free base components (m, 4, 5)."""
    k = pairs.model
    R = rotation_from_vector(omega)[k]
    uR = np.einsum("mab,mb->ma", R, X - b[k])
    DL, DR = _derivatives(X, pairs.c_left[k]), _derivatives(uR, pairs.c_right[k])
    misclosure = np.hstack([pairs.left - _project(X, pairs.c_left[k]), pairs.right - _project(uR, pairs.c_right[k])])
    Jp = np.concatenate([DL, DR @ R], axis=1)
    base_cols = np.take_along_axis(R, free[k][:, None, :], axis=2)
    Jt = np.zeros((len(k), 4, 5))
    Jt[:, 2:] = DR @ np.concatenate([-skew(uR), -base_cols], axis=2)
    return misclosure, Jp, Jt


def _reduced(pairs, misclosure, Jp, Jt, n):
    """Per point normals and each model's 5 x 5 reduced normals (points eliminated)."""
    w = 1.0 / pairs.sigma ** 2
    Npp = w[:, None, None] * np.einsum("mia,mib->mab", Jp, Jp)
    Npt = w[:, None, None] * np.einsum("mia,mib->mab", Jp, Jt)
    rp = w[:, None] * np.einsum("mia,mi->ma", Jp, misclosure)
    rt = w[:, None] * np.einsum("mia,mi->ma", Jt, misclosure)
    Ninv = np.linalg.inv(Npp)
    G = Ninv @ Npt
    Nbar = np.zeros((n, 5, 5))
    rbar = np.zeros((n, 5))
    np.add.at(Nbar, pairs.model, w[:, None, None] * np.einsum("mia,mib->mab", Jt, Jt) - np.swapaxes(Npt, 1, 2) @ G)
    np.add.at(rbar, pairs.model, rt - np.einsum("mab,ma->mb", G, rp))
    return Ninv, G, rp, Nbar, rbar


MIN_POINTS = 6          # five determine a model; the sixth is the first check of it
WORST_SIGMA0 = 30.0     # a model whose residuals are this many sigmas does not fit its photographs


def _cost(pairs, misclosure, n):
    return np.bincount(pairs.model, (misclosure ** 2).sum(axis=1) / pairs.sigma ** 2, minlength=n)


def _refuse(pairs, j: int, why: str):
    raise AdjustmentError(f"model {pairs.images[j][0]}-{pairs.images[j][1]}: relative orientation {why}")


def _levenberg_marquardt(pairs, omega, b, X, free, n):
    """Each model's rotation, free base components and points by Levenberg-Marquardt on
    the reduced normals (a step that raises a model's cost is refused and its damping
    raised); returns them and which models converged."""
    lam = np.full(n, 1e-3)
    done = np.zeros(n, bool)
    for _ in range(ITERATIONS):
        misclosure, Jp, Jt = _linearised(pairs, omega, b, X, free)
        cost = _cost(pairs, misclosure, n)
        Ninv, G, rp, Nbar, rbar = _reduced(pairs, misclosure, Jp, Jt, n)
        damped = Nbar + lam[:, None, None] * np.einsum("kaa,ab->kab", Nbar, np.eye(5))
        dt = np.linalg.solve(damped, rbar[:, :, None])[:, :, 0]
        dX = np.einsum("mab,mb->ma", Ninv, rp) - np.einsum("mab,mb->ma", G, dt[pairs.model])
        b_new = b.copy()
        b_new[np.arange(n)[:, None], free] += dt[:, 3:]
        omega_new, X_new = _turned(omega, dt[:, :3]), X + dX
        better = _cost(pairs, _linearised(pairs, omega_new, b_new, X_new, free)[0], n) <= cost
        take = better[pairs.model]
        omega, b, X = np.where(better[:, None], omega_new, omega), np.where(better[:, None], b_new, b), \
            np.where(take[:, None], X_new, X)
        lam = np.where(better, lam / 10, lam * 10)
        done = done | (np.abs(dt).max(axis=1) < 1e-11)     # a step this small: converged (to rounding)
        if done.all():
            break
    return omega, b, X, done


def orient_pairs(pairs: StereoPairs):
    """Rotation vectors (n, 3) and bases (n, 3) of the right photographs, the model
    coordinates (m, 3) and their covariances (m, 3, 3), the base's cofactors and each
    model's σ0. A model with fewer than :data:`MIN_POINTS` points, one that does not
    converge in :data:`ITERATIONS` steps, and one left with residuals of more than
    :data:`WORST_SIGMA0` sigmas are refused (``AdjustmentError`` naming it)."""
    n = len(pairs.images)
    counts = np.bincount(pairs.model, minlength=n)
    if counts.min() < MIN_POINTS:
        bad = int(np.argmin(counts))
        _refuse(pairs, bad, f"needs {MIN_POINTS} points common to its two photographs, it has {counts[bad]}")
    omega, b, axis = _start(pairs, n)
    free = _free_columns(axis)
    X = _intersect(pairs, rotation_from_vector(omega), b)
    with np.errstate(all="ignore"):
        omega, b, X, done = _levenberg_marquardt(pairs, omega, b, X, free, n)
    if not done.all():
        _refuse(pairs, int(np.argmin(done)), f"did not converge in {ITERATIONS} steps")
    misclosure, Jp, Jt = _linearised(pairs, omega, b, X, free)
    Ninv, G, rp, Nbar, rbar = _reduced(pairs, misclosure, Jp, Jt, n)
    Qt = np.linalg.inv(Nbar)
    cov = Ninv + G @ Qt[pairs.model] @ np.swapaxes(G, 1, 2)
    sigma0 = np.sqrt(_cost(pairs, misclosure, n) / (counts - 5))
    if sigma0.max() > WORST_SIGMA0:
        j = int(np.argmax(sigma0))
        _refuse(pairs, j, f"leaves residuals of sigma0 = {sigma0[j]:.1f} (a blunder, a wrong camera, or "
                          f"points it cannot intersect)")
    return omega, b, X, cov, Qt, free, sigma0


def _turned(omega, step):
    from ..rotation import vector_from_rotation
    return vector_from_rotation(rotation_from_vector(step) @ rotation_from_vector(omega))


def form_models(pairs: StereoPairs) -> list[PointSet]:
    """Every pair's stereo model as a point set: its points' model coordinates and both
    projection centres (``centre_id``), with their covariances (module doc)."""
    omega, b, X, cov, Qt, free, sigma0 = orient_pairs(pairs)
    models = []
    for j, (left, right) in enumerate(pairs.images):   # the models: one set each
        sel = pairs.model == j
        centre_var = float(np.mean(np.diagonal(Qt[j, 3:, 3:])))
        C = np.broadcast_to(centre_var * np.eye(3), (2, 3, 3))
        models.append(PointSet(
            f"{left}-{right}", np.concatenate([pairs.point_ids[sel], [centre_id(left), centre_id(right)]]).astype(object),
            np.vstack([X[sel], np.zeros(3), b[j]]), np.concatenate([cov[sel], C]), (left, right), pairs.strips[j],
            {"rotation_right": rotation_from_vector(omega[j]), "sigma0": float(sigma0[j])}))
    return models
