"""Approximate values for the bundle adjustment: resection and intersection.

Faig (1976) ch. 4 obtains initial orientations by space resection from known points
and initial object coordinates by intersection. Here:

0. images whose approximate orientation is given (a start-orientation file) start
   from it;
1. every other image seeing at least four known or intersected points is resected
   (``adjust.resection``: Grunert's three-point solution over well-spread triples and
   the linear solutions, in any configuration of four or more points), then refined by
   Gauss-Newton on the collinearity equations with the current interior orientation;
   all the images of a pass together, in arrays over the images
   (``resect_images_together``; ``batched=False`` does them one by one, the reference);
2. every point seen in at least two oriented images is intersected (least-squares
   point nearest to all rays);
3. repeat until every image is oriented or no progress is made.
"""

from __future__ import annotations

import numpy as np

from .blas_threads import blas_threads
from .collinearity import image_equations
from .errors import AdjustmentError
from .network import Network
from .resection import lstsq_many, resect, resect_many, settled, step_halving
from .resection import resect_linear  # noqa: F401  (its home was this module)
from .rotation import rotation_from_vector

BATCH_POINTS = 40_000  # image-point slots of one batch of images resected together (bounds the memory)


def normalised_rays(net: Network, io: np.ndarray) -> np.ndarray:
    """(m, 2) ideal image coordinates divided by c: xn = -Xc/Zc, yn = -Yc/Zc."""
    xy, _ = net.observations_mm()
    block = net.image_block[net.obs_image]
    p = io[block]
    xb, yb = xy[:, 0] - p[:, 1], xy[:, 1] - p[:, 2]
    from .camera import correction
    dx, dy = correction(xb, yb, *[p[:, i] for i in range(3, 10)])
    out = np.stack([(xb + dx) / p[:, 0], (yb + dy) / p[:, 0]], axis=1)
    for b in np.flatnonzero(net.block_constants()[:, 0] != 0):  # distorting models, block by block
        sel = block == b
        cam = net.cameras[net.block_camera[b]].camera.with_io(io[b])
        xi, yi = cam.ideal_from_measured(xy[sel, 0], xy[sel, 1])
        out[sel] = np.stack([xi, yi], axis=1) / cam.c
    return out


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
    const = net.block_constants()

    def equations(Rj, X0j, io_, jac=True):
        return image_equations(io_, Rj[None], X0j[None], xyz, blocks, zeros, net.obs_point[sel], xy, cov, jac,
                               const=const)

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


def padded_slots(batch: np.ndarray, n: int):
    """The slot of every row within its batch entry (rows in their order) and the padded
    width K, for laying rows of ``batch`` (m,) in 0..n-1 out as (n, K) arrays."""
    order = np.argsort(batch, kind="stable")
    counts = np.bincount(batch, minlength=n)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.empty(len(batch), int)
    slot[order] = np.arange(len(batch)) - starts[batch[order]]
    return slot, max(int(counts.max(initial=0)), 1)


