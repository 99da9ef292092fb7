"""``kembla study BLOCK.toml --out DIR`` for an aerial block study (docs/aerial.md).

The block is simulated (``experiments.block_twin``), photographed once, and adjusted by
every method (``experiments.triangulation``) under every control configuration. For
each it reports the check points' RMSE X / Y / Z (or, with all control used, the RMS
residuals at the control, as Faig's table does) beside the published figures, and the
predicted precision against the achieved accuracy over every point not used as
control, with one verdict per method and configuration.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from kembla.adjust.aerial.transformation_block import Control
from kembla.adjust.network import CameraSetup, Network

from .block_schema import BlockFile, load_block_file
from .block_twin import BlockSpec, BlockTwin, build_twin, observe, observe_exterior, refined
from .triangulation import LABELS, MethodResult, compare_with_truth, run_methods


def block_spec(f: BlockFile) -> BlockSpec:
    b, c, k = f.block, f.camera, f.control
    return BlockSpec(name=b.name, seed=b.seed, models_per_strip=tuple(b.models_per_strip), photo_scale=b.photo_scale,
                     overlap=b.overlap, sidelap=b.sidelap, ground_height_m=b.ground_height_m, relief_m=b.relief_m,
                     relief_wavelength_m=b.relief_wavelength_m, position_sigma_m=b.position_sigma_m,
                     tilt_sigma_deg=b.tilt_sigma_deg, kappa_sigma_deg=b.kappa_sigma_deg,
                     alternate_direction=b.alternate_direction, c_mm=c.c_mm, format_mm=c.format_mm,
                     sigma_um=c.sigma_um, systematic=dict(c.systematic), horizontal=k.horizontal, vertical=k.vertical,
                     sigma_horizontal_m=k.sigma_horizontal_m, sigma_vertical_m=k.sigma_vertical_m,
                     gnss_sigma_m=k.gnss_sigma_m, attitude_sigma_deg=k.attitude_sigma_deg,
                     earth_curvature=b.earth_curvature, refraction=b.refraction)


def twin_network(twin: BlockTwin, measured_mm: np.ndarray, exterior=(None, None)) -> Network:
    """The photographs as a network of the calibrated camera (pixel coordinates), with
    ``exterior``'s observed projection centres and attitudes (``observe_exterior``)."""
    cam, spec, n = twin.camera, twin.spec, len(twin.image_ids)
    u, v = cam.image_to_pixel(measured_mm[:, 0], measured_mm[:, 1])
    sigma_px = spec.sigma_um / 1000.0 / cam.pixel_pitch_mm[0]
    positions, attitudes = exterior
    extra = {}
    if positions is not None:
        extra.update(position_image=np.arange(n), position_xyz=positions,
                     position_cov=np.broadcast_to(spec.gnss_sigma_m ** 2 * np.eye(3), (n, 3, 3)).copy())
    if attitudes is not None:
        extra.update(attitude_image=np.arange(n), attitude_R=attitudes,
                     attitude_sigma=np.full((n, 3), np.radians(spec.attitude_sigma_deg)))
    return Network([CameraSetup(cam)], list(twin.image_ids), np.zeros(n, int), list(twin.point_ids),
                   twin.pairs_image, twin.pairs_point, np.column_stack([u, v]), np.full(len(u), sigma_px), **extra)


def self_calibration(f: BlockFile, spec: BlockSpec):
    """``[methods]``'s additional parameters (Ebner's grid spacing: the image base)."""
    from .triangulation import SelfCalibration
    return SelfCalibration(f.methods.self_calibration_model, tuple(f.methods.self_calibration),
                           spec.format_mm * (1.0 - spec.overlap))


def twin_strips(twin: BlockTwin) -> dict:
    """Strip id -> image indices in flight order (the order the twin took them)."""
    out: dict = {}
    for j, s in enumerate(twin.strips):
        out.setdefault(s, []).append(j)
    return out


@dataclass
class Configuration:
    name: str
    control: Control
    check_horizontal: list
    check_vertical: list


