"""``kembla deformation EPOCH1.toml EPOCH2.toml --out DIR``: two epochs of a network
adjusted and compared (docs/deformation.md).

Each project file is adjusted as ``kembla adjust`` does (``adjust.run.adjust_project``);
the common points go through the global congruency test and the localisation
(``adjust.congruency``). DIR gets summary.json, displacements.csv, deformation.png and
report.html (``experiments.deformation_report``).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .console import Console

SCALE_CHOICES = ("auto", "datum", "observed")


def scale_observed(result) -> bool:
    """Whether an adjustment's scale comes from observations, an observed distance or
    weighted control of at least two points, rather than from its datum (a free
    network, minimal constraints, a held image and baseline)."""
    net = result.solution.net
    return len(net.distance_points) > 0 or len(net.control_point) >= 2


def adjusted_epoch(project, label: str, console: Console):
    """(Epoch, AdjustmentResult) of one loaded project file, adjusted."""
    from kembla.adjust.congruency import epoch_from_result
    from kembla.adjust.errors import AdjustmentError
    from kembla.adjust.run import adjust_project
    path = project.path
    for line in project.warnings:
        console.warn(f"  {label}: {line}")
    t0 = time.perf_counter()
    result = adjust_project(project)
    sol = result.solution
    if not sol.converged:
        raise AdjustmentError(f"{path}: the adjustment did not converge in {sol.iterations} iterations")
    console.info(f"  {label}: {Path(path).name}, {sol.net.n_images} images, {sol.net.n_points} points, "
                 f"sigma0 {sol.sigma0:.3f}, redundancy {sol.redundancy} ({time.perf_counter() - t0:.1f} s)")
    return epoch_from_result(result), result


def check_held(result, path) -> None:
    """Refuse an epoch that holds more coordinates than a datum needs: held points have
    no variance, so their movements cannot be tested and they bias the others."""
    from kembla.adjust.errors import InputError
    net = result.solution.net
    held = int(net.fixed_coordinates.sum())
    if held > 7:
        n = int(net.fixed_coordinates.any(axis=1).sum())
        raise InputError(f"{path}: [control] holds {held} coordinates of {n} points: held points carry no variance, "
                         f"so their movements cannot be tested; adjust monitoring epochs as free networks or with "
                         f"minimal constraints ([datum] type = \"free\" or \"minimal\")")


def shared_control_warning(r1, r2, common: set) -> list[str]:
    """A warning when both epochs are adjusted to weighted control on common points: the
    comparison takes the epochs as independent, which the same control values are not."""
    ids = [[n.point_ids[i] for i in n.control_point if n.point_ids[i] in common]
           for n in (r1.solution.net, r2.solution.net)]
    both = sorted(set(ids[0]) & set(ids[1]))
    if not both:
        return []
    return [f"warning: both epochs are adjusted to weighted control on {len(both)} common points ({', '.join(both[:5])}"
            f"{' ...' if len(both) > 5 else ''}): the comparison takes the epochs as independent, which the same "
            f"control values are not, and a control point that moved is pulled back towards its control value; "
            f"adjust monitoring epochs as free networks (docs/deformation.md)"]


def point_sets_line(e1, e2) -> str:
    """How many points the epochs share, and which only one of them has."""
    one, two = set(e1.point_ids), set(e2.point_ids)
    only = [sorted(one - two), sorted(two - one)]
    text = f"  {len(one & two)} common points"
    for k, ids in enumerate(only):
        if ids:
            text += f"; {len(ids)} only in epoch {k + 1} ({', '.join(ids[:8])}{' ...' if len(ids) > 8 else ''})"
    return text


COMMAND_WORDS = (("datum_points", "--points"), ("use scale=True", "use --scale datum"))


def command_message(exc: Exception) -> str:
    """A library refusal in the command line's words."""
    text = str(exc)
    for api, cli in COMMAND_WORDS:
        text = text.replace(api, cli)
    return text


def resolve_scale(choice: str, results) -> bool:
    """``scale`` of the congruency test: True when the scale is a datum choice (not
    tested). auto: tested only when both epochs observe it."""
    if choice == "auto":
        return not all(scale_observed(r) for r in results)
    return choice == "datum"


def compare_epochs(e1, e2, *, alpha: float, variance: str, scale: bool, datum_points=None, point_test: bool = True):
    """(localisation, initial global test, test with the stable points as datum)."""
    from kembla.adjust.congruency import congruency_test, localise
    initial = congruency_test(e1, e2, datum_points=datum_points, scale=scale, alpha=alpha, variance=variance)
    loc = localise(e1, e2, alpha=alpha, scale=scale, variance=variance, datum_points=datum_points,
                   point_test=point_test)
    stable = congruency_test(e1, e2, datum_points=loc.stable, scale=scale, alpha=alpha, variance=variance)
    return loc, initial, stable


