"""The block adjustment of independent models (PAT-M-7, PAT-M43) and the stereo models
it starts from, against the truth and against Monte Carlo."""

from dataclasses import replace

import numpy as np
import pytest

from aerial_blocks import block, corner_control, noisy
from kembla.adjust.aerial.independent_models import pat_m7, pat_m43
from kembla.adjust.aerial.transformation_block import Control, adjust_block
from kembla.adjust.aerial.similarity import Height3, Planimetric4, Similarity7
from kembla.adjust.errors import AdjustmentError

METHODS = {"pat_m7": pat_m7, "pat_m43": pat_m43}


def errors(sol, truth):
    return np.array([sol.xyz[k] - truth[p] for k, p in enumerate(sol.point_ids)])


@pytest.mark.parametrize("method", METHODS)
def test_a_noiseless_block_recovers_the_truth_to_rounding(method):
    models, truth = block(np.random.default_rng(1), strips=2, photos=5)
    sol = METHODS[method](models, corner_control(truth, 2, 5))
    assert np.abs(errors(sol, truth)).max() < 1e-11 * 5000   # the block is 5 km long


@pytest.mark.parametrize("T", [Similarity7(np.array([1.0, 2.0, 3.0])), Planimetric4(np.array([1.0, 2.0, 3.0])),
                               Height3(np.array([1.0, 2.0, 3.0]))])
def test_each_transformation_jacobian_is_its_derivative_for_the_step_update_applies(T, rng):
    x = rng.normal(0, 10, (6, 3))
    theta = T.start(x, x * 1.1 + rng.normal(0, 0.5, x.shape)) if not isinstance(T, Height3) else np.array([0.01, -0.02, 0.0, 3.0])
    J = T.jacobian(theta, x)
    h = 1e-6
    for k in range(T.n_parameters):
        e = np.zeros(T.n_parameters)
        e[k] = h
        fd = (T.apply(T.update(theta, e), x) - T.apply(T.update(theta, -e), x)) / (2 * h)
        assert np.allclose(J[:, :, k], fd, atol=1e-6 * np.abs(J).max())


def test_similarity_start_maps_the_local_points_onto_the_ground(rng):
    x = rng.normal(0, 10, (8, 3))
    T = Similarity7(x.mean(axis=0))
    from kembla.adjust.rotation import rotation_from_vector
    R = rotation_from_vector(np.array([0.1, -0.2, 2.5]))
    ground = 3.0 * x @ R.T + [100.0, 200.0, 50.0]
    assert np.allclose(T.apply(T.start(x, ground), x), ground, atol=1e-10)


def test_too_little_control_is_refused_in_one_line():
    models, truth = block(np.random.default_rng(1), strips=2, photos=5)
    c = corner_control(truth, 2, 5)
    few = Control(c.point_ids[:2], c.xyz[:2], np.where(np.isfinite(c.sigma[:2]), c.sigma[:2], 0.02))
    with pytest.raises(AdjustmentError, match="control"):
        pat_m7(models, replace(few, sigma=np.column_stack([few.sigma[:, :2], np.full(2, np.inf)])))


def test_a_set_without_ties_is_refused():
    models, truth = block(np.random.default_rng(1), strips=1, photos=4)
    lonely = replace(models[0], point_ids=np.array([f"x{k}" for k in range(len(models[0].point_ids))], object))
    c = corner_control(truth, 1, 4)
    with pytest.raises(AdjustmentError):
        adjust_block(models[1:] + [lonely], [Similarity7(m.xyz.mean(axis=0)) for m in models[1:] + [lonely]], c)


def _monte_carlo(method, draws):
    models, truth = block(np.random.default_rng(1), strips=2, photos=6)
    ctrl = corner_control(truth, 2, 6, sigma=0.05)
    errs = []
    for d in range(draws):
        r = np.random.default_rng(100 + d)
        shift = np.where(np.isfinite(ctrl.sigma), ctrl.sigma, 0.0) * r.normal(size=ctrl.xyz.shape)
        errs.append(errors(METHODS[method](noisy(models, r), replace(ctrl, xyz=ctrl.xyz + shift)), truth))
    sol = METHODS[method](models, ctrl)
    ground = ~np.array([str(p).startswith("centre:") for p in sol.point_ids])
    predicted = np.diagonal(sol.cofactor, axis1=1, axis2=2)[ground].sum(axis=0)
    return (np.array(errs)[:, ground] ** 2).mean(axis=0).sum(axis=0) / predicted


@pytest.mark.parametrize("method, draws", [("pat_m7", 150), ("pat_m43", 100)])
def test_independent_models_monte_carlo_matches_the_predicted_precision(method, draws):
    """Model coordinates drawn from their own covariances and control from its sigmas:
    the mean squared error of the ground points over the draws against the method's own
    cofactors (σ = 1), per axis, within 10 % (bootstrap SD of the ratio about 3 %)."""
    ratio = _monte_carlo(method, draws)
    assert np.all(np.abs(ratio - 1) < 0.10), ratio


def test_pat_m43_that_does_not_converge_says_by_how_much():
    models, truth = block(np.random.default_rng(1), strips=2, photos=5)
    with pytest.raises(AdjustmentError, match=r"did not converge in 2 cycles \(last change 0\.0[1-9]"):
        pat_m43(models, corner_control(truth, 2, 5), max_iterations=2)