def band_lines(twin: BlockTwin, bands: int) -> np.ndarray:
    """(n_strips, bands) x of the cross-chains in each strip: evenly spaced from its first
    to its last projection centre, both ends included."""
    order = list(dict.fromkeys(twin.strips))
    x = np.array([twin.X0_map[[j for j, s in enumerate(twin.strips) if s == sid], 0] for sid in order], object)
    return np.array([np.linspace(v.min(), v.max(), bands) for v in x])


def nearest_strip(twin: BlockTwin, y: np.ndarray) -> np.ndarray:
    """The strip whose axis (the mean y of its projection centres) is nearest each y."""
    order = list(dict.fromkeys(twin.strips))
    axes = np.array([twin.X0_map[[j for j, s in enumerate(twin.strips) if s == sid], 1].mean() for sid in order])
    return np.argmin(np.abs(np.asarray(y)[:, None] - axes[None]), axis=1)


def configuration(twin: BlockTwin, table, rng: np.random.Generator) -> Configuration:
    """The control a configuration uses (given coordinates: the truth with errors drawn
    at the control's sigmas) and the check points it leaves (Faig §6.6: horizontal
    control at the corners or everywhere; vertical control everywhere or in cross-chains
    of ``bands`` lines across the strips, each strip's ends included: a vertical control
    point belongs to the strip whose axis is nearest)."""
    spec, where = twin.spec, {str(p): k for k, p in enumerate(twin.point_ids)}
    h_used = list(twin.horizontal_ids) if table.horizontal == "all" else list(twin.horizontal_ids[:4])
    if table.vertical == "all":
        v_used = list(twin.vertical_ids)
    else:
        xy = twin.xyz_map[[where[p] for p in twin.vertical_ids], :2]
        lines = band_lines(twin, table.bands)[nearest_strip(twin, xy[:, 1])]
        near = np.abs(xy[:, :1] - lines).min(axis=1) <= table.band_width * spec.base_m
        v_used = list(np.asarray(twin.vertical_ids, object)[near])
    ids = h_used + v_used
    sigma = np.full((len(ids), 3), np.inf)
    sigma[:len(h_used), :2] = spec.sigma_horizontal_m
    sigma[len(h_used):, 2] = spec.sigma_vertical_m
    truth = twin.xyz_map[[where[p] for p in ids]]
    given = truth + np.where(np.isfinite(sigma), sigma, 0.0) * rng.normal(size=truth.shape)
    return Configuration(table.name, Control(np.array(ids, object), given, sigma),
                         [p for p in twin.horizontal_ids if p not in set(h_used)],
                         [p for p in twin.vertical_ids if p not in set(v_used)])


def _rmse(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e ** 2))) if len(e) else float("nan")


def table_figures(res: MethodResult, twin: BlockTwin, conf: Configuration) -> dict:
    """Faig's figures: RMSE X, Y over the horizontal check points and Z over the
    vertical ones; with no check points, the RMS residuals at the control (adjusted
    minus given). Beside them the RMS predicted sigma of the same quantities: of the
    check points' coordinates, or of the residuals at the control."""
    where = {str(p): k for k, p in enumerate(twin.point_ids)}
    truth = {"h": conf.check_horizontal, "v": conf.check_vertical}
    if truth["h"] or truth["v"]:
        kind = "check"
        ph, pv = res.has(conf.check_horizontal), res.has(conf.check_vertical)
        eh = res.xyz[res.index(ph), :2] - twin.xyz_map[[where[p] for p in ph], :2]
        ev = res.xyz[res.index(pv), 2] - twin.xyz_map[[where[p] for p in pv], 2]
    else:
        kind = "control"
        c = conf.control
        present = np.isin(c.point_ids.astype(str), res.has(list(map(str, c.point_ids))))
        h, v = np.isfinite(c.sigma[:, 0]) & present, np.isfinite(c.sigma[:, 2]) & present
        ph, pv = list(c.point_ids[h]), list(c.point_ids[v])
        eh = res.xyz[res.index(ph), :2] - c.xyz[h, :2]
        ev = res.xyz[res.index(pv), 2] - c.xyz[v, 2]
    vh = np.einsum("kii->ki", res.covariance[res.index(ph)])[:, :2] if ph else np.zeros((0, 2))
    vv = res.covariance[res.index(pv), 2, 2] if pv else np.zeros(0)
    if kind == "control":   # the residual's sigma: σ_given² − σ_adjusted² (the residual and the estimate are uncorrelated)
        given = conf.control.sigma[np.isin(conf.control.point_ids.astype(str), np.asarray(ph, str))][:, :2] ** 2
        vh = np.maximum(given - vh, 0.0)
        vv = np.maximum(conf.control.sigma[np.isin(conf.control.point_ids.astype(str), np.asarray(pv, str)), 2] ** 2
                        - vv, 0.0)
    sh, sv = np.sqrt(vh), np.sqrt(vv)
    return {"points": kind, "n_horizontal": len(ph), "n_vertical": len(pv),
            "rmse_m": [_rmse(eh[:, 0]), _rmse(eh[:, 1]), _rmse(ev)],
            "sigma_m": [_rmse(sh[:, 0]), _rmse(sh[:, 1]), _rmse(sv)]}


