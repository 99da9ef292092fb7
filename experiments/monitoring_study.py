"""``kembla study MONITORING.toml --out DIR``: a rendered two-epoch monitoring study
(docs/deformation.md, "A rendered monitoring study").

A study file with a ``[monitoring]`` table (``experiments.monitoring_schema``) is a
design with ``[[deformation]]`` models and a ``[render]`` section. The run:

1. the design's pre-analysis (``adjust.design.preanalysis.analyse``) gives the chosen
   model's minimum detectable deformation d_min = a_min g (Marshall 1989 eq. 6.33);
2. epoch 1 is rendered as designed (on the mesh epoch 2 uses, ``zero_field``), epoch 2
   deformed by k · a_min · g (``adjust.design.deformed.deformed_design``: a smooth
   model's ``field``, or for a rigid group a ``patch_field`` of its targets), each with
   its own render seed, so the photographs have independent noise;
3. each epoch is measured and adjusted on its own, with its own self-calibration, as
   ``kembla study`` does (``experiments.measure_adjust``), its errors against its own
   truth (epoch 2: the moved targets);
4. the epochs are compared (``adjust.congruency``: the global test and ``localise``),
   and the localisation is judged against the true deformation
   (``experiments.monitoring_truth``).

Writes ``DIR/epoch1/`` and ``DIR/epoch2/`` (``render/``, ``measure/observations.csv``
and each epoch's ``summary.json``), ``DIR/summary.json`` and ``DIR/report.html``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from kembla.adjust.errors import InputError
from kembla.adjust.tables import atomic_write_json, atomic_write_text
from kembla.adjust.toml_fields import load_toml
from kembla.adjust.units import mm_per_unit

from .monitoring_schema import MonitoringOptions, monitoring_options

#: what an epoch's summary.json keeps of the ordinary study's summary
EPOCH_FIGURES = ("sigma0", "image_sigma_px", "iterations", "converged", "redundancy", "n_observations", "n_points",
                 "n_images", "datum", "rmse_mm", "mean_sigma_mm", "mean_nees", "mean_nees_interval", "coverage_95",
                 "verdict")


@dataclass
class Deformation:
    """Epoch 2's deformation: the model, its design sensitivity, the scale applied
    (k a_min), the field rendered, the mesh edge both epochs share and the true
    displacement of every target (n, 3, object units)."""

    model: object
    sensitivity: dict
    scale: float
    field: object
    max_edge: float
    at_targets: np.ndarray


def chosen_sensitivity(path, analysis, name: str) -> dict:
    """The pre-analysis' sensitivity entry of the model ``name``; refuses one the
    design cannot detect."""
    entry = next(m for m in analysis.summary["sensitivity"]["models"] if m["name"] == name)
    if not entry["detectable"]:
        raise InputError(f"{path}: [monitoring] field 'model': deformation '{name}' has no minimum detectable "
                         f"deformation in this design ({entry.get('note', 'not detectable')})")
    return entry


def epoch2_deformation(design, entry: dict, opts: MonitoringOptions) -> Deformation:
    """The field of k · a_min · g: the model's own field for a smooth model, a patch
    field of the group's targets for a rigid motion (plates of ``patch_reach`` target
    diameters); the mesh edge is the one the field needs, for both epochs."""
    from kembla.adjust.design.deformed import patch_field
    model = next(m for m in design.deformations if m.name == opts.model)
    t = design.targets
    a = opts.k * float(entry["a_min"])
    if model.smooth and getattr(model, "points", None) is None:   # a field of space (a beam of named points is not)
        def field(xyz, model=model, a=a):
            return a * model.field(xyz)
        max_edge = 0.5 * t.diameter
    else:
        g = model.at_points(t.ids, t.xyz)
        on = np.any(g != 0.0, axis=1)   # the group's plates, even when k = 0 moves them by nothing
        u = a * g
        field = patch_field(t.xyz[on], u[on], reach=opts.patch_reach * t.diameter, diameter=t.diameter)
        max_edge = min(0.5 * t.diameter, field.max_edge)
    return Deformation(model, entry, a, field, max_edge, np.asarray(field(t.xyz), float))


@dataclass
class EpochRun:
    """One epoch: its render seed, its (deformed) design, the study's result of its
    photographs and the time each step took."""

    seed: int
    design: object
    result: object      # experiments.measure_adjust.RunResult
    timing_s: dict


def run_epoch(study_path: Path, design, settings, seed: int, folder: Path, say, progress) -> EpochRun:
    """Render ``design`` with the render ``seed`` into ``folder/render``, measure and
    adjust the photographs as ``kembla study`` does, compare with this epoch's truth."""
    from kembla.measure.run import observations_csv
    from kembla.render.photographs import render_design
    from .measure_adjust import measure_and_adjust, measure_images
    from .study import load_images
    from .study_file import build_context
    t0 = time.perf_counter()
    render_design(design, replace(settings, seed=int(seed)), folder / "render", progress=progress, where=study_path)
    t1 = time.perf_counter()
    ctx = build_context(study_path, folder / "render")
    ctx.truth_xyz = np.asarray(design.targets.xyz, float).copy()   # the file's design is epoch 1's
    ctx.seed = int(seed)
    images = load_images(folder / "render" / "images", ctx)
    measured = measure_images(ctx, images)
    atomic_write_text(folder / "measure" / "observations.csv", observations_csv(measured[0]))
    say(f"  {folder.name}: measured " + ", ".join(f"{i} {v['matched']}" for i, v in measured[1].items())
        + " targets identified; adjusting")
    res = measure_and_adjust(ctx, images, measured=measured)
    timing = {"render": t1 - t0, "measure_adjust_compare": time.perf_counter() - t1}
    atomic_write_json(folder / "summary.json", {**res.summary, "render_seed": int(seed), "timing_s": timing})
    return EpochRun(int(seed), design, res, timing)


