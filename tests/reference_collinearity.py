"""An array (numpy) implementation of the collinearity equations and their Jacobians
(``adjust.collinearity`` documents the equations), independent of the fused kernels of
``adjust.image_kernels`` that kembla runs: the tests compare the two."""

from __future__ import annotations

import numpy as np

from kembla.adjust.camera import correction, correction_basis, correction_jacobian, remove_correction


def camera_frame(R: np.ndarray, X0: np.ndarray, xyz: np.ndarray, obs_image, obs_point) -> np.ndarray:
    """Xc = R_cam_world (X - X0) for every observation, (m, 3)."""
    d = xyz[obs_point] - X0[obs_image]
    return np.einsum("mab,mb->ma", R[obs_image], d)


def whitening(cov: np.ndarray) -> np.ndarray:
    """C⁻¹ for each 2x2 covariance Σ = C Cᵀ (C lower triangular), (m, 2, 2)."""
    a = np.sqrt(cov[:, 0, 0])
    b = cov[:, 1, 0] / a
    d = np.sqrt(cov[:, 1, 1] - b * b)
    Ci = np.zeros_like(cov)
    Ci[:, 0, 0] = 1.0 / a
    Ci[:, 1, 1] = 1.0 / d
    Ci[:, 1, 0] = -b / (a * d)
    return Ci


def image_equations(io: np.ndarray, R: np.ndarray, X0: np.ndarray, xyz: np.ndarray,
                    obs_block, obs_image, obs_point, obs_xy: np.ndarray, obs_cov: np.ndarray,
                    jacobians: bool = True, space: str = "image"):
    """Whitened residuals and Jacobians of all image observations.

    Parameters
    ----------
    io : (n_blocks, 10) interior parameters; R, X0 : orientations; xyz : object points.
    obs_block, obs_image, obs_point : (m,) indices of each observation.
    obs_xy : (m, 2) measured image coordinates in mm; obs_cov : (m, 2, 2) in mm².
    space : "image" or "corrected" (module docstring).

    Returns
    -------
    dict with ``e`` (m, 2) whitened residual, ``v`` (m, 2) residual in mm (image
    space: fitted minus measured; corrected space: F), ``zc`` (m,) camera depth, and
    when ``jacobians``: ``J_io`` (m, 2, 10), ``J_eo`` (m, 2, 6), ``J_pt`` (m, 2, 3), whitened.
    """
    out, at = image_residuals(io, R, X0, xyz, obs_block, obs_image, obs_point, obs_xy, obs_cov, space)
    return add_image_jacobians(out, at) if jacobians else out


def image_residuals(io: np.ndarray, R: np.ndarray, X0: np.ndarray, xyz: np.ndarray,
                    obs_block, obs_image, obs_point, obs_xy: np.ndarray, obs_cov: np.ndarray,
                    space: str = "image"):
    """The residuals of :func:`image_equations` alone (Marshall 1989 eq. 2.11-2.12 with
    the correction Δ; arguments as there): ``(out, at)``, ``out`` the dict with ``e``,
    ``v`` and ``zc``, ``at`` the quantities at the evaluation point that
    :func:`add_image_jacobians` differentiates from, so that a residual evaluation
    followed by the Jacobians costs no more than :func:`image_equations`."""
    p = io[obs_block]
    c, xp, yp = p[:, 0], p[:, 1], p[:, 2]
    k = [p[:, i] for i in range(3, 10)]
    Xc = camera_frame(R, X0, xyz, obs_image, obs_point)
    xc, yc, zc = Xc[:, 0], Xc[:, 1], Xc[:, 2]
    xi, yi = -c * xc / zc, -c * yc / zc
    if space == "image":
        # Newton from the measured point, which is within the residual of the answer
        xb, yb = remove_correction(xi, yi, *k, start=(obs_xy[:, 0] - xp, obs_xy[:, 1] - yp),
                                   tolerance=1e-13)
        v = np.stack([xb + xp - obs_xy[:, 0], yb + yp - obs_xy[:, 1]], axis=1)
    elif space == "corrected":
        xb = obs_xy[:, 0] - xp
        yb = obs_xy[:, 1] - yp
        dx, dy = correction(xb, yb, *k)
        v = np.stack([xb + dx - xi, yb + dy - yi], axis=1)
    else:
        raise ValueError(f"unknown residual space {space!r}")
    Ci = whitening(obs_cov)
    diagonal = not np.any(Ci[:, 1, 0])
    c00, c10, c11 = Ci[:, 0, 0], Ci[:, 1, 0], Ci[:, 1, 1]
    e = np.empty_like(v)
    e[:, 0] = c00 * v[:, 0]
    e[:, 1] = c11 * v[:, 1] if diagonal else c10 * v[:, 0] + c11 * v[:, 1]
    at = {"c": c, "k": k, "Xc": Xc, "xb": xb, "yb": yb, "Ci": Ci, "diagonal": diagonal,
          "R": R, "obs_image": obs_image, "space": space}
    return {"e": e, "v": v, "zc": zc}, at


