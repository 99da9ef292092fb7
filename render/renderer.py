"""Rendering the photographs of a study: full frames or crop windows, noiseless linear
radiance (the sensor model is applied afterwards, ``render.sensor_model``)."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class RenderSettings:
    """The ``[render]`` section of a study file (docs/render.md). A file's table is
    validated by ``render.settings_schema.RenderTable``, whose defaults are these."""

    spp: int = 16
    material: str = "retro"            # retro | printed
    retro_coefficient: float = 329.0   # retro sheeting's R_A at zero angles, sr⁻¹ (render.retro_sheeting)
    dark_reflectance: float = 0.05     # the object behind retro targets
    object_reflectance: float = 0.8    # the white surface of printed targets
    dot_reflectance: float = 0.03      # printed dots
    ring_diameter: float = 0.0         # a dark ring around every target out to this diameter (object units)
    ring_reflectance: float = 0.02
    flash_intensity: float = 1.0       # point light near the projection centre (W/sr, scene units)
    flash_offset: tuple = (0.0, 0.0)   # the flash's offset from the projection centre, camera x, y (object units)
    ambient: float = 0.0               # constant environment radiance
    crop: bool = True                  # render windows around the targets only
    window_margin_px: int = 4
    psf_sigma_px: float = 0.0          # Gaussian point-spread function, linear radiance
    vignetting: tuple = ()             # V(r) = 1 + v1 r² + v2 r⁴ + v3 r⁶, r in mm (render.imaging)
    natural_vignetting: bool = False   # and the cos⁴ law
    f_number: float = 0.0              # thin-lens defocus (0: pinhole)
    focus_distance: float = 0.0        # object units
    exr: bool = False
    seed: int = 1
    variant: str | None = None
    sensor: dict = field(default_factory=dict)


class Renderer:
    """Holds one Mitsuba scene of a design and renders any window of any station."""

    def __init__(self, design, settings: RenderSettings, folder: Path | None = None):
        from .variant import choose_variant
        self.variant = choose_variant(settings.variant)
        import mitsuba as mi
        from . import camera_sensor
        from .scene import scene_dict
        camera_sensor.register()
        self.mi = mi
        self.design, self.settings = design, settings
        from kembla.adjust.units import mm_per_unit
        from .scene import scene_origin
        self.mm_per_unit = mm_per_unit(design.units)
        self.origin = scene_origin(design)
        self.folder = Path(folder or tempfile.mkdtemp(prefix="kembla-render-"))
        self._scene_dict = lambda w, h: scene_dict(design, settings, self._sensor_props(w, h), self.folder,
                                                   key=str(id(self)), origin=self.origin)
        self._scenes = {}

    def _place(self, params, sensor, camera, R, X0):
        """Camera and flash of one station, in the scene frame."""
        s = self.settings
        X0s = np.asarray(X0, float) - self.origin
        sensor.set_camera(camera, R, X0s, s.f_number, s.focus_distance)
        fx, fy = (float(v) for v in s.flash_offset)
        params["flash.position"] = [float(x) for x in X0s + np.asarray(R).T @ np.array([fx, fy, 0.0])]
        params.update()

    def _sensor_props(self, w, h):
        fmt = "luminance" if self.variant.endswith("mono") else "rgb"
        return {"type": "kembla_camera", "key": f"{id(self)}:{w}x{h}", "mm_per_unit": self.mm_per_unit,
                "film": {"type": "hdrfilm", "width": int(w), "height": int(h), "rfilter": {"type": "box"},
                         "pixel_format": fmt, "sample_border": False},
                "sampler": {"type": "multijitter", "sample_count": int(self.settings.spp)}}

    def _scene(self, w, h):
        key = (int(w), int(h))
        if key not in self._scenes:  # one scene per window size: kernels are reused within it
            from . import camera_sensor
            scene = self.mi.load_dict(self._scene_dict(*key))
            self._scenes[key] = (scene, self.mi.traverse(scene), camera_sensor.sensor(f"{id(self)}:{key[0]}x{key[1]}"))
        return self._scenes[key]

    def render_window(self, camera, R, X0, u0: int, v0: int, w: int, h: int, seed: int) -> np.ndarray:
        """Linear radiance of the pixels [u0, u0 + w) x [v0, v0 + h), (h, w)."""
        scene, params, sensor = self._scene(w, h)
        s = self.settings
        sensor.set_window(float(u0), float(v0), float(w), float(h))
        self._place(params, sensor, camera, R, X0)
        img = np.array(self.mi.render(scene, seed=int(seed), spp=int(s.spp)), dtype=np.float64)
        return img[..., 0] if img.ndim == 3 and img.shape[2] == 1 else img.reshape(h, w, -1).mean(axis=2)

    def render_tiles(self, camera, R, X0, u0, v0, w: int, h: int, seed: int, max_tiles: int = 1024):
        """Many windows of w x h pixels in one render call (a mosaic film): (k, h, w)."""
        out = []
        for start in range(0, len(u0), max_tiles):  # batches of tiles (usually one)
            uu, vv = u0[start:start + max_tiles], v0[start:start + max_tiles]
            cols = int(np.ceil(np.sqrt(len(uu))))
            rows = int(np.ceil(len(uu) / cols))
            scene, params, sensor = self._scene(cols * w, rows * h)
            s = self.settings
            sensor.set_tiles(uu, vv, w, h, cols, rows)
            self._place(params, sensor, camera, R, X0)
            img = np.array(self.mi.render(scene, seed=int(seed) + start, spp=int(s.spp)), dtype=np.float64)
            img = img.reshape(rows * h, cols * w, -1).mean(axis=2)
            mosaic = img.reshape(rows, h, cols, w).transpose(0, 2, 1, 3).reshape(rows * cols, h, w)
            out.append(mosaic[:len(uu)])
        return np.concatenate(out, axis=0)

    def render_image(self, camera, R, X0, seed: int, windows=None) -> np.ndarray:
        """The full format (H, W): rendered everywhere, or only in ``windows`` ((k, 4)
        arrays of u0, v0, w, h; zero elsewhere). Applies the point-spread function."""
        from scipy.ndimage import gaussian_filter
        H, W = camera.height_px, camera.width_px
        if windows is None:
            img = self.render_window(camera, R, X0, 0, 0, W, H, seed)
            return gaussian_filter(img, self.settings.psf_sigma_px) if self.settings.psf_sigma_px else img
        img = np.zeros((H, W))
        windows = np.asarray(windows, int).reshape(-1, 4)
        if len(windows) == 0:
            return img
        size_w, size_h = int(windows[:, 2].max()), int(windows[:, 3].max())
        tiles = self.render_tiles(camera, R, X0, windows[:, 0], windows[:, 1], size_w, size_h, seed)
        for (u0, v0, _, _), part in zip(windows, tiles):  # paste the tiles (a loop over windows)
            w, h = size_w, size_h
            if self.settings.psf_sigma_px:
                part = gaussian_filter(part, self.settings.psf_sigma_px)
            # windows may reach past the format: keep the part inside it
            a0, b0 = max(u0, 0), max(v0, 0)
            a1, b1 = min(u0 + w, W), min(v0 + h, H)
            if a1 > a0 and b1 > b0:
                img[b0:b1, a0:a1] = part[b0 - v0:b1 - v0, a0 - u0:a1 - u0]
        return img
