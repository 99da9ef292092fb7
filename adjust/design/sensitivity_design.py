"""Sensitivity in network design (Marshall 1989 §6.4): the minimum detectable deformation
of each deformation model of a design file, from the design's predicted point cofactors.

Two identical epochs give Q_dd = Q_X1 + Q_X2 = 2 Q_X (eq. 6.31); for each model g the
minimum scale a_min = σ0 √(λ0 / gᵀ Q_dd⁺ g) (eq. 6.33) and d_min = a_min g come from
``adjust.sensitivity`` (S-transformed onto the datum of all adjusted points, λ0 the
non-centrality of the global congruency test at the chosen α and β). Each moved point's
movement is compared with its worst direction, the principal component of its cofactor
block: Marshall asks critical movements to be orthogonal to it. The blocks are those of
Q_X S-transformed onto the same datum as a_min's, so the worst directions, like a_min,
do not depend on the design's datum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import size_limits
from ..deformation_models import deformation_model, moved
from ..errors import InputError
from ..s_transform import s_matrix_parts
from ..units import mm_per_unit

ALPHA_RANGE = (1e-10, 0.5)   # [sensitivity] alpha: the test's size
BETA_MIN = 1e-6             # [sensitivity] beta: from this up to 1 - alpha (power above the size)
NEAR_WORST_DEG = 30.0   # a movement this close to a point's worst direction is flagged
DENSE_COPIES = 6        # (3n, 3n) matrices alive at once: Q, Q_dd, its S-transform, eigenvectors, pseudo-inverse


@dataclass(frozen=True)
class SensitivityOptions:
    """``[sensitivity]``: the test's risks, its variance (pooled: F test with f = 2 x the
    design's redundancy; a_priori: χ² test) and whether the S-transform's datum holds scale."""

    alpha: float = 0.05
    beta: float = 0.20
    variance: str = "pooled"
    scale: bool = True


def design_deformations(ctx, doc, targets, has_scale_bars: bool, has_control: bool):
    """The models of ``[[deformation]]`` (adjust.deformation_models) and the options of
    ``[sensitivity]``. Target ids must exist, a model must move some target, and a rigid
    motion of every target (a motion of the datum, which no network detects) is refused.
    A rigid group's rotation centre defaults to the centroid of all its targets."""
    index = {t: k for k, t in enumerate(targets.ids)}
    models = []
    for k, row in enumerate(doc.deformation):
        where = f"[[deformation]] #{k + 1}"
        values = row.as_dict()
        if row.points is not None:
            bad = [p for p in row.points if p not in index]
            if bad:
                ctx.fail(f"{where} field 'points'", f"unknown target '{bad[0]}'")
        if row.kind == "rigid":
            if len(set(row.points)) == len(targets.ids):
                ctx.fail(f"{where} field 'points'", "a rigid motion of every target is a motion of the datum, "
                                                    "which no network detects: name a group")
            if row.centre is None:
                values["centre"] = targets.xyz[[index[p] for p in row.points]].mean(axis=0).tolist()
        model = deformation_model(values)
        if not moved(model.at_points(targets.ids, targets.xyz)).any():
            ctx.fail(where, f"deformation '{row.name}' moves no target (its shape is zero at every one)")
        models.append(model)
    s = doc.sensitivity
    check_risks(ctx, s.alpha, s.beta)
    scale = (not has_scale_bars and not has_control) if s.scale is None else s.scale
    return models, SensitivityOptions(s.alpha, s.beta, s.variance, bool(scale))


def check_risks(ctx, alpha: float, beta: float) -> None:
    """Refuse, in one line, risks the test cannot have: α outside [1e-10, 0.5], or β
    outside [1e-6, 1 − α) (the power 1 − β of a test of size α must exceed α)."""
    low, high = ALPHA_RANGE
    if not low <= alpha <= high:
        ctx.fail("[sensitivity] field 'alpha'", f"{alpha:g} is outside [{low:g}, {high:g}] "
                                                f"(the size of the congruency test)")
    if not BETA_MIN <= beta < 1.0 - alpha:
        ctx.fail("[sensitivity] field 'beta'", f"{beta:g} is outside [{BETA_MIN:g}, 1 - alpha = {1.0 - alpha:g}): "
                                               f"the power 1 - beta must exceed the size alpha")


def datum_blocks(Q: np.ndarray, xyz: np.ndarray, scale: bool) -> np.ndarray:
    """(n, 3, 3) diagonal blocks of S Q Sᵀ, Q (3n, 3n) S-transformed onto the datum of all
    the points ``xyz`` (n, 3), with scale when ``scale`` (Baarda; ``adjust.s_transform``):
    block j = Q_jj − G_j (HQ)_j − ((HQ)_j)ᵀ G_jᵀ + G_j (H Q Hᵀ) G_jᵀ with S = I − G H, from
    products with the k columns of G only, never the dense S Q Sᵀ."""
    n = len(xyz)
    G, H = s_matrix_parts(xyz, np.ones(n, bool), scale)
    HQ = H @ Q
    k = G.shape[1]
    Gj = G.reshape(n, 3, k)
    HQj = HQ.reshape(k, n, 3).transpose(1, 0, 2)             # (n, k, 3)
    ar = np.arange(n)
    Qjj = Q.reshape(n, 3, n, 3)[ar, :, ar, :]
    C = np.einsum("jak,jkb->jab", Gj, HQj)
    out = Qjj - C - C.transpose(0, 2, 1) + np.einsum("jak,kl,jbl->jab", Gj, HQ @ H.T, Gj)
    return 0.5 * (out + out.transpose(0, 2, 1))


