"""The block adjustment of strips by polynomials against the truth and Monte Carlo."""

from dataclasses import replace

import numpy as np
import pytest

from aerial_blocks import block, corner_control, noisy
from kembla.adjust.aerial.polynomial_strips import adjust_strips, polynomial, strip_adjustment, strips_of
from kembla.adjust.errors import InputError


def errors(sol, truth):
    return np.array([sol.xyz[k] - truth[p] for k, p in enumerate(sol.point_ids)])


@pytest.mark.parametrize("form", ["uscgs", "schut"])
def test_a_noiseless_block_of_strips_recovers_the_truth_to_rounding(form):
    models, truth = block(np.random.default_rng(1), strips=3, photos=7)
    sol = strip_adjustment(models, corner_control(truth, 3, 7), form)
    assert np.abs(errors(sol, truth)).max() < 1e-11 * 6000


@pytest.mark.parametrize("form", ["uscgs", "schut"])
def test_a_bent_strip_is_straightened_by_its_polynomial(form):
    """One strip whose ground is its coordinates bent by a known polynomial of the form
    in a known frame (a bow of metres along 6 km), control at every other point: the
    block adjustment in that frame recovers the bent ground to rounding, which the
    linear forms cannot."""
    from kembla.adjust.aerial.strip_formation import flight_axis_frame
    from kembla.adjust.aerial.strip_polynomials import preliminary_frame
    from kembla.adjust.aerial.transformation_block import Control, adjust_block
    models, truth = block(np.random.default_rng(2), strips=1, photos=7)
    strip = strips_of(models)[0]
    frame = preliminary_frame(strip, list(strip.point_ids), np.array([truth[p] for p in strip.point_ids]))
    T = polynomial(form, frame)
    theta = np.zeros(T.n_parameters)
    D = flight_axis_frame(strip)[2]                      # the strip's length in its own units
    if form == "uscgs":
        theta[:3] = [4e-3 / D ** 2, 3e-3 / D, 1e-4]      # x' = ... + a x³ + b x² + c x
    else:
        theta[4:6] = [3e-3 / D, -2e-3 / D]               # (e5 + i e6) (x + i y)²
    bent = T.apply(theta, strip.xyz)
    assert np.abs(bent - np.array([truth[p] for p in strip.point_ids])).max() > 0.5
    use = np.arange(len(bent)) % 2 == 0
    ctrl = Control(strip.point_ids[use], bent[use], np.full((use.sum(), 3), 0.01))
    sol = adjust_block([strip], [T], ctrl, thetas=[np.zeros(T.n_parameters)])
    k = sol.select(list(strip.point_ids))
    assert np.abs(sol.xyz[k] - bent).max() < 1e-8 * 6000
    similar = adjust_strips([strip], ctrl, "schut", planimetric_degree=1, height_degree=1)
    assert np.abs(similar.xyz[similar.select(list(strip.point_ids))] - bent).max() > 0.05


def test_an_unknown_form_is_refused():
    with pytest.raises(InputError, match="uscgs, schut"):
        polynomial("cubic", None)


@pytest.mark.parametrize("form", ["uscgs", "schut"])
def test_polynomial_strips_monte_carlo_matches_the_predicted_precision(form):
    """Strip coordinates drawn from their own covariances (the method's stochastic
    model) and control from its sigmas: mean squared error of the ground points over 150
    draws against the adjustment's cofactors, per axis, within 10 %."""
    models, truth = block(np.random.default_rng(1), strips=3, photos=7)
    strips = strips_of(models)
    ctrl = corner_control(truth, 3, 7, sigma=0.05, vertical_every=1)
    errs = []
    for d in range(150):
        r = np.random.default_rng(200 + d)
        shift = np.where(np.isfinite(ctrl.sigma), ctrl.sigma, 0.0) * r.normal(size=ctrl.xyz.shape)
        errs.append(errors(adjust_strips(noisy(strips, r), replace(ctrl, xyz=ctrl.xyz + shift), form), truth))
    sol = adjust_strips(strips, ctrl, form)
    ground = ~np.array([str(p).startswith("centre:") for p in sol.point_ids])
    ratio = (np.array(errs)[:, ground] ** 2).mean(axis=0).sum(axis=0) / np.diagonal(sol.cofactor, axis1=1, axis2=2)[ground].sum(axis=0)
    assert np.all(np.abs(ratio - 1) < 0.10), ratio
