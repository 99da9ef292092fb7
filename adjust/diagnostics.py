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
    status = net.block_status()
    for b in range(net.n_blocks):
        if not np.any(net.image_block == b) and np.any(status[b] != FIXED):
            raise AdjustmentError(
                f"camera {net.block_label(b)} has free interior parameters but no images")


def precheck(net: Network, st: State, ix: UnknownIndex, free_network: bool, scale_defined: bool):
    """All checks before the first iteration, the datum defect included."""
    structural_check(net)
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
