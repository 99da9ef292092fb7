"""How far the rounding errors of control coordinates are from independent.

A coordinate rounded to a grid of step Δ whose origin is unknown (uniform within a
cell) has the sawtooth error e(x) = Δ·round((x − o)/Δ) + o − x, uniform on ±Δ/2 with
variance Δ²/12. Two points a distance d apart along that axis share the grid, so their
errors are correlated: the sawtooth's autocorrelation with u = (d mod Δ)/Δ is

    ρ(d) = 1 − 6 u (1 − u)

(1 at d = 0 and every whole step, −½ at half a step). Points spread over a span s ≫ Δ
average it to zero, and Δ²/12 per coordinate, independent, is the right weight. Points
spread uniformly over s ≤ Δ (|d| triangular on [0, s]) have the mean correlation

    ρ̄ = 1 − 2 s/Δ + (s/Δ)² = (1 − s/Δ)²,

and their errors are mostly one common offset: heights of flat terrain rounded to
hundreds of metres. Independent weights then understate the variance of the control's
mean, σ²/n, by the factor 1 + (n − 1) ρ̄ (Ali & Brandenberger 1981 round heights too).
"""

from __future__ import annotations

import numpy as np


def sawtooth_correlation(d, step):
    """ρ(d) of two rounding errors a distance d apart on a grid of ``step`` (module doc)."""
    u = np.mod(np.abs(np.asarray(d, float)), step) / step
    return 1.0 - 6.0 * u * (1.0 - u)


def mean_rounding_correlation(span, step):
    """ρ̄ = (1 − s/Δ)² for points spread uniformly over a span s ≤ Δ, 0 beyond (module doc)."""
    r = np.clip(np.asarray(span, float) / step, 0.0, 1.0)
    return (1.0 - r) ** 2


def common_offset_factor(coordinates: np.ndarray, step) -> np.ndarray:
    """Per axis, the factor 1 + (n − 1) ρ̄ by which independent rounding weights
    understate the variance of the mean of n control coordinates (``coordinates`` (n, 3),
    ``step`` one value or one per axis; a step of 0 gives 1)."""
    xyz = np.asarray(coordinates, float)
    step = np.broadcast_to(np.asarray(step, float), (3,))
    span = xyz.max(axis=0) - xyz.min(axis=0)
    rho = np.where(step > 0, mean_rounding_correlation(span, np.where(step > 0, step, 1.0)), 0.0)
    return 1.0 + (len(xyz) - 1) * rho
