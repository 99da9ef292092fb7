"""The sensitivity table ``kembla design`` prints (docs/deformation.md, "Sensitivity in
design"): per deformation model the minimum scale a_min, the largest minimum detectable
deformation |d_min| and its point, λ0 and h of the congruency test (Marshall 1989
eq. 6.33), and the moved points whose movement lies near their worst direction."""

from __future__ import annotations

LISTED = 5   # near-worst points named per model; the rest are counted


def _number(v, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def sensitivity_lines(sens: dict | None) -> list[str]:
    """The printed lines of summary.json's ``sensitivity`` (none without models)."""
    if not sens:
        return []
    test = f"F test (f = {sens['f']:.0f})" if sens["test"] == "F" else "chi-square test (sigma0 known)"
    lines = [f"  sensitivity: {test}, alpha {sens['alpha']:g}, beta {sens['beta']:g}, S-transform "
             f"{'with' if sens['scale'] else 'without'} scale",
             f"    {'model':<14} {'kind':<6} {'a_min':>10} {'|d_min| mm':>11} {'at':>6} {'lambda0':>8} {'h':>5} "
             f"{'moved':>5} {'near worst':>10}"]
    for m in sens["models"]:
        lines.append(f"    {m['name']:<14.14} {m['kind']:<6} {_number(m['a_min'], '10.4g')} "
                     f"{_number(m['d_min_max_mm'], '11.4g')} {str(m['d_min_max_point'] or '-'):>6.6} "
                     f"{_number(m['lambda0'], '8.3f')} {_number(m['h'], '5d')} {m['n_moved']:5d} "
                     f"{m.get('n_near_worst', 0):10d}")
    for m in sens["models"]:
        lines += _model_notes(m, sens["near_worst_deg"])
    return lines


def _model_notes(m: dict, limit_deg: float) -> list[str]:
    """What a model's row cannot say: why it is not detectable, targets it moves that
    the network does not adjust, points moving near their worst direction."""
    out = []
    if m.get("note"):
        out.append(f"    {m['name']}: {m['note']}")
    if m["not_adjusted"]:
        out.append(f"    {m['name']}: {len(m['not_adjusted'])} moved targets are not adjusted (seen in fewer "
                   f"than two images)")
    near = [p for p in m["points"] if p["near_worst"]]
    if near:
        named = ", ".join(f"{p['id']} ({p['angle_deg']:.1f}°)" for p in near[:LISTED])
        more = f" and {len(near) - LISTED} more" if len(near) > LISTED else ""
        out.append(f"    {m['name']}: moves within {limit_deg:.0f}° of the worst direction at {named}{more} "
                   f"(Marshall: critical movements should be orthogonal to it)")
    return out
