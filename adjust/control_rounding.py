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
mean, σ²/n, by the factor (1/n) Σ_ij ρ(x_i − x_j), 1 + (n − 1) ρ̄ on average (Ali &
Brandenberger 1981 round heights too).

Rounded coordinates do not show how the points lie within a step, so the factor needs
the true coordinates (a simulation's); from the rounded ones alone kembla can only see
that many points share one grid value (:func:`largest_shared_value`), which is where
the independence may fail.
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


def common_offset_factor(true_coordinates: np.ndarray, step) -> np.ndarray:
    """Per axis, the factor (1/n) Σ_ij ρ(x_i − x_j) by which independent weights of
    step²/12 understate the variance of the mean rounding error of n points at their
    true coordinates (``true_coordinates`` (n, 3); ``step`` one value or one per axis,
    0: not rounded, factor 1)."""
    xyz = np.asarray(true_coordinates, float)
    step = np.broadcast_to(np.asarray(step, float), (3,))
    out = np.ones(3)
    for a in np.flatnonzero(step > 0):
        d = xyz[:, None, a] - xyz[None, :, a]
        out[a] = sawtooth_correlation(d, step[a]).sum() / len(xyz)
    return out


def largest_shared_value(rounded: np.ndarray, step) -> np.ndarray:
    """Per axis, how many of the rounded coordinates share the most common grid value
    (``rounded`` (n, 3) on a grid of ``step``, whatever its origin; 0 where the step is 0)."""
    v = np.asarray(rounded, float)
    step = np.broadcast_to(np.asarray(step, float), (3,))
    out = np.zeros(3, int)
    for a in np.flatnonzero(step > 0):
        cells = np.round((v[:, a] - v[:, a].min()) / step[a]).astype(np.int64)
        out[a] = np.bincount(cells - cells.min()).max()
    return out
