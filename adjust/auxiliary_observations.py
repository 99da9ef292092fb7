"""Observations other than image points, as whitened residuals and Jacobians.

* control points as weighted observations of object coordinates (Ali & Brandenberger
  1981, first method: the contribution of each control point is added to its own 3x3
  point block of the normal equations, eq. 29-32);
* exterior orientation as observations (their second method): projection centres
  (3x3 covariance) and attitudes (the small rotation ψ with R = exp([ψ]×) R_obs, sigma
  about each camera axis);
* a smooth orbit: successive projection centres on a polynomial in time
  (``adjust.orbit_model``);
* distances between object points (scale bars), sigma in object units;
* interior parameters with a prior value and sigma;
* ties between the image groups of a camera: the difference of a parameter between
  consecutive groups observed as zero with a sigma.

Each group is returned as ``Group(e, J, idx, L)``: whitened residuals e (k, r), Jacobian
J (k, r, w) with respect to X1 unknowns ``idx`` (k, w) (-1: not an unknown), and the
whitening L (k, r, r), e = L v, which the reliability tests need apart from J.
Control points of X2 blocks are returned separately (``control_blocks``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .network import WEIGHTED, Network, State
from .rotation import rotation_from_vector, skew, vector_from_rotation
from .unknowns import UnknownIndex


@dataclass
class Group:
    name: str
    e: np.ndarray    # (k, r)
    J: np.ndarray    # (k, r, w)
    idx: np.ndarray  # (k, w)
    L: np.ndarray    # (k, r, r) whitening of the observations: e = L v, P = Lᵀ L


def _chol_whitening(cov: np.ndarray) -> np.ndarray:
    """C⁻¹ with Σ = C Cᵀ for (k, d, d) covariances."""
    if len(cov) == 0:
        return cov.copy()
    return np.linalg.inv(np.linalg.cholesky(cov))


def control_whitening(cov: np.ndarray) -> np.ndarray:
    """C⁻¹ of the control covariances, (k, 3, 3), where a component of infinite
    variance is not observed (horizontal-only or vertical-only control): its row of the
    whitening is zero, so it adds neither a residual nor a weight."""
    if len(cov) == 0:
        return cov.copy()
    observed = np.isfinite(np.diagonal(cov, axis1=1, axis2=2))
    both = observed[:, :, None] & observed[:, None, :]
    finite = np.where(both, cov, 0.0) + np.einsum("ka,ab->kab", (~observed).astype(float), np.eye(3))
    return _chol_whitening(finite) * observed[:, :, None]


def observed_control_components(cov: np.ndarray) -> int:
    """How many control coordinates are observed (finite variance)."""
    return int(np.isfinite(np.diagonal(cov, axis1=1, axis2=2)).sum()) if len(cov) else 0


def _so3_left_jacobian_inverse(psi: np.ndarray) -> np.ndarray:
    """J_l⁻¹(ψ): dψ = J_l⁻¹(ψ) δθ when R = exp([ψ]×) R_obs is updated by exp([δθ]×)."""
    a = np.linalg.norm(psi, axis=-1)[:, None, None]
    K = skew(psi)
    small = a < 1e-6
    safe = np.where(small, 1.0, a)
    coef = np.where(small, 1.0 / 12.0, (1.0 - 0.5 * safe * np.sin(safe) / (1.0 - np.cos(safe))) / safe**2)
    return np.eye(3) - 0.5 * K + coef * (K @ K)


def control_blocks(net: Network, st: State, ix: UnknownIndex):
    """Weighted control on X2 point blocks: (slots, e (k,3), J (k,3,3))."""
    pts = net.control_point
    slots = ix.point_slot[pts]
    sel = slots >= 0
    Ci = control_whitening(net.control_cov[sel])
    d = st.xyz[pts[sel]] - net.control_xyz[sel]
    J = Ci * (~ix.point_fixed[pts[sel]])[:, None, :]
    return slots[sel], np.einsum("kab,kb->ka", Ci, d), J


def auxiliary_groups(net: Network, st: State, ix: UnknownIndex) -> list[Group]:
    """All observation groups that enter X1 directly."""
    groups = []
    # control on coupled points
    pts = net.control_point
    sel = ix.point_slot[pts] < 0
    if sel.any():
        Ci = control_whitening(net.control_cov[sel])
        d = st.xyz[pts[sel]] - net.control_xyz[sel]
        groups.append(Group("control", np.einsum("kab,kb->ka", Ci, d), Ci, ix.point_x1[pts[sel]], Ci))
    # projection centres
    if len(net.position_image):
        j = net.position_image
        Ci = _chol_whitening(net.position_cov)
        d = st.X0[j] - net.position_xyz
        groups.append(Group("position", np.einsum("kab,kb->ka", Ci, d), Ci, ix.eo[j, 3:], Ci))
    # attitudes
    if len(net.attitude_image):
        j = net.attitude_image
        psi = vector_from_rotation(st.R[j] @ np.swapaxes(net.attitude_R, 1, 2))
        Ji = _so3_left_jacobian_inverse(psi) / net.attitude_sigma[:, :, None]
        groups.append(Group("attitude", psi / net.attitude_sigma, Ji, ix.eo[j, :3],
                            np.einsum("ka,ab->kab", 1.0 / net.attitude_sigma, np.eye(3))))
    # a smooth orbit: each window's last centre on the polynomial through the others
    images, coef = net.orbit_windows()
    if len(images):
        e = np.einsum("kw,kwa->ka", coef, st.X0[images]) / net.orbit_sigma_m
        J = np.einsum("kw,ab->kawb", coef / net.orbit_sigma_m, np.eye(3)).reshape(len(images), 3, -1)
        groups.append(Group("orbit", e, J, ix.eo[images, 3:].reshape(len(images), -1),
                            np.broadcast_to(np.eye(3) / net.orbit_sigma_m, (len(images), 3, 3)).copy()))
    # distances
    if len(net.distance_value):
        a, b = net.distance_points[:, 0], net.distance_points[:, 1]
        diff = st.xyz[a] - st.xyz[b]
        dist = np.linalg.norm(diff, axis=1)
        u = diff / dist[:, None] / net.distance_sigma[:, None]
        J = np.concatenate([u, -u], axis=1)[:, None, :]
        idx = np.concatenate([ix.point_x1[a], ix.point_x1[b]], axis=1)
        e = ((dist - net.distance_value) / net.distance_sigma)[:, None]
        groups.append(Group("distance", e, J, idx, (1.0 / net.distance_sigma)[:, None, None]))
    # interior parameters with priors
    status = net.block_status()
    prior, sigma = net.block_prior()
    b, k = np.nonzero(status == WEIGHTED)
    if len(b):
        e = ((st.io[b, k] - prior[b, k]) / sigma[b, k])[:, None]
        J = (1.0 / sigma[b, k])[:, None, None]
        groups.append(Group("interior", e, J, ix.io[b, k][:, None], J.copy()))
    b1, b2, k, s = net.group_ties()
    if len(b1):
        e = ((st.io[b2, k] - st.io[b1, k]) / s)[:, None]
        J = np.stack([-1.0 / s, 1.0 / s], axis=1)[:, None, :]
        idx = np.stack([ix.io[b1, k], ix.io[b2, k]], axis=1)
        groups.append(Group("interior_ties", e, J, idx, (1.0 / s)[:, None, None]))
    return groups


def apply_attitude_update(R: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
    """R ← exp([δθ]×) R for all images."""
    return rotation_from_vector(dtheta) @ R
