"""Stereo models by dependent relative orientation against the truth and Monte Carlo."""

import numpy as np
import pytest

from kembla.adjust.aerial.relative_orientation import StereoPairs, form_models, orient_pairs
from kembla.adjust.errors import AdjustmentError
from kembla.adjust.rotation import rotation_from_vector

C, H, B, SIGMA = 152.0, 1500.0, 900.0, 0.005


def pairs(rng, n_models=3, points=30, noise=True, kappa_right_deg=0.0, tilt_deg=1.0):
    """Vertical pairs (tilts 1 deg, kappa 10 deg) over rough ground; the true model
    coordinates: the points in the left camera's frame over the held base component."""
    model, ids, left, right, truth = [], [], [], [], []
    for j in range(n_models):
        CL = np.array([0, 0, H]) + rng.normal(0, [10, 10, 5])
        CR = CL + [B, rng.normal(0, 10), rng.normal(0, 5)]
        t = np.radians(tilt_deg)
        RL = rotation_from_vector(rng.normal(0, [t, t, 0.2]))
        RR = rotation_from_vector(rng.normal(0, [t, t, 0.2]) + [0, 0, np.radians(kappa_right_deg)])
        P = np.column_stack([rng.uniform(0.1 * B, 0.9 * B, points), rng.uniform(-600, 600, points),
                             rng.normal(0, 30, points)])
        uL, uR = (P - CL) @ RL.T, (P - CR) @ RR.T
        xl, xr = -C * uL[:, :2] / uL[:, 2:], -C * uR[:, :2] / uR[:, 2:]
        if noise:
            xl, xr = xl + rng.normal(0, SIGMA, xl.shape), xr + rng.normal(0, SIGMA, xr.shape)
        base = RL @ (CR - CL)
        held = abs(base[np.argmax(np.abs(base[:2]))])
        model.append(np.full(points, j))
        ids.append(np.array([f"p{j}.{i}" for i in range(points)], object))
        left.append(xl)
        right.append(xr)
        truth.append((uL / held, base / held))
    m = np.concatenate(model)
    return StereoPairs(m, np.concatenate(ids), np.vstack(left), np.vstack(right), np.full(len(m), SIGMA),
                       np.full(n_models, C), np.full(n_models, C), [(f"L{j}", f"R{j}") for j in range(n_models)],
                       ["s"] * n_models), truth


def test_noiseless_pairs_give_the_true_model_coordinates_and_bases(rng):
    p, truth = pairs(rng, noise=False)
    omega, b, X, *_ = orient_pairs(p)
    for j, (xyz, base) in enumerate(truth):
        assert np.abs(X[p.model == j] - xyz).max() < 1e-12
        assert np.abs(b[j] - base).max() < 1e-13


def test_models_carry_both_projection_centres(rng):
    p, truth = pairs(rng, noise=False)
    models = form_models(p)
    assert [m.images for m in models] == p.images
    for m, (_, base) in zip(models, truth):
        assert m.point_ids[-2:].tolist() == [f"centre:{m.images[0]}", f"centre:{m.images[1]}"]
        assert np.allclose(m.xyz[-2], 0) and np.allclose(m.xyz[-1], base)
        assert np.all(np.linalg.eigvalsh(m.cov) > 0)


def test_relative_orientation_monte_carlo_matches_its_covariance(rng):
    """300 noise draws: the model coordinates' mean squared error against the predicted
    covariance, per axis, within 10 %."""
    p, truth = pairs(rng, noise=False)
    cov = orient_pairs(p)[3]
    expected = np.vstack([t[0] for t in truth])
    errs = []
    for d in range(300):
        r = np.random.default_rng(50 + d)
        noisy = StereoPairs(p.model, p.point_ids, p.left + r.normal(0, SIGMA, p.left.shape),
                            p.right + r.normal(0, SIGMA, p.right.shape), p.sigma, p.c_left, p.c_right, p.images,
                            p.strips)
        errs.append(orient_pairs(noisy)[2] - expected)
    ratio = (np.array(errs) ** 2).mean(axis=0).sum(axis=0) / np.diagonal(cov, axis1=1, axis2=2).sum(axis=0)
    assert np.all(np.abs(ratio - 1) < 0.10), ratio


def test_a_model_with_too_few_common_points_is_refused(rng):
    p, _ = pairs(rng, n_models=1, points=5)
    with pytest.raises(AdjustmentError, match="needs 6 points common to its two photographs, it has 5"):
        orient_pairs(p)


@pytest.mark.parametrize("kappa_deg", [10.0, 45.0, 170.0])
def test_a_pair_turned_far_about_its_axes_is_oriented(kappa_deg):
    """The right photograph turned by kappa and tilted by 3 degrees against the left:
    the start from the image points' plane similarity brings it home, noiseless, exactly."""
    rng = np.random.default_rng(7)
    p, truth = pairs(rng, n_models=2, points=8, noise=False, kappa_right_deg=kappa_deg, tilt_deg=3.0)
    omega, b, X, *_ = orient_pairs(p)
    for j, (xyz, base) in enumerate(truth):
        assert np.abs(X[p.model == j] - xyz).max() < 1e-10


def test_a_pair_that_does_not_fit_is_refused(rng):
    p, _ = pairs(rng, n_models=1, points=12)
    p.right[3] += 2.0                      # a 2 mm blunder: 400 sigmas
    with pytest.raises(AdjustmentError, match="residuals of sigma0"):
        orient_pairs(p)
