"""Collinearity observation equations and their analytic Jacobians.

For an image observation of point X in image j with IO block b (Marshall 1989
eq. 2.11-2.12, Faig 1976 ch. 3, with the correction Δ of ``adjust.camera``)::

    Xc = R_j (X - X0_j),   x_ideal = -c (Xc, Yc) / Zc,   x̄ + Δ(x̄) = x_ideal

Two residual spaces are offered (``space``):

* ``"image"`` (default, rigorous): the predicted measurement
  ``x_pred = xp + Δ⁻¹(x_ideal)`` (Newton inverse, ``camera.remove_correction``) is
  compared with the measured one, ``v = x_pred - x``. The noise of the measurement is
  where the observation covariance says it is, and the Jacobians follow from implicit
  differentiation with ``A = I + ∂Δ/∂x̄`` at the predicted point:
  ``dx_pred = dxp + A⁻¹ (dx_ideal - ∂Δ/∂k dk)``.
* ``"corrected"`` (the classical "backward" photogrammetric form used by DBAT and
  Australis): ``F = x̄ + Δ(x̄) - x_ideal`` evaluated at the measured point, weighted with
  the measurement covariance as if the noise were in corrected coordinates.

Both are exact Gauss-Newton linearisations of their own objective; they differ by
terms of the order of the residual times ∂Δ/∂x̄. Residuals are whitened with the
observation covariance (``Σ = C Cᵀ``, rows multiplied by ``C⁻¹``).

Parameter order in the local Jacobian: the ten interior parameters (``IO_NAMES``), then
the rotation increment δθ (camera frame, R ← exp([δθ]×) R) and X0, then X.
"""

from __future__ import annotations

import numpy as np

from .camera import correction, correction_jacobian, remove_correction
from .rotation import skew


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
    p = io[obs_block]
    c, xp, yp = p[:, 0], p[:, 1], p[:, 2]
    k = [p[:, i] for i in range(3, 10)]
    Xc = camera_frame(R, X0, xyz, obs_image, obs_point)
    xc, yc, zc = Xc[:, 0], Xc[:, 1], Xc[:, 2]
    xi, yi = -c * xc / zc, -c * yc / zc
    if space == "image":
        xb, yb = remove_correction(xi, yi, *k)
        v = np.stack([xb + xp - obs_xy[:, 0], yb + yp - obs_xy[:, 1]], axis=1)
    elif space == "corrected":
        xb = obs_xy[:, 0] - xp
        yb = obs_xy[:, 1] - yp
        dx, dy = correction(xb, yb, *k)
        v = np.stack([xb + dx - xi, yb + dy - yi], axis=1)
    else:
        raise ValueError(f"unknown residual space {space!r}")
    Ci = whitening(obs_cov)
    out = {"e": np.einsum("mab,mb->ma", Ci, v), "v": v, "zc": zc}
    if not jacobians:
        return out
    m = len(xb)
    a11, a12, a21, a22 = correction_jacobian(xb, yb, *k)
    a11, a22 = a11 + 1.0, a22 + 1.0
    A = np.stack([np.stack([a11, a12], -1), np.stack([a21, a22], -1)], -2)
    r2 = xb * xb + yb * yb
    dD = np.zeros((m, 2, 7))  # ∂Δ/∂(K1 K2 K3 P1 P2 B1 B2) at (x̄, ȳ)
    dD[:, 0, 0], dD[:, 1, 0] = xb * r2, yb * r2
    dD[:, 0, 1], dD[:, 1, 1] = xb * r2**2, yb * r2**2
    dD[:, 0, 2], dD[:, 1, 2] = xb * r2**3, yb * r2**3
    dD[:, 0, 3], dD[:, 1, 3] = r2 + 2 * xb * xb, 2 * xb * yb
    dD[:, 0, 4], dD[:, 1, 4] = 2 * xb * yb, r2 + 2 * yb * yb
    dD[:, 0, 5] = xb
    dD[:, 0, 6] = yb
    P = np.zeros((m, 2, 3))  # ∂x_ideal/∂Xc
    s = -c / zc
    P[:, 0, 0] = s
    P[:, 1, 1] = s
    P[:, 0, 2] = -s * xc / zc
    P[:, 1, 2] = -s * yc / zc
    dideal_dc = np.stack([-xc / zc, -yc / zc], axis=1)
    d_io = np.zeros((m, 2, 10))
    if space == "image":  # v = xp + A⁻¹-propagated inverse of the correction
        Ainv = np.linalg.inv(A)
        d_io[:, :, 0] = np.einsum("mab,mb->ma", Ainv, dideal_dc)
        d_io[:, 0, 1] = 1.0
        d_io[:, 1, 2] = 1.0
        d_io[:, :, 3:] = -Ainv @ dD
        Pw = Ainv @ P
    else:  # F = x̄ + Δ(x̄) - x_ideal
        d_io[:, :, 0] = -dideal_dc
        d_io[:, :, 1] = -A[:, :, 0]
        d_io[:, :, 2] = -A[:, :, 1]
        d_io[:, :, 3:] = dD
        Pw = -P
    PR = Pw @ R[obs_image]
    out["J_io"] = Ci @ d_io
    out["J_eo"] = Ci @ np.concatenate([-Pw @ skew(Xc), -PR], axis=2)
    out["J_pt"] = Ci @ PR
    return out
