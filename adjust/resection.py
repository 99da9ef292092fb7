"""Space resection of one image from four or more known points, in any configuration.

Candidate orientations come from two sources, and the one that reprojects every
point best (all points in front of the camera) is refined by Gauss-Newton:

1. Grunert's three-point solution (Grunert 1841, in the notation of Haralick, Lee,
   Ottenberg & Nölle 1994, "Review and analysis of solutions of the three point
   perspective pose estimation problem", IJCV 13(3), §2.1): with the unit rays j1, j2,
   j3 to three points, the cosines cos α = j2·j3, cos β = j1·j3, cos γ = j1·j2, the
   side lengths a = |X2 − X3|, b = |X1 − X3|, c = |X1 − X2| and the distances
   s2 = u s1, s3 = v s1, the law of cosines gives

       a² = s1² (u² + v² − 2uv cos α),  b² = s1² (1 + v² − 2v cos β),
       c² = s1² (1 + u² − 2u cos γ).

   Eliminating s1 and u² gives u as a rational function of v (Haralick eq. 8),
   u = p(v) / q(v) with p(v) = (1 + v² − 2v cos β)(a² − c²)/b² − v² + 1 and
   q(v) = 2 (cos γ − v cos α); substituting it into c²(1 + v² − 2v cos β) =
   b²(1 + u² − 2u cos γ) and multiplying by q² gives Grunert's quartic in v (Haralick
   eq. 9), formed here by polynomial products rather than from its printed
   coefficients. Each real root gives the three points in the camera frame, s_i j_i, and
   the orientation follows by the absolute orientation of those three points (the SVD
   solution of Arun, Huang & Blostein 1987, with Umeyama's 1991 reflection correction).
   A fourth point chooses among the up to four solutions. Several well-spread triples
   are tried, so a triple that is nearly collinear or seen from its danger cylinder
   does not decide the outcome.
2. The linear solutions where they apply: a plane-to-image homography for (nearly)
   coplanar points (its decomposition gives R and X0; Hartley & Zisserman 2003 §8.1)
   and the direct linear transformation (Abdel-Aziz & Karara 1971) with six or more
   points that are not coplanar, both with Hartley's normalisation.

The refinement minimises the reprojection error in normalised image coordinates
(xn = −Xc/Zc, yn = −Yc/Zc, ``adjust.initial_values.normalised_rays``) over the six
exterior parameters, with step halving.

A configuration that cannot be resected is named: fewer than four points, points
(nearly) on one line, or no candidate that puts the points in front of the camera.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
from numpy.polynomial import polynomial as npoly

from .errors import AdjustmentError
from .rotation import orthonormalise, rotation_from_vector, skew

_D = np.diag([1.0, 1.0, -1.0])
COLLINEAR_RATIO = 1e-3    # second singular value of the centred points below this share of the first
TRIPLES = 12              # the most point triples tried by the three-point solution


def unit_rays(xn: np.ndarray) -> np.ndarray:
    """(n, 3) unit directions in the camera frame of normalised image coordinates:
    (xn, yn, −1) / |·| (the camera looks along −z)."""
    d = np.c_[xn, -np.ones(len(xn))]
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def absolute_orientation(world: np.ndarray, cam: np.ndarray):
    """R_cam_world and X0 with cam ≈ R (world − X0), least squares (Arun et al. 1987,
    with Umeyama's 1991 correction so that det R = +1)."""
    cw, cc = world.mean(axis=0), cam.mean(axis=0)
    H = (cam - cc).T @ (world - cw)
    U, _, Vt = np.linalg.svd(H)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ S @ Vt
    return R, cw - R.T @ cc


def grunert_distances(rays: np.ndarray, xyz: np.ndarray) -> list:
    """The distances (s1, s2, s3) from the projection centre to three points with unit
    rays ``rays`` (3, 3): the positive real solutions of Grunert's quartic (module
    docstring, Haralick et al. 1994 eq. 8-9)."""
    j1, j2, j3 = rays
    ca, cb, cg = j2 @ j3, j1 @ j3, j1 @ j2
    a2 = np.sum((xyz[1] - xyz[2]) ** 2)
    b2 = np.sum((xyz[0] - xyz[2]) ** 2)
    c2 = np.sum((xyz[0] - xyz[1]) ** 2)
    k = (a2 - c2) / b2
    base = np.array([1.0, -2.0 * cb, 1.0])           # 1 − 2v cos β + v², ascending powers
    p = npoly.polyadd(k * base, [1.0, 0.0, -1.0])    # u·q(v)
    q = np.array([2.0 * cg, -2.0 * ca])              # q(v) = 2 (cos γ − v cos α)
    q2 = npoly.polymul(q, q)
    quartic = npoly.polysub(b2 * npoly.polysub(npoly.polyadd(q2, npoly.polymul(p, p)),
                                               2.0 * cg * npoly.polymul(p, q)),
                            c2 * npoly.polymul(base, q2))
    if not np.all(np.isfinite(quartic)) or np.abs(quartic).max() == 0:
        return []
    roots = npoly.polyroots(quartic)
    out = []
    for v in roots.real[np.abs(roots.imag) <= 1e-6 * np.maximum(1.0, np.abs(roots.real))]:
        qv = npoly.polyval(v, q)
        if v <= 0 or abs(qv) < 1e-12:
            continue
        u = npoly.polyval(v, p) / qv
        den = 1.0 + v * v - 2.0 * v * cb
        if u <= 0 or den <= 0:
            continue
        s1 = np.sqrt(b2 / den)
        out.append((s1, u * s1, v * s1))
    return out


def spread_triples(xyz: np.ndarray, limit: int = TRIPLES) -> list:
    """Up to ``limit`` triples of point indices, those of largest triangle area first,
    among at most eight points chosen far apart (farthest-point order)."""
    n = len(xyz)
    chosen = [int(np.argmax(np.linalg.norm(xyz - xyz.mean(axis=0), axis=1)))]
    dist = np.linalg.norm(xyz - xyz[chosen[0]], axis=1)
    while len(chosen) < min(n, 8):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(xyz - xyz[nxt], axis=1))
    triples = list(combinations(chosen, 3))
    area = [np.linalg.norm(np.cross(xyz[b] - xyz[a], xyz[c] - xyz[a])) for a, b, c in triples]
    return [triples[i] for i in np.argsort(area)[::-1][:limit]]


