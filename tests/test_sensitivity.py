"""Minimum detectable deformation: the non-centrality against Baarda's classic values,
the normal distribution and a Monte Carlo of the non-central F; a_min against a closed
form; principal directions against constructed blocks; and the power of the global
congruency test at a_min in a Monte Carlo of real bundle adjustments."""

import numpy as np
import pytest
from scipy import optimize, stats

from kembla.adjust.congruency import congruency_test
from kembla.adjust.s_transform import datum_basis
from kembla.adjust.sensitivity import (angle_to_principal, minimum_detectable_deformation, noncentrality,
                                       principal_directions)

from epochs import adjust, design_epoch, first_epochs, observe, small_network


def test_noncentrality_has_the_classic_values():
    assert noncentrality(0.001, 0.20, 1) == pytest.approx(17.07, abs=0.005)
    assert np.sqrt(noncentrality(0.001, 0.20, 1)) == pytest.approx(4.13, abs=0.005)
    assert noncentrality(0.05, 0.20, 1) == pytest.approx(7.85, abs=0.005)


@pytest.mark.parametrize("alpha, beta", [(0.001, 0.2), (0.05, 0.2), (0.01, 0.05)])
def test_noncentrality_for_one_degree_of_freedom_is_the_two_sided_normal_shift(alpha, beta):
    """χ²(1, λ) is (z + √λ)²: power Φ(√λ − z) + Φ(−√λ − z) with z = Φ⁻¹(1 − α/2)."""
    z = stats.norm.isf(alpha / 2)
    delta = optimize.brentq(lambda d: stats.norm.cdf(d - z) + stats.norm.cdf(-d - z) - (1 - beta), 0, 20,
                            xtol=1e-14)
    assert noncentrality(alpha, beta, 1) == pytest.approx(delta ** 2, rel=1e-8)


@pytest.mark.parametrize("h, f", [(3, 40), (20, 300)])
def test_noncentrality_of_the_f_test_gives_its_power_in_a_monte_carlo(h, f):
    rng = np.random.default_rng(4)
    alpha, beta, draws = 0.05, 0.2, 200_000
    lam = noncentrality(alpha, beta, h, f)
    shift = np.zeros(h)
    shift[0] = np.sqrt(lam)
    numerator = ((rng.normal(size=(draws, h)) + shift) ** 2).sum(axis=1) / h
    denominator = rng.chisquare(f, draws) / f
    power = np.mean(numerator / denominator > stats.f.ppf(1 - alpha, h, f))
    assert abs(power - (1 - beta)) < 3 * np.sqrt(beta * (1 - beta) / draws)
    assert noncentrality(alpha, beta, h, f) > noncentrality(alpha, beta, h)  # σ0 estimated: less power
    assert noncentrality(alpha, beta, h, 1e9) == pytest.approx(noncentrality(alpha, beta, h), rel=1e-5)


def test_minimum_detectable_deformation_has_the_closed_form_of_a_scaled_identity(rng):
    """Q_dd = q I: in the inner-constraint datum Q⁺ = P / q, P the projector off the
    motions, so a_min = σ0 √(λ0 q / |P g|²) with h = 3n − 6."""
    n, q, sigma0 = 10, 4e-6, 1.5
    xyz = rng.uniform(-1, 1, (n, 3))
    g = np.zeros((n, 3))
    g[2] = [1.0, 0.0, 0.0]
    G = datum_basis(xyz, False)
    P = np.eye(3 * n) - G @ np.linalg.solve(G.T @ G, G.T)
    result = minimum_detectable_deformation(g, q * np.eye(3 * n), xyz, alpha=0.05, beta=0.2, sigma0=sigma0)
    lam0 = noncentrality(0.05, 0.2, 3 * n - 6)
    pg = P @ g.ravel()
    assert result.h == 3 * n - 6 and result.lambda0 == pytest.approx(lam0)
    assert result.a_min == pytest.approx(sigma0 * np.sqrt(lam0 * q / (pg @ pg)), rel=1e-10)
    assert np.allclose(result.d_min, result.a_min * g)


def test_a_min_ignores_the_rigid_part_of_g_and_the_datum(rng):
    epoch = design_epoch()
    t = congruency_test(epoch, epoch, scale=True)
    xyz = epoch.xyz
    g = np.sin(3 * xyz[:, [1, 2, 0]])
    base = minimum_detectable_deformation(g, t.Q_dd, xyz, scale=True)
    G = datum_basis(xyz, True)
    plus_rigid = g + (G @ rng.normal(size=7)).reshape(-1, 3) * np.abs(g).max()
    other = minimum_detectable_deformation(plus_rigid, t.Q_dd, xyz, scale=True, datum_points=[0, 4, 7, 12])
    assert other.a_min == pytest.approx(base.a_min, rel=1e-8)
    assert base.h == 3 * len(xyz) - 7
    # the non-centrality of d_min is λ0
    Q_plus = np.linalg.pinv(t.Q_dd, rcond=1e-10, hermitian=True)
    d = base.d_min.ravel() - G @ np.linalg.lstsq(G, base.d_min.ravel(), rcond=None)[0]
    assert d @ Q_plus @ d == pytest.approx(base.lambda0, rel=1e-8)


