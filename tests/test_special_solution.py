"""Ali & Brandenberger's (1981) second method (adjust.special_solution): the pass points
as the only unknowns of a combined adjustment, camera parameters, control and image
coordinates as observations. Checked against the truth, against kembla's bundle
adjustment with the same weighted observations (an independent formulation), against
finite differences and a direct inverse, and against a Monte Carlo."""

from dataclasses import replace

import numpy as np
import pytest

from kembla.adjust.bundle import SolverOptions, solve_bundle
from kembla.adjust.camera import Camera
from kembla.adjust.covariance import Cofactors
from kembla.adjust.datum import DatumSpec
from kembla.adjust.errors import AdjustmentError
from kembla.adjust.network import FREE, CameraSetup, Network, State
from kembla.adjust.rotation import rotation_from_vector, skew, vector_from_rotation
from kembla.adjust.simulate import convergent_network, project_state, visible_pairs
from kembla.adjust.special_solution import (MAX_EQUATIONS, ideal_coordinates, linear_collinearity,
                                            partitioned_inverse, so3_left_jacobian, special_solution)

from networks import redraw_all

TIGHT = SolverOptions(tolerance=1e-13, max_iterations=60)
HEIGHT = 435e3  # m, the orbit of the space pair


def _observed_exterior(net: Network, truth: State, pos_sigma: float, att_sigma_rad: float) -> Network:
    J = net.n_images
    return replace(net, position_image=np.arange(J), position_xyz=truth.X0.copy(),
                   position_cov=np.repeat(np.eye(3)[None] * pos_sigma ** 2, J, 0),
                   attitude_image=np.arange(J), attitude_R=truth.R.copy(),
                   attitude_sigma=np.full((J, 3), att_sigma_rad))


def _with_control(net: Network, truth: State, n_control: int, sigma: float) -> Network:
    cp = np.arange(n_control)
    return replace(net, control_point=cp, control_xyz=truth.xyz[cp].copy(),
                   control_cov=np.repeat(np.eye(3)[None] * sigma ** 2, n_control, 0))


def space_pair(rng, n_points=60, n_control=28, sigma_mm=0.005, pos_sigma=100.0, att_sigma_deg=0.01,
               control_sigma=20.0):
    """Two near-vertical photographs 435 km up (152 mm lens, 57 mm format, 66 km base) of
    60 points over 90 x 156 km (the stereo overlap) with ±100 m relief, 28 of them
    control, in a local Cartesian frame (Z up). Observations at the truth, noiseless;
    returns (net, truth, cameras)."""
    cam = Camera(c=152.0, width_px=5700, height_px=5700, pixel_pitch_mm=(0.01, 0.01), id="S190A")
    X0 = np.array([[-33e3, 0.0, HEIGHT], [33e3, 0.0, HEIGHT]]) + rng.normal(0, 50.0, (2, 3))
    R = rotation_from_vector(rng.normal(0, 2e-3, (2, 3)))  # vertical within some 0.1°
    xyz = np.stack([rng.uniform(-45e3, 45e3, n_points), rng.uniform(-78e3, 78e3, n_points),
                    rng.uniform(-100.0, 100.0, n_points)], axis=1)
    img, pt = visible_pairs(cam, R, X0, xyz, margin_px=10)
    assert len(img) == 2 * n_points  # every point in both photographs
    tmpl = Network([CameraSetup(cam)], ["left", "right"], np.zeros(2, int), [f"P{i + 1}" for i in range(n_points)],
                   img, pt, np.zeros((len(img), 2)), np.full(len(img), sigma_mm / 0.01))
    truth = State.from_network(tmpl, R, X0, xyz)
    uv, _ = project_state(tmpl, truth, [cam])
    net = _with_control(replace(tmpl, obs_uv=uv), truth, n_control, control_sigma)
    return _observed_exterior(net, truth, pos_sigma, np.radians(att_sigma_deg)), truth, [cam]


