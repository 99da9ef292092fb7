"""Why a network cannot be adjusted: clear messages instead of a bare LinAlgError.

Checks run before the first iteration (``precheck``) name the structural causes —
points seen in fewer than two images, images with fewer than three points, cameras
without images, a datum defect and its size — and ``explain_singular`` names the
unknowns involved when the reduced normals (Marshall 1989 eq. 4.11) turn out singular
or nearly so.
"""

from __future__ import annotations

import numpy as np

from .datum import datum_defect
from .errors import AdjustmentError
from .network import FIXED, Network, State
from .unknowns import UnknownIndex, unknown_name


def _ids(ids, limit=5) -> str:
    ids = [str(i) for i in ids]
    more = f" and {len(ids) - limit} more" if len(ids) > limit else ""
    return ", ".join(ids[:limit]) + more


def structural_check(net: Network):
    """Checks that need no approximate values: rays per point, points per image,
    cameras with free parameters but no images."""
    rays = net.rays_per_point()
    constrained = np.zeros(net.n_points, bool)
    constrained[net.control_point] = True
    constrained |= net.fixed_coordinates.all(axis=1)
    weak = np.flatnonzero((rays < 2) & ~constrained)
    if len(weak):
        raise AdjustmentError(
            f"{len(weak)} point(s) seen in fewer than two images and not controlled: "
            f"{_ids(np.asarray(net.point_ids)[weak])}; each needs at least two rays")
    per_image = np.bincount(net.obs_image, minlength=net.n_images)
    observed_eo = np.zeros(net.n_images, bool)
    observed_eo[net.position_image] = True
    thin = np.flatnonzero((per_image < 3) & ~observed_eo)
    if len(thin):
        raise AdjustmentError(
            f"{len(thin)} image(s) with fewer than three observed points: "
            f"{_ids(np.asarray(net.image_ids)[thin])}; six orientation unknowns need at least three")
    covariance_check(net)
    status = net.block_status()
    for b in range(net.n_blocks):
        if not np.any(net.image_block == b) and np.any(status[b] != FIXED):
            raise AdjustmentError(
                f"camera {net.block_label(b)} has free interior parameters but no images")


def covariance_check(net: Network):
    """Every image observation's 2 x 2 covariance finite, symmetric and positive definite
    (its weight matrix is its inverse): else name the first such observation."""
    c = net.obs_cov_px
    if not len(c):
        return
    a, b, d = c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]
    ok = np.isfinite(c).all(axis=(1, 2)) & (a > 0) & (a * d - b * b > 0) & (c[:, 0, 1] == c[:, 1, 0])
    bad = np.flatnonzero(~ok)
    if len(bad):
        i = bad[0]
        raise AdjustmentError(
            f"{len(bad)} image observation(s) whose covariance is not symmetric positive definite (a sigma "
            f"of 0, a correlation of ±1, unequal off-diagonal elements or not a number), the first: "
            f"point {net.point_ids[net.obs_point[i]]} in image "
            f"{net.image_ids[net.obs_image[i]]}, covariance {c[i].tolist()} px²")


#: a point whose rays all lie within this angle of each other is not intersected
MIN_INTERSECTION_DEG = 0.2

#: a point whose rays all lie within this angle of each other is intersected, but
#: poorly: its depth along the rays is about 1 / (2 sin(γ/2)) ≈ 29 times less precise
#: than its position across them at γ = 2° (a strong network intersects at 60°-90°,
#: a factor of 1), and the observations that fix that depth are left with redundancy
#: numbers near zero, so a blunder in them is not found (MDBs of 10⁵ px and more)
WEAK_INTERSECTION_DEG = 2.0


def held_points(net: Network) -> np.ndarray:
    """(n_points,) bool: points held by more than their rays (control, a held
    coordinate, a distance): they need no intersection, and are never dropped."""
    held = np.zeros(net.n_points, bool)
    held[net.control_point] = True
    held |= net.fixed_coordinates.any(axis=1)
    held[net.distance_points.ravel()] = True
    return held


def intersection_angle_deg(net: Network, st: State, keep: np.ndarray | None = None) -> np.ndarray:
    """(n_points,) an upper bound of the largest angle between two rays of each point,
    twice the largest angle between a ray and the mean ray direction (exact for two
    rays; by the triangle inequality no two rays are farther apart). ``keep``: the
    observations counted (bool, (m,); default all). NaN for a point without rays."""
    keep = np.ones(len(net.obs_point), bool) if keep is None else np.asarray(keep, bool)
    pt, img = net.obs_point[keep], net.obs_image[keep]
    d = st.xyz[pt] - st.X0[img]
    u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    mean = np.zeros((net.n_points, 3))
    np.add.at(mean, pt, u)
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-300)
    ang = np.degrees(np.arccos(np.clip((u * mean[pt]).sum(axis=1), -1.0, 1.0)))
    spread = np.full(net.n_points, -np.inf)
    np.maximum.at(spread, pt, ang)
    return np.where(np.isfinite(spread), 2.0 * spread, np.nan)


