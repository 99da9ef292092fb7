"""What ``kembla adjust`` writes (docs/files.md): summary.json and CSV tables.

:func:`build_results` formats an ``adjust.run.AdjustmentResult`` (everything is
computed there, by ``run_adjustment``) as the summary, the tables and the arrays;
:func:`write_results` writes them, each file atomically, so a failed run leaves no
half-written output.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import IO_UNITS
from .precision import opk_sigmas  # noqa: F401  (its home was this module)
from .rotation import opk_from_rotation
from .run import AdjustmentResult, image_residuals_px  # noqa: F401  (image_residuals_px: likewise)
from .tables import atomic_write_json, atomic_write_text, format_csv
from .units import mm_per_unit


@dataclass
class Results:
    summary: dict
    tables: dict  # file name -> CSV text
    arrays: dict  # file name -> dict of arrays (npz)
    reliability: object = None   # adjust.reliability.Reliability, unless [reliability] test = "none"


def camera_entries(result: AdjustmentResult) -> list:
    """summary.json's ``cameras``: one object per IO block, with the a posteriori sigma of
    an image coordinate of unit weight (a priori 1 px) in mm on this camera's sensor."""
    net, sigma0 = result.network, result.solution.sigma0
    pitch = net.pixel_pitch()
    first = {b: int(np.flatnonzero(net.image_block == b)[0]) for b in np.unique(net.image_block)}
    models = [net.cameras[c].camera.model for c in net.block_camera]
    geometry = [camera_geometry(net.cameras[c].camera) for c in net.block_camera]
    return [{"id": ip.label, "model": model_name, **geometry[b], "parameters": ip.values, "sigmas": ip.sigmas,
             "units": dict(units),
             "status": ip.status, "correlations_above_0.95": ip.high_correlations, "significance": ip.significance,
             "unit_weight_sigma_mm": [float(sigma0 * p) for p in pitch[first[b]]] if b in first else None}
            for b, (ip, model_name, units) in enumerate(zip(result.precision.interior, models, block_units(net)))]


def image_sigma_px(net, sigma0: float) -> dict:
    """The RMS a priori sigma of an image coordinate (px) and its a posteriori value,
    sigma0 times it: the a posteriori sigma of every image coordinate when all have the
    same a priori sigma (DBAT's "sigma0 in px"); with mixed sigmas each coordinate's is
    sigma0 times its own."""
    rms = float(np.sqrt(np.mean(np.einsum("kii->k", net.obs_cov_px) / 2)))
    return {"a_priori_rms": rms, "a_posteriori_rms": float(sigma0 * rms)}


def camera_geometry(cam) -> dict:
    """What rebuilds a camera besides its parameters: the format, the pixel pitch and the
    model's constants (AICON's r0, the polynomial sets' grid spacing)."""
    from .camera_models import model_constants
    out = {"width_px": int(cam.width_px), "height_px": int(cam.height_px),
           "pixel_pitch_mm": [float(p) for p in cam.pixel_pitch_mm]}
    if cam.model == "aicon":
        out["r0_mm"] = float(cam.r0_mm)
    if cam.model in ("ebner", "gruen"):
        out["ap_spacing_mm"] = float(model_constants(cam)[6])
    return out


def cameras_toml(result: AdjustmentResult) -> str:
    """The adjusted cameras as ``[[camera]]`` tables of a project file, one per IO block
    (id: the block's label), every parameter held at its estimate: the input of
    ``kembla camera convert`` or of another project."""
    from dataclasses import replace

    from .network import CameraSetup
    from .project_writer import camera_section
    net, st = result.network, result.state
    lines = ["# the adjusted cameras (kembla adjust), one per interior orientation block"]
    for b in range(net.n_blocks):  # a loop over IO blocks (few)
        cam = replace(net.cameras[net.block_camera[b]].camera.with_io(st.io[b]), id=net.block_label(b))
        lines += camera_section(CameraSetup(cam))
    return "\n".join(lines)


def block_units(net) -> list[dict]:
    """The units of every IO block's parameters (its camera's model)."""
    from .camera_models import model
    return [model(net.cameras[c].camera.model).units for c in net.block_camera]


