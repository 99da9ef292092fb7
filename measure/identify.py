"""Which detection is which target: driveback from approximate orientations.

Given approximate interior and exterior orientation of an image and approximate object
coordinates, every target's image position is predicted with the core camera model;
detections are assigned to targets one to one by minimum total distance within a gate
(``scipy.optimize.linear_sum_assignment``). The image is then resected from the matched
points (Gauss–Newton on its six exterior parameters, ``adjust.initial_values``), the
targets predicted again and matched again with a tighter gate. A match whose detection
lies farther from the refined prediction than the gate allows is flagged, not kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from adjust.network import CameraSetup, Network
from adjust.initial_values import refine_resection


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


def predict(ap: Approximation) -> np.ndarray:
    Xc = (ap.xyz - ap.X0) @ ap.R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = ap.camera.project(Xc)
    uv[Xc[:, 2] >= 0] = np.nan  # behind the camera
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


def _resect(ap: Approximation, uv: np.ndarray, idx: np.ndarray) -> Approximation:
    """Refine R, X0 from matched points (object coordinates held)."""
    cam = ap.camera
    setup = CameraSetup(cam)
    n = len(idx)
    net = Network([setup], ["img"], np.zeros(1, int), [str(k) for k in range(n)], np.zeros(n, int), np.arange(n),
                  uv, np.full(n, 1.0))
    io = net.block_prior()[0]
    R, X0 = refine_resection(net, io, ap.R, ap.X0, ap.xyz[idx], 0, np.ones(n, bool))
    return Approximation(ap.camera, R, X0, ap.point_ids, ap.xyz, ap.normals, ap.diameter)


def eccentricity(ap: Approximation) -> np.ndarray:
    """Predicted eccentricity (ellipse centre − projected centre, px) of every target of
    the approximation, from the disc's conic (``adjust.target_image``)."""
    from adjust.target_image import target_images
    proj, ell, _ = target_images(ap.camera, ap.R, ap.X0, ap.xyz, ap.normals, 0.5 * ap.diameter)
    return ell - proj


def identify(detected: np.ndarray, ap: Approximation, gate: float = 8.0, refine: bool = True):
    """Matches of detections to targets: (detection idx, target idx, distance to the
    final prediction, flagged mask for matches beyond the refined gate, and the
    approximation after the resection)."""
    pred = predict(ap)
    i, j, dist = assign(detected, pred, gate)
    if refine and len(i) >= 6:
        try:
            ap = _resect(ap, detected[i], j)
        except Exception:  # a degenerate resection keeps the first assignment
            return i, j, dist, np.zeros(len(i), bool), ap
        pred = predict(ap)
        i, j, dist = assign(detected, pred, gate)
        # after the resection a correct match sits within a fraction of the gate
        flagged = dist > 0.5 * gate
        return i, j, dist, flagged, ap
    return i, j, dist, np.zeros(len(i), bool), ap
