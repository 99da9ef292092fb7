"""The ``kembla`` command line.

Subcommands: ``adjust`` (bundle adjustment of a project file), ``design`` (network
design and pre-analysis), ``render``, ``measure``, ``study`` (the whole verification
loop), ``demo`` (the study ``studies/cube-ring.toml``), ``deformation`` (two epochs
compared, ``experiments.deformation_command``) and ``camera convert`` (one camera model
fitted to another, ``experiments.camera_command``).

Bad input gives one line on stderr naming file, field and problem, and exit status 2;
nothing is written unless the whole computation succeeded.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .console import Console


def _adjust(args) -> int:
    from kembla.adjust.project_file import load_project
    from kembla.adjust.results_files import build_results, write_results
    from kembla.adjust.run import adjust_project, describe_sigma_factors

    if args.compare_models:
        from .compare_models_command import compare_models_main
        status = compare_models_main(args.project, args.compare_models, Path(args.out), args.quiet, args.shown_out)
        if status == 2:  # its one line is printed; no output folder
            from kembla.adjust.errors import InputError
            raise InputError("")
        return status
    project = load_project(args.project)
    console = Console(args.quiet)
    say = console.info
    say(f"kembla adjust: {project.net.n_images} images, {project.net.n_points} points, "
        f"{len(project.net.obs_point)} image observations")
    for line in project.warnings:
        console.warn(f"  {line}")
    result = adjust_project(project, log=lambda line: (console.warn if line.startswith("warning:") else say)(f"  {line}"))
    res = build_results(result, project.frame)
    sol, comp = result.solution, result.variance_components
    if args.pictures:   # before the files: summary.json comes last, when everything is there
        from kembla.experiments.adjust_plots import draw_all
        pics = draw_all(sol, args.out, result.reliability, result.rejected, comp)
        say(f"  pictures: {', '.join(p.name for p in pics)}")
    write_results(res, args.out)
    if args.colmap:
        _write_colmap(result, args, console, project.image_paths)
    s = res.summary
    line = (f"  {'converged' if sol.converged else 'NOT converged'} in {sol.iterations} iterations; "
            f"sigma0 = {s['sigma0']:.4f}, image sigma {s['image_sigma_px']['a_posteriori_rms']:.4f} px "
            f"a posteriori ({s['image_sigma_px']['a_priori_rms']:.4g} px a priori, RMS), redundancy {s['redundancy']}")
    (console.result if sol.converged else console.warn)(line)
    for cam in s["cameras"]:
        p, sg = cam["parameters"], cam["sigmas"]
        estimated = ", ".join(f"{n} = {p[n]:.6g} ± {sg[n]:.2g}" for n in sg)
        console.result(f"  camera {cam['id']}: {estimated or 'interior orientation held (no parameter free)'}")
    for g in s["model_selection"]["groups"]:
        verdict = "significant" if g["significant"] else "not significant"
        console.result(f"  camera {g['camera']}: {g['group']} ({' '.join(g['parameters'])}) F = {g['F']:.3g}, "
                       f"{verdict} (F({g['dof'][0]}, {g['dof'][1]}) critical {g['critical']:.3g})")
    for line in s["model_selection"]["over_parameterised"]:
        console.result(f"  {line}")
    _warn_failed_tests(s, console.warn)
    if comp is not None:
        console.result(f"  variance components ({'converged' if comp.converged else 'NOT converged'}, "
            f"{comp.iterations} iterations): {describe_sigma_factors(comp)}")
        big = s["variance_components"]["against_a_priori_weights"]["largest_interior"]
        if big and abs(big["shift_sigma"]) > 3:
            console.warn(f"  warning: the estimated weights move {big['parameter']} of camera {big['camera']} by "
                f"{big['shift_sigma']:+.1f} sigma from its value with the a priori weights: the functional model "
                "misses something these data contain (docs/variance-components.md)")
    say(f"  wrote {args.shown_out}/summary.json and tables")
    return 0 if sol.converged else 1


def _write_colmap(result, args, console, image_paths: dict) -> None:
    """DIR/colmap/: the adjusted network as COLMAP's text model (docs/colmap-export.md),
    each image named by its path in the [images] file (COLMAP finds the photographs by
    it, relative to its image folder), by its id where it has none or the path cannot be
    a COLMAP name (white space)."""
    from kembla.adjust.colmap_text import write_colmap_text
    names = {i: p for i, p in image_paths.items() if not any(ch.isspace() for ch in p)}
    if len(names) < len(image_paths):
        console.warn(f"  warning: colmap: {len(image_paths) - len(names)} image path(s) hold white space, which "
                     "COLMAP's names cannot: those images are named by their ids")
    if len(set(names.values())) < len(names):
        names = {}
    errors = write_colmap_text(Path(args.out) / "colmap", result.network, result.state, image_names=names or None)
    from .camera_command import LARGE_MAPPING_ERROR_PX
    for label, e in errors.items():
        how = "exactly" if e["exact"] else f"converted, mapping error {e['max_error_px']:.3g} px max"
        console.info(f"  colmap: camera {label} as {e['colmap_model']} ({how})")
        if not e["exact"] and e["max_error_px"] > LARGE_MAPPING_ERROR_PX:
            console.warn(f"  warning: COLMAP's {e['colmap_model']} does not represent camera {label}: its rays land up to "
                f"{e['max_error_px']:.3g} px from their pixels")


def _warn_failed_tests(s: dict, say):
    """Control points and auxiliary observations are tested, never rejected: say which fail."""
    rel = s.get("reliability", {})
    for bad in rel.get("control", {}).get("above_boundary", []):
        say(f"  warning: control point {bad['point']} fails the test ({bad['statistic']:.2f} > "
            f"{rel['boundary']:.2f}); control is tested, not rejected: check its coordinates")
    for name, grp in rel.get("auxiliary", {}).items():
        for bad in grp["above_boundary"]:
            say(f"  warning: {name} observation {bad['id']} fails the test ({bad['statistic']:.2f} > "
                f"{rel['boundary']:.2f}); it is tested, not rejected: check it")


def _design(args) -> int:
    from pathlib import Path

    from kembla.adjust.design.design_file import load_design
    from kembla.adjust.design.preanalysis import analyse
    from kembla.adjust.tables import atomic_write_json

    console = Console(args.quiet)
    say = console.info
    design = load_design(args.design)
    say(f"kembla design: {design.name}: {len(design.targets.ids)} targets, {len(design.stations)} stations")
    t0 = time.perf_counter()
    result = analyse(design)
    s = result.summary
    say("  visibility: " + ", ".join(f"{k} {v}" for k, v in s["visibility"]["reasons"].items() if v))
    say(f"  {s['n_targets_adjusted']} targets in two or more images, {s['n_observations']} observations; "
        f"datum {s['datum']}")
    console.result(f"  sigma_c = {s['sigma_c_mm']:.4g} mm (XY {s['sigma_xy_mm']:.4g}, Z {s['sigma_z_mm']:.4g}), "
        f"q = {s['q']:.2f}, 1 : {s['proportional_precision']:,.0f}; limiting error propagation "
        f"sigma_c = {s['limiting']['sigma_c_mm']:.4g} mm")
    from kembla.experiments.design_sensitivity import sensitivity_lines
    for line in sensitivity_lines(s.get("sensitivity")):
        console.result(line)
    out = Path(args.out)
    if args.optimise:
        from kembla.adjust.design.optimise import optimise
        s["optimised"] = optimise(design, say)
    pictures = []
    if not args.no_pictures:
        from kembla.experiments.design_plots import draw_all
        pictures = draw_all(design, result, out)
    s["pictures"] = [str(p.name) for p in pictures]
    s["timing_s"] = time.perf_counter() - t0
    atomic_write_json(out / "summary.json", s)
    say(f"  wrote {args.shown_out}/summary.json" + (f" and {len(pictures)} pictures" if pictures else ""))
    return 0


def _render(args) -> int:
    from kembla.render.photographs import render_study

    console = Console(args.quiet)
    t0 = time.perf_counter()
    info = render_study(args.study, args.out, args.noiseless, console.progress)
    console.result(f"kembla render: {info['images']} images with {info['variant']} in "
                   f"{time.perf_counter() - t0:.1f} s; wrote {args.shown_out}/images, truth/")
    return 0


def _measure(args) -> int:
    from kembla.measure.run import run_measure

    console = Console(args.quiet)
    failures = run_measure(args.measure, args.out, console.progress, console.warn)
    console.result(f"kembla measure: wrote {args.shown_out}/observations.csv and summary.json")
    return 2 if failures else 0


def demo_study() -> Path:
    from kembla.shipped import shipped_path
    return shipped_path("studies", "cube-ring.toml")


def _study(args) -> int:
    from kembla.experiments.study import run_study
    console = Console(args.quiet)
    study = getattr(args, "study", None) or demo_study()
    if not Path(study).exists():
        from kembla.adjust.errors import InputError
        raise InputError(f"{study}: study file not found")
    if args.scheduler:
        from kembla.experiments.monte_carlo import check_scheduler
        check_scheduler(args.scheduler)
    s = run_study(study, args.out, args.draws, args.scheduler, args.workers, console.progress, console.info,
                  result=console.result)
    console.info(f"  wrote {args.shown_out}/report.html and summary.json in {s['timing_s']['total'] + s['timing_s'].get('report', 0):.1f} s")
    return 0


# caches a rerun into the same --out reuses: the noiseless renders and the Monte Carlo draws
CACHES = {"render": ("cache",), "study": ("render/cache", "draws", "epoch1/render/cache", "epoch2/render/cache"),
          "demo": ("render/cache", "draws")}


def _run_staged(args) -> int:
    """Run the command into a staging folder that replaces --out only when it succeeds
    (``experiments.output_folder``)."""
    from kembla.adjust.tables import INPUTS_READ
    from .output_folder import staged_output
    INPUTS_READ.clear()  # an earlier in-process run's inputs are not this one's
    args.shown_out = args.out
    with staged_output(args.out, CACHES.get(args.command, ())) as stage:
        args.out = str(stage)
        return args.func(args)


def _argument_problem(args) -> str | None:
    """What is wrong with the command-line arguments, in one line, or None."""
    if getattr(args, "draws", None) is not None and args.draws < 0:
        return "--draws must be >= 0"
    if getattr(args, "draws", None) == 1:
        return "--draws: a Monte Carlo needs at least 2 draws (0 for none), got 1"
    if getattr(args, "alpha", None) is not None and not 1e-10 <= args.alpha <= 0.5:
        return f"--alpha must lie in [1e-10, 0.5], got {args.alpha:g}"
    if getattr(args, "workers", None) is not None and args.workers < 1:
        return f"--workers must be at least 1, got {args.workers}"
    if getattr(args, "compare_models", None):
        from kembla.adjust.errors import InputError
        from .compare_models_command import parse_models
        try:
            args.compare_models = parse_models(args.compare_models)
        except InputError as exc:
            return str(exc)
    return None


def _add_memory_limit(p) -> None:
    """``--memory-limit GB``: the memory a run may plan to use (``adjust.size_limits``)."""
    p.add_argument("--memory-limit", type=float, metavar="GB",
                   help="refuse a run whose estimated memory exceeds GB gigabytes (default: the environment "
                        "variable KEMBLA_MEMORY_LIMIT_GB, else half the physical memory)")


def _add_threads(p) -> None:
    """``--threads N``: the BLAS threads of the run (``adjust.blas_threads``)."""
    p.add_argument("--threads", type=int, metavar="N",
                   help="BLAS threads for the whole run (default: one for an adjustment of fewer than "
                        "2,000 camera unknowns, else the BLAS library's own choice)")


def _camera(argv) -> int:
    """``kembla camera convert ...`` (``experiments.camera_command``)."""
    if argv[:1] != ["convert"]:
        got = f"'{argv[0]}'" if argv else "none"
        print(f"kembla camera: error: a subcommand is needed: convert (got {got}; see kembla camera convert --help)",
              file=sys.stderr)
        return 2
    from .camera_command import camera_convert
    return camera_convert(argv[1:])


class _Parser(argparse.ArgumentParser):
    """argparse, with a bad argument in kembla's one line (the usage is for --help)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def main(argv=None) -> int:
    parser = _Parser(
        prog="kembla",
        description="Photogrammetric network precision checked against truth: network design, "
                    "rendering, measurement, self-calibrating bundle adjustment and verification studies.")
    from kembla import __version__
    parser.add_argument("--version", action="version", version=f"kembla {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("adjust", help="self-calibrating bundle adjustment of a project file",
                       description="Adjust PROJECT.toml (docs/project-file.md) and write "
                                   "summary.json and CSV tables to DIR (docs/files.md).")
    p.add_argument("project", metavar="PROJECT.toml")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--pictures", action="store_true",
                   help="also draw residuals.png (and variance_components.png) into DIR")
    p.add_argument("--compare-models", metavar="MODELS",
                   help="adjust the same observations with each camera model of the comma-separated list "
                        "(fraser, aicon, opencv, opencv_fisheye, bal) and print one table (docs/model-selection.md)")
    p.add_argument("--colmap", action="store_true",
                   help="also write the adjusted network as COLMAP's text model into DIR/colmap")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr (results, warnings and failures are still printed)")
    p.set_defaults(func=_adjust)
    p = sub.add_parser("design", help="network design and pre-analysis of a design file",
                       description="Plan a network from DESIGN.toml (docs/design-file.md): visibility, "
                                   "simulated observations, expected precision, pictures.")
    p.add_argument("design", metavar="DESIGN.toml")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--optimise", action="store_true",
                   help="choose the fewest candidate stations that meet the precision criterion")
    p.add_argument("--no-pictures", action="store_true", help="skip the plots")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr (results, warnings and failures are still printed)")
    p.set_defaults(func=_design)
    p = sub.add_parser("render", help="render the photographs and truth of a study",
                       description="Render STUDY.toml (a design file with a [render] section, docs/render.md): "
                                   "16-bit PNG images, truth/cameras.json and truth/targets.csv.")
    p.add_argument("study", metavar="STUDY.toml")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--noiseless", action="store_true", help="no sensor noise")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr (results, warnings and failures are still printed)")
    p.set_defaults(func=_render)
    p = sub.add_parser("measure", help="find, centre and identify targets in images",
                       description="Measure the images named by MEASURE.toml (docs/measure.md): "
                                   "observations.csv and summary.json.")
    p.add_argument("measure", metavar="MEASURE.toml")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr (results, warnings and failures are still printed)")
    p.set_defaults(func=_measure)
    for name in ("study", "demo"):
        if name == "study":
            p = sub.add_parser("study", help="the verification loop: render, measure, adjust, compare with truth",
                               description="Run STUDY.toml (docs/study.md): render (cached), measure, adjust and "
                                           "compare with truth; write report.html and summary.json to DIR.")
            p.add_argument("study", metavar="STUDY.toml")
            p.add_argument("--out", required=True, metavar="DIR")
        else:
            p = sub.add_parser("demo", help="the built-in small study (studies/cube-ring.toml)",
                               description="Run the demo study studies/cube-ring.toml: a few hundred targets on a "
                                           "cube, eight convergent stations, self-calibration, free network.")
            p.add_argument("--out", default="out/demo", metavar="DIR", help="default: out/demo")
        p.add_argument("--draws", type=int, default=None, metavar="N",
                       help="Monte Carlo: N draws, each rendered anew with its own sensor noise (default: the study's [study] draws)")
        p.add_argument("--scheduler", metavar="ADDRESS", help="render and measure the images and run the draws "
                                                              "on this Dask scheduler (default: the images in this "
                                                              "process, the draws on a local cluster)")
        p.add_argument("--workers", type=int, metavar="N", help="workers of the local cluster (default: one per core "
                                                                "for the draws); above 1 the images are rendered and "
                                                                "measured on it too")
        p.add_argument("--quiet", action="store_true", help="no progress on stderr (results, warnings and failures are still printed)")
        p.set_defaults(func=_study)
    from .deformation_command import add_parser as add_deformation_parser
    add_deformation_parser(sub)
    sub.add_parser("camera", help="camera models: 'kembla camera convert SOURCE --to MODEL' fits one model to "
                                  "another (kembla camera convert --help)", add_help=False)
    for name, p in sub.choices.items():
        if name == "camera":
            continue
        _add_memory_limit(p)
        if name in ("adjust", "design", "study", "demo", "deformation"):
            _add_threads(p)
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["camera"]:
        return _camera(argv[1:])
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    problem = _argument_problem(args)
    if problem:
        print(f"kembla {args.command}: error: {problem}", file=sys.stderr)
        return 2
    from kembla.adjust.blas_threads import set_threads
    from kembla.adjust.errors import AdjustmentError, InputError
    try:
        from kembla.adjust.size_limits import set_memory_limit_gb
        set_memory_limit_gb(args.memory_limit)  # on every run: an earlier in-process run's limit must not linger
        set_threads(getattr(args, "threads", None))
        return _run_staged(args)
    except (InputError, AdjustmentError) as exc:
        if str(exc):  # empty: the one line was printed where the problem was found
            print(f"kembla {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # stdout closed early (| head): stop quietly, as command-line tools do
        sys.stderr.close()
        return 0
    except OSError as exc:  # the file system refused: a read-only folder, a full disk, ...
        name = str(exc.filename or "")
        if getattr(args, "shown_out", None):  # the staging folder is the user's --out
            name = name.replace(args.out, args.shown_out)
        where = f"{name}: " if name else ""
        print(f"kembla {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"kembla {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        set_threads(None)  # --threads ends with its run


if __name__ == "__main__":
    sys.exit(main())