def epoch_figures(run: EpochRun, design_sigma_px: float) -> dict:
    """What the monitoring summary reports of one epoch, with its a posteriori image
    sigma over the design's (above 1: the design's d_min is optimistic by that factor)."""
    s = run.result.summary
    ratio = s["image_sigma_px"]["a_posteriori_rms"] / design_sigma_px
    return {"render_seed": run.seed, **{k: s[k] for k in EPOCH_FIGURES if k in s},
            "image_sigma_over_design": float(ratio), "timing_s": run.timing_s}


def design_sigma_px(design) -> float:
    """The design's image precision in pixels (the mean over its cameras)."""
    return float(np.mean([c.sigma_px for c in design.cameras.values()]))


def compare_epochs(runs: list, opts: MonitoringOptions, scale: bool):
    """(localisation, global test of every common point, test with the stable points
    as datum) of the two epochs' adjusted points (``experiments.deformation_command``)."""
    from kembla.adjust.congruency import epoch_from_result
    from .deformation_command import compare_epochs as compare
    from .deformation_command import check_held, shared_control_warning
    results = [r.result.adjustment.result for r in runs]
    for r in results:
        check_held(r, runs[0].design.path)
    e1, e2 = (epoch_from_result(r) for r in results)
    warnings = shared_control_warning(*results, set(e1.point_ids) & set(e2.point_ids))
    try:
        return compare(e1, e2, alpha=opts.alpha, variance=opts.variance, scale=scale, point_test=True), e1, warnings
    except ValueError as exc:   # too few common points, a scale the epochs cannot compare
        raise InputError(f"{runs[0].design.path}: the epochs cannot be compared: {exc}") from None


def predicted(analysis, design, deformation: Deformation, opts: MonitoringOptions) -> dict:
    """The outcome the design predicts (``monitoring_truth.expected_outcome``) for the
    deformation applied, with the design's Q_dd = 2 Q_X."""
    from .monitoring_truth import expected_outcome
    net = analysis.net
    where = {p: k for k, p in enumerate(design.targets.ids)}
    rows = np.array([where[p] for p in net.point_ids])
    Q_dd = 2.0 * analysis.cofactors.joint(np.arange(net.n_points))
    f = 2.0 * analysis.solution.redundancy if opts.variance == "pooled" else np.inf
    return expected_outcome(net.point_ids, analysis.truth.xyz, Q_dd, deformation.at_targets[rows], opts.alpha, f,
                            design.sensitivity.scale)


def model_figures(deformation: Deformation, opts: MonitoringOptions, design) -> dict:
    e = deformation.sensitivity
    return {"name": e["name"], "kind": e["kind"], "k": opts.k, "a_min": e["a_min"], "scale": deformation.scale,
            "lambda0": e["lambda0"], "h": e["h"], "d_min_max_mm": e["d_min_max_mm"],
            "d_min_max_point": e["d_min_max_point"],
            "applied_max_mm": float(np.linalg.norm(deformation.at_targets, axis=1).max() * mm_per_unit(design.units)),
            "design_sigma_px": {cid: c.sigma_px for cid, c in design.cameras.items()},
            "test": {"alpha": opts.alpha, "variance": opts.variance, "scale": design.sensitivity.scale}}