def interior_table(result: AdjustmentResult) -> str:
    rows = [(ip.label, n, ip.values[n], ip.sigmas.get(n, 0.0), ip.status[n], units.get(n, IO_UNITS.get(n, "")))
            for ip, units in zip(result.precision.interior, block_units(result.network)) for n in ip.values]
    return format_csv(["camera", "parameter", "value", "sigma", "status", "units"], [np.array(c) for c in zip(*rows)])


def images_table(result: AdjustmentResult) -> str:
    net, st = result.network, result.state
    ex = result.precision.exterior
    omega, phi, kappa = opk_from_rotation(st.R)
    return format_csv(
        ["image", "camera", "X0", "Y0", "Z0", "omega_deg", "phi_deg", "kappa_deg",
         "sigma_X0", "sigma_Y0", "sigma_Z0", "sigma_omega_deg", "sigma_phi_deg", "sigma_kappa_deg"],
        [np.array(net.image_ids), np.array([net.block_label(b) for b in net.image_block]),
         st.X0[:, 0], st.X0[:, 1], st.X0[:, 2], np.degrees(omega), np.degrees(phi), np.degrees(kappa),
         *ex.position_sigma.T, *ex.angle_sigma_deg.T])


def points_table(result: AdjustmentResult) -> str:
    net, xyz = result.network, result.state.xyz
    pp = result.precision.points
    Q, axes, dirs = pp.covariance, pp.ellipsoid_axes, pp.ellipsoid_directions
    return format_csv(
        ["point", "X", "Y", "Z", "sigma_X", "sigma_Y", "sigma_Z", "cov_XY", "cov_XZ", "cov_YZ",
         "lep_sigma_X", "lep_sigma_Y", "lep_sigma_Z", "axis_a", "axis_b", "axis_c",
         "a_X", "a_Y", "a_Z", "b_X", "b_Y", "b_Z", "rays", "kind"],
        [np.array(net.point_ids), *xyz.T, *pp.sigma.T, Q[:, 0, 1], Q[:, 0, 2], Q[:, 1, 2], *pp.limiting_sigma.T,
         *axes.T, *dirs[:, :, 0].T, *dirs[:, :, 1].T, net.rays_per_point(), pp.kind])


def points_crs_table(result: AdjustmentResult, frame) -> str:
    """points_crs.csv: the adjusted points in the control CRS of [control] crs
    (``adjust.geocentric.ControlFrame``): latitude, longitude, ellipsoidal height with
    the covariance in metres east, north, up, or easting, northing, ellipsoidal height
    with it in the map's metres; C = J⁻¹ C_xyz J⁻ᵀ (J the CRS's Jacobian at the point)."""
    from .geocentric import propagate_inverse
    net, pp = result.network, result.precision.points
    coords, _ = frame.from_geocentric(result.state.xyz)
    C = propagate_inverse(frame.jacobian(coords), pp.covariance)
    a = frame.covariance_axes
    return format_csv(
        ["point", *frame.columns, *(f"sigma_{x}_m" for x in a), f"cov_{a[0]}_{a[1]}", f"cov_{a[0]}_{a[2]}",
         f"cov_{a[1]}_{a[2]}", "kind"],
        [np.array(net.point_ids), *coords.T, *np.sqrt(np.einsum("nii->in", C).clip(0)), C[:, 0, 1], C[:, 0, 2],
         C[:, 1, 2], pp.kind])


def object_frame_entry(frame) -> dict:
    """summary.json's ``object_frame`` with [control] crs: the geocentric frame of the
    control CRS's ellipsoid."""
    return {"type": "geocentric", "control_crs": frame.name, "crs_name": frame.crs.name,
            "ellipsoid": {"a_m": frame.a, "inverse_flattening": frame.rf}, "points_file": "points_crs.csv"}


