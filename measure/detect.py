"""Finding candidate target images: a local (adaptive) threshold suited to uneven
illumination, connected components, and filters on area, shape, contrast and
saturation; rejected candidates are counted by reason."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

REJECT_REASONS = ("too small", "too large", "touches border", "not elliptical", "low contrast", "saturated")


@dataclass
class Blobs:
    centre: np.ndarray    # (k, 2) rough centres (pixels, our convention: +0.5)
    bbox: np.ndarray      # (k, 4) x, y, w, h of the component (integer pixel indices)
    area: np.ndarray      # (k,)
    rejected: dict = field(default_factory=dict)


def detect(img: np.ndarray, polarity: str = "bright", block: int = 51, offset: float | None = None,
           min_area: int = 6, max_area: int = 20000, min_fill: float = 0.6, min_contrast: float | None = None,
           saturation: float | None = None) -> Blobs:
    """Candidate targets in a single-channel image (any dtype).

    ``polarity``: "bright" (retro-reflective on dark) or "dark" (printed dots on white).
    Threshold: pixel > local mean (box ``block``) + ``offset`` (default: 5 × the robust
    noise of the image minus its local mean); ``min_fill``: the component's area over that of its moment ellipse.
    """
    a = img.astype(np.float64)
    if polarity == "dark":
        a = a.max() - a
    local = cv2.blur(a, (block, block))
    hp = a - local  # the robust noise of the high-passed image, not its global spread
    noise = 1.4826 * np.median(np.abs(hp - np.median(hp))) + 1e-12
    off = 5 * noise if offset is None else offset
    mask = (a > local + off).astype(np.uint8)
    n, lab, stats, cent = cv2.connectedComponentsWithStats(mask, connectivity=8)
    stats, cent = stats[1:], cent[1:] + 0.5  # OpenCV centres at integers -> ours
    area = stats[:, cv2.CC_STAT_AREA].astype(float)
    x, y, w, h = (stats[:, i] for i in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
    H, W = a.shape
    reasons = {r: 0 for r in REJECT_REASONS}
    keep = np.ones(len(area), bool)

    def drop(cond, why):
        nonlocal keep
        reasons[why] += int((keep & cond).sum())
        keep &= ~cond

    drop(area < min_area, "too small")
    drop(area > max_area, "too large")
    drop((x <= 0) | (y <= 0) | (x + w >= W) | (y + h >= H), "touches border")
    # fill factor against the moment ellipse, from second moments of each component
    idx = np.flatnonzero(keep)
    if len(idx):
        ys, xs = np.nonzero(lab)
        labels = lab[ys, xs] - 1
        sel = np.isin(labels, idx)
        ys, xs, labels = ys[sel], xs[sel], labels[sel]
        m = np.bincount(labels, minlength=len(area)).astype(float)
        mx = np.bincount(labels, xs, len(area)) / np.maximum(m, 1)
        my = np.bincount(labels, ys, len(area)) / np.maximum(m, 1)
        dx, dy = xs - mx[labels], ys - my[labels]
        cxx = np.bincount(labels, dx * dx, len(area)) / np.maximum(m, 1) + 1 / 12
        cyy = np.bincount(labels, dy * dy, len(area)) / np.maximum(m, 1) + 1 / 12
        cxy = np.bincount(labels, dx * dy, len(area)) / np.maximum(m, 1)
        ell_area = 4 * np.pi * np.sqrt(np.maximum(cxx * cyy - cxy**2, 1e-12))
        drop(area / ell_area < min_fill, "not elliptical")
        if min_contrast is not None:
            peak = np.zeros(len(area))
            np.maximum.at(peak, labels, a[ys, xs])
            drop(peak - local[np.clip(np.round(cent[:, 1]).astype(int), 0, H - 1),
                              np.clip(np.round(cent[:, 0]).astype(int), 0, W - 1)] < min_contrast, "low contrast")
        if saturation is not None:
            sat = np.zeros(len(area), bool)
            np.logical_or.at(sat, labels, img[ys, xs] >= saturation)
            drop(sat, "saturated")
    k = np.flatnonzero(keep)
    return Blobs(cent[k], np.stack([x[k], y[k], w[k], h[k]], 1), area[k], reasons)
