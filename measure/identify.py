"""Which detection is which target: driveback from approximate orientations, iterated
with resection.

What a user has: a nominal camera (the lens's focal length, no distortion), approximate
stations (planned, or from a first resection) and approximate target coordinates. So:

1. every target's image position is predicted with the core camera model;
2. the similarity transformation of the image plane (shift, rotation, scale) that brings
   most predictions within the gate of a detection is found by RANSAC over pairs of
   detections within ``search`` pixels of a prediction (an attitude error of a degree
   moves and turns the whole image by tens of pixels);
3. detections are assigned to the transformed predictions one to one by minimum total
   distance within the gate (``scipy.optimize.linear_sum_assignment``);
4. the image is resected from the matches (``adjust.initial_values.refine_resection``:
   its six exterior parameters, with K1 from 12 matches and K2 from 30, since the
   nominal camera knows no distortion), the targets predicted again and assigned again;
   4 repeats while the matches grow (the identification spreads from the image centre,
   where the unknown distortion is small, to the corners);
5. a match whose detection lies farther from its last prediction than half the gate and
   than 3.5 robust standard deviations of the image's matches (the approximate
   coordinates' own error) is flagged, not kept.

The number of matches after each pass is reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from kembla.adjust.network import CameraSetup, Network
from kembla.adjust.initial_values import refine_resection


@dataclass
class Approximation:
    """What driveback needs for one image."""

    camera: object          # adjust.camera.Camera
    R: np.ndarray
    X0: np.ndarray
    point_ids: list
    xyz: np.ndarray         # (n, 3) approximate object coordinates
    normals: np.ndarray | None = None   # (n, 3) target normals, when known (eccentricity)
    diameter: float | None = None       # target diameter (object units), when known


def predict(ap: Approximation, margin_px: float = 0.0) -> np.ndarray:
    """Predicted image positions (n, 2); NaN for targets behind the camera, turned away
    from it (when normals are known) or more than ``margin_px`` outside the format."""
    Xc = (ap.xyz - ap.X0) @ ap.R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = ap.camera.project(Xc)
    hidden = Xc[:, 2] >= 0  # behind the camera
    if ap.normals is not None:
        hidden |= np.einsum("ka,ka->k", ap.normals, ap.X0 - ap.xyz) <= 0
    size = np.array([ap.camera.width_px, ap.camera.height_px])
    hidden |= ~((uv > -margin_px) & (uv < size + margin_px)).all(axis=1)
    uv[hidden] = np.nan
    return uv


def assign(detected: np.ndarray, predicted: np.ndarray, gate: float):
    """One-to-one matches (detection index, target index, distance) within ``gate``."""
    ok = np.isfinite(predicted).all(axis=1)
    if not len(detected) or not ok.any():
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    P = predicted[ok]
    D = np.linalg.norm(detected[:, None, :] - P[None, :, :], axis=2)
    big = 1e6 + D.max()
    i, j = linear_sum_assignment(np.where(D <= gate, D, big))
    keep = D[i, j] <= gate
    return i[keep], np.flatnonzero(ok)[j[keep]], D[i[keep], j[keep]]


#: interior parameters resected with the exterior ones: (least matches, least reach of
#: the matches from the format's centre as a fraction of its half-diagonal, indices in
#: IO_NAMES): K1 and K2, which a nominal camera does not know
RESECTED_IO = ((30, 0.6, (3, 4)), (12, 0.4, (3,)), (6, 0.0, ()))


def _resect(ap: Approximation, uv: np.ndarray, idx: np.ndarray) -> Approximation:
    """Refine R, X0 (and K1, K2 with enough well-spread matches) from matched points
    (object coordinates held)."""
    n = len(idx)
    cam = ap.camera
    half = 0.5 * np.array([cam.width_px, cam.height_px])
    reach = np.hypot(*((uv - half) / np.linalg.norm(half)).T).max()
    free = next(f for m, r, f in RESECTED_IO if n >= m and reach >= r)
    net = Network([CameraSetup(cam)], ["img"], np.zeros(1, int), [str(k) for k in range(n)], np.zeros(n, int),
                  np.arange(n), uv, np.full(n, 1.0))
    io = net.block_prior()[0]
    out = refine_resection(net, io, ap.R, ap.X0, ap.xyz[idx], 0, np.ones(n, bool), free_io=free)
    cam = cam.with_io(out[2][0]) if free else cam
    return Approximation(cam, out[0], out[1], ap.point_ids, ap.xyz, ap.normals, ap.diameter)


def robust_resection(ap: Approximation, uv: np.ndarray, idx: np.ndarray, gate: float, rounds: int = 4):
    """Resect from the matches, drop those farther from their new prediction than half
    the gate or three robust standard deviations of all (wrong matches of a first pass),
    and resect again, until none is dropped. Returns the approximation, or None with
    fewer than six matches left."""
    keep = np.ones(len(idx), bool)
    for _ in range(rounds):  # a loop over rounds (a few)
        if keep.sum() < 6:
            return None
        new = _resect(ap, uv[keep], idx[keep])
        res = np.nan_to_num(np.linalg.norm(uv - predict(new)[idx], axis=1), nan=np.inf)
        good = res <= max(0.5 * gate, 3 * 1.4826 * float(np.median(res[keep])))
        if np.array_equal(good, keep):
            return new
        keep = good
    return new if keep.sum() >= 6 else None


def image_similarity(detected: np.ndarray, predicted: np.ndarray, gate: float, search: float,
                     rng: np.random.Generator | None = None, hypotheses: int = 400) -> np.ndarray:
    """The similarity transformation (shift, rotation, scale) of the image plane that
    puts the most predictions within the gate of a detection, found by RANSAC (Fischler
    and Bolles 1981): each hypothesis maps two predictions onto two detections within
    ``search`` pixels of them (z_d = a z_p + b in complex numbers, |a| within 20 % of 1,
    its angle within 15°); the best one is refitted by least squares to its inliers.
    Returns the transformed predictions (NaN stays NaN); the predictions themselves
    when no hypothesis has three inliers."""
    from scipy.spatial import cKDTree
    rng = rng or np.random.default_rng(0)
    ok = np.flatnonzero(np.isfinite(predicted).all(axis=1))
    if len(detected) < 2 or len(ok) < 2:
        return predicted
    zp = predicted[ok, 0] + 1j * predicted[ok, 1]
    zd = detected[:, 0] + 1j * detected[:, 1]
    pi, di = np.nonzero(np.abs(zd[None, :] - zp[:, None]) < search)   # candidate pairs
    if len(pi) < 2:
        return predicted
    a_, b_ = rng.integers(0, len(pi), (2, hypotheses))
    p1, p2, d1, d2 = zp[pi[a_]], zp[pi[b_]], zd[di[a_]], zd[di[b_]]
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (d1 - d2) / (p1 - p2)
    a = np.where(np.isfinite(a), a, 0.0)
    sane = (pi[a_] != pi[b_]) & (di[a_] != di[b_]) & (np.abs(p1 - p2) > 2 * gate) & \
        (np.abs(np.abs(a) - 1) < 0.2) & (np.abs(np.angle(a)) < np.radians(15))
    if not sane.any():
        return predicted
    a, b = a[sane], (d1 - a * p1)[sane]
    tree = cKDTree(detected)
    moved = a[:, None] * zp[None, :] + b[:, None]
    dist, _ = tree.query(np.stack([moved.real.ravel(), moved.imag.ravel()], 1))
    inliers = (dist.reshape(moved.shape) < gate)
    best = int(np.argmax(inliers.sum(axis=1)))
    if inliers[best].sum() < 3:
        return predicted
    # least squares z_d = a z_p + b over the best hypothesis' inliers and their nearest detections
    m = inliers[best]
    _, nearest = tree.query(np.stack([moved[best, m].real, moved[best, m].imag], 1))
    X = np.stack([zp[m], np.ones(m.sum())], 1)
    a1, b1 = np.linalg.lstsq(X, zd[nearest], rcond=None)[0]
    out = predicted.copy()
    z = a1 * zp + b1
    out[ok] = np.stack([z.real, z.imag], 1)
    return out


#: what each estimator measures of a target image (``adjust.target_image.measured_centres``)
CENTRE_KIND = {"centroid": "area", "squared": "area", "ellipse": "ellipse", "lsm": "ellipse"}


def eccentricity(ap: Approximation, estimator: str = "centroid", flash_shading: float | None = None,
                 targets=None) -> np.ndarray:
    """Predicted eccentricity (px) of the approximation's targets (all, or the indices
    ``targets``): the centre the estimator measures (the area centroid of the distorted
    image, the radiance-weighted one of retro targets under a flash at the camera with
    ``flash_shading``, or the centre of the ellipse through its rim) minus the projected
    disc centre."""
    from kembla.adjust.target_image import measured_centres
    k = np.arange(len(ap.xyz)) if targets is None else np.asarray(targets, int)
    proj = ap.camera.project((ap.xyz[k] - ap.X0) @ ap.R.T)
    return measured_centres(ap.camera, ap.R, ap.X0, ap.xyz[k], ap.normals[k], 0.5 * ap.diameter,
                            CENTRE_KIND[estimator], flash_shading) - proj


def image_shapes(ap: Approximation, targets=None) -> np.ndarray:
    """Shape M (n, 2, 2) of the predicted image of the approximation's targets (all, or
    the indices ``targets``), (p − c)ᵀ M (p − c) = 1 px: the ellipse through its rim
    projected through the lens model."""
    from kembla.adjust.target_image import rim_ellipse_shape, rim_points
    k = np.arange(len(ap.xyz)) if targets is None else np.asarray(targets, int)
    rim = rim_points(ap.camera, ap.R, ap.X0, ap.xyz[k], ap.normals[k], 0.5 * ap.diameter, 64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return rim_ellipse_shape(rim)[1]


def default_search(camera) -> float:
    """How far a detection may lie from its first prediction: 4 % of the format's
    diagonal (an attitude error of 1°, or the distortion a nominal camera leaves out)."""
    return 0.04 * float(np.hypot(camera.width_px, camera.height_px))


def first_gate(predicted: np.ndarray, gate: float, search: float) -> float:
    """The first pass's gate: the search radius, but under half the median distance
    between neighbouring predictions (so that a one-to-one assignment still takes the
    right neighbour), and at least the gate."""
    P = predicted[np.isfinite(predicted).all(axis=1)]
    if len(P) < 2:
        return gate
    D = np.linalg.norm(P[:, None] - P[None], axis=2)
    np.fill_diagonal(D, np.inf)
    return float(max(gate, min(search, 0.45 * np.median(D.min(axis=1)))))


@dataclass
class Identification:
    detection: np.ndarray      # indices of the matched detections
    target: np.ndarray         # their target indices
    distance: np.ndarray       # from the last prediction, px
    flagged: np.ndarray        # matches beyond half the gate after the last resection
    approximation: Approximation   # after the last resection
    passes: list               # matches after each pass

    def __iter__(self):  # (detection, target, distance, flagged, approximation)
        return iter((self.detection, self.target, self.distance, self.flagged, self.approximation))


def identify(detected: np.ndarray, ap: Approximation, gate: float = 8.0, search: float | None = None,
             max_passes: int = 8) -> Identification:
    """Matches of detections to targets (module docstring)."""
    search = search or default_search(ap.camera)
    pred = predict(ap, margin_px=search)
    g1 = first_gate(pred, gate, search)
    i, j, dist = assign(detected, image_similarity(detected, pred, g1, search), g1)
    passes = [int(len(i))]
    resected = False
    for _ in range(max_passes):  # a loop over passes (a few)
        if len(i) < 6:
            break
        try:
            ap_new = robust_resection(ap, detected[i], j, g1 if len(passes) == 1 else gate)
        except (np.linalg.LinAlgError, ValueError):  # a degenerate resection keeps what it has
            ap_new = None
        if ap_new is None:
            break
        i2, j2, d2 = assign(detected, predict(ap_new, gate), gate)
        if resected and len(i2) < len(i):  # the resection made it worse: keep the previous pass
            break
        grew = len(i2) > len(i) or not np.array_equal(np.sort(j2), np.sort(j))
        i, j, dist, ap, resected = i2, j2, d2, ap_new, True
        passes.append(int(len(i)))
        if not grew:
            break
    # a match far from its prediction after the last resection is suspect: beyond half the
    # gate and beyond 3.5 σ of the image's matches (σ per axis from the median distance,
    # a Rayleigh distribution's median being 1.1774 σ)
    spread = 3.5 * float(np.median(dist)) / 1.1774 if len(dist) else 0.0
    flagged = dist > max(0.5 * gate, spread) if resected else np.zeros(len(i), bool)
    return Identification(i, j, dist, flagged, ap, passes)
