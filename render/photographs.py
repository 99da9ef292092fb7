"""``kembla render``: photographs and truth of a study (a design file with a
``[render]`` section, docs/render.md).

Writes ``DIR/images/<image id>.png`` (16-bit), ``DIR/truth/cameras.json`` and
``DIR/truth/targets.csv`` (its columns in docs/render.md). Noiseless renders are kept
in ``DIR/cache/`` under a hash of everything that affects their pixels, so a rerun
reuses finished images and an interrupted run resumes; the sensor noise is applied
afterwards from its own seed. Same inputs, same seed: same bytes, whether the images
are made here or as Dask tasks (``render_study``'s ``task_map``, docs/study.md:
scale-out).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kembla.adjust.design.visibility import REASONS, visibility
from kembla.adjust.errors import InputError
from kembla.adjust.rotation import opk_from_rotation
from kembla.adjust.tables import atomic_write_json, atomic_write_text, format_csv
from kembla.adjust.toml_fields import load_toml

from .renderer import RenderSettings
from .sensor_model import SensorModel
from .truth import image_centroid, intensity_centroid, rim_ellipse, target_signal, target_truth, truth_rows

CACHE_VERSION = "kembla-render-4"  # bump whenever the rendering of pixels changes


def load_settings(path: Path) -> RenderSettings:
    """The ``[render]`` and ``[render.sensor]`` tables of a study file, validated against
    their schema (``render.settings_schema``: unknown keys, types, ranges)."""
    from kembla.adjust.schema import validate
    from .settings_schema import RenderSection
    doc = load_toml(path)
    if "render" not in doc:
        raise InputError(f"{path}: no [render] table: a study or render file needs one, even if empty "
                         f"(its fields and defaults: docs/render.md)")
    raw = doc["render"]
    return validate(RenderSection, {"render": raw}, str(path)).render.settings(raw)


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(np.ascontiguousarray(p, dtype=np.float64).tobytes())
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
    return h.hexdigest()[:32]


def windows_for(proj_ell, axes_px, visible, size, width, height):
    """Fixed-size windows (u0, v0, size, size) centred on the visible target images,
    kept inside the format."""
    c = np.round(proj_ell[visible]).astype(int)
    u0 = np.clip(c[:, 0] - size // 2, 0, max(width - size, 0))
    v0 = np.clip(c[:, 1] - size // 2, 0, max(height - size, 0))
    return np.stack([u0, v0, np.full(len(c), size), np.full(len(c), size)], axis=1)


@dataclass
class RenderPlan:
    """What every image of a study renders: the design and its ``[render]`` settings,
    cameras and stations, visibility, the truth of every target image and the size of
    the crop windows. Picklable: Monte Carlo workers render from it."""

    design: object
    settings: RenderSettings
    cams: list
    R: np.ndarray
    X0: np.ndarray
    vis: object
    truths: list
    size: int
    where: object = None   # the study file (or what names the design) in error messages

    @classmethod
    def from_study(cls, study_path) -> "RenderPlan":
        from kembla.adjust.design.design_file import load_design
        study_path = Path(study_path)
        return cls.from_design(load_design(study_path), load_settings(study_path), study_path)

    @classmethod
    def from_design(cls, design, settings: RenderSettings, where) -> "RenderPlan":
        """The plan of an in-memory design (e.g. ``adjust.design.deformed.deformed_design``)
        with its ``[render]`` settings; ``where`` names it in error messages."""
        t = design.targets
        stations = design.stations
        cams = [design.cameras[s.camera].camera for s in stations]
        R = np.array([s.R for s in stations])
        X0 = np.array([s.X0 for s in stations])
        vis = visibility(cams, R, X0, t.xyz, t.normal, t.diameter, design.triangles, design.margin_px,
                         design.max_incidence_deg, design.min_diameter_px, design.all_visible)
        if not vis.visible.any():
            counts = ", ".join(f"{k} {int((vis.reason == i).sum())}" for i, k in enumerate(REASONS)
                               if (vis.reason == i).any())
            raise InputError(f"{where}: no target is visible in any image ({counts}): check the stations, the "
                             f"camera and [visibility]")
        truths = [target_truth(cams[j], R[j], X0[j], t.xyz, t.normal, 0.5 * t.diameter) for j in range(len(stations))]
        big = max((float(np.nanmax(np.where(vis.visible[j], tr[2][:, 0], np.nan))) for j, tr in enumerate(truths)
                   if vis.visible[j].any()), default=4.0)
        size = int(8 * np.ceil((2 * (big + settings.window_margin_px + 3 * settings.psf_sigma_px) + 2) / 8))
        check_render_size(where, design, settings, cams, vis, size)
        return cls(design, settings, cams, R, X0, vis, truths, size, where)

    @property
    def crop(self) -> bool:
        """Crop windows, unless the study has coded markers (they lie outside them)."""
        return bool(self.settings.crop and not self.design.markers)

    def windows(self, j: int):
        """The crop windows of image j, or None for the full frame."""
        if not self.crop:
            return None
        _, ell, axes = self.truths[j]
        cam = self.cams[j]
        return windows_for(ell, axes, self.vis.visible[j], self.size, cam.width_px, cam.height_px)

    def render(self, renderer, j: int, seed: int) -> np.ndarray:
        """Noiseless linear radiance of image j (float32)."""
        return renderer.render_image(self.cams[j], self.R[j], self.X0[j], seed, self.windows(j)).astype(np.float32)

    def on_sensor(self, j: int, radiance: np.ndarray) -> np.ndarray:
        """The radiance of image j as the lens delivers it to the sensor: vignetted."""
        from .imaging import vignetting_map
        v = vignetting_map(self.cams[j], self.settings.vignetting, self.settings.natural_vignetting)
        r = np.asarray(radiance, dtype=np.float64)
        return r if v is None else r * v


def check_render_size(study_path, design, settings: RenderSettings, cams: list, vis, size: int,
                      max_tiles: int = 1024) -> None:
    """Refuse a render whose largest image (its full-frame arrays and the film of up to
    ``max_tiles`` crop windows of ``size`` px at once, ``render.renderer``) and scene
    (the target layout and the meshes) would exceed the memory limit
    (``adjust.size_limits``), before anything is rendered or written."""
    from kembla.adjust import size_limits
    j = int(np.argmax([c.width_px * c.height_px for c in cams]))
    cam = cams[j]
    crop = settings.crop and not design.markers
    windows = min(int(vis.visible.sum(axis=1).max()), max_tiles) * size * size if crop else 0
    faces = len(design.object_mesh.faces) + sum(len(m.faces) for m in design.obstructions)
    scene = size_limits.targets_bytes(len(design.targets.ids)) + size_limits.BYTES_PER_TARGET * faces
    size_limits.check_size({"each image": size_limits.render_image_bytes(cam.width_px, cam.height_px, windows),
                            "the scene": scene},
                           f"camera '{cam.id}' of {cam.width_px} x {cam.height_px} px", str(study_path))


def render_seed(seed: int, image: int, draw: int | None = None) -> int:
    """Mitsuba's sampler seed for image ``image``: the study's own render, or Monte Carlo
    draw ``draw`` (0, 1, ...), whose sampling noise is then drawn anew."""
    base = int(seed) * 7919 + int(image)
    return base if draw is None else (base + 1000003 * (int(draw) + 1)) % (2 ** 31 - 1)


_WORKER_RENDERERS: dict = {}


def worker_renderer(plan: RenderPlan):
    """One Mitsuba scene per process and study, kept for the next task (the scene
    set-up is slow): the renderer of a Dask worker."""
    from .renderer import Renderer
    key = id(plan.design)
    if key not in _WORKER_RENDERERS:
        _WORKER_RENDERERS.clear()
        _WORKER_RENDERERS[key] = Renderer(plan.design, plan.settings)
        _threads_of_this_worker()
    return _WORKER_RENDERERS[key]


def _threads_of_this_worker() -> None:
    """Dr.Jit's thread pool as large as the Dask worker this runs in (its ``nthreads``),
    not one thread per core in every worker: a local cluster has a worker per core."""
    try:
        from distributed import get_worker
        n = get_worker().state.nthreads
    except (ImportError, ValueError, AttributeError):  # not in a Dask worker
        return
    import drjit as dr
    if hasattr(dr, "set_thread_count") and dr.thread_count() != n:
        dr.set_thread_count(int(n))


def _write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _save_radiance(cache: Path, radiance: np.ndarray) -> None:
    tmp = cache.with_name(f".{cache.stem}.tmp.npy")
    np.save(tmp, radiance)
    os.replace(tmp, cache)


def _png(dn: np.ndarray) -> bytes:
    """The image as a PNG file's bytes (OpenCV's encoder: the bytes ``cv2.imwrite`` writes)."""
    import cv2
    ok, buf = cv2.imencode(".png", dn)
    if not ok:
        raise OSError("cannot encode the image as PNG")
    return buf.tobytes()


def photograph(plan: RenderPlan, renderer, j: int, radiance: np.ndarray | None = None, noiseless: bool = False) -> dict:
    """Image ``j`` of the study from its noiseless radiance (rendered now with the
    study's own sampler seed, ``render_seed``, when ``radiance`` is None): exposed with
    its own seeded sensor noise (``noise_seed``), as PNG bytes, with its rows of
    ``truth/targets.csv`` and its entry of ``truth/cameras.json``. Everything but the
    files: what a Dask worker does for :func:`render_study` (``radiance``: the new
    render, else None)."""
    design, settings = plan.design, plan.settings
    t = design.targets
    centres = t.xyz  # targets are drawn on the surface (render.target_surface)
    cam, R, X0 = plan.cams[j], plan.R[j], plan.X0[j]
    proj, ell, axes = plan.truths[j]
    visible = plan.vis.visible[j]
    label = design.stations[j].label
    new = radiance is None
    if new:
        radiance = plan.render(renderer, j, render_seed(settings.seed, j))
    rng = np.random.default_rng(noise_seed(settings.seed, j))
    dn, sat = SensorModel.from_dict(settings.sensor).expose(plan.on_sensor(j, radiance), rng, noiseless)
    # saturation per target: any saturated pixel within its ellipse's bounding box
    r = np.ceil(axes[:, 0]).astype(int) + 1
    cu, cv = np.round(ell[:, 0]).astype(int), np.round(ell[:, 1]).astype(int)
    sat_t = np.zeros(len(t.ids), bool)
    integral = np.pad(np.cumsum(np.cumsum(sat, 0), 1), ((1, 0), (1, 0)))
    ok = visible & np.isfinite(ell).all(axis=1)
    u0 = np.clip(cu - r, 0, cam.width_px)
    u1 = np.clip(cu + r + 1, 0, cam.width_px)
    v0 = np.clip(cv - r, 0, cam.height_px)
    v1 = np.clip(cv + r + 1, 0, cam.height_px)
    cnt = integral[v1, u1] - integral[v0, u1] - integral[v1, u0] + integral[v0, u0]
    sat_t[ok] = cnt[ok] > 0
    with np.errstate(all="ignore"):
        cen = image_centroid(cam, R, X0, centres, t.normal, 0.5 * t.diameter)
        rim = rim_ellipse(cam, R, X0, centres, t.normal, 0.5 * t.diameter)
        flash = X0 + R.T @ np.array([*map(float, settings.flash_offset), 0.0])
        lit = intensity_centroid(cam, R, X0, centres, t.normal, 0.5 * t.diameter,
                                 target_signal(settings, X0, flash))
    rows = truth_rows(label, t.ids, proj, ell, axes, plan.vis.reason[j], plan.vis.incidence_deg[j], sat_t, cen,
                      rim, lit)
    omega, phi, kappa = opk_from_rotation(R)
    camera = {"id": label, "camera": cam.id,
              "interior": {n: float(v) for n, v in zip(("c", "xp", "yp", "K1", "K2", "K3", "P1", "P2", "B1", "B2"),
                                                        cam.io_vector())},
              "width_px": cam.width_px, "height_px": cam.height_px,
              "pixel_pitch_mm": list(cam.pixel_pitch_mm),
              "X0": X0.tolist(), "R_cam_world": R.tolist(),
              "omega_phi_kappa_deg": [float(np.degrees(a)) for a in (omega, phi, kappa)]}
    return {"radiance": radiance if new else None, "variant": renderer.variant, "png": _png(dn), "rows": rows,
            "camera": camera}


def photograph_task(shared: tuple, j: int, radiance) -> dict:
    """:func:`photograph` on a Dask worker (``shared``: the plan and ``noiseless``), with
    the worker's own renderer (:func:`worker_renderer`)."""
    plan, noiseless = shared
    return photograph(plan, worker_renderer(plan), j, radiance, noiseless)


def render_study(study_path, out, noiseless: bool = False, progress=lambda *a: None, task_map=None) -> dict:
    """Render the study's images and truth into ``out`` (module docstring): the design
    and ``[render]`` settings of the study file, through :func:`render_plan`."""
    study_path = Path(study_path)
    return render_plan(RenderPlan.from_study(study_path), out, noiseless, progress, task_map)


def render_design(design, settings: RenderSettings, out, field=None, max_edge: float | None = None,
                  noiseless: bool = False, progress=lambda *a: None, task_map=None, where=None) -> dict:
    """Render an in-memory design (a study driver's entry point): its images and truth
    into ``out``, as ``kembla render`` writes them (module docstring).

    ``field``: a displacement field, (m, 3) object coordinates -> (m, 3) displacements
    in object units; the design is then rendered deformed
    (``adjust.design.deformed.deformed_design``: the mesh subdivided to ``max_edge``
    and displaced, the targets displaced and turned), and ``truth/targets.csv`` refers
    to the displaced centres. For the two epochs of a monitoring survey render epoch 1
    with ``field=zero_field`` (the same mesh, unmoved) and epoch 2 with the field, each
    into its own ``out``, with the same ``settings``: their images then differ by the
    deformation and nothing else. Cached renders are keyed by the displaced mesh and
    targets, so neither epoch is served from the other's cache. ``where`` names the
    design in error messages (default: its file). Other arguments as
    :func:`render_study`."""
    if field is not None:
        from kembla.adjust.design.deformed import deformed_design
        design = deformed_design(design, field, max_edge)
    where = where if where is not None else getattr(design, "path", "design")
    return render_plan(RenderPlan.from_design(design, settings, where), out, noiseless, progress, task_map)


def render_plan(plan: RenderPlan, out, noiseless: bool = False, progress=lambda *a: None, task_map=None) -> dict:
    """Render a plan's images and truth into ``out``.

    ``task_map``: where the images are made, a function of (task, shared, items) that
    yields ``(j, task(shared, j, item))`` as each is done, in any order
    (``experiments.monte_carlo.dask_map`` on a client: one Dask task per image, each
    rendering, exposing and encoding its image and computing its truth; the cached
    radiance is sent with its task). By default one after the other here. Renders and
    photographs are written here as they arrive (a new render into the cache at once,
    so an interrupted run keeps the finished ones), the truth tables in the order of
    the stations at the end: the same files either way."""
    from .renderer import Renderer
    study_path = plan.where
    design, settings = plan.design, plan.settings
    out = Path(out)
    t = design.targets
    stations = design.stations
    cams, R, X0, size = plan.cams, plan.R, plan.X0, plan.size
    from .variant import choose_variant
    choose_variant(settings.variant)  # a bad variant or environment fails before any folder is made
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "truth").mkdir(parents=True, exist_ok=True)
    (out / "cache").mkdir(parents=True, exist_ok=True)
    renderer = Renderer(design, settings, out / "cache" / "scene")
    scene_key = _digest(CACHE_VERSION, renderer.variant, design.object_mesh.vertices, design.object_mesh.faces,
                        [m.vertices.tolist() for m in design.obstructions], t.xyz, t.normal, t.diameter,
                        {k: v for k, v in settings.__dict__.items() if k not in ("sensor", "exr")},
                        [[m["id"], *np.asarray(m["centre"]).tolist(), *np.asarray(m["normal"]).tolist(),
                          *np.asarray(m["up"]).tolist(), m["size"]] for m in design.markers],
                        renderer.origin)
    caches = [out / "cache" / (_digest(scene_key, cams[j].io_vector(),
                                       [cams[j].width_px, cams[j].height_px, *cams[j].pixel_pitch_mm], R[j], X0[j],
                                       settings.seed, j, size if settings.crop else 0) + ".npy")
              for j in range(len(stations))]  # a loop over images
    cached = [c.exists() for c in caches]

    def items():  # the cached radiance, read as its image's turn comes
        for j in range(len(stations)):  # a loop over images
            yield j, np.load(caches[j]) if cached[j] else None
    if task_map is None:
        made = ((j, photograph(plan, renderer, j, radiance, noiseless)) for j, radiance in items())
    else:
        made = task_map(photograph_task, (plan, noiseless), items())
    rows, cam_json = [None] * len(stations), [None] * len(stations)
    for k, (j, res) in enumerate(made):  # a loop over images, as they are done
        label = stations[j].label
        if res["variant"] != renderer.variant:  # the cache names say which variant rendered the pixels
            raise InputError(f"{study_path}: a Dask worker rendered with {res['variant']}, this process with "
                             f"{renderer.variant}: give both the same variant (KEMBLA_VARIANT, docs/render.md)")
        if res["radiance"] is not None:
            _save_radiance(caches[j], np.asarray(res["radiance"], dtype=np.float32))
            wins = plan.windows(j)
            how = f"rendered ({'full frame' if wins is None else f'{len(wins)} windows of {size} px'})"
        else:
            how = "cached"
        _write_bytes(out / "images" / f"{label}.png", res["png"])
        if settings.exr:  # the noiseless linear radiance, float32 (Mitsuba's EXR writer)
            import mitsuba as mi
            radiance = res["radiance"] if res["radiance"] is not None else np.load(caches[j])
            tmp = out / "images" / f".{label}.tmp.exr"
            mi.Bitmap(np.ascontiguousarray(radiance, dtype=np.float32)).write(str(tmp))
            os.replace(tmp, out / "images" / f"{label}.exr")
        rows[j], cam_json[j] = res["rows"], res["camera"]
        progress(k + 1, len(stations), label, how)
    cols = ["image", "point", "proj_u", "proj_v", "ellipse_u", "ellipse_v", "ecc_u", "ecc_v", "visible", "reason",
            "radius_px", "incidence_deg", "semi_major_px", "semi_minor_px", "saturated", "centroid_u", "centroid_v",
            "rim_ellipse_u", "rim_ellipse_v", "intensity_u", "intensity_v"]
    table = {c: np.concatenate([r[c] for r in rows]) for c in cols}
    atomic_write_text(out / "truth" / "targets.csv",
                      format_csv(cols, [table[c].astype(str) if table[c].dtype == object else table[c] for c in cols]))
    atomic_write_json(out / "truth" / "cameras.json",
                      {"units": design.units, "target_diameter": t.diameter,
                       "variant": renderer.variant, "images": cam_json})
    return {"images": len(stations), "variant": renderer.variant, "window_px": size if settings.crop else None,
            "radiance_files": {st.label: str(caches[j]) for j, st in enumerate(stations)}}


def noise_seed(seed: int, image: int, draw: int | None = None) -> list:
    """Seed of the sensor noise of one image: ``kembla render``'s own draw, or draw
    ``draw`` (0, 1, ...) of a Monte Carlo run on the same noiseless radiance."""
    return [int(seed), 1000003, int(image)] + ([] if draw is None else [7, int(draw)])
