"""Sub-pixel target centres from image windows, all windows of an image at once.

Windows are cut around every candidate and stacked (k, S, S); every estimator is
vectorised over the stack. Pixel (i, j) has its centre at (i + 0.5, j + 0.5)
(docs/conventions.md). Estimators:

* ``centroid``: intensity-weighted centroid with local background removal (background =
  median of the window border; weights I − b over the target's mask, dilated by two
  pixels so that partly covered edge pixels count);
* ``squared``: the same with squared weights;
* ``ellipse``: an ellipse fitted to sub-pixel edge points (the half-level crossing along
  64 rays from the centroid, linear interpolation), not to integer contour pixels;
* ``lsm``: least-squares template matching of a blurred-edge ellipse model
  (``measure.lsm``), weighted by the pixel variances.

Each centre carries a sigma from propagated pixel noise (centroids:
σ_u² = Σ (∂u/∂I_i)² σ_i², σ_i² = σ_b² + K·(I_i − b) with σ_b the background noise and K
the gain in DN per electron when known) or from the edge residuals (ellipse).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import map_coordinates, maximum_filter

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


def _background(stack):
    border = np.concatenate([stack[:, 0, :], stack[:, -1, :], stack[:, 1:-1, 0], stack[:, 1:-1, -1]], axis=1)
    b = np.median(border, axis=1)
    noise = 1.4826 * np.median(np.abs(border - b[:, None]), axis=1)
    return b, noise


def measure_centres(img: np.ndarray, rough: np.ndarray, half: int, estimator: str = "centroid",
                    polarity: str = "bright", gain_dn_per_e: float | None = None) -> Centres:
    """Centres of the targets near ``rough`` (k, 2) with windows of 2·half pixels."""
    stack, u0, v0 = windows(img, rough, half)
    if polarity == "dark":
        stack = -stack
    b, noise = _background(stack)
    w = stack - b[:, None, None]
    peak = w.reshape(len(w), -1).max(axis=1)
    mask = w > np.maximum(5 * noise, 0.1 * peak)[:, None, None]
    mask = maximum_filter(mask, size=(1, 5, 5))
    w = np.where(mask, w, 0.0)
    var_i = noise[:, None, None] ** 2 + (np.maximum(w, 0) * gain_dn_per_e if gain_dn_per_e else 0.0)
    grid = np.arange(2 * half) + 0.5
    U, V = grid[None, None, :], grid[None, :, None]
    if estimator in ("centroid", "ellipse", "lsm"):
        s = w.sum(axis=(1, 2))
        cu = (w * U).sum(axis=(1, 2)) / s
        cv = (w * V).sum(axis=(1, 2)) / s
        vu = (mask * (U - cu[:, None, None]) ** 2 * var_i).sum(axis=(1, 2)) / s**2
        vv = (mask * (V - cv[:, None, None]) ** 2 * var_i).sum(axis=(1, 2)) / s**2
        cuv = (mask * (U - cu[:, None, None]) * (V - cv[:, None, None]) * var_i).sum(axis=(1, 2)) / s**2
    elif estimator == "squared":
        w2 = w * w
        s = w2.sum(axis=(1, 2))
        cu = (w2 * U).sum(axis=(1, 2)) / s
        cv = (w2 * V).sum(axis=(1, 2)) / s
        vu = (4 * w2 * (U - cu[:, None, None]) ** 2 * var_i).sum(axis=(1, 2)) / s**2
        vv = (4 * w2 * (V - cv[:, None, None]) ** 2 * var_i).sum(axis=(1, 2)) / s**2
        cuv = (4 * w2 * (U - cu[:, None, None]) * (V - cv[:, None, None]) * var_i).sum(axis=(1, 2)) / s**2
    else:
        raise ValueError(f"unknown estimator {estimator!r} (one of {', '.join(ESTIMATORS)})")
    sigma = np.sqrt(0.5 * (vu + vv))
    # the centroid's error is anisotropic for an elongated image (σ along an axis ∝ its
    # length): its full covariance, first-order propagation of the pixel variances
    cov = np.stack([np.stack([vu, cuv], -1), np.stack([cuv, vv], -1)], -2)
    if estimator == "ellipse":
        cu, cv, sigma = _ellipse_fit(w, cu, cv, peak, half)
        cov = None
    elif estimator == "lsm":
        from .lsm import fit
        raw = stack - b[:, None, None]
        radius = np.sqrt(np.maximum(mask.sum(axis=(1, 2)) - 0.0, 1.0) / np.pi) - 1.0
        var_all = noise[:, None, None] ** 2 + (np.maximum(raw, 0) * gain_dn_per_e if gain_dn_per_e else 0.0)
        # noiseless windows: any common variance gives the same fit
        var_all = np.maximum(var_all, 1e-12 * np.maximum(peak, 1e-300)[:, None, None] ** 2)
        uv, sigma, _ = fit(raw, np.stack([cu, cv], 1), np.maximum(radius, 1.0), var_all)
        cu, cv = uv[:, 0], uv[:, 1]
        cov = None
    if cov is None:
        cov = sigma[:, None, None] ** 2 * np.eye(2)
    return Centres(np.stack([cu + u0, cv + v0], axis=1), sigma, peak, b, noise, cov)


def _ellipse_fit(w, cu, cv, peak, half, n_rays: int = 64, step: float = 0.1):
    """Ellipse through the half-level crossings along rays from the centroid; returns
    its centre (window coordinates) and a sigma from the geometric residuals."""
    k = len(w)
    th = np.linspace(0, 2 * np.pi, n_rays, endpoint=False)
    t = np.arange(0.0, half - 1.0, step)
    pu = cu[:, None, None] + np.cos(th)[None, :, None] * t[None, None, :]  # (k, rays, steps)
    pv = cv[:, None, None] + np.sin(th)[None, :, None] * t[None, None, :]
    kk = np.broadcast_to(np.arange(k)[:, None, None], pu.shape)
    prof = map_coordinates(w, [kk.ravel(), (pv - 0.5).ravel(), (pu - 0.5).ravel()], order=1,
                           mode="nearest").reshape(pu.shape)
    level = 0.5 * peak[:, None, None]
    below = prof < level
    first = np.argmax(below, axis=2)  # first sample below the half level
    i1 = np.clip(first, 1, len(t) - 1)
    i0 = i1 - 1
    p0 = np.take_along_axis(prof, i0[..., None], 2)[..., 0]
    p1 = np.take_along_axis(prof, i1[..., None], 2)[..., 0]
    frac = np.clip((p0 - level[..., 0]) / np.where(p0 - p1 == 0, 1, p0 - p1), 0, 1)
    r = t[i0] + frac * step
    x = np.cos(th)[None, :] * r
    y = np.sin(th)[None, :] * r
    A = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=2)  # (k, rays, 6)
    bad = ~np.isfinite(A).all(axis=(1, 2))
    A[bad] = np.eye(6)[None, :1, :]  # any finite stand-in; those windows get NaN below
    _, _, Vt = np.linalg.svd(A)
    a, bq, c, d, e, _ = np.moveaxis(Vt[:, -1, :], 1, 0)
    det = 4 * a * c - bq * bq
    x0 = (bq * e - 2 * c * d) / det
    y0 = (bq * d - 2 * a * e) / det
    # geometric residuals: distance of edge points from the ellipse, by the gradient
    F = (A * Vt[:, -1, None, :]).sum(axis=2)
    gx = 2 * a[:, None] * x + bq[:, None] * y + d[:, None]
    gy = bq[:, None] * x + 2 * c[:, None] * y + e[:, None]
    dist = F / np.sqrt(gx * gx + gy * gy)
    sig = np.sqrt((dist**2).sum(axis=1) / max(n_rays - 5, 1)) * np.sqrt(2.0 / n_rays)
    x0[bad] = y0[bad] = sig[bad] = np.nan
    return cu + x0, cv + y0, sig