def test_principal_directions_of_constructed_blocks(rng):
    n = 5
    lam = np.sort(rng.uniform(1, 10, (n, 3)), axis=1)
    R = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    blocks = np.einsum("jab,jb,jcb->jac", R, lam, R)
    Q = np.zeros((3 * n, 3 * n))
    for j in range(n):
        Q[3 * j:3 * j + 3, 3 * j:3 * j + 3] = blocks[j]
    for given in (blocks, Q):
        largest, u = principal_directions(given)
        assert np.allclose(largest, lam[:, 2])
        assert np.allclose(np.abs(np.einsum("ja,ja->j", u, R[:, :, 2])), 1.0)
    angles = angle_to_principal(np.stack([R[0, :, 2], R[1, :, 0], R[2, :, 2] + R[2, :, 1], np.zeros(3),
                                          -R[4, :, 2]]), u)
    assert np.allclose(angles[[0, 1, 2, 4]], [0.0, 90.0, 45.0, 0.0]) and np.isnan(angles[3])


def _refusal(call, words):
    with pytest.raises(ValueError) as err:
        call()
    assert "\n" not in str(err.value) and all(w in str(err.value) for w in words), str(err.value)


def test_sensitivity_refusals_are_one_line(rng):
    xyz = rng.uniform(-1, 1, (6, 3))
    Q = np.eye(18)
    rigid = (datum_basis(xyz, False) @ rng.normal(size=6)).reshape(6, 3)
    _refusal(lambda: minimum_detectable_deformation(rigid, Q, xyz), ["rigid motion"])
    similar = (datum_basis(xyz, True) @ rng.normal(size=7)).reshape(6, 3)
    _refusal(lambda: minimum_detectable_deformation(similar, Q, xyz, scale=True), ["similarity motion"])
    _refusal(lambda: minimum_detectable_deformation(np.zeros((6, 3)), Q, xyz), ["rigid motion"])
    _refusal(lambda: minimum_detectable_deformation(np.ones(5), Q, xyz), ["g: expected 18"])
    _refusal(lambda: noncentrality(0.5, 0.6, 1), ["alpha < 1 - beta"])
    _refusal(lambda: noncentrality(0.05, 0.2, 0), ["whole h >= 1"])
    _refusal(lambda: principal_directions(np.eye(4)), ["(3n, 3n)"])


def _rigid_group(xyz):
    """A rigid motion of the four points nearest point 0 (rotation about their centroid
    and a translation); the others do not move."""
    group = np.argsort(np.linalg.norm(xyz - xyz[0], axis=1))[:4]
    g = np.zeros_like(xyz)
    centre = xyz[group].mean(axis=0)
    g[group] = np.array([0.3, -0.2, 0.5]) + np.cross([0.0, 0.0, 2.0], xyz[group] - centre)
    return g


def _smooth_field(xyz):
    """A smooth, non-rigid displacement field over the object."""
    x, y, z = xyz.T
    return np.stack([np.sin(2 * y), z * np.cos(2 * x), x * y], axis=1)


SEEDS = {("_rigid_group", "a_priori"): 31, ("_rigid_group", "pooled"): 32, ("_smooth_field", "a_priori"): 33,
         ("_smooth_field", "pooled"): 34}


@pytest.mark.slow
@pytest.mark.parametrize("variance", ["a_priori", "pooled"])
@pytest.mark.parametrize("form", [_rigid_group, _smooth_field])
def test_the_global_test_detects_a_min_g_with_power_one_minus_beta(form, variance):
    """Monte Carlo: 200 pairs of bundle adjustments (epoch 1 free, epoch 2 with a held
    image) with a_min g added to epoch 2's true points; λ0 from ncx2 (a priori σ0) or
    ncf (pooled σ̂0)."""
    draws, alpha, beta = 200, 0.05, 0.20
    sim = small_network()
    design = design_epoch()
    t = congruency_test(design, design, scale=True)
    f = np.inf if variance == "a_priori" else 2.0 * design.redundancy
    g = form(sim.truth.xyz)
    md = minimum_detectable_deformation(g, t.Q_dd, design.xyz, alpha=alpha, beta=beta, scale=True, f=f)
    rng = np.random.default_rng(SEEDS[form.__name__, variance])
    detected = 0
    for e1 in first_epochs(101, draws):
        e2 = adjust(sim, observe(sim, rng, md.d_min), "image")
        detected += congruency_test(e1, e2, scale=True, alpha=alpha, variance=variance).rejected
    se = np.sqrt(beta * (1 - beta) / draws)
    assert abs(detected / draws - (1 - beta)) < 3 * se, detected
