"""Approximate values for the bundle adjustment: resection and intersection.

Faig (1976) ch. 4 obtains initial orientations by space resection from known points
and initial object coordinates by intersection. Here:

0. images whose approximate orientation is given (a start-orientation file) start
   from it;
1. every other image seeing at least four known or intersected points is resected
   (``adjust.resection``: Grunert's three-point solution over well-spread triples and
   the linear solutions, in any configuration of four or more points), then refined by
   Gauss-Newton on the collinearity equations with the current interior orientation;
2. every point seen in at least two oriented images is intersected (least-squares
   point nearest to all rays);
3. repeat until every image is oriented or no progress is made.
"""

from __future__ import annotations

import numpy as np

from .collinearity import image_equations
from .errors import AdjustmentError
from .network import Network
from .resection import resect, resect_linear  # noqa: F401  (resect_linear: its home was this module)
from .rotation import rotation_from_vector


def normalised_rays(net: Network, io: np.ndarray) -> np.ndarray:
    """(m, 2) ideal image coordinates divided by c: xn = -Xc/Zc, yn = -Yc/Zc."""
    xy, _ = net.observations_mm()
    p = io[net.image_block[net.obs_image]]
    xb, yb = xy[:, 0] - p[:, 1], xy[:, 1] - p[:, 2]
    from .camera import correction
    dx, dy = correction(xb, yb, *[p[:, i] for i in range(3, 10)])
    return np.stack([(xb + dx) / p[:, 0], (yb + dy) / p[:, 0]], axis=1)


def refine_resection(net: Network, io, R, X0, xyz, j: int, known: np.ndarray, iterations: int = 15,
                     free_io=()):
    """Gauss-Newton on the six exterior parameters of image j (points held), with step
    halving: a step that does not lower the residuals is not taken, so a poor linear
    start cannot run away. ``free_io``: indices of interior parameters (``IO_NAMES``)
    estimated with them (e.g. K1 for an unknown lens); the interior orientation of the
    image's block is then returned as a third value."""
    sel = (net.obs_image == j) & known[net.obs_point]
    xy, cov = net.observations_mm()
    xy, cov = xy[sel], cov[sel]
    blocks = net.image_block[[j] * sel.sum()]
    zeros = np.zeros(sel.sum(), int)
    free = list(free_io)
    b = int(net.image_block[j])

    def equations(Rj, X0j, io_, jac=True):
        return image_equations(io_, Rj[None], X0j[None], xyz, blocks, zeros, net.obs_point[sel], xy, cov, jac)

    def cost(Rj, X0j, io_):
        e = equations(Rj, X0j, io_, False)["e"]
        return float((e**2).sum()) if np.all(np.isfinite(e)) else np.inf

    Rj, X0j, ioj = R.copy(), X0.copy(), np.array(io, float, copy=True)
    c0 = cost(Rj, X0j, ioj)
    for _ in range(iterations):
        out = equations(Rj, X0j, ioj)
        J = np.concatenate([out["J_eo"], out["J_io"][:, :, free]], axis=2).reshape(-1, 6 + len(free))
        scale = np.maximum(np.linalg.norm(J, axis=0), 1e-300)  # columns of very different size
        dx = np.linalg.lstsq(J / scale, -out["e"].ravel(), rcond=None)[0] / scale
        t = 1.0
        while t > 1e-4:  # backtracking
            Rt, X0t = rotation_from_vector(t * dx[:3]) @ Rj, X0j + t * dx[3:6]
            iot = ioj.copy()
            iot[b, free] += t * dx[6:]
            ct = cost(Rt, X0t, iot)
            if ct < c0:
                break
            t *= 0.5
        if t <= 1e-4:
            break
        Rj, X0j, ioj, c0 = Rt, X0t, iot, ct
        if np.abs(t * dx[:6]).max() < 1e-12 * max(1.0, np.abs(X0j).max()):
            break
    return (Rj, X0j, ioj) if free else (Rj, X0j)