def sensitivity_summary(design, net, xyz: np.ndarray, cofactors, redundancy: int) -> dict:
    """The design's sensitivity: per model a_min, d_min, λ0 and h, and per moved point its
    worst direction and the angle of its movement to it (summary.json's ``sensitivity``).
    The worst directions come from one epoch's cofactors in a_min's datum: the blocks of
    S Q_dd Sᵀ / 2 = S Q_X Sᵀ (:func:`datum_blocks`)."""
    from ..sensitivity import principal_directions

    opt = design.sensitivity
    mm = mm_per_unit(design.units)
    n = net.n_points
    size_limits.check_size(DENSE_COPIES * (3.0 * n) ** 2 * 8, f"the sensitivity of {n} points ([[deformation]]: "
                           f"dense {3 * n} x {3 * n} cofactors)", str(design.path))
    Q = cofactors.joint(np.arange(n))
    Q_dd = 2.0 * Q
    f = 2.0 * redundancy if opt.variance == "pooled" else np.inf
    worst_eig, worst_dir = principal_directions(datum_blocks(Q, xyz, opt.scale))
    ids = [str(i) for i in net.point_ids]
    try:
        models = [model_sensitivity(m, ids, xyz, Q_dd, opt, f, worst_eig, worst_dir, mm, design.targets)
                  for m in design.deformations]
    except ValueError as exc:  # λ0 out of reach: extreme risks with a small redundancy f
        if not str(exc).startswith("noncentrality"):
            raise
        raise InputError(f"{design.path}: [sensitivity]: alpha {opt.alpha:g} and beta {opt.beta:g} "
                         f"need a larger redundancy ({exc})") from None
    return {"alpha": opt.alpha, "beta": opt.beta, "variance": opt.variance,
            "test": "F" if np.isfinite(f) else "chi2", "f": float(f) if np.isfinite(f) else None,
            "scale": opt.scale, "near_worst_deg": NEAR_WORST_DEG, "models": models}


def model_sensitivity(model, ids, xyz, Q_dd, opt, f, worst_eig, worst_dir, mm, targets) -> dict:
    """One model's minimum detectable deformation (Marshall 1989 eq. 6.33) and its moved
    points beside their worst directions."""
    from ..sensitivity import angle_to_principal, minimum_detectable_deformation

    g = model.at_points(ids, xyz)
    on = moved(g)
    adjusted = set(ids)
    everywhere = moved(model.at_points(targets.ids, targets.xyz))
    not_adjusted = [t for t, m in zip(targets.ids, everywhere) if m and str(t) not in adjusted]
    out = {"name": model.name, "kind": model.kind, "n_moved": int(on.sum()), "not_adjusted": not_adjusted}
    if not on.any():
        return {**out, "detectable": False, "a_min": None, "lambda0": None, "h": None,
                "d_min_max_mm": None, "d_min_max_point": None, "points": [],
                "note": "no adjusted target moves: the network cannot see this deformation"}
    reason = None
    try:
        md = minimum_detectable_deformation(g, Q_dd, xyz, alpha=opt.alpha, beta=opt.beta, sigma0=1.0,
                                            scale=opt.scale, f=f)
    except ValueError as exc:  # a datum motion, or one the cofactors know nothing of
        if not str(exc).startswith("g: "):
            raise
        md, reason = None, str(exc)[3:]
    detectable = md is not None
    a_min = md.a_min if detectable else None
    d_mm = np.asarray(md.d_min, float) * mm if detectable else np.full_like(g, np.nan)
    size = np.linalg.norm(d_mm, axis=1)
    angle = angle_to_principal(g, worst_dir)
    k = np.flatnonzero(on)
    worst = int(k[np.argmax(size[k])]) if detectable else None
    points = [{"id": ids[i], "d_min_mm": d_mm[i].tolist() if detectable else None,
               "d_min_abs_mm": float(size[i]) if detectable else None,
               "sigma_worst_mm": float(np.sqrt(max(worst_eig[i], 0.0)) * mm),
               "worst_direction": np.asarray(worst_dir[i], float).tolist(),
               "angle_deg": float(angle[i]), "near_worst": bool(angle[i] < NEAR_WORST_DEG)} for i in k]
    out.update({"detectable": detectable, "a_min": a_min,
                "lambda0": float(md.lambda0) if detectable else None, "h": int(md.h) if detectable else None,
                "d_min_max_mm": float(size[worst]) if detectable else None,
                "d_min_max_point": ids[worst] if detectable else None,
                "n_near_worst": int(sum(p["near_worst"] for p in points)), "points": points})
    if not detectable:
        out["note"] = f"not detectable: {reason}"
    return out
