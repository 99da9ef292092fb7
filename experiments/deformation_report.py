"""What a two-epoch comparison reports (docs/deformation.md): the global congruency test,
the localisation's steps, and every common point's displacement (epoch 2 minus epoch 1)
in the datum of the stable points with its covariance and test; as a summary dict, a
CSV table, a plot of the displacements and an HTML page.

The displacements of the stable points come from the congruency test with the stable
points as datum (``adjust.congruency.congruency_test``); those of the moved points are
the localisation's, conditional on the stable points (``PointMovement``).
"""

from __future__ import annotations

import html

import numpy as np
from scipy import stats

from kembla.adjust.tables import format_csv

CONFIDENCE = 0.95   # the error ellipses and ellipsoids drawn and counted


def _test_entry(t) -> dict:
    return {"omega": t.omega, "h": t.h, "f": None if np.isinf(t.f) else t.f, "T": t.T, "critical": t.critical,
            "p": t.p, "rejected": t.rejected, "sigma0_squared": t.sigma0_squared, "points": len(t.point_ids)}


def point_rows(loc, stable_test, mm: float) -> list[dict]:
    """One row per common point: ``status`` (moved, stable, object), displacement and
    sigmas in mm (``mm`` per object unit), the length, and the single-point test of a
    moved or object point."""
    s2 = stable_test.sigma0_squared
    n = len(stable_test.point_ids)
    blocks = stable_test.Q_dd.reshape(n, 3, n, 3)[np.arange(n), :, np.arange(n), :]
    rows = []
    for k, pid in enumerate(stable_test.point_ids):
        m = loc.points.get(pid)
        d, cov = (m.displacement, m.covariance) if m is not None else (-stable_test.d[k], s2 * blocks[k])
        status = "moved" if pid in loc.moved else ("stable" if pid in loc.stable else "object")
        rows.append({"point": pid, "status": status, "d_mm": (d * mm).tolist(), "cov_mm2": (cov * mm * mm).tolist(),
                     "sigma_mm": (np.sqrt(np.diag(cov)) * mm).tolist(), "length_mm": float(np.linalg.norm(d) * mm),
                     "T": None if m is None else m.T, "critical": None if m is None else m.critical,
                     "p": None if m is None else m.p, "significant": bool(m is not None and m.significant)})
    return rows


def analysis_summary(loc, initial_test, stable_test, *, options: dict, units: str = "m", mm: float = 1000.0) -> dict:
    """The comparison as a dict (summary.json): ``initial_test`` the global test of all
    candidates, ``stable_test`` the congruency test with the stable points as datum
    (its d and Q_dd give the stable points' displacements), ``options`` (alpha, variance,
    scale, point_test) as given."""
    return {"options": options, "units": units, "initial_test": _test_entry(initial_test),
            "final_test": _test_entry(loc.final), "stopped": loc.stopped, "moved": list(loc.moved),
            "stable": list(loc.stable), "object_points": list(loc.object_points),
            "readmitted": list(getattr(loc, "readmitted", [])),
            "steps": [{"removed": s.removed, "omega_before": s.omega_before, "omega_after": s.omega_after,
                       "T": s.T, "T_point": s.T_point} for s in loc.steps],
            "points": point_rows(loc, stable_test, mm)}


def points_csv(summary: dict) -> str:
    """displacements.csv: a row per common point (docs/deformation.md); T, critical and p
    only for the points outside the stable set."""
    rows = summary["points"]
    d, sig = np.array([r["d_mm"] for r in rows]).reshape(-1, 3), np.array([r["sigma_mm"] for r in rows]).reshape(-1, 3)
    tests = [[("" if r[k] is None else "%.12g" % r[k]) for r in rows] for k in ("T", "critical", "p")]
    return format_csv(["point", "status", "dX_mm", "dY_mm", "dZ_mm", "sigma_X_mm", "sigma_Y_mm", "sigma_Z_mm",
                       "length_mm", "T", "critical", "p"],
                      [[r["point"] for r in rows], [r["status"] for r in rows], *d.T, *sig.T,
                       [r["length_mm"] for r in rows], *tests])


def summary_lines(summary: dict) -> list[str]:
    """The printed result: the tests, the moved points, the largest stable movement."""
    i, f = summary["initial_test"], summary["final_test"]
    dist = "χ²" if i["f"] is None else f"F({i['h']}, {i['f']:.0f})"
    lines = [f"  global congruency test of {i['points']} points: T = {i['T']:.3f}, critical {i['critical']:.3f} "
             f"({dist}, α = {summary['options']['alpha']:g}): "
             + ("deformation" if i["rejected"] else "congruent")]
    tested = [r for r in summary["points"] if r["status"] == "moved" or (r["status"] == "object" and r["significant"])]
    for r in tested:
        verdict = "significant" if r["significant"] else "not significant against the stable points"
        lines.append(f"  {r['status']} {r['point']}: d = {' / '.join(f'{v:+.3f}' for v in r['d_mm'])} mm "
                     f"(± {' / '.join(f'{v:.3f}' for v in r['sigma_mm'])}), T = {r['T']:.1f} "
                     f"(critical {r['critical']:.2f}, {verdict})")
    objects = [r for r in summary["points"] if r["status"] == "object"]
    if objects:
        lines.append(f"  {len(objects)} object points tested against the stable points (Bonferroni α/{len(objects)}): "
                     f"{sum(r['significant'] for r in objects)} moved")
    if summary.get("readmitted"):
        lines.append(f"  taken back into the stable set: {', '.join(summary['readmitted'])}")
    stable = [r for r in summary["points"] if r["status"] == "stable"]
    if stable:
        big = max(stable, key=lambda r: r["length_mm"])
        lines.append(f"  {len(stable)} stable points (the datum; final T = {f['T']:.3f}, critical {f['critical']:.3f}); "
                     f"largest movement {big['length_mm']:.3f} mm at {big['point']}")
    return lines