def intersect(net: Network, R, X0, io, oriented: np.ndarray, rays: np.ndarray):
    """Least-squares intersection of all rays of every point from oriented images.

    Returns xyz (n_points, 3) and a mask of points with at least two rays."""
    sel = oriented[net.obs_image]
    j, p = net.obs_image[sel], net.obs_point[sel]
    d_cam = np.c_[rays[sel], -np.ones(sel.sum())]  # (xn, yn, -1) ∝ Xc
    d = np.einsum("mba,mb->ma", R[j], d_cam)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    Pm = np.eye(3) - d[:, :, None] * d[:, None, :]
    A = np.zeros((net.n_points, 3, 3))
    b = np.zeros((net.n_points, 3))
    np.add.at(A, p, Pm)
    np.add.at(b, p, np.einsum("mab,mb->ma", Pm, X0[j]))
    count = np.bincount(p, minlength=net.n_points)
    ok = count >= 2
    xyz = np.full((net.n_points, 3), np.nan)
    good = ok & (np.linalg.cond(A + (~ok)[:, None, None] * np.eye(3)) < 1e8)
    xyz[good] = np.linalg.solve(A[good], b[good][..., None])[..., 0]
    return xyz, good


def approximate_orientations(net: Network, known_xyz: np.ndarray, known: np.ndarray, io=None, given=None):
    """Initial R, X0 of every image and xyz of every point from the known points.

    ``known_xyz`` (n_points, 3) with ``known`` (n_points,) bool marking points whose
    coordinates are given (control or approximations). ``given``: optional (R, X0,
    mask) of approximate orientations given for some images (``mask`` (n_images,)
    bool); those images start from them, the others are resected. Raises
    AdjustmentError naming the images that could not be oriented and why.
    """
    from .network import State
    io = net.block_prior()[0] if io is None else io
    rays = normalised_rays(net, io)
    R = np.tile(np.eye(3), (net.n_images, 1, 1))
    X0 = np.zeros((net.n_images, 3))
    oriented = np.zeros(net.n_images, bool)
    if given is not None:
        gR, gX0, mask = given
        oriented = np.asarray(mask, bool).copy()
        R[oriented], X0[oriented] = gR[oriented], gX0[oriented]
    xyz = np.where(known[:, None], known_xyz, np.nan)
    have = known.copy()
    why: dict = {}
    grow_points(net, R, X0, io, oriented, rays, xyz, have, known)
    while not oriented.all():
        progress = False
        for j in np.flatnonzero(~oriented):  # loop over images, not observations
            sel = (net.obs_image == j) & have[net.obs_point]
            try:
                Rj, X0j = resect(xyz[net.obs_point[sel]], rays[sel], "known or intersected")
            except AdjustmentError as exc:
                why[j] = str(exc)
                continue
            R[j], X0[j] = refine_resection(net, io, Rj, X0j, np.nan_to_num(xyz), j, have)
            oriented[j] = True
            progress = True
        grew = grow_points(net, R, X0, io, oriented, rays, xyz, have, known)
        if not progress and not grew:
            break
    if not oriented.all():
        raise AdjustmentError(f"cannot find approximate orientations by resection ({unoriented(net, oriented, why)}); "
                              f"give start orientations ([exterior] file) or more control")
    if not have.all():
        rays_of = np.bincount(net.obs_point, minlength=net.n_points)
        few = np.flatnonzero(~have & (rays_of < 2))
        bad = few if len(few) else np.flatnonzero(~have)
        ids = ", ".join(net.point_ids[i] for i in bad[:5]) + (f" and {len(bad) - 5} more" if len(bad) > 5 else "")
        reason = "fewer than two rays" if len(few) else "their rays are (nearly) parallel"
        raise AdjustmentError(f"cannot intersect point(s) {ids}: {reason}")
    return State(io.copy(), R, X0, xyz)


def unoriented(net: Network, oriented: np.ndarray, why: dict) -> str:
    """The images not oriented, grouped by the reason: "images 1, 2: only 3 known ...; image 5: ..."."""
    groups: dict = {}
    for j in np.flatnonzero(~oriented):
        groups.setdefault(why.get(j, "not tried"), []).append(net.image_ids[j])
    parts = []
    for reason, ids in groups.items():
        more = f" and {len(ids) - 5} more" if len(ids) > 5 else ""
        parts.append(f"image{'s' if len(ids) > 1 else ''} {', '.join(ids[:5])}{more}: {reason}")
    return "; ".join(parts)


def grow_points(net: Network, R, X0, io, oriented, rays, xyz, have, known) -> bool:
    """Intersect every point that is not known from the oriented images (in place:
    ``xyz`` and ``have``); True when a point was added."""
    if not oriented.any():
        return False
    new_xyz, ok = intersect(net, R, X0, io, oriented, rays)
    add = ok & ~known
    xyz[add] = new_xyz[add]
    grew = bool((add & ~have).any())
    have |= add
    return grew
