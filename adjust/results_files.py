"""What ``kembla adjust`` writes (docs/files.md): summary.json and CSV tables.

Everything is computed first and written afterwards, each file atomically, so a failed
run leaves no half-written output.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .bundle import Solution
from .camera import IO_NAMES, IO_UNITS
from .covariance import Cofactors
from .precision import (distance_sigma, ellipsoids, global_measures, lambda_max, parameter_significance,
                        variance_factor_test)
from .rotation import opk_from_rotation, rotation_from_vector
from .tables import atomic_write_json, atomic_write_text, format_csv
from .unknowns import unknown_name

MM_PER_UNIT = {"m": 1000.0, "mm": 1.0, "cm": 10.0, "km": 1e6}


@dataclass
class Results:
    summary: dict
    tables: dict  # file name -> CSV text
    arrays: dict  # file name -> dict of arrays (npz)
    reliability: object = None   # adjust.reliability.Reliability, unless [reliability] test = "none"


def opk_sigmas(R: np.ndarray, Q_theta: np.ndarray) -> np.ndarray:
    """Standard deviations (rad) of omega, phi, kappa from the 3x3 cofactors of the
    rotation increment δθ (R ← exp([δθ]×) R), by numerical differentiation."""
    h = 1e-7
    base = np.stack(opk_from_rotation(R), axis=-1)
    J = np.zeros((len(R), 3, 3))
    for a in range(3):  # three perturbations, vectorised over images
        d = np.zeros(3)
        d[a] = h
        plus = np.stack(opk_from_rotation(rotation_from_vector(d) @ R), axis=-1)
        diff = (plus - base + np.pi) % (2 * np.pi) - np.pi
        J[:, :, a] = diff / h
    cov = J @ Q_theta @ np.swapaxes(J, 1, 2)
    return np.sqrt(np.maximum(np.einsum("kii->ki", cov), 0.0))


def image_residuals_px(sol: Solution) -> np.ndarray:
    """(m, 2) image residuals in pixels, u right and v down (the solver's are in mm, y up)."""
    v = sol.lin.image["v"]
    pitch = sol.net.pixel_pitch()[sol.net.obs_image]
    return np.stack([v[:, 0] / pitch[:, 0], -v[:, 1] / pitch[:, 1]], axis=1)


def build_results(sol: Solution, covariance: str = "a_posteriori", units: str = "m",
                  joint_points: list | None = None, elapsed: float | None = None,
                  distance_pairs: list | None = None, reliability_options: dict | None = None,
                  rejected: list | None = None, snooping_stopped: str | None = None,
                  reliability=None, variance_components=None) -> Results:
    """Everything ``kembla adjust`` writes, computed in memory (docs/files.md).

    ``distance_pairs``: extra (point index, point index) pairs whose adjusted distance
    and standard error are reported besides the distance observations. ``reliability``:
    the ``adjust.reliability.Reliability`` of ``sol`` when already computed (data
    snooping ends with it), else it is computed here. ``variance_components``: the
    ``adjust.variance_components.VarianceComponents`` the covariances of ``sol`` were
    scaled by, for summary.json, variance_components.csv and residuals.csv."""
    t0 = time.perf_counter()
    net, st = sol.net, sol.state
    cf = Cofactors(sol)
    vf = sol.sigma0**2 if covariance == "a_posteriori" else 1.0
    Qp = cf.params()
    ix = cf.ix
    sig_x1 = np.sqrt(np.maximum(np.diag(Qp), 0.0) * vf)
    corr = Qp / np.sqrt(np.outer(np.diag(Qp), np.diag(Qp)).clip(1e-300))

    # interior orientation per block
    status = net.block_status()
    cameras, io_rows = [], []
    for b in range(net.n_blocks):
        cols = ix.io[b]
        est = cols >= 0
        params = {n: float(st.io[b, k]) for k, n in enumerate(IO_NAMES)}
        sig = {n: float(sig_x1[cols[k]]) for k, n in enumerate(IO_NAMES) if est[k]}
        names = [n for k, n in enumerate(IO_NAMES) if est[k]]
        sub = corr[np.ix_(cols[est], cols[est])]
        high = [[names[a], names[c], float(sub[a, c])] for a in range(len(names))
                for c in range(a + 1, len(names)) if abs(sub[a, c]) > 0.95]
        additional = [k for k in range(3, 10) if est[k]]
        t, p, signif = parameter_significance(st.io[b, additional], sig_x1[cols[additional]], sol.redundancy)
        cameras.append({
            "id": net.block_label(b),
            "parameters": params,
            "sigmas": sig,
            "units": dict(IO_UNITS),
            "status": {n: ["fixed", "free", "weighted"][status[b, k]] for k, n in enumerate(IO_NAMES)},
            "correlations_above_0.95": high,
            "significance": {IO_NAMES[k]: {"t": float(tt), "p": float(pp), "significant": bool(ss)}
                             for k, tt, pp, ss in zip(additional, t, p, signif)},
        })
        for k, n in enumerate(IO_NAMES):
            io_rows.append((net.block_label(b), n, st.io[b, k], sig_x1[cols[k]] if est[k] else 0.0,
                            ["fixed", "free", "weighted"][status[b, k]], IO_UNITS[n]))

    # exterior orientation
    eo_sig = np.zeros((net.n_images, 6))
    Q_theta = np.zeros((net.n_images, 3, 3))
    for a in range(6):
        sel = ix.eo[:, a] >= 0
        eo_sig[sel, a] = sig_x1[ix.eo[sel, a]]
    has = (ix.eo[:, :3] >= 0).all(axis=1)
    if has.any():
        e3 = ix.eo[has, :3]
        Q_theta[has] = Qp[e3[:, :, None], e3[:, None, :]] * vf
    omega, phi, kappa = opk_from_rotation(st.R)
    s_opk = np.degrees(opk_sigmas(st.R, Q_theta))
    images_csv = format_csv(
        ["image", "camera", "X0", "Y0", "Z0", "omega_deg", "phi_deg", "kappa_deg",
         "sigma_X0", "sigma_Y0", "sigma_Z0", "sigma_omega_deg", "sigma_phi_deg", "sigma_kappa_deg"],
        [np.array(net.image_ids), np.array([net.block_label(b) for b in net.image_block]),
         st.X0[:, 0], st.X0[:, 1], st.X0[:, 2], np.degrees(omega), np.degrees(phi), np.degrees(kappa),
         eo_sig[:, 3], eo_sig[:, 4], eo_sig[:, 5], s_opk[:, 0], s_opk[:, 1], s_opk[:, 2]])

    # object points
    Qpts = cf.point_blocks() * vf
    Qlep = cf.limiting_point_blocks() * vf
    free = ~net.fixed_coordinates
    axes, dirs = ellipsoids(Qpts)
    sd = np.sqrt(np.maximum(np.einsum("kii->ki", Qpts), 0.0))
    sl = np.sqrt(np.maximum(np.einsum("kii->ki", Qlep), 0.0))
    kind = np.full(net.n_points, "free", dtype=object)
    kind[net.control_point] = "control"
    kind[net.fixed_coordinates.any(axis=1)] = "partly fixed"
    kind[net.fixed_coordinates.all(axis=1)] = "fixed"
    points_csv = format_csv(
        ["point", "X", "Y", "Z", "sigma_X", "sigma_Y", "sigma_Z", "cov_XY", "cov_XZ", "cov_YZ",
         "lep_sigma_X", "lep_sigma_Y", "lep_sigma_Z", "axis_a", "axis_b", "axis_c",
         "a_X", "a_Y", "a_Z", "b_X", "b_Y", "b_Z", "rays", "kind"],
        [np.array(net.point_ids), st.xyz[:, 0], st.xyz[:, 1], st.xyz[:, 2], sd[:, 0], sd[:, 1], sd[:, 2],
         Qpts[:, 0, 1], Qpts[:, 0, 2], Qpts[:, 1, 2], sl[:, 0], sl[:, 1], sl[:, 2],
         axes[:, 0], axes[:, 1], axes[:, 2], dirs[:, 0, 0], dirs[:, 1, 0], dirs[:, 2, 0],
         dirs[:, 0, 1], dirs[:, 1, 1], dirs[:, 2, 1], net.rays_per_point(), kind.astype(str)])

    # residuals
    img = sol.lin.image
    pitch = net.pixel_pitch()[net.obs_image]
    v_px = image_residuals_px(sol)
    w_norm = np.linalg.norm(img["e"], axis=1)
    ro = {"test": "baarda", "alpha": 0.001, "power": 0.8, **(reliability_options or {})}
    rel = None
    cols = ["image", "point", "x_px", "y_px", "vx_px", "vy_px", "normalised"]
    vals = [np.array(net.image_ids)[net.obs_image], np.array(net.point_ids)[net.obs_point],
            net.obs_uv[:, 0], net.obs_uv[:, 1], v_px[:, 0], v_px[:, 1], w_norm]
    if ro["test"] != "none":
        from .reliability import reliability as compute_reliability
        rel = reliability or compute_reliability(sol, cf, ro["alpha"], ro["power"], ro["test"] == "pope")
        mdb_px = rel.mdb_mm / pitch
        cols += ["redundancy_x", "redundancy_y", "w_x", "w_y", "tau_x", "tau_y", "mdb_x_px", "mdb_y_px",
                 "bar_delta", "mdb_effect"]
        vals += [rel.redundancy[:, 0], rel.redundancy[:, 1], rel.w[:, 0], -rel.w[:, 1], rel.tau[:, 0],
                 -rel.tau[:, 1], mdb_px[:, 0], mdb_px[:, 1], rel.bar_delta.max(axis=1),
                 np.linalg.norm(rel.effect, axis=2).max(axis=1)]
    if variance_components is not None:
        cols.append("sigma_factor")
        vals.append(np.sqrt(variance_components.observation_factors(net)))
    residuals_csv = format_csv(cols, vals)
    tables = {"points.csv": points_csv, "images.csv": images_csv, "residuals.csv": residuals_csv,
              "interior.csv": format_csv(["camera", "parameter", "value", "sigma", "status", "units"],
                                         [np.array(c) for c in zip(*io_rows)])}
    groups = {"image": {"n": int(len(w_norm)), "rms_px": float(np.sqrt((v_px**2).mean())),
                        "rms_normalised": float(np.sqrt((img["e"] ** 2).mean()))}}
    for g in sol.lin.groups:
        groups[g.name] = {"n": int(len(g.e)), "rms_normalised": float(np.sqrt((g.e**2).mean()))}
    if len(sol.lin.control_e):
        groups["control"] = {"n": int(len(sol.lin.control_e)),
                             "rms_normalised": float(np.sqrt((sol.lin.control_e**2).mean()))}
    if len(net.control_point):
        d = st.xyz[net.control_point] - net.control_xyz
        cols = ["point", "vX", "vY", "vZ"]
        vals = [np.array(net.point_ids)[net.control_point], d[:, 0], d[:, 1], d[:, 2]]
        if rel is not None and rel.control is not None:
            c = rel.control
            for name, arr in (("redundancy", c.redundancy), ("w", c.w), ("tau", c.tau), ("mdb", c.mdb)):
                cols += [f"{name}_{x}" for x in "XYZ"]
                vals += [arr[:, 0], arr[:, 1], arr[:, 2]]
        tables["control_residuals.csv"] = format_csv(cols, vals)
    groups_by_name = {g.name: g for g in sol.lin.groups}
    if "position" in groups_by_name or "attitude" in groups_by_name:
        # exterior orientation observations: estimated minus observed
        rows = np.unique(np.concatenate([net.position_image, net.attitude_image]))
        dpos = np.full((len(rows), 3), np.nan)
        datt = np.full((len(rows), 3), np.nan)
        where = {j: k for k, j in enumerate(rows)}
        for k, j in enumerate(net.position_image):
            dpos[where[j]] = st.X0[j] - net.position_xyz[k]
        if len(net.attitude_image):
            from .rotation import vector_from_rotation
            psi = vector_from_rotation(st.R[net.attitude_image] @ np.swapaxes(net.attitude_R, 1, 2))
            for k, j in enumerate(net.attitude_image):
                datt[where[j]] = np.degrees(psi[k])
        tables["exterior_residuals.csv"] = format_csv(
            ["image", "vX0", "vY0", "vZ0", "v_rx_deg", "v_ry_deg", "v_rz_deg"],
            [np.array(net.image_ids)[rows], dpos[:, 0], dpos[:, 1], dpos[:, 2], datt[:, 0], datt[:, 1], datt[:, 2]])
    pairs = [tuple(p) for p in net.distance_points] + [tuple(p) for p in (distance_pairs or [])]
    if pairs:
        # adjusted distances and their standard errors (Marshall 1989 eq. 6.22)
        nd = len(net.distance_value)
        a = np.array([p[0] for p in pairs])
        b = np.array([p[1] for p in pairs])
        dist = np.linalg.norm(st.xyz[a] - st.xyz[b], axis=1)
        sig = np.array([distance_sigma(cf.joint([i, k]) * vf, st.xyz[i], st.xyz[k]) for i, k in pairs])
        observed = np.concatenate([net.distance_value, np.full(len(pairs) - nd, np.nan)])
        sig_obs = np.concatenate([net.distance_sigma, np.full(len(pairs) - nd, np.nan)])
        tables["distances.csv"] = format_csv(
            ["from", "to", "observed", "sigma_observed", "adjusted", "sigma_adjusted", "residual"],
            [np.array(net.point_ids)[a], np.array(net.point_ids)[b], observed, sig_obs, dist, sig,
             dist - observed])
    # global measures
    mm = MM_PER_UNIT.get(units, float("nan"))
    zc = np.abs(img["zc"]) * float(np.linalg.det(sol.frame)) ** (1.0 / 3.0)  # into the output frame
    c_obs = st.io[net.image_block[net.obs_image], 0]
    scale_number = float(np.mean(zc * mm / c_obs)) if np.isfinite(mm) else None
    sig_img_mm = float(np.sqrt(np.mean(np.einsum("kii->k", net.observations_mm()[1]) / 2)))
    sig_img_mm *= np.sqrt(vf)
    # q = sigma_c / (S sigma) with sigma_c and the image precision in the same unit
    gm = global_measures(Qpts, st.xyz, free, scale_number, sig_img_mm / mm if np.isfinite(mm) else None)
    if np.isfinite(mm):
        for k in ("sigma_c", "sigma_xy", "sigma_z", "range_c", "range_xy", "range_z"):
            gm[f"{k}_mm"] = gm[k] * mm
    gm["lambda_max"] = lambda_max(cf, vf)
    gm["scale_number"] = scale_number
    sigma_px_rms = float(np.sqrt(np.mean(np.einsum("kii->k", net.obs_cov_px) / 2)))
    summary = {
        "sigma0_px": sol.sigma0 * sigma_px_rms,
        "sigma0": sol.sigma0,
        "iterations": sol.iterations,
        "converged": sol.converged,
        "redundancy": sol.redundancy,
        "n_observations": sol.n_observations,
        "n_unknowns": sol.n_unknowns,
        "n_images": net.n_images,
        "n_points": net.n_points,
        "residual_space": net.residual_space,
        "object_units": units,
        "covariance_scaled_by": "a posteriori sigma0^2" if covariance == "a_posteriori" else "1 (a priori)",
        "datum": {"type": sol.datum.kind, "defect_removed": sol.datum_defect,
                  "inner_points": None if sol.datum.inner_points is None else len(sol.datum.inner_points)},
        "variance_factor_test": variance_factor_test(sol.cost, sol.redundancy),
        "cameras": cameras,
        "precision": gm,
        "residuals": groups,
        "cost_history": sol.history,
        "rejected": [r.as_dict() for r in (rejected or [])],
    }
    if rejected:
        rj = [r.as_dict() for r in rejected]
        keys = ["image", "point", "x_px", "y_px", "w", "critical", "mdb_px", "iteration", "reason"]
        tables["rejected.csv"] = format_csv(keys, [np.array([r[k] for r in rj]) for k in keys])
    if rel is not None:
        crit = rel.tau_critical if ro["test"] == "pope" else rel.w_critical
        stat = np.abs(rel.tau if ro["test"] == "pope" else rel.w).max(axis=1)
        eff = np.linalg.norm(rel.effect, axis=2).max(axis=1) * MM_PER_UNIT.get(units, 1.0)
        eff_summary = None if not np.isfinite(eff).any() else {"median": float(np.nanmedian(eff)),
                                                               "max": float(np.nanmax(eff))}
        r_img = rel.redundancy.sum()
        summary["reliability"] = {
            "test": ro["test"], "alpha_per_coordinate": rel.alpha0, "power": rel.beta0, "delta0": rel.delta0,
            "boundary": crit, "above_boundary": int((stat > crit).sum()), "max_statistic": float(stat.max()),
            # Marshall 1989 Table 6.2: the average redundancy and the reliability measures
            "image_redundancy": float(r_img), "mean_redundancy_number": float(rel.redundancy.mean()),
            "min_redundancy_number": float(rel.redundancy.min()),
            "mdb_px": {"median": float(np.median(mdb_px)), "max": float(mdb_px.max())},
            "mdb_effect_on_point_mm": eff_summary,
            "bar_delta": {"median": float(np.median(rel.bar_delta)), "max": float(rel.bar_delta.max())},
            "rejection": "on" if ro.get("reject") else "off",
            # Marshall Table 6.2 (Caspary 1987), in px⁻²: tr(P Q_v P) max, tr(P Q_l̂ P) min
            "trace_PQvP_px-2": float((rel.pqvp * pitch**2).sum()),
            "trace_PQlP_px-2": float(((rel.p - rel.pqvp) * pitch**2).sum()),
            "mean_external_1_minus_f": float(1 - rel.redundancy.mean()),
        }
        if snooping_stopped:
            summary["reliability"]["rejection_stopped"] = snooping_stopped
        if rel.control is not None:
            c = rel.control
            cstat = c.statistic(ro["test"] == "pope").max(axis=1)
            summary["reliability"]["control"] = {
                "n": int(len(c.point)), "redundancy": float(c.redundancy.sum()),
                "max_statistic": float(cstat.max()),
                # tested, never rejected automatically: a wrong control point is for a person to judge
                "above_boundary": [{"point": net.point_ids[p], "statistic": float(v)}
                                   for p, v in zip(c.point, cstat) if v > crit],
            }
        if rel.auxiliary:
            use_tau = ro["test"] == "pope"
            rows = [(g.name, lbl, comp, g.redundancy[k, a], g.w[k, a], g.tau[k, a], g.mdb[k, a])
                    for g in rel.auxiliary for k, lbl in enumerate(g.labels) for a, comp in enumerate(g.components)]
            tables["auxiliary_reliability.csv"] = format_csv(
                ["group", "id", "component", "redundancy", "w", "tau", "mdb"], [np.array(c) for c in zip(*rows)])
            summary["reliability"]["auxiliary"] = {
                g.name: {"n": len(g.labels), "redundancy": float(g.redundancy.sum()),
                         "max_statistic": float(g.statistic(use_tau).max()),
                         "above_boundary": [{"id": lbl, "statistic": float(v)}
                                            for lbl, v in zip(g.labels, g.statistic(use_tau).max(axis=1)) if v > crit]}
                for g in rel.auxiliary}
    if variance_components is not None:
        from .variance_components import weight_sensitivity
        summary["variance_components"] = variance_components.as_dict()
        summary["variance_components"]["against_a_priori_weights"] = weight_sensitivity(sol, variance_components, cf=cf)
        tables["variance_components.csv"] = format_csv(*variance_components.table())
    arrays = {"covariance.npz": {"labels": np.array([unknown_name(lbl, net, key=True) for lbl in ix.labels]),
                                 "parameters": Qp * vf}}
    if joint_points:
        idx = [net.point_ids.index(p) for p in joint_points]
        arrays["covariance.npz"]["joint_points"] = np.array(joint_points)
        arrays["covariance.npz"]["joint"] = cf.joint(idx) * vf
    summary["timing_s"] = {"adjustment": elapsed, "covariance_and_measures": time.perf_counter() - t0}
    return Results(summary, tables, arrays, rel)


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
