"""Approximations that put observed points behind their cameras are refused with the
points and images named, and ``drop_observations_behind`` leaves those observations
out: the collinearity equations fit a ray behind a camera as well as one in front, so
such a start converges to a mirrored point or runs away with a message about another
unknown."""

import numpy as np
import pytest

from kembla.adjust.bundle import solve_bundle
from kembla.adjust.diagnostics import drop_observations_behind, observations_behind
from kembla.adjust.errors import AdjustmentError
from kembla.adjust.simulate import convergent_network


def mirrored(sim, points, image):
    """Approximations with ``points`` mirrored through the projection centre of ``image``
    (behind it, on the same ray)."""
    st = sim.initial.copy()
    st.xyz[points] = 2 * st.X0[image] - st.xyz[points]
    return st


def test_points_behind_a_camera_are_named():
    sim = convergent_network(np.random.default_rng(4), n_images=8, n_points=60)
    st = mirrored(sim, [5, 17], 2)
    bad = observations_behind(sim.net, st)
    # every behind observation is of a mirrored point, and image 2 sees both behind it
    assert set(sim.net.obs_point[bad]) == {5, 17}
    assert {2} <= set(sim.net.obs_image[bad][sim.net.obs_point[bad] == 5])
    with pytest.raises(AdjustmentError) as err:
        solve_bundle(sim.net, st)
    msg = str(err.value)
    assert f"{len(bad)} observation(s) of 2 point(s) are behind their cameras" in msg
    assert sim.net.point_ids[5] in msg and sim.net.point_ids[17] in msg
    assert sim.net.image_ids[2] in msg


def test_dropping_them_adjusts_the_rest():
    sim = convergent_network(np.random.default_rng(4), n_images=8, n_points=60)
    st = mirrored(sim, [5], 2)
    bad = observations_behind(sim.net, st)
    net, st2, dropped = drop_observations_behind(sim.net, st)
    assert sorted(dropped) == sorted(zip(np.asarray(sim.net.image_ids)[sim.net.obs_image[bad]].tolist(),
                                         [sim.net.point_ids[5]] * len(bad)))
    assert len(net.obs_point) == len(sim.net.obs_point) - len(bad)
    sol = solve_bundle(net, st2)
    assert sol.converged and 0.7 < sol.sigma0 < 1.3


@pytest.mark.parametrize("case", ["zero", "one_axis_zero", "correlation_one", "nan", "asymmetric"])
def test_covariances_that_are_no_weights_are_refused(case):
    """A zero sigma, a correlation of ±1, unequal off-diagonal elements or NaN in an image
    observation's covariance: one clear error naming the observation (the compiled
    kernels would otherwise divide by zero)."""
    from dataclasses import replace
    sim = convergent_network(np.random.default_rng(4), n_images=8, n_points=60)
    c = sim.net.obs_cov_px.copy()
    i = 7
    if case == "zero":
        c[i] = 0.0
    elif case == "one_axis_zero":
        c[i, 1, 1] = 0.0
    elif case == "correlation_one":
        c[i, 0, 1] = c[i, 1, 0] = np.sqrt(c[i, 0, 0] * c[i, 1, 1])
    elif case == "nan":
        c[i, 1, 1] = np.nan
    else:
        c[i, 0, 1] = 0.3 * c[i, 0, 0]
    net = replace(sim.net, obs_cov_px=c)
    with pytest.raises(AdjustmentError, match=r"1 image observation\(s\) whose covariance is not symmetric positive "
                                              rf"definite .* the first: point {net.point_ids[net.obs_point[i]]} in "
                                              rf"image {net.image_ids[net.obs_image[i]]},"):
        solve_bundle(net, sim.initial)


def test_a_structure_from_motion_problem_with_wrong_points(tmp_path):
    """A BAL problem (bench/bench_peers.py's synthetic one) with 1 % of its points
    mirrored behind a camera that observes them: refused naming mirrored points; without
    the observations behind, the reduction fails on a mirrored point's nearly singular
    block, which is named; without the mirrored points it adjusts."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    import bench_peers
    from kembla.adjust.bal_file import read_bal
    from kembla.adjust.snooping import without_observations
    path = tmp_path / "problem.txt"
    path.write_text(bench_peers.synthetic_bal_text(np.random.default_rng(2)))
    net, st = read_bal(path)
    bad, mirrored = bench_peers.with_points_behind(net, st, np.random.default_rng(5))
    named = {net.point_ids[p] for p in mirrored}
    with pytest.raises(AdjustmentError, match="behind their cameras") as err:
        solve_bundle(net, bad)
    listed = str(err.value).split("(points ")[1].split(";")[0].replace(" and", ",").split(", ")
    assert set(listed[:5]) <= named
    clean, start, _ = drop_observations_behind(net, bad)
    with pytest.raises(AdjustmentError, match="nearly singular normal equations of point") as err:
        solve_bundle(clean, start)
    point = str(err.value).split("of point(s) ")[1].split(":")[0]
    assert point in named
    ok, st2, _, _ = without_observations(net, bad, np.isin(net.obs_point, mirrored))
    assert solve_bundle(ok, st2).converged


def _flipped_image(sim, k=2):
    """Approximations with image k turned by 180° about its camera x axis."""
    st = sim.initial.copy()
    st.R[k] = np.diag([1.0, -1.0, -1.0]) @ st.R[k]
    return st


def test_an_image_turned_around_is_named_not_its_points():
    sim = convergent_network(np.random.default_rng(0), n_images=8, n_points=60, perturb=1e-3)
    st = _flipped_image(sim)
    seen = int(np.count_nonzero(sim.net.obs_image == 2))
    with pytest.raises(AdjustmentError, match=rf"image\(s\) {sim.net.image_ids[2]} \({seen} of {seen}\) have most of "
                                              r"their observed points behind them .*turned by 180°"):
        solve_bundle(sim.net, st)


def test_start_values_from_a_turned_image_say_where_the_rays_meet():
    """Points intersected from given orientations, one of them turned around: the rays
    meet behind that image, and the message says so (it said the rays were parallel)."""
    from kembla.adjust.initial_values import approximate_orientations
    sim = convergent_network(np.random.default_rng(0), n_images=8, n_points=60, perturb=1e-3)
    st = _flipped_image(sim)
    given = (st.R, st.X0, np.ones(sim.net.n_images, bool))
    with pytest.raises(AdjustmentError, match=rf"their rays meet behind image\(s\) {sim.net.image_ids[2]} "):
        approximate_orientations(sim.net, np.zeros((sim.net.n_points, 3)), np.zeros(sim.net.n_points, bool),
                                 given=given)


def test_an_image_with_kappa_off_by_180_degrees_is_named():
    """Its points stay in front of it, so only the residuals tell: the image whose
    residuals at the approximations are far above the others' is named when no step
    lowers v'Pv."""
    sim = convergent_network(np.random.default_rng(0), n_images=8, n_points=60, perturb=1e-3)
    st = sim.initial.copy()
    st.R[2] = np.diag([-1.0, -1.0, 1.0]) @ st.R[2]
    with pytest.raises(AdjustmentError, match=rf"the residuals of image\(s\) {sim.net.image_ids[2]} \(\d+x\) are far "
                                              r"above the others'"):
        solve_bundle(sim.net, st)
