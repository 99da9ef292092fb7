"""Predicted precision against achieved accuracy: the adjusted network compared with the
truth it was rendered from (issue 6, docs/study.md).

Object points. A free network is aligned to the truth by the least-squares similarity
transformation over its datum points (Umeyama 1991, ``adjust.datum.helmert_fit``). The
error left after that fit is the S-transform of the error onto inner constraints over
the same points (Marshall 1989 §8.2: ``e' = S e``, ``Q' = S Q Sᵀ``), so the cofactors of
the solution, whose free datum is those inner constraints, are the right ones; they are
carried through the same similarity (Σ' = s² R Σ Rᵀ). An absolute datum is compared
directly.

Per point: the error vector and its normalised squared error NEES = eᵀ Σ⁻¹ e (expected
3; χ²(3) under the linear Gaussian model), and whether it lies in its 95 % ellipsoid.
Per study: RMSE against the RMS predicted sigma per coordinate, the mean NEES with its
95 % interval and the 95 % coverage with its binomial interval. The points' errors are
correlated, so the interval of the mean NEES is not χ²(3n)/n: the mean is the quadratic
form (1/n) eᵀ D e with D = blockdiag(Σᵢ⁻¹) and e ~ N(0, Σ), a weighted sum of χ²(1)
variables with weights λ = eig(D^½ Σ D^½); it is matched by a scaled χ² with the same mean
and variance (Satterthwaite 1946; ν = (Σλ)² / Σλ², scale Σλ² / Σλ). The joint statistic
eᵀ Σ⁺ e ~ χ²(3n − d) (d the datum defect removed by the alignment) is reported besides.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from adjust.datum import helmert_fit

JOINT_MAX_POINTS = 1500  # the joint statistics need the dense (3n, 3n) covariance


@dataclass
class PointComparison:
    errors: np.ndarray      # (n, 3) aligned estimate minus truth, object units
    cov: np.ndarray         # (n, 3, 3) predicted covariance, object units², in the truth frame
    nees: np.ndarray        # (n,)
    inside_95: np.ndarray   # (n,) bool
    summary: dict


def align_to_truth(xyz: np.ndarray, cov: np.ndarray, truth: np.ndarray, free: bool,
                   datum_points: np.ndarray | None = None):
    """Aligned points and covariances: the similarity fit over the datum points for a
    free network (scale included when ``free == 7``-parameter), identity otherwise."""
    if not free:
        return xyz.copy(), cov.copy(), (1.0, np.eye(3), np.zeros(3))
    sel = np.arange(len(xyz)) if datum_points is None else np.asarray(datum_points)
    s, R, t = helmert_fit(xyz[sel], truth[sel], scale=True)
    out = s * xyz @ R.T + t
    return out, s * s * (R @ cov @ R.T), (s, R, t)


def mean_nees_interval(joint_cov: np.ndarray, blocks: np.ndarray, level: float = 0.95,
                       redundancy: int | None = None):
    """Interval of the mean per-point NEES when the errors are N(0, joint_cov):
    Satterthwaite's scaled χ² for (1/n) eᵀ D e (module docstring). Returns (lo, hi, ν).

    With ``redundancy`` r the covariance is a posteriori, σ0² Q, and σ0² ~ χ²(r)/r is
    independent of the estimates (least squares: residuals and estimates are
    uncorrelated, hence independent under normality), so the mean NEES is
    (scale·ν/n)·F(ν, r) instead of (scale/n)·χ²(ν)."""
    n = len(blocks)
    Dh = np.linalg.cholesky(np.linalg.inv(blocks))  # D = L Lᵀ blockwise
    L = np.zeros((3 * n, 3 * n))
    idx = np.arange(n)
    for a in range(3):
        for b in range(3):
            L[3 * idx + a, 3 * idx + b] = Dh[:, a, b]
    lam = np.linalg.eigvalsh(L.T @ joint_cov @ L)
    lam = np.clip(lam, 0.0, None)
    s1, s2 = lam.sum(), (lam**2).sum()
    nu, scale = s1 * s1 / s2, s2 / s1
    q = np.array([(1 - level) / 2, 1 - (1 - level) / 2])
    if redundancy:
        lo, hi = scale * nu * stats.f.ppf(q, nu, redundancy) / n
    else:
        lo, hi = scale * stats.chi2.ppf(q, nu) / n
    return float(lo), float(hi), float(nu)


def compare_points(xyz: np.ndarray, cov: np.ndarray, truth: np.ndarray, free: bool, mm: float,
                   joint_cov: np.ndarray | None = None, datum_points=None, defect: int = 7,
                   redundancy: int | None = None) -> PointComparison:
    """Errors, NEES and coverage of the adjusted points (object units; ``mm`` converts
    to millimetres for the summary). ``joint_cov``: the (3n, 3n) covariance of all
    points in the solution's frame, for the intervals and the joint test;
    ``redundancy``: given when the covariances are a posteriori (σ0² Q), for the
    intervals (F instead of χ²)."""
    a, C, (s, R, _) = align_to_truth(xyz, cov, truth, free, datum_points)
    e = a - truth
    nees = np.einsum("ka,kab,kb->k", e, np.linalg.inv(C), e)
    inside = nees <= stats.chi2.ppf(0.95, 3)
    n = len(e)
    sig = np.sqrt(np.einsum("kii->ki", C))
    out = {"n_points_compared": n,
           "rmse_mm": dict(zip("xyz", (np.sqrt((e**2).mean(axis=0)) * mm).tolist())),
           "mean_sigma_mm": dict(zip("xyz", (np.sqrt((sig**2).mean(axis=0)) * mm).tolist())),
           "rmse_over_sigma": dict(zip("xyz", (np.sqrt((e**2).mean(axis=0) / (sig**2).mean(axis=0))).tolist())),
           "mean_nees": float(nees.mean()), "coverage_95": float(inside.mean())}
    lo_c, hi_c = stats.binom.ppf([0.025, 0.975], n, 0.95) / n
    out["coverage_interval"] = [float(lo_c), float(hi_c)]
    if joint_cov is not None:
        Rk = np.kron(np.eye(n), s * R)
        J = Rk @ joint_cov @ Rk.T
        lo, hi, nu = mean_nees_interval(J, C, redundancy=redundancy)
        out["mean_nees_interval"] = [lo, hi]
        out["mean_nees_dof"] = nu
        dof = 3 * n - (defect if free else 0)
        w, V = np.linalg.eigh(J)
        keep = w > w.max() * 1e-10
        z = V[:, keep].T @ e.ravel()
        out["joint_nees"] = float((z * z / w[keep]).sum())
        out["joint_dof"] = int(dof)
        q = np.array([0.025, 0.975])
        ji = dof * stats.f.ppf(q, dof, redundancy) if redundancy else stats.chi2.ppf(q, dof)
        out["joint_interval"] = ji.tolist()
    else:  # independent points: an approximation, stated
        out["mean_nees_interval"] = [float(stats.chi2.ppf(0.025, 3 * n) / n), float(stats.chi2.ppf(0.975, 3 * n) / n)]
        out["mean_nees_dof"] = 3 * n
        out["mean_nees_interval_note"] = "points taken as independent (too many for the joint covariance)"
    return PointComparison(e, C, nees, inside, out)


def io_z_scores(estimate: dict, sigma: dict, truth: dict) -> dict:
    """(estimate − truth) / sigma of every free interior parameter."""
    return {k: float((estimate[k] - truth[k]) / sigma[k]) for k in sigma if sigma[k] > 0}


def error_budget(measured: np.ndarray, cov_px: np.ndarray, ellipse: np.ndarray, projected: np.ndarray,
                 residual: np.ndarray) -> dict:
    """The image error budget (px RMS, per coordinate pooled): centring error (measured
    minus the true ellipse centre), eccentricity (ellipse centre minus the projected
    disc centre), adjustment residual (measured minus adjusted projection), against the
    a priori sigmas of the measurements; the errors normalised by their own (2 x 2)
    covariance as sqrt(mean εᵀC⁻¹ε / 2), which is 1 when the sigmas are right."""
    def rms(x):
        x = x[np.isfinite(x).all(axis=1)]
        return float(np.sqrt((x**2).mean())) if len(x) else float("nan")
    W = np.linalg.inv(cov_px)

    def normalised(x):
        q = np.einsum("ka,kab,kb->k", x, W, x)
        return float(np.sqrt(np.nanmean(q) / 2))
    centring = measured - ellipse
    return {"centring_rms_px": rms(centring), "centring_bias_px": np.nanmean(centring, axis=0).tolist(),
            "eccentricity_rms_px": rms(ellipse - projected), "total_rms_px": rms(measured - projected),
            "residual_rms_px": rms(residual), "sigma_rms_px": float(np.sqrt(np.mean(np.einsum("kii->k", cov_px) / 2))),
            "centring_over_sigma": normalised(centring), "total_over_sigma": normalised(measured - projected)}


SIGMA0_TOLERANCE = 0.10


def verdict(points: dict, sigma0: float, redundancy: int, io_z: dict, budget: dict) -> tuple[str, list]:
    """One line: consistent, or which quantity is off and by how much.

    The prediction is the adjustment's a posteriori covariance (σ0² Q, what ``kembla
    adjust`` reports). Checks: the mean NEES in its 95 % interval; the 95 % coverage in
    its binomial 95 % interval; every IO z-score within ±3 (so that ten parameters do
    not raise a false alarm one study in two); and σ0 against the image error actually
    achieved. E[vᵀPv] = r σ² and E[εᵀPε] = n σ² (ε the true errors, measured minus
    projected centre), so a correct model has σ0 ≈ RMS(ε/σ); a ratio more than 10 %
    away says the model leaves residuals the measurement errors do not explain (an
    unmodelled systematic error), or absorbs errors it should not. The a priori
    variance factor test (σ0² against χ²(r)/r) is reported but does not decide: it says
    whether the measurement sigmas were right, not whether the prediction is."""
    checks = []
    lo, hi = points["mean_nees_interval"]
    m = points["mean_nees"]
    checks.append({"name": "mean NEES", "value": m, "expected": [lo, hi], "ok": lo <= m <= hi, "decides": True,
                   "text": f"mean NEES {m:.2f} outside [{lo:.2f}, {hi:.2f}]: achieved point errors are "
                           f"{np.sqrt(m / 3):.2f}x the predicted sigmas"})
    c = points["coverage_95"]
    c_lo, c_hi = points["coverage_interval"]
    checks.append({"name": "coverage", "value": c, "expected": [c_lo, c_hi], "ok": c_lo <= c <= c_hi,
                   "decides": True,
                   "text": f"95 % ellipsoids hold {100 * c:.1f} % of the points (expected {100 * c_lo:.1f}-"
                           f"{100 * c_hi:.1f} %)"})
    ach = budget["total_over_sigma"]
    ratio = sigma0 / ach
    checks.append({"name": "sigma0 / achieved", "value": ratio, "expected": [1 - SIGMA0_TOLERANCE, 1 + SIGMA0_TOLERANCE],
                   "ok": abs(ratio - 1) <= SIGMA0_TOLERANCE, "decides": True,
                   "text": f"sigma0 {sigma0:.3f} against achieved image errors of {ach:.3f} sigma: the residuals are "
                           f"{ratio:.2f}x what the measurement errors explain"
                           + (" (an unmodelled systematic error)" if ratio > 1 else "")})
    for k, z in io_z.items():
        checks.append({"name": f"IO {k}", "value": z, "expected": [-3.0, 3.0], "ok": abs(z) < 3.0, "decides": True,
                       "text": f"{k} is {z:+.1f} sigma from its true value"})
    q = np.sqrt(stats.chi2.ppf([0.025, 0.975], redundancy) / redundancy)
    checks.append({"name": "a priori variance factor", "value": sigma0, "expected": q.tolist(),
                   "ok": bool(q[0] <= sigma0 <= q[1]), "decides": False,
                   "text": f"sigma0 {sigma0:.3f}: the measurement sigmas are {sigma0:.2f}x too "
                           + ("small" if sigma0 > 1 else "large")})
    for c in checks:
        c["ok"] = bool(c["ok"])
        c["value"] = float(c["value"])
    bad = [c for c in checks if c["decides"] and not c["ok"]]
    if not bad:
        return "predicted precision is consistent with achieved accuracy", checks
    return "inconsistent: " + "; ".join(c["text"] for c in bad), checks
