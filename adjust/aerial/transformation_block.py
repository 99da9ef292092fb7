"""The block adjustment of point sets by transformations (Faig 1976 §6.4).

Every point set g (a stereo model, a strip) is carried to the ground by its own
transformation T_g with parameters θ_g; every ground point i is one unknown X_i shared by
all the sets that contain it. The observation equations are, for point i of set g and
for control point i,

    v_ig = X_i − T_g(θ_g, x_ig)            (Faig §6.4 eq. 1a, 3)
    v_i  = X_i − X_i^control               (eq. 2)

weighted by the inverse covariance of T_g(x_ig) (the set's covariance carried to ground
units, eq. 1c) and of the control. Gauss-Newton with the point unknowns eliminated per
point (3 x 3 blocks), the reduced normals in the sets' parameters solved by Cholesky;
the cofactors of the points follow from the reduced inverse,
Q_ii = N_ii⁻¹ + N_ii⁻¹ N_iθ Q_θθ N_θi N_ii⁻¹ (the partitioned inverse, as in the bundle).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from ..errors import AdjustmentError
from .point_sets import PointSet


@dataclass
class Control:
    """Control points: ground coordinates with per-component sigmas (np.inf: that
    component is not controlled, e.g. the height of a horizontal control point)."""
    point_ids: np.ndarray
    xyz: np.ndarray
    sigma: np.ndarray              # (n, 3)

    def weights(self) -> np.ndarray:
        w = np.where(np.isfinite(self.sigma), 1.0 / np.where(np.isfinite(self.sigma), self.sigma, 1.0) ** 2, 0.0)
        return np.einsum("ni,ij->nij", w, np.eye(3))


@dataclass
class BlockSolution:
    point_ids: np.ndarray
    xyz: np.ndarray                # (n, 3) adjusted ground coordinates
    cofactor: np.ndarray           # (n, 3, 3) Q of each point (held components zero)
    thetas: list                   # each set's parameters
    sigma0: float                  # a posteriori, unitless
    redundancy: int
    iterations: int
    residuals: list = field(default_factory=list)   # per set (n_g, 3), ground units
    control_residuals: np.ndarray | None = None
    sigma0_axes: np.ndarray | None = None   # (3,) where X, Y and Z come from separate adjustments
    joint_cofactor: object = None            # callable: point indices -> their (3k, 3k) joint Q

    def joint_covariance(self, indices) -> np.ndarray:
        """σ0² Q of the given points jointly, (3k, 3k), coordinates in point order."""
        s = np.full(3, self.sigma0) if self.sigma0_axes is None else self.sigma0_axes
        scale = np.tile(s, len(indices))
        return self.joint_cofactor(np.asarray(indices, int)) * np.outer(scale, scale)

    @property
    def covariance(self) -> np.ndarray:
        """σ0² Q, the a posteriori covariance of each point."""
        s = np.full(3, self.sigma0) if self.sigma0_axes is None else self.sigma0_axes
        return self.cofactor * np.outer(s, s)

    def select(self, ids) -> np.ndarray:
        where = {p: k for k, p in enumerate(self.point_ids)}
        return np.array([where[p] for p in ids], int)


def set_weights(sets: list[PointSet], transforms, thetas) -> list[np.ndarray]:
    """Each set's weights in ground units: the inverse of J_x C J_xᵀ, J_x = dT/dx
    (central differences), C the set's covariances (Faig §6.4 eq. 1c, scaled to terrain
    units)."""
    out = []
    for s, T, th in zip(sets, transforms, thetas):
        h = 1e-6 * max(float(np.ptp(s.xyz)), 1e-9)
        Jx = np.stack([(T.apply(th, s.xyz + h * e) - T.apply(th, s.xyz - h * e)) / (2 * h) for e in np.eye(3)], axis=2)
        C = Jx @ s.cov @ np.swapaxes(Jx, 1, 2)
        out.append(np.linalg.inv(C))
    return out


def _index(sets, control):
    ids = np.unique(np.concatenate([s.point_ids for s in sets] + [control.point_ids]).astype(str))
    where = {p: k for k, p in enumerate(ids)}
    return ids, [np.array([where[p] for p in s.point_ids.astype(str)], int) for s in sets], \
        np.array([where[p] for p in control.point_ids.astype(str)], int)


def _chain(sets, transforms, known: dict) -> list:
    """Start every set that shares at least three points with what is known, until no
    more can be (the chain of Faig §6.3.1); ``known`` grows with each set started."""
    thetas = [None] * len(sets)
    progressed = True
    while progressed:
        progressed = False
        for g, (s, T) in enumerate(zip(sets, transforms)):   # the sets (models, strips): few
            have = np.array([str(p) in known for p in s.point_ids])
            if thetas[g] is not None or have.sum() < 3:
                continue
            thetas[g] = T.start(s.xyz[have], np.array([known[str(p)] for p in s.point_ids[have]]))
            new = T.apply(thetas[g], s.xyz[~have])
            known.update({str(p): x for p, x in zip(s.point_ids[~have], new)})
            progressed = True
    return thetas


def level_similarity(free: np.ndarray, ground: np.ndarray, sigma: np.ndarray):
    """(s, R, t) mapping a near-level free block onto partial control: the plane
    similarity from the horizontal control (two or more points), then the height scale,
    two tilts and the height shift from the vertical control (three or more), to first
    order in the tilts (a start, refined by the adjustment)."""
    h, v = np.all(np.isfinite(sigma[:, :2]), axis=1), np.isfinite(sigma[:, 2])
    if h.sum() < 2 or v.sum() < 3:
        raise AdjustmentError(f"the block has {h.sum()} horizontal and {v.sum()} vertical control points; "
                              "at least 2 and 3 are needed to place it")
    A = np.zeros((2 * h.sum(), 4))
    A[0::2] = np.column_stack([free[h, 0], -free[h, 1], np.ones(h.sum()), np.zeros(h.sum())])
    A[1::2] = np.column_stack([free[h, 1], free[h, 0], np.zeros(h.sum()), np.ones(h.sum())])
    a, b, tx, ty = np.linalg.lstsq(A, ground[h, :2].reshape(-1), rcond=None)[0]
    lam = float(np.hypot(a, b))
    Rk = np.array([[a, -b, 0.0], [b, a, 0.0], [0.0, 0.0, lam]]) / lam
    plane = lam * free @ Rk.T + [tx, ty, 0.0]
    Av = np.column_stack([plane[v, 0] - plane[v, 0].mean(), plane[v, 1] - plane[v, 1].mean(), np.ones(v.sum())])
    gx, gy, gz = np.linalg.lstsq(Av, ground[v, 2] - plane[v, 2], rcond=None)[0]
    from ..rotation import rotation_from_vector
    tilt = rotation_from_vector(np.array([gy, -gx, 0.0]))
    pivot = np.array([plane[v, 0].mean(), plane[v, 1].mean(), 0.0])
    R = tilt @ Rk
    t = tilt @ (np.array([tx, ty, 0.0]) - pivot) + pivot + [0.0, 0.0, gz]
    return lam, R, t


def start_values(sets, transforms, control: Control, approximations: dict | None = None) -> tuple[list, dict]:
    """θ of every set and the ground approximations. Sets with three or more points of
    known ground position (control known in all three components, or ``approximations``)
    are started by ``T.start``, and the chain goes on through the block from them. Where
    the control is too sparse for that (horizontal control at the corners, heights in
    chains), the sets are chained in the frame of the best-controlled set and that free
    block is placed on the partial control by ``level_similarity`` (vertical
    photography)."""
    known = dict(approximations or {})
    full = np.all(np.isfinite(control.sigma), axis=1)
    known.update({str(p): x for p, x, f in zip(control.point_ids, control.xyz, full) if f})
    thetas = _chain(sets, transforms, dict(known))
    if all(t is not None for t in thetas):
        return thetas, known
    free = _free_block(sets, transforms, control)
    cid = [str(p) for p in control.point_ids]
    have = np.array([p in free for p in cid])
    s, R, t = level_similarity(np.array([free[p] for p in np.array(cid)[have]]), control.xyz[have], control.sigma[have])
    placed = {p: s * R @ x + t for p, x in free.items()}
    placed.update(known)
    thetas = _chain(sets, transforms, placed)
    lost = [st.id for st, th in zip(sets, thetas) if th is None]
    if lost:
        raise AdjustmentError(f"{len(lost)} point sets share fewer than 3 points with the rest of the block "
                              f"(first: {lost[0]}); it cannot be started")
    return thetas, placed


def _free_block(sets, transforms, control) -> dict:
    """Every set chained into the frame of the set holding most control points."""
    cset = set(map(str, control.point_ids))
    first = int(np.argmax([sum(str(p) in cset for p in s.point_ids) for s in sets]))
    s0, T0 = sets[first], transforms[first]
    th0 = T0.start(s0.xyz, s0.xyz)
    known = {str(p): x for p, x in zip(s0.point_ids, T0.apply(th0, s0.xyz))}
    thetas = _chain(sets, transforms, known)
    lost = [st.id for st, th in zip(sets, thetas) if th is None]
    if lost:
        raise AdjustmentError(f"{len(lost)} point sets share fewer than 3 points with the rest of the block "
                              f"(first: {lost[0]}); it cannot be started")
    return known


@dataclass
class _Normals:
    N_pp: np.ndarray               # (n, 3, 3)
    rhs_p: np.ndarray              # (n, 3)
    B: sp.csr_matrix               # (3n, nθ): Σ P J of each point's sets
    N_tt: np.ndarray               # (nθ, nθ)
    rhs_t: np.ndarray              # (nθ,)
    held: np.ndarray               # (n, 3) components no observation weighs


def _normals(sets, idx, transforms, thetas, X, P, control, ctrl_idx, offsets) -> _Normals:
    """The normal equations of v = dX − J dθ − l, l = T(θ, x) − X, and of the control."""
    n, nt = len(X), offsets[-1]
    N_pp, rhs_p, N_tt, rhs_t = np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((nt, nt)), np.zeros(nt)
    rows, cols, vals = [], [], []
    for g, (s, T) in enumerate(zip(sets, transforms)):   # the sets: models or strips
        J = T.jacobian(thetas[g], s.xyz)
        lg = T.apply(thetas[g], s.xyz) - X[idx[g]]
        PJ = P[g] @ J
        np.add.at(N_pp, idx[g], P[g])
        np.add.at(rhs_p, idx[g], np.einsum("nab,nb->na", P[g], lg))
        sl = slice(offsets[g], offsets[g + 1])
        N_tt[sl, sl] = np.einsum("nak,nal->kl", J, PJ)
        rhs_t[sl] = -np.einsum("nak,na->k", PJ, lg)
        p = J.shape[2]
        rows.append(np.repeat((3 * idx[g])[:, None] + np.arange(3), p, axis=1).reshape(-1))
        cols.append(np.tile(np.arange(offsets[g], offsets[g + 1]), len(idx[g]) * 3))
        vals.append(PJ.reshape(-1))
    Pc = control.weights()
    np.add.at(N_pp, ctrl_idx, Pc)
    np.add.at(rhs_p, ctrl_idx, np.einsum("nab,nb->na", Pc, control.xyz - X[ctrl_idx]))
    B = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n, nt))
    held = np.diagonal(N_pp, axis1=1, axis2=2) <= 0
    N_pp = N_pp + np.einsum("na,ab->nab", held.astype(float), np.eye(3))
    return _Normals(N_pp, rhs_p, B, N_tt, rhs_t, held)


def _block_inverse(blocks: np.ndarray) -> sp.bsr_matrix:
    n = len(blocks)
    return sp.bsr_matrix((np.linalg.inv(blocks), np.arange(n), np.arange(n + 1)), shape=(3 * n, 3 * n))


class _ScaledFactor:
    """Cholesky factor of D N D, D = diag(N)^-1/2 (the parameters of a strip polynomial
    differ by powers of the strip length; the scaling makes the factor's pivots comparable)."""

    def __init__(self, N: np.ndarray):
        diag = np.diag(N)
        if np.any(diag <= 0):
            raise AdjustmentError(_SINGULAR)
        self.d = 1.0 / np.sqrt(diag)
        try:
            self.factor = scipy.linalg.cho_factor(self.d[:, None] * N * self.d[None, :])
        except np.linalg.LinAlgError:
            raise AdjustmentError(_SINGULAR) from None
        pivots = np.abs(np.diag(self.factor[0]))
        if pivots.min() ** 2 < 1e-12 * pivots.max() ** 2:
            raise AdjustmentError(_SINGULAR)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        d = self.d if rhs.ndim == 1 else self.d[:, None]
        return d * scipy.linalg.cho_solve(self.factor, d * rhs)


_SINGULAR = ("the block's reduced normals are singular: its control does not fix the datum of every set "
             "(each needs enough control or tie points to the rest)")


def _reduced_solve(nm: _Normals):
    """dθ from the reduced normals (N_θθ − Bᵀ N_pp⁻¹ B) dθ = rhs_θ + Bᵀ N_pp⁻¹ rhs_p, then dX."""
    Minv = _block_inverse(nm.N_pp)
    C = (Minv @ nm.B).tocsr()
    factor = _ScaledFactor(nm.N_tt - (nm.B.T @ C).toarray())
    dt = factor.solve(nm.rhs_t + C.T @ nm.rhs_p.reshape(-1))
    dX = (Minv @ (nm.rhs_p.reshape(-1) + nm.B @ dt)).reshape(-1, 3)
    return dt, np.where(nm.held, 0.0, dX), factor, C, Minv


def point_cofactors(nm: _Normals, factor: _ScaledFactor, C, Minv, chunk: int = 2000) -> np.ndarray:
    """Q_ii = N_ii⁻¹ + C_i Q_θθ C_iᵀ, C = N_pp⁻¹ B (the partitioned inverse), per point."""
    Qt = factor.solve(np.eye(len(nm.rhs_t)))
    n = len(nm.N_pp)
    out = np.linalg.inv(nm.N_pp)
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        Cc = C[3 * a:3 * b].toarray()
        out[a:b] += np.einsum("iak,ibk->iab", (Cc @ Qt).reshape(b - a, 3, -1), Cc.reshape(b - a, 3, -1))
    keep = (~nm.held).astype(float)
    return out * keep[:, :, None] * keep[:, None, :]


def _initial_ground(ids, sets, idx, transforms, thetas, known) -> np.ndarray:
    X, count = np.zeros((len(ids), 3)), np.zeros(len(ids))
    for g, (s, T) in enumerate(zip(sets, transforms)):
        np.add.at(X, idx[g], T.apply(thetas[g], s.xyz))
        np.add.at(count, idx[g], 1.0)
    X /= np.maximum(count, 1)[:, None]
    for k, p in enumerate(ids):
        if count[k] == 0 and p in known:
            X[k] = known[p]
    return X


def _redundancy(P, control, held, offsets) -> int:
    n_obs = sum(int((np.diagonal(p, axis1=1, axis2=2) > 0).sum()) for p in P) + int(np.isfinite(control.sigma).sum())
    return n_obs - int(offsets[-1]) - int((~held).sum())


def _insignificant(dX: np.ndarray, nm: _Normals) -> bool:
    """Corrections below a thousandth of each point's own standard deviation (from its
    weights alone, a lower bound): a weak block whose Gauss-Newton steps shrink only
    linearly has converged for every purpose once they are this small."""
    sigma = np.sqrt(np.maximum(np.einsum("kaa->ka", np.linalg.inv(nm.N_pp)), 0.0))
    return bool(np.all(np.abs(dX)[~nm.held] <= 1e-3 * sigma[~nm.held]))


def adjust_block(sets: list[PointSet], transforms, control: Control, approximations: dict | None = None,
                 thetas=None, weights=None, max_iterations: int = 30, tolerance: float = 1e-12,
                 covariance: bool = True, must_converge: bool = True) -> BlockSolution:
    """Least squares of every set's θ and every point's ground coordinates (module doc).

    ``thetas`` default: ``start_values``; ``weights`` default: ``set_weights`` at the
    start. ``max_iterations = 1`` with ``must_converge = False`` gives one linear step
    from the start (PAT-M43's vertical adjustment). Raises ``AdjustmentError`` when the
    control leaves the datum of a set undetermined, and when after ``max_iterations``
    the corrections are still above a thousandth of the points' sigmas (unless
    ``must_converge`` is false)."""
    ids, idx, ctrl_idx = _index(sets, control)
    known = {}
    if thetas is None:
        thetas, known = start_values(sets, transforms, control, approximations)
    thetas = [np.asarray(t, float) for t in thetas]
    P = weights if weights is not None else set_weights(sets, transforms, thetas)
    offsets = np.concatenate([[0], np.cumsum([T.n_parameters for T in transforms])])
    X = _initial_ground(ids, sets, idx, transforms, thetas, known)
    scale = max(float(np.ptp(X)), 1.0)
    for it in range(1, max_iterations + 1):
        nm = _normals(sets, idx, transforms, thetas, X, P, control, ctrl_idx, offsets)
        dt, dX, factor, C, Minv = _reduced_solve(nm)
        thetas = [T.update(th, dt[offsets[g]:offsets[g + 1]]) for g, (T, th) in enumerate(zip(transforms, thetas))]
        X = X + dX
        if np.abs(dX).max() < tolerance * scale:
            break
    else:
        if must_converge and not _insignificant(dX, nm):
            raise AdjustmentError(f"the block adjustment of {len(sets)} point sets did not converge in "
                                  f"{max_iterations} iterations (last correction {np.abs(dX).max():.3g})")
    return _solution(ids, sets, idx, transforms, thetas, X, P, control, ctrl_idx, offsets, it, covariance)


def _solution(ids, sets, idx, transforms, thetas, X, P, control, ctrl_idx, offsets, iterations, covariance):
    nm = _normals(sets, idx, transforms, thetas, X, P, control, ctrl_idx, offsets)
    residuals = [X[idx[g]] - T.apply(thetas[g], s.xyz) for g, (s, T) in enumerate(zip(sets, transforms))]
    vc = X[ctrl_idx] - control.xyz
    vpv = sum(float(np.einsum("na,nab,nb->", v, p, v)) for v, p in zip(residuals, P))
    vpv += float(np.einsum("na,nab,nb->", np.where(np.isfinite(vc), vc, 0.0), control.weights(), np.where(np.isfinite(vc), vc, 0.0)))
    r = _redundancy(P, control, nm.held, offsets)
    sigma0 = float(np.sqrt(vpv / r)) if r > 0 else float("nan")
    Q, joint = np.zeros((len(ids), 3, 3)), None
    if covariance:
        _, _, factor, C, Minv = _reduced_solve(nm)
        Q = point_cofactors(nm, factor, C, Minv)
        joint = _JointCofactor(nm, factor, C)
    return BlockSolution(ids, X, Q, thetas, sigma0, r, iterations, residuals, vc, joint_cofactor=joint)


class _JointCofactor:
    """The joint cofactors of chosen points, N_pp⁻¹ + C Q_θθ Cᵀ on their rows."""

    def __init__(self, nm: _Normals, factor: _ScaledFactor, C):
        self.nm, self.factor, self.C = nm, factor, C

    def __call__(self, k: np.ndarray) -> np.ndarray:
        rows = (3 * k[:, None] + np.arange(3)).ravel()
        Ck = self.C[rows].toarray()
        Q = Ck @ self.factor.solve(Ck.T)
        inv = np.linalg.inv(self.nm.N_pp[k])
        for a in range(3):
            for b in range(3):
                Q[a::3, b::3][np.arange(len(k)), np.arange(len(k))] += inv[:, a, b]
        keep = (~self.nm.held[k]).ravel().astype(float)
        return Q * keep[:, None] * keep[None, :]
