"""Normal equations in Brown's partitioned form and their reduction.

With unknowns X1 (camera parameters and coupled points) and X2 (independent point
blocks), the normal equations are (Marshall 1989 eq. 4.10; Ali & Brandenberger 1981
eq. 29-30)::

    | N1   N̄  | |X1|   |rhs1|
    | N̄ᵀ   N2 | |X2| = |rhs2|,     N2 = diag(N2_j) with 3x3 blocks.

The point blocks are eliminated (eq. 4.11) to give the reduced normals
``S = N1 - N̄ N2⁻¹ N̄ᵀ`` and ``k = rhs1 - N̄ N2⁻¹ rhs2``; after solving for X1 each point is
back-substituted, ``X2_j = N2_j⁻¹ (rhs2_j - N̄_jᵀ X1)`` (eq. 4.12). Everything is formed
from per-observation Jacobians with vectorised scatter-adds; N̄ is held dense
(n1 x 3 n2), which is what makes the reduction one matrix product.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .auxiliary_observations import auxiliary_groups, control_blocks
from .collinearity import add_image_jacobians, image_residuals
from .network import Network, State
from .unknowns import UnknownIndex


def scatter_square(n: int, idx: np.ndarray, blocks: np.ndarray) -> np.ndarray:
    """Sum blocks (k, w, w) into an n x n matrix at rows/cols idx (k, w); -1 skipped."""
    valid = (idx[:, :, None] >= 0) & (idx[:, None, :] >= 0)
    flat = (idx[:, :, None] * n + idx[:, None, :])[valid]
    return np.bincount(flat, weights=blocks[valid], minlength=n * n).reshape(n, n)


def scatter_vector(n: int, idx: np.ndarray, values: np.ndarray) -> np.ndarray:
    valid = idx >= 0
    return np.bincount(idx[valid], weights=values[valid], minlength=n)


def indicator(groups: np.ndarray, n_groups: int) -> sp.csr_matrix:
    """Sparse (n_groups, m) matrix summing rows by group label."""
    m = len(groups)
    return sp.csr_matrix((np.ones(m), (groups, np.arange(m))), shape=(n_groups, m))


def group_sum(groups, n_groups: int, values: np.ndarray) -> np.ndarray:
    """Sum rows of values (m, ...) by group label (m,) -> (n_groups, ...); ``groups``
    may be a ready :func:`indicator` matrix."""
    ind = groups if sp.issparse(groups) else indicator(groups, n_groups)
    m = values.shape[0]
    return np.asarray(ind @ values.reshape(m, -1)).reshape((n_groups,) + values.shape[1:])


def _structure(net: Network, ix: UnknownIndex) -> dict:
    """Index structures that depend only on the network and the numbering of the
    unknowns: computed once per adjustment and kept in ``ix.cache``."""
    if "structure" in ix.cache:
        return ix.cache["structure"]
    slot = ix.point_slot[net.obs_point]
    up = slot >= 0
    su, img_u = slot[up], net.obs_image[up]
    order, starts = _image_segments(net)
    order_u, starts_u = (order, starts) if up.all() else _segments(img_u, net.n_images)
    blk = net.image_block[img_u]
    st = {"slot": slot, "up": up, "all_up": bool(up.all()), "su": su, "img_u": img_u,
          "order": order, "starts": starts, "order_u": order_u, "starts_u": starts_u,
          "by_point": indicator(su, ix.n2), "by_block_point": indicator(blk * ix.n2 + su, net.n_blocks * ix.n2),
          "idx_img": np.concatenate([ix.io[net.image_block], ix.eo], axis=1)}
    ix.cache["structure"] = st
    return st


def _segments(labels: np.ndarray, n: int):
    """Order sorting ``labels`` (stable), and the start of each label's segment."""
    order = np.argsort(labels, kind="stable")
    counts = np.bincount(labels, minlength=n)
    return order, np.concatenate([[0], np.cumsum(counts)])


def _image_segments(net: Network):
    """Observation order sorted by image, and the start of each image's segment."""
    return _segments(net.obs_image, net.n_images)


@dataclass
class Linearisation:
    """Everything the solver and the covariance need from one linearisation."""

    N1: np.ndarray      # (n1, n1)
    Nbar: np.ndarray    # (n1, 3 n2)
    N2: np.ndarray      # (n2, 3, 3)
    rhs1: np.ndarray    # (n1,) right-hand side of the camera block
    rhs2: np.ndarray    # (n2, 3) right-hand sides of the point blocks
    cost: float         # sum of squared whitened residuals
    image: dict         # output of collinearity.image_equations
    groups: list        # auxiliary Group list
    control_e: np.ndarray  # whitened residuals of control on X2 blocks


