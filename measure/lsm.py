"""Least-squares template matching of elliptical targets (all windows at once).

Each window is modelled as I(u, v) = b + a · Φ(d / s): a uniform ellipse (centre u0, v0,
shape matrix M, ρ² = pᵀ M p, which has no singular orientation for circles) on a flat
background, its edge blurred by pixel integration and optics together (Φ the normal CDF,
s the edge width: a Gaussian stand-in for the box-integrated rim), d the signed distance
to the rim along the ray from the centre, d = |p| (1/ρ − 1). The eight parameters are found by Levenberg–Marquardt with a
numerical Jacobian, weighted by the pixel variances; the centre's sigma is from
(JᵀWJ)⁻¹, so it is the propagated noise of an efficient estimator (it attains the
Cramér–Rao bound when the model fits).
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr


def _model(P, U, V):
    """Parameters per window: u0, v0, m11, m12, m22 (ρ² = pᵀ M p), a, b, s."""
    u0, v0, m11, m12, m22, a, b, s = (P[:, i, None, None] for i in range(8))
    x, y = U - u0, V - v0
    rho = np.sqrt(np.maximum(m11 * x * x + 2 * m12 * x * y + m22 * y * y, 1e-12))
    d = np.sqrt(x * x + y * y) * (1.0 / rho - 1.0)
    return b + a * ndtr(d / np.sqrt(s * s + 0.05**2))  # edge width kept above 0.05 px, smoothly


def fit(w: np.ndarray, start_uv: np.ndarray, radius: np.ndarray, var: np.ndarray, iterations: int = 100):
    """Fit every window of the stack ``w`` (k, S, S) (window coordinates, pixel centres
    at +0.5) by Levenberg–Marquardt. Returns centres (k, 2), their sigma (k,) and the
    parameters (k, 8)."""
    k, S, _ = w.shape
    grid = np.arange(S) + 0.5
    U, V = grid[None, None, :], grid[None, :, None]
    border = np.concatenate([w[:, 0], w[:, -1]], axis=1)
    b0 = np.median(border, axis=1)
    a0 = np.percentile(w.reshape(k, -1), 99, axis=1) - b0
    r2 = 1.0 / radius**2
    P = np.stack([start_uv[:, 0], start_uv[:, 1], r2, np.zeros(k), r2, a0, b0, np.full(k, 0.45)], axis=1)
    Wt = 1.0 / var.reshape(k, -1)
    obs = w.reshape(k, -1)
    lam = np.full(k, 1e-3)

    def cost(P):
        return ((obs - _model(P, U, V).reshape(k, -1)) ** 2 * Wt).sum(axis=1)

    c0 = cost(P)
    N = np.tile(np.eye(8), (k, 1, 1))
    for _ in range(iterations):
        f0 = _model(P, U, V).reshape(k, -1)
        r = obs - f0
        J = np.empty((k, S * S, 8))
        for q in range(8):  # a loop over the eight parameters (numerical derivatives)
            h = 1e-6 * np.maximum(np.abs(P[:, q]), 1e-3 if q in (2, 3, 4) else 1.0)
            Pq = P.copy()
            Pq[:, q] += h
            J[:, :, q] = (_model(Pq, U, V).reshape(k, -1) - f0) / h[:, None]
        JW = J * Wt[:, :, None]
        N = np.swapaxes(JW, 1, 2) @ J
        g = (JW * r[:, :, None]).sum(axis=1)
        D = np.einsum("kii->ki", N)
        M = N + (lam[:, None] * D + 1e-12 * D.mean(axis=1, keepdims=True) + 1e-300)[:, :, None] * np.eye(8)
        bad = ~np.isfinite(M).all(axis=(1, 2)) | ~np.isfinite(g).all(axis=1)
        M[bad] = np.eye(8)
        g[bad] = 0.0
        dP = np.linalg.solve(M, g[..., None])[..., 0]
        trial = P + dP
        c1 = cost(trial)
        better = c1 < c0
        P = np.where(better[:, None], trial, P)
        c0 = np.where(better, c1, c0)
        lam = np.where(better, lam / 10, lam * 10)
        if np.all(np.abs(dP[:, :2]) < 1e-9) and np.all(lam < 1e-2):
            break
    D = np.einsum("kii->ki", N)
    ok = np.isfinite(N).all(axis=(1, 2)) & (D > 0).all(axis=1)
    Ns = np.where(ok[:, None, None], N, np.eye(8))
    Q = np.linalg.inv(Ns + (1e-12 * D.mean(axis=1, keepdims=True) * ok[:, None] + 1e-300)[:, :, None] * np.eye(8))
    sigma = np.sqrt(np.maximum(0.5 * (Q[:, 0, 0] + Q[:, 1, 1]), 0.0))
    uv = P[:, :2].copy()
    uv[~ok] = np.nan
    sigma[~ok] = np.nan
    return uv, sigma, P
