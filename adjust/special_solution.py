"""Ali & Brandenberger's (1981) second method: the combined (Gauss-Helmert) adjustment
in which the pass-point coordinates are the only unknowns.

Everything else is an observation with its own covariance: the image coordinates, the
projection centre X0 and the attitude of every camera, and the coordinates of the
control points. Each image ray gives two condition equations, the collinearity
equations written linear in the object coordinates (Manual of Photogrammetry 1966,
p. 51, as the paper cites it)::

    Xc = R (X - X0),  R = exp([ψ]×) R_obs,
    F = (x Zc + c Xc,  y Zc + c Yc) = 0            (x = -c Xc / Zc, y = -c Yc / Zc)

with (x, y) the ideal image coordinates of the measured point (Fraser's correction Δ
of the fixed interior orientation added, ``adjust.camera``) and ψ the small rotation of
the attitude observation (``adjust.auxiliary_observations``), observed as zero.

Linearised, A δ + B V + W = 0 (paper eq. 1) with the rays of the control points as
group I and those of the pass points as group II, A = [0; Ä], and M = B P⁻¹ B' (eq. 5)
partitioned into M11, M12, M22 (the paper's second method). M⁻¹ comes from the
partition formulas (:func:`partitioned_inverse`), then

    N = Ä' M̂22 Ä,   U = -(Ä' M̂12' W_I + Ä' M̂22 W_II),   δ̈ = N⁻¹ U,
    R_I  = -(M̂11 W_I + M̂12 (Ä δ̈ + W_II)),
    R_II = -(M̂12' W_I + M̂22 (Ä δ̈ + W_II)),
    V = P⁻¹ B' R                                                     (eq. 6)

and the cofactors of the pass points are Q = N⁻¹ (eq. 8 with σ0 = 1).

The one-iteration *special* solution linearises at the observed values and the
approximate pass points: F is linear in the object coordinates for fixed observations,
so with error-free camera parameters and control the only term neglected is the
product of the image residuals and the pass-point corrections (of relative size
δZc / Zc); with observed camera parameters the rotation and the products of their
residuals with the object coordinates are neglected too. More iterations re-linearise
the Gauss-Helmert model at the adjusted observations l̂ and unknowns x̂, with misclosure
W = F(l̂, x̂) + B (l_obs - l̂), and converge to the rigorous least-squares solution (the
bundle adjustment with the same weighted observations).

M is dense (the camera parameters correlate every ray of an image): the method is for
few photographs, and networks of more than ``MAX_EQUATIONS`` condition equations are
refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .camera import correction, correction_jacobian
from .errors import AdjustmentError
from .network import FIXED, Network, State
from .rotation import rotation_from_vector, skew

#: the most condition equations (two per image observation) accepted: M's partition,
#: the partitioned inverse and M11⁻¹ are dense, some four (2m)² arrays of float64 alive
#: at once, about 1.2 GB at this size
MAX_EQUATIONS = 6000


@dataclass
class SpecialSolution:
    """The adjusted pass points, their cofactors and the residuals of every observation.

    ``pass_points`` index ``Network.point_ids`` (``pass_point_ids`` their names);
    ``xyz`` (n, 3) their adjusted coordinates; ``Q`` (3n, 3n) their joint cofactors
    N⁻¹ (a priori, σ0 = 1). ``sigma0_squared`` = V'PV / ``redundancy``. Residuals
    (adjusted minus observed): ``image_residuals`` (m, 2) in mm, in the order of the
    network's observations; ``position_residuals`` and ``attitude_residuals`` (the
    small rotation ψ, rad) (n_images, 3) per image; ``control_residuals`` (k, 3) in the
    order of ``Network.control_point``. ``R``, ``X0``: the adjusted exterior orientation;
    ``control_xyz``: the adjusted control. ``corrections``: for each iteration the
    largest change of a pass-point coordinate in units of its standard deviation
    (sqrt of Q's diagonal) — the first from the approximations, each later one how far
    that iteration moved the solution. ``converged``: the last correction was below
    the tolerance."""

    pass_points: np.ndarray
    pass_point_ids: list
    xyz: np.ndarray
    Q: np.ndarray
    sigma0_squared: float
    redundancy: int
    vpv: float
    image_residuals: np.ndarray
    position_residuals: np.ndarray
    attitude_residuals: np.ndarray
    control_residuals: np.ndarray
    R: np.ndarray
    X0: np.ndarray
    control_xyz: np.ndarray
    iterations: int
    converged: bool
    corrections: np.ndarray

    @property
    def point_cofactors(self) -> np.ndarray:
        """(n, 3, 3) cofactor blocks of the pass points (the diagonal blocks of Q)."""
        n = len(self.pass_points)
        i = np.arange(n)
        return self.Q.reshape(n, 3, n, 3)[i, :, i, :]

    @property
    def sigma0(self) -> float:
        return float(np.sqrt(self.sigma0_squared))


@dataclass
class _Observations:
    """The observations l_obs and their cofactors P⁻¹, and how the rays are grouped."""

    image_xy: np.ndarray      # (m, 2) mm
    image_cov: np.ndarray     # (m, 2, 2) mm²
    R_obs: np.ndarray         # (J, 3, 3) observed attitudes (ψ observed as 0)
    attitude_var: np.ndarray  # (J, 3) rad²
    X0: np.ndarray            # (J, 3)
    X0_cov: np.ndarray        # (J, 3, 3)
    control_point: np.ndarray  # (K,) point index; the first k are Network.control_point
    control_xyz: np.ndarray   # (K, 3)
    control_cov: np.ndarray   # (K, 3, 3), zero rows and columns for exact coordinates
    pass_points: np.ndarray   # (n,) point index
    rays_I: np.ndarray        # observation indices of the control points' rays
    rays_II: np.ndarray       # observation indices of the pass points' rays
    ray_control: np.ndarray   # (len(rays_I),) control slot of each ray of group I
    ray_pass: np.ndarray      # (len(rays_II),) pass slot of each ray of group II


@dataclass
class _Estimate:
    """A linearisation point: observations (ψ, X0, control, image) and pass points."""

    image_xy: np.ndarray
    psi: np.ndarray
    X0: np.ndarray
    control_xyz: np.ndarray
    xyz: np.ndarray


# -- condition equations ---------------------------------------------------------------
def so3_left_jacobian(psi: np.ndarray) -> np.ndarray:
    """J_l(ψ) with exp([ψ + dψ]×) = exp([J_l(ψ) dψ]×) exp([ψ]×) to first order:
    I + (1 - cos a)/a² [ψ]× + (a - sin a)/a³ [ψ]×², a = |ψ|, for (k, 3)."""
    a = np.linalg.norm(psi, axis=-1)[:, None, None]
    K = skew(psi)
    small = a < 1e-5
    safe = np.where(small, 1.0, a)
    b = np.where(small, 0.5 - a**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    d = np.where(small, 1.0 / 6.0 - a**2 / 120.0, (safe - np.sin(safe)) / safe**3)
    return np.eye(3) + b * K + d * (K @ K)


def linear_collinearity(c, ideal_xy, R_obs, psi, X0, X):
    """The collinearity conditions in the form linear in X (module docstring) and their
    derivatives, per ray: c (r,), ideal_xy (r, 2) mm, R_obs (r, 3, 3), psi, X0, X (r, 3).

    Returns F (r, 2) and ∂F/∂(x, y) (r, 2, 2), ∂F/∂ψ, ∂F/∂X0, ∂F/∂X (r, 2, 3), with
    ∂Xc/∂ψ = -[Xc]× J_l(ψ) for R = exp([ψ]×) R_obs."""
    R = rotation_from_vector(psi) @ R_obs
    Xc = np.einsum("rab,rb->ra", R, X - X0)
    F = ideal_xy * Xc[:, 2:3] + c[:, None] * Xc[:, :2]
    G = np.zeros((len(c), 2, 3))  # ∂F/∂Xc
    G[:, 0, 0] = G[:, 1, 1] = c
    G[:, :, 2] = ideal_xy
    dF_dxy = Xc[:, 2, None, None] * np.eye(2)
    dF_dX = G @ R
    dF_dpsi = -G @ skew(Xc) @ so3_left_jacobian(psi)
    return F, dF_dxy, dF_dpsi, -dF_dX, dF_dX


def ideal_coordinates(net: Network, state: State, image_xy: np.ndarray):
    """Ideal image coordinates x̄ + Δ(x̄) (mm, relative to the principal point) of
    measured ones (m, 2) in the network's observation order, with the fixed interior
    orientation of ``state.io`` (Fraser's model, ``adjust.camera``), and their
    Jacobian I + ∂Δ/∂x̄ (m, 2, 2). Also returns the principal distance of each."""
    io = state.io[net.image_block[net.obs_image]]
    xb, yb = image_xy[:, 0] - io[:, 1], image_xy[:, 1] - io[:, 2]
    K = tuple(io[:, 3 + k] for k in range(7))
    dx, dy = correction(xb, yb, *K)
    a11, a12, a21, a22 = correction_jacobian(xb, yb, *K)
    jac = np.stack([np.stack([1.0 + a11, a12], -1), np.stack([a21, 1.0 + a22], -1)], -2)
    return np.stack([xb + dx, yb + dy], axis=1), jac, io[:, 0]


# -- input --------------------------------------------------------------------------
def _refuse_unsupported(net: Network) -> None:
    for setup in net.cameras:
        cam = setup.camera
        if cam.model != "fraser":
            raise AdjustmentError(f"camera {cam.id}: the special solution supports the fraser camera model "
                                  f"only, not {cam.model}")
        if cam.sensor_saddle_mm:
            raise AdjustmentError(f"camera {cam.id}: the special solution does not model a sensor that "
                                  f"is not flat (sensor_saddle_mm)")
        loose = [n for n, s in zip(cam.parameter_names, setup.status) if s != FIXED]
        if loose:
            raise AdjustmentError(f"camera {cam.id}: the special solution needs the interior orientation "
                                  f"fixed; {', '.join(loose)} are not")
    if len(net.distance_value):
        raise AdjustmentError("the special solution does not take distance observations "
                              f"({len(net.distance_value)} given)")
    if len(net.orbit_image):
        raise AdjustmentError("the special solution does not take an orbit model (orbit_image); the bundle "
                              "adjustment does")
    if net.residual_space != "image":
        raise AdjustmentError(f"residual_space {net.residual_space!r}: the special solution adjusts the "
                              "measured image coordinates (residual space 'image')")
    if 2 * len(net.obs_point) > MAX_EQUATIONS:
        raise AdjustmentError(f"{len(net.obs_point)} image observations give {2 * len(net.obs_point)} "
                              f"condition equations; the special solution's dense M takes at most "
                              f"{MAX_EQUATIONS} (use the bundle adjustment)")


def _one_per_image(net: Network, images: np.ndarray, what: str) -> np.ndarray:
    """The row of every image in an exterior-orientation observation list."""
    counts = np.bincount(images, minlength=net.n_images)
    if (counts != 1).any():
        j = int(np.flatnonzero(counts != 1)[0])
        has = "no" if counts[j] == 0 else f"{counts[j]}"
        raise AdjustmentError(f"image {net.image_ids[j]} has {has} {what} observation(s); the special "
                              f"solution observes every camera's position and attitude once")
    row = np.empty(net.n_images, int)
    row[images] = np.arange(len(images))
    return row


def _check_covariances(cov: np.ndarray, what: str, ids) -> None:
    """Finite, symmetric, positive semi-definite (zero: an exact observation)."""
    if not len(cov):
        return
    bad = ~np.isfinite(cov).all(axis=(1, 2))
    bad |= np.abs(cov - np.swapaxes(cov, 1, 2)).max(axis=(1, 2)) > 1e-12 * np.abs(cov).max(axis=(1, 2))
    if not bad.any():
        lo = np.linalg.eigvalsh(cov)
        bad = lo[:, 0] < -1e-12 * np.maximum(lo[:, -1], 1e-300)
    if bad.any():
        raise AdjustmentError(f"{what} of {ids[int(np.flatnonzero(bad)[0])]}: the covariance is not finite, "
                              f"symmetric and positive semi-definite")


def _exterior_observations(net: Network):
    """(R_obs, attitude variances, X0, X0 covariance), one row per image in image order."""
    pos = _one_per_image(net, net.position_image, "position")
    att = _one_per_image(net, net.attitude_image, "attitude")
    X0_cov = np.asarray(net.position_cov, float)[pos]
    _check_covariances(X0_cov, "position observation", net.image_ids)
    sigma = np.asarray(net.attitude_sigma, float)[att]
    if not (np.isfinite(sigma).all() and (sigma >= 0).all()):
        j = int(np.flatnonzero(~(np.isfinite(sigma) & (sigma >= 0)).all(axis=1))[0])
        raise AdjustmentError(f"attitude observation of image {net.image_ids[j]}: the sigmas must be "
                              f"finite and not negative")
    return np.asarray(net.attitude_R, float)[att], sigma ** 2, np.asarray(net.position_xyz, float)[pos], X0_cov


def _control(net: Network, state: State):
    """The control of the special solution: the network's control points, then points
    with all three coordinates fixed; a fixed coordinate is observed exactly at the
    state's value (where the bundle adjustment holds it)."""
    cp = np.asarray(net.control_point, int)
    if len(np.unique(cp)) != len(cp):
        raise AdjustmentError(f"point {net.point_ids[cp[np.flatnonzero(np.bincount(cp) > 1)[0]]]} has more "
                              f"than one control observation")
    cov = np.asarray(net.control_cov, float).reshape(-1, 3, 3).copy()
    unobserved = ~np.isfinite(np.diagonal(cov, axis1=1, axis2=2))
    if unobserved.any():
        k, a = np.argwhere(unobserved)[0]
        raise AdjustmentError(f"control point {net.point_ids[cp[k]]}: coordinate {'XYZ'[a]} is not observed "
                              f"(infinite variance); the special solution takes control observed or fixed in "
                              f"all three coordinates (make it a pass point, or give it a variance)")
    fixed = np.asarray(net.fixed_coordinates, bool)
    is_control = np.zeros(net.n_points, bool)
    is_control[cp] = True
    partial = fixed.any(axis=1) & ~fixed.all(axis=1) & ~is_control
    if partial.any():
        raise AdjustmentError(f"point {net.point_ids[int(np.flatnonzero(partial)[0])]} has some coordinates "
                              f"fixed but is no control point; the special solution has no partly known pass points")
    extra = np.flatnonzero(fixed.all(axis=1) & ~is_control)
    points = np.concatenate([cp, extra])
    xyz = np.concatenate([np.asarray(net.control_xyz, float).reshape(-1, 3), state.xyz[extra]])
    cov = np.concatenate([cov, np.zeros((len(extra), 3, 3))])
    held = fixed[points]
    xyz = np.where(held, state.xyz[points], xyz)
    cov = cov * ~held[:, :, None] * ~held[:, None, :]
    _check_covariances(cov, "control point", [net.point_ids[p] for p in points])
    return points, xyz, cov


def _gather(net: Network, state: State) -> _Observations:
    """Check the network and collect the observations of the special solution."""
    _refuse_unsupported(net)
    R_obs, att_var, X0, X0_cov = _exterior_observations(net)
    ctrl, ctrl_xyz, ctrl_cov = _control(net, state)
    slot = np.full(net.n_points, -1)
    slot[ctrl] = np.arange(len(ctrl))
    observed = np.unique(net.obs_point)
    passes = observed[slot[observed] < 0]
    if not len(passes):
        raise AdjustmentError("the special solution has no unknowns: every observed point is control")
    rays = net.rays_per_point()
    if (rays[passes] < 2).any():
        raise AdjustmentError(f"pass point {net.point_ids[passes[rays[passes] < 2][0]]} is seen in one image only; "
                              f"the special solution needs two rays to every pass point")
    xy, cov = net.observations_mm()
    a, det = cov[:, 0, 0], cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] * cov[:, 1, 0]
    if not (np.isfinite(cov).all() and (a > 0).all() and (det > 0).all()):
        raise AdjustmentError("image observations: every covariance must be finite and positive definite")
    pass_slot = np.full(net.n_points, -1)
    pass_slot[passes] = np.arange(len(passes))
    rays_I = np.flatnonzero(slot[net.obs_point] >= 0)
    rays_II = np.flatnonzero(slot[net.obs_point] < 0)
    return _Observations(xy, cov, R_obs, att_var, X0, X0_cov, ctrl, ctrl_xyz, ctrl_cov, passes,
                         rays_I, rays_II, slot[net.obs_point[rays_I]], pass_slot[net.obs_point[rays_II]])


# -- the matrices of the combined adjustment ------------------------------------------
def _dense(blocks: np.ndarray, cols: np.ndarray, n_cols: int) -> np.ndarray:
    """(2r, n_cols) matrix with ray i's (2, q) block in rows 2i, 2i+1 and columns cols[i]."""
    out = np.zeros((2 * len(blocks), n_cols))
    rows = np.arange(2 * len(blocks)).reshape(-1, 2)
    out[rows[:, :, None], cols[:, None, :]] = blocks
    return out


def _block_diagonal(blocks: np.ndarray) -> np.ndarray:
    k, d, _ = blocks.shape
    out = np.zeros((k * d, k * d))
    idx = np.arange(k * d).reshape(k, d)
    out[idx[:, :, None], idx[:, None, :]] = blocks
    return out


def _add_diagonal_blocks(M: np.ndarray, blocks: np.ndarray) -> None:
    rows = np.arange(M.shape[0]).reshape(-1, 2)
    M[rows[:, :, None], rows[:, None, :]] += blocks


def _linearise(net: Network, state: State, obs: _Observations, est: _Estimate) -> dict:
    """F, its derivatives and the misclosure W = F + B (l_obs - l⁰) of every ray, in the
    order of the network's observations."""
    j, p = net.obs_image, net.obs_point
    X = np.zeros((net.n_points, 3))
    X[obs.control_point] = est.control_xyz
    X[obs.pass_points] = est.xyz
    ideal, d_ideal, c = ideal_coordinates(net, state, est.image_xy)
    F, dF_dxy, dF_dpsi, dF_dX0, dF_dX = linear_collinearity(c, ideal, obs.R_obs[j], est.psi[j], est.X0[j], X[p])
    B_img = dF_dxy @ d_ideal
    B_cam = np.concatenate([dF_dpsi, dF_dX0], axis=2)
    d_cam = np.concatenate([-est.psi, obs.X0 - est.X0], axis=1)[j]
    W = F + np.einsum("rab,rb->ra", B_img, obs.image_xy - est.image_xy) + np.einsum("rab,rb->ra", B_cam, d_cam)
    slot = np.full(net.n_points, -1)
    slot[obs.control_point] = np.arange(len(obs.control_point))
    ctrl = slot[p] >= 0
    W[ctrl] += np.einsum("rab,rb->ra", dF_dX[ctrl], (obs.control_xyz - est.control_xyz)[slot[p[ctrl]]])
    depth = np.einsum("rb,rb->r", (rotation_from_vector(est.psi) @ obs.R_obs)[j][:, 2], X[p] - est.X0[j])
    if (depth >= 0).any():
        r = int(np.flatnonzero(depth >= 0)[0])
        raise AdjustmentError(f"point {net.point_ids[p[r]]} lies behind or on the plane of image "
                              f"{net.image_ids[j[r]]} at its approximate coordinates")
    return {"W": W, "B_img": B_img, "B_cam": B_cam, "dF_dX": dF_dX}


def _system(obs: _Observations, lin: dict, image: np.ndarray, n_images: int) -> dict:
    """M11, M12, M22 (the paper's second method), Ä, W_I, W_II and the B and P⁻¹ blocks
    that give the residuals back."""
    I, II = obs.rays_I, obs.rays_II
    cam_cols = 6 * image[:, None] + np.arange(6)
    cam_blocks = np.zeros((n_images, 6, 6))
    cam_blocks[:, :3, :3] = np.einsum("ja,ab->jab", obs.attitude_var, np.eye(3))
    cam_blocks[:, 3:, 3:] = obs.X0_cov
    P_cam = _block_diagonal(cam_blocks)
    B_cam_I = _dense(lin["B_cam"][I], cam_cols[I], 6 * n_images)
    B_cam_II = _dense(lin["B_cam"][II], cam_cols[II], 6 * n_images)
    B_ctrl = _dense(lin["dF_dX"][I], 3 * obs.ray_control[:, None] + np.arange(3), 3 * len(obs.control_point))
    P_ctrl = _block_diagonal(obs.control_cov)
    img = lin["B_img"] @ obs.image_cov @ np.swapaxes(lin["B_img"], 1, 2)
    M11 = B_cam_I @ P_cam @ B_cam_I.T + B_ctrl @ P_ctrl @ B_ctrl.T
    _add_diagonal_blocks(M11, img[I])
    M12 = B_cam_I @ P_cam @ B_cam_II.T
    M22 = B_cam_II @ P_cam @ B_cam_II.T
    _add_diagonal_blocks(M22, img[II])
    A = _dense(lin["dF_dX"][II], 3 * obs.ray_pass[:, None] + np.arange(3), 3 * len(obs.pass_points))
    return {"M11": M11, "M12": M12, "M22": M22, "A": A, "W_I": lin["W"][I].ravel(), "W_II": lin["W"][II].ravel(),
            "B_cam_I": B_cam_I, "B_cam_II": B_cam_II, "P_cam": P_cam, "B_ctrl": B_ctrl, "P_ctrl": P_ctrl}


def _cholesky(S: np.ndarray, what: str):
    try:
        return sla.cho_factor(S, lower=True)
    except np.linalg.LinAlgError:
        raise AdjustmentError(f"{what} is not positive definite") from None


def _inverse(S: np.ndarray, what: str) -> np.ndarray:
    if not len(S):
        return S.copy()
    return sla.cho_solve(_cholesky(S, what), np.eye(len(S)))


def partitioned_inverse(M11: np.ndarray, M12: np.ndarray, M22: np.ndarray):
    """M⁻¹ of the symmetric positive definite M = [[M11, M12], [M12', M22]] by
    partitioning (Ali & Brandenberger 1981, second method):

        M̂22 = (M22 - M12' M11⁻¹ M12)⁻¹,  M̂12 = -M11⁻¹ M12 M̂22,  M̂11 = M11⁻¹ - M̂12 M12' M11⁻¹.

    M11⁻¹ is applied through its Cholesky factor L (M11 = L L'): with Y = L⁻¹ M12 the
    Schur complement M22 - Y'Y is formed symmetric, as M is dense and ill-conditioned
    where the camera parameters are loose and the images precise. Returns
    (M̂11, M̂12, M̂22)."""
    n1 = len(M11)
    try:
        L = sla.cholesky(M11, lower=True) if n1 else M11.copy()
    except np.linalg.LinAlgError:
        raise AdjustmentError("M11 (the control points' rays) is not positive definite") from None
    Y = sla.solve_triangular(L, M12, lower=True) if n1 else M12.copy()
    M22_hat = _inverse(M22 - Y.T @ Y, "M22 - M12' M11⁻¹ M12 (the pass points' rays)")
    T = sla.solve_triangular(L.T, Y, lower=False) if n1 else Y  # M11⁻¹ M12
    M11_inv = sla.cho_solve((L, True), np.eye(n1)) if n1 else M11.copy()
    M12_hat = -T @ M22_hat
    M11_hat = M11_inv - M12_hat @ T.T  # M12' M11⁻¹ = (M11⁻¹ M12)'
    return M11_hat, M12_hat, M22_hat


def _solve(sys: dict) -> dict:
    """δ̈ = N⁻¹ U, Q = N⁻¹, the Lagrange multipliers R_I, R_II and the residuals V = P⁻¹ B' R
    (the paper's second method, eq. 6)."""
    M11h, M12h, M22h = partitioned_inverse(sys["M11"], sys["M12"], sys["M22"])
    A, W_I, W_II = sys["A"], sys["W_I"], sys["W_II"]
    N = A.T @ M22h @ A
    U = -(A.T @ (M12h.T @ W_I) + A.T @ (M22h @ W_II))
    Q = _inverse(N, "the normal equations of the pass points (N = Ä' M̂22 Ä)")
    delta = Q @ U
    AW = A @ delta + W_II
    R_I = -(M11h @ W_I + M12h @ AW)
    R_II = -(M12h.T @ W_I + M22h @ AW)
    BR_cam = sys["B_cam_I"].T @ R_I + sys["B_cam_II"].T @ R_II
    BR_ctrl = sys["B_ctrl"].T @ R_I
    return {"delta": delta, "Q": Q, "R_I": R_I, "R_II": R_II, "V_cam": sys["P_cam"] @ BR_cam,
            "V_ctrl": sys["P_ctrl"] @ BR_ctrl, "BR_cam": BR_cam, "BR_ctrl": BR_ctrl}


def _image_residuals(obs: _Observations, lin: dict, sol: dict, m: int):
    """V̄ = P̄⁻¹ B̄' R per ray (network order) and its share of V'PV, (B̄' R)' V̄."""
    R = np.zeros((m, 2))
    R[obs.rays_I] = sol["R_I"].reshape(-1, 2)
    R[obs.rays_II] = sol["R_II"].reshape(-1, 2)
    BR = np.einsum("rba,rb->ra", lin["B_img"], R)
    V = np.einsum("rab,rb->ra", obs.image_cov, BR)
    return V, float(np.einsum("ra,ra->", BR, V))


def _step(net: Network, state: State, obs: _Observations, est: _Estimate):
    """One linearisation and solution: the new estimate, Q and V'PV."""
    lin = _linearise(net, state, obs, est)
    sol = _solve(_system(obs, lin, net.obs_image, net.n_images))
    V_img, vpv_img = _image_residuals(obs, lin, sol, len(net.obs_point))
    V_cam = sol["V_cam"].reshape(-1, 6)
    vpv = vpv_img + float(sol["BR_cam"] @ sol["V_cam"]) + float(sol["BR_ctrl"] @ sol["V_ctrl"])
    new = _Estimate(obs.image_xy + V_img, V_cam[:, :3], obs.X0 + V_cam[:, 3:],
                    obs.control_xyz + sol["V_ctrl"].reshape(-1, 3), est.xyz + sol["delta"].reshape(-1, 3))
    return new, sol["Q"], vpv


def intersected_pass_points(net: Network, state: State, obs: _Observations) -> np.ndarray:
    """The pass points intersected from the observed camera parameters: the start the
    second method has without any other approximation (``adjust.initial_values.intersect``)."""
    from .initial_values import intersect, normalised_rays
    xyz, ok = intersect(net, obs.R_obs, obs.X0, state.io, np.ones(net.n_images, bool), normalised_rays(net, state.io))
    bad = [net.point_ids[p] for p in obs.pass_points if not ok[p]]
    if bad:
        raise AdjustmentError(f"pass point {bad[0]} cannot be intersected from the observed camera parameters "
                              f"({len(bad)} such points): its rays meet behind a camera or not at all")
    return xyz[obs.pass_points]


def special_solution(net: Network, state: State, iterations: int = 1, tolerance: float = 1e-10,
                     start: str = "intersect") -> SpecialSolution:
    """Ali & Brandenberger's (1981) second method (module docstring): the pass points of
    ``net`` adjusted with the camera positions, attitudes, control and image coordinates
    as observations.

    ``state`` gives the fixed interior orientation (``io``) and the values of fixed
    coordinates; its exterior orientation is not read. ``start``: the pass points'
    approximations are intersected from the observed camera parameters ("intersect",
    the default), or taken from ``state.xyz`` ("state"). One iteration depends on them to
    second order: from the intersection it is within 0.01-0.03 σ of the iterated solution
    on the Skylab twin, from approximations 50 km off 0.27 σ.
    ``iterations`` = 1 is the paper's one-iteration special solution, linearised at the
    observed values; more iterate the Gauss-Helmert model until the correction of every
    pass-point coordinate is below ``tolerance`` of its standard deviation; they stop
    early, ``converged`` False, where a correction from the third on is no smaller than
    the one before (the rounding floor).
    """
    if iterations < 1:
        raise ValueError(f"iterations must be at least 1, got {iterations}")
    if start not in ("intersect", "state"):
        raise ValueError(f"start must be 'intersect' or 'state', got {start!r}")
    obs = _gather(net, state)
    approx = intersected_pass_points(net, state, obs) if start == "intersect" else state.xyz[obs.pass_points]
    est = _Estimate(obs.image_xy.copy(), np.zeros((net.n_images, 3)), obs.X0.copy(), obs.control_xyz.copy(),
                    np.asarray(approx, float))
    corrections, converged = [], False
    for _ in range(iterations):
        new, Q, vpv = _step(net, state, obs, est)
        sigma = np.sqrt(np.diag(Q)).reshape(-1, 3)
        corrections.append(float((np.abs(new.xyz - est.xyz) / sigma).max()))
        est = new
        converged = corrections[-1] < tolerance
        if converged or (len(corrections) > 2 and corrections[-1] >= corrections[-2]):
            break  # converged, or at the rounding floor: iterating further changes nothing
    return _result(net, obs, est, Q, vpv, corrections, converged)


def _result(net: Network, obs: _Observations, est: _Estimate, Q, vpv, corrections, converged) -> SpecialSolution:
    k = len(net.control_point)
    r = 2 * len(net.obs_point) - 3 * len(obs.pass_points)
    return SpecialSolution(
        pass_points=obs.pass_points, pass_point_ids=[net.point_ids[i] for i in obs.pass_points], xyz=est.xyz,
        Q=Q, sigma0_squared=vpv / r if r > 0 else float("nan"), redundancy=r, vpv=vpv,
        image_residuals=est.image_xy - obs.image_xy, position_residuals=est.X0 - obs.X0,
        attitude_residuals=est.psi, control_residuals=(est.control_xyz - obs.control_xyz)[:k],
        R=rotation_from_vector(est.psi) @ obs.R_obs, X0=est.X0, control_xyz=est.control_xyz[:k],
        iterations=len(corrections), converged=converged, corrections=np.array(corrections))
