"""The ``kembla`` command line.

Subcommands: ``adjust`` (bundle adjustment of a project file). Later issues add
``design``, ``render``, ``measure``, ``study`` and ``demo``.

Bad input gives one line on stderr naming file, field and problem, and exit status 2;
nothing is written unless the whole computation succeeded.
"""

from __future__ import annotations

import argparse
import sys
import time


def _adjust(args) -> int:
    from adjust.bundle import adjust
    from adjust.project_file import initial_state, load_project
    from adjust.results_files import build_results, write_results

    project = load_project(args.project)
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
    say(f"kembla adjust: {project.net.n_images} images, {project.net.n_points} points, "
        f"{len(project.net.obs_point)} image observations")
    t0 = time.perf_counter()
    state = initial_state(project)
    say(f"  approximate values: {time.perf_counter() - t0:.2f} s")

    def progress(i, cost, step):
        say(f"  iteration {i:2d}: v'Pv = {cost:.6g}, step = {step:.2e} sigma")

    t1 = time.perf_counter()
    sol = adjust(project.net, state, project.datum, project.solver, progress=progress)
    elapsed = time.perf_counter() - t1
    res = build_results(sol, project.covariance, project.units, project.joint_points, elapsed,
                        project.distance_pairs)
    write_results(res, args.out)
    s = res.summary
    say(f"  {'converged' if sol.converged else 'NOT converged'} in {sol.iterations} iterations; "
        f"sigma0 = {s['sigma0']:.4f} ({s['sigma0_px']:.4f} px), redundancy {s['redundancy']}")
    for cam in s["cameras"]:
        p, sg = cam["parameters"], cam["sigmas"]
        say(f"  camera {cam['id']}: " + ", ".join(f"{n} = {p[n]:.6g} ± {sg[n]:.2g}" for n in sg))
    say(f"  wrote {args.out}/summary.json and tables")
    return 0 if sol.converged else 1


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="kembla",
        description="Photogrammetric network precision checked against truth: "
                    "self-calibrating bundle adjustment and (later) rendering, measurement and studies.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("adjust", help="self-calibrating bundle adjustment of a project file",
                       description="Adjust PROJECT.toml (docs/project-file.md) and write "
                                   "summary.json and CSV tables to DIR (docs/files.md).")
    p.add_argument("project", metavar="PROJECT.toml")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_adjust)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from adjust.errors import AdjustmentError, InputError
    try:
        return args.func(args)
    except (InputError, AdjustmentError) as exc:
        print(f"kembla {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"kembla {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