def three_point_candidates(xyz: np.ndarray, xn: np.ndarray) -> list:
    """(R, X0) of every solution of Grunert's problem over well-spread triples."""
    rays = unit_rays(xn)
    out = []
    for t in spread_triples(xyz):  # a loop over a few triples, not over observations
        t = list(t)
        for s in grunert_distances(rays[t], xyz[t]):
            out.append(absolute_orientation(xyz[t], np.asarray(s)[:, None] * rays[t]))
    return out


def reprojection_cost(R, X0, xyz, xn) -> float:
    """Sum of squared differences of normalised image coordinates; inf when a point is
    behind or on the plane of the camera."""
    Xc = (xyz - X0) @ R.T
    if np.any(Xc[:, 2] >= 0) or not np.all(np.isfinite(Xc)):
        return np.inf
    pred = -Xc[:, :2] / Xc[:, 2:3]
    return float(((pred - xn) ** 2).sum())


def refine_normalised(R, X0, xyz, xn, iterations: int = 30):
    """Gauss-Newton on the six exterior parameters in normalised image coordinates,
    R ← exp([δθ]×) R, X0 ← X0 + δX0 (``adjust.rotation``), with step halving."""
    cost = reprojection_cost(R, X0, xyz, xn)
    for _ in range(iterations):
        Xc = (xyz - X0) @ R.T
        z = Xc[:, 2]
        # d(−Xc_a/Zc)/dXc = [−1/z, 0, Xc_a/z²]; dXc/dθ = −[Xc]×, dXc/dX0 = −R
        dp = np.zeros((len(xyz), 2, 3))
        dp[:, 0, 0] = dp[:, 1, 1] = -1.0 / z
        dp[:, :, 2] = Xc[:, :2] / (z * z)[:, None]
        J = np.concatenate([dp @ -skew(Xc), dp @ -R], axis=2).reshape(-1, 6)
        e = (-Xc[:, :2] / z[:, None] - xn).ravel()
        dx = np.linalg.lstsq(J, -e, rcond=None)[0]
        t = 1.0
        while t > 1e-6:
            Rt, X0t = rotation_from_vector(t * dx[:3]) @ R, X0 + t * dx[3:]
            ct = reprojection_cost(Rt, X0t, xyz, xn)
            if ct < cost:
                break
            t *= 0.5
        if t <= 1e-6:
            break
        R, X0, cost = Rt, X0t, ct
        if np.abs(t * dx).max() < 1e-14 * max(1.0, np.abs(X0).max()):
            break
    return orthonormalise(R), X0


def check_configuration(xyz: np.ndarray, what: str = "known") -> None:
    """Refuse what no resection can orient: fewer than four points, or points on one line
    (``what`` describes the points in the message)."""
    n = len(xyz)
    if n < 4:
        raise AdjustmentError(f"only {n} {what} point{'s' if n != 1 else ''}, a resection needs four")
    sv = np.linalg.svd(xyz - xyz.mean(axis=0), compute_uv=False)
    if sv[1] <= COLLINEAR_RATIO * sv[0]:
        raise AdjustmentError(f"the {n} {what} points are nearly collinear, a resection needs points "
                              f"off one line")


def resect(xyz: np.ndarray, xn: np.ndarray, what: str = "known"):
    """R_cam_world and X0 of an image from n ≥ 4 known points ``xyz`` (n, 3) and their
    normalised image coordinates ``xn`` (n, 2), in any configuration (module docstring).
    Raises AdjustmentError with the reason when the points cannot orient the image."""
    xyz, xn = np.asarray(xyz, float), np.asarray(xn, float)
    check_configuration(xyz, what)
    candidates = three_point_candidates(xyz, xn)
    try:
        candidates.append(resect_linear(xyz, xn))
    except (AdjustmentError, np.linalg.LinAlgError):
        pass
    costs = [reprojection_cost(R, X0, xyz, xn) for R, X0 in candidates]
    if not candidates or not np.isfinite(min(costs)):
        raise AdjustmentError(f"no orientation puts the {len(xyz)} {what} points in front of the camera "
                              f"(are they identified correctly?)")
    R, X0 = candidates[int(np.argmin(costs))]
    return refine_normalised(R, X0, xyz, xn)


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
    """R_cam_world and X0 from the linear solutions: the homography of (nearly) coplanar
    points (four or more), the DLT of six or more points that are not."""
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
            raise AdjustmentError("the linear resection needs at least six known non-coplanar points")
        P = _dlt(xyz, xn)
        M = P[:, :3]
        lam = -np.cbrt(np.linalg.det(M))
        R = orthonormalise(_D @ M / lam)
        X0 = -np.linalg.solve(M, P[:, 3])
        if (R @ (centre - X0))[2] > 0:  # chose the mirror solution: points behind
            R = orthonormalise(-_D @ M / lam)
    return R, X0
