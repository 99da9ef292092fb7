"""``kembla study STUDY.toml --out DIR``: the verification loop (docs/study.md).

1. render the images (``render.photographs``, cached), 2. measure them (``measure.run``),
3. adjust them with the study's datum and self-calibration (``kembla adjust``'s own
code, through a project file written to ``DIR/adjust/project.toml`` that can be rerun
by hand), 4. compare with truth (``experiments.truth_comparison``).

The study file is read by ``experiments.study_file`` into a picklable
:class:`~experiments.study_file.StudyContext`, so that Monte Carlo draws
(``experiments.monte_carlo``) run the same :func:`measure_and_adjust` on Dask workers.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from kembla.adjust.camera import IO_NAMES
from kembla.adjust.errors import InputError
from kembla.adjust.tables import atomic_write_json, atomic_write_text
from kembla.adjust.toml_fields import load_toml

from .study_file import StudyContext, build_context, study_measure_options, study_options

@dataclass
class RunResult:
    summary: dict
    arrays: dict      # what the report draws: errors, covariances, residuals, ...
    solution: object = None
    results: object = None   # adjust.results_files.Results
    observations_csv: str = ""
    measure_summary: dict = field(default_factory=dict)
    rejected: list = field(default_factory=list)   # adjust.snooping.Rejection


def measure_images(ctx: StudyContext, images: dict, options=None):
    """Measure every image (image id -> array); returns the observations CSV text, the
    per-image summary, and the eccentricity correction each observation got ("image\x1fpoint"
    -> (du, dv) px)."""
    from kembla.measure.run import measure_image, observations_csv
    o = options or ctx.measure
    rows, summary = [], {}
    for image_id in ctx.image_ids:  # a loop over images
        r, summary[image_id] = measure_image(images[image_id], ctx.approximations[image_id], image_id, o, ctx.path)
        if r is not None:
            rows.append(r)
    # a point identified in one image only cannot be intersected: left out, and counted
    pts = np.concatenate([r["point"] for r in rows]) if rows else np.zeros(0, object)
    names, counts = np.unique(pts.astype(str), return_counts=True)
    single = set(names[counts < 2])
    for r, sm in zip(rows, [summary[i] for i in ctx.image_ids if summary[i]["matched"]]):
        keep = ~np.isin(r["point"].astype(str), list(single))
        sm["single_ray"] = int((~keep).sum())
        for k in r:
            r[k] = r[k][keep]
    return observations_csv(rows), summary, _corrections(rows), rows


def _corrections(rows) -> dict:
    """The eccentricity correction of every observation, "image\x1fpoint" -> (du, dv)."""
    return {f"{i}\x1f{p}": (du, dv) for r in rows
            for i, p, du, dv in zip(r["image"], r["point"], r["ecc_u_px"], r["ecc_v_px"])}


def reapply_eccentricity(ctx: StudyContext, rows: list, sol, options) -> list:
    """The eccentricity correction again, from the adjusted network (its cameras with the
    self-calibrated interior orientation, its orientations and points) instead of
    identification's resection from a nominal camera and approximate coordinates: for
    the eccentricity study's large targets (0.35 px of eccentricity and shading) that
    was 6 % off. Returns new rows (raw centre minus the new correction)."""
    from kembla.measure.identify import Approximation, eccentricity, image_shapes
    from kembla.measure.pixel_locking import pixel_locking
    net, st = sol.net, sol.state
    out = []
    for r in rows:  # a loop over images
        image_id = r["image"][0]
        j = list(net.image_ids).index(image_id)
        ap = ctx.approximations[image_id]
        where = {p: k for k, p in enumerate(ap.point_ids)}
        xyz = ap.xyz.copy()
        adjusted = np.array([where[p] for p in net.point_ids if p in where])
        xyz[adjusted] = st.xyz[[k for k, p in enumerate(net.point_ids) if p in where]]
        cam = net.cameras[net.image_camera[j]].camera.with_io(st.io[net.image_block[j]])
        ap2 = Approximation(cam, st.R[j], st.X0[j], ap.point_ids, xyz, ap.normals, ap.diameter)
        idx = np.array([where[p] for p in r["point"]])
        raw = np.stack([r["x_px"] + r["ecc_u_px"], r["y_px"] + r["ecc_v_px"]], 1)
        ecc = eccentricity(ap2, options.estimator, options.flash_shading, idx)
        if options.estimator == "centroid":
            shape = image_shapes(ap2, idx)
            ecc = ecc + pixel_locking(raw - ecc - pixel_locking(raw - ecc, shape), shape)
        new = dict(r)
        new["x_px"], new["y_px"] = raw[:, 0] - ecc[:, 0], raw[:, 1] - ecc[:, 1]
        new["ecc_u_px"], new["ecc_v_px"] = ecc[:, 0], ecc[:, 1]
        out.append(new)
    return out


def adjust_observations(ctx: StudyContext, obs_csv: str, folder: Path | None = None):
    """``kembla adjust`` on the measured observations: the project file is written to
    ``folder`` (a temporary one when None) with its inputs, and adjusted."""
    from kembla.adjust.bundle import adjust
    from kembla.adjust.project_file import initial_state, load_project

    def run(d: Path):
        (d / "input").mkdir(parents=True, exist_ok=True)  # kept apart from the result tables
        atomic_write_text(d / "project.toml", ctx.project_toml)
        atomic_write_text(d / "input" / "observations.csv", obs_csv)
        atomic_write_text(d / "input" / "points.csv", ctx.points_csv)
        atomic_write_text(d / "input" / "images.csv", ctx.images_csv)
        if ctx.control_csv:
            atomic_write_text(d / "input" / "control.csv", ctx.control_csv)
        project = load_project(d / "project.toml")
        ro = project.reliability
        if ro["reject"]:  # data snooping, exactly as kembla adjust does with this project file
            from kembla.adjust.snooping import snoop
            res = snoop(project.net, initial_state(project), project.datum, project.solver, ro["alpha"],
                        ro["power"], ro["test"], ro["max_rejections"], ro["robust"])
            return project, res.solution, res.rejected
        sol = adjust(project.net, initial_state(project), project.datum, project.solver)
        return project, sol, []

    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        return run(folder)
    with tempfile.TemporaryDirectory(prefix="kembla-draw-") as d:
        return run(Path(d))


def compare_with_truth(ctx: StudyContext, sol, corrections: dict | None = None) -> RunResult:
    """Step 4: points, interior orientation and image errors against truth, verdict
    (``corrections``: the eccentricity correction each observation got, from
    :func:`measure_images`)."""
    from kembla.adjust.covariance import Cofactors
    from kembla.adjust.results_files import image_residuals_px
    from .truth_comparison import (JOINT_MAX_POINTS, compare_points, error_budget, exterior_errors, io_z_scores,
                                   nominal_false_alarm_rate, verdict)
    net, st = sol.net, sol.state
    cf = Cofactors(sol)
    vf = sol.sigma0 ** 2  # the adjustment's prediction: a posteriori covariance
    where = {p: k for k, p in enumerate(ctx.point_ids)}
    # points with held coordinates (control, minimal datum) have no error to compare
    cmp = np.flatnonzero(~net.fixed_coordinates.any(axis=1))
    ti = np.array([where[net.point_ids[i]] for i in cmp])
    truth = ctx.truth_xyz[ti]
    Q = cf.point_blocks()[cmp] * vf
    free = sol.datum.kind == "free"
    joint = cf.joint(cmp) * vf if len(cmp) <= JOINT_MAX_POINTS else None
    dp = None
    if free and ctx.datum_points is not None:
        pw = {net.point_ids[i]: k for k, i in enumerate(cmp)}
        dp = np.array([pw[p] for p in ctx.datum_points if p in pw])
    pc = compare_points(st.xyz[cmp], Q, truth, free, ctx.mm, joint, dp, sol.datum_defect or 7, sol.redundancy,
                        np.random.default_rng([ctx.seed, 5]))
    # interior orientation
    Qp = cf.params() * vf
    ix = cf.ix
    io_z, io_rows = {}, []
    for b in range(net.n_blocks):
        cid = net.block_label(b)
        cam_id = net.cameras[net.block_camera[b]].camera.id
        tru = ctx.truth_io.get(cam_id) or next(iter(ctx.truth_io.values()))
        est = {n: float(st.io[b, k]) for k, n in enumerate(IO_NAMES)}
        sig = {n: float(np.sqrt(Qp[ix.io[b, k], ix.io[b, k]])) for k, n in enumerate(IO_NAMES) if ix.io[b, k] >= 0}
        z = io_z_scores(est, sig, tru)
        io_z.update(z if net.n_blocks == 1 else {f"{cid}.{k}": v for k, v in z.items()})
        for n in IO_NAMES:
            io_rows.append({"camera": cid, "name": n, "truth": tru[n], "estimate": est[n], "sigma": sig.get(n),
                            "z": z.get(n)})
    # image errors
    keys = np.array([f"{a}\x1f{b}" for a, b in zip(np.array(net.image_ids)[net.obs_image],
                                                    np.array(net.point_ids)[net.obs_point])], dtype=object)
    pos = {k: i for i, k in enumerate(ctx.truth_keys)}
    idx = np.array([pos.get(k, -1) for k in keys])
    ok = idx >= 0
    ell = np.where(ok[:, None], ctx.truth_ellipse[np.maximum(idx, 0)], np.nan)
    proj = np.where(ok[:, None], ctx.truth_proj[np.maximum(idx, 0)], np.nan)
    centre = np.where(ok[:, None], ctx.truth_centre[np.maximum(idx, 0)], np.nan)
    corr = np.array([(corrections or {}).get(k, (0.0, 0.0)) for k in keys], float).reshape(-1, 2)
    v_px = image_residuals_px(sol)
    sigma_px = np.sqrt(0.5 * np.einsum("kii->k", net.obs_cov_px))
    budget = error_budget(net.obs_uv, net.obs_cov_px, centre, proj, v_px, corr, net.obs_image, net.image_ids)
    eo = exterior_errors(st.R, st.X0, np.array([ctx.truth_R[i] for i in net.image_ids]),
                         np.array([ctx.truth_X0[i] for i in net.image_ids]), pc.similarity, ctx.mm)
    # a posteriori sigmas of the exterior parameters (rotation vector in the camera frame, rad; X0)
    eo_sigma = np.full((net.n_images, 6), np.nan)
    ok_eo = ix.eo >= 0
    eo_sigma[ok_eo] = np.sqrt(np.maximum(np.diag(Qp)[ix.eo[ok_eo]], 0.0))
    verdict_line, checks = verdict(pc.summary, sol.sigma0, sol.redundancy, io_z, budget)
    nominal = nominal_false_alarm_rate(checks)
    s = {"name": ctx.name, "sigma0": sol.sigma0, "sigma0_px": float(sol.sigma0 * budget["sigma_rms_px"]),
         "iterations": sol.iterations, "converged": bool(sol.converged), "redundancy": int(sol.redundancy),
         "n_observations": int(len(net.obs_point)), "n_points": int(net.n_points), "n_images": int(net.n_images),
         "datum": sol.datum.kind, **pc.summary, "io_z_scores": io_z, "interior": io_rows, "error_budget": budget,
         "checks": checks, "verdict": verdict_line, "verdict_nominal_false_alarm": nominal}
    arrays = {"point_ids": np.array(net.point_ids, dtype=object)[cmp], "errors": pc.errors, "cov": pc.cov,
              "nees": pc.nees, "obs_image": net.obs_image, "obs_uv": net.obs_uv, "v_px": v_px,
              "ellipse": ell, "proj": proj, "sigma_px": sigma_px, "image_ids": list(net.image_ids),
              "io_estimate": st.io.copy(), "io_cov": Qp, "io_index": ix.io.copy(), "xyz_truth": truth,
              "eo_position_error_mm": eo["position_error_mm"], "eo_attitude_error_mrad": eo["attitude_error_mrad"],
              "eo_position_sigma_mm": eo_sigma[:, 3:] * pc.similarity[0] * ctx.mm,
              "eo_attitude_sigma_mrad": 1e3 * eo_sigma[:, :3], "X0_estimate_aligned": eo["X0_aligned"],
              "X0_truth": np.array([ctx.truth_X0[i] for i in net.image_ids])}
    return RunResult(s, arrays, sol)


def inject_blunders(ctx: StudyContext, obs_csv: str, rng: np.random.Generator):
    """``[study] inject_blunders``: that many measured observations displaced by
    ``blunder_px`` (uniform between its two values) in a random direction. Returns the
    new CSV text and the (image, point) keys displaced."""
    n = int(ctx.options.get("inject_blunders", 0))
    if not n:
        return obs_csv, []
    lines = obs_csv.rstrip("\n").split("\n")
    rows = np.sort(rng.choice(np.arange(1, len(lines)), min(n, len(lines) - 1), replace=False))
    lo, hi = ctx.options["blunder_px"]
    size = rng.uniform(lo, hi, len(rows))
    ang = rng.uniform(0, 2 * np.pi, len(rows))
    keys = []
    for k, r in enumerate(rows):  # a loop over the (few) injected blunders
        f = lines[r].split(", ")
        f[2] = f"{float(f[2]) + size[k] * np.cos(ang[k]):.6f}"
        f[3] = f"{float(f[3]) + size[k] * np.sin(ang[k]):.6f}"
        lines[r] = ", ".join(f)
        keys.append((f[0], f[1]))
    return "\n".join(lines) + "\n", keys


def _blunder_rng(ctx: StudyContext, rng, state):
    """The generator of the injected blunders, the same each time it is asked for."""
    if state is None:
        return np.random.default_rng([ctx.seed, 77])
    g = np.random.Generator(type(rng.bit_generator)())
    g.bit_generator.state = state
    return g


def measure_and_adjust(ctx: StudyContext, images: dict, folder: Path | None = None, options=None,
                       measured: tuple | None = None, rng: np.random.Generator | None = None) -> RunResult:
    """Steps 2-4 on one set of images (``measured``: step 2's result, when done; ``rng``:
    for the injected blunders of ``[study] inject_blunders``)."""
    obs_csv, msum, corrections, rows = measured or measure_images(ctx, images, options)
    o = options or ctx.measure
    blunder_seed = rng.bit_generator.state if rng is not None else None
    obs_with_blunders, injected = inject_blunders(ctx, obs_csv, _blunder_rng(ctx, rng, blunder_seed))
    if not obs_csv.count("\n") > 1:
        raise InputError(f"{ctx.path}: no target was identified in any image")
    project, sol, rejected = adjust_observations(ctx, obs_with_blunders, folder)
    if o.correct_eccentricity:  # once more, from the adjusted network
        from kembla.measure.run import observations_csv
        rows = reapply_eccentricity(ctx, rows, sol, o)
        obs_csv, corrections = observations_csv(rows), _corrections(rows)
        obs_with_blunders, injected = inject_blunders(ctx, obs_csv, _blunder_rng(ctx, rng, blunder_seed))
        project, sol, rejected = adjust_observations(ctx, obs_with_blunders, folder)
    obs_csv = obs_with_blunders
    res = compare_with_truth(ctx, sol, corrections)
    res.rejected = rejected
    res.summary["rejected"] = [r.as_dict() for r in rejected]
    if injected:
        got = {(r.image, r.point) for r in rejected}
        tested = {(r.image, r.point) for r in rejected if r.reason == "test"}
        res.summary["blunders"] = {"injected": len(injected), "size_px": list(ctx.options["blunder_px"]),
                                   "found": int(sum(k in got for k in injected)),
                                   "clean_rejected": int(len(tested - set(injected))),
                                   "removed_with_their_point": int(len(got - tested - set(injected))),
                                   "coordinate_tests": int(2 * sol.net.obs_point.size + 2 * len(rejected)),
                                   "missed": [list(k) for k in injected if k not in got]}
    res.observations_csv, res.measure_summary = obs_csv, msum
    found = sum(v.get("found", 0) for v in msum.values())
    matched = sum(v.get("matched", 0) for v in msum.values())
    res.summary["measurement"] = {"found": int(found), "matched": int(matched), "images": msum}
    return res


def load_images(folder: Path, ctx: StudyContext) -> dict:
    """The rendered images of the study, read and checked as ``kembla measure`` does."""
    from kembla.measure.run import read_image
    return {i: read_image(folder / f"{i}.png", ctx.image_camera[i]) for i in ctx.image_ids}


def run_study(study_path, out, draws: int | None = None, scheduler: str | None = None, workers: int | None = None,
              progress=lambda *a: None, say=lambda *a: None, report: bool = True) -> dict:
    """The whole loop; returns the summary written to ``DIR/summary.json``."""
    import time
    from kembla.adjust.results_files import build_results, write_results
    from kembla.render.photographs import render_study
    t0 = time.perf_counter()
    out = Path(out)
    study_path = Path(study_path)
    doc = load_toml(study_path)
    opts = study_options(study_path, doc)
    study_measure_options(study_path, doc)  # a bad [measure] field fails before anything is rendered
    draws = opts["draws"] if draws is None else draws
    say(f"kembla study: {study_path.name}")
    info = render_study(study_path, out / "render", progress=progress)
    t_render = time.perf_counter() - t0
    ctx = build_context(study_path, out / "render")
    images = load_images(out / "render" / "images", ctx)
    t1 = time.perf_counter()
    measured = measure_images(ctx, images)
    atomic_write_text(out / "measure" / "observations.csv", measured[0])
    atomic_write_json(out / "measure" / "summary.json", measured[1])
    say("  measured: " + ", ".join(f"{i} {v['matched']}" for i, v in measured[1].items()) + " targets identified")
    res = measure_and_adjust(ctx, images, out / "adjust", measured=measured)
    r = build_results(res.solution, "a_posteriori", ctx.units, rejected=res.rejected,
                      reliability_options={"test": "baarda", **ctx.reliability})
    write_results(r, out / "adjust")
    s = res.summary
    s["timing_s"] = {"render": t_render, "measure_adjust_compare": time.perf_counter() - t1}
    s["render"] = {k: v for k, v in info.items() if k != "radiance_files"}
    say(f"  {s['n_observations']} observations of {s['n_points']} points in {s['n_images']} images; "
        f"sigma0 = {s['sigma0']:.3f} ({s['sigma0_px']:.4f} px)")
    say("  RMSE x/y/z = " + "/".join(f"{s['rmse_mm'][a]:.4f}" for a in "xyz") + " mm against sigma "
        + "/".join(f"{s['mean_sigma_mm'][a]:.4f}" for a in "xyz") + f" mm; mean NEES {s['mean_nees']:.2f} "
        f"[{s['mean_nees_interval'][0]:.2f}, {s['mean_nees_interval'][1]:.2f}], coverage {100 * s['coverage_95']:.1f} %")
    variants = {}
    if opts["compare_eccentricity_correction"]:
        flipped = replace(ctx.measure, correct_eccentricity=not ctx.measure.correct_eccentricity)
        alt = measure_and_adjust(ctx, images, None, flipped)
        tag = "with_eccentricity_correction" if flipped.correct_eccentricity else "without_eccentricity_correction"
        variants[tag] = {k: alt.summary[k] for k in ("sigma0", "rmse_mm", "mean_sigma_mm", "mean_nees",
                                                     "coverage_95", "verdict", "error_budget", "io_z_scores")}
        s["variants"] = variants
        say(f"  {tag.replace('_', ' ')}: RMSE x/y/z = " + "/".join(f"{alt.summary['rmse_mm'][a]:.4f}" for a in "xyz")
            + f" mm, mean NEES {alt.summary['mean_nees']:.2f}")
    mc = None
    if draws:
        from .monte_carlo import run_draws
        mc = run_draws(ctx, info["radiance_files"], out / "draws", draws, scheduler, workers, progress, say)
        s["monte_carlo"] = mc["summary"]
    s["timing_s"]["total"] = time.perf_counter() - t0
    if report:
        from .report import write_report
        t2 = time.perf_counter()
        write_report(out / "report.html", ctx, res, mc, out)
        s["timing_s"]["report"] = time.perf_counter() - t2
    atomic_write_json(out / "summary.json", s)
    say(f"  verdict: {s['verdict']}")
    return s