def close_range(rng, pos_sigma=0.01, att_sigma_deg=0.5, control_sigma=5e-4, n_control=10):
    """kembla's convergent ring (8 images at 3 m, 60 points in a 1 m cube, a camera with
    distortion, 0.1 px) with the interior orientation fixed at the truth, every camera's
    position (±1 cm) and attitude (±0.5°) observed and 10 control points (±0.5 mm)."""
    sim = convergent_network(rng, n_images=8, n_points=60, sigma_px=0.1)
    cam = sim.net.cameras[0].camera
    net = replace(sim.net, cameras=[CameraSetup(cam)])
    net = _with_control(_observed_exterior(net, sim.truth, pos_sigma, np.radians(att_sigma_deg)),
                        sim.truth, n_control, control_sigma)
    uv, _ = project_state(net, sim.truth, [cam])
    return replace(net, obs_uv=uv), sim.truth, [cam]


NETWORKS = {"space": (space_pair, 0.5, 300.0, HEIGHT), "close-range": (close_range, 0.1, 0.01, 3.0)}


def _network(name, seed):
    """(noiseless net, truth, cameras, image sigma px, approximations) of a named network;
    the approximations are the truth with errors of some 300 m (space) or 1 cm."""
    build, sigma_px, approx, _ = NETWORKS[name]
    rng = np.random.default_rng(seed)
    net, truth, cams = build(rng)
    start = truth.copy()
    start.xyz = truth.xyz + rng.normal(0, approx, truth.xyz.shape)
    return net, truth, cams, sigma_px, start, rng


def _in_sigma(sol, xyz):
    return float((np.abs(xyz - sol.xyz) / np.sqrt(np.diag(sol.Q)).reshape(-1, 3)).max())


# -- the building blocks -------------------------------------------------------------
def test_partitioned_inverse_equals_the_direct_inverse():
    rng = np.random.default_rng(1)
    for n1 in (0, 14):  # without control points, and with
        C = rng.normal(size=(40, 6))
        M = C @ np.diag(rng.uniform(1.0, 1e4, 6)) @ C.T + np.diag(rng.uniform(1e-3, 1e-2, 40))  # loose cameras
        M11h, M12h, M22h = partitioned_inverse(M[:n1, :n1], M[:n1, n1:], M[n1:, n1:])
        got = np.block([[M11h, M12h], [M12h.T, M22h]])
        direct = np.linalg.inv(M)
        assert np.abs(got - direct).max() < 1e-8 * np.abs(direct).max()
        assert np.abs(got @ M - np.eye(40)).max() < 1e-6  # cond(M) about 1e7


def test_left_jacobian_and_condition_derivatives_match_finite_differences():
    rng = np.random.default_rng(2)
    r, h = 5, 1e-6
    psi = rng.normal(0, 0.3, (r, 3))
    dpsi = rng.normal(0, 1.0, (r, 3))
    left = (rotation_from_vector(psi + h * dpsi) - rotation_from_vector(psi - h * dpsi)) / (2 * h)
    right = skew(np.einsum("rab,rb->ra", so3_left_jacobian(psi), dpsi)) @ rotation_from_vector(psi)
    assert np.abs(left - right).max() < 1e-8
    c = np.full(r, 50.0)
    xy, R_obs = rng.normal(0, 10, (r, 2)), rotation_from_vector(rng.normal(0, 1, (r, 3)))
    X0, X = rng.normal(0, 1, (r, 3)), rng.normal(0, 1, (r, 3)) + [0, 0, -20]
    args = [c, xy, R_obs, psi, X0, X]
    analytic = linear_collinearity(*args)[1:]
    for k, which in zip(range(4), (1, 3, 4, 5)):
        for a in range(analytic[k].shape[2]):
            up, down = [v.copy() for v in args], [v.copy() for v in args]
            up[which][:, a] += h
            down[which][:, a] -= h
            fd = (linear_collinearity(*up)[0] - linear_collinearity(*down)[0]) / (2 * h)
            assert np.abs(fd - analytic[k][:, :, a]).max() < 1e-6 * np.abs(analytic[k]).max()


