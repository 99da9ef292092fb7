"""Sub-pixel target centres from image windows, all windows of an image at once.

Windows are cut around every candidate and stacked (k, S, S); every estimator is
vectorised over the stack. Pixel (i, j) has its centre at (i + 0.5, j + 0.5)
(docs/conventions.md). The target's signal w in each window is its brightness above
the background (``median``), or, for dark targets on a lit surface, its contrast
against the surface's white level (``flat_field``; ``measure.background``). Estimators:

* ``centroid``: w-weighted centroid over the target's mask (pixels above 5 σ or a tenth
  of the peak, dilated by two pixels so that partly covered edge pixels count);
* ``squared``: the same with w² weights;
* ``ellipse``: an ellipse through sub-pixel edge points (``measure.ellipse_fit``);
* ``lsm``: least-squares template matching of a blurred-edge ellipse model
  (``measure.lsm``), weighted by the pixel variances.

Each centre carries its covariance, propagated to first order from the pixel variances
of ``measure.background.NoiseModel`` and from the background's fitted parameters:
for the centroid u_c = Σ w_i u_i / Σ w_i, ∂u_c/∂w_i = (u_i − u_c)/Σw, so
σ²(u_c) = Σ (u_i − u_c)² σ²(w_i)/(Σw)² + gᵀ Σ_q g with g = Σ (u_i − u_c)/Σw · ∂w_i/∂q.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter

from .background import BACKGROUNDS, NoiseModel, median_background, plane_background
from .ellipse_fit import fit_ellipse

ESTIMATORS = ("centroid", "squared", "ellipse", "lsm")


@dataclass
class Centres:
    uv: np.ndarray        # (k, 2) pixels
    sigma: np.ndarray     # (k,) standard deviation per coordinate, px
    peak: np.ndarray      # (k,) peak above background
    background: np.ndarray
    noise: np.ndarray     # background noise per window
    cov: np.ndarray | None = None  # (k, 2, 2) px²: the propagated covariance where the estimator has one


def windows(img: np.ndarray, centres: np.ndarray, half: int):
    """Stack of (k, 2 half, 2 half) windows around ``centres`` (clipped at the border),
    and the pixel index of each window's corner."""
    c = np.floor(centres).astype(int)
    u0 = c[:, 0] - half
    v0 = c[:, 1] - half
    r = np.arange(2 * half)
    uu = np.clip(u0[:, None] + r[None, :], 0, img.shape[1] - 1)
    vv = np.clip(v0[:, None] + r[None, :], 0, img.shape[0] - 1)
    return img[vv[:, :, None], uu[:, None, :]].astype(np.float64), u0, v0


def signal(stack, polarity: str, background: str, noise: NoiseModel):
    """The target signal w (k, S, S), its pixel variances, its derivative with respect
    to the background parameters (k, S, S, p), and the background (``Background``)."""
    dark = polarity == "dark"
    sign = -1.0 if dark else 1.0
    if background == "flat_field":
        bg = plane_background(stack, noise, dark)
        D = np.maximum(bg.level - noise.black, 1e-12)        # the surface's white level above black
        w = sign * (stack - bg.level) / D
        dw_dlevel = -sign * (stack - noise.black) / D**2     # ∂w/∂W
        scale = 1.0 / D
    else:
        bg = median_background(stack)
        w = sign * (stack - bg.level)
        dw_dlevel = np.full(stack.shape, -sign)
        scale = np.ones_like(stack)
    S = stack.shape[1]
    var = noise.variance(stack, bg.sigma_b, bg.level[:, S // 2, S // 2]) * scale**2
    return w, var, dw_dlevel[..., None] * bg.design[None], bg


def _centroid(w, var, dw_dq, q_cov, U, V, power: int):
    """Weighted centroid (weights w or w²) and its covariance (module docstring)."""
    wp = w if power == 1 else w * w
    s = wp.sum(axis=(1, 2))
    cu = (wp * U).sum(axis=(1, 2)) / s
    cv = (wp * V).sum(axis=(1, 2)) / s
    du, dv = U - cu[:, None, None], V - cv[:, None, None]
    d = 1.0 if power == 1 else 2 * w
    ju, jv = np.broadcast_arrays(d * du / s[:, None, None], d * dv / s[:, None, None], w)[:2]  # ∂(u_c, v_c)/∂w_i
    J = np.stack([ju, jv], 1).reshape(len(w), 2, -1)
    cov = np.einsum("kap,kbp,kp->kab", J, J, var.reshape(len(w), -1))
    g = np.einsum("kap,kpq->kaq", J, dw_dq.reshape(len(w), J.shape[2], -1))
    return cu, cv, cov + g @ q_cov @ np.swapaxes(g, 1, 2)


def measure_centres(img: np.ndarray, rough: np.ndarray, half: int, estimator: str = "centroid",
                    polarity: str = "bright", noise: NoiseModel | None = None,
                    background: str = "median") -> Centres:
    """Centres of the targets near ``rough`` (k, 2) with windows of 2·half pixels."""
    if estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r} (one of {', '.join(ESTIMATORS)})")
    noise = noise or NoiseModel()
    stack, u0, v0 = windows(img, rough, half)
    w, var, dw_dq, bg = signal(stack, polarity, background, noise)
    S = 2 * half
    # DN per unit of signal at the window's centre (the white level above black, flat field)
    scale_c = (np.maximum(bg.level[:, half, half] - noise.black, 1e-12) if background == "flat_field"
               else np.ones(len(w)))
    peak = w.reshape(len(w), -1).max(axis=1)
    sigma_w = bg.sigma_b / scale_c
    mask = w > np.maximum(5 * sigma_w, 0.1 * peak)[:, None, None]
    mask = maximum_filter(mask, size=(1, 5, 5))
    wm = np.where(mask, w, 0.0)
    grid = np.arange(S) + 0.5
    U, V = grid[None, None, :], grid[None, :, None]
    # the mask's pixels only: outside it the signal is set to zero, not estimated
    cu, cv, cov = _centroid(wm, var * mask, dw_dq * mask[..., None], bg.param_cov, U, V,
                            2 if estimator == "squared" else 1)
    if estimator == "ellipse":
        uv, cov = fit_ellipse(wm, cu, cv, peak, var * mask, dw_dq * mask[..., None], bg.param_cov)
        cu, cv = uv[:, 0], uv[:, 1]
    elif estimator == "lsm":
        from .lsm import fit
        radius = np.sqrt(np.maximum(mask.sum(axis=(1, 2)), 1.0) / np.pi) - 1.0
        # noiseless windows: any common variance gives the same fit
        v_all = np.maximum(var, 1e-12 * np.maximum(peak, 1e-300)[:, None, None] ** 2)
        uv, sig, _ = fit(w, np.stack([cu, cv], 1), np.maximum(radius, 1.0), v_all)
        cu, cv = uv[:, 0], uv[:, 1]
        cov = sig[:, None, None] ** 2 * np.eye(2)
    sigma = np.sqrt(0.5 * (cov[:, 0, 0] + cov[:, 1, 1]))
    level = bg.level[:, half, half]
    peak_dn = peak * scale_c
    return Centres(np.stack([cu + u0, cv + v0], axis=1), sigma, peak_dn, level, bg.sigma_b, cov)


