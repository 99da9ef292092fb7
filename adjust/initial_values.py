"""Approximate values for the bundle adjustment: resection and intersection.

Faig (1976) ch. 4 obtains initial orientations by space resection from known points
and initial object coordinates by intersection. Here:

1. every image seeing at least four known points is resected: a plane-to-image
   homography when the points are coplanar (its decomposition gives R and X0), the
   direct linear transformation with six or more non-coplanar points; either is then
   refined by Gauss-Newton on the collinearity equations with the current interior
   orientation;
2. every point seen in at least two oriented images is intersected (least-squares
   point nearest to all rays);
3. repeat until every image is oriented or no progress is made.
"""

from __future__ import annotations

import numpy as np

from .collinearity import image_equations
from .errors import AdjustmentError
from .network import Network
from .rotation import orthonormalise, rotation_from_vector

_D = np.diag([1.0, 1.0, -1.0])


def normalised_rays(net: Network, io: np.ndarray) -> np.ndarray:
    """(m, 2) ideal image coordinates divided by c: xn = -Xc/Zc, yn = -Yc/Zc."""
    xy, _ = net.observations_mm()
    p = io[net.image_block[net.obs_image]]
    xb, yb = xy[:, 0] - p[:, 1], xy[:, 1] - p[:, 2]
    from .camera import correction
    dx, dy = correction(xb, yb, *[p[:, i] for i in range(3, 10)])
    return np.stack([(xb + dx) / p[:, 0], (yb + dy) / p[:, 0]], axis=1)


def _normalise(pts):
    mean = pts.mean(axis=0)
    scale = np.sqrt(2.0) / max(np.sqrt(((pts - mean) ** 2).sum(axis=1)).mean(), 1e-300)
    T = np.eye(pts.shape[1] + 1)
    T[:-1, :-1] *= scale
    T[:-1, -1] = -scale * mean
    return T


def _dlt(src, dst):
    """Solve dst ~ P src (homogeneous) for P by SVD with Hartley normalisation."""
    Ts, Td = _normalise(src), _normalise(dst)
    s = np.c_[src, np.ones(len(src))] @ Ts.T
    d = np.c_[dst, np.ones(len(dst))] @ Td.T
    n, k = len(s), s.shape[1]
    A = np.zeros((2 * n, 3 * k))
    A[0::2, 0:k] = s
    A[0::2, 2 * k:] = -d[:, :1] * s
    A[1::2, k:2 * k] = s
    A[1::2, 2 * k:] = -d[:, 1:2] * s
    P = np.linalg.svd(A)[2][-1].reshape(3, k)
    return np.linalg.inv(Td) @ P @ Ts


def resect_linear(xyz: np.ndarray, xn: np.ndarray):
    """R_cam_world and X0 from known points and normalised image coordinates."""
    centre = xyz.mean(axis=0)
    _, sv, Vt = np.linalg.svd(xyz - centre)
    if sv[2] < 2e-2 * sv[0]:  # (nearly) planar: the DLT would be ill-conditioned
        if len(xyz) < 4:
            raise AdjustmentError("resection needs at least four known points")
        e = np.stack([Vt[0], Vt[1], np.cross(Vt[0], Vt[1])])  # right-handed plane frame
        ab = (xyz - centre) @ e[:2].T
        H = _dlt(ab, xn)
        lam = 1.0 / np.linalg.norm(H[:, 0])
        if H[2, 2] * lam < 0:
            lam = -lam
        r1, r2, t = lam * H[:, 0], lam * H[:, 1], lam * H[:, 2]
        r3 = -np.cross(r1, r2)
        Rp = np.stack([r1, r2, r3], axis=1) @ e  # R' = D R maps world to (x, y, -z)
        R = orthonormalise(_D @ Rp)
        X0 = centre - R.T @ _D @ t
    else:
        if len(xyz) < 6:
            raise AdjustmentError("resection needs at least six known non-coplanar points")
        P = _dlt(xyz, xn)
        M = P[:, :3]
        lam = -np.cbrt(np.linalg.det(M))
        R = orthonormalise(_D @ M / lam)
        X0 = -np.linalg.solve(M, P[:, 3])
        if (R @ (centre - X0))[2] > 0:  # chose the mirror solution: points behind
            R = orthonormalise(-_D @ M / lam)
    return R, X0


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


def approximate_orientations(net: Network, known_xyz: np.ndarray, known: np.ndarray, io=None):
    """Initial R, X0 of every image and xyz of every point from the known points.

    ``known_xyz`` (n_points, 3) with ``known`` (n_points,) bool marking points whose
    coordinates are given (control or approximations). Raises AdjustmentError naming
    the images that could not be oriented.
    """
    from .network import State
    io = net.block_prior()[0] if io is None else io
    rays = normalised_rays(net, io)
    R = np.tile(np.eye(3), (net.n_images, 1, 1))
    X0 = np.zeros((net.n_images, 3))
    xyz = np.where(known[:, None], known_xyz, np.nan)
    have = known.copy()
    oriented = np.zeros(net.n_images, bool)
    while not oriented.all():
        progress = False
        for j in np.flatnonzero(~oriented):  # loop over images, not observations
            sel = (net.obs_image == j) & have[net.obs_point]
            if sel.sum() < 4:
                continue
            pts = net.obs_point[sel]
            try:
                Rj, X0j = resect_linear(xyz[pts], rays[sel])
            except AdjustmentError:
                continue
            R[j], X0[j] = refine_resection(net, io, Rj, X0j, np.nan_to_num(xyz), j, have)
            oriented[j] = True
            progress = True
        new_xyz, ok = intersect(net, R, X0, io, oriented, rays)
        add = ok & ~known
        xyz[add] = new_xyz[add]
        grew = add & ~have
        have |= add
        if not progress and not grew.any():
            break
    if not oriented.all():
        missing = [net.image_ids[j] for j in np.flatnonzero(~oriented)][:5]
        raise AdjustmentError(f"cannot find approximate orientations of image(s) {', '.join(missing)}: "
                              f"fewer than four known or intersected points; give approximate "
                              f"orientations or more control")
    if not have.all():
        missing = [net.point_ids[i] for i in np.flatnonzero(~have)][:5]
        raise AdjustmentError(f"cannot intersect point(s) {', '.join(missing)}: fewer than two rays "
                              f"from oriented images")
    return State(io.copy(), R, X0, xyz)