def test_ideal_coordinates_are_the_cameras_and_their_jacobian_is_right():
    net, truth, cams, *_ = _network("close-range", 3)
    xy, _ = net.observations_mm()
    ideal, jac, c = ideal_coordinates(net, truth, xy)
    ref = np.stack(cams[0].ideal_from_measured(xy[:, 0], xy[:, 1]), axis=1)
    assert np.abs(ideal - ref).max() < 1e-12 and np.all(c == cams[0].c)
    h = 1e-6
    for a in range(2):
        step = np.zeros(2)
        step[a] = h
        fd = (ideal_coordinates(net, truth, xy + step)[0] - ideal_coordinates(net, truth, xy - step)[0]) / (2 * h)
        assert np.abs(fd - jac[:, :, a]).max() < 1e-8
    assert np.abs(jac - np.eye(2)).max() > 1e-4  # the camera distorts: the test sees the correction's Jacobian


# -- the solution ----------------------------------------------------------------------
@pytest.mark.parametrize("name", NETWORKS)
def test_noiseless_observations_give_the_truth_in_one_iteration(name):
    net, truth, cams, _, start, _ = _network(name, 4)
    sol = special_solution(net, start, start="state")
    scale = NETWORKS[name][3]  # the camera distance
    err = np.abs(sol.xyz - truth.xyz[sol.pass_points]).max()
    print(f"{name}: noiseless, one iteration from approximations {NETWORKS[name][2]:g} off: "
          f"largest error {err:.2g} (camera distance {scale:g})")
    assert err < 1e-11 * scale
    assert np.abs(sol.X0 - truth.X0).max() < 1e-11 * scale and np.abs(sol.R - truth.R).max() < 1e-9
    assert np.abs(sol.image_residuals).max() < 1e-9 and sol.vpv < 1e-12 * sol.redundancy
    assert sol.redundancy == 2 * len(net.obs_point) - 3 * len(sol.pass_points)


def _bundle(net, start, pass_points):
    b = solve_bundle(net, start, DatumSpec("control"), TIGHT)
    assert b.converged
    return b, Cofactors(b).joint(pass_points)


@pytest.mark.parametrize("name", NETWORKS)
def test_iterated_solution_equals_the_bundle_adjustment(name):
    net, truth, cams, sigma_px, start, rng = _network(name, 5)
    noisy = redraw_all(net, truth, cams, sigma_px, rng)  # images, positions, attitudes, control
    sol = special_solution(noisy, start, iterations=20)
    assert sol.converged
    b, Qb = _bundle(noisy, start, sol.pass_points)
    dx = _in_sigma(sol, b.state.xyz[sol.pass_points])
    dQ = np.abs(sol.Q - Qb).max() / np.abs(Qb).max()
    print(f"{name}: iterated ({sol.iterations} iterations) vs bundle: points {dx:.2g} sigma, "
          f"cofactors {dQ:.2g} relative, sigma0 {sol.sigma0:.12f} vs {b.sigma0:.12f}")
    assert dx < 1e-6 and dQ < 1e-6
    assert sol.redundancy == b.redundancy and abs(sol.sigma0 / b.sigma0 - 1) < 1e-9
    scale = NETWORKS[name][3]
    assert np.abs(sol.X0 - b.state.X0).max() < 1e-9 * scale and np.abs(sol.R - b.state.R).max() < 1e-9
    assert np.abs(sol.position_residuals - (b.state.X0 - noisy.position_xyz)).max() < 1e-9 * scale
    assert np.abs(sol.attitude_residuals - vector_from_rotation(b.state.R @ np.swapaxes(noisy.attitude_R, 1, 2))
                  ).max() < 1e-9
    assert np.abs(sol.control_residuals - (b.state.xyz[noisy.control_point] - noisy.control_xyz)).max() < 1e-9 * scale
    fitted, _ = project_state(noisy, b.state, cams)  # the bundle's predicted measurements
    v_bundle = replace(noisy, obs_uv=fitted).observations_mm()[0] - noisy.observations_mm()[0]
    assert np.abs(sol.image_residuals - v_bundle).max() < 1e-6 * np.abs(v_bundle).max()


