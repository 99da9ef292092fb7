"""Marshall's (1989) network-design tables beside kembla's pre-analysis of the
reconstructed studies in ``studies/marshall/`` (docs/marshall-tables.md).

    python -m kembla.experiments.marshall_tables [--out docs/marshall-tables-results.md]

Every study is loaded with ``load_design`` and analysed with ``analyse`` (no
subprocess, no pictures). For every published table a markdown table gives the
published q, σc, σXY, σZ, ΔσXY, ΔσZ, ours, the ratio ours/published of σc, and the
ratio of σc to the table's reference configuration, published and ours (the layouts
are reconstructions, so the between-configuration ratios are the fairer comparison).
The last column names every measure that differs from the published one by more than
20 %, and "ratio" when the between-configuration ratio does.

Rows whose datum holds coordinates get a second table in Marshall's convention
(eq. 6.24-6.27, "for all points i"): the held coordinates enter the means and ranges
with σ = 0, so a range becomes the largest standard error. kembla's summary leaves
held coordinates out.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from kembla.shipped import shipped_path

import numpy as np

from kembla.adjust.design.design_file import load_design
from kembla.adjust.design.preanalysis import analyse

STUDIES = shipped_path("studies", "marshall")
MEASURES = ("q", "sc", "sxy", "sz", "dxy", "dz")
HEAD = ("q", "σc", "σXY", "σZ", "ΔσXY", "ΔσZ")
LIMIT = 0.20  # differences larger than this are flagged


@dataclass
class Row:
    label: str
    study: str                  # file in studies/marshall
    source: str = "tep"         # tep | lep | subset:NAME
    pub: dict | None = None     # published q, sc, sxy, sz, dxy, dz (mm); None: not a published row
    pub_max: tuple | None = None  # published max σX, σY, σZ (tables 10.3, 10.5)


@dataclass
class Table:
    key: str
    title: str
    rows: list
    ref: tuple                  # (table key, row label) of the reference configuration
    note: str = ""
    extra: list = field(default_factory=list)


def published(q, sc, sxy, sz, dxy, dz):
    """One row of a published table: q, σc, σxy, σz, Δxy, Δz (Marshall 1989)."""
    return {"q": q, "sc": sc, "sxy": sxy, "sz": sz, "dxy": dxy, "dz": dz}


# ---------------------------------------------------------------- published numbers
# Marshall (1989), tables 8.2-8.5, 9.2, 9.3, 9.8, 10.2-10.5 (from the thesis)
T82 = [
    (1, "9,13", "10", published(1.0, 2.59, 2.60, 2.57, 3.04, 3.73)),
    (2, "1,21", "6", published(1.1, 2.84, 2.92, 2.68, 4.14, 4.39)),
    (3, "12,9", "5", published(1.2, 3.06, 3.17, 2.83, 4.50, 3.89)),
    (4, "1,8", "6", published(1.2, 3.13, 3.17, 3.06, 4.15, 4.49)),
    (5, "14,21", "6", published(1.2, 3.17, 3.26, 2.99, 4.88, 5.39)),
    (6, "17,10", "19", published(1.2, 3.24, 3.30, 3.10, 5.04, 4.90)),
    (7, "14,19", "5", published(1.4, 3.51, 3.79, 2.86, 6.66, 3.84)),
    (8, "21,16", "1", published(1.4, 3.55, 3.83, 2.93, 6.73, 4.18)),
    (9, "14,16", "7", published(1.4, 3.61, 3.88, 2.99, 6.84, 4.11)),
    (10, "3,19", "7", published(1.5, 4.02, 4.08, 3.91, 6.34, 6.70)),
    (11, "11,6", "4", published(1.8, 4.62, 4.74, 4.38, 7.49, 6.77)),
    (12, "6,5", "7", published(2.5, 6.41, 6.24, 6.74, 10.87, 11.77)),
]
REF8 = ("8.2", "1: 9,13 XYZ + 10 Z")

TABLES = [
    Table("8.2", "Zero-variance computational base (20 m cube, 3 photographs at 100°)",
          [Row(f"{r}: {a} XYZ + {c} Z", f"table8.2-row{r:02d}.toml", pub=p) for r, a, c, p in T82], REF8),
    Table("8.3", "Over-constrained (fixed) points",
          [Row("15: 1,21,6 XYZ fixed", "table8.3-row15.toml", pub=published(1.5, 3.80, 3.82, 3.77, 2.88, 2.56)),
           Row("16: 9,13,10 XYZ fixed", "table8.3-row16.toml", pub=published(1.6, 4.08, 3.92, 4.38, 2.34, 3.57)),
           Row("15 read as 3 mm priors on 1,21,6", "table8.3-row15-as-3mm.toml",
               pub=published(1.5, 3.80, 3.82, 3.77, 2.88, 2.56))], REF8,
          "The last row is not Marshall's wording: it weights row 15's points at 3 mm (see the text)."),
    Table("8.4", "Prior-weighted (Bayesian) points",
          [Row("20: 5 mm on the 8 corners", "table8.4-row20.toml", pub=published(1.2, 3.09, 3.10, 3.07, 0.72, 0.86)),
           Row("21: 10 mm on all points", "table8.4-row21.toml", pub=published(1.5, 3.73, 3.74, 3.72, 1.23, 1.44)),
           Row("22: 3 mm on 9,13,10", "table8.4-row22.toml", pub=published(1.6, 4.08, 3.92, 4.38, 2.34, 3.57)),
           Row("23: 3 mm on 14,2,10,16", "table8.4-row23.toml", pub=published(1.7, 4.14, 4.15, 4.13, 3.31, 3.52))], REF8),
    Table("8.5", "Free network (inner constraints)",
          [Row("25: all points", "table8.5-row25.toml", pub=published(0.7, 1.72, 1.73, 1.68, 0.41, 0.73)),
           Row("28: over 9,13,10", "table8.5-row28.toml", pub=published(1.0, 2.49, 2.45, 2.55, 2.08, 3.75)),
           Row("28: σc' of 9,13,10", "table8.5-row28.toml", "subset:datum_points",
               pub=published(None, 0.85, None, None, None, None))], REF8),
    Table("9.2", "Imaging geometry, four photographs (5 m cube, UMK, 1:80, free network)",
          [Row("1 normal, B/D 0.7", "table9.2-1-normal.toml", pub=published(0.7, 0.18, 0.13, 0.25, 0.08, 0.26)),
           Row("2 2 normal + 2 at 120°", "table9.2-2-normal-convergent.toml", pub=published(0.6, 0.15, 0.12, 0.20, 0.06, 0.17)),
           Row("3 convergent 80°", "table9.2-3-convergent-80.toml", pub=published(0.7, 0.14, 0.10, 0.20, 0.03, 0.19)),
           Row("4 convergent 120°", "table9.2-4-convergent-120.toml", pub=published(0.5, 0.11, 0.10, 0.12, 0.02, 0.09)),
           Row("5 convergent 160°", "table9.2-5-convergent-160.toml", pub=published(0.5, 0.11, 0.12, 0.09, 0.03, 0.03))],
          ("9.2", "1 normal, B/D 0.7")),
    Table("9.3", "Number of stations, convergence 90° (free network)",
          [Row(f"m = {m}", f"table9.3-m{m}.toml", pub=p) for m, p in
           ((2, published(0.9, 0.21, 0.19, 0.25, 0.13, 0.20)), (3, published(0.7, 0.16, 0.14, 0.19, 0.06, 0.15)),
            (4, published(0.6, 0.13, 0.12, 0.16, 0.03, 0.13)), (5, published(0.5, 0.12, 0.11, 0.14, 0.03, 0.12)))],
          ("9.3", "m = 2")),
    Table("9.8", "LEP, TEP (base 3,19 XYZ + 21 Z) and free network (IC), convergence 90°",
          [Row("1 LEP", "table9.8-1-tep.toml", "lep", published(0.5, 0.13, 0.11, 0.16, 0.14, 0.23)),
           Row("1 TEP", "table9.8-1-tep.toml", "tep", published(0.8, 0.20, 0.19, 0.23, 0.26, 0.36)),
           Row("1 IC", "table9.3-m4.toml", "tep", published(0.6, 0.13, 0.12, 0.16, 0.03, 0.13)),
           Row("2 LEP", "table9.8-2-tep.toml", "lep", published(0.6, 0.15, 0.13, 0.19, 0.17, 0.28)),
           Row("2 TEP", "table9.8-2-tep.toml", "tep", published(1.0, 0.24, 0.22, 0.27, 0.31, 0.42)),
           Row("2 IC", "table9.3-m3.toml", "tep", published(0.7, 0.16, 0.14, 0.19, 0.06, 0.15)),
           Row("1 LEP, poor base 3,2 + 12 Z", "table9.8-1-tep-poor-base.toml", "lep"),
           Row("1 TEP, poor base 3,2 + 12 Z", "table9.8-1-tep-poor-base.toml", "tep")],
          ("9.8", "1 IC"),
          "The last two rows are not published: Marshall shows the poor base 3,2,12 only for his weak "
          "configuration 5 (LEP 0.41 → 0.40 mm, TEP 0.62 → 1.19 mm)."),
    Table("10.2", "Coal loader, original network, all points (P32, 5 µm)",
          [Row("free network (all)", "table10.2-free-all.toml", pub=published(0.7, 3.59, 3.95, 2.73, 3.54, 2.22)),
           Row("free network (21-24)", "table10.2-free-21-24.toml", pub=published(0.9, 5.00, 5.50, 3.80, 8.76, 5.27)),
           Row("fixed 21,23 + 24 Z", "table10.2-fixed-21-23-24z.toml", pub=published(1.1, 5.82, 6.41, 4.41, 13.71, 7.59)),
           Row("fixed 21,24 + 22 Z", "table10.2-fixed-21-24-22z.toml", pub=published(1.3, 6.92, 7.93, 4.23, 15.76, 6.32)),
           Row("fixed 22,23 + 21 Z", "table10.2-fixed-22-23-21z.toml", pub=published(1.3, 6.87, 7.86, 4.23, 16.19, 6.91)),
           Row("21-24 weighted 5 mm", "table10.2-weighted-21-24.toml", pub=published(1.3, 6.83, 7.36, 5.61, 11.89, 4.55)),
           Row("free (all), wide-base variant", "table10.2-free-all-wide-base.toml",
               pub=published(0.7, 3.59, 3.95, 2.73, 3.54, 2.22))],
          ("10.2", "free network (all)"),
          "The wide-base variant is not Marshall's network: a sensitivity study compared with his free "
          "network row."),
    Table("10.3", "Coal loader, original network, axle points",
          [Row(lbl, f, "subset:axles", pub=published(None, *v[:5]), pub_max=v[5:]) for lbl, f, v in (
              ("free network (all)", "table10.2-free-all.toml", (3.80, 4.09, 3.15, 3.42, 1.89, 3.1, 5.6, 4.1)),
              ("free network (21-24)", "table10.2-free-21-24.toml", (6.09, 6.63, 4.83, 7.83, 3.70, 4.9, 10.3, 6.7)),
              ("fixed 21,23 + 24 Z", "table10.2-fixed-21-23-24z.toml", (6.82, 7.38, 5.56, 10.91, 3.55, 4.8, 13.7, 7.6)),
              ("fixed 21,24 + 22 Z", "table10.2-fixed-21-24-22z.toml", (8.42, 9.64, 5.20, 13.18, 2.97, 6.1, 15.8, 6.3)),
              ("fixed 22,23 + 21 Z", "table10.2-fixed-22-23-21z.toml", (7.89, 9.00, 4.97, 13.33, 3.60, 6.8, 16.2, 6.9)),
              ("21-24 weighted 5 mm", "table10.2-weighted-21-24.toml",
               (8.15, 8.81, 6.57, 11.43, 3.99, 6.3, 15.2, 8.4)))],
          ("10.3", "free network (all)")),
    Table("10.4", "Coal loader, redesigned network (4 convergent stations, 30 points), all points",
          [Row("free network (all)", "table10.4-free-all.toml", pub=published(0.6, 2.71, 2.92, 2.21, 3.06, 1.00)),
           Row("fixed 21,52 + 24 Z", "table10.4-fixed-21-52-24z.toml", pub=published(1.2, 5.50, 6.32, 3.30, 12.07, 6.35))],
          ("10.2", "free network (all)"), "Ratios are to the original network's free solution (table 10.2)."),
    Table("10.5", "Coal loader, redesigned network, axle points",
          [Row("free network (all)", "table10.4-free-all.toml", "subset:axles",
               pub=published(None, 2.71, 2.88, 2.34, 1.00, 0.41), pub_max=(2.8, 3.4, 2.5)),
           Row("fixed 21,52 + 24 Z", "table10.4-fixed-21-52-24z.toml", "subset:axles",
               pub=published(None, 5.50, 6.19, 3.74, 6.00, 1.42), pub_max=(6.3, 9.5, 4.3))],
          ("10.3", "free network (all)"), "Ratios are to the original network's axles (table 10.3)."),
]


# ---------------------------------------------------------------- running the studies
class Runner:
    """Analyses each study once (several rows share one)."""

    def __init__(self, folder: Path = STUDIES):
        self.folder = folder
        self.cache = {}
        self.seconds = {}

    def summary(self, study: str) -> dict:
        if study not in self.cache:
            t = time.perf_counter()
            self.cache[study] = analyse(load_design(self.folder / study)).summary
            self.seconds[study] = time.perf_counter() - t
        return self.cache[study]


def _points(s, source):
    """Per-point (σX, σY, σZ) in mm of the row's points, TEP or LEP, with ids."""
    pre = "lep_" if source == "lep" else ""
    pts = s["points"]
    if source.startswith("subset:"):
        # the subset's ids are not in the summary: find them through the design's targets
        pts = [p for p in pts if p["id"] in s["_subset_ids"][source.split(":", 1)[1]]]
    return np.array([[p[f"{pre}sigma_x_mm"], p[f"{pre}sigma_y_mm"], p[f"{pre}sigma_z_mm"]] for p in pts])