@dataclass
class Residuals:
    """The whitened residuals of all observations at one state and their cost v'Pv,
    without Jacobians or normals: what a trial step is judged by."""

    image: dict            # e, v, zc of collinearity.image_residuals
    image_at: dict         # where the image residuals were evaluated, for their Jacobians
    groups: list           # auxiliary Group list
    control_slots: np.ndarray
    control_e: np.ndarray  # whitened residuals of control on X2 blocks
    control_J: np.ndarray
    cost: float            # v'Pv = Σ eᵀe


def evaluate_residuals(net: Network, st: State, ix: UnknownIndex, obs_xy, obs_cov) -> Residuals:
    """The whitened residuals e = L v of the image observations, control and auxiliary
    observations at ``st`` and v'Pv = Σ eᵀe (P = LᵀL), the sum that the normal equations
    of Marshall 1989 eq. 4.10 minimise and :func:`linearise` reports."""
    img, at = image_residuals(st.io, st.R, st.X0, st.xyz, net.image_block[net.obs_image],
                              net.obs_image, net.obs_point, obs_xy, obs_cov, space=net.residual_space)
    groups = auxiliary_groups(net, st, ix)
    cslots, ce, cJ = control_blocks(net, st, ix)
    cost = float((img["e"] ** 2).sum() + (ce**2).sum() + sum((g.e**2).sum() for g in groups))
    return Residuals(img, at, groups, cslots, ce, cJ, cost)


def linearise(net: Network, st: State, ix: UnknownIndex, obs_xy, obs_cov,
              jacobians: bool = True, residuals: Residuals | None = None) -> Linearisation:
    """Form the normal equations of all observations at the state ``st`` (Marshall 1989
    eq. 4.10), from ``residuals`` where they were already evaluated at ``st``
    (:func:`evaluate_residuals`)."""
    res = evaluate_residuals(net, st, ix, obs_xy, obs_cov) if residuals is None else residuals
    groups, cslots, ce, cJ, cost = res.groups, res.control_slots, res.control_e, res.control_J, res.cost
    if not jacobians:
        return Linearisation(None, None, None, None, None, cost, res.image, groups, ce)
    img = add_image_jacobians(res.image, res.image_at)
    n1, n2 = ix.n1, ix.n2
    e = img["e"]
    struct = _structure(net, ix)
    slot = struct["slot"]
    J = img["J"]  # (m, 2, 19): interior 10, exterior 6, point 3
    if ix.point_fixed.any():
        J = J.copy()
        J[:, :, 16:] *= (~ix.point_fixed[net.obs_point])[:, None, :]
    idx_img = struct["idx_img"]  # (n_img, 16)
    # N1, camera-camera part: one BLAS product per image (observations sorted by image)
    order, starts = struct["order"], struct["starts"]
    Js = J[order].reshape(-1, 19)
    es = e[order].ravel()
    JtJ = np.empty((net.n_images, 16, 16))
    Jte = np.empty((net.n_images, 16))
    for j in range(net.n_images):  # a loop over images, not observations
        seg = Js[2 * starts[j]:2 * starts[j + 1], :16]
        JtJ[j] = seg.T @ seg
        Jte[j] = seg.T @ es[2 * starts[j]:2 * starts[j + 1]]
    N1 = scatter_square(n1, idx_img, JtJ)
    rhs1 = -scatter_vector(n1, idx_img.ravel(), Jte.ravel())
    # observations of coupled points: their point columns live in X1
    cp = slot < 0
    if cp.any():
        J19 = J[cp]
        idx19 = np.concatenate([idx_img[net.obs_image[cp]], ix.point_x1[net.obs_point[cp]]], axis=1)
        full = np.einsum("mri,mrj->mij", J19, J19)
        full[:, :16, :16] = 0.0
        N1 += scatter_square(n1, idx19, full)
        rhs1 -= scatter_vector(n1, idx19[:, 16:].ravel(), np.einsum("mri,mr->mi", J19[:, :, 16:], e[cp]).ravel())
    # other observation groups
    for g in groups:
        N1 += scatter_square(n1, g.idx, np.einsum("kri,krj->kij", g.J, g.J))
        rhs1 -= scatter_vector(n1, g.idx.ravel(), np.einsum("kri,kr->ki", g.J, g.e).ravel())
    # point blocks Σ J_ptᵀ J_pt and N̄ = Σ J16ᵀ J_pt, from one transposed copy
    up, su = struct["up"], struct["su"]
    Ju, eu = (J, e) if struct["all_up"] else (J[up], e[up])
    JT = np.swapaxes(Ju, 1, 2)  # (m_u, 19, 2), a view
    Jp = Ju[:, :, 16:]
    N2 = group_sum(struct["by_point"], n2, JT[:, 16:, :] @ Jp)
    rhs2 = -group_sum(struct["by_point"], n2, (JT[:, 16:, :] @ eu[:, :, None])[:, :, 0])
    if len(cslots):
        N2 += group_sum(cslots, n2, np.einsum("kri,krj->kij", cJ, cJ))
        rhs2 -= group_sum(cslots, n2, np.einsum("kri,kr->ki", cJ, ce))
    fixed_slots = ix.point_fixed[ix.slot_points]  # (n2, 3)
    diag = np.einsum("kii->ki", N2)
    diag[fixed_slots] = 1.0  # held coordinates: identity rows, zero right-hand side
    rhs2[fixed_slots] = 0.0
    cross = JT[:, :16, :] @ Jp  # (m_u, 16, 3)
    # exterior rows: unique per (image, point) pair, so they are assigned, image by image
    Nbar = np.zeros((n1, n2, 3))
    order_u, starts_u = struct["order_u"], struct["starts_u"]
    for j in range(net.n_images):  # a loop over images, not observations
        sel = order_u[starts_u[j]:starts_u[j + 1]]
        rows = ix.eo[j]
        keep = np.flatnonzero(rows >= 0)
        Nbar[rows[keep][:, None], su[sel][None, :]] = np.transpose(cross[sel][:, 10 + keep, :], (1, 0, 2))
    # interior rows: shared by the images of an IO block, summed per (block, point)
    io_sum = group_sum(struct["by_block_point"], net.n_blocks * n2, cross[:, :10, :]).reshape(net.n_blocks, n2, 10, 3)
    for b in range(net.n_blocks):  # a loop over IO blocks
        kk = np.flatnonzero(ix.io[b] >= 0)
        Nbar[ix.io[b, kk]] += np.transpose(io_sum[b][:, kk, :], (1, 0, 2))
    Nbar = Nbar.reshape(n1, 3 * n2)
    return Linearisation(N1, Nbar, N2, rhs1, rhs2, cost, img, groups, ce)