def refine_resections(net: Network, io, R, X0, xyz, images: np.ndarray, known: np.ndarray,
                      iterations: int = 15, observations=None):
    """:func:`refine_resection` of many images at once, R (N, 3, 3) and X0 (N, 3) of the
    images ``images`` (N,): Gauss-Newton on the collinearity equations (Marshall 1989
    eq. 2.11-2.12) of each image's known points, each image with its own step halving
    and stopping rule. ``observations``: ``net.observations_mm()`` when already at hand."""
    xy, cov = net.observations_mm() if observations is None else observations
    N = len(images)
    lookup = np.full(net.n_images, -1)
    lookup[images] = np.arange(N)
    rows = np.flatnonzero((lookup[net.obs_image] >= 0) & known[net.obs_point])
    b = lookup[net.obs_image[rows]]
    slot, K = padded_slots(b, N)
    blocks, points, xy, cov = net.image_block[net.obs_image[rows]], net.obs_point[rows], xy[rows], cov[rows]
    n_rows = 2 * np.bincount(b, minlength=N)
    const = net.block_constants()

    def equations(Rb, X0b, use, jac):
        r = use[b]
        return image_equations(io, Rb, X0b, xyz, blocks[r], b[r], points[r], xy[r], cov[r], jac, const=const), r

    def costs(Rb, X0b, use):
        out, r = equations(Rb, X0b, use, False)
        e2 = (out["e"] ** 2).sum(axis=1)
        bad = ~np.isfinite(e2)
        c = np.bincount(b[r], np.where(bad, 0.0, e2), minlength=N)
        return np.where(np.bincount(b[r], bad, minlength=N) > 0, np.inf, c)

    R, X0 = np.array(R, float), np.array(X0, float)
    if not len(rows):
        return R, X0
    c0 = costs(R, X0, np.ones(N, bool))
    active = np.ones(N, bool)
    for _ in range(iterations):
        a = np.flatnonzero(active)
        if not len(a):
            break
        out, r = equations(R, X0, active, True)
        J, e = np.zeros((N, K, 2, 6)), np.zeros((N, K, 2))
        J[b[r], slot[r]], e[b[r], slot[r]] = out["J_eo"], out["e"]
        J, e = J[a].reshape(len(a), -1, 6), e[a].reshape(len(a), -1)
        finite = np.isfinite(J).all(axis=(1, 2)) & np.isfinite(e).all(axis=1)
        if not finite.all():  # an image whose equations are not finite here keeps where it is
            active[a[~finite]] = False
            a, J, e = a[finite], J[finite], e[finite]
            if not len(a):
                break
        scale = np.maximum(np.linalg.norm(J, axis=1), 1e-300)  # columns of very different size
        dx = lstsq_many(J / scale[:, None], -e, n_rows[a]) / scale

        def trial_cost(Rs, X0s, s):
            Rf, X0f, use = R.copy(), X0.copy(), np.zeros(N, bool)
            Rf[a[s]], X0f[a[s]], use[a[s]] = Rs, X0s, True
            return costs(Rf, X0f, use)[a[s]]

        t, Rt, X0t, ct = step_halving(dx, R[a], X0[a], c0[a], 1e-4, trial_cost, settled(J, dx, c0[a]))
        took = t > 1e-4
        R[a[took]], X0[a[took]], c0[a[took]] = Rt[took], X0t[took], ct[took]
        small = np.abs(t[:, None] * dx).max(axis=1) < 1e-12 * np.maximum(1.0, np.abs(X0t).max(axis=1))
        active[a[~took | small]] = False
    return R, X0


def resect_images_one_by_one(net: Network, io, rays, xyz, have, images, what="known or intersected"):
    """R (N, 3, 3), X0 (N, 3) of the images ``images`` resected from their points in
    ``have`` (``adjust.resection.resect``, then :func:`refine_resection`), one image at a
    time, and for each image None or the reason it could not be oriented."""
    R, X0, why = np.tile(np.eye(3), (len(images), 1, 1)), np.zeros((len(images), 3)), []
    for k, j in enumerate(images):  # loop over images, not observations
        sel = (net.obs_image == j) & have[net.obs_point]
        try:
            Rj, X0j = resect(xyz[net.obs_point[sel]], rays[sel], what)
        except AdjustmentError as exc:
            why.append(str(exc))
            continue
        R[k], X0[k] = refine_resection(net, io, Rj, X0j, np.nan_to_num(xyz), j, have)
        why.append(None)
    return R, X0, why


def image_batches(count: np.ndarray, budget: int = BATCH_POINTS) -> list:
    """Indices of images in batches of similar point counts whose padded size (images ×
    the largest count) stays within ``budget`` (one image alone may exceed it)."""
    order = np.argsort(count, kind="stable")
    batches, start = [], 0
    for stop in range(1, len(order) + 1):  # a loop over images
        if stop == len(order) or (stop + 1 - start) * max(int(count[order[stop]]), 1) > budget:
            batches.append(order[start:stop])
            start = stop
    return batches


def resect_images_together(net: Network, io, rays, xyz, have, images, what="known or intersected"):
    """:func:`resect_images_one_by_one` for all the images at once: the resections
    (``adjust.resection.resect_many``) and their refinement (:func:`refine_resections`)
    vectorised over batches of images."""
    R, X0, why = np.tile(np.eye(3), (len(images), 1, 1)), np.zeros((len(images), 3)), [None] * len(images)
    lookup = np.full(net.n_images, -1)
    lookup[images] = np.arange(len(images))
    rows = np.flatnonzero((lookup[net.obs_image] >= 0) & have[net.obs_point])
    b = lookup[net.obs_image[rows]]
    observations = net.observations_mm()
    xyz_known = np.nan_to_num(xyz)
    for batch in image_batches(np.bincount(b, minlength=len(images)), BATCH_POINTS):  # a loop over batches of images
        position = np.full(len(images), -1)
        position[batch] = np.arange(len(batch))
        r = rows[position[b] >= 0]
        pb = position[b[position[b] >= 0]]
        slot, K = padded_slots(pb, len(batch))
        P, xn, mask = np.zeros((len(batch), K, 3)), np.zeros((len(batch), K, 2)), np.zeros((len(batch), K), bool)
        P[pb, slot], xn[pb, slot], mask[pb, slot] = xyz_known[net.obs_point[r]], rays[r], True
        Rb, X0b, reasons = resect_many(P, xn, mask, what)
        ok = np.array([w is None for w in reasons], bool)
        R[batch[ok]], X0[batch[ok]] = refine_resections(net, io, Rb[ok], X0b[ok], xyz_known, images[batch[ok]],
                                                        have, observations=observations)
        for k in np.flatnonzero(~ok):  # a loop over the images that failed, for their messages
            why[batch[k]] = reasons[k]
    return R, X0, why


