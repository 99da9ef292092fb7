"""``DIR/report.html`` of ``kembla study``: one self-contained page (figures embedded
as PNG data) that tells a reader what was simulated, what the adjustment predicted,
what it achieved and whether the two agree (docs/study.md)."""

from __future__ import annotations

import base64
import html
import io
import os
import tempfile
from pathlib import Path

import numpy as np

from adjust.camera import IO_UNITS

from . import report_plots as rp
from .design_plots import DPI, draw_plan, draw_station


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.draw_without_rendering()
    fig.savefig(buf, format="png", dpi=DPI)
    fig.clear()
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _fmt(v, digits=4) -> str:
    if v is None:
        return "–"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return f"{v:,}"
    if isinstance(v, (float, np.floating)):
        if not np.isfinite(v):
            return "–"
        return f"{v:.{digits}g}"
    return html.escape(str(v))


def _table(head, rows, cls="") -> str:
    h = "".join(f"<th>{html.escape(x)}</th>" for x in head)
    body = "".join("<tr>" + "".join(f"<td>{c if isinstance(c, str) and c.startswith('<') else _fmt(c)}</td>"
                                    for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


def _figure(src, caption) -> str:
    return f'<figure><img src="{src}" alt="{html.escape(caption)}"><figcaption>{html.escape(caption)}</figcaption></figure>'


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1150px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.6em;margin-bottom:.2em} h2{font-size:1.2em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
.verdict{font-size:1.15em;padding:.8em 1em;border-radius:6px;margin:1em 0}
.ok{background:#e5f5e0;border:1px solid #74c476} .bad{background:#fee0d2;border:1px solid #fb6a4a}
table{border-collapse:collapse;margin:.6em 0;font-size:.92em} th,td{border:1px solid #ddd;padding:.25em .6em;text-align:right}
th{background:#f3f3f3} td:first-child,th:first-child{text-align:left}
figure{margin:1em 0} img{max-width:100%} figcaption{font-size:.88em;color:#555}
.pass{color:#2a7f2a;font-weight:600} .fail{color:#c0392b;font-weight:600} .muted{color:#777}
"""


def build_html(ctx, res, mc, design=None, analysis=None) -> str:
    s = res.summary
    a = res.arrays
    ok = s["verdict"].startswith("predicted")
    parts = [f"<h1>kembla verification study: {html.escape(s['name'])}</h1>",
             f'<p class="muted">{html.escape(str(ctx.path))} · {s["n_images"]} images · {s["n_points"]} points · '
             f'{s["n_observations"]} image observations · datum {html.escape(s["datum"])} · self-calibration '
             f'{html.escape(", ".join(n for n in ctx.free_io[next(iter(ctx.free_io))]))}</p>',
             f'<div class="verdict {"ok" if ok else "bad"}"><b>Verdict:</b> {html.escape(s["verdict"])}</div>']
    rows = []
    for c in s["checks"]:
        flag = ('<span class="pass">pass</span>' if c["ok"] else '<span class="fail">fail</span>') \
            if c["decides"] else '<span class="muted">' + ("pass" if c["ok"] else "off") + " (information)</span>"
        rows.append([c["name"], c["value"], f"{c['expected'][0]:.4g} – {c['expected'][1]:.4g}", flag])
    parts += ["<h2>Checks</h2>",
              "<p>The prediction is the adjustment's a posteriori covariance (σ0² Q). Each check is a 95 % test "
              "except the interior-orientation z-scores (|z| &lt; 3).</p>",
              _table(["check", "value", "expected", "result"], rows)]
    # network
    parts.append("<h2>The network</h2>")
    if design is not None and analysis is not None:
        parts.append(_figure(_png(draw_plan(design, analysis)), "Plan: object, targets coloured by the number of "
                             "rays the design expects, stations and their fields of view."))
        views = "".join(f'<img style="width:49%" src="{_png(draw_station(design, analysis, j))}" '
                        f'alt="station view {j + 1}">' for j in range(min(4, len(design.stations))))
        parts.append(f"<figure>{views}<figcaption>Perspective views of the first stations: targets the design "
                     f"expects to see (coloured) and those it rejects (grey), with the object's edges.</figcaption>"
                     f"</figure>")
    expected = None
    if analysis is not None:
        expected = analysis.summary["visibility"]["targets_per_image"]
    parts.append(_figure(_png(rp.coverage(ctx.image_ids, s["measurement"]["images"], expected)),
                         "Coverage: blobs found and targets identified per image, against the design's visible "
                         "count."))
    # global precision and truth comparison
    mm = ctx.mm
    pre = analysis.summary if analysis is not None else {}
    rows = [["sigma0 (a posteriori, unit weight)", s["sigma0"], "", ""],
            ["sigma0 in pixels", s["sigma0_px"], "", "px"],
            ["redundancy", s["redundancy"], "", ""],
            ["iterations", s["iterations"], "", ""]]
    if pre:
        rows.append(["design sigma_c (pre-analysis, a priori sigma of the camera)", pre["sigma_c_mm"], "", "mm"])
    parts += ["<h2>Global precision</h2>", _table(["measure", "value", "", "unit"], rows)]
    rows = [[f"{ax.upper()}", s["rmse_mm"][ax], s["mean_sigma_mm"][ax], s["rmse_over_sigma"][ax]] for ax in "xyz"]
    parts += ["<h2>Truth comparison: object points</h2>",
              "<p>Free networks are aligned to the truth by a 7-parameter similarity over the datum points; the "
              "covariance goes through the same transformation (S-transformation).</p>",
              _table(["coordinate", "RMSE [mm]", "RMS predicted sigma [mm]", "ratio"], rows)]
    rows = [["mean NEES (expected 3)", s["mean_nees"], "{:.3f} – {:.3f}".format(*s["mean_nees_interval"])],
            ["95 % coverage", s["coverage_95"], "{:.3f} – {:.3f}".format(*s["coverage_interval"])]]
    if "joint_nees" in s:
        rows.append([f"joint NEES eᵀΣ⁺e (dof {s['joint_dof']})", s["joint_nees"],
                     "{:.1f} – {:.1f}".format(*s["joint_interval"])])
    parts.append(_table(["statistic", "value", "95 % interval"], rows))
    parts.append(_figure(_png(rp.errors_against_ellipses(a["xyz_truth"], a["errors"], a["cov"], ctx.units, mm)),
                         "True error vectors (red) against the predicted 95 % error ellipses (blue), both "
                         "exaggerated by the same factor."))
    parts.append(_figure(_png(rp.sigma_against_error(a["errors"], a["cov"], mm)),
                         "Predicted sigma against the achieved error of every point, per coordinate."))
    parts.append(_figure(_png(rp.nees_histogram(a["nees"], mc)),
                         "Normalised squared errors against χ²(3)" + (" and the Monte Carlo draws." if mc else ".")))
    # interior orientation
    rows = [[r["name"], _fmt(r["truth"], 7), _fmt(r["estimate"], 7), r["sigma"], r["z"], IO_UNITS.get(r["name"], "")]
            for r in s["interior"]]  # truth and estimate to 7 digits: they differ in the 4th
    parts += ["<h2>Interior orientation recovery</h2>",
              "<p>Parameters the study does not self-calibrate are held at their nominal values (distortion zero "
              "unless the study says <code>initial_camera = \"truth\"</code>).</p>",
              _table(["parameter", "truth", "estimate", "sigma", "z = (est − truth)/σ", "unit"], rows)]
    cam = next(iter(ctx.image_camera.values()))
    half_diag = 0.5 * float(np.hypot(cam.width_px * cam.pixel_pitch_mm[0], cam.height_px * cam.pixel_pitch_mm[1]))
    tru = ctx.truth_io[next(iter(ctx.truth_io))]
    parts.append(_figure(_png(rp.distortion_curves(tru, a["io_estimate"][0], a["io_cov"], a["io_index"][0],
                                                   half_diag)),
                         "True and estimated lens distortion along the format diagonal, with the estimate's 95 % "
                         "band."))
    # image errors
    b = s["error_budget"]
    rows = [["centring error (measured, after any eccentricity correction, − true ellipse centre)", b["centring_rms_px"], b["centring_over_sigma"]],
            ["eccentricity (true ellipse centre − projected disc centre)", b["eccentricity_rms_px"], None],
            ["total image error (measured − projected centre)", b["total_rms_px"], b["total_over_sigma"]],
            ["adjustment residual", b["residual_rms_px"], None],
            ["a priori sigma of the measurements", b["sigma_rms_px"], 1.0]]
    parts += ["<h2>Image error budget</h2>",
              "<p>RMS per coordinate in pixels. The last column normalises by each measurement's own covariance: "
              "1 when the sigmas are right. With a correct model σ0 equals the normalised total error.</p>",
              _table(["component", "RMS [px]", "normalised [-]"], rows)]
    cam0 = ctx.image_camera[ctx.image_ids[0]]
    parts.append(_figure(_png(rp.residuals_in_format(a["image_ids"], a["obs_image"], a["obs_uv"], a["v_px"],
                                                     cam0.width_px, cam0.height_px)),
                         "Image residuals per image at their position in the format (exaggerated)."))
    if s.get("variants"):
        rows = [[k.replace("_", " "), v["rmse_mm"]["x"], v["rmse_mm"]["y"], v["rmse_mm"]["z"], v["mean_nees"],
                 v["error_budget"]["eccentricity_rms_px"], v["verdict"]] for k, v in s["variants"].items()]
        rows.insert(0, ["this run (" + ("with" if ctx.measure.correct_eccentricity else "without")
                        + " eccentricity correction)", s["rmse_mm"]["x"], s["rmse_mm"]["y"], s["rmse_mm"]["z"],
                        s["mean_nees"], b["eccentricity_rms_px"], s["verdict"]])
        parts += ["<h2>Eccentricity correction</h2>",
                  _table(["measurement", "RMSE X [mm]", "RMSE Y [mm]", "RMSE Z [mm]", "mean NEES",
                          "eccentricity [px]", "verdict"], rows)]
    if s.get("rejected") or s.get("blunders"):
        parts.append("<h2>Blunders: data snooping</h2>")
        if s.get("blunders"):
            bl = s["blunders"]
            parts.append(f"<p>{bl['injected']} observations were displaced by {bl['size_px'][0]:g}–{bl['size_px'][1]:g} px "
                         f"before the adjustment: <b>{bl['found']} found</b>; {bl['clean_rejected']} clean observations "
                         f"rejected by the test besides, of {bl['coordinate_tests']} coordinate tests, and "
                         f"{bl['removed_with_their_point']} removed as the last ray of a rejected point (a point "
                         f"seen twice cannot tell which of its rays is wrong).</p>")
        rows = [[r["image"], r["point"], r["w"], r["critical"], r["mdb_px"], r["reason"]] for r in s["rejected"][:30]]
        parts.append(_table(["image", "point", "w", "boundary", "MDB [px]", "why"], rows))
    if mc:
        m = mc["summary"]
        rows = [[f"variance ratio {ax.upper()} (empirical / predicted)", m["variance_ratio"][ax]] for ax in "xyz"]
        rows += [["mean NEES over all draws", m["mean_nees"]], ["NEES within the χ²(3) 95 % point",
                                                                 m["nees_fraction_in_95"]],
                 ["draws with a 'consistent' verdict", f"{m['consistent_draws']} of {m['draws']}"]]
        parts += [f"<h2>Monte Carlo: {m['draws']} sensor-noise draws</h2>",
                  "<p>One render, independent sensor noise per draw, each measured, adjusted and compared; "
                  f"{m['points_in_every_draw']} points are in every draw.</p>", _table(["quantity", "value"], rows)]
    parts.append('<p class="muted">Timing: ' + ", ".join(f"{k} {v:.1f} s" for k, v in s["timing_s"].items())
                 + ".</p>")
    body = "\n".join(parts)
    return (f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>kembla: {html.escape(s['name'])}"
            f"</title><style>{CSS}</style></head><body>{body}</body></html>")


def write_report(path, ctx, res, mc=None, out=None):
    from adjust.design.design_file import load_design
    from adjust.design.preanalysis import analyse
    design = load_design(ctx.path)
    from adjust.errors import AdjustmentError, InputError
    try:
        analysis = analyse(design)
    except (InputError, AdjustmentError):  # the plan's pictures are a convenience: the report stands without
        analysis = None
    text = build_html(ctx, res, mc, design, analysis)
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=".report.", suffix=".html.tmp", dir=path.parent)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, path)
    return path