def _ellipse(cov2: np.ndarray, scale: float):
    """Points of the CONFIDENCE ellipse of a 2 × 2 covariance, scaled like the arrows."""
    lam, V = np.linalg.eigh(cov2)
    k = np.sqrt(stats.chi2.ppf(CONFIDENCE, 2))
    t = np.linspace(0, 2 * np.pi, 60)
    return scale * k * (V @ (np.sqrt(np.maximum(lam, 0))[:, None] * np.vstack([np.cos(t), np.sin(t)])))


def deformation_plot(summary: dict, xyz: np.ndarray, path, true_d_mm: np.ndarray | None = None) -> None:
    """deformation.png: the displacements as arrows on the points (plan X-Y and elevation
    X-Z), exaggerated by one factor, with their 95 % error ellipses; moved points red,
    stable grey, ``true_d_mm`` (n, 3) as black arrows where known."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = summary["points"]
    d = np.array([r["d_mm"] for r in rows])
    cov = np.array([r["cov_mm2"] for r in rows])
    extent = float(np.ptp(xyz, axis=0).max()) or 1.0
    largest = max(float(np.abs(d).max()), 3 * float(np.sqrt(cov[:, [0, 1, 2], [0, 1, 2]]).max()), 1e-12)
    scale = 0.12 * extent / largest   # object units per mm
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, (a, b), name in zip(axes, ((0, 1), (0, 2)), ("plan (X, Y)", "elevation (X, Z)")):
        for r, p, dk, ck in zip(rows, xyz, d, cov):
            colour = {"moved": "tab:red", "stable": "0.5", "object": "tab:blue"}[r["status"]]
            ax.plot(*_ellipse(ck[np.ix_((a, b), (a, b))], scale) + p[[a, b], None], color=colour, lw=0.6)
            ax.annotate("", xy=(p[a] + scale * dk[a], p[b] + scale * dk[b]), xytext=(p[a], p[b]),
                        arrowprops={"arrowstyle": "->", "color": colour, "lw": 1.2})
        if true_d_mm is not None:
            for p, t in zip(xyz, true_d_mm):
                if np.any(t):
                    ax.annotate("", xy=(p[a] + scale * t[a], p[b] + scale * t[b]), xytext=(p[a], p[b]),
                                arrowprops={"arrowstyle": "->", "color": "k", "lw": 0.8, "ls": "--"})
        ax.scatter(xyz[:, a], xyz[:, b], s=6, c="k")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(name)
        ax.set_xlabel("XYZ"[a] + f" [{summary['units']}]")
        ax.set_ylabel("XYZ"[b] + f" [{summary['units']}]")
    fig.suptitle(f"displacements, epoch 2 − epoch 1, drawn ×{scale * 1000 / _units_per_m(summary):.3g} "
                 f"(red: moved, grey: stable, blue: object points; ellipses {100 * CONFIDENCE:.0f} %)" +
                 ("; dashed: true" if true_d_mm is not None else ""), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _units_per_m(summary: dict) -> float:
    from kembla.adjust.units import METRES_PER_UNIT
    return 1.0 / METRES_PER_UNIT[summary["units"]]


def report_section(summary: dict, picture: str | None = "deformation.png") -> str:
    """The comparison as HTML: the tests, the steps, the points (moved first)."""
    e = html.escape
    i, f = summary["initial_test"], summary["final_test"]
    parts = [f"<p>Global congruency test of {i['points']} points: T = {i['T']:.3f}, critical value "
             f"{i['critical']:.3f}, p = {i['p']:.3g}: <b>{'deformation' if i['rejected'] else 'congruent'}</b>. "
             f"After the localisation {len(summary['stable'])} stable points: T = {f['T']:.3f} "
             f"(critical {f['critical']:.3f}).</p>"]
    if picture:
        parts.append(f"<p><img src='{e(picture)}' alt='displacements' style='max-width:100%'></p>")
    if summary["steps"]:
        parts.append("<table><tr><th>step</th><th>removed</th><th>Ω before</th><th>Ω after</th><th>global T</th>"
                     "<th>point T</th></tr>" + "".join(
                         f"<tr><td>{k + 1}</td><td>{e(s['removed'])}</td><td>{s['omega_before']:.2f}</td>"
                         f"<td>{s['omega_after']:.2f}</td><td>{s['T']:.3f}</td><td>{s['T_point']:.2f}</td></tr>"
                         for k, s in enumerate(summary["steps"])) + "</table>")
    order = sorted(summary["points"], key=lambda r: (r["status"] != "moved", -r["length_mm"]))
    parts.append("<table><tr><th>point</th><th>status</th><th>dX / dY / dZ mm</th><th>σ mm</th><th>|d| mm</th>"
                 "<th>T (critical)</th></tr>" + "".join(_point_row(r) for r in order) + "</table>")
    return "\n".join(parts)


def _point_row(r: dict) -> str:
    test = "" if r["T"] is None else f"{r['T']:.2f} ({r['critical']:.2f})"
    return (f"<tr><td>{html.escape(r['point'])}</td><td>{r['status']}</td>"
            f"<td>{' / '.join(f'{v:+.3f}' for v in r['d_mm'])}</td>"
            f"<td>{' / '.join(f'{v:.3f}' for v in r['sigma_mm'])}</td><td>{r['length_mm']:.3f}</td><td>{test}</td></tr>")
