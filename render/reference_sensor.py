"""Mitsuba's built-in perspective sensor set up for a distortion-free kembla camera: the
reference our own sensor is checked against (tests) and timed against (bench)."""

from __future__ import annotations

import numpy as np


def perspective_props(camera, R, X0, spp: int, fmt: str = "luminance") -> dict:
    """``perspective`` sensor properties equivalent to ``camera`` (c, xp, yp, pixel
    pitch; square pixels; no distortion) at R_cam_world, X0."""
    import mitsuba as mi
    W, H = camera.width_px, camera.height_px
    px, py = camera.pixel_pitch_mm
    if abs(px - py) > 1e-12 * px:
        raise ValueError("the built-in perspective sensor needs square pixels")
    fov = float(np.degrees(2 * np.arctan(0.5 * W * px / camera.c)))
    view = -np.asarray(R)[2]   # the camera looks along its -z
    up = np.asarray(R)[1]      # image y up
    to_world = mi.ScalarTransform4f().look_at(origin=[float(v) for v in X0],
                                              target=[float(v) for v in np.asarray(X0) + view],
                                              up=[float(v) for v in up])
    return {"type": "perspective", "fov": fov, "fov_axis": "x", "to_world": to_world,
            "principal_point_offset_x": float(-camera.xp / (W * px)),
            "principal_point_offset_y": float(camera.yp / (H * py)),
            "near_clip": 1e-3, "far_clip": 1e7,
            "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"},
                     "pixel_format": fmt, "sample_border": False},
            "sampler": {"type": "multijitter", "sample_count": int(spp)}}
