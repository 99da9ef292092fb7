"""Pre-analysis of a design whose control determines what the images alone cannot: c
of vertical photographs all at one height is one unknown with the depth scale below the
flight plane (in the collinearity equations of Faig 1976 ch. 7 they enter as a
ratio), which weighted control at different heights fixes. The
predicted precision is checked against a Monte Carlo of the same design; the free
network, which has no control, holds c and says so."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust.design.design_file import load_design
from kembla.adjust.design.design_network import design_network
from kembla.adjust.design.preanalysis import PREANALYSIS_SOLVER, analyse, simulated_observations, \
    undetermined_interior
from kembla.adjust.run import run_adjustment

BLOCK = """
[design]
name = "vertical-block"
seed = 11
[camera]
id = "aerial24"
c = 24.0
width_px = 1500
height_px = 1000
pixel_pitch_mm = 0.024
sigma_px = 0.05
[object]
shape = "terrain"
size = [180.0, 150.0]
relief = 24.0
wavelength = 150.0
resolution = 64
[targets]
layout = "terrain_grid"
spacing = 18.0
margin = 10.0
diameter = 0.8
[control]
points = ["1", "9", "64", "72", "5", "68"]
sigma = {control_sigma}
[aerial]
flying_height = 100.0
overlap = 0.6
sidelap = 0.3
ground_size = [170.0, 140.0]
[visibility]
margin_px = 10
max_incidence_deg = 60
min_diameter_px = 5
[analysis]
datum = "{datum}"
self_calibration = [{free}]
"""

DRAWS = 60


def block(tmp_path, datum="control", free='"c"', control_sigma=0.002, name="block.toml"):
    path = tmp_path / name
    path.write_text(BLOCK.format(datum=datum, free=free, control_sigma=control_sigma))
    return load_design(path)


@pytest.fixture(scope="module")
def design(tmp_path_factory):
    return block(tmp_path_factory.mktemp("vertical"))


@pytest.fixture(scope="module")
def analysis(design):
    return analyse(design)


def c_sigma(solution) -> float:
    cov = solution.covariance_a_priori
    k = [label[2] for label in cov.parameter_labels].index("c")
    return float(np.sqrt(cov.parameters()[k, k]))


def monte_carlo(design, analysis, draws: int):
    """Errors against the truth of the points and of c over ``draws`` adjustments of the
    design, each with its own noise in the image observations and in the weighted
    control (drawn with the control's sigma, as its weight says)."""
    rng = np.random.default_rng(20240611)
    keep, truth = analysis.observed_targets, analysis.truth
    errors, c_errors = [], []
    for _ in range(draws):
        observations, _ = simulated_observations(design, design.stations, analysis.visibility, keep, rng)
        built = design_network(design, observations, datum="control")
        net = built.network
        control = net.control_xyz + rng.normal(0.0, design.control_sigma, net.control_xyz.shape)
        sol = run_adjustment(replace(net, control_xyz=control), initial=truth, datum=built.datum,
                             solver=PREANALYSIS_SOLVER, reliability=None, covariance="a_priori",
                             units=design.units).solution
        errors.append(sol.state.xyz - truth.xyz)
        c_errors.append(sol.state.io[0, 0] - design.cameras["aerial24"].camera.c)
    return np.array(errors), np.array(c_errors)


def test_the_images_alone_cannot_determine_c(design, analysis):
    net = design_network(design, simulated_observations(design, design.stations, analysis.visibility,
                                                        analysis.observed_targets,
                                                        np.random.default_rng(1))[0], datum="free").network
    assert [label[2] for label in undetermined_interior(net, analysis.truth)] == ["c"]


def test_the_design_reports_and_its_precision_matches_a_monte_carlo(design, analysis):
    predicted = np.array([[p["sigma_x_mm"], p["sigma_y_mm"], p["sigma_z_mm"]] for p in analysis.summary["points"]])
    errors, c_errors = monte_carlo(design, analysis, DRAWS)
    achieved = np.sqrt((errors ** 2).mean(axis=(0, 1))) * 1000.0  # metres to mm
    assert np.sqrt((predicted ** 2).mean(axis=0)) == pytest.approx(achieved, rel=0.15)
    # c is determined by the control alone: its predicted sigma is the scatter of its estimates
    assert c_sigma(analysis.solution) == pytest.approx(np.sqrt((c_errors ** 2).mean()), rel=0.25)


def test_the_free_network_holds_c_and_says_so(tmp_path, analysis):
    free = analysis.summary["free_network"]
    assert free["held_interior"] == ["c of camera aerial24"]
    assert "cannot determine c of camera aerial24" in free["note"]
    # its measures are those of the same images with c known
    known = analyse(block(tmp_path, free="", name="known.toml")).summary["free_network"]
    assert known["held_interior"] == []
    assert free["sigma_c_mm"] == pytest.approx(known["sigma_c_mm"], rel=1e-9)


def test_a_convergent_self_calibration_holds_nothing():
    """The shipped ring of convergent images rolled about their axes determines its
    interior orientation on its own: nothing is held."""
    ring = load_design(Path(__file__).resolve().parents[1] / "studies" / "cube-ring.toml")
    base = analyse(ring)
    observations, truth = simulated_observations(ring, ring.stations, base.visibility, base.observed_targets,
                                                 np.random.default_rng(2))
    net = design_network(ring, observations, datum="free", scale_bars=False).network
    assert len(ring.self_calibration) >= 7
    assert undetermined_interior(net, truth) == []


def test_with_the_free_datum_an_undeterminable_c_is_an_error_not_a_precision(tmp_path):
    from kembla.adjust.errors import AdjustmentError
    with pytest.raises(AdjustmentError, match="c of camera aerial24"):
        analyse(block(tmp_path, datum="free", name="free.toml"))