def ours(s: dict, source: str) -> dict:
    """q, sc, sxy, sz, dxy, dz (mm) of a row from the summary."""
    if source == "tep":
        m = {"q": s["q"], "sc": s["sigma_c_mm"], "sxy": s["sigma_xy_mm"], "sz": s["sigma_z_mm"],
             "dxy": s["range_xy_mm"], "dz": s["range_z_mm"]}
    elif source == "lep":
        L = s["limiting"]
        m = {"q": L["sigma_c_mm"] / (s["scale_number"] * s["sigma_image_mm"]), "sc": L["sigma_c_mm"],
             "sxy": L["sigma_xy_mm"], "sz": L["sigma_z_mm"], "dxy": L["range_xy_mm"], "dz": L["range_z_mm"]}
    else:
        b = s["subsets"][source.split(":", 1)[1]]
        m = {"q": b["sigma_c_mm"] / (s["scale_number"] * s["sigma_image_mm"]), "sc": b["sigma_c_mm"],
             "sxy": b["sigma_xy_mm"], "sz": b["sigma_z_mm"], "dxy": b["range_xy_mm"], "dz": b["range_z_mm"],
             "max": tuple(b["max_sigma_mm"])}
    return m


def all_points(s: dict, source: str) -> dict:
    """Marshall's convention: every coordinate of every point, held ones at σ = 0."""
    sig = _points(s, source)
    xy, z = sig[:, :2].ravel(), sig[:, 2]
    return {"q": np.sqrt(np.mean(sig ** 2)) / (s["scale_number"] * s["sigma_image_mm"]),
            "sc": float(np.sqrt(np.mean(sig ** 2))), "sxy": float(np.sqrt(np.mean(xy ** 2))),
            "sz": float(np.sqrt(np.mean(z ** 2))), "dxy": float(np.ptp(xy)), "dz": float(np.ptp(z))}


