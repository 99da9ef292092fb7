"""Benchmark: a 24-megapixel image of 100 targets at 16 samples per pixel.

Full frame with kembla's sensor (the camera model traced per sample, here with
distortion), full frame with Mitsuba's built-in perspective sensor (no distortion), and
kembla's crop windows around the 100 targets. Prints samples per second and the ratios;
targets: our sensor at most 1.1x the built-in one, crop windows at least 20x
faster than the full frame.

    .venv/bin/python bench/bench_render.py [--spp 16] [--width 6000 --height 4000]
"""

import argparse
import os
import platform
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

DESIGN = """
[camera]
id = "cam"
c = 24.0
width_px = {w}
height_px = {h}
pixel_pitch_mm = {pitch}
[object]
shape = "plate"
width = 2.0
height = 2.0
thickness = 0.01
[targets]
layout = "grid"
spacing = 0.2
diameter = 0.03
facing = [[0, -1, 0]]
[[station]]
position = [0.0, -3.2, 0.0]
look_at = [0.0, 0.0, 0.0]
label = "S1"
[analysis]
datum = "free"
"""


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--width", type=int, default=6000)
    ap.add_argument("--height", type=int, default=4000)
    args = ap.parse_args()
    from kembla.adjust.design.design_file import load_design
    from kembla.render.renderer import Renderer, RenderSettings
    folder = Path(tempfile.mkdtemp())
    pitch = 0.0039 * 6000 / args.width
    (folder / "d.toml").write_text(DESIGN.format(w=args.width, h=args.height, pitch=pitch))
    d = load_design(folder / "d.toml")
    s = RenderSettings(spp=args.spp, crop=False)
    r = Renderer(d, s, folder / "scene")
    import mitsuba as mi
    from kembla.render.reference_sensor import perspective_props
    from kembla.render.scene import scene_dict
    from kembla.render.photographs import windows_for
    from kembla.render.truth import target_truth
    cam = d.cameras["cam"].camera
    st = d.stations[0]
    n_px = cam.width_px * cam.height_px
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, variant {r.variant}")
    print(f"image {cam.width_px} x {cam.height_px} ({n_px / 1e6:.1f} Mpx), {len(d.targets.ids)} targets, "
          f"{args.spp} spp")

    def timed(label, fn, samples, repeat=2):
        fn()  # first call compiles the kernels
        dt = np.inf
        for _ in range(repeat):  # best of two: this machine's timings vary
            t0 = time.perf_counter()
            out = fn()
            dt = min(dt, time.perf_counter() - t0)
        print(f"  {label}: {dt:.2f} s, {samples / dt / 1e6:.1f} M samples/s")
        return dt, out

    distorted = replace(cam, K1=2e-4, K2=-1e-7, P1=1e-5, P2=-1e-5, B1=1e-4)
    t_ours, _ = timed("our sensor, full frame (with distortion)",
                      lambda: r.render_image(distorted, st.R, st.X0, 1), n_px * args.spp)
    t_plain, _ = timed("our sensor, full frame (no distortion)",
                       lambda: r.render_image(cam, st.R, st.X0, 1), n_px * args.spp)
    X0 = st.X0 - r.origin  # the scene frame (render.scene: centred on the targets)
    sd = scene_dict(d, s, perspective_props(cam, st.R, X0, args.spp), r.folder, origin=r.origin)
    sd["flash"]["position"] = [float(v) for v in X0]
    ref_scene = mi.load_dict(sd)
    t_ref, _ = timed("built-in perspective sensor, full frame",
                     lambda: mi.render(ref_scene, seed=1, spp=args.spp), n_px * args.spp)
    _, ell, axes = target_truth(distorted, st.R, st.X0, d.targets.xyz, d.targets.normal, 0.5 * d.targets.diameter)
    size = int(8 * np.ceil((2 * axes[:, 0].max() + 10) / 8))
    wins = windows_for(ell, axes, np.ones(len(ell), bool), size, cam.width_px, cam.height_px)
    t_crop, _ = timed(f"our sensor, {len(wins)} crop windows of {size} px",
                      lambda: r.render_image(distorted, st.R, st.X0, 2, wins), len(wins) * size * size * args.spp)
    print(f"ratio our sensor / built-in: {t_ours / t_ref:.2f} with distortion (target <= 1.1), "
          f"{t_plain / t_ref:.2f} without")
    print(f"speed-up crop windows / full frame: {t_ours / t_crop:.1f}x (target >= 20x)")


if __name__ == "__main__":
    main()
