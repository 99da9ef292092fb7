"""What each station sees (SIMPAC's visibility check, Marshall 1989 §7.2).

A target is observed in an image only when it projects inside the format (with a
margin), faces the camera within the incidence-angle limit, is not hidden by the object
or an obstruction (the sight line from the target to the projection centre is cast
against every triangle), and its image is at least a minimum diameter in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from .intersect import segments_hit

VISIBLE, OUTSIDE_FORMAT, BACK_FACING, BEYOND_INCIDENCE, OCCLUDED, TOO_SMALL = range(6)
REASONS = ("visible", "outside format", "back-facing", "beyond incidence limit", "occluded", "too small")


@dataclass
class Visibility:
    reason: np.ndarray        # (n_images, n_targets) codes, VISIBLE = 0
    incidence_deg: np.ndarray  # (n_images, n_targets)
    diameter_px: np.ndarray    # (n_images, n_targets) minor axis of the target image
    uv: np.ndarray             # (n_images, n_targets, 2) projected centre

    @property
    def visible(self) -> np.ndarray:
        return self.reason == VISIBLE

    def rays_per_target(self) -> np.ndarray:
        return self.visible.sum(axis=0)

    def targets_per_image(self) -> np.ndarray:
        return self.visible.sum(axis=1)


def visibility(cameras: list[Camera], R: np.ndarray, X0: np.ndarray, xyz: np.ndarray, normal: np.ndarray,
               diameter: float, triangles: np.ndarray, margin_px: float = 10.0,
               max_incidence_deg: float = 75.0, min_diameter_px: float = 0.0,
               all_visible: bool = False) -> Visibility:
    """Visibility of every target in every image (``cameras[j]`` is image j's camera).
    ``all_visible``: SIMPAC's "all object points imaged on all photographs": every target
    in front of the camera counts as visible, whatever the format, its normal or the
    object in between."""
    n_img, n_t = len(R), len(xyz)
    reason = np.full((n_img, n_t), VISIBLE)
    d = X0[:, None, :] - xyz[None, :, :]  # target -> camera
    dist = np.linalg.norm(d, axis=2)
    cosi = np.einsum("itk,tk->it", d, normal) / dist
    inc = np.degrees(np.arccos(np.clip(cosi, -1, 1)))
    uv = np.full((n_img, n_t, 2), np.nan)
    dpx = np.zeros((n_img, n_t))
    for j in range(n_img):  # a loop over images
        cam = cameras[j]
        Xc = (xyz - X0[j]) @ R[j].T
        front = Xc[:, 2] < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            uv[j] = cam.project(Xc)
        if all_visible:
            reason[j, ~front] = OUTSIDE_FORMAT
            continue
        inside = front & (uv[j, :, 0] > margin_px) & (uv[j, :, 0] < cam.width_px - margin_px) \
            & (uv[j, :, 1] > margin_px) & (uv[j, :, 1] < cam.height_px - margin_px)
        reason[j, ~inside] = OUTSIDE_FORMAT
        dpx[j] = diameter * cam.c / np.maximum(-Xc[:, 2], 1e-12) / cam.pixel_pitch_mm[0] * np.maximum(cosi[j], 0)
    if all_visible:
        return Visibility(reason, inc, dpx, uv)
    reason[(reason == VISIBLE) & (cosi <= 0)] = BACK_FACING
    reason[(reason == VISIBLE) & (inc > max_incidence_deg)] = BEYOND_INCIDENCE
    cand = np.argwhere(reason == VISIBLE)
    if len(cand) and len(triangles):
        eps = 1e-6 * max(float(np.ptp(xyz, axis=0).max()), 1e-9)
        o = xyz[cand[:, 1]] + eps * 10 * normal[cand[:, 1]]
        blocked = segments_hit(o, X0[cand[:, 0]], triangles)
        reason[cand[blocked, 0], cand[blocked, 1]] = OCCLUDED
    reason[(reason == VISIBLE) & (dpx < min_diameter_px)] = TOO_SMALL
    return Visibility(reason, inc, dpx, uv)
