"""``kembla study STUDY.toml --out DIR``: the verification loop (docs/study.md).

1. render the images (``render.photographs``, cached), 2. measure them (``measure.run``),
3. adjust them with the study's datum and self-calibration: the measured observations
in the design's network (``adjust.design.design_network``, the builder the design's
pre-analysis uses), adjusted by ``adjust.run.run_adjustment`` (the one function every
input goes through), 4. compare with truth (``experiments.truth_comparison``). Steps
2-4 are ``experiments.measure_adjust.measure_and_adjust``, which Monte Carlo draws
(``experiments.monte_carlo``) run on Dask workers too.

With a cluster (``--scheduler``, or ``--workers`` above 1) steps 1 and 2 run as Dask
tasks, one per image, and the Monte Carlo draws on the same client; the results are
the sequential run's to the bit (docs/study.md: scale-out).

The main run writes ``DIR/adjust/project.toml`` with its inputs as a record: ``kembla
adjust DIR/adjust/project.toml`` reproduces the study's adjustment.
"""

from __future__ import annotations

from contextlib import ExitStack
from dataclasses import replace
from functools import partial
from pathlib import Path

from kembla.adjust.tables import atomic_write_json, atomic_write_text
from kembla.adjust.toml_fields import load_toml

from .measure_adjust import measure_and_adjust, measure_images, write_adjustment_record
from .monte_carlo import dask_client, dask_map, run_draws, wants_cluster
from .study_file import StudyContext, build_context, study_measure_options, study_options


def load_images(folder: Path, ctx: StudyContext) -> dict:
    """The rendered images of the study, read and checked as ``kembla measure`` does."""
    from kembla.measure.run import read_image
    return {i: read_image(folder / f"{i}.png", ctx.image_camera[i]) for i in ctx.image_ids}


