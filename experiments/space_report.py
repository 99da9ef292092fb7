"""The report of a space-photography study: one table laid out as Ali & Brandenberger's
(1981) Table 2 — per test the RMSE and largest error (X / Y / Z = easting / northing /
height) of the control and the pass points — with the predicted sigma, the spread over
the draws and the published figures beside, the significance of each test's difference
from the reference, and the RMSE against the rounding step as their Figure 2 plots it."""

from __future__ import annotations

import html


def _m(values, digits: int = 0) -> str:
    return " / ".join(f"{v:.{digits}f}" for v in values)


def _published(summary: dict, test: str):
    return next((r for r in summary.get("published", []) if r["test"] == test), None)


def _method(t: dict) -> str:
    return "first" if t["method"] == "first" else f"second ({t['orbit']} orbit)"


def one_iteration_gap(t: dict, over: dict | None) -> str:
    """How far the second method's one iteration lies from the iterated solution: the
    first draw's largest pass-point difference, and the largest over the draws."""
    n = t["draw0"]["notes"]
    if "one_iteration_gap_m" not in n:
        return ""
    text = f"{n['one_iteration_gap_m']:.2g} m = {n['one_iteration_gap_sigma']:.2g} σ"
    if over and "one_iteration_gap_m_largest" in over:
        text += (f" (largest over {over['draws']} draws {over['one_iteration_gap_m_largest']:.2g} m = "
                 f"{over['one_iteration_gap_sigma_largest']:.2g} σ)")
    return text


def table_rows(summary: dict) -> list[dict]:
    rows = []
    sig = summary["significance"]
    for t in summary["tests"]:
        d, pub = t["draw0"], _published(summary, t["name"])
        over = (summary.get("over_draws") or {}).get(t["name"])
        s = sig["tests"].get(t["name"])
        rows.append({
            "test": t["name"], "rounding": f"{t['rounding_m']:g}", "method": _method(t),
            "control": _m(d["control_rmse_m"]), "control_avmr": _m(d["control_avmr_m"]),
            "pass": _m(d["pass_rmse_m"]), "pass_avmr": _m(d["pass_avmr_m"]), "sigma": _m(d["pass_sigma_m"]),
            "control_sigma": _m(d["control_sigma_m"]),
            "over": (f"{_m(over['pass_rmse_m']['mean'])} ({_m(over['pass_rmse_m']['p2_5'])} … "
                     f"{_m(over['pass_rmse_m']['p97_5'])})") if over else "",
            "nees": f"{over['pass_mean_nees']:.2f}" if over else f"{d['pass_mean_nees']:.2f}",
            "published_control": _m(pub["control_rmse_m"]) if pub else "",
            "published_pass": _m(pub["pass_rmse_m"]) if pub else "",
            "f_test": ("reference" if s is None else
                       " / ".join(f"{r:.2f}{'*' if g else ''}" for r, g in zip(s["f_ratio_draw0"], s["significant_draw0"]))),
            "fired": "" if s is None else " / ".join(f"{100 * x:.0f}" for x in s["significant_fraction"]),
            "gap": one_iteration_gap(t, over),
        })
    return rows


def summary_lines(summary: dict) -> list[str]:
    sig = summary["significance"]
    K = summary["refraction_constant"]
    lines = [f"  scale 1:{summary['scale_number']:,.0f}, B/H {summary['base_height_ratio']:.3f}, image noise "
             f"{summary['sigma_um']:g} µm, " + (f"refraction K {K * 1e6:.2f} µrad" if K else "no refraction")]
    lines += [f"  note: {n}" for n in summary.get("notes", [])]
    lines.append("  test rounding method: control RMSE X / Y / Z m {published}; pass RMSE [predicted σ] {published}; "
                 f"F vs {sig['reference']} (* significant at 95 %)")
    for r in table_rows(summary):
        pc = f" {{{r['published_control']}}}" if r["published_control"] else ""
        pp = f" {{{r['published_pass']}}}" if r["published_pass"] else ""
        lines.append(f"  {r['test']:>4} {r['rounding']:>5} {r['method']:<28} {r['control']}{pc}; "
                     f"{r['pass']} [{r['sigma']}]{pp}; F {r['f_test']}")
        if r["over"]:
            fired = f", F significant in {r['fired']} % of draws" if r["fired"] else ""
            lines.append(f"  {'':>4} {'':>5} {'':<28} over draws: pass {r['over']}, mean NEES {r['nees']}{fired}")
        if r["gap"]:
            lines.append(f"  {'':>4} {'':>5} {'':<28} one iteration vs iterated: {r['gap']}")
    return lines


