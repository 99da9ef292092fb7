"""Strips formed from independent models, Schut's method (Faig 1976 §6.3.1).

The first model's frame is the strip frame. Every following model is connected to the
one before it, which is already in the strip frame, in three steps:

1. translation: the projection centre the two models share gets the coordinates it has
   in the previous model;
2. rotation: the vectors from that centre to the other common points get the
   directions they have in the previous model, by Schut's four linear homogeneous
   equations in the rotation parameters a, b, c, d (the elements of a unit quaternion,
   d its scalar part), solved through their normal equations with d = 1, or c = 1 where
   kappa is near 180 degrees;
3. scale: the same vectors get equal length (least squares over the common points).

Schut's equations are those of a pure rotation, x' q = q x: they are consistent only
for vectors of equal length. Two consecutive models have arbitrary scales, so the
vectors of the new model are brought to the previous model's size by the ratio of
their root-mean-square lengths before the rotation equations are formed; step 3 then
fits the scale by least squares. Without this, the d = 1 solution of the normal
equations is not the rotation even for noiseless models.

The rotation matrix printed in the notes has 2bc + 2ad in both off-diagonal places of
the y-z pair; the matrix is orthogonal (and the rotation of x' q = q x) with 2bc − 2ad
in row 2, column 3, as used here.
"""

from __future__ import annotations

import numpy as np

from ..errors import AdjustmentError, InputError
from .point_sets import PointSet, centre_id


def schut_normal_equations(reduced_model: np.ndarray, reduced_strip: np.ndarray) -> np.ndarray:
    """The normal-equation matrix s_ij of Schut's rotation equations (Faig §6.3.1).

    Each common point, reduced to the common projection centre (x in the model, x' in
    the strip frame), gives four linear homogeneous equations in (a, b, c, d)::

        (x'−x) a + (y'−y) b + (z'−z) c                = 0
                 − (z'+z) b + (y'+y) c + (x'−x) d     = 0
        (z'+z) a            − (x'+x) c + (y'−y) d     = 0
       −(y'+y) a + (x'+x) b            + (z'−z) d     = 0

    and s = Σ Aᵀ A over the points, e.g. s11 = Σ[(x'−x)² + (y'+y)² + (z'+z)²],
    s12 = −2 Σ(y x' + y' x), s14 = 2 Σ(z y' − z' y).

    Parameters
    ----------
    reduced_model, reduced_strip : (m, 3)
        The vectors from the common centre to the common points, x and x'.

    Returns
    -------
    (4, 4) symmetric matrix, rows and columns in the order a, b, c, d.
    """
    dif = reduced_strip - reduced_model
    sm = reduced_strip + reduced_model
    zero = np.zeros(len(dif))
    A = np.stack([
        np.stack([dif[:, 0], dif[:, 1], dif[:, 2], zero], axis=-1),
        np.stack([zero, -sm[:, 2], sm[:, 1], dif[:, 0]], axis=-1),
        np.stack([sm[:, 2], zero, -sm[:, 0], dif[:, 1]], axis=-1),
        np.stack([-sm[:, 1], sm[:, 0], zero, dif[:, 2]], axis=-1),
    ], axis=1)                                            # (m, 4 equations, 4 unknowns)
    return np.einsum("mei,mej->ij", A, A)


def schut_rotation_parameters(s: np.ndarray) -> np.ndarray:
    """(a, b, c, d) from Schut's normal equations by Faig's elimination (§6.3.1).

    With s'22 = s22 − s12²/s11, s'23 = s23 − s13 s12/s11, s'24 = s24 − s14 s12/s11,
    s'33 = s33 − s13²/s11 − s'23²/s'22, s'34 = s34 − s14 s13/s11 − s'24 s'23/s'22,
    s'44 = s44 − s14²/s11 − s'24²/s'22:

        d = 1, c = −s'34/s'33      or      c = 1, d = −s'34/s'44,
        b = −(s'24 d + s'23 c)/s'22,       a = −(s14 d + s13 c + s12 b)/s11.

    Only the ratios are determined. c grows without bound as kappa approaches 180
    degrees, so c = 1 is taken where s'44 > s'33: for consistent data the reduced 2 x 2
    system is proportional to [[d², −cd], [−cd, c²]], so this fixes the larger of c, d
    (d = 1 while |kappa| < 90 degrees).
    """
    scale = max(float(np.trace(s)), np.finfo(float).tiny)
    s11 = s[0, 0]
    if s11 <= 1e-14 * scale:
        raise AdjustmentError("Schut's rotation equations are singular (s11 = 0): the common points do not "
                              "fix the rotation")
    p22 = s[1, 1] - s[0, 1] ** 2 / s11
    p23 = s[1, 2] - s[0, 2] * s[0, 1] / s11
    p24 = s[1, 3] - s[0, 3] * s[0, 1] / s11
    if p22 <= 1e-14 * scale:
        raise AdjustmentError("Schut's rotation equations are singular (s'22 = 0): the common points do not "
                              "fix the rotation")
    p33 = s[2, 2] - s[0, 2] ** 2 / s11 - p23 ** 2 / p22
    p34 = s[2, 3] - s[0, 3] * s[0, 2] / s11 - p24 * p23 / p22
    p44 = s[3, 3] - s[0, 3] ** 2 / s11 - p24 ** 2 / p22
    if p33 >= p44:
        d, c = 1.0, -p34 / p33
    else:
        c, d = 1.0, -p34 / p44
    b = -(p24 * d + p23 * c) / p22
    a = -(s[0, 3] * d + s[0, 2] * c + s[0, 1] * b) / s11
    return np.array([a, b, c, d])


