"""Precision measures of an adjusted network (Marshall 1989 ch. 6).

All functions take covariances (cofactors already multiplied by the variance factor).
"""

from __future__ import annotations

import numpy as np
from scipy import stats
from scipy.sparse.linalg import LinearOperator, eigsh
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist


def ellipsoids(cov: np.ndarray):
    """Semi-axes (n, 3), largest first, and axis directions (n, 3, 3) (columns) of the
    standard error ellipsoids of 3x3 covariances (Marshall 1989 eq. 6.19-6.20)."""
    w, V = np.linalg.eigh(cov)
    return np.sqrt(np.maximum(w[:, ::-1], 0.0)), V[:, :, ::-1]


def object_diameter(xyz: np.ndarray) -> float:
    """Largest distance between two object points (the D of Marshall eq. 6.26)."""
    pts = xyz
    if len(xyz) > 50:
        try:
            pts = xyz[ConvexHull(xyz).vertices]
        except (QhullError, ValueError):
            pts = xyz
    return float(pdist(pts).max()) if len(pts) > 1 else 0.0


def global_measures(cov_points: np.ndarray, xyz: np.ndarray, free: np.ndarray | None = None,
                    scale_number: float | None = None, sigma_image_mm: float | None = None) -> dict:
    """Marshall's global precision measures over the points (Marshall 1989 §6.1.3).

    ``free``: (n, 3) mask of coordinates that are estimated (fixed ones are left out).
    Returns mean standard errors sigma_c, sigma_xy, sigma_z (eq. 6.24-6.25), their
    ranges (eq. 6.27), proportional precision D / sigma_c (eq. 6.26) and, when scale
    number S and image precision σ are given, the network strength factor
    q = sigma_c / (S σ) (eq. 6.29).
    """
    var = np.einsum("kii->ki", cov_points)
    free = np.ones_like(var, bool) if free is None else free
    sig = np.sqrt(np.maximum(var, 0.0))
    vxy, vz = var[:, :2][free[:, :2]], var[:, 2][free[:, 2]]
    sxy, sz = sig[:, :2][free[:, :2]], sig[:, 2][free[:, 2]]
    allv = np.concatenate([vxy, vz])
    alls = np.concatenate([sxy, sz])
    out = {
        "sigma_c": float(np.sqrt(allv.mean())) if allv.size else float("nan"),
        "sigma_xy": float(np.sqrt(vxy.mean())) if vxy.size else float("nan"),
        "sigma_z": float(np.sqrt(vz.mean())) if vz.size else float("nan"),
        "range_c": float(np.ptp(alls)) if alls.size else float("nan"),
        "range_xy": float(np.ptp(sxy)) if sxy.size else float("nan"),
        "range_z": float(np.ptp(sz)) if sz.size else float("nan"),
    }
    D = object_diameter(xyz)
    out["diameter"] = D
    out["proportional_precision"] = D / out["sigma_c"] if out["sigma_c"] > 0 else float("inf")
    if scale_number and sigma_image_mm:
        out["q"] = out["sigma_c"] / (scale_number * sigma_image_mm)
    return out


def lambda_max(cofactors, variance_factor: float) -> float:
    """Largest eigenvalue of the joint covariance of all object points (Marshall
    §6.1.3), by Lanczos iteration on the blockwise cofactors (the matrix is never formed)."""
    E, M, Q11 = cofactors.E, cofactors.M, cofactors.Q11
    n = E.shape[0]
    G = cofactors.Gp if cofactors.G1 is not None else None

    def matvec(x):
        x = x.reshape(n, 3)
        y = np.einsum("kap,p->ka", E, Q11 @ np.einsum("kap,ka->p", E, x))
        y += np.einsum("kab,kb->ka", M, x)
        if G is not None:
            U, V = cofactors.U, cofactors.V
            Gx = np.einsum("kag,ka->g", G, x)
            Ux = np.einsum("kgb,kb->g", U, x)
            y -= np.einsum("kag,g->ka", G, Ux) + np.einsum("kgb,g->kb", U, Gx)
            y += np.einsum("kag,g->ka", G, V @ Gx)
        return y.ravel()

    s2 = float(np.linalg.det(cofactors.F)) ** (2.0 / 3.0)
    if 3 * n <= 300:  # small: the dense matrix is cheap and ARPACK is not needed
        return float(np.linalg.eigvalsh(cofactors.joint(np.arange(n))).max() * variance_factor)
    op = LinearOperator((3 * n, 3 * n), matvec=matvec, dtype=float)
    w = eigsh(op, k=1, which="LA", return_eigenvectors=False, tol=1e-8, maxiter=5000)
    # the output frame scales (never rotates away) eigenvalues by s²
    return float(w[0] * variance_factor * s2)


def distance_sigma(cov6: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> float:
    """Standard error of the distance between two points from their joint 6x6
    covariance (Marshall 1989 eq. 6.22): σ_d² = G Σ Gᵀ, G = (-l, -m, -n, l, m, n)."""
    u = (xb - xa) / np.linalg.norm(xb - xa)
    g = np.concatenate([-u, u])
    return float(np.sqrt(g @ cov6 @ g))


def variance_factor_test(cost: float, redundancy: int, alpha: float = 0.05) -> dict:
    """Global test of the variance factor: v'Pv ~ χ²(r) under the a priori model."""
    lo, hi = stats.chi2.ppf([alpha / 2, 1 - alpha / 2], redundancy)
    return {"statistic": cost, "redundancy": redundancy, "alpha": alpha,
            "interval": [float(lo), float(hi)], "passed": bool(lo <= cost <= hi),
            "sigma0_interval": [float(np.sqrt(lo / redundancy)), float(np.sqrt(hi / redundancy))]}


def parameter_significance(estimate: np.ndarray, sigma: np.ndarray, redundancy: int,
                           alpha: float = 0.05):
    """Student t test of each additional parameter against zero: t = x / σ_x; returns
    t values, two-sided p-values and whether each is significant at alpha."""
    t = estimate / sigma
    p = 2 * stats.t.sf(np.abs(t), redundancy)
    return t, p, p < alpha