def report_html(summary: dict) -> str:
    e = html.escape
    from .block_report import page_head
    parts = [page_head(summary["name"], f"Space photography study: {summary['name']}"),
             f"<p>Two photographs 1:{summary['scale_number']:,.0f} from {summary['orbit_height_m'] / 1000:.0f} km, "
             f"base {summary['base_m'] / 1000:.1f} km (B/H {summary['base_height_ratio']:.3f}); "
             f"{summary['points']} points of which {summary['control']} control; image noise {summary['sigma_um']:g} µm; "
             f"map error {_m(summary['map_sigma_m'])} m. X / Y / Z are easting / northing / height in "
             f"{e(summary['map_crs'])}, errors against the truth.</p>"]
    if summary.get("source"):
        parts.append(f"<p>Published figures: {e(summary['source'])}</p>")
    head = ("test", "rounding [m]", "method", "control RMSE", "control AVMR", "control σ", "published control RMSE",
            "pass RMSE", "pass AVMR", "pass σ (predicted)", "over draws: pass RMSE mean (2.5 … 97.5 %)",
            "published pass RMSE", "mean NEES", f"F vs {summary['significance']['reference']}",
            "F significant [% of draws]", "one iteration vs iterated")
    parts.append("<table><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>")
    for r in table_rows(summary):
        cells = (r["test"], r["rounding"], r["method"], r["control"], r["control_avmr"], r["control_sigma"],
                 r["published_control"], r["pass"], r["pass_avmr"], r["sigma"], r["over"], r["published_pass"],
                 r["nees"], r["f_test"], r["fired"], r["gap"])
        parts.append("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in cells) + "</tr>")
    parts.append("</table><p>X / Y / Z in m. F: the variance ratio of the pass points' RMSE against the reference "
                 "test's, * outside the two-sided 95 % interval "
                 f"[{summary['significance']['f_interval'][0]:.2f}, {summary['significance']['f_interval'][1]:.2f}].</p>"
                 "<img src='rounding.png' alt='RMSE against the rounding step'>")
    parts.append("</body></html>")
    return "\n".join(parts)


def rounding_plot(summary: dict, path) -> None:
    """RMSE of the pass points against the rounding step (first method), X / Y / Z: the
    first draw, the draws' mean and 95 % band, the predicted sigma and the published."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    tests = [t for t in summary["tests"] if t["method"] == "first"]
    if len(tests) < 2:
        return
    step = np.array([t["rounding_m"] for t in tests])
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharex=True)
    over = summary.get("over_draws")
    for a, (ax, name) in enumerate(zip(axes, ("X (easting)", "Y (northing)", "Z (height)"))):
        ax.plot(step, [t["draw0"]["pass_rmse_m"][a] for t in tests], "o-", label="kembla, one draw")
        ax.plot(step, [t["draw0"]["pass_sigma_m"][a] for t in tests], "k--", label="predicted σ")
        if over:
            m = [over[t["name"]]["pass_rmse_m"] for t in tests]
            ax.fill_between(step, [x["p2_5"][a] for x in m], [x["p97_5"][a] for x in m], alpha=0.25,
                            label=f"draws, 95 % ({over[tests[0]['name']]['draws']})")
            ax.plot(step, [x["mean"][a] for x in m], "-", color="C0", alpha=0.6, label="draws, mean")
        pub = [(_published(summary, t["name"]), t["rounding_m"]) for t in tests]
        pub = [(p["pass_rmse_m"][a], s) for p, s in pub if p]
        if pub:
            ax.plot([s for _, s in pub], [v for v, _ in pub], "s", color="C3", label="Ali & Brandenberger")
        ax.set_title(f"pass points, {name}")
        ax.set_xlabel("control rounded to [m]")
        ax.set_ylabel("RMSE [m]")
        ax.set_ylim(bottom=0)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def markdown_tables(summary: dict) -> str:
    """docs/space.md's tables from a study's summary: Table 2 with the prediction and
    the draws, the largest errors, and the significance of each test against the
    reference (``python -m kembla.experiments.space_report out/skylab/summary.json``)."""
    rows, draws = table_rows(summary), (summary.get("over_draws") or {})
    n = next(iter(draws.values()))["draws"] if draws else 1
    pub = {r["test"]: r for r in summary.get("published", [])}
    dash = lambda s: s or "—"   # noqa: E731
    table2 = _markdown(
        ["test", "control rounded to", "method", "control RMSE, kembla", "published", "control σ predicted",
         "pass RMSE, kembla", "published", "pass σ predicted", f"pass RMSE over {n} draws: mean (2.5 … 97.5 %)",
         "mean NEES"],
        [[r["test"], f"{r['rounding']} m", r["method"], r["control"], dash(r["published_control"]),
          r["control_sigma"], r["pass"], dash(r["published_pass"]), r["sigma"], dash(r["over"]), r["nees"]]
         for r in rows])
    avmr = _markdown(
        ["test", "control AVMR, kembla", "published", "pass AVMR, kembla", "published"],
        [[r["test"], r["control_avmr"], _m(pub[r["test"]]["control_avmr_m"]) if r["test"] in pub else "—",
          r["pass_avmr"], _m(pub[r["test"]]["pass_avmr_m"]) if r["test"] in pub else "—"] for r in rows])
    sig = summary["significance"]["tests"]
    firsts = [t for t in summary["tests"] if t["method"] == "first" and t["name"] in sig]
    significance = _markdown(
        ["test", "rounding", "F ratio X / Y / Z, first draw", "F significant, % of draws",
         "change of the mean pass RMSE X / Y / Z over the draws", "paired t: p X / Y / Z"],
        [[t["name"], f"{t['rounding_m']:g} m",
          " / ".join(f"{r:.2f}{'*' if g else ''}" for r, g in zip(sig[t["name"]]["f_ratio_draw0"],
                                                                  sig[t["name"]]["significant_draw0"])),
          " / ".join(f"{100 * x:.0f}" for x in sig[t["name"]]["significant_fraction"]),
          " / ".join(f"{d:+.1f}" for d in sig[t["name"]]["paired_t"]["mean_difference_m"]) + " m",
          " / ".join(f"{p:.2g}" for p in sig[t["name"]]["paired_t"]["p"])] for t in firsts])
    return "\n\n".join([table2, avmr, significance]) + "\n"


if __name__ == "__main__":
    import json
    import sys
    with open(sys.argv[1]) as fh:
        print(markdown_tables(json.load(fh)), end="")