def run_monitoring_study(study_path, out, say=lambda *a: None, result=None, progress=lambda *a: None) -> dict:
    """The whole monitoring study (module docstring); returns the summary written to
    ``DIR/summary.json``. ``say`` gets progress and notes, ``result`` the result lines."""
    from kembla.adjust.design.deformed import deformed_design, zero_field
    from kembla.adjust.design.design_file import load_design
    from kembla.adjust.design.preanalysis import analyse
    from kembla.render.photographs import load_settings
    from .deformation_report import analysis_summary
    from .monitoring_report import write_monitoring_report
    from .monitoring_truth import expected_found, localisation_against_truth, truth_in_datum
    result = result or say
    t0 = time.perf_counter()
    study_path, out = Path(study_path), Path(out)
    doc = load_toml(study_path)
    design = load_design(study_path)
    settings = load_settings(study_path)
    opts = monitoring_options(study_path, doc, design, settings.seed)
    say(f"kembla study: {study_path.name} (monitoring: '{opts.model}' x {opts.k:g} in epoch 2)")
    analysis = analyse(design)
    deformation = epoch2_deformation(design, chosen_sensitivity(study_path, analysis, opts.model), opts)
    t_pre = time.perf_counter() - t0
    mm = mm_per_unit(design.units)
    say(f"  pre-analysis: d_min of '{opts.model}' {deformation.sensitivity['d_min_max_mm']:.3f} mm at "
        f"{deformation.sensitivity['d_min_max_point']} (a_min {deformation.sensitivity['a_min']:.4g}); epoch 2 moves "
        f"{int(np.any(deformation.at_targets != 0, axis=1).sum())} targets by up to "
        f"{np.linalg.norm(deformation.at_targets, axis=1).max() * mm:.3f} mm")
    epochs = [deformed_design(design, zero_field, deformation.max_edge),
              deformed_design(design, deformation.field, deformation.max_edge)]
    runs = []
    for k, (d, seed) in enumerate(zip(epochs, opts.seeds)):  # the two epochs
        say(f"  epoch {k + 1}: rendering (seed {seed})")
        runs.append(run_epoch(study_path, d, settings, seed, out / f"epoch{k + 1}", say, progress))
    say("  comparing the epochs")
    t2 = time.perf_counter()
    (loc, initial, stable), e1, warnings = compare_epochs(runs, opts, design.sensitivity.scale)
    for line in warnings:
        say(f"  {line}")
    comparison = analysis_summary(loc, initial, stable, units=design.units, mm=mm,
                                  options={"alpha": opts.alpha, "variance": opts.variance,
                                           "scale_is_datum": design.sensitivity.scale, "point_test": True})
    truth = {str(p): u for p, u in zip(design.targets.ids, deformation.at_targets)}
    expected = predicted(analysis, design, deformation, opts)
    in_datum = truth_in_datum(truth, stable, e1, design.sensitivity.scale)
    s = {"name": design.name, "kind": "monitoring", "model": model_figures(deformation, opts, design),
         "epochs": [epoch_figures(r, design_sigma_px(design)) for r in runs], "comparison": comparison,
         "truth": localisation_against_truth(loc, in_datum, mm, expected_found(expected), truth),
         "predicted": expected, "warnings": warnings}
    report_lines(s, result)
    xyz = np.array([e1.xyz[e1.point_ids.index(p)] for p in stable.point_ids])
    true_mm = np.array([truth[p] for p in stable.point_ids]) * mm
    write_monitoring_report(out, s, xyz, true_mm)
    s["timing_s"] = {"preanalysis": t_pre, "epochs": [r.timing_s for r in runs],
                     "compare_report": time.perf_counter() - t2, "total": time.perf_counter() - t0}
    atomic_write_json(out / "summary.json", s)
    return s


def report_lines(s: dict, result) -> None:
    """The result lines of the console."""
    for k, e in enumerate(s["epochs"]):
        result(f"  epoch {k + 1}: sigma0 = {e['sigma0']:.3f}, image sigma {e['image_sigma_px']['a_posteriori_rms']:.4f}"
               f" px a posteriori (RMS), mean NEES {e['mean_nees']:.2f}")
        if e["image_sigma_over_design"] > 1.0:
            result(f"  note: epoch {k + 1}'s image sigma is {e['image_sigma_over_design']:.2f} x the design's: "
                   f"the design's d_min is optimistic by that factor")
    g = s["comparison"]["initial_test"]
    result(f"  global test of {g['points']} points: T = {g['T']:.3f} against {g['critical']:.3f} (h {g['h']}, "
           f"p {g['p']:.3g}): " + ("the epochs differ" if g["rejected"] else "congruent"))
    t = s["truth"]
    result(f"  moved targets found: {len(t['found'])} of {len(t['moved'])}"
           + (f" (missed {', '.join(t['missed'])})" if t["missed"] else "")
           + (f" (not adjusted in both epochs: {', '.join(t['not_adjusted'])})" if t["not_adjusted"] else "")
           + f"; stable targets flagged: {len(t['false_flags'])}"
           + (f" ({', '.join(t['false_flags'])})" if t["false_flags"] else ""))
    for r in t["points"]:
        result(f"  {r['id']}: displacement " + "/".join(f"{x:.3f}" for x in r["estimated_mm"]) + " mm, true "
               + "/".join(f"{x:.3f}" for x in r["true_mm"]) + f" mm; {r['quadratic']:.2f} against "
               f"{t['chi2_95']:.2f}: " + ("inside" if r["within_95"] else "outside") + " its 95 % ellipsoid")
    p = s["predicted"]
    result(f"  verdict: {'holds' if t['holds'] else 'does not hold'} (the design predicts it in about "
           f"{100 * p['holds']:.0f} % of surveys)")
