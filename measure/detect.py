"""Finding candidate target images: a local (adaptive) threshold suited to uneven
illumination, connected components, and filters on area, shape, contrast and
saturation; rejected candidates are counted by reason.

For speed on large images the local mean is taken on a 4x reduced image and the
threshold interpolated back (one full-size pass), the robust noise on a subsample, and components are labelled on the
mask reduced 2x by a 2x2 maximum (targets closer than two pixels merge and fail the
shape test); moments then come from the full-resolution mask pixels.
"""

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


#: integer images keep their type when the offset is at least this many DN: the threshold
#: is then interpolated in integers, which moves it by less than 1 DN
INTEGER_OFFSET_DN = 10.0


def _local_threshold(a: np.ndarray, block: int, offset: float | None):
    """Threshold image local mean + offset (box ``block``) and the offset used (default
    5 x the robust noise of the image minus its local mean, on a 7x subsample).

    On large images the mean is taken on a 4x reduced image and the offset added there,
    so that only one full-size pass (the interpolation back) is made; the noise sample
    reads the reduced mean by bilinear interpolation at the sample positions. Integer
    images are never converted as a whole: the reduced image is, and the threshold
    comes back in the image's type (floored, so that a > t ⟺ a > ⌊t⌋ where the
    reduced threshold is exact) when the offset is large enough; else the image is
    taken in float32."""
    H, W = a.shape
    f = 4 if min(H, W) >= 16 * block // 4 else 1
    if f == 1:
        a = a.astype(np.float32, copy=False)
        local = cv2.blur(a, (block, block))
        sub = (a[::7, ::7] - local[::7, ::7]).ravel()
    else:
        small = cv2.resize(a, (W // f, H // f), interpolation=cv2.INTER_AREA).astype(np.float32)
        k = max(3, (block // f) | 1)
        local = cv2.blur(small, (k, k))
        ys, xs = np.mgrid[0:H:7, 0:W:7].astype(np.float32)
        sx, sy = (W // f) / W, (H // f) / H  # cv2.resize maps pixel centres: (x + 0.5) s - 0.5
        at = cv2.remap(local, (xs + 0.5) * sx - 0.5, (ys + 0.5) * sy - 0.5, cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE)
        sub = (a[::7, ::7].astype(np.float32) - at).ravel()
    med = np.partition(sub, len(sub) // 2)[len(sub) // 2]
    dev = np.abs(sub - med)
    noise = 1.4826 * float(np.partition(dev, len(dev) // 2)[len(dev) // 2]) + 1e-12
    off = 5 * noise if offset is None else float(offset)
    thr = local + np.float32(off)
    if f != 1:
        if a.dtype in (np.uint8, np.uint16) and off >= INTEGER_OFFSET_DN:
            top = np.iinfo(a.dtype).max
            thr = cv2.resize(np.clip(np.floor(thr), 0, top).astype(a.dtype), (W, H), interpolation=cv2.INTER_LINEAR)
        else:
            a = a.astype(np.float32, copy=False)
            thr = cv2.resize(thr, (W, H), interpolation=cv2.INTER_LINEAR)
    return a, thr, off


def detect(img: np.ndarray, polarity: str = "bright", block: int = 51, offset: float | None = None,
           min_area: int = 6, max_area: int = 20000, min_fill: float = 0.6, min_contrast: float | None = None,
           saturation: float | None = None) -> Blobs:
    """Candidate targets in a single-channel image (any dtype).

    ``polarity``: "bright" (retro-reflective on dark) or "dark" (printed dots on white).
    Threshold: pixel > local mean (box ``block``) + ``offset`` (default: 5 × the robust
    noise of the image minus its local mean); ``min_fill``: the component's area over
    that of its moment ellipse.
    """
    a = np.asarray(img)
    if a.dtype not in (np.uint8, np.uint16):
        a = a.astype(np.float32)
    if polarity == "dark":
        a = a.max() - a
    a, thr, off = _local_threshold(a, block, offset)
    mask = cv2.compare(a, thr, cv2.CMP_GT)  # 255 where above the local mean + offset
    H, W = mask.shape
    He, We = H - H % 2, W - W % 2
    pooled = cv2.dilate(mask[:He, :We], np.ones((2, 2), np.uint8), anchor=(0, 0))[::2, ::2]
    n, lab, _, _ = cv2.connectedComponentsWithStats(pooled, connectivity=8)
    pts = cv2.findNonZero(mask[:He, :We])
    reasons = {r: 0 for r in REJECT_REASONS}
    if pts is None or n <= 1:
        return Blobs(np.zeros((0, 2)), np.zeros((0, 4), int), np.zeros(0), reasons)
    pts = pts.reshape(-1, 2)
    xs, ys = pts[:, 0].astype(np.int64), pts[:, 1].astype(np.int64)
    labels = lab[ys // 2, xs // 2] - 1
    m = n - 1
    area = np.bincount(labels, minlength=m).astype(float)
    mx = np.bincount(labels, xs, m) / np.maximum(area, 1)
    my = np.bincount(labels, ys, m) / np.maximum(area, 1)
    x0 = np.full(m, W)
    y0 = np.full(m, H)
    x1 = np.full(m, -1)
    y1 = np.full(m, -1)
    np.minimum.at(x0, labels, xs)
    np.minimum.at(y0, labels, ys)
    np.maximum.at(x1, labels, xs)
    np.maximum.at(y1, labels, ys)
    dx, dy = xs - mx[labels], ys - my[labels]
    cxx = np.bincount(labels, dx * dx, m) / np.maximum(area, 1) + 1 / 12
    cyy = np.bincount(labels, dy * dy, m) / np.maximum(area, 1) + 1 / 12
    cxy = np.bincount(labels, dx * dy, m) / np.maximum(area, 1)
    ell_area = 4 * np.pi * np.sqrt(np.maximum(cxx * cyy - cxy**2, 1e-12))
    keep = area > 0

    def drop(cond, why):
        nonlocal keep
        reasons[why] += int((keep & cond).sum())
        keep &= ~cond

    drop(area < min_area, "too small")
    drop(area > max_area, "too large")
    drop((x0 <= 0) | (y0 <= 0) | (x1 >= W - 1) | (y1 >= H - 1), "touches border")
    drop(area / ell_area < min_fill, "not elliptical")
    if min_contrast is not None:
        peak = np.zeros(m)
        np.maximum.at(peak, labels, a[ys, xs].astype(float) - thr[ys, xs] + off)  # above the local mean
        drop(peak < min_contrast, "low contrast")
    if saturation is not None:
        sat = np.zeros(m, bool)
        np.logical_or.at(sat, labels, np.asarray(img)[ys, xs] >= saturation)
        drop(sat, "saturated")
    k = np.flatnonzero(keep)
    centre = np.stack([mx[k] + 0.5, my[k] + 0.5], axis=1)
    bbox = np.stack([x0[k], y0[k], x1[k] - x0[k] + 1, y1[k] - y0[k] + 1], axis=1)
    return Blobs(centre, bbox, area[k], reasons)