def predicted_against_achieved(res: MethodResult, twin: BlockTwin, conf: Configuration) -> dict:
    """Every ground point not used as control against the method's own covariance."""
    return compare_with_truth(res, twin.point_ids, twin.xyz_map, conf.control.point_ids, 1000.0)


def refinement_size(twin: BlockTwin, measured: np.ndarray) -> dict:
    """How far the refinement of the effects the block has moves the image points (µm):
    RMS and largest (zero where the block has neither refraction nor earth curvature)."""
    spec = twin.spec
    if not (spec.earth_curvature or spec.refraction):
        return {"rms_um": 0.0, "max_um": 0.0}
    d = np.linalg.norm(refined(twin, measured, spec.earth_curvature, spec.refraction) - measured, axis=1) * 1000.0
    return {"rms_um": float(np.sqrt(np.mean(d ** 2))), "max_um": float(d.max())}


def run_configuration(twin, net, strips, table, f: BlockFile, k: int) -> dict:
    conf = configuration(twin, table, np.random.default_rng([twin.spec.seed, 2, k]))
    m = f.methods
    results = run_methods(net, strips, conf.control, m.use, self_calibration(f, twin.spec),
                          (m.planimetric_degree, m.height_degree))
    out = {}
    for name, res in results.items():   # the methods: a handful
        out[name] = {"label": LABELS[name], **table_figures(res, twin, conf),
                     "achieved": predicted_against_achieved(res, twin, conf),
                     "sigma0": res.sigma0, "redundancy": res.redundancy, "seconds": res.seconds, "notes": res.notes}
    return {"name": conf.name, "control": {"horizontal": int(np.isfinite(conf.control.sigma[:, 0]).sum()),
                                           "vertical": int(np.isfinite(conf.control.sigma[:, 2]).sum())},
            "check": {"horizontal": len(conf.check_horizontal), "vertical": len(conf.check_vertical)},
            "methods": out}


def draw_figures(twin, f: BlockFile, draws: int, say) -> dict:
    """The check-point RMSE of every method under every configuration over ``draws``
    further photographings (their own image noise and control errors): configuration
    -> method -> {rmse_m: the RMS over the draws, rmse_sd_m: the draws' spread}."""
    spec, m = twin.spec, f.methods
    per: dict = {}
    for d in range(1, draws + 1):   # the draws: each a whole block adjustment per method
        measured = observe(twin, np.random.default_rng([spec.seed, 1, d]))
        obs = refined(twin, measured, spec.earth_curvature, spec.refraction) if m.refine else measured
        net = twin_network(twin, obs, observe_exterior(twin, np.random.default_rng([spec.seed, 3, d])))
        strips = twin_strips(twin)
        for k, table in enumerate(f.configuration):
            conf = configuration(twin, table, np.random.default_rng([spec.seed, 2, k, d]))
            results = run_methods(net, strips, conf.control, m.use, self_calibration(f, spec),
                                  (m.planimetric_degree, m.height_degree))
            for name, res in results.items():
                per.setdefault(table.name, {}).setdefault(name, []).append(
                    (table_figures(res, twin, conf)["rmse_m"], point_nees(res, twin, conf)))
        say(f"  draw {d} of {draws}")
    return {c: {name: _over_draws(v) for name, v in methods.items()} for c, methods in per.items()}


