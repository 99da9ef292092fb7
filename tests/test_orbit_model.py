"""The smooth-orbit model: Lagrange extrapolation against Newton's remainder, the
group's Jacobian against finite differences, and a strip of space photographs whose
tracked centres the model smooths, its predicted precision against Monte Carlo."""

from dataclasses import replace

import numpy as np
import pytest

from kembla.adjust.auxiliary_observations import auxiliary_groups
from kembla.adjust.camera import Camera
from kembla.adjust.datum import DatumSpec
from kembla.adjust.network import CameraSetup, Network, State
from kembla.adjust.orbit_model import lagrange_extrapolation, orbit_windows
from kembla.adjust.run import ReliabilityOptions, run_adjustment
from kembla.adjust.simulate import project_state
from kembla.adjust.unknowns import build_unknown_index

EARTH_M, HEIGHT_M, OMEGA = 6_371_000.0, 435_000.0, 1.13e-3   # rad/s of a 435 km orbit


def test_a_polynomial_of_the_degree_is_extrapolated_exactly_and_one_degree_more_by_its_remainder(rng):
    for degree in (0, 1, 2, 3):
        t = np.sort(rng.uniform(0, 40, (5, degree + 2)), axis=1)
        c = lagrange_extrapolation(t)
        coef = rng.normal(size=degree + 1)
        assert np.abs((c * np.polyval(coef, t)).sum(axis=1)).max() < 1e-9 * np.abs(np.polyval(coef, t)).max()
        # x(t) = t^(d+1): the condition is Newton's remainder, the product of (t_last - t_i)
        remainder = np.prod(t[:, -1:] - t[:, :-1], axis=1)
        assert np.allclose((c * t ** (degree + 1)).sum(axis=1), remainder, rtol=1e-9)


def test_windows_stay_within_an_arc_and_in_time_order():
    images, coef = orbit_windows([3, 0, 1, 2, 4, 5], [30.0, 0.0, 10.0, 20.0, 0.0, 10.0], [0, 0, 0, 0, 1, 1], degree=0)
    assert images.tolist() == [[0, 1], [1, 2], [2, 3], [4, 5]]
    assert np.allclose(coef, [[-1, 1]] * 4)


def strip(n: int = 6, spacing_s: float = 9.0, points: int = 80, seed: int = 3):
    """Vertical photographs from a circular orbit over a spherical earth (local frame, the
    earth's centre at -R on z), 152 mm lens, 57 mm format; returns network template and truth."""
    rng = np.random.default_rng(seed)
    t = spacing_s * (np.arange(n) - (n - 1) / 2)
    a = OMEGA * t
    X0 = (EARTH_M + HEIGHT_M) * np.column_stack([np.sin(a), np.zeros(n), np.cos(a)]) - [0, 0, EARTH_M]
    up = (X0 + [0, 0, EARTH_M]) / (EARTH_M + HEIGHT_M)
    along = np.column_stack([np.cos(a), np.zeros(n), -np.sin(a)])
    R = np.stack([along, np.cross(up, along), up], axis=1)
    span = (EARTH_M * a[-1] + 60_000.0)
    g = np.column_stack([rng.uniform(-span, span, points) / EARTH_M, rng.uniform(-70_000, 70_000, points) / EARTH_M])
    xyz = EARTH_M * np.column_stack([np.sin(g[:, 0]) * np.cos(g[:, 1]), np.sin(g[:, 1]),
                                     np.cos(g[:, 0]) * np.cos(g[:, 1])]) - [0, 0, EARTH_M]
    cam = Camera(c=152.0, width_px=57000, height_px=57000, pixel_pitch_mm=(0.001, 0.001), id="space")
    u = np.einsum("iab,ipb->ipa", R, xyz[None] - X0[:, None])
    x = -cam.c * u[..., :2] / u[..., 2:]
    img, pt = np.nonzero(np.all(np.abs(x) < 27.0, axis=2))
    seen = np.bincount(pt, minlength=points) >= 2
    keep = seen[pt]
    img, pt = img[keep], np.searchsorted(np.flatnonzero(seen), pt[keep])
    xyz = xyz[seen]
    net = Network([CameraSetup(cam)], [f"{j}" for j in range(n)], np.zeros(n, int), [f"p{i}" for i in range(len(xyz))],
                  img, pt, np.zeros((len(img), 2)), np.full(len(img), 15.0))
    truth = State.from_network(net, R, X0, xyz)
    return replace(net, obs_uv=project_state(net, truth, [cam])[0]), truth, t


def observed(net, truth, t, rng, orbit: bool, position_sigma=100.0, control=12):
    noise = rng.normal(0, 15.0, net.obs_uv.shape)
    k = np.arange(control)
    extra = dict(orbit_image=np.arange(len(t)), orbit_time=t, orbit_degree=3, orbit_sigma_m=0.5) if orbit else {}
    return replace(net, obs_uv=net.obs_uv + noise, control_point=k,
                   control_xyz=truth.xyz[k] + rng.normal(0, 20.0, (control, 3)),
                   control_cov=np.broadcast_to(400.0 * np.eye(3), (control, 3, 3)).copy(),
                   position_image=np.arange(len(t)), position_xyz=truth.X0 + rng.normal(0, position_sigma, truth.X0.shape),
                   position_cov=np.broadcast_to(position_sigma ** 2 * np.eye(3), (len(t), 3, 3)).copy(), **extra)