def residuals_table(result: AdjustmentResult) -> str:
    net, res, rel = result.network, result.residuals, result.reliability
    cols = ["image", "point", "x_px", "y_px", "vx_px", "vy_px", "normalised"]
    vals = [np.array(net.image_ids)[net.obs_image], np.array(net.point_ids)[net.obs_point],
            net.obs_uv[:, 0], net.obs_uv[:, 1], res.image_px[:, 0], res.image_px[:, 1], res.image_normalised]
    if rel is not None:
        mdb_px = rel.mdb_mm / net.pixel_pitch()[net.obs_image]
        cols += ["redundancy_x", "redundancy_y", "w_x", "w_y", "tau_x", "tau_y", "mdb_x_px", "mdb_y_px",
                 "bar_delta", "mdb_effect"]
        vals += [rel.redundancy[:, 0], rel.redundancy[:, 1], rel.w[:, 0], -rel.w[:, 1], rel.tau[:, 0],
                 -rel.tau[:, 1], mdb_px[:, 0], mdb_px[:, 1], rel.bar_delta.max(axis=1),
                 np.linalg.norm(rel.effect, axis=2).max(axis=1)]
    if result.variance_components is not None:
        cols.append("sigma_factor")
        vals.append(np.sqrt(result.variance_components.observation_factors(net)))
    return format_csv(cols, vals)


def control_table(result: AdjustmentResult) -> str:
    net, rel = result.network, result.reliability
    d = result.residuals.control
    cols = ["point", "vX", "vY", "vZ"]
    vals = [np.array(net.point_ids)[net.control_point], d[:, 0], d[:, 1], d[:, 2]]
    if rel is not None and rel.control is not None:
        c = rel.control
        for name, arr in (("redundancy", c.redundancy), ("w", c.w), ("tau", c.tau), ("mdb", c.mdb)):
            cols += [f"{name}_{x}" for x in "XYZ"]
            vals += [arr[:, 0], arr[:, 1], arr[:, 2]]
    return format_csv(cols, vals)


def exterior_table(result: AdjustmentResult) -> str:
    res = result.residuals
    return format_csv(["image", "vX0", "vY0", "vZ0", "v_rx_deg", "v_ry_deg", "v_rz_deg"],
                      [np.array(result.network.image_ids)[res.exterior_images], *res.position.T,
                       *res.attitude_deg.T])


def distances_table(result: AdjustmentResult) -> str:
    d, ids = result.precision.distances, np.array(result.network.point_ids)
    return format_csv(["from", "to", "observed", "sigma_observed", "adjusted", "sigma_adjusted", "residual"],
                      [ids[d.pairs[:, 0]], ids[d.pairs[:, 1]], d.observed, d.sigma_observed, d.adjusted,
                       d.sigma_adjusted, d.adjusted - d.observed])


def rejected_table(rejected: list) -> str:
    rows = [r.as_dict() for r in rejected]
    keys = ["image", "point", "x_px", "y_px", "w", "critical", "mdb_px", "iteration", "reason"]
    return format_csv(keys, [np.array([r[k] for r in rows]) for k in keys])


def auxiliary_reliability_table(rel) -> str:
    rows = [(g.name, lbl, comp, g.redundancy[k, a], g.w[k, a], g.tau[k, a], g.mdb[k, a],
             "true" if g.testable[k, a] else "false")
            for g in rel.auxiliary for k, lbl in enumerate(g.labels) for a, comp in enumerate(g.components)]
    return format_csv(["group", "id", "component", "redundancy", "w", "tau", "mdb", "testable"],
                      [np.array(c) for c in zip(*rows)])


def _above(labels, statistic, critical, key: str) -> list:
    return [{key: lbl, "statistic": float(v)} for lbl, v in zip(labels, statistic) if v > critical]


