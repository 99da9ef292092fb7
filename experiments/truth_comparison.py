"""Predicted precision against achieved accuracy: the adjusted network compared with the
truth it was rendered from (docs/study.md).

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

from kembla.adjust.datum import helmert_fit

JOINT_MAX_POINTS = 1500  # the joint statistics need the dense (3n, 3n) covariance


@dataclass
class PointComparison:
    errors: np.ndarray      # (n, 3) aligned estimate minus truth, object units
    cov: np.ndarray         # (n, 3, 3) predicted covariance, object units², in the truth frame
    nees: np.ndarray        # (n,)
    inside_95: np.ndarray   # (n,) bool
    summary: dict
    similarity: tuple = (1.0, np.eye(3), np.zeros(3))   # (s, R, t): aligned = s R x + t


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


COVERAGE_DRAW_FLOPS = 2e9   # the simulated coverage interval's budget


def coverage_interval(w: np.ndarray, V: np.ndarray, blocks: np.ndarray, redundancy: int | None,
                      rng: np.random.Generator, level: float = 0.95) -> list:
    """Interval of the 95 % coverage when the errors are N(0, J), J = V diag(w) Vᵀ: the
    points' errors are correlated, so the count inside their ellipsoids is not
    binomial. Returns the interval and the share's standard deviation. Simulated: e = V √w z, each point's NEES with its block of ``blocks``
    (divided by an independent σ0²/σ² ~ χ²(r)/r when the covariance is a posteriori),
    the share inside the χ²(3) 95 % point per draw, and that share's quantiles. Draws:
    as many as ``COVERAGE_DRAW_FLOPS`` allow, at least 200 and at most 2000."""
    n = len(blocks)
    draws = int(np.clip(COVERAGE_DRAW_FLOPS / max(len(w), 1) ** 2, 200, 2000))
    e = (V * np.sqrt(np.clip(w, 0, None))) @ rng.standard_normal((len(w), draws))   # (3n, draws)
    e = e.T.reshape(draws, n, 3)
    nees = np.einsum("dka,kab,dkb->dk", e, np.linalg.inv(blocks), e)
    if redundancy:
        nees = nees / (rng.chisquare(redundancy, draws) / redundancy)[:, None]
    share = (nees <= stats.chi2.ppf(0.95, 3)).mean(axis=1)
    return np.quantile(share, [(1 - level) / 2, 1 - (1 - level) / 2]).tolist(), float(share.std(ddof=1))


def compare_points(xyz: np.ndarray, cov: np.ndarray, truth: np.ndarray, free: bool, mm: float,
                   joint_cov: np.ndarray | None = None, datum_points=None, defect: int = 7,
                   redundancy: int | None = None, rng: np.random.Generator | None = None) -> PointComparison:
    """Errors, NEES and coverage of the adjusted points (object units; ``mm`` converts
    to millimetres for the summary). ``joint_cov``: the (3n, 3n) covariance of all
    points in the solution's frame, for the intervals and the joint test;
    ``redundancy``: given when the covariances are a posteriori (σ0² Q), for the
    intervals (F instead of χ²); ``rng``: for the simulated coverage interval."""
    a, C, (s, R, t) = align_to_truth(xyz, cov, truth, free, datum_points)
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
        out["coverage_interval"], out["coverage_sd"] = coverage_interval(w, V, C, redundancy,
                                                                          rng or np.random.default_rng(0))
        out["coverage_interval_note"] = "simulated from the joint covariance"
    else:  # independent points: an approximation, stated
        out["mean_nees_interval"] = [float(stats.chi2.ppf(0.025, 3 * n) / n), float(stats.chi2.ppf(0.975, 3 * n) / n)]
        out["mean_nees_dof"] = 3 * n
        out["mean_nees_interval_note"] = "points taken as independent (too many for the joint covariance)"
        out["coverage_interval_note"] = "binomial: points taken as independent"
    return PointComparison(e, C, nees, inside, out, (s, R, t))


def exterior_errors(R_est, X0_est, R_true, X0_true, similarity, mm: float) -> dict:
    """Exterior orientation against the truth, after the points' alignment (s, Rs, t):
    projection-centre error (mm, per axis) and the attitude error as the rotation vector
    of R_true · R_alignedᵀ (mrad), with R_aligned = R_est Rsᵀ and X0_aligned = s Rs X0 + t."""
    from kembla.adjust.rotation import vector_from_rotation
    s, Rs, t = similarity
    X0a = s * X0_est @ Rs.T + t
    Ra = R_est @ Rs.T
    att = np.array([vector_from_rotation(Rt @ Rq.T) for Rt, Rq in zip(R_true, Ra)])
    return {"position_error_mm": (X0a - X0_true) * mm, "attitude_error_mrad": 1e3 * att,
            "R_aligned": Ra, "X0_aligned": X0a}


def io_z_scores(estimate: dict, sigma: dict, truth: dict) -> dict:
    """(estimate − truth) / sigma of every free interior parameter."""
    return {k: float((estimate[k] - truth[k]) / sigma[k]) for k in sigma if sigma[k] > 0}


def error_budget(measured: np.ndarray, cov_px: np.ndarray, truth_centre: np.ndarray, projected: np.ndarray,
                 residual: np.ndarray, correction: np.ndarray | None = None, obs_image: np.ndarray | None = None,
                 image_ids=None) -> dict:
    """The image error budget (px RMS, per coordinate pooled), like compared with like:

    * centring: the raw centre (``measured`` + the ``correction`` the measurement
      subtracted) minus ``truth_centre``, the true centre of what the estimator measures
      (the area centroid of the distorted image for centroids, the centre of the
      ellipse through its rim for edge and template fits);
    * eccentricity: that true centre minus the projected disc centre;
    * correction error: the correction applied minus the true eccentricity (the
      eccentricity itself, negated, when none is applied);
    * total: the measured centre minus the projected centre, i.e. centring minus the
      correction error;
    * the adjustment residual and the a priori sigmas of the measurements.

    Errors are also normalised by each measurement's own (2 x 2) covariance, as
    sqrt(mean εᵀC⁻¹ε / 2), which is 1 when the sigmas are right. Per image, the mean
    centring error (its bias)."""
    def rms(x):
        x = x[np.isfinite(x).all(axis=1)]
        return float(np.sqrt((x**2).mean())) if len(x) else float("nan")
    W = np.linalg.inv(cov_px)

    def normalised(x):
        q = np.einsum("ka,kab,kb->k", x, W, x)
        return float(np.sqrt(np.nanmean(q) / 2))
    correction = np.zeros_like(measured) if correction is None else correction
    centring = measured + correction - truth_centre
    ecc = truth_centre - projected
    out = {"centring_rms_px": rms(centring), "centring_bias_px": np.nanmean(centring, axis=0).tolist(),
           "eccentricity_rms_px": rms(ecc), "correction_error_rms_px": rms(correction - ecc),
           "total_rms_px": rms(measured - projected), "residual_rms_px": rms(residual),
           "sigma_rms_px": float(np.sqrt(np.mean(np.einsum("kii->k", cov_px) / 2))),
           "centring_over_sigma": normalised(centring), "total_over_sigma": normalised(measured - projected)}
    if obs_image is not None:
        ok = np.isfinite(centring).all(axis=1)
        n = np.bincount(obs_image[ok], minlength=len(image_ids)).astype(float)
        bias = np.stack([np.bincount(obs_image[ok], centring[ok, a], len(image_ids)) for a in range(2)], 1)
        bias /= np.maximum(n, 1)[:, None]
        out["centring_bias_per_image_px"] = {str(i): bias[k].tolist() for k, i in enumerate(image_ids) if n[k]}
        out["largest_image_centring_bias_px"] = float(np.abs(bias[n > 0]).max()) if (n > 0).any() else float("nan")
    return out


def nominal_false_alarm_rate(checks: list) -> float:
    """The chance that the verdict calls a correct prediction inconsistent, were its
    deciding checks independent (the mean NEES and the coverage are not, so this is an
    upper bound); σ0 / achieved is a tolerance, not a test, and counts nothing."""
    return float(1 - np.prod([1 - c["level"] for c in checks if c["decides"] and c.get("level")]))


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
                   "level": 0.05,
                   "text": f"mean NEES {m:.2f} outside [{lo:.2f}, {hi:.2f}]: achieved point errors are "
                           f"{np.sqrt(m / 3):.2f}x the predicted sigmas"})
    c = points["coverage_95"]
    c_lo, c_hi = points["coverage_interval"]
    checks.append({"name": "coverage", "value": c, "expected": [c_lo, c_hi], "ok": c_lo <= c <= c_hi,
                   "decides": True, "level": 0.05,
                   "text": f"95 % ellipsoids hold {100 * c:.1f} % of the points (expected {100 * c_lo:.1f}-"
                           f"{100 * c_hi:.1f} %)"})
    ach = budget["total_over_sigma"]
    ratio = sigma0 / ach
    checks.append({"name": "sigma0 / achieved", "value": ratio, "expected": [1 - SIGMA0_TOLERANCE, 1 + SIGMA0_TOLERANCE],
                   "ok": abs(ratio - 1) <= SIGMA0_TOLERANCE, "decides": True, "level": None,
                   "text": f"sigma0 {sigma0:.3f} against achieved image errors of {ach:.3f} sigma: the residuals are "
                           f"{ratio:.2f}x what the measurement errors explain"
                           + (" (an unmodelled systematic error)" if ratio > 1 else "")})
    for k, z in io_z.items():
        checks.append({"name": f"IO {k}", "value": z, "expected": [-3.0, 3.0], "ok": abs(z) < 3.0, "decides": True,
                       "level": float(2 * stats.norm.sf(3.0)),
                       "text": f"{k} is {z:+.1f} sigma from its true value"})
    q = np.sqrt(stats.chi2.ppf([0.025, 0.975], redundancy) / redundancy)
    checks.append({"name": "a priori measurement sigmas (sigma0² against χ²(r)/r)", "value": sigma0,
                   "expected": q.tolist(), "ok": bool(q[0] <= sigma0 <= q[1]), "decides": False, "level": 0.05,
                   "text": f"sigma0 {sigma0:.3f}: the measurement sigmas are {sigma0:.2f}x too "
                           + ("small" if sigma0 > 1 else "large")})
    for c in checks:
        c["ok"] = bool(c["ok"])
        c["value"] = float(c["value"])
    bad = [c for c in checks if c["decides"] and not c["ok"]]
    if not bad:
        return "predicted precision is consistent with achieved accuracy", checks
    return "inconsistent: " + "; ".join(c["text"] for c in bad), checks