def test_the_orbit_condition_of_a_circular_orbit_is_its_third_derivative_term():
    _, truth, t = strip()
    images, coef = orbit_windows(np.arange(len(t)), t, np.zeros(len(t)), degree=2)
    misfit = np.linalg.norm(np.einsum("kw,kwa->ka", coef, truth.X0[images]), axis=1)
    # |x'''| = ω³ r on a circle: the remainder ω³ r / 3! · Π (t_last − t_i)
    expected = OMEGA ** 3 * (EARTH_M + HEIGHT_M) / 6 * np.prod(t[images[:, -1:]] - t[images[:, :-1]], axis=1)
    assert np.allclose(misfit, expected, rtol=0.02)


def test_the_group_jacobian_is_the_derivative_of_its_residuals(rng):
    net, truth, t = strip()
    net = observed(net, truth, t, rng, orbit=True)
    ix = build_unknown_index(net)

    def orbit_e(st):
        return next(g for g in auxiliary_groups(net, st, ix) if g.name == "orbit")
    g = orbit_e(truth)
    step = 0.37
    for j, a in ((0, 0), (2, 1), (5, 2)):
        moved = truth.copy()
        moved.X0[j, a] += step
        col = ix.eo[j, 3 + a]
        numeric = (orbit_e(moved).e - g.e) / step
        analytic = np.where(g.idx[:, None, :] == col, g.J, 0.0).sum(axis=2)
        assert np.allclose(numeric, analytic, atol=1e-9)


def adjust(net, truth):
    start = truth.copy()
    return run_adjustment(net, initial=start, datum=DatumSpec("control"), covariance="a_priori",
                          reliability=ReliabilityOptions(test="none"))


def test_the_orbit_adds_three_observations_a_window_and_sharpens_the_centres(rng):
    net, truth, t = strip()
    with_orbit, without = observed(net, truth, t, rng, True), observed(net, truth, t, rng, False)
    a, b = adjust(with_orbit, truth), adjust(without, truth)
    assert a.solution.redundancy - b.solution.redundancy == 3 * (len(t) - 4)
    ix = a.solution.ix
    var = lambda res: np.array([np.diag(res.covariance.parameters()[np.ix_(ix.eo[j, 3:], ix.eo[j, 3:])])  # noqa: E731
                                for j in range(len(t))])
    assert (var(a) < var(b)).all()


@pytest.mark.slow
def test_predicted_centre_precision_with_the_orbit_holds_in_monte_carlo():
    net, truth, t = strip()
    rng = np.random.default_rng(11)
    errors, cov = [], None
    for _ in range(120):
        res = adjust(observed(net, truth, t, rng, True), truth)
        errors.append(res.solution.state.X0 - truth.X0)
        if cov is None:
            ix = res.solution.ix
            P = res.covariance.parameters()
            cov = np.array([np.diag(P[np.ix_(ix.eo[j, 3:], ix.eo[j, 3:])]) for j in range(len(t))])
    ratio = (np.array(errors) ** 2).mean(axis=0) / cov
    # 120 draws: the mean of 120 squared errors over its expectation has a relative sd of 13 %;
    # averaged over the 18 coordinates (correlated), 15 % is a 3-sigma bound of the mean
    assert abs(ratio.mean() - 1) < 0.15, ratio


def test_a_free_network_takes_no_orbit_model(rng):
    from kembla.adjust.bundle import solve_bundle
    from kembla.adjust.errors import AdjustmentError
    net, truth, t = strip()
    orbit = replace(net, orbit_image=np.arange(len(t)), orbit_time=t, orbit_degree=3, orbit_sigma_m=0.5)
    with pytest.raises(AdjustmentError, match="orbit model"):
        solve_bundle(orbit, truth, DatumSpec("free"))


@pytest.mark.parametrize("fields, words", [
    (dict(orbit_image=[0, 1, 2], orbit_time=[0.0, 1.0]), "differ in length"),
    (dict(orbit_image=[0, 1, 1], orbit_time=[0.0, 1.0, 2.0]), "each image at most once"),
    (dict(orbit_image=[0, 1, 9], orbit_time=[0.0, 1.0, 2.0]), "only images of the network"),
    (dict(orbit_image=[0, 1, 2], orbit_time=[0.0, 1.0, 1.0]), "at the same time"),
    (dict(orbit_image=[0, 1, 2], orbit_time=[0.0, 1.0, np.nan]), "finite"),
    (dict(orbit_image=[0, 1, 2], orbit_time=[0.0, 1.0, 2.0], orbit_sigma_m=0.0), "misfit sigma"),
    (dict(orbit_image=[0, 1, 2], orbit_time=[0.0, 1.0, 2.0], orbit_degree=1.5), "whole number"),
    (dict(orbit_image=[0, 1, 2], orbit_time=[0.0, 1.0, 2.0], orbit_degree=True), "whole number"),
    (dict(orbit_image=[0, 1, 2], orbit_time=[0.0, 1.0, 2.0], orbit_degree=2), "needs 4 exposures"),
    (dict(orbit_image=[0, 1, 2, 3], orbit_time=[0.0, 1.0, 2.0, 3.0], orbit_arc=[0, 0, 1, 1], orbit_degree=1),
     "the longest arc has 2"),
])
def test_an_unusable_orbit_is_refused_in_one_line(fields, words):
    net, _, _ = strip()
    with pytest.raises(ValueError, match=words):
        replace(net, **fields)


def test_an_orbit_model_is_removed_by_emptying_its_images():
    net, truth, t = strip()
    orbit = replace(net, orbit_image=np.arange(len(t)), orbit_time=t, orbit_degree=3, orbit_sigma_m=0.5)
    plain = replace(orbit, orbit_image=[], orbit_time=[])
    assert len(plain.orbit_arc) == 0 and len(plain.orbit_windows()[0]) == 0
