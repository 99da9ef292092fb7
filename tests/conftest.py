from pathlib import Path

import numpy as np
import pytest

# Test files that render, measure photographs or run whole studies: minutes, not seconds.
# `make test-fast` (pytest -m "not slow") runs the rest, the core mathematics, in under a
# minute; `make test` runs everything.
SLOW_FILES = {
    "test_study.py", "test_render.py", "test_measure.py", "test_measure_dbat.py", "test_report.py",
    "test_printed_targets.py", "test_blunders.py", "test_blunders_dbat.py", "test_variance_components.py",
    "test_install.py", "test_snooping_speed.py",
}
SLOW_TESTS = {"test_the_rendered_study_example_runs", "test_independent_models_monte_carlo_matches_the_predicted_precision",
              "test_relative_orientation_monte_carlo_matches_its_covariance",
              "test_polynomial_strips_monte_carlo_matches_the_predicted_precision",
              "test_kembla_study_reports_every_method_with_a_verdict",
              "test_the_design_reports_and_its_precision_matches_a_monte_carlo",
              "test_observed_projection_centres_hold_the_strips_and_ebner_parameters_are_free", "test_a_rendered_study_with_a_scale_bar_and_held_control"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if Path(str(item.fspath)).name in SLOW_FILES or item.originalname in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)