def weak_points(net: Network, st: State, below_deg: float = WEAK_INTERSECTION_DEG) -> np.ndarray:
    """Indices of the points seen in two or more images whose rays all lie within
    ``below_deg`` of each other (``intersection_angle_deg``), held points exempt."""
    angle = intersection_angle_deg(net, st)
    return np.flatnonzero((angle < below_deg) & ~held_points(net) & (net.rays_per_point() >= 2))


def describe_points(net: Network, points: np.ndarray) -> str:
    """"20069, 311" of the point indices ``points`` (the first five, and how many more)."""
    return _ids(np.asarray(net.point_ids)[np.asarray(points, int)])


def intersection_check(net: Network, st: State):
    """Points seen only along (nearly) parallel rays cannot be intersected: name them
    and the images involved (two images taken from the same place, say). Uses the
    approximate values; controlled and fixed points are exempt."""
    angle = intersection_angle_deg(net, st)
    held = np.zeros(net.n_points, bool)
    held[net.control_point] = True
    held |= net.fixed_coordinates.all(axis=1)
    bad = np.flatnonzero((angle < MIN_INTERSECTION_DEG) & ~held & (net.rays_per_point() >= 2))
    if len(bad):
        imgs = np.unique(net.obs_image[np.isin(net.obs_point, bad)])
        raise AdjustmentError(
            f"{len(bad)} point(s) seen only along nearly parallel rays (less than {MIN_INTERSECTION_DEG}° apart): "
            f"{_ids(np.asarray(net.point_ids)[bad])}, in images {_ids(np.asarray(net.image_ids)[imgs])}; "
            f"were these images taken from the same place?")


def depths(net: Network, st: State) -> np.ndarray:
    """Zc = (R (X - X0))_z of every image observation's point in its camera at ``st``
    (negative: in front; the object is at negative camera z, ``adjust.collinearity``)."""
    d = st.xyz[net.obs_point] - st.X0[net.obs_image]
    return np.einsum("mb,mb->m", st.R[net.obs_image][:, 2, :], d)


def observations_behind(net: Network, st: State) -> np.ndarray:
    """Indices of the image observations whose point lies behind (or on the plane of)
    its camera at ``st`` (:func:`depths` not negative)."""
    return np.flatnonzero(~(depths(net, st) < 0))


def behind_check(net: Network, st: State):
    """Refuse approximations that put observed points behind their cameras, naming the
    points and images: the collinearity equations fit such a ray as well as one in front
    (the sign of Zc cancels), so the adjustment would converge to a point behind the
    camera, or run away, with no word about the cause (a misidentified point, or wrong
    approximations). ``drop_observations_behind`` removes them where that is wanted."""
    bad = observations_behind(net, st)
    if not len(bad):
        return
    per_image = np.bincount(net.obs_image[bad], minlength=net.n_images)
    total = np.bincount(net.obs_image, minlength=net.n_images)
    turned = np.flatnonzero(per_image >= 0.5 * np.maximum(total, 1))
    if len(turned):  # most of an image's points behind it: the image, not the points
        named = ", ".join(f"{net.image_ids[k]} ({per_image[k]} of {total[k]})" for k in turned[:5])
        raise AdjustmentError(
            f"image(s) {named}{' and more' if len(turned) > 5 else ''} have most of their observed points behind "
            f"them at the approximate values: their approximate orientation is wrong (turned by 180°?); "
            f"{len(bad)} observation(s) are behind their cameras in all")
    points = np.unique(net.obs_point[bad])
    worst = np.bincount(net.obs_point[bad], minlength=net.n_points)[points]
    order = points[np.argsort(-worst, kind="stable")]
    k = order[0]
    images = net.obs_image[bad][net.obs_point[bad] == k]
    raise AdjustmentError(
        f"{len(bad)} observation(s) of {len(points)} point(s) are behind their cameras at the approximate values "
        f"(points {_ids(np.asarray(net.point_ids)[order])}; point {net.point_ids[k]} behind images "
        f"{_ids(np.asarray(net.image_ids)[images])}): the points are misidentified or their approximations, or "
        f"those of the images, are wrong; correct them or leave those observations out")


def drop_observations_behind(net: Network, st: State):
    """The network and approximations without the observations behind their cameras
    (:func:`observations_behind`), and without the points this leaves on fewer than two
    rays and not controlled (their last ray dropped too); returns (net, st, the dropped
    observations' (image id, point id) pairs)."""
    from .snooping import without_observations
    drop = np.zeros(len(net.obs_point), bool)
    drop[observations_behind(net, st)] = True
    held = np.zeros(net.n_points, bool)
    held[net.control_point] = True
    held |= net.fixed_coordinates.all(axis=1)
    rays = np.bincount(net.obs_point[~drop], minlength=net.n_points)
    drop |= ((rays < 2) & ~held)[net.obs_point]
    bad = np.flatnonzero(drop)
    pairs = list(zip(np.asarray(net.image_ids)[net.obs_image[bad]].tolist(),
                     np.asarray(net.point_ids)[net.obs_point[bad]].tolist()))
    out, st2, _, _ = without_observations(net, st, drop)
    return out, st2, pairs


