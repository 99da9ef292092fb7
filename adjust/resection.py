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

``resect_many`` does the same for many images at once, every step vectorised over the
images (and their triples and candidates), for the start values of a whole network.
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
SETTLED = 1e-14           # a batched Gauss-Newton step promising less of the cost than this share is not tried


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


# -- many images at once ------------------------------------------------------------------
#
# The same resection for a batch of images, vectorised over the images: the known points
# of image i are the rows of xyz[i] (N, K, 3) and xn[i] (N, K, 2) where mask[i] (N, K)
# is True (padding rows are zero and count for nothing). Every step is the one above;
# ``tests/test_start_values_speed.py`` compares the two.

def configuration_messages(count: np.ndarray, sv: np.ndarray, what: str = "known") -> list:
    """:func:`check_configuration` for many images: the message of each image that no
    resection can orient, None for the others, from the number of points ``count`` (N,)
    and the singular values ``sv`` (N, 3) of the centred points."""
    out = []
    for n, s in zip(count.tolist(), sv):  # a loop over images, for their messages
        if n < 4:
            out.append(f"only {n} {what} point{'s' if n != 1 else ''}, a resection needs four")
        elif s[1] <= COLLINEAR_RATIO * s[0]:
            out.append(f"the {n} {what} points are nearly collinear, a resection needs points off one line")
        else:
            out.append(None)
    return out


def centred_points(xyz: np.ndarray, mask: np.ndarray):
    """Centre (N, 3), singular values (N, 3) and right singular vectors Vt (N, 3, 3) of
    every image's centred points (the padding rows are zero)."""
    w = mask[..., None]
    centre = (xyz * w).sum(axis=1) / np.maximum(mask.sum(axis=1), 1)[:, None]
    _, sv, Vt = np.linalg.svd((xyz - centre[:, None]) * w, full_matrices=False)
    return centre, sv, Vt


def spread_triples_many(xyz: np.ndarray, mask: np.ndarray, limit: int = TRIPLES):
    """:func:`spread_triples` for many images: (N, limit, 3) point indices and (N, limit)
    validity (an image with fewer points has fewer triples)."""
    rows = np.arange(len(xyz))
    count = mask.sum(axis=1)
    centre = (xyz * mask[..., None]).sum(axis=1) / np.maximum(count, 1)[:, None]
    far = np.where(mask, np.linalg.norm(xyz - centre[:, None], axis=2), -np.inf)
    chosen = np.zeros((len(xyz), 8), int)
    chosen[:, 0] = np.argmax(far, axis=1)
    dist = np.where(mask, np.linalg.norm(xyz - xyz[rows, chosen[:, 0]][:, None], axis=2), -np.inf)
    for i in range(1, 8):  # farthest-point order, eight points
        chosen[:, i] = np.argmax(dist, axis=1)
        dist = np.minimum(dist, np.linalg.norm(xyz - xyz[rows, chosen[:, i]][:, None], axis=2))
    slots = np.array(list(combinations(range(8), 3)))
    valid = slots.max(axis=1)[None] < np.minimum(count, 8)[:, None]
    idx = chosen[:, slots]
    P = xyz[rows[:, None, None], idx]
    area = np.where(valid, np.linalg.norm(np.cross(P[:, :, 1] - P[:, :, 0], P[:, :, 2] - P[:, :, 0]), axis=2), -1.0)
    order = np.argsort(area, axis=1)[:, ::-1][:, :limit]
    return np.take_along_axis(idx, order[..., None], axis=1), np.take_along_axis(valid, order, axis=1)