def has_held(s: dict, source: str) -> bool:
    return not source.startswith("subset:") and s["datum"] != "free" and bool(
        np.any(_points(s, source) == 0.0))


def evaluate(runner: Runner | None = None) -> dict:
    """{(table, row label): {"ours", "all_points", "pub", "pub_max", "study"}} for every row."""
    runner = runner or Runner()
    out = {}
    for t in TABLES:
        for r in t.rows:
            s = runner.summary(r.study)
            if r.source.startswith("subset:") and "_subset_ids" not in s:
                d = load_design(runner.folder / r.study)
                s["_subset_ids"] = {k: {d.targets.ids[i] for i in v} for k, v in d.subsets.items()}
            out[(t.key, r.label)] = {"ours": ours(s, r.source), "pub": r.pub, "pub_max": r.pub_max, "study": r.study,
                                         "all_points": all_points(s, r.source) if has_held(s, r.source) else None}
    return out


# ---------------------------------------------------------------- markdown
def _fixed(v, nd=2):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    return f"{v:.{nd}f}"


def _nd(t):
    return 3 if t.key.startswith("9") else 2


def _flags(o, p, ratio_pub, ratio_ours):
    if p is None:
        return ""
    bad = []
    for k, h in zip(MEASURES, HEAD):
        if p.get(k) and o.get(k) is not None and abs(o[k] / p[k] - 1) > LIMIT:
            bad.append(f"{h} {o[k] / p[k]:.2f}")
    if ratio_pub and ratio_ours and abs(ratio_ours / ratio_pub - 1) > LIMIT:
        bad.append(f"ratio {ratio_ours / ratio_pub:.2f}")
    return ", ".join(bad)


