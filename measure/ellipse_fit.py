"""Ellipse through sub-pixel edge points, with the covariance of its centre propagated
from the pixel noise (all windows at once).

Edge points. Along n rays from a start point (the centroid), the target's signal w is
sampled every 0.1 px by bilinear interpolation; the edge is where it first falls below
half its peak L, interpolated linearly between the samples p₀ > L > p₁ at t₀ and t₁:

    r = t₀ + step · (p₀ − L)/(p₀ − p₁).

Fit. The conic a x² + b xy + c y² + d x + e y + f = 0 through the points, as the right
singular vector a of the smallest singular value of the design matrix A (rows
[x², xy, y², x, y, 1]); its centre is x₀ = (b e − 2 c d)/(4ac − b²),
y₀ = (b d − 2 a e)/(4ac − b²).

Covariance. To first order, noise δw moves each edge point along its ray by

    δr = step · ((1 − φ) δp₀ + φ δp₁)/(p₀ − p₁),  φ = (p₀ − L)/(p₀ − p₁),

with δp the bilinear combination of the four pixels around each sample (neighbouring
rays share pixels: their errors are correlated, and the propagation keeps that). The
singular vector moves by δa = −(M − λI)⁺ (δAᵀ A + Aᵀ δA) a, M = AᵀA (the perturbation
of a symmetric eigenproblem), with ∂A_j/∂r_j = [2x cos θ, x sin θ + y cos θ, 2y sin θ,
cos θ, sin θ, 0]. So the centre's Jacobian with respect to every pixel is H = J_c J_a G,
and its covariance Σ H Hᵀ σ²_pixel; the background's parameters enter through the
pixels' dependence on them. The half level's own noise moves every edge point alike
and, to first order, not the centre; it is left out (the Monte Carlo test checks the
result, tests/test_measure.py).
"""

from __future__ import annotations

import numpy as np


def _bilinear(pu, pv, S):
    """Flat pixel indices (…, 4) and weights (…, 4) of bilinear interpolation at window
    positions (pixel centres at +0.5; clamped at the border as ``mode='nearest'``)."""
    x, y = pu - 0.5, pv - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    idx, wts = [], []
    for dy, wy in ((0, 1 - fy), (1, fy)):
        for dx, wx in ((0, 1 - fx), (1, fx)):
            ix = np.clip(x0 + dx, 0, S - 1).astype(int)
            iy = np.clip(y0 + dy, 0, S - 1).astype(int)
            idx.append(iy * S + ix)
            wts.append(wx * wy)
    return np.stack(idx, -1), np.stack(wts, -1)


def edge_points(w, cu, cv, peak, n_rays: int = 64, step: float = 0.1):
    """Radii (k, n) of the half-level crossings along n rays from (cu, cv) (window
    coordinates), the ray angles, and the first-order error weights: δr = Σ coef · δw at
    the flat pixel indices ``pix`` (k, n, 8)."""
    k, S, _ = w.shape
    th = np.linspace(0, 2 * np.pi, n_rays, endpoint=False)
    t = np.arange(0.0, S / 2 - 1.0, step)
    pu = cu[:, None, None] + np.cos(th)[None, :, None] * t[None, None, :]  # (k, rays, steps)
    pv = cv[:, None, None] + np.sin(th)[None, :, None] * t[None, None, :]
    idx, wts = _bilinear(pu, pv, S)
    flat = w.reshape(k, -1)
    prof = (np.take_along_axis(flat, idx.reshape(k, -1), 1).reshape(idx.shape) * wts).sum(-1)
    level = 0.5 * peak[:, None, None]
    first = np.argmax(prof < level, axis=2)  # the first sample below the half level
    i1 = np.clip(first, 1, len(t) - 1)[..., None]
    i0 = i1 - 1
    p0 = np.take_along_axis(prof, i0, 2)[..., 0]
    p1 = np.take_along_axis(prof, i1, 2)[..., 0]
    drop = p0 - p1
    phi = np.clip((p0 - level[..., 0]) / np.where(drop == 0, 1, drop), 0, 1)
    r = t[i0[..., 0]] + phi * step
    take = lambda a, i: np.take_along_axis(a, i[..., None, None].repeat(4, -1), 2)[..., 0, :]  # noqa: E731
    scale = step / np.where(drop > 0, drop, np.inf)
    pix = np.concatenate([take(idx, i0[..., 0]), take(idx, i1[..., 0])], -1)
    coef = np.concatenate([take(wts, i0[..., 0]) * ((1 - phi) * scale)[..., None],
                           take(wts, i1[..., 0]) * (phi * scale)[..., None]], -1)
    return r, th, pix, coef