def _over_draws(runs: list) -> dict:
    rmse = np.array([r for r, _ in runs])
    nees = np.concatenate([n for _, n in runs])
    return {"draws": len(runs), "rmse_m": np.sqrt(np.mean(rmse ** 2, axis=0)).tolist(),
            "rmse_sd_m": np.std(rmse, axis=0, ddof=1).tolist() if len(runs) > 1 else [0.0] * 3,
            "mean_nees": float(nees.mean()), "inside_95": float((nees <= 7.8147279).mean())}


def point_nees(res: MethodResult, twin: BlockTwin, conf: Configuration) -> np.ndarray:
    """The NEES of every point not used as control, each with its own covariance (over
    many draws their mean is 3 and 95 % lie below the χ²(3) point 7.81 where the
    method's prediction is right)."""
    used = set(map(str, conf.control.point_ids))
    ids = res.has([str(p) for p in twin.point_ids if str(p) not in used])
    where = {str(p): k for k, p in enumerate(twin.point_ids)}
    k = res.index(ids)
    e = res.xyz[k] - twin.xyz_map[[where[p] for p in ids]]
    return np.einsum("ka,ka->k", e, np.linalg.solve(res.covariance[k], e[:, :, None])[:, :, 0])


def run_block_study(path, out, say=print, result=None, draws: int | None = None) -> dict:
    """The block study (module doc); writes ``DIR/summary.json`` and ``DIR/report.html``."""
    from pathlib import Path

    from kembla.adjust.tables import atomic_write_json, atomic_write_text
    from .block_report import report_html, summary_lines
    result = result or say
    t0 = time.perf_counter()
    f = load_block_file(path)
    spec = block_spec(f)
    twin = build_twin(spec)
    measured = observe(twin, np.random.default_rng([spec.seed, 1]))
    say(f"kembla study: {Path(path).name}: {len(twin.image_ids)} photographs in {len(spec.models_per_strip)} strips, "
        f"{len(twin.point_ids)} points, {len(measured)} image points")
    obs = refined(twin, measured, spec.earth_curvature, spec.refraction) if f.methods.refine else measured
    net = twin_network(twin, obs, observe_exterior(twin, np.random.default_rng([spec.seed, 3])))
    strips = twin_strips(twin)
    configs = []
    for k, table in enumerate(f.configuration):   # the configurations: a handful
        say(f"  {table.name}")
        configs.append(run_configuration(twin, net, strips, table, f, k))
    draws = f.block.draws if draws is None else draws
    if draws:
        over = draw_figures(twin, f, draws, say)
        for conf in configs:
            for name, r in conf["methods"].items():
                r["over_draws"] = over[conf["name"]][name]
    summary = {"name": spec.name, "photographs": len(twin.image_ids), "points": len(twin.point_ids),
               "image_points": int(len(measured)), "flying_height_m": spec.flying_height_m,
               "base_m": spec.base_m, "strip_spacing_m": spec.strip_spacing_m, "sigma_um": spec.sigma_um,
               "refinement": refinement_size(twin, measured) | {"applied": f.methods.refine},
               "configurations": configs, "published": [r.model_dump() for r in f.published],
               "source": f.source, "timing_s": {"total": time.perf_counter() - t0}}
    out = Path(out)
    atomic_write_json(out / "summary.json", summary)
    atomic_write_text(out / "report.html", report_html(summary))
    for line in summary_lines(summary):
        result(line)
    return summary