def reliability_summary(result: AdjustmentResult) -> dict:
    """summary.json's ``reliability``: the test, its boundary, how many are above it, and
    Marshall's (1989, Table 6.2, after Caspary 1987) global reliability measures."""
    rel, ro, net = result.reliability, result.reliability_options, result.network
    pitch = net.pixel_pitch()[net.obs_image]
    mdb_px = rel.mdb_mm / pitch
    crit = rel.tau_critical if ro.uses_tau else rel.w_critical
    stat = rel.statistic(ro.uses_tau).max(axis=1)   # 0 where not testable (adjust.reliability)
    tested = mdb_px[rel.testable]
    eff = np.linalg.norm(rel.effect, axis=2).max(axis=1) * mm_per_unit(result.units)
    out = {
        "test": ro.test, "alpha_per_coordinate": rel.alpha0, "power": rel.beta0, "delta0": rel.delta0,
        "boundary": crit, "above_boundary": int((stat > crit).sum()), "max_statistic": float(stat.max()),
        "image_redundancy": float(rel.redundancy.sum()), "mean_redundancy_number": float(rel.redundancy.mean()),
        "min_redundancy_number": float(rel.redundancy.min()),
        "mdb_px": {"median": float(np.median(tested)), "max": float(tested.max())} if tested.size else None,
        "not_testable": int((~rel.testable).sum()),
        "mdb_effect_on_point_mm": None if not np.isfinite(eff).any() else {"median": float(np.nanmedian(eff)),
                                                                           "max": float(np.nanmax(eff))},
        "bar_delta": {"median": float(np.nanmedian(rel.bar_delta)), "max": float(np.nanmax(rel.bar_delta))}
        if tested.size else None,
        "rejection": "on" if ro.reject else "off",
        # in px⁻²: tr(P Q_v P) max, tr(P Q_l̂ P) min
        "trace_PQvP_px-2": float((rel.pqvp * pitch ** 2).sum()),
        "trace_PQlP_px-2": float(((rel.p - rel.pqvp) * pitch ** 2).sum()),
        "mean_external_1_minus_f": float(1 - rel.redundancy.mean()),
    }
    if result.snooping_stopped:
        out["rejection_stopped"] = result.snooping_stopped
    if rel.control is not None:
        c = rel.control
        cstat = c.statistic(ro.uses_tau).max(axis=1)
        # tested, never rejected automatically: a wrong control point is for a person to judge
        out["control"] = {"n": int(len(c.point)), "redundancy": float(c.redundancy.sum()),
                          "max_statistic": float(cstat.max()),
                          "above_boundary": _above([net.point_ids[p] for p in c.point], cstat, crit, "point")}
    if rel.auxiliary:
        out["auxiliary"] = {g.name: {"n": len(g.labels), "redundancy": float(g.redundancy.sum()),
                                     "max_statistic": float(g.statistic(ro.uses_tau).max()),
                                     "not_testable": [lbl for lbl, ok in zip(g.labels, g.testable.all(axis=1))
                                                      if not ok],
                                     "above_boundary": _above(g.labels, g.statistic(ro.uses_tau).max(axis=1), crit,
                                                              "id")}
                            for g in rel.auxiliary}
    return out


EO_UNKNOWNS = ("rotation", "rotation", "rotation", "X0", "Y0", "Z0")


def datum_entry(sol) -> dict:
    """summary.json's ``datum``: its type, the defect the inner constraints removed, the
    number of their points, and for a held-image datum the exterior unknowns held."""
    entry = {"type": sol.datum.kind, "defect_removed": sol.datum_defect,
             "inner_points": None if sol.datum.inner_points is None else len(sol.datum.inner_points)}
    if sol.datum.kind == "image":
        held = sol.ix.eo < 0
        entry["held"] = {sol.net.image_ids[j]: sorted(set(EO_UNKNOWNS[k] for k in np.flatnonzero(held[j])))
                         for j in np.flatnonzero(held.any(axis=1))}
    return entry


