"""``DIR/report.html`` of a monitoring study (docs/deformation.md, "A rendered monitoring
study"): what moved and by how much, each epoch's adjustment, the localisation against
the truth and what the design predicted, then the two-epoch comparison as ``kembla
deformation`` reports it (``experiments.deformation_report``: the tests, the steps, every
point's displacement, the plot, ``displacements.csv``)."""

from __future__ import annotations

import html

import numpy as np

from kembla.adjust.tables import atomic_write_text


def _row(cells) -> str:
    return "<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>"


def _head(cells) -> str:
    return "<tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cells) + "</tr>"


def _triple(v) -> str:
    return " / ".join(f"{x:+.3f}" for x in v)


def model_section(s: dict) -> str:
    m = s["model"]
    sig = ", ".join(f"{html.escape(c)} {v:g} px" for c, v in m["design_sigma_px"].items())
    return (f"<p>Epoch 2: deformation <b>{html.escape(m['name'])}</b> ({m['kind']}) × k = {m['k']:g} times its "
            f"minimum detectable deformation: a = {m['scale']:.4g} (a_min {m['a_min']:.4g}; design d_min "
            f"{m['d_min_max_mm']:.3f} mm at {html.escape(str(m['d_min_max_point']))}, λ0 {m['lambda0']:.2f}, "
            f"h {m['h']}; design image precision {sig}); largest movement {m['applied_max_mm']:.3f} mm. Tests at "
            f"α = {m['test']['alpha']:g}, variance {m['test']['variance']}.</p>")


def epochs_section(s: dict) -> str:
    rows = [_row([k + 1, e["render_seed"], f"{e['sigma0']:.3f}", f"{e['image_sigma_px']['a_posteriori_rms']:.4f}",
                  f"{e['mean_nees']:.2f}", f"{100 * e['coverage_95']:.1f}", e["n_points"], e["redundancy"],
                  f"{e['timing_s']['render']:.1f} / {e['timing_s']['measure_adjust_compare']:.1f}"])
            for k, e in enumerate(s["epochs"])]
    return ("<h2>Epochs</h2><table>" + _head(["epoch", "render seed", "σ0", "image σ px (a posteriori RMS)",
                                                "mean NEES", "95 % coverage %", "points", "redundancy",
                                                "render / measure+adjust s"]) + "".join(rows) + "</table>")


def truth_section(s: dict) -> str:
    t, p = s["truth"], s["predicted"]
    verdict = "holds" if t["holds"] else "does not hold"
    found = {r["id"]: r for r in t["points"]}
    power = {r["id"]: r for r in p["points"]}
    rows = []
    for pid in t["moved"]:
        r = found.get(pid)
        pw = power.get(pid, {})
        cells = [html.escape(pid), "yes" if r else "<b>no</b>"]
        cells += [_triple(r["estimated_mm"]), _triple(r["true_mm"]), f"{r['quadratic']:.2f}",
                  "yes" if r["within_95"] else "<b>no</b>"] if r else ["–"] * 4
        cells += [f"{pw['lambda']:.1f}" if pw else "–", f"{pw['power']:.3f}" if pw else "–"]
        rows.append(_row(cells))
    flags = ", ".join(html.escape(x) for x in t["false_flags"]) or "none"
    return (f"<h2>Against the truth: {verdict}</h2>"
            f"<p>{len(t['found'])} of {len(t['moved'])} moved targets found; stable targets flagged: {flags}. "
            f"Each moved target's displacement against the true one, inside its 95 % ellipsoid when the quadratic "
            f"is at most χ²₃(0.95) = {t['chi2_95']:.2f}. The design predicts the global test's power "
            f"{p['power_global']:.3f} (λ = {p['lambda_global']:.1f}), every moved target found with probability "
            f"{p['all_found']:.3f}, a stable one flagged with at most {p['false_flag_at_most']:.3f}, all inside "
            f"their ellipsoids {p['within_95_all']:.3f}: every check holds in about {100 * p['holds']:.0f} % of "
            f"surveys.</p><table>"
            + _head(["target", "found", "estimated mm", "true mm", "quadratic", "inside 95 %", "λ_j (design)",
                     "power (design)"]) + "".join(rows) + "</table>")


def write_monitoring_report(out, s: dict, xyz: np.ndarray, true_mm: np.ndarray) -> None:
    """``report.html``, ``deformation.png`` and ``displacements.csv`` of the study's
    summary ``s`` (its ``comparison``: ``deformation_report.analysis_summary``), the
    common points at ``xyz`` with their true displacements ``true_mm`` (mm)."""
    from .block_report import page_head
    from .deformation_report import deformation_plot, points_csv, report_section
    comparison = s["comparison"]
    deformation_plot(comparison, xyz, out / "deformation.png", true_d_mm=true_mm)
    atomic_write_text(out / "displacements.csv", points_csv(comparison))
    page = (page_head(s["name"], f"Monitoring study: {s['name']}") + model_section(s) + epochs_section(s)
            + truth_section(s) + "<h2>Two-epoch comparison</h2>" + report_section(comparison) + "</body></html>")
    atomic_write_text(out / "report.html", page)
