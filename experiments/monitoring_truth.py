"""A monitoring study's localisation against the deformation its epoch 2 was rendered
with, and the outcome the design predicts for it (docs/deformation.md, "A rendered
monitoring study").

Against truth (:func:`localisation_against_truth`): the targets that truly moved and
were found, those missed, the stable targets flagged, and for each moved target its
estimated displacement d̂ (epoch 2 − epoch 1, relative to the stable points:
``adjust.congruency.PointMovement``) against the true u, inside its ellipsoid when

    (d̂ − u)ᵀ C⁻¹ (d̂ − u) ≤ χ²₃(0.95),

C the displacement's covariance σ̂0² Q̄_jj, u in the localisation's datum
(:func:`truth_in_datum`: u itself when no point of the stable set moved). The moved
targets judged are those the design expects to be found (single-point power at least
``EXPECTED_POWER``); a smooth model's small tails are reported apart.

Predicted (:func:`expected_outcome`), from the design's Q_dd = 2 Q_X (Marshall 1989
eq. 6.31): the global test's non-centrality λ = uᵀ Q_dd⁺ u (k² λ0 at k × d_min), and per
moved point j, conditional on the stable set S in its datum,

    λ_j = u_jᵀ Q̄_jj⁻¹ u_j,   Q̄_jj = Q_jj − Q_jS Q_SS⁺ Q_Sj,

the non-centrality of its single-point test, F(3, f) (χ²(3) a priori) at α/m on the m =
|S| + 1 points left when it is the last moved point (``adjust.congruency.localise``: the
Bonferroni level of its point test). Its power is the chance it is found even after the
global test of that set accepts. A stable point is flagged with probability at most 2α
(the global and the single-point test), and each moved point lies inside its 95 %
ellipsoid with probability 0.95, so the expected rate of a run in which every check holds
is about Π_j power_j × (1 − 2α) × 0.95^m.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from kembla.adjust.congruency import coordinate_rows, pseudo_inverse
from kembla.adjust.s_transform import s_transform

CONFIDENCE = 0.95   # the displacement ellipsoids
EXPECTED_POWER = 0.5   # a moved target the design finds at least this often is one the localisation must find


def moved_ids(ids, displacement: np.ndarray) -> list[str]:
    """The ids whose displacement (n, 3) is not zero."""
    return [str(i) for i, u in zip(ids, np.asarray(displacement, float)) if np.any(u != 0.0)]


def ellipsoid_quadratics(errors: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """(m,) eᵀ C⁻¹ e of errors (m, 3) with covariances (m, 3, 3)."""
    if not len(errors):
        return np.zeros(0)
    return np.einsum("ja,jab,jb->j", errors, np.linalg.inv(covariances), errors)


def _movement_rows(loc, ids: list, truth: dict, mm: float) -> list[dict]:
    """One row per point ``ids`` that the localisation left outside the stable set:
    estimate, truth, error, its quadratic against the ellipsoid, its own test."""
    pm = [loc.points[p] for p in ids]
    est = np.array([m.displacement for m in pm]).reshape(-1, 3)
    true = np.array([truth.get(p, np.zeros(3)) for p in ids], float).reshape(-1, 3)
    cov = np.array([m.covariance for m in pm]).reshape(-1, 3, 3)
    q = ellipsoid_quadratics(est - true, cov)
    limit = stats.chi2.ppf(CONFIDENCE, 3)
    return [{"id": p, "true_mm": (true[k] * mm).tolist(), "estimated_mm": (est[k] * mm).tolist(),
             "error_mm": ((est[k] - true[k]) * mm).tolist(),
             "sigma_mm": (np.sqrt(np.diag(cov[k])) * mm).tolist(), "quadratic": float(q[k]),
             "within_95": bool(q[k] <= limit), "T": m.T, "critical": m.critical, "p": m.p,
             "significant": m.significant} for k, (p, m) in enumerate(zip(ids, pm))]


def truth_in_datum(truth: dict, stable_test, e1, scale: bool) -> dict:
    """The true displacements (id -> (3,), object frame) as the localisation estimates
    them: S-transformed onto its stable points and, for the others, conditional on them
    (d̄_j = u_j − Q_jS Q_SS⁺ u_S, ``adjust.congruency.PointMovement``), Q_dd in that
    datum from ``stable_test`` (the congruency test with the stable points as datum).
    Where the stable set holds no moved point this is u itself; where it holds points
    that moved a little (a smooth model's tails) it is what an unbiased estimate has."""
    ids = list(stable_test.point_ids)
    where = {p: i for i, p in enumerate(e1.point_ids)}
    xyz = e1.xyz[[where[p] for p in ids]]
    u = np.array([truth.get(p, np.zeros(3)) for p in ids], float)
    datum = np.isin(ids, list(stable_test.datum_ids))
    u_s = s_transform(u.reshape(-1), None, xyz, datum, scale)[0].reshape(-1, 3)
    Q = stable_test.Q_dd
    rs, rm = coordinate_rows(np.flatnonzero(datum)), coordinate_rows(np.flatnonzero(~datum))
    out = dict(truth)
    out.update({p: u_s[k] for k, p in enumerate(ids)})
    if len(rm):
        cond = u_s.reshape(-1)[rm] - Q[np.ix_(rm, rs)] @ pseudo_inverse(Q[np.ix_(rs, rs)])[0] @ u_s.reshape(-1)[rs]
        out.update({p: c for p, c in zip([q for q, d in zip(ids, datum) if not d], cond.reshape(-1, 3))})
    return out


def expected_found(expected: dict) -> set:
    """The moved targets the design expects the localisation to find (:func:`expected_outcome`)."""
    return {p["id"] for p in expected.get("points", []) if p["expected"]}


def localisation_against_truth(loc, truth: dict, mm: float, expected: set | None = None,
                               truth_object: dict | None = None) -> dict:
    """The localisation ``loc`` (``adjust.congruency.Localisation``) against the true
    displacements ``truth`` (id -> (3,) object units, in the localisation's datum:
    :func:`truth_in_datum`; ids absent did not move); ``truth_object`` the same in the
    object frame (default ``truth``), which says which targets moved. ``expected``: the
    moved targets the design expects to be found (default: all); the others (a smooth
    model's tails) count neither as missed nor, when found, as false flags. An expected
    target that is not adjusted in both epochs is missed. Figures in mm (``mm`` per
    object unit)."""
    truth_object = truth if truth_object is None else truth_object
    common = set(loc.stable) | set(loc.moved) | set(loc.object_points)
    true_moved = [p for p, u in truth_object.items() if np.any(np.asarray(u) != 0.0)]
    judged = [p for p in true_moved if expected is None or p in expected]
    flagged = set(loc.moved)
    found = [p for p in judged if p in flagged and p in common]
    rows = _movement_rows(loc, found, truth, mm)
    false = [p for p in loc.moved if p not in set(true_moved)]
    out = {"moved": judged, "slightly_moved": [p for p in true_moved if p not in set(judged)],
           "not_adjusted": [p for p in judged if p not in common], "found": found,
           "missed": [p for p in judged if p not in flagged], "false_flags": false,
           "points": rows, "false_flag_points": _movement_rows(loc, false, truth, mm),
           "chi2_95": float(stats.chi2.ppf(CONFIDENCE, 3))}
    out["all_found"] = not out["missed"]
    out["no_false_flag"] = not false
    out["all_within_95"] = all(r["within_95"] for r in rows) and out["all_found"]
    out["holds"] = out["all_found"] and out["no_false_flag"] and out["all_within_95"]
    return out


def _power(lam: float, h: int, f: float, level: float) -> float:
    """Power of a test of h degrees of freedom at ``level``, non-centrality λ: F(h, f),
    or χ²(h) for f = inf. At λ = 0 the central distribution (scipy 1.17's ``ncf.sf``
    returns −0.99 for a non-centrality of exactly 0)."""
    if np.isinf(f):
        x = stats.chi2.ppf(1.0 - level, h)
        return float(stats.ncx2.sf(x, h, lam) if lam > 0 else stats.chi2.sf(x, h))
    x = stats.f.ppf(1.0 - level, h, f)
    return float(stats.ncf.sf(x, h, f, lam) if lam > 0 else stats.f.sf(x, h, f))


def conditional_noncentralities(u: np.ndarray, Q_dd: np.ndarray, xyz: np.ndarray, stable: np.ndarray,
                                scale: bool) -> np.ndarray:
    """(m,) λ_j = u_jᵀ Q̄_jj⁻¹ u_j of every point outside ``stable`` (module docstring):
    Q_dd S-transformed onto the stable points, each moved point conditional on them."""
    _, Qs = s_transform(np.zeros(Q_dd.shape[0]), Q_dd, xyz, stable, scale)
    rs, rm = coordinate_rows(np.flatnonzero(stable)), coordinate_rows(np.flatnonzero(~stable))
    A = Qs[np.ix_(rm, rs)] @ pseudo_inverse(Qs[np.ix_(rs, rs)])[0]
    Qbar = Qs[np.ix_(rm, rm)] - A @ Qs[np.ix_(rs, rm)]
    m = int((~stable).sum())
    ar = np.arange(m)
    blocks = Qbar.reshape(m, 3, m, 3)[ar, :, ar, :]
    um = np.asarray(u, float)[~stable]
    return ellipsoid_quadratics(um, blocks)


def expected_outcome(ids, xyz: np.ndarray, Q_dd: np.ndarray, u: np.ndarray, alpha: float, f: float,
                     scale: bool) -> dict:
    """The outcome the design predicts for the displacements ``u`` (n, 3) of its
    adjusted points ``ids`` at ``xyz``, with cofactors of the differences ``Q_dd``
    (3n, 3n, σ0 = 1), the tests at ``alpha`` with f degrees of freedom of the pooled
    variance (inf: a priori) (module docstring)."""
    u = np.asarray(u, float)
    stable = ~np.any(u != 0.0, axis=1)
    Q_plus, h = pseudo_inverse(s_transform(np.zeros(len(Q_dd)), Q_dd, xyz, np.ones(len(xyz), bool), scale)[1])
    u_inner = s_transform(u.reshape(-1), None, xyz, np.ones(len(xyz), bool), scale)[0]
    lam = float(u_inner @ Q_plus @ u_inner)
    out = {"lambda_global": lam, "h": int(h), "f": None if np.isinf(f) else float(f),
           "power_global": _power(lam, h, f, alpha), "false_flag_at_most": min(1.0, 2.0 * alpha),
           "within_95_all": CONFIDENCE ** int((~stable).sum()), "points": []}
    if stable.all():
        out["all_found"] = 1.0
        out["holds"] = 1.0 - out["false_flag_at_most"]
        return out
    lam_j = conditional_noncentralities(u, Q_dd, xyz, stable, scale)
    level = alpha / (int(stable.sum()) + 1)
    powers = [_power(float(x), 3, f, level) for x in lam_j]
    out["points"] = [{"id": str(p), "lambda": float(x), "power": pw, "expected": bool(pw >= EXPECTED_POWER)}
                     for p, x, pw in zip(np.asarray(ids, object)[~stable], lam_j, powers)]
    judged = [pw for pw in powers if pw >= EXPECTED_POWER]
    out["all_found"] = float(np.prod(judged))
    out["within_95_all"] = CONFIDENCE ** len(judged)
    out["holds"] = out["all_found"] * (1.0 - out["false_flag_at_most"]) * out["within_95_all"]
    return out