def run_study(study_path, out, draws: int | None = None, scheduler: str | None = None, workers: int | None = None,
              progress=lambda *a: None, say=lambda *a: None, report: bool = True, result=None) -> dict:
    """The whole loop; returns the summary written to ``DIR/summary.json``. ``say``
    gets progress and notes, ``result`` the summary lines (default: ``say``).

    With ``scheduler`` or more than one of ``workers`` (``monte_carlo.wants_cluster``)
    the images are rendered and measured as Dask tasks, one per image, on that cluster,
    and the Monte Carlo draws run on the same client; otherwise they are rendered and
    measured here, and only the draws start a cluster (docs/study.md: scale-out)."""
    import time
    from kembla.adjust.results_files import build_results, write_results
    from kembla.measure.run import observations_csv
    result = result or say
    from kembla.render.photographs import render_study
    t0 = time.perf_counter()
    out = Path(out)
    study_path = Path(study_path)
    doc = load_toml(study_path)
    if "block" in doc:   # an aerial block study: simulated, every method (docs/aerial.md)
        from .block_study import run_block_study
        if wants_cluster(scheduler, workers):
            say("  note: a block study runs in this process; --scheduler and --workers are not used")
        return run_block_study(study_path, out, say=say, result=result, draws=draws)
    if "space" in doc:   # a space-photography study: simulated, the bundle methods (docs/space.md)
        from .space_study import run_space_study
        if wants_cluster(scheduler, workers):
            say("  note: a space study runs in this process; --scheduler and --workers are not used")
        return run_space_study(study_path, out, say=say, result=result, draws=draws)
    if "monitoring" in doc:   # a two-epoch monitoring study: rendered, compared (docs/deformation.md)
        from .monitoring_study import run_monitoring_study
        if wants_cluster(scheduler, workers) or draws:
            say("  note: a monitoring study runs in this process; --draws, --scheduler and --workers are not used")
        return run_monitoring_study(study_path, out, say=say, result=result, progress=progress)
    opts = study_options(study_path, doc)
    study_measure_options(study_path, doc)  # a bad [measure] field fails before anything is rendered
    draws = opts["draws"] if draws is None else draws
    say(f"kembla study: {study_path.name}")
    with ExitStack() as stack:
        cluster = task_map = None
        if wants_cluster(scheduler, workers):
            cluster = stack.enter_context(dask_client(scheduler, workers or 1))
            say(f"  rendering and measuring the images on {cluster[1]}")
            task_map = partial(dask_map, cluster[0])
        info = render_study(study_path, out / "render", progress=progress, task_map=task_map)
        t_render = time.perf_counter() - t0
        ctx = build_context(study_path, out / "render")
        images = load_images(out / "render" / "images", ctx)
        t1 = time.perf_counter()
        measured = measure_images(ctx, images, task_map=task_map)
        atomic_write_text(out / "measure" / "observations.csv", observations_csv(measured[0]))
        atomic_write_json(out / "measure" / "summary.json", measured[1])
        say("  measured: " + ", ".join(f"{i} {v['matched']}" for i, v in measured[1].items()) + " targets identified")
        res = measure_and_adjust(ctx, images, measured=measured)
        write_adjustment_record(out / "adjust", ctx, res.adjustment)
        write_results(build_results(res.adjustment.result), out / "adjust")
        s = res.summary
        s["timing_s"] = {"render": t_render, "measure_adjust_compare": time.perf_counter() - t1}
        s["render"] = {k: v for k, v in info.items() if k != "radiance_files"}
        result(f"  {s['n_observations']} observations of {s['n_points']} points in {s['n_images']} images; "
               f"sigma0 = {s['sigma0']:.3f}, image sigma {s['image_sigma_px']['a_posteriori_rms']:.4f} px "
               f"a posteriori (RMS)")
        result("  RMSE x/y/z = " + "/".join(f"{s['rmse_mm'][a]:.4f}" for a in "xyz") + " mm against sigma "
               + "/".join(f"{s['mean_sigma_mm'][a]:.4f}" for a in "xyz") + f" mm; mean NEES {s['mean_nees']:.2f} "
               f"[{s['mean_nees_interval'][0]:.2f}, {s['mean_nees_interval'][1]:.2f}], "
               f"coverage {100 * s['coverage_95']:.1f} %")
        if opts["aerial_methods"]:
            from .triangulation import study_methods
            s["aerial_methods"] = study_methods(ctx, res, opts["aerial_methods"], result)
        variants = {}
        if opts["compare_eccentricity_correction"]:
            flipped = replace(ctx.measure, correct_eccentricity=not ctx.measure.correct_eccentricity)
            alt = measure_and_adjust(ctx, images, flipped,
                                     measured=measure_images(ctx, images, flipped, task_map=task_map))
            tag = "with_eccentricity_correction" if flipped.correct_eccentricity else "without_eccentricity_correction"
            variants[tag] = {k: alt.summary[k] for k in ("sigma0", "rmse_mm", "mean_sigma_mm", "mean_nees",
                                                         "coverage_95", "verdict", "error_budget", "io_z_scores")}
            s["variants"] = variants
            result(f"  {tag.replace('_', ' ')}: RMSE x/y/z = "
                   + "/".join(f"{alt.summary['rmse_mm'][a]:.4f}" for a in "xyz")
                   + f" mm, mean NEES {alt.summary['mean_nees']:.2f}")
        mc = None
        if draws:
            mc = run_draws(ctx, info["radiance_files"], out / "draws", draws, scheduler, workers, progress, say, result,
                           cluster=cluster)
            s["monte_carlo"] = mc["summary"]
    s["timing_s"]["total"] = time.perf_counter() - t0
    if report:
        from .report import write_report
        t2 = time.perf_counter()
        write_report(out / "report.html", ctx, res, mc, out)
        s["timing_s"]["report"] = time.perf_counter() - t2
    atomic_write_json(out / "summary.json", s)
    result(f"  verdict: {s['verdict']}")
    return s
