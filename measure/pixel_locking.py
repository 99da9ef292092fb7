"""The pixel-locking bias of a centroid: a centroid weights each pixel's signal at the
pixel's centre, while the light inside a pixel lies spread over it. For a target image a
few pixels wide the centroid of the pixel-integrated image is therefore off the area
centroid by a sub-pixel amount that depends on where the image falls on the grid (the
"S-curve" of centroiding): 0.003 px RMS, up to 0.013 px, for the demo's 5 px targets.

The bias of each measured target is that of its predicted image at the measured place:
the pixel coverage of a uniform ellipse of the predicted shape, sampled 16 x 16 times a
pixel, its centroid, minus the ellipse's centre. (The template model's straight-edge
coverage, ``measure.lsm``, puts 2-4 % too much area into ellipses this small, which its
fit absorbs but a bias prediction cannot.)
"""

from __future__ import annotations

import numpy as np


SAMPLES = 32        # per pixel and axis
LARGEST_PX = 8.0    # images with a larger semi-axis are left alone: their bias is below 0.001 px


def pixel_locking(uv: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """Bias (k, 2) px of the centroid of pixel-integrated uniform ellipses of shape M
    (k, 2, 2), (p − c)ᵀ M (p − c) ≤ 1, centred at ``uv`` (k, 2)."""
    out = np.zeros((len(uv), 2))
    semi_major = 1.0 / np.sqrt(np.linalg.eigvalsh(np.nan_to_num(shape)).clip(1e-12)[:, 0])
    small = np.flatnonzero(np.isfinite(uv).all(axis=1) & (semi_major <= LARGEST_PX))
    if len(small):
        out[small] = _bias(uv[small], shape[small], int(np.ceil(semi_major[small].max())) + 2)
    return out


def _bias(uv, shape, half):
    corner = np.floor(uv) - half
    g = (np.arange(2 * half * SAMPLES) + 0.5) / SAMPLES                  # sample positions in a window
    p = np.arange(2 * half) + 0.5                                        # pixel centres
    out = np.empty((len(uv), 2))
    for start in range(0, len(uv), 16):  # a loop over chunks of targets (memory)
        sl = slice(start, start + 16)
        du = corner[sl, 0, None, None] + g[None, None, :] - uv[sl, 0, None, None]
        dv = corner[sl, 1, None, None] + g[None, :, None] - uv[sl, 1, None, None]
        M = shape[sl]
        inside = (M[:, 0, 0, None, None] * du * du + 2 * M[:, 0, 1, None, None] * du * dv
                  + M[:, 1, 1, None, None] * dv * dv) <= 1
        n = len(M)
        img = inside.reshape(n, 2 * half, SAMPLES, 2 * half, SAMPLES).mean(axis=(2, 4))
        s = img.sum(axis=(1, 2))
        out[sl] = np.stack([(img * p[None, None, :]).sum(axis=(1, 2)), (img * p[None, :, None]).sum(axis=(1, 2))],
                           1) / s[:, None]
    return out + corner - uv