def outlying_images(net: Network, e: np.ndarray, factor: float = 20.0) -> str:
    """Images whose whitened residuals ``e`` (m, 2) have an RMS over ``factor`` times the
    median image's, named with the ratio ("" when none): an image whose approximate
    orientation is wrong (a kappa off by 180°, a swapped image) while its points stay in
    front of it."""
    m = np.bincount(net.obs_image, minlength=net.n_images)
    ss = np.bincount(net.obs_image, weights=(e ** 2).sum(axis=1), minlength=net.n_images)
    rms = np.sqrt(ss / np.maximum(m, 1))
    typical = float(np.median(rms[m > 0])) if (m > 0).any() else 0.0
    if not np.isfinite(typical) or typical <= 0:
        return ""
    far = np.flatnonzero(rms > factor * typical)
    if not len(far):
        return ""
    far = far[np.argsort(-rms[far])]
    named = ", ".join(f"{net.image_ids[k]} ({rms[k] / typical:.0f}x)" for k in far[:5])
    return (f"the residuals of image(s) {named} are far above the others' at the approximate values: "
            f"their approximate orientation is wrong (a kappa off by 180°, or the wrong image?)")


def explain_ill_conditioning(S: np.ndarray, ix: UnknownIndex, net: Network, xyz: np.ndarray | None = None,
                             limit: float = 0.99) -> str:
    """The most correlated pairs of camera unknowns (|ρ| > ``limit``) from the reduced
    normals S, or "" when there are none: the usual reason why a self-calibration does
    not converge (e.g. the principal point against the rotations when the points are
    coplanar and the images have no kappa rotations)."""
    d = np.sqrt(np.maximum(np.diag(S), 1e-300))
    try:
        Q = np.linalg.pinv(S / d[:, None] / d[None, :], hermitian=True)
    except np.linalg.LinAlgError:
        return ""
    q = np.sqrt(np.maximum(np.diag(Q), 1e-300))
    C = Q / q[:, None] / q[None, :]
    iu = np.triu_indices(len(C), 1)
    r = np.abs(C[iu])
    order = np.argsort(-r)[:4]
    pairs = [(iu[0][k], iu[1][k], C[iu][k]) for k in order if r[k] > limit]
    if not pairs:
        return ""
    names = "; ".join(f"{unknown_name(ix.labels[a], net)} and {unknown_name(ix.labels[b], net)} ({100 * c:+.2f} %)"
                      for a, b, c in pairs)
    hint = ""
    if xyz is not None and len(xyz) >= 3:
        sv = np.linalg.svd(xyz - xyz.mean(axis=0), compute_uv=False)
        if sv[2] < 0.05 * sv[0]:  # within a few per cent of a plane
            hint = ("; the points are (nearly) coplanar: a self-calibration needs strongly convergent images rotated "
                    "about their axes (kappa) to separate the interior orientation from the exterior")
    return f"the network is ill-conditioned: correlations {names}{hint}"


def precheck(net: Network, st: State, ix: UnknownIndex, free_network: bool, scale_defined: bool):
    """All checks before the first iteration, the datum defect included."""
    structural_check(net)
    behind_check(net, st)
    intersection_check(net, st)
    if not free_network:
        defect, names = datum_defect(net, st, ix)
        if defect:
            raise AdjustmentError(
                f"datum defect of {defect} ({'; '.join(names)}): the observations do not fix "
                f"{'it' if defect == 1 else 'them'}; add control points, fixed coordinates "
                f"or scale bars, or use datum 'free'")


def explain_singular(S: np.ndarray, ix: UnknownIndex, net: Network, what: str) -> str:
    """Name the unknowns spanning the (near) null space of the scaled reduced normals."""
    d = np.sqrt(np.maximum(np.diag(S), 0.0))
    zero = np.flatnonzero(d <= 1e-300)
    if len(zero):
        return (f"{what}: {len(zero)} unknown(s) have no observations: "
                f"{_ids([unknown_name(ix.labels[i], net) for i in zero])}")
    Ss = S / d[:, None] / d[None, :]
    w, V = np.linalg.eigh(Ss)
    small = np.flatnonzero(w < 1e-12 * w.max())
    if not len(small):
        small = np.array([0])
    v = V[:, small[0]]
    order = np.argsort(-np.abs(v))[:6]
    names = [unknown_name(ix.labels[i], net) for i in order if abs(v[i]) > 0.1]
    return (f"{what}: the reduced normal equations are singular or nearly so "
            f"({len(small)} eigenvalue(s) below 1e-12 of the largest, smallest {w[0]:.1e}); "
            f"the unknowns most involved: {', '.join(names)} — they are not separable "
            f"with this network (correlated parameters or too little geometry)")