def _exact_cameras_and_control(net: Network) -> Network:
    """Camera parameters and control error-free (P⁻¹ = 0): the paper's linear case."""
    return replace(net, position_cov=0 * net.position_cov, attitude_sigma=0 * net.attitude_sigma,
                   control_cov=0 * net.control_cov)


def test_linear_case_one_iteration_is_the_iterated_solution_to_second_order():
    """With camera parameters and control exact, F is linear in the pass points for fixed
    observations and the one-iteration solution neglects only the products of the image
    residuals v with the mixed derivative ∂²F/∂l∂X: ∂F/∂X taken at the observed rather
    than the adjusted image coordinates (relative size v/c) and ∂F/∂l at the approximate
    rather than the adjusted points (relative size δZc/Zc). Both are products of two
    first-order quantities: with the weights kept, scaling the noise and the
    approximations' errors by 1/10 scales the difference by 1/100, where an error of the
    method (first order) would scale by 1/10."""
    net, truth, cams, sigma_px, _, rng = _network("space", 6)
    exact = _exact_cameras_and_control(net)
    noise = rng.normal(0, 1.0, (len(net.obs_point), 2))
    approx = rng.normal(0, 1.0, truth.xyz.shape)
    gaps = []
    for scale in (1.0, 0.1):
        noisy = replace(exact, obs_uv=exact.obs_uv + scale * sigma_px * noise)
        start = truth.copy()
        start.xyz = truth.xyz + scale * 300.0 * approx
        one = special_solution(noisy, start, start="state")
        rigorous = special_solution(noisy, start, iterations=20, start="state")
        assert rigorous.converged and rigorous.corrections[-1] < 1e-10
        gaps.append(_in_sigma(rigorous, one.xyz))
        assert abs(rigorous.corrections[1] / gaps[-1] - 1) < 0.05  # the second correction is that gap
    print(f"linear case: one iteration vs iterated {gaps[0]:.2g} sigma; noise and approximation errors / 10: "
          f"{gaps[1]:.2g} sigma (ratio {gaps[1] / gaps[0]:.4f})")
    # v/c ~ 3 x 5 µm / 152 mm = 1e-4 and δZc/Zc ~ 300 m / 435 km = 7e-4, times σZ/σXY ~ 10
    # of the 435 km pair: some 1e-2 at most
    assert gaps[0] < 1e-2
    assert 0.008 < gaps[1] / gaps[0] < 0.012


@pytest.mark.parametrize("name", NETWORKS)
def test_nonlinear_case_one_iteration_difference_is_reported_and_iteration_reaches_the_bundle(name):
    """Camera parameters observed with errors: the attitude enters F through the rotation
    and the positions and attitudes multiply the object coordinates, so one iteration is
    no longer the least-squares solution. The difference is reported; iterating reaches
    the bundle adjustment's answer."""
    net, truth, cams, sigma_px, start, rng = _network(name, 7)
    noisy = redraw_all(net, truth, cams, sigma_px, rng)
    one = special_solution(noisy, start)
    rigorous = special_solution(noisy, start, iterations=20)
    gap = _in_sigma(rigorous, one.xyz)
    b, _ = _bundle(noisy, start, rigorous.pass_points)
    print(f"{name}: camera parameters observed with errors: one iteration vs iterated {gap:.2g} sigma; "
          f"corrections per iteration {np.array2string(rigorous.corrections, precision=2)}")
    assert np.isfinite(gap) and gap > 0 and one.iterations == 1 and len(one.corrections) == 1
    assert rigorous.converged and _in_sigma(rigorous, b.state.xyz[rigorous.pass_points]) < 1e-6