def summary_of(result: AdjustmentResult) -> dict:
    """summary.json (docs/files.md)."""
    sol, net, pm = result.solution, result.network, result.precision
    summary = {
        "sigma0": sol.sigma0, "unit_weight_sigma_px": sol.sigma0, "image_sigma_px": image_sigma_px(net, sol.sigma0),
        "iterations": sol.iterations,
        "converged": sol.converged, "redundancy": sol.redundancy, "n_observations": sol.n_observations,
        "n_unknowns": sol.n_unknowns, "n_images": net.n_images, "n_points": net.n_points,
        "residual_space": net.residual_space, "object_units": result.units,
        "covariance_scaled_by": "a posteriori sigma0^2" if pm.scaled_by == "a_posteriori" else "1 (a priori)",
        "datum": datum_entry(sol),
        "variance_factor_test": pm.variance_factor_test, "cameras": camera_entries(result),
        "precision": pm.global_measures, "residuals": result.residuals.groups, "cost_history": sol.history,
        "rejected": [r.as_dict() for r in result.rejected],
        "removed_points": [r.as_dict() for r in result.removed_points],
        "weak_points": [str(p) for p in result.weak_points],
    }
    if result.reliability is not None:
        summary["reliability"] = reliability_summary(result)
    if result.variance_components is not None:
        summary["variance_components"] = result.variance_components.as_dict()
        summary["variance_components"]["against_a_priori_weights"] = result.weight_sensitivity
    summary["model_selection"] = model_selection_entry(result)
    summary["timing_s"] = dict(result.timing_s)
    return summary


def model_selection_entry(result: AdjustmentResult) -> dict:
    """The self-calibration's own diagnostics (no truth, docs/model-selection.md): the F
    test of each group of additional parameters and the over-parameterisation lines
    (pairs of interior parameters correlated above 0.9)."""
    from .model_selection import group_f_test, over_parameterisation
    sol = result.solution
    groups = [{"camera": g.block, "group": g.group, "parameters": list(g.parameters), "F": g.F,
               "dof": list(g.dof), "p": g.p, "critical": g.critical, "significant": g.significant}
              for g in group_f_test(sol, sol.cofactors)]
    return {"groups": groups, "over_parameterised": over_parameterisation(result.precision)}

def tables_of(result: AdjustmentResult) -> dict:
    """File name -> CSV text of every table (docs/files.md)."""
    net, rel = result.network, result.reliability
    tables = {"points.csv": points_table(result), "images.csv": images_table(result),
              "residuals.csv": residuals_table(result), "interior.csv": interior_table(result),
              "cameras.toml": cameras_toml(result)}
    if len(net.control_point):
        tables["control_residuals.csv"] = control_table(result)
    if len(result.residuals.exterior_images):
        tables["exterior_residuals.csv"] = exterior_table(result)
    if len(result.precision.distances.pairs):
        tables["distances.csv"] = distances_table(result)
    if result.rejected:
        tables["rejected.csv"] = rejected_table(result.rejected)
    if rel is not None and rel.auxiliary:
        tables["auxiliary_reliability.csv"] = auxiliary_reliability_table(rel)
    if result.variance_components is not None:
        tables["variance_components.csv"] = format_csv(*result.variance_components.table())
    return tables


def arrays_of(result: AdjustmentResult) -> dict:
    """covariance.npz: the X1 covariance with its labels, and the joint covariance of
    the chosen points."""
    pm = result.precision
    arrays = {"labels": np.array(pm.parameter_labels), "parameters": pm.parameter_covariance}
    if pm.joint_points:
        arrays["joint_points"] = np.array(pm.joint_points)
        arrays["joint"] = pm.joint_covariance
    return {"covariance.npz": arrays}


def build_results(result: AdjustmentResult, frame=None) -> Results:
    """Everything ``kembla adjust`` writes, formatted from ``result`` (docs/files.md);
    with ``frame`` (the ``adjust.geocentric.ControlFrame`` of [control] crs,
    ``Project.frame``) also the points in the control CRS (points_crs.csv) and the
    object frame in the summary."""
    summary, tables = summary_of(result), tables_of(result)
    if frame is not None:
        summary["object_frame"] = object_frame_entry(frame)
        tables["points_crs.csv"] = points_crs_table(result, frame)
    return Results(summary, tables, arrays_of(result), result.reliability)


def write_results(res: Results, out_dir):
    """Write every file atomically; summary.json last, so its presence means complete."""
    import io
    from pathlib import Path
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name, text in res.tables.items():
        atomic_write_text(out / name, text)
    for name, arrs in res.arrays.items():
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrs)
        tmp = out / f".{name}.tmp"
        tmp.write_bytes(buf.getvalue())
        tmp.replace(out / name)
    atomic_write_json(out / "summary.json", res.summary)