def intersect(net: Network, R, X0, io, oriented: np.ndarray, rays: np.ndarray, behind_images: bool = False):
    """Least-squares intersection of all rays of every point from oriented images.

    Returns xyz (n_points, 3) and a mask of the points intersected: at least two rays,
    well conditioned, and in front of every camera whose ray it is on (two images from
    nearly one place put a noisy intersection behind them; such a point would mislead
    the resections that start from it). ``behind_images``: also the number of rays per
    image whose intersection lies behind it (n_images,), for the messages."""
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
    depth = np.einsum("ma,ma->m", np.nan_to_num(xyz[p]) - X0[j], d)
    behind_ray = (depth <= 0) & good[p]
    behind = np.bincount(p, weights=behind_ray, minlength=net.n_points) > 0
    good &= ~behind
    xyz[behind] = np.nan
    if behind_images:
        return xyz, good, np.bincount(j[behind_ray], minlength=net.n_images)
    return xyz, good


def approximate_orientations(net: Network, known_xyz: np.ndarray, known: np.ndarray, io=None, given=None,
                             *, batched: bool = True, strips_fallback: bool = True):
    """Initial R, X0 of every image and xyz of every point (:func:`resected_orientations`).

    Where resection from the known points cannot orient every image (an aerial block
    whose control is at its corners and in chains) and no orientation is given, an
    aerial block, its images named "<strip>.<number>", is started the way the USC&GS
    Block Analytic Aerotriangulation starts its bundle (Faig 1976 §7.2): stereo models
    connected into strips, the strips adjusted by polynomials to the control, every
    image resected from the points they give (``adjust.aerial.network_models``)."""
    try:
        return resected_orientations(net, known_xyz, known, io, given, batched=batched)
    except AdjustmentError as failed:
        from .aerial.network_models import known_control, strip_start, strips_from_labels
        strips = strips_from_labels(net.image_ids) if strips_fallback and given is None else None
        if strips is None:
            raise
        try:
            return strip_start(net, strips, known_control(net, np.asarray(known_xyz, float), np.asarray(known, bool)))
        except AdjustmentError:
            raise failed from None


def resected_orientations(net: Network, known_xyz: np.ndarray, known: np.ndarray, io=None, given=None,
                          *, batched: bool = True):
    """Initial R, X0 of every image and xyz of every point from the known points.

    ``known_xyz`` (n_points, 3) with ``known`` (n_points,) bool marking points whose
    coordinates are given (control or approximations). ``given``: optional (R, X0,
    mask) of approximate orientations given for some images (``mask`` (n_images,)
    bool); those images start from them, the others are resected. Raises
    AdjustmentError naming the images that could not be oriented and why.
    ``batched=False`` resects the images of each pass one by one (the reference the
    batched path is tested and timed against; the same results to the refinement's
    tolerance).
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
    resect_images = resect_images_together if batched else resect_images_one_by_one
    grow_points(net, R, X0, io, oriented, rays, xyz, have, known)
    while not oriented.all():
        todo = np.flatnonzero(~oriented)
        with blas_threads(0):  # products of a few dozen columns: one BLAS thread (adjust.blas_threads)
            Rn, X0n, reasons = resect_images(net, io, rays, xyz, have, todo)
        done = np.array([r is None for r in reasons], bool)
        R[todo[done]], X0[todo[done]] = Rn[done], X0n[done]
        oriented[todo[done]] = True
        why.update((int(j), r) for j, r in zip(todo[~done], np.asarray(reasons, object)[~done]))
        grew = grow_points(net, R, X0, io, oriented, rays, xyz, have, known)
        if not done.any() and not grew:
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
        if not len(few):
            behind = intersect(net, R, X0, io, oriented, rays, behind_images=True)[2]
            if behind.any():  # the rays meet, but behind a camera: that image's orientation is wrong
                worst = np.argsort(-behind, kind="stable")[:int(np.count_nonzero(behind))]
                named = ", ".join(f"{net.image_ids[k]} ({behind[k]} rays)" for k in worst[:3])
                reason = (f"their rays meet behind image(s) {named}: the approximate orientation of "
                          f"{'that image' if len(worst) == 1 else 'those images'} is wrong (turned by 180°?)")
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
