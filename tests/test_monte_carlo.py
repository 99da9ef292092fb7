"""Predicted covariance against Monte Carlo: the adjustment's precision is what it
achieves over many noise draws (free network, and an absolute datum with every kind of
observation)."""

import numpy as np

from kembla.adjust.bundle import SolverOptions, solve_bundle
from kembla.adjust.covariance import Cofactors
from kembla.adjust.datum import DatumSpec
from kembla.adjust.simulate import convergent_network, simulate_observations

from networks import kitchen_sink, redraw_all

DRAWS = 200


def _monte_carlo(net0, truth, initial, cams, datum, sigma_px, rng, draws):
    errors, Q = [], None
    for _ in range(draws):
        net, _ = simulate_observations(net0, truth, cams, sigma_px, rng)
        sol = solve_bundle(net, initial, datum, SolverOptions(tolerance=1e-8))
        if Q is None:
            Q = Cofactors(sol).point_blocks()  # a priori sigma0 = 1: the prediction
        errors.append(sol.state.xyz - truth.xyz)
    return np.array(errors), Q


def test_free_network_truth_recovered(rng):
    sim = convergent_network(rng, n_images=8, n_points=60, sigma_px=0.1)
    sol = solve_bundle(sim.net, sim.initial)
    assert sol.converged
    assert 0.9 < sol.sigma0 < 1.1
    Q = Cofactors(sol).point_blocks() * sol.sigma0**2
    from kembla.adjust.datum import helmert_fit
    s, R, t = helmert_fit(sol.state.xyz, sim.truth.xyz)
    err = s * sol.state.xyz @ R.T + t - sim.truth.xyz
    # errors are of the size the adjustment predicts (at most 5 sigma anywhere)
    assert np.all(np.abs(err) < 5 * np.sqrt(np.einsum("kii->ki", Q)))
    sig = np.sqrt(np.diag(Cofactors(sol).params()))[:10] * sol.sigma0
    z = (sol.state.io[0] - sim.truth.io[0]) / sig
    assert np.all(np.abs(z) < 4.5), z


def test_free_network_covariance_matches_monte_carlo(rng):
    sim = convergent_network(rng, n_images=8, n_points=60, sigma_px=0.1)
    initial = sim.truth.copy()  # approximations define the datum: take the truth
    initial.io[:, 3:] = 0.0
    err, Q = _monte_carlo(sim.net, sim.truth, initial, [sim.net.cameras[0].camera], DatumSpec("free"),
                          0.1, rng, DRAWS)
    emp = (err**2).mean(axis=(0, 1))
    pred = np.einsum("kii->i", Q) / len(Q)
    ratio = emp / pred
    assert np.all((ratio > 0.9) & (ratio < 1.1)), ratio
    Qi = np.linalg.inv(Q)
    nees = np.einsum("dka,kab,dkb->dk", err, Qi, err)
    assert abs(nees.mean() - 3.0) < 0.3, nees.mean()


def test_absolute_datum_with_all_observation_kinds_matches_monte_carlo(rng):
    """Weighted control, two scale bars (coupled points in the reduced system), observed
    projection centres and attitudes, a weighted interior parameter: all redrawn."""
    net0, truth, _, cams = kitchen_sink(rng, n_points=40)
    errors, Q = [], None
    for _ in range(DRAWS):
        net = redraw_all(net0, truth, cams, 0.1, rng)
        sol = solve_bundle(net, truth, DatumSpec("control"), SolverOptions(tolerance=1e-8))
        if Q is None:
            cf = Cofactors(sol)
            Q = cf.point_blocks()
            Qj = cf.joint(np.arange(len(truth.xyz)))
            Qio = np.diag(cf.params())[:10]
        errors.append(np.concatenate([(sol.state.xyz - truth.xyz).ravel(), sol.state.io[0] - truth.io[0]]))
    err = np.array(errors)
    npt = Q.shape[0]
    ep = err[:, :3 * npt].reshape(DRAWS, npt, 3)
    # few observations fix the datum here, so point errors are strongly correlated:
    # test the whole joint covariance (normalised squared error of all points at once,
    # expected value 3n, standard deviation of its mean about 1 %)
    ef = ep.reshape(DRAWS, -1)
    nees_joint = np.einsum("di,ij,dj->d", ef, np.linalg.inv(Qj), ef) / ef.shape[1]
    assert abs(nees_joint.mean() - 1.0) < 0.05, nees_joint.mean()
    rio = (err[:, 3 * npt:] ** 2).mean(axis=0) / Qio
    assert np.all((rio > 0.7) & (rio < 1.4)), rio