def add_image_jacobians(out: dict, at: dict) -> dict:
    """Add the whitened Jacobians ``J`` (m, 2, 19) and its views ``J_io``, ``J_eo``,
    ``J_pt`` to the residuals ``out`` of :func:`image_residuals`, from its ``at``
    (Marshall 1989 eq. 2.11-2.12 differentiated; the image space by implicit
    differentiation, module docstring)."""
    c, k, xb, yb, space = at["c"], at["k"], at["xb"], at["yb"], at["space"]
    xc, yc, zc = at["Xc"][:, 0], at["Xc"][:, 1], at["Xc"][:, 2]
    Ci, diagonal = at["Ci"], at["diagonal"]
    c00, c10, c11 = Ci[:, 0, 0], Ci[:, 1, 0], Ci[:, 1, 1]
    m = len(xb)
    # Everything below works on component arrays (two rows of 19 columns per
    # observation: interior 0-9, δθ 10-12, X0 13-15, X 16-18) for speed.
    a11, a12, a21, a22 = correction_jacobian(xb, yb, *k)
    a11, a22 = a11 + 1.0, a22 + 1.0
    D = np.zeros((m, 2, 19))
    D[:, :, 3:10] = correction_basis(xb, yb)  # ∂Δ/∂(K1 K2 K3 P1 P2 B1 B2) at (x̄, ȳ)
    iz = 1.0 / zc
    ux, uy = xc * iz, yc * iz
    s = -c * iz
    # P = ∂x_ideal/∂Xc = s [[1, 0, -ux], [0, 1, -uy]]; the geometric rows are
    # g = (-P)(-[Xc]×, -R, R) in the "corrected" space and A⁻¹ P (...) in "image"
    Rm = at["R"][at["obs_image"]]
    Px = s[:, None] * (Rm[:, 0, :] - ux[:, None] * Rm[:, 2, :])  # row x of P R
    Py = s[:, None] * (Rm[:, 1, :] - uy[:, None] * Rm[:, 2, :])
    # rows of P [Xc]×: p × Xc with p = s (1, 0, -ux) and s (0, 1, -uy)
    Qx = s[:, None] * np.stack([ux * yc, -ux * xc - zc, yc], axis=1)
    Qy = s[:, None] * np.stack([zc + uy * yc, -uy * xc, -xc], axis=1)
    if space == "image":  # dx_pred = dxp + A⁻¹ (dx_ideal - ∂Δ/∂k dk)
        det = a11 * a22 - a12 * a21
        i11, i12, i21, i22 = a22 / det, -a12 / det, -a21 / det, a11 / det
        dDx, dDy = D[:, 0, 3:10].copy(), D[:, 1, 3:10].copy()
        D[:, 0, 3:10] = -(i11[:, None] * dDx + i12[:, None] * dDy)
        D[:, 1, 3:10] = -(i21[:, None] * dDx + i22[:, None] * dDy)
        D[:, 0, 0] = -(i11 * ux + i12 * uy)
        D[:, 1, 0] = -(i21 * ux + i22 * uy)
        D[:, 0, 1] = 1.0
        D[:, 1, 2] = 1.0
        gx = np.concatenate([Qx, Px], axis=1)  # P rows (rotation, X)
        gy = np.concatenate([Qy, Py], axis=1)
        Gx = i11[:, None] * gx + i12[:, None] * gy
        Gy = i21[:, None] * gx + i22[:, None] * gy
    else:  # F = x̄ + Δ(x̄) - x_ideal
        D[:, 0, 0], D[:, 1, 0] = ux, uy
        D[:, 0, 1], D[:, 1, 1] = -a11, -a21
        D[:, 0, 2], D[:, 1, 2] = -a12, -a22
        Gx = -np.concatenate([Qx, Px], axis=1)
        Gy = -np.concatenate([Qy, Py], axis=1)
    # δθ: -g_rot, X0: -g_R, X: +g_R (dXc = -[Xc]× δθ - R dX0 + R dX)
    D[:, 0, 10:13], D[:, 1, 10:13] = -Gx[:, :3], -Gy[:, :3]
    D[:, 0, 13:16], D[:, 1, 13:16] = -Gx[:, 3:], -Gy[:, 3:]
    D[:, 0, 16:19], D[:, 1, 16:19] = Gx[:, 3:], Gy[:, 3:]
    if diagonal:
        J = D
        J[:, 0, :] *= c00[:, None]
        J[:, 1, :] *= c11[:, None]
    else:
        J = np.empty_like(D)
        J[:, 0, :] = c00[:, None] * D[:, 0, :]
        J[:, 1, :] = c10[:, None] * D[:, 0, :] + c11[:, None] * D[:, 1, :]
    out["J"] = J
    out["J_io"], out["J_eo"], out["J_pt"] = J[:, :, :10], J[:, :, 10:16], J[:, :, 16:]
    return out
