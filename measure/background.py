"""The background of each target window and the variance of its pixels.

Pixel variance (DN²). With the sensor known (gain K in DN per electron, black level,
read noise), the EMVA 1288 model of the camera itself (EMVA 1288 eq. 9):

    σ²(I) = K · (I − black) + σ_read² + 1/12 + (prnu · (I − black))²,

so the darkest pixels — a printed dot's interior — have the *smallest* variance. With
only K known, the background's measured variance σ_b² stands for the model at the
background level b: σ²(I) = σ_b² + K · (I − b). With nothing known, σ²(I) = σ_b².

σ_b is a clipped standard deviation of the window border (3σ clipping from a MAD start,
corrected for the truncation): a median absolute deviation of integer-valued pixels is
itself an integer, and underestimated a 4 DN noise as 2.97 DN.

Backgrounds:

* ``median`` — a constant level, the median of the window border (its variance
  π/2 · σ²/n, the median's);
* ``flat_field`` — for dark targets on a lit surface (printed dots): the white level W is
  a plane fitted to the border (twice, leaving out pixels more than 3σ below it: other
  dots), and the target's signal is its contrast (W − I) / (W − black), which is
  uniform over a dot under any smooth illumination. Light is multiplicative: dividing by
  the white level is the model, subtracting a plane is not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BACKGROUNDS = ("median", "flat_field")


@dataclass(frozen=True)
class NoiseModel:
    """What is known of the sensor (docs/measure.md ``[centre]``)."""

    gain_dn_per_e: float | None = None
    black_level_dn: float | None = None
    read_noise_dn: float | None = None
    prnu: float = 0.0

    @property
    def sensor_known(self) -> bool:
        return None not in (self.gain_dn_per_e, self.black_level_dn, self.read_noise_dn)

    @property
    def black(self) -> float:
        return 0.0 if self.black_level_dn is None else float(self.black_level_dn)

    def variance(self, raw: np.ndarray, sigma_b: np.ndarray, level: np.ndarray) -> np.ndarray:
        """σ² of the raw pixel values ``raw`` (k, ...) with the windows' background noise
        ``sigma_b`` and level ``level`` (k,) (module docstring)."""
        ex = (slice(None),) + (None,) * (raw.ndim - 1)
        if self.sensor_known:
            s = np.maximum(raw - self.black, 0.0)
            return self.gain_dn_per_e * s + self.read_noise_dn ** 2 + 1 / 12 + (self.prnu * s) ** 2
        base = sigma_b[ex] ** 2
        if self.gain_dn_per_e:
            return np.maximum(base + self.gain_dn_per_e * (raw - level[ex]), 0.05 * base + 1 / 12)
        return np.broadcast_to(base, raw.shape).copy()


def border_mask(size: int, width: int = 1) -> np.ndarray:
    m = np.zeros((size, size), bool)
    m[:width], m[-width:], m[:, :width], m[:, -width:] = True, True, True, True
    return m


def clipped_sigma(x: np.ndarray, axis: int = 1) -> np.ndarray:
    """Robust standard deviation along ``axis``: 3σ clipping about the median, started
    from the MAD (floored at half a DN), divided by 0.9866 (the standard deviation of a
    normal distribution truncated at ±3σ)."""
    med = np.median(x, axis=axis, keepdims=True)
    s = np.maximum(1.4826 * np.median(np.abs(x - med), axis=axis, keepdims=True), 0.5)
    for _ in range(2):  # two clipping passes
        keep = np.abs(x - med) <= 3 * s
        n = np.maximum(keep.sum(axis=axis, keepdims=True), 2)
        mean = np.where(keep, x, 0).sum(axis=axis, keepdims=True) / n
        s = np.sqrt(np.where(keep, (x - mean) ** 2, 0).sum(axis=axis, keepdims=True) / (n - 1)) / 0.9866
        s = np.maximum(s, 1e-6)
    return np.squeeze(s, axis)


@dataclass
class Background:
    """The windows' backgrounds: the level at every pixel (k, S, S), the border noise
    σ_b (k,), and the covariance of the level's parameters (k, p, p) with their design
    rows (S, S, p): p = 1 (median) or 3 (plane in u, v)."""

    level: np.ndarray
    sigma_b: np.ndarray
    param_cov: np.ndarray
    design: np.ndarray


def median_background(stack: np.ndarray) -> Background:
    k, S, _ = stack.shape
    border = stack[:, border_mask(S)]
    b = np.median(border, axis=1)
    sb = clipped_sigma(border)
    var_b = 0.5 * np.pi * sb ** 2 / border.shape[1]
    return Background(np.broadcast_to(b[:, None, None], stack.shape).copy(), sb, var_b[:, None, None],
                      np.ones((S, S, 1)))


def plane_background(stack: np.ndarray, noise: NoiseModel, dark: bool = True) -> Background:
    """White level as a plane through the border (two pixels wide), refitted without the
    pixels more than 3σ on the target's side of it (neighbouring targets)."""
    k, S, _ = stack.shape
    g = np.arange(S) + 0.5 - 0.5 * S
    design = np.stack(np.broadcast_arrays(np.ones((S, S)), g[None, :], g[:, None]), axis=-1)  # 1, u, v
    bm = border_mask(S, 2)
    A = design[bm]                                   # (m, 3)
    y = stack[:, bm]                                 # (k, m)
    keep = np.ones(y.shape, bool)
    for _ in range(2):  # fit, drop outliers on the target's side, fit again
        W = keep[:, :, None] * A[None]
        N = np.einsum("kma,mb->kab", W, A)
        q = np.linalg.solve(N, np.einsum("kma,km->ka", W, y)[..., None])[..., 0]
        res = y - q @ A.T
        sb = clipped_sigma(res)
        keep = (-res if dark else res) <= 3 * sb[:, None]
    level = np.einsum("ka,ija->kij", q, design)
    var = noise.variance(y, sb, q[:, 0])   # border pixel variances
    Wv = keep[:, :, None] * A[None] / var[:, :, None]
    cov = np.linalg.inv(np.einsum("kma,mb->kab", Wv, A))
    return Background(level, sb, cov, design)