def _centre(a):
    A, B, C, D, E = (a[..., i] for i in range(5))
    det = 4 * A * C - B * B
    return np.stack([(B * E - 2 * C * D) / det, (B * D - 2 * A * E) / det], -1)


def fit_ellipse(w, cu, cv, peak, var_w, dw_dq=None, q_cov=None, n_rays: int = 64):
    """Centres (k, 2) in window coordinates of ellipses through the edge points, and
    their covariance (k, 2, 2) from the pixel variances ``var_w`` (k, S, S) and, when
    given, the background parameters (``dw_dq`` (k, S, S, p): the signal's derivative
    with respect to them, ``q_cov`` (k, p, p) their covariance)."""
    k, S, _ = w.shape
    start_bad = ~(np.isfinite(cu) & np.isfinite(cv) & np.isfinite(peak))
    cu, cv = np.where(start_bad, 0.5 * S, cu), np.where(start_bad, 0.5 * S, cv)
    r, th, pix, coef = edge_points(w, cu, cv, np.where(start_bad, 1.0, peak), n_rays)
    c, s = np.cos(th)[None], np.sin(th)[None]
    x, y = c * r, s * r
    A = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=2)   # (k, n, 6)
    bad = ~np.isfinite(A).all(axis=(1, 2)) | start_bad
    A[bad] = np.eye(6)[None, :1, :]                                      # any finite stand-in
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)
    a = Vt[:, -1, :]                                                     # (k, 6)
    centre = _centre(a)
    # first-order propagation (module docstring)
    dA = np.stack([2 * x * c, x * s + y * c, 2 * y * s, c + 0 * x, s + 0 * x, 0 * x], axis=2)  # ∂A_j/∂r_j
    e = np.einsum("kna,ka->kn", A, a)                                    # A a, per row
    rhs = dA * e[..., None] + A * np.einsum("kna,ka->kn", dA, a)[..., None]  # (δAᵀA + AᵀδA) a per ray
    M = np.einsum("kna,knb->kab", A, A)
    lam = sv[:, -1] ** 2
    pinv = np.linalg.pinv(M - lam[:, None, None] * np.eye(6), rcond=1e-12)
    da_dr = -np.einsum("kab,knb->kan", pinv, rhs)                         # (k, 6, n)
    h = 1e-7 * np.maximum(np.abs(a), 1e-3)
    jc = np.stack([(_centre(a + np.eye(6)[i] * h[:, i:i + 1]) - _centre(a - np.eye(6)[i] * h[:, i:i + 1]))
                   / (2 * h[:, i:i + 1]) for i in range(6)], axis=2)     # (k, 2, 6)
    Jr = jc @ da_dr                                                      # (k, 2, n): ∂centre/∂r
    Hw = Jr[:, :, :, None] * coef[:, None, :, :]                          # (k, 2, n, 8)
    cell = (np.arange(k)[:, None, None] * S * S + pix).ravel()
    H = np.stack([np.bincount(cell, Hw[:, i].ravel(), k * S * S).reshape(k, S * S) for i in range(2)], 1)
    cov = np.einsum("kap,kbp,kp->kab", H, H, var_w.reshape(k, -1))
    if dw_dq is not None:
        g = np.einsum("kap,kpq->kaq", H, dw_dq.reshape(k, S * S, -1))
        cov = cov + g @ q_cov @ np.swapaxes(g, 1, 2)
    out = np.stack([cu, cv], 1) + centre
    out[bad] = np.nan
    cov[bad] = np.nan
    return out, cov