def _polymul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Products of polynomials (..., n) and (..., k), ascending coefficients."""
    out = np.zeros(a.shape[:-1] + (a.shape[-1] + b.shape[-1] - 1,))
    for i in range(a.shape[-1]):  # a loop over coefficients
        out[..., i:i + b.shape[-1]] += a[..., i:i + 1] * b
    return out


def grunert_quartics(rays: np.ndarray, xyz: np.ndarray):
    """Grunert's quartic in v of many triples (Haralick et al. 1994 eq. 8-9, as
    :func:`grunert_distances`): its coefficients (T, 5), those of p(v) (T, 3) and q(v)
    (T, 2), cos β and b² (T,), from unit rays and points (T, 3, 3)."""
    j1, j2, j3 = rays[:, 0], rays[:, 1], rays[:, 2]
    ca, cb, cg = (j2 * j3).sum(1), (j1 * j3).sum(1), (j1 * j2).sum(1)
    a2 = ((xyz[:, 1] - xyz[:, 2]) ** 2).sum(1)
    b2 = ((xyz[:, 0] - xyz[:, 2]) ** 2).sum(1)
    c2 = ((xyz[:, 0] - xyz[:, 1]) ** 2).sum(1)
    one = np.ones_like(ca)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        k = (a2 - c2) / b2
        base = np.stack([one, -2.0 * cb, one], axis=1)
        p = k[:, None] * base + np.array([1.0, 0.0, -1.0])
        q = np.stack([2.0 * cg, -2.0 * ca], axis=1)
        q2 = _polymul(q, q)
        inner = np.pad(q2, ((0, 0), (0, 2))) + _polymul(p, p) - 2.0 * cg[:, None] * np.pad(_polymul(p, q), ((0, 0), (0, 1)))
        quartic = b2[:, None] * inner - c2[:, None] * _polymul(base, q2)
    return quartic, p, q, cb, b2


def grunert_distances_many(rays: np.ndarray, xyz: np.ndarray):
    """:func:`grunert_distances` for many triples: the distances (T, 4, 3) of up to four
    solutions each and their validity (T, 4). The roots are the eigenvalues of the
    quartic's companion matrix (as ``numpy.polynomial.polynomial.polyroots``)."""
    quartic, p, q, cb, b2 = grunert_quartics(rays, xyz)
    T = len(quartic)
    usable = np.all(np.isfinite(quartic), axis=1) & (np.abs(quartic).max(axis=1) > 0)
    lead = np.where(usable, quartic[:, 4], 1.0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        companion = np.zeros((T, 4, 4))
        companion[:, [1, 2, 3], [0, 1, 2]] = 1.0
        companion[:, :, 3] = -quartic[:, :4] / lead[:, None]
    regular = usable & (quartic[:, 4] != 0) & np.all(np.isfinite(companion), axis=(1, 2))
    roots = np.zeros((T, 4), complex)
    roots[regular] = np.linalg.eigvals(companion[regular])
    v = roots.real
    real = regular[:, None] & (np.abs(roots.imag) <= 1e-6 * np.maximum(1.0, np.abs(v)))
    qv = q[:, :1] + q[:, 1:] * v
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (p[:, :1] + v * (p[:, 1:2] + v * p[:, 2:])) / qv
        den = 1.0 + v * v - 2.0 * v * cb[:, None]
        ok = real & (v > 0) & (np.abs(qv) >= 1e-12) & (u > 0) & (den > 0)
        s1 = np.sqrt(np.where(ok, b2[:, None] / np.where(ok, den, 1.0), 0.0))
    s = np.stack([s1, u * s1, v * s1], axis=2)
    for t in np.flatnonzero(usable & ~regular):  # the rare quartic of lower degree
        sols = grunert_distances(rays[t], xyz[t])
        ok[t] = np.arange(4) < len(sols)
        if sols:
            s[t, :len(sols)] = sols
    return np.where(ok[..., None], s, 0.0), ok


def absolute_orientation_many(world: np.ndarray, cam: np.ndarray):
    """:func:`absolute_orientation` of many point sets (C, n, 3): R (C, 3, 3), X0 (C, 3)."""
    cw, cc = world.mean(axis=1), cam.mean(axis=1)
    H = np.einsum("cia,cib->cab", cam - cc[:, None], world - cw[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(U @ Vt))
    U[:, :, 2] *= np.where(d == 0, 1.0, d)[:, None]
    R = U @ Vt
    return R, cw - np.einsum("cba,cb->ca", R, cc)


def three_point_candidates_many(xyz: np.ndarray, xn: np.ndarray, mask: np.ndarray):
    """:func:`three_point_candidates` for many images: R (N, C, 3, 3), X0 (N, C, 3) and
    validity (N, C), C = 4 solutions of each of ``TRIPLES`` triples."""
    N = len(xyz)
    d = np.concatenate([xn, -np.ones(xn.shape[:2] + (1,))], axis=2)
    rays = d / np.linalg.norm(d, axis=2, keepdims=True)
    triples, valid = spread_triples_many(xyz, mask)
    rows = np.arange(N)[:, None, None]
    tr_rays = rays[rows, triples].reshape(-1, 3, 3)
    tr_xyz = xyz[rows, triples].reshape(-1, 3, 3)
    s, ok = grunert_distances_many(tr_rays, tr_xyz)
    ok &= valid.reshape(-1)[:, None]
    world = np.repeat(tr_xyz, 4, axis=0)
    cam = (s[..., None] * tr_rays[:, None]).reshape(-1, 3, 3)
    R, X0 = np.tile(np.eye(3), (len(world), 1, 1)), np.zeros((len(world), 3))
    good = ok.reshape(-1)
    R[good], X0[good] = absolute_orientation_many(world[good], cam[good])
    return R.reshape(N, -1, 3, 3), X0.reshape(N, -1, 3), ok.reshape(N, -1)


def reprojection_costs(R: np.ndarray, X0: np.ndarray, xyz: np.ndarray, xn: np.ndarray, mask: np.ndarray):
    """:func:`reprojection_cost` of candidates R (N, C, 3, 3), X0 (N, C, 3) of many
    images: (N, C), inf where a point is behind or on the plane of the camera. Xc =
    R (X − m) − R (X0 − m) with m the centre of the image's points: one product of each
    image's points with all its candidates, without the rounding of large coordinates."""
    N, C, K = R.shape[0], R.shape[1], xyz.shape[1]
    m = (xyz * mask[..., None]).sum(axis=1) / np.maximum(mask.sum(axis=1), 1)[:, None]
    RX0 = np.einsum("ncab,ncb->nca", R, X0 - m[:, None])
    Xc = (R.reshape(N, 3 * C, 3) @ np.swapaxes(xyz - m[:, None], 1, 2)).reshape(N, C, 3, K) - RX0[..., None]
    w = mask[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        z = np.where(w, Xc[:, :, 2], -1.0)
        bad = (z >= 0) | ~np.isfinite(Xc[:, :, 0] + Xc[:, :, 1] + z)
        cost = np.where(w, (Xc[:, :, 0] / z + xn[:, None, :, 0]) ** 2 + (Xc[:, :, 1] / z + xn[:, None, :, 1]) ** 2,
                        0.0).sum(axis=2)
    return np.where(bad.any(axis=2), np.inf, cost)


def lstsq_many(J: np.ndarray, b: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The minimum-norm least-squares solutions of J x = b for many systems (N, M, n),
    (N, M) by SVD, with ``numpy.linalg.lstsq``'s cut-off (rcond = eps · max(rows, n),
    ``rows`` (N,) the rows that are not padding)."""
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    cut = np.finfo(float).eps * np.maximum(rows, J.shape[2])[:, None] * s[:, :1]
    inv = np.where(s > cut, 1.0 / np.where(s > 0, s, 1.0), 0.0)
    return np.einsum("nji,nj->ni", Vt, inv * np.einsum("nmj,nm->nj", U, b))


def _normalise_many(pts: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Hartley's normalising transforms (N, d+1, d+1) of many point sets (N, K, d)."""
    w = mask[..., None]
    mean = (pts * w).sum(axis=1) / mask.sum(axis=1)[:, None]
    spread = np.where(mask, np.sqrt(((pts - mean[:, None]) ** 2).sum(axis=2)), 0.0).sum(axis=1) / mask.sum(axis=1)
    scale = np.sqrt(2.0) / np.maximum(spread, 1e-300)
    T = np.tile(np.eye(pts.shape[2] + 1), (len(pts), 1, 1))
    T[:, :-1, :-1] *= scale[:, None, None]
    T[:, :-1, -1] = -scale[:, None] * mean
    return T


def _dlt_many(src: np.ndarray, dst: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """:func:`_dlt` for many point sets: P (N, 3, k) with dst ~ P src, by SVD with
    Hartley's normalisation; the padding rows of the design matrix are zero."""
    Ts, Td = _normalise_many(src, mask), _normalise_many(dst, mask)
    s = np.einsum("nkb,nab->nka", np.concatenate([src, np.ones(src.shape[:2] + (1,))], axis=2), Ts)
    d = np.einsum("nkb,nab->nka", np.concatenate([dst, np.ones(dst.shape[:2] + (1,))], axis=2), Td)
    N, K, k = s.shape
    A = np.zeros((N, max(K, 3 * k), 2, 3 * k))  # at least as many rows as columns
    w = mask[..., None]
    A[:, :K, 0, 0:k] = s * w
    A[:, :K, 0, 2 * k:] = -d[:, :, :1] * s * w
    A[:, :K, 1, k:2 * k] = s * w
    A[:, :K, 1, 2 * k:] = -d[:, :, 1:2] * s * w
    P = np.linalg.svd(A.reshape(N, -1, 3 * k), full_matrices=False)[2][:, -1].reshape(N, 3, k)
    return np.linalg.inv(Td) @ P @ Ts


def _plane_homography_pose(xyz, xn, mask, centre, Vt):
    """R, X0 from the plane-to-image homography of (nearly) coplanar points, as in
    :func:`resect_linear` (Hartley & Zisserman 2003 §8.1), for many images."""
    e = np.stack([Vt[:, 0], Vt[:, 1], np.cross(Vt[:, 0], Vt[:, 1])], axis=1)
    ab = np.einsum("nkc,nac->nka", xyz - centre[:, None], e[:, :2])
    H = _dlt_many(ab, xn, mask)
    lam = 1.0 / np.linalg.norm(H[:, :, 0], axis=1)
    lam = np.where(H[:, 2, 2] * lam < 0, -lam, lam)[:, None]
    r1, r2, t = lam * H[:, :, 0], lam * H[:, :, 1], lam * H[:, :, 2]
    Rp = np.stack([r1, r2, -np.cross(r1, r2)], axis=2) @ e
    R = orthonormalise(_D @ Rp)
    return R, centre - np.einsum("nba,nb->na", R, t @ _D)


def _dlt_pose(xyz, xn, mask, centre):
    """R, X0 and validity from the DLT of points that are not coplanar (Abdel-Aziz &
    Karara 1971), as in :func:`resect_linear`, for many images."""
    P = _dlt_many(xyz, xn, mask)
    M = P[:, :, :3]
    det = np.linalg.det(M)
    ok = np.isfinite(det) & (det != 0)
    M = np.where(ok[:, None, None], M, np.eye(3))
    lam = -np.cbrt(np.where(ok, det, 1.0))[:, None, None]
    R = orthonormalise(_D @ M / lam)
    X0 = -np.linalg.solve(M, P[:, :, 3:])[..., 0]
    mirror = np.einsum("nab,nb->na", R, centre - X0)[:, 2] > 0  # points behind
    R[mirror] = orthonormalise(-_D @ M[mirror] / lam[mirror])
    return R, X0, ok


def resect_linear_many(xyz, xn, mask, centre, sv, Vt):
    """:func:`resect_linear` for many images (``centred_points`` gives centre, sv, Vt):
    R (N, 3, 3), X0 (N, 3) and validity (N,) (six or more points off a plane, or four
    or more on one). A batch whose SVD fails is done image by image."""
    N = len(xyz)
    R, X0, ok = np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3)), np.zeros(N, bool)
    planar = sv[:, 2] < 2e-2 * sv[:, 0]
    spatial = ~planar & (mask.sum(axis=1) >= 6)
    try:
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            if planar.any():
                R[planar], X0[planar] = _plane_homography_pose(xyz[planar], xn[planar], mask[planar],
                                                               centre[planar], Vt[planar])
                ok[planar] = True
            if spatial.any():
                R[spatial], X0[spatial], ok[spatial] = _dlt_pose(xyz[spatial], xn[spatial], mask[spatial],
                                                                 centre[spatial])
    except np.linalg.LinAlgError:
        for i in np.flatnonzero(planar | spatial):  # a loop over images, only when a batch fails
            try:
                R[i], X0[i] = resect_linear(xyz[i][mask[i]], xn[i][mask[i]])
                ok[i] = True
            except (AdjustmentError, np.linalg.LinAlgError):
                ok[i] = False
    ok &= np.all(np.isfinite(R), axis=(1, 2)) & np.all(np.isfinite(X0), axis=1)
    return R, X0, ok


def refine_normalised_many(R, X0, xyz, xn, mask, iterations: int = 30):
    """:func:`refine_normalised` for many images (N, ...), each with its own step halving
    and stopping rule."""
    R, X0 = R.copy(), X0.copy()
    cost = reprojection_costs(R[:, None], X0[:, None], xyz, xn, mask)[:, 0]
    rows = 2 * mask.sum(axis=1)
    active = np.ones(len(R), bool)
    for _ in range(iterations):
        a = np.flatnonzero(active)
        if not len(a):
            break
        Ra, X0a, xyza, xna, ma = R[a], X0[a], xyz[a], xn[a], mask[a]
        Xc = np.einsum("nab,nkb->nka", Ra, xyza - X0a[:, None])
        z = np.where(ma, Xc[..., 2], -1.0)
        # d(−Xc_a/Zc)/dXc = [−1/z, 0, Xc_a/z²]; dXc/dθ = −[Xc]×, dXc/dX0 = −R
        dp = np.zeros(z.shape + (2, 3))
        dp[..., 0, 0] = dp[..., 1, 1] = -1.0 / z
        dp[..., :, 2] = Xc[..., :2] / (z * z)[..., None]
        J = np.concatenate([dp @ -skew(Xc), dp @ -Ra[:, None]], axis=3) * ma[..., None, None]
        e = np.where(ma[..., None], -Xc[..., :2] / z[..., None] - xna, 0.0)
        J = J.reshape(len(a), -1, 6)
        dx = lstsq_many(J, -e.reshape(len(a), -1), rows[a])
        t, Rt, X0t, ct = step_halving(dx, Ra, X0a, cost[a], 1e-6,
                                       lambda Rs, X0s, s: reprojection_costs(Rs[:, None], X0s[:, None], xyza[s],
                                                                             xna[s], ma[s])[:, 0],
                                       settled(J, dx, cost[a]))
        took = t > 1e-6
        R[a[took]], X0[a[took]], cost[a[took]] = Rt[took], X0t[took], ct[took]
        small = np.abs(t[:, None] * dx).max(axis=1) < 1e-14 * np.maximum(1.0, np.abs(X0t).max(axis=1))
        active[a[~took | small]] = False
    return orthonormalise(R), X0


def settled(J: np.ndarray, dx: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """True where the Gauss-Newton step dx (N, n) of J (N, M, n) promises to lower the
    cost |e|² by no more than ``SETTLED`` of it: the decrease of the linear model,
    |e|² − |e + J dx|² = |J dx|² at the least-squares step (Nocedal & Wright 2006
    §10.3), is then below what rounding lets the cost show. An infinite cost is never
    settled."""
    return np.isfinite(cost) & (((J @ dx[..., None])[..., 0] ** 2).sum(axis=1) <= SETTLED * cost)


def step_halving(dx, R, X0, cost, t_min, trial_cost, skip=None):
    """Step lengths t (N,) and the trial orientations and costs: for each system the
    first of t = 1, 1/2, 1/4, ... above ``t_min`` whose ``trial_cost(R, X0, systems)``
    is below ``cost``; t ≤ t_min where none is, or where ``skip`` (N,) says not to try."""
    t = np.ones(len(dx))
    Rt, X0t, ct = R.copy(), X0.copy(), np.full(len(dx), np.inf)
    searching = np.ones(len(dx), bool)
    if skip is not None:
        t[skip], searching[skip] = 0.0, False
    while searching.any():
        s = np.flatnonzero(searching)
        Rs = rotation_from_vector(t[s, None] * dx[s, :3]) @ R[s]
        X0s = X0[s] + t[s, None] * dx[s, 3:6]
        cs = trial_cost(Rs, X0s, s)
        better = cs < cost[s]
        Rt[s[better]], X0t[s[better]], ct[s[better]] = Rs[better], X0s[better], cs[better]
        t[s[~better]] *= 0.5
        searching[s[better]] = False
        searching[s[~better][t[s[~better]] <= t_min]] = False
    return t, Rt, X0t, ct


def resect_many(xyz: np.ndarray, xn: np.ndarray, mask: np.ndarray, what: str = "known"):
    """:func:`resect` for many images at once: R (N, 3, 3), X0 (N, 3) and, for each
    image, None or the reason it cannot be oriented (the message :func:`resect` raises).
    ``xyz`` (N, K, 3), ``xn`` (N, K, 2), ``mask`` (N, K): the points of image i are the
    rows where mask[i] is True; padding rows must be finite."""
    xyz, xn, mask = np.asarray(xyz, float), np.asarray(xn, float), np.asarray(mask, bool)
    N = len(xyz)
    xyz, xn = np.where(mask[..., None], xyz, 0.0), np.where(mask[..., None], xn, 0.0)
    count = mask.sum(axis=1)
    centre, sv, Vt = centred_points(xyz, mask)
    why = configuration_messages(count, sv, what)
    R, X0 = np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3))
    tried = np.flatnonzero([w is None for w in why])
    if not len(tried):
        return R, X0, why
    pts, rays, valid = xyz[tried], xn[tried], mask[tried]
    Rc, X0c, ok = three_point_candidates_many(pts, rays, valid)
    Rl, X0l, okl = resect_linear_many(pts, rays, valid, centre[tried], sv[tried], Vt[tried])
    Rc, X0c = np.concatenate([Rc, Rl[:, None]], axis=1), np.concatenate([X0c, X0l[:, None]], axis=1)
    ok = np.concatenate([ok, okl[:, None]], axis=1)
    first = np.argsort(~ok, axis=1, kind="stable")[:, :max(int(ok.sum(axis=1).max()), 1)]  # the candidates found
    Rc, X0c = np.take_along_axis(Rc, first[..., None, None], axis=1), np.take_along_axis(X0c, first[..., None], axis=1)
    ok = np.take_along_axis(ok, first, axis=1)
    cost = np.where(ok, reprojection_costs(Rc, X0c, pts, rays, valid), np.inf)
    best = np.argmin(cost, axis=1)
    found = np.isfinite(cost[np.arange(len(tried)), best])
    for i in tried[~found]:  # a loop over the images that failed, for their messages
        why[i] = (f"no orientation puts the {count[i]} {what} points in front of the camera "
                  f"(are they identified correctly?)")
    oriented = tried[found]
    R[oriented], X0[oriented] = refine_normalised_many(Rc[found, best[found]], X0c[found, best[found]],
                                                       xyz[oriented], xn[oriented], mask[oriented])
    return R, X0, why
