"""The correlation of rounding errors on a shared grid, against Monte Carlo over the
grid's origin."""

import numpy as np

from kembla.adjust.control_rounding import common_offset_factor, mean_rounding_correlation, sawtooth_correlation


def rounding_errors(x, step, rng, draws=40000):
    origin = rng.uniform(0, step, (draws, 1))
    return step * np.round((x[None] - origin) / step) + origin - x[None]


def test_two_points_errors_correlate_as_the_sawtooth(rng):
    step = 100.0
    for d in (0.0, 12.0, 25.0, 50.0, 80.0, 100.0, 237.0):
        e = rounding_errors(np.array([0.0, d]), step, rng)
        r = np.corrcoef(e.T)[0, 1]
        assert abs(r - sawtooth_correlation(d, step)) < 0.02, d      # 40,000 draws: sd of r below 0.005


def test_the_mean_of_points_on_a_short_span_has_the_common_offset_variance(rng):
    step = 1000.0
    for span in (60.0, 150.0, 300.0, 5000.0):
        x = np.sort(rng.uniform(0, span, 28))
        e = rounding_errors(x, step, rng)
        measured = e.mean(axis=1).var() / (step ** 2 / 12 / len(x))
        pairs = sawtooth_correlation(x[:, None] - x[None], step)
        assert abs(measured / (pairs.sum() / len(x)) - 1) < 0.05, span
        # the spread formula (a uniform spread over the points' range): close where the
        # errors are mostly one offset; beyond a step it claims independence
        expected = common_offset_factor(np.column_stack([x, x, x]), step)[0]
        assert abs(expected / measured - 1) < 0.15 if span < step else expected == 1.0, (span, expected, measured)
    assert mean_rounding_correlation(0.0, 10.0) == 1.0 and mean_rounding_correlation(20.0, 10.0) == 0.0


def test_no_step_no_factor():
    assert np.array_equal(common_offset_factor(np.zeros((5, 3)), [0.0, 0.0, 0.0]), np.ones(3))
