"""The pixel-locking bias of a centroid: a centroid weights each pixel's signal at the
pixel's centre, while the light inside a pixel lies spread over it. For a target image a
few pixels wide the centroid of the pixel-integrated image is therefore off the area
centroid by a sub-pixel amount that depends on where the image falls on the grid (the
"S-curve" of centroiding): 0.003 px RMS, up to 0.013 px, for the demo's 5 px targets.

The bias of each measured target is that of its predicted image at the measured place:
a uniform ellipse (p − c)ᵀ M (p − c) ≤ 1 of the predicted shape. Per axis the centroid of
its pixel-integrated image is ∫ (⌊u⌋ + ½) h(u) du / ∫ h(u) du, h(u) the ellipse's chord at
abscissa u, so the bias is the chord-weighted mean of the sawtooth ⌊u⌋ + ½ − u: a
one-dimensional integral, sampled 256 times a pixel.
"""

from __future__ import annotations

import numpy as np

SAMPLES = 256   # per pixel, along each axis


def _axis_bias(c, m_aa, m_ab, m_bb):
    """Bias along axis a of the centroid of pixel-integrated ellipses: centres c (k,)
    on that axis, shape entries M_aa, M_ab, M_bb (k,)."""
    half = np.sqrt(m_bb / np.maximum(m_aa * m_bb - m_ab * m_ab, 1e-300))   # the ellipse's half extent in a
    n = int(np.ceil(2 * np.nanmax(half) * SAMPLES)) + 1
    t = np.linspace(-1.0, 1.0, n)[None, :]
    x = half[:, None] * t                                                 # offsets from the centre
    disc = (m_ab[:, None] * x) ** 2 - m_bb[:, None] * (m_aa[:, None] * x * x - 1.0)
    chord = 2.0 * np.sqrt(np.maximum(disc, 0.0)) / m_bb[:, None]
    u = c[:, None] + x
    saw = np.floor(u) + 0.5 - u
    return (saw * chord).sum(axis=1) / chord.sum(axis=1)


def pixel_locking(uv: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """Bias (k, 2) px of the centroid of pixel-integrated uniform ellipses of shape M
    (k, 2, 2), (p − c)ᵀ M (p − c) ≤ 1, centred at ``uv`` (k, 2); zero where either is
    undefined."""
    out = np.zeros((len(uv), 2))
    ok = np.flatnonzero(np.isfinite(uv).all(axis=1) & np.isfinite(shape).all(axis=(1, 2))
                        & (shape[:, 0, 0] > 0) & (shape[:, 1, 1] > 0))
    if len(ok):
        M, c = shape[ok], uv[ok]
        out[ok, 0] = _axis_bias(c[:, 0], M[:, 0, 0], M[:, 0, 1], M[:, 1, 1])
        out[ok, 1] = _axis_bias(c[:, 1], M[:, 1, 1], M[:, 0, 1], M[:, 0, 0])
    return out