def deformation_main(args) -> int:
    from kembla.adjust.errors import InputError
    from kembla.adjust.tables import atomic_write_json, atomic_write_text
    from kembla.adjust.units import METRES_PER_UNIT
    from .block_report import page_head
    from .deformation_report import analysis_summary, deformation_plot, points_csv, report_section, summary_lines
    from kembla.adjust.project_file import load_project
    console = Console(args.quiet)
    p1, p2 = load_project(args.epoch1), load_project(args.epoch2)   # both read before anything is adjusted
    if p1.units != p2.units:
        raise InputError(f"{args.epoch2}: [project] units {p2.units!r} differ from epoch 1's {p1.units!r}")
    console.info("kembla deformation: two epochs")
    (e1, r1), (e2, r2) = adjusted_epoch(p1, "epoch 1", console), adjusted_epoch(p2, "epoch 2", console)
    check_held(r1, args.epoch1)
    check_held(r2, args.epoch2)
    console.info(point_sets_line(e1, e2))
    for line in shared_control_warning(r1, r2, set(e1.point_ids) & set(e2.point_ids)):
        console.warn(f"  {line}")
    units = p1.units
    scale = resolve_scale(args.scale, (r1, r2))
    points = None if args.points is None else [p.strip() for p in args.points.split(",") if p.strip()]
    try:
        loc, initial, stable = compare_epochs(e1, e2, alpha=args.alpha, variance=args.variance, scale=scale,
                                              datum_points=points, point_test=not args.no_point_test)
    except ValueError as exc:
        raise InputError(command_message(exc)) from None
    options = {"alpha": args.alpha, "variance": args.variance, "scale_is_datum": scale,
               "point_test": not args.no_point_test, "epochs": [str(args.epoch1), str(args.epoch2)]}
    only = {f"only_epoch{k + 1}": sorted(set(a.point_ids) - set(b.point_ids)) for k, (a, b) in enumerate(((e1, e2), (e2, e1)))}
    mm = 1000.0 * METRES_PER_UNIT[units]
    summary = {**analysis_summary(loc, initial, stable, options=options, units=units, mm=mm), **only}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    xyz = np.array([e1.xyz[e1.point_ids.index(p)] for p in stable.point_ids])
    deformation_plot(summary, xyz, out / "deformation.png")
    atomic_write_text(out / "displacements.csv", points_csv(summary))
    atomic_write_text(out / "report.html", page_head("deformation", "Two-epoch comparison")
                      + report_section(summary) + "</body></html>")
    atomic_write_json(out / "summary.json", summary)
    for line in summary_lines(summary):
        console.result(line)
    console.info(f"  wrote {args.shown_out}/summary.json, displacements.csv, deformation.png and report.html")
    return 0


def add_parser(sub) -> None:
    """The ``deformation`` subcommand's arguments."""
    p = sub.add_parser("deformation", help="compare two epochs: global congruency test and moved points",
                       description="Adjust EPOCH1.toml and EPOCH2.toml (project files, docs/project-file.md), "
                                   "test their common points for congruency and localise the points that moved "
                                   "(docs/deformation.md); write summary.json, displacements.csv, "
                                   "deformation.png and report.html to DIR.")
    p.add_argument("epoch1", metavar="EPOCH1.toml")
    p.add_argument("epoch2", metavar="EPOCH2.toml")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--alpha", type=float, default=0.05, help="size of the tests (default 0.05)")
    p.add_argument("--variance", choices=("pooled", "a_priori"), default="pooled",
                   help="pooled: the F test with the epochs' sigma0 pooled (default); a_priori: the chi-square test")
    p.add_argument("--scale", choices=SCALE_CHOICES, default="auto",
                   help="datum: a scale difference is not tested; observed: it is; auto (default): tested when "
                        "both epochs observe scale (a distance, or control)")
    p.add_argument("--points", metavar="IDS",
                   help="comma-separated candidates for the stable datum (default: every common point); the "
                        "others are tested against them")
    p.add_argument("--no-point-test", action="store_true",
                   help="stop the localisation as soon as the global test accepts (default: go on while a "
                        "single point fails its own test, Bonferroni)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr (results, warnings and failures are still printed)")
    p.set_defaults(func=deformation_main)