def markdown(results: dict, runner: Runner) -> str:
    lines = ["# Marshall (1989) tables: published and kembla", "",
             ("Generated by `python -m kembla.experiments.marshall_tables`; set-ups and discussion in "
             "docs/marshall-tables.md. Standard errors in mm. *pub* = Marshall, *ours* = kembla's "
             "pre-analysis of `studies/marshall/`. ref = the reference configuration of the ratio columns. "
             f"Flags: measures whose ours/published ratio is off by more than {LIMIT:.0%}, and *ratio* when "
             "the between-configuration ratio is."), ""]
    for t in TABLES:
        nd = _nd(t)
        ref = results[t.ref]
        lines += [f"## Table {t.key}: {t.title}", ""]
        if t.note:
            lines += [t.note, ""]
        hdr = ["configuration"] + [f"pub {h}" for h in HEAD] + [f"ours {h}" for h in HEAD] + \
              ["σc ours/pub", "σc/ref pub", "σc/ref ours", "> 20 %"]
        lines += ["| " + " | ".join(hdr) + " |", "|" + "---|" * len(hdr)]
        for r in t.rows:
            e = results[(t.key, r.label)]
            o, p = e["ours"], e["pub"]
            rp = p["sc"] / ref["pub"]["sc"] if p and ref["pub"] else None
            ro = o["sc"] / ref["ours"]["sc"]
            cells = [r.label] + [_fixed(p.get(k) if p else None, 1 if k == "q" else 2) for k in MEASURES] + \
                    [_fixed(o[k], 2 if k == "q" else nd) for k in MEASURES] + \
                    [_fixed(o["sc"] / p["sc"] if p else None), _fixed(rp), _fixed(ro), _flags(o, p, rp, ro)]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        maxed = [r for r in t.rows if r.pub_max]
        if maxed:
            lines += ["Largest standard errors of the axle points (σX, σY, σZ):", "",
                      "| configuration | pub | ours |", "|---|---|---|"]
            for r in maxed:
                o = results[(t.key, r.label)]["ours"]
                lines.append(f"| {r.label} | {' / '.join(_fixed(v, 1) for v in r.pub_max)} | "
                             f"{' / '.join(_fixed(v, 1) for v in o['max'])} |")
            lines.append("")
        held = [r for r in t.rows if results[(t.key, r.label)]["all_points"] is not None]
        if held:
            lines += [("Rows with held coordinates in Marshall's convention (held coordinates counted with "
                      "σ = 0 in the means and ranges):"), "",
                      "| configuration | " + " | ".join(f"pub {h}" for h in HEAD[1:]) + " | " +
                      " | ".join(f"ours {h}" for h in HEAD[1:]) + " | σc ours/pub | > 20 % |",
                      "|" + "---|" * 13]
            for r in held:
                e = results[(t.key, r.label)]
                a, p = e["all_points"], e["pub"]
                lines.append(f"| {r.label} | " + " | ".join(_fixed(p[k] if p else None) for k in MEASURES[1:]) +
                             " | " + " | ".join(_fixed(a[k], nd) for k in MEASURES[1:]) +
                             f" | {_fixed(a['sc'] / p['sc'] if p else None)} | {_flags(dict(a, q=None), p, None, None)} |")
            lines.append("")
        lines += ["Studies: " + ", ".join(f"`{s}`" for s in dict.fromkeys(r.study for r in t.rows)), ""]
    slow = max(runner.seconds.values())
    lines += [(f"{len(runner.seconds)} studies analysed in {sum(runner.seconds.values()):.2f} s "
              f"(slowest {slow:.2f} s)."), ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, help="write the markdown here (default: print it)")
    args = ap.parse_args(argv)
    runner = Runner()
    text = markdown(evaluate(runner), runner)
    if args.out:
        args.out.write_text(text, encoding="utf-8")
        print(f"wrote {args.out}")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
