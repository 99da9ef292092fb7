"""The report of an aerial block study: per control configuration one table laid out
as Faig's (1976 §6.6) — method, RMSE X / Y / Z at the check points (or the residuals at
the control) — with the predicted sigma and the published figures beside, and each
method's predicted-versus-achieved verdict."""

from __future__ import annotations

import html


def _published(summary: dict, configuration: str, method: str):
    for row in summary.get("published", []):
        if row["configuration"] == configuration and row["method"] == method:
            return row
    return None


def _m(values) -> str:
    return " / ".join(f"{v:.2f}" for v in values)


def configuration_rows(summary: dict, conf: dict) -> list[dict]:
    rows = []
    for name, r in conf["methods"].items():
        pub = _published(summary, conf["name"], name)
        over = r.get("over_draws")
        rows.append({"method": r["label"], "points": r["points"], "rmse": _m(r["rmse_m"]), "sigma": _m(r["sigma_m"]),
                     "over_draws": (f"{_m(over['rmse_m'])} (±{_m(over['rmse_sd_m'])}, {over['draws']} draws; "
                                    f"mean NEES {over['mean_nees']:.2f}, {100 * over['inside_95']:.1f} % inside 95 %)")
                     if over else "",
                     "published": f"{_m(pub['rmse_m'])} ({pub['program']})" if pub else "",
                     "nees": f"{r['achieved']['mean_nees']:.2f}", "coverage": f"{100 * r['achieved']['coverage_95']:.1f}",
                     "verdict": r["achieved"]["verdict"]})
    return rows


def summary_lines(summary: dict) -> list[str]:
    ref = summary["refinement"]
    lines = [f"  image refinement (refraction and earth curvature): {ref['rms_um']:.1f} µm RMS, "
             f"{ref['max_um']:.1f} µm largest, {'applied' if ref['applied'] else 'not applied'}"]
    for conf in summary["configurations"]:
        lines.append(f"  {conf['name']} (control {conf['control']['horizontal']} horizontal, "
                     f"{conf['control']['vertical']} vertical; check {conf['check']['horizontal']} + "
                     f"{conf['check']['vertical']}): RMSE X / Y / Z m [predicted] {{published}}")
        for row in configuration_rows(summary, conf):
            pub = f" {{{row['published']}}}" if row["published"] else ""
            lines.append(f"    {row['method']:<52} {row['rmse']} [{row['sigma']}]{pub}  {row['verdict']}")
            if row["over_draws"]:
                lines.append(f"    {'':<52} over draws: {row['over_draws']}")
    return lines


def page_head(title: str, heading: str) -> str:
    """The opening of a simulated study's one-page HTML report, its tables styled."""
    e = html.escape
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)}</title>"
            "<style>body{font-family:sans-serif;margin:2em}td,th{padding:2px 8px;border-bottom:1px solid #ccc}"
            f"table{{border-collapse:collapse;margin-bottom:1.5em}}</style></head><body><h1>{e(heading)}</h1>")


def report_html(summary: dict) -> str:
    e = html.escape
    parts = [page_head(summary["name"], f"Aerial block study: {summary['name']}"),
             f"<p>{summary['photographs']} photographs, {summary['points']} points, {summary['image_points']} image "
             f"points; flying height {summary['flying_height_m']:.0f} m, base {summary['base_m']:.0f} m, strips "
             f"{summary['strip_spacing_m']:.0f} m apart; image noise {summary['sigma_um']} µm. Image refinement "
             f"{summary['refinement']['rms_um']:.1f} µm RMS, {summary['refinement']['max_um']:.1f} µm largest.</p>"]
    if summary.get("source"):
        parts.append(f"<p>Published figures: {e(summary['source'])}</p>")
    head = ("method", "points", "RMSE X / Y / Z [m]", "over draws [m]", "predicted σ [m]", "published [m]",
            "mean NEES", "coverage [%]", "verdict")
    for conf in summary["configurations"]:
        parts.append(f"<h2>{e(conf['name'])}</h2><table><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>")
        for row in configuration_rows(summary, conf):
            cells = (row["method"], row["points"], row["rmse"], row["over_draws"], row["sigma"], row["published"],
                     row["nees"], row["coverage"], row["verdict"])
            parts.append("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in cells) + "</tr>")
        parts.append("</table>")
    parts.append("</body></html>")
    return "\n".join(parts)