def rotation_from_schut(abcd: np.ndarray) -> np.ndarray:
    """R from Schut's parameters (Faig §6.3.1), x' = R x::

        R = [[d²+a²−b²−c², 2ab−2cd,     2ac+2bd    ],
             [2ab+2cd,     d²−a²+b²−c², 2bc−2ad    ],
             [2ac−2bd,     2bc+2ad,     d²−a²−b²+c²]] / (d²+a²+b²+c²)

    (the notes print 2bc + 2ad in row 2, column 3; that matrix is not orthogonal)."""
    a, b, c, d = abcd
    R = np.array([[d * d + a * a - b * b - c * c, 2 * (a * b - c * d), 2 * (a * c + b * d)],
                  [2 * (a * b + c * d), d * d - a * a + b * b - c * c, 2 * (b * c - a * d)],
                  [2 * (a * c - b * d), 2 * (b * c + a * d), d * d - a * a - b * b + c * c]])
    return R / (a * a + b * b + c * c + d * d)


def _rank(vectors: np.ndarray) -> int:
    return int(np.linalg.matrix_rank(vectors, tol=1e-9 * max(float(np.abs(vectors).max()), np.finfo(float).tiny)))


def schut_similarity(model_xyz: np.ndarray, strip_xyz: np.ndarray, centre_model: np.ndarray,
                     centre_strip: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The similarity (λ, R, t), x_strip = λ R x + t, connecting a model to the strip
    at a common projection centre and common points (Faig §6.3.1 steps 1-3).

    Parameters
    ----------
    model_xyz, strip_xyz : (m, 3)
        The common points other than the centre, in the model and in the strip frame.
    centre_model, centre_strip : (3,)
        The common projection centre in both frames; t makes them coincide.
    """
    x = model_xyz - centre_model
    xp = strip_xyz - centre_strip
    if min(_rank(x), _rank(xp)) < 2:
        raise AdjustmentError("the common points lie on one line through the common projection centre: "
                              "the rotation about it is not determined")
    provisional = np.sqrt((xp ** 2).sum() / (x ** 2).sum())
    R = rotation_from_schut(schut_rotation_parameters(schut_normal_equations(provisional * x, xp)))
    rotated = x @ R.T
    scale = float((xp * rotated).sum() / (rotated ** 2).sum())
    return scale, R, centre_strip - scale * R @ centre_model


def _check_model(model, k: int) -> None:
    if not isinstance(model, PointSet):
        raise InputError(f"model {k}: expected a PointSet, got {type(model).__name__}")
    n = len(model.point_ids)
    xyz, cov = np.asarray(model.xyz), np.asarray(model.cov)
    if xyz.shape != (n, 3) or cov.shape != (n, 3, 3):
        raise InputError(f"model {model.id}: {n} point ids need xyz (n, 3) and cov (n, 3, 3), got {xyz.shape} "
                         f"and {cov.shape}")
    if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(cov))):
        raise InputError(f"model {model.id}: coordinates or covariances are not finite")
    if len(set(map(str, model.point_ids))) != n:
        raise InputError(f"model {model.id}: a point id occurs twice")
    if len(model.images) != 2:
        raise InputError(f"model {model.id}: images must be its (left, right) pair, got {model.images!r}")


def _common_centre(previous: PointSet, model: PointSet) -> str:
    before = {str(p) for p, c in zip(previous.point_ids, previous.is_centre) if c}
    shared = [str(p) for p, c in zip(model.point_ids, model.is_centre) if c and str(p) in before]
    if not shared:
        raise AdjustmentError(f"models {previous.id} and {model.id} are consecutive in the strip but share no "
                              f"projection centre")
    return shared[0]


def _connect(previous: PointSet, previous_strip_xyz: np.ndarray, model: PointSet):
    """The similarity of ``model`` into the strip frame, from the previous model's
    points already in that frame."""
    centre = _common_centre(previous, model)
    where = {str(p): k for k, p in enumerate(previous.point_ids)}
    ids = [str(p) for p in model.point_ids]
    common = np.array([p in where and p != centre for p in ids])
    if common.sum() < 2:
        raise AdjustmentError(f"models {previous.id} and {model.id} share {int(common.sum())} points besides the "
                              f"projection centre {centre}; the connection needs at least 2")
    mine = np.asarray(model.xyz, float)
    theirs = previous_strip_xyz[[where[p] for p, c in zip(ids, common) if c]]
    return schut_similarity(mine[common], theirs, mine[ids.index(centre)], previous_strip_xyz[where[centre]])


def _mean_by_point(ids: list, xyz: np.ndarray, cov: np.ndarray):
    """Points in several models: the mean of their coordinates and Σ C / n² (the
    covariance of the mean of independent determinations), in order of first
    appearance."""
    keys = np.array([str(p) for p in ids])
    unique, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    slot = rank[inverse]
    count = np.bincount(slot, minlength=len(unique)).astype(float)
    xyz_sum, cov_sum = np.zeros((len(unique), 3)), np.zeros((len(unique), 3, 3))
    np.add.at(xyz_sum, slot, xyz)
    np.add.at(cov_sum, slot, cov)
    point_ids = np.array([ids[i] for i in first[order]], dtype=object)
    return point_ids, xyz_sum / count[:, None], cov_sum / count[:, None, None] ** 2, count.astype(int)


def connect_models(models: list[PointSet], strip_id) -> PointSet:
    """A strip from the independent models of one line of flight (Faig §6.3.1, Schut).

    Parameters
    ----------
    models : list of PointSet
        In flight order, each with ``images = (left, right)`` and the projection centres
        of both images among its points (``centre_id(image)``). Consecutive models must
        share a projection centre and at least 2 other points.
    strip_id
        The id (and ``strip``) of the result.

    Returns
    -------
    PointSet
        Every point of every model in the first model's frame, in order of first
        appearance: a point in several models gets the mean of its transformed
        coordinates, and the covariance Σ λ² R C Rᵀ / n² of that mean (the connections
        taken as exact). ``meta["similarities"]`` maps each model id to its (λ, R, t),
        x_strip = λ R x + t; ``meta["models"]`` lists the model ids and
        ``meta["counts"]`` how many models hold each point.
    """
    if not models:
        raise InputError(f"strip {strip_id}: no models to connect")
    for k, model in enumerate(models):
        _check_model(model, k)
    similarities = {models[0].id: (1.0, np.eye(3), np.zeros(3))}
    placed = [np.asarray(models[0].xyz, float)]
    for previous, model in zip(models[:-1], models[1:]):     # the models of one strip: a handful
        lam, R, t = _connect(previous, placed[-1], model)
        similarities[model.id] = (lam, R, t)
        placed.append(lam * np.asarray(model.xyz, float) @ R.T + t)
    covs = [lam ** 2 * R @ np.asarray(m.cov, float) @ R.T for m, (lam, R, _) in zip(models, similarities.values())]
    ids = [p for m in models for p in m.point_ids]
    point_ids, xyz, cov, count = _mean_by_point(ids, np.concatenate(placed), np.concatenate(covs))
    images = tuple(dict.fromkeys(im for m in models for im in m.images))
    meta = {"similarities": similarities, "models": [m.id for m in models], "counts": count}
    return PointSet(strip_id, point_ids, xyz, cov, images, str(strip_id), meta)


def flight_axis_frame(strip: PointSet) -> tuple[np.ndarray, np.ndarray, float]:
    """The axis-of-flight system of a strip (Faig §5.2 eq. 21-23).

    The x axis runs in plan from the projection centre of the strip's first image to
    that of its last, the origin midway between the two centres in plan and at the mean
    height of the strip's ground points (the index elevation of eq. 29; Schut puts the
    origin at a control point, §6.3.2), so that the polynomials' slope terms act from
    the ground and not from the flight level; the scale unchanged:
    x_f = R_axis (x − origin), with R_axis the rotation about z of eq. 22,
    [[a1, −b1, 0], [b1, a1, 0], [0, 0, 1]], a1 = −Δx/D, b1 = Δy/D, Δx = x1 − x2,
    Δy = y1 − y2, and D = (Δx² + Δy²)^½ (eq. 21), so that the two centres have
    x_f = ∓D/2, y_f = 0.

    Returns
    -------
    origin : (3,), R_axis : (3, 3), D : float (the plan distance of the two centres).
    """
    if len(strip.images) < 2:
        raise InputError(f"strip {strip.id}: needs at least two images to define its axis of flight")
    where = {str(p): k for k, p in enumerate(strip.point_ids)}
    ends = [centre_id(strip.images[0]), centre_id(strip.images[-1])]
    missing = [e for e in ends if e not in where]
    if missing:
        raise InputError(f"strip {strip.id}: has no point {missing[0]}, the projection centre that ends its "
                         f"axis of flight")
    first, last = (np.asarray(strip.xyz, float)[where[e]] for e in ends)
    dx, dy = first[0] - last[0], first[1] - last[1]
    D = float(np.hypot(dx, dy))
    if not D > 1e-12 * max(float(np.abs(strip.xyz).max()), 1.0):
        raise AdjustmentError(f"strip {strip.id}: its first and last projection centres coincide in plan; "
                              f"no axis of flight")
    a1, b1 = -dx / D, dy / D
    R_axis = np.array([[a1, -b1, 0.0], [b1, a1, 0.0], [0.0, 0.0, 1.0]])
    ground = ~strip.is_centre
    origin = (first + last) / 2.0
    if ground.any():
        origin[2] = float(np.mean(np.asarray(strip.xyz, float)[ground, 2]))
    return origin, R_axis, D
