"""The correlation of rounding errors on a shared grid, against Monte Carlo over the
grid's origin."""

import numpy as np

from kembla.adjust.control_rounding import (common_offset_factor, largest_shared_value, mean_rounding_correlation,
                                            sawtooth_correlation)


def rounding_errors(x, step, rng, draws=40000):
    origin = rng.uniform(0, step, (draws, 1))
    return step * np.round((x[None] - origin) / step) + origin - x[None]


def test_two_points_errors_correlate_as_the_sawtooth(rng):
    step = 100.0
    for d in (0.0, 12.0, 25.0, 50.0, 80.0, 100.0, 237.0):
        e = rounding_errors(np.array([0.0, d]), step, rng)
        r = np.corrcoef(e.T)[0, 1]
        assert abs(r - sawtooth_correlation(d, step)) < 0.02, d      # 40,000 draws: sd of r below 0.005


def test_the_mean_rounding_error_has_the_common_offset_variance(rng):
    """Heights within 60 m, clustered ones with one outlier, and points spread over
    five steps: the variance of their mean error over Δ²/12n is the pairwise factor."""
    step = 1000.0
    cases = {"flat": rng.uniform(0, 60, 28), "spread": rng.uniform(0, 5000, 28),
             "clustered": np.r_[rng.uniform(0, 5, 27), 1000.0], "one step": rng.uniform(0, 1000, 28)}
    for name, x in cases.items():
        e = rounding_errors(x, step, rng)
        measured = e.mean(axis=1).var() / (step ** 2 / 12 / len(x))
        factor = common_offset_factor(np.column_stack([x, x, x]), [step, step, 0.0])
        assert abs(factor[0] / measured - 1) < 0.05, (name, factor, measured)   # 40,000 draws: 1 % sd
        assert factor[2] == 1.0
    assert common_offset_factor(np.column_stack([cases["flat"]] * 3), step)[0] > 20


def test_the_uniform_spread_formula_is_the_pairwise_mean(rng):
    step = 100.0
    for span in (0.0, 20.0, 50.0, 90.0):
        x = rng.uniform(0, span, 4000) if span else np.zeros(4000)
        d = x[:2000] - x[2000:]
        assert abs(sawtooth_correlation(d, step).mean() - mean_rounding_correlation(span, step)) < 0.02, span
    assert mean_rounding_correlation(20.0, 10.0) == 0.0


def test_shared_grid_values_are_counted_whatever_the_grid_origin():
    v = np.column_stack([[130.0, 230.0, 230.0, 230.0, 530.0], [7.0] * 5, np.arange(5) * 1000.0 + 3.0])
    assert largest_shared_value(v, [100.0, 50.0, 100.0]).tolist() == [3, 5, 1]
    assert largest_shared_value(v, [100.0, 0.0, 100.0]).tolist() == [3, 0, 1]
