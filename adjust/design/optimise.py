"""Direct solution of the design problem (Marshall 1989 §11.2, "future research"):
choose the fewest stations from a set of candidates that meet a precision criterion.

Greedy forward selection on the predicted covariance — start from the best pair, add
the station that lowers the criterion most, until the target is met — followed by a
backward pass that drops any station the network can do without. The criterion is the
mean standard error sigma_c, the worst point's largest standard deviation,
lambda_max of the point covariance, or the largest minimum detectable deformation of
a deformation model (Marshall 1989 §6.4), all from the same pre-analysis as
``kembla design``.
"""

from __future__ import annotations

import itertools

import numpy as np

from ..errors import AdjustmentError, InputError
from .preanalysis import analyse


def criterion_value(summary: dict, measure: str, deformation: str | None = None) -> float:
    """The criterion ``measure`` of a pre-analysis summary (``deformation``: the model
    that ``deformation_mm`` reads, None for the worst over all models)."""
    if measure == "sigma_c_mm":
        return summary["sigma_c_mm"]
    if measure == "worst_point_mm":
        return max(max(p["sigma_x_mm"], p["sigma_y_mm"], p["sigma_z_mm"]) for p in summary["points"])
    if measure == "deformation_mm":
        return deformation_value(summary, deformation)
    return summary["lambda_max_mm2"]


def deformation_value(summary: dict, name: str | None = None) -> float:
    """The largest |d_min| (mm) of the minimum detectable deformation d_min = a_min g
    (Marshall 1989 eq. 6.33) of the model ``name``, or the largest over all models;
    infinite where a model is not detectable (no adjusted target moves, or a datum motion)
    and where a target it moves is not adjusted: d_min_max_mm is over the adjusted
    targets only, so a network would otherwise score better by not seeing the movement."""
    models = [m for m in summary["sensitivity"]["models"] if name is None or m["name"] == name]
    return max(np.inf if m["d_min_max_mm"] is None or m["not_adjusted"] else m["d_min_max_mm"] for m in models)


def _evaluate(design, stations, measure):
    try:
        s = analyse(design, stations).summary
    except (AdjustmentError, InputError):
        return np.inf, None
    # every target the hand-made design adjusts must still be determined
    return criterion_value(s, measure, design.criterion.get("deformation")), s


def optimise(design, say=lambda *a: None) -> dict:
    cands = design.candidates or design.stations
    measure = design.criterion["measure"]
    base = analyse(design).summary
    base_value = criterion_value(base, measure, design.criterion.get("deformation"))
    target = design.criterion.get("target")
    target = base_value if target is None else float(target)
    need = base["n_targets_adjusted"]
    say(f"  optimise: {len(cands)} candidate stations, criterion {measure} <= {target:.4g} "
        f"(hand-made network: {base_value:.4g} with {len(design.stations)} stations)")

    def value(idx):
        """(targets missing against the hand-made network, criterion): compared in
        that order, so coverage comes first."""
        v, s = _evaluate(design, [cands[i] for i in idx], measure)
        missing = need - (s["n_targets_adjusted"] if s is not None else 0)
        return (max(missing, 0), v), s

    def meets(key):
        return key[0] == 0 and bool(np.isfinite(key[1])) and key[1] <= target

    best, best_key, evals = None, (need + 1, np.inf), 0
    for pair in itertools.combinations(range(len(cands)), 2):
        key, _ = value(list(pair))
        evals += 1
        if key < best_key:
            best, best_key = list(pair), key
    if best is None or not np.isfinite(best_key[1]):
        raise AdjustmentError("optimise: no pair of candidate stations can be adjusted")
    chosen = best
    path = [{"stations": [cands[i].label for i in best], "missing_targets": best_key[0], "value": best_key[1]}]
    while not meets(best_key) and len(chosen) < len(cands):
        trial = [(value(chosen + [k])[0], k) for k in range(len(cands)) if k not in chosen]
        evals += len(trial)
        key, k = min(trial)
        chosen, best_key = chosen + [k], key
        path.append({"stations": [cands[i].label for i in chosen], "missing_targets": key[0], "value": key[1]})
        say(f"    {len(chosen)} stations: {key[0]} targets short, {measure} = {key[1]:.4g}")
    # backward pass: drop stations the network can do without
    improved = meets(best_key)
    while improved and len(chosen) > 2:
        improved = False
        for k in list(chosen):
            rest = [i for i in chosen if i != k]
            key, _ = value(rest)
            evals += 1
            if meets(key):
                chosen, best_key, improved = rest, key, True
                say(f"    dropped {cands[k].label}: {len(chosen)} stations still meet the target")
                break
    best_v = best_key[1]
    _, final = value(chosen)
    met = bool(meets(best_key))
    say(f"  optimise: {len(chosen)} stations {'meet' if met else 'do not meet'} the target "
        f"({measure} = {best_v:.4g}) after {evals} evaluations")
    return {"measure": measure, "target": target, "met": met, "evaluations": evals,
            "stations": [cands[i].label for i in chosen],
            "positions": [cands[i].X0.tolist() for i in chosen],
            "value": best_v, "path": path,
            "hand_made": {"stations": len(design.stations), "value": base_value,
                          "sigma_c_mm": base["sigma_c_mm"], "q": base["q"]},
            "chosen_summary": {k: final[k] for k in ("sigma_c_mm", "sigma_xy_mm", "sigma_z_mm", "q",
                                                     "proportional_precision")} if final else None,
            "free_network": final["free_network"] if final else None,
            "distances": final["distances"] if final else None}