class SingularPointBlocks(ValueError):
    """Some 3x3 point blocks N2_j cannot be inverted; ``slots`` says which."""

    def __init__(self, slots: np.ndarray):
        super().__init__(f"{len(slots)} singular point block(s)")
        self.slots = slots


def singular_point_blocks(N2: np.ndarray, threshold: float = 1e-12) -> np.ndarray:
    """X2 blocks whose Jacobi-scaled determinant is below ``threshold`` (rays parallel,
    or a point seen from one place only)."""
    d = np.sqrt(np.maximum(np.einsum("kii->ki", N2), 1e-300))
    det = np.linalg.det(N2 / d[:, :, None] / d[:, None, :])
    return np.flatnonzero(~(det > threshold))


@dataclass
class Reduced:
    S: np.ndarray       # reduced normals (n1, n1)
    k: np.ndarray       # reduced right-hand side (n1,)
    M: np.ndarray       # (n2, 3, 3) inverses of the point blocks
    B: np.ndarray       # (n2, 3, n1) = N2_j⁻¹ N̄_jᵀ


def reduce_normals(lin: Linearisation, damping: float = 0.0) -> Reduced:
    """Eliminate the point blocks (Marshall 1989 eq. 4.11): S = N1 - N̄ N2⁻¹ N̄ᵀ.

    ``damping`` adds λ·diag to every diagonal element of N1 and N2 (Marquardt).
    """
    N1, N2 = lin.N1, lin.N2
    if damping:
        N1 = N1 + damping * np.diag(np.diag(N1))
        N2 = N2 + damping * np.einsum("kii->ki", N2)[:, :, None] * np.eye(3)
    n1, n2 = N1.shape[0], N2.shape[0]
    bad = singular_point_blocks(N2)
    if len(bad):
        raise SingularPointBlocks(bad)
    M = np.linalg.inv(N2)
    Nb = lin.Nbar.reshape(n1, n2, 3)
    B = M @ np.transpose(Nb, (1, 2, 0))  # (n2, 3, n1) = N2_j⁻¹ N̄_jᵀ
    S = N1 - lin.Nbar @ B.reshape(3 * n2, n1)
    M_rhs2 = np.einsum("kab,kb->ka", M, lin.rhs2)
    k = lin.rhs1 - lin.Nbar @ M_rhs2.ravel()
    return Reduced(S, k, M, B)


def back_substitute(lin: Linearisation, red: Reduced, dx1: np.ndarray) -> np.ndarray:
    """Point corrections X2_j = N2_j⁻¹ (rhs2_j - N̄_jᵀ X1) (Marshall 1989 eq. 4.12), (n2, 3)."""
    M_rhs2 = np.einsum("kab,kb->ka", red.M, lin.rhs2)
    return M_rhs2 - np.einsum("kap,p->ka", red.B, dx1)
