"""Pre-analysis of a designed network: simulate, adjust, read the expected precision
(SIMPAC, Marshall 1989 ch. 7).

The designed stations see the targets the visibility check lets through; image
observations are the exact projections plus seeded noise of the camera's image
precision; the adjustment uses the design's datum and self-calibration, and the
precision is propagated with the a priori variance factor (design precision, not the
scatter of one noise draw). Total and limiting error propagation (Marshall eq. 4.13,
4.20) are both reported, and datum-invariant measures from the free network besides.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..bundle import SolverOptions, adjust
from ..covariance import Cofactors
from ..datum import DatumSpec
from ..errors import InputError
from ..network import CameraSetup, Network, State
from ..precision import distance_sigma, global_measures, lambda_max
from ..project_file import auto_minimal_constraints
from ..simulate import simulate_observations
from ..results_files import MM_PER_UNIT
from .targets import spread_subset
from .visibility import REASONS, Visibility, visibility


@dataclass
class Analysis:
    net: Network
    truth: State
    visibility: Visibility
    observed_targets: np.ndarray   # indices of targets in the adjustment (>= 2 rays)
    solution: object
    cofactors: Cofactors
    summary: dict


def _network(design, stations, vis, keep, rng):
    cam_ids = list(design.cameras)
    setups = [CameraSetup.self_calibrating(design.cameras[c].camera, free=design.self_calibration)
              for c in cam_ids]
    image_camera = np.array([cam_ids.index(s.camera) for s in stations])
    remap = np.full(len(design.targets.ids), -1)
    remap[keep] = np.arange(len(keep))
    img, tgt = np.nonzero(vis.visible[:, keep])
    pid = [design.targets.ids[k] for k in keep]
    sig = np.array([design.cameras[cam_ids[c]].sigma_px for c in image_camera])[img]
    tmpl = Network(setups, [s.label for s in stations], image_camera, pid, img, tgt,
                   np.zeros((len(img), 2)), sig)
    R = np.array([s.R for s in stations])
    X0 = np.array([s.X0 for s in stations])
    truth = State.from_network(tmpl, R, X0, design.targets.xyz[keep])
    cams = [st.camera for st in setups]
    net, _ = simulate_observations(tmpl, truth, cams, sig if design.noise else 0.0, rng)
    net.obs_cov_px = sig[:, None, None] ** 2 * np.eye(2)
    return net, truth, remap


def _with_datum(design, net, truth, remap, datum):
    from dataclasses import replace
    if datum == "free":
        inner = None
        if design.inner_points is not None:
            inner = remap[design.inner_points]
            inner = inner[inner >= 0]
        return net, DatumSpec("free", inner)
    held = np.zeros((net.n_points, 3), bool)
    for k, axes in design.fixed:
        if remap[k] >= 0:
            for ax in axes:
                held[remap[k], "XYZ".index(ax)] = True
    if datum == "minimal":
        if not held.any():
            held = auto_minimal_constraints(truth.xyz, np.ones(net.n_points, bool), net.obs_point,
                                            bool(design.scale_bars))
        return _bars(design, replace(net, fixed_coordinates=held), truth, remap), DatumSpec("control")
    cp = remap[design.control]
    cp = cp[cp >= 0]
    if design.control_sigma is None:
        fixed = held.copy()
        fixed[cp] = True
        out = replace(net, fixed_coordinates=fixed)
    else:
        out = replace(net, fixed_coordinates=held, control_point=cp, control_xyz=truth.xyz[cp],
                      control_cov=np.repeat((design.control_sigma ** 2 * np.eye(3))[None], len(cp), 0))
    return _bars(design, out, truth, remap), DatumSpec("control")


def _bars(design, net, truth, remap):
    from dataclasses import replace
    pairs = [(remap[a], remap[b], s) for a, b, s in design.scale_bars if remap[a] >= 0 and remap[b] >= 0]
    if not pairs:
        return net
    p = np.array([(a, b) for a, b, _ in pairs])
    d = np.linalg.norm(truth.xyz[p[:, 0]] - truth.xyz[p[:, 1]], axis=1)
    return replace(net, distance_points=p, distance_value=d, distance_sigma=np.array([s for *_, s in pairs]))


def _measures(sol, cf, net, mm, sigma_image_mm, diameter=None, free=None):
    Q = cf.point_blocks()
    lep = cf.limiting_point_blocks()
    free = ~net.fixed_coordinates if free is None else free
    zc = np.abs(sol.lin.image["zc"])
    c = sol.state.io[net.image_block[net.obs_image], 0]
    S = float(np.mean(zc * mm / c))
    tep_m = global_measures(Q, sol.state.xyz, free, S, sigma_image_mm / mm)
    lep_m = global_measures(lep, sol.state.xyz, free, S, sigma_image_mm / mm)
    if diameter:
        for m in (tep_m, lep_m):
            m["diameter"] = diameter
            m["proportional_precision"] = diameter / m["sigma_c"]
    return Q, lep, tep_m, lep_m, S


def _mm(m: dict, mm: float) -> dict:
    """Means and ranges in mm, with q and the proportional precision."""
    out = {f"{k}_mm": m[k] * mm for k in ("sigma_c", "sigma_xy", "sigma_z", "range_xy", "range_z")}
    out["q"] = m.get("q")
    out["proportional_precision"] = m["proportional_precision"]
    return out


def analyse(design, stations=None, rng: np.random.Generator | None = None, datum: str | None = None) -> Analysis:
    """Visibility, simulation, adjustment and precision of ``design`` (or of the given
    subset of stations)."""
    stations = design.stations if stations is None else stations
    rng = np.random.default_rng(design.seed) if rng is None else rng
    cams = [design.cameras[s.camera].camera for s in stations]
    R = np.array([s.R for s in stations])
    X0 = np.array([s.X0 for s in stations])
    t = design.targets
    vis = visibility(cams, R, X0, t.xyz, t.normal, t.diameter, design.triangles, design.margin_px,
                     design.max_incidence_deg, design.min_diameter_px, design.all_visible)
    keep = np.flatnonzero(vis.rays_per_target() >= 2)
    if len(keep) < 4:
        raise InputError(f"{design.path}: no target is visible in two images (only {len(keep)} are): "
                         f"check stations, camera and visibility limits")
    net0, truth, remap = _network(design, stations, vis, keep, rng)
    datum = datum or design.datum
    net, spec = _with_datum(design, net0, truth, remap, datum)
    sol = adjust(net, truth, spec, SolverOptions(tolerance=1e-8))
    cf = Cofactors(sol)
    mm = MM_PER_UNIT.get(design.units, 1000.0)
    sig_img = float(np.mean([design.cameras[s.camera].sigma_image_mm for s in stations]))
    Q, lep, tep_m, lep_m, S = _measures(sol, cf, net, mm, sig_img, design.diameter)
    sd = np.sqrt(np.maximum(np.einsum("kii->ki", Q), 0)) * mm
    sl = np.sqrt(np.maximum(np.einsum("kii->ki", lep), 0)) * mm
    counts = {REASONS[k]: int((vis.reason == k).sum()) for k in range(len(REASONS))}
    summary = {
        "name": design.name,
        "n_stations": len(stations),
        "n_targets": len(t.ids),
        "n_targets_adjusted": int(len(keep)),
        "n_observations": int(len(net.obs_point)),
        "datum": datum,
        "self_calibration": list(design.self_calibration),
        "sigma_image_mm": sig_img,
        "scale_number": S,
        "sigma_c_mm": tep_m["sigma_c"] * mm,
        "sigma_xy_mm": tep_m["sigma_xy"] * mm,
        "sigma_z_mm": tep_m["sigma_z"] * mm,
        "range_xy_mm": tep_m["range_xy"] * mm,
        "range_z_mm": tep_m["range_z"] * mm,
        "q": tep_m["q"],
        "proportional_precision": tep_m["proportional_precision"],
        "lambda_max_mm2": lambda_max(cf, 1.0) * mm * mm,
        "limiting": _mm(lep_m, mm),
        "sigma0_simulated": sol.sigma0,
        "visibility": {"reasons": counts,
                       "rays_per_target": {t.ids[k]: int(n) for k, n in enumerate(vis.rays_per_target())},
                       "targets_per_image": {s.label: int(n) for s, n in zip(stations, vis.targets_per_image())}},
        "points": [{"id": net.point_ids[i], "sigma_x_mm": sd[i, 0], "sigma_y_mm": sd[i, 1], "sigma_z_mm": sd[i, 2],
                    "lep_sigma_x_mm": sl[i, 0], "lep_sigma_y_mm": sl[i, 1], "lep_sigma_z_mm": sl[i, 2],
                    "rays": int(r)} for i, r in enumerate(net.rays_per_point())],
    }
    # datum-invariant measures (Marshall §11.2): the free network, and distances
    free_sol = sol if datum == "free" else adjust(net0, truth, DatumSpec("free"), SolverOptions(tolerance=1e-8))
    free_cf = cf if datum == "free" else Cofactors(free_sol)
    Qf = free_cf.point_blocks()
    fm = global_measures(Qf, free_sol.state.xyz, None, S, sig_img / mm)
    if design.diameter:
        fm["proportional_precision"] = design.diameter / fm["sigma_c"]
    pairs = spread_subset(truth.xyz, min(4, net.n_points))
    dist = []
    for a in range(len(pairs)):
        for b in range(a + 1, len(pairs)):
            i, k = int(pairs[a]), int(pairs[b])
            dist.append({"from": net.point_ids[i], "to": net.point_ids[k],
                         "length": float(np.linalg.norm(truth.xyz[i] - truth.xyz[k])),
                         "sigma_mm": distance_sigma(cf.joint([i, k]), sol.state.xyz[i], sol.state.xyz[k]) * mm})
    if net.fixed_coordinates.any():
        # Marshall's tables count held coordinates, at zero variance, in their means
        allc = np.ones_like(net.fixed_coordinates)
        _, _, t_all, l_all, _ = _measures(sol, cf, net, mm, sig_img, design.diameter, allc)
        summary["with_held_coordinates"] = {"total": _mm(t_all, mm), "limiting": _mm(l_all, mm)}
    summary["subsets"] = {}
    for name, idx in design.subsets.items():
        k = remap[idx]
        k = k[k >= 0]
        gm = global_measures(Q[k], sol.state.xyz[k], ~net.fixed_coordinates[k])
        sk = sd[k]
        summary["subsets"][name] = {"n": int(len(k)), "sigma_c_mm": gm["sigma_c"] * mm,
                                    "sigma_xy_mm": gm["sigma_xy"] * mm, "sigma_z_mm": gm["sigma_z"] * mm,
                                    "range_xy_mm": gm["range_xy"] * mm, "range_z_mm": gm["range_z"] * mm,
                                    "max_sigma_mm": sk.max(axis=0).tolist() if len(k) else []}
    summary["free_network"] = _mm(fm, mm)
    summary["distances"] = dist
    return Analysis(net, truth, vis, keep, sol, cf, summary)