def test_one_iteration_covariance_matches_a_monte_carlo():
    """200 draws of every observation (images, positions, attitudes, control) and of the
    approximations (from the state, and intersected: the default): the mean squared error
    of the one-iteration pass points against the truth over their predicted variance (Q,
    the a priori σ0 = 1, not σ0² Q)."""
    net, truth, cams, sigma_px, _, rng = _network("space", 8)
    errors, Q = {"state": [], "intersect": []}, None
    for _ in range(200):
        noisy = redraw_all(net, truth, cams, sigma_px, rng)
        start = truth.copy()
        start.xyz = truth.xyz + rng.normal(0, 300.0, truth.xyz.shape)
        for how in errors:
            sol = special_solution(noisy, start, start=how)
            errors[how].append((sol.xyz - truth.xyz[sol.pass_points]).ravel())
            Q = sol.Q if Q is None else Q
    for how, e in errors.items():
        e = np.array(e)
        ratio = (e ** 2).mean(axis=0) / np.diag(Q)
        per_axis = ratio.reshape(-1, 3).mean(axis=0)
        z = np.linalg.solve(np.linalg.cholesky(Q), e.T)
        print(f"Monte Carlo, 200 draws, start {how}: MSE / predicted {ratio.mean():.3f} (X {per_axis[0]:.3f}, "
              f"Y {per_axis[1]:.3f}, Z {per_axis[2]:.3f}); whitened by the full Q {np.mean(z ** 2):.3f}")
        assert abs(ratio.mean() - 1) < 0.15 and np.all(np.abs(per_axis - 1) < 0.15)
        assert abs(np.mean(z ** 2) - 1) < 0.05  # 200 x 96 whitened errors: a standard error of 1 %


def test_fixed_coordinates_are_exact_observations_at_the_held_values():
    """Control flagged in fixed_coordinates equals control with zero covariance, and a
    fully fixed point that is not control joins the control, held at the state's value."""
    net, truth, cams, sigma_px, start, rng = _network("space", 10)
    noisy = redraw_all(net, truth, cams, sigma_px, rng)
    start.xyz[noisy.control_point] = noisy.control_xyz  # the held values
    fixed = np.zeros((net.n_points, 3), bool)
    fixed[noisy.control_point] = True
    held = special_solution(replace(noisy, fixed_coordinates=fixed), start)
    exact = special_solution(replace(noisy, control_cov=0 * noisy.control_cov), start)
    assert np.abs(held.xyz - exact.xyz).max() < 1e-9 and np.abs(held.Q - exact.Q).max() < 1e-9 * np.abs(exact.Q).max()
    assert np.abs(held.control_residuals).max() == 0
    fixed[50] = True  # P51, a pass point, held at its (approximate) state value
    more = special_solution(replace(noisy, fixed_coordinates=fixed), start)
    cp = np.append(noisy.control_point, 50)
    as_control = special_solution(replace(noisy, control_point=cp, control_xyz=start.xyz[cp],
                                          control_cov=np.zeros((len(cp), 3, 3))), start)
    assert "P51" not in more.pass_point_ids and more.pass_point_ids == as_control.pass_point_ids
    assert np.abs(more.xyz - as_control.xyz).max() < 1e-9


# -- refusals -----------------------------------------------------------------------------
def _free_c(net, cams):
    setup = net.cameras[0]
    return replace(net, cameras=[replace(setup, status=np.where(np.arange(10) == 0, FREE, setup.status))])


def _ebner(net, cams):
    from kembla.adjust.camera import camera_of_model
    cam = cams[0]
    return replace(net, cameras=[CameraSetup(camera_of_model("ebner", [cam.c, 0.0, 0.0] + [0.0] * 12, cam))])


def _one_ray(net, cams):
    keep = np.flatnonzero(~((net.obs_point == 40) & (net.obs_image == 1)))
    return replace(net, obs_image=net.obs_image[keep], obs_point=net.obs_point[keep], obs_uv=net.obs_uv[keep],
                   obs_cov_px=net.obs_cov_px[keep])


def _partly_fixed_pass_point(net, cams):
    fixed = np.zeros((net.n_points, 3), bool)
    fixed[45, 2] = True
    return replace(net, fixed_coordinates=fixed)


def _unobserved_control_height(net, cams):
    cov = net.control_cov.copy()
    cov[3, 2, 2] = np.inf
    return replace(net, control_cov=cov)


REFUSALS = {
    "interior orientation fixed; c are not": _free_c,
    "image right has no position": lambda net, cams: replace(
        net, position_image=net.position_image[:1], position_xyz=net.position_xyz[:1], position_cov=net.position_cov[:1]),
    "image left has 2 attitude": lambda net, cams: replace(
        net, attitude_image=np.array([0, 0, 1]), attitude_R=net.attitude_R[[0, 0, 1]],
        attitude_sigma=net.attitude_sigma[[0, 0, 1]]),
    "does not take distance observations": lambda net, cams: replace(
        net, distance_points=np.array([[30, 31]]), distance_value=np.ones(1), distance_sigma=np.ones(1)),
    "P4: coordinate Z is not observed": _unobserved_control_height,
    "P46 has some coordinates fixed but is no control": _partly_fixed_pass_point,
    "P41 is seen in one image only": _one_ray,
    "supports the fraser camera model only, not ebner": _ebner,
    "residual_space 'corrected'": lambda net, cams: replace(net, residual_space="corrected"),
    "does not take an orbit model": lambda net, cams: replace(
        net, orbit_image=np.arange(2), orbit_time=np.array([0.0, 9.0]), orbit_degree=0),
    "position observation of left: the covariance": lambda net, cams: replace(
        net, position_cov=np.stack([-net.position_cov[0], net.position_cov[1]])),
}


@pytest.mark.parametrize("case", list(REFUSALS))
def test_unsupported_input_is_refused_in_one_line(case):
    net, _, cams, _, start, _ = _network("space", 9)
    with pytest.raises(AdjustmentError, match=case) as info:
        special_solution(REFUSALS[case](net, cams), start)
    assert "\n" not in str(info.value)


def test_too_many_equations_are_refused(monkeypatch):
    net, _, _, _, start, _ = _network("space", 9)
    monkeypatch.setattr("kembla.adjust.special_solution.MAX_EQUATIONS", 2 * len(net.obs_point) - 2)
    with pytest.raises(AdjustmentError, match=f"{2 * len(net.obs_point)} condition equations"):
        special_solution(net, start)
    assert MAX_EQUATIONS >= 6000


def test_one_iteration_starts_from_the_intersection_whatever_the_state_says():
    """By default the pass points start from the intersection of the observed camera
    parameters: the state's points (here zeros, or the truth 50 km off) change nothing;
    taken from the state ("state"), points 50 km off move one iteration by a tenth of a
    sigma or more from the converged solution."""
    net, truth, cams, sigma_px, start, rng = _network("space", 7)
    noisy = redraw_all(net, truth, cams, sigma_px, rng)
    far, zeros = start.copy(), start.copy()
    far.xyz = truth.xyz + rng.normal(0, 50_000.0, truth.xyz.shape)
    zeros.xyz = np.zeros_like(truth.xyz)
    a, b = special_solution(noisy, far), special_solution(noisy, zeros)
    assert np.array_equal(a.xyz, b.xyz)
    rigorous = special_solution(noisy, start, iterations=20)
    assert _in_sigma(rigorous, a.xyz) < 0.05
    assert _in_sigma(rigorous, special_solution(noisy, far, start="state").xyz) > 0.1
    with pytest.raises(ValueError, match="start must be"):
        special_solution(noisy, start, start="truth")
