"""Predicted against achieved: the statistics of experiments.truth_comparison
checked on simulated networks, where the truth and the noise are known, by Monte Carlo
and by constructed errors."""

import numpy as np
import pytest
from scipy import stats

from kembla.adjust.bundle import SolverOptions, solve_bundle
from kembla.adjust.covariance import Cofactors
from kembla.adjust.datum import DatumSpec
from kembla.adjust.rotation import rotation_from_vector
from kembla.adjust.simulate import convergent_network
from kembla.experiments.truth_comparison import align_to_truth, compare_points, error_budget, mean_nees_interval, verdict


def _solve(k, n_points=60):
    sim = convergent_network(np.random.default_rng([5, k]), n_points=n_points)
    sol = solve_bundle(sim.net, sim.initial, DatumSpec("free"), SolverOptions(tolerance=1e-8))
    return sim, sol, Cofactors(sol)


@pytest.fixture(scope="module")
def draws():
    out = []
    for k in range(40):  # 40 independent networks and noise draws
        sim, sol, cf = _solve(k)
        vf = sol.sigma0 ** 2
        J = cf.joint(np.arange(sol.net.n_points)) * vf
        out.append(compare_points(sol.state.xyz, cf.point_blocks() * vf, sim.truth.xyz, True, 1000.0, J,
                                  redundancy=sol.redundancy).summary)
    return out


def test_mean_nees_and_its_interval_by_monte_carlo(draws):
    """The mean per-point NEES (a posteriori covariance, free network aligned to truth)
    averages 3 over independent draws, and its 95 % interval (Satterthwaite's χ², F for
    the estimated σ0²) holds it in about 95 % of them; the joint statistic likewise."""
    m = np.array([d["mean_nees"] for d in draws])
    inside = np.mean([d["mean_nees_interval"][0] <= d["mean_nees"] <= d["mean_nees_interval"][1] for d in draws])
    joint = np.mean([d["joint_interval"][0] <= d["joint_nees"] <= d["joint_interval"][1] for d in draws])
    assert abs(m.mean() - 3.0) < 3 * m.std() / np.sqrt(len(m)) + 0.02
    assert inside >= 0.85 and joint >= 0.85  # 40 draws: 95 % ± 3.4 %, a wrong interval gives far less
    # correlated points: fewer effective degrees of freedom than 3n
    assert all(d["mean_nees_dof"] <= 3 * d["n_points_compared"] + 1e-6 for d in draws)
    assert np.mean([d["coverage_95"] for d in draws]) == pytest.approx(0.95, abs=0.02)


def test_scaled_errors_are_found_inconsistent():
    """Errors twice the predicted size: NEES near 12, the verdict names it."""
    sim, sol, cf = _solve(99)
    vf = sol.sigma0 ** 2
    xyz = sim.truth.xyz + 2.0 * (sol.state.xyz - sim.truth.xyz)
    pc = compare_points(xyz, cf.point_blocks() * vf, sim.truth.xyz, True, 1000.0,
                        cf.joint(np.arange(sol.net.n_points)) * vf, redundancy=sol.redundancy)
    assert 7 < pc.summary["mean_nees"] < 20
    budget = {"total_over_sigma": sol.sigma0}
    line, checks = verdict(pc.summary, sol.sigma0, sol.redundancy, {}, budget)
    assert line.startswith("inconsistent") and "mean NEES" in line
    good = compare_points(sol.state.xyz, cf.point_blocks() * vf, sim.truth.xyz, True, 1000.0,
                          cf.joint(np.arange(sol.net.n_points)) * vf, redundancy=sol.redundancy)
    line, _ = verdict(good.summary, sol.sigma0, sol.redundancy, {"c": 0.5}, budget)
    assert line == "predicted precision is consistent with achieved accuracy"  # the true errors of this network
    line, _ = verdict(good.summary, sol.sigma0, sol.redundancy, {"K3": 4.2}, budget)
    assert "K3 is +4.2 sigma" in line
    line, _ = verdict(good.summary, 1.5 * sol.sigma0, sol.redundancy, {}, budget)
    assert "unmodelled systematic" in line


def test_alignment_undoes_a_similarity_and_rotates_the_covariance():
    rng = np.random.default_rng(1)
    truth = rng.uniform(-1, 1, (30, 3))
    R = rotation_from_vector(np.array([0.3, -0.2, 0.5]))
    s, t = 1.7, np.array([4.0, -2.0, 0.5])
    moved = (truth @ R.T) * s + t  # the estimate in another frame
    cov = np.repeat(np.diag([1e-6, 4e-6, 9e-6])[None], 30, axis=0)
    cov_moved = s * s * R @ cov @ R.T
    a, C, (s2, R2, _) = align_to_truth(moved, cov_moved, truth, free=True)
    assert np.abs(a - truth).max() < 1e-12
    assert s2 == pytest.approx(1 / s) and np.allclose(C, cov, atol=1e-18)


def test_interval_of_independent_points_is_chi2():
    """With a block-diagonal joint covariance the interval is χ²(3n)/n exactly."""
    n = 50
    blocks = np.repeat(np.diag([1.0, 2.0, 3.0])[None], n, axis=0)
    J = np.zeros((3 * n, 3 * n))
    for i in range(n):
        J[3 * i:3 * i + 3, 3 * i:3 * i + 3] = blocks[i]
    lo, hi, nu = mean_nees_interval(J, blocks)
    assert nu == pytest.approx(3 * n)
    assert (lo, hi) == pytest.approx(tuple(stats.chi2.ppf([0.025, 0.975], 3 * n) / n))


def test_error_budget_normalises_by_the_full_covariance():
    """Anisotropic, correlated image errors drawn from their covariance: normalised 1."""
    rng = np.random.default_rng(2)
    k = 20000
    A = rng.normal(size=(k, 2, 2)) * 0.03
    cov = A @ np.swapaxes(A, 1, 2) + 1e-4 * np.eye(2)
    e = np.einsum("kab,kb->ka", np.linalg.cholesky(cov), rng.normal(size=(k, 2)))
    proj = rng.uniform(0, 100, (k, 2))
    b = error_budget(proj + e, cov, proj, proj, e)
    assert b["total_over_sigma"] == pytest.approx(1.0, abs=0.02)
    assert b["eccentricity_rms_px"] == 0.0


@pytest.fixture(scope="module")
def correlated_draws():
    """One weak network (four images, 150 points: strongly correlated point errors),
    its observation noise drawn 40 times, each adjusted and compared."""
    from kembla.adjust.simulate import default_camera, simulate_observations
    sim = convergent_network(np.random.default_rng([6, 0]), n_images=4, n_points=150)
    out = []
    for k in range(40):
        net, _ = simulate_observations(sim.net, sim.truth, [default_camera()], 0.1, np.random.default_rng([8, k]))
        sol = solve_bundle(net, sim.initial, DatumSpec("free"), SolverOptions(tolerance=1e-8))
        cf, vf = Cofactors(sol), sol.sigma0 ** 2
        J = cf.joint(np.arange(sol.net.n_points)) * vf
        out.append(compare_points(sol.state.xyz, cf.point_blocks() * vf, sim.truth.xyz, True, 1000.0, J,
                                  redundancy=sol.redundancy, rng=np.random.default_rng([7, k])).summary)
    return out


def test_coverage_interval_by_monte_carlo(correlated_draws):
    """The points' errors are correlated, so the share of points inside their 95 %
    ellipsoids spreads more than a binomial count: the simulated interval is wider than
    the binomial one, matches the spread of the coverage over 40 noise draws, and holds
    the coverage in about 95 % of them."""
    draws = correlated_draws
    cov = np.array([d["coverage_95"] for d in draws])
    lo, hi = np.array([d["coverage_interval"] for d in draws]).T
    n = draws[0]["n_points_compared"]
    binomial = np.diff(stats.binom.ppf([0.025, 0.975], n, 0.95))[0] / n
    sd = np.median([d["coverage_sd"] for d in draws])
    print(f"coverage SD over the draws {cov.std(ddof=1):.4f}; simulated {sd:.4f}; binomial "
          f"{np.sqrt(0.95 * 0.05 / n):.4f}")
    assert np.median(hi - lo) > 1.25 * binomial
    assert 0.75 < sd / cov.std(ddof=1) < 1.33   # 40 draws: the SD is known to about 11 %
    assert np.mean((lo <= cov) & (cov <= hi)) >= 0.85


def test_error_budget_compares_like_with_like(rng):
    """A constructed case with known parts: true eccentricities e, centring errors c of
    the estimator, a correction that predicts e but for d. The raw centre is proj + e + c,
    the corrected one that minus (e + d): the budget gives back c as the centring error
    (its bias included, per image), e as the eccentricity, d as the correction's error,
    and c − d as the total. Comparing the corrected centre with the ellipse centre, as
    before, would have reported c − e − d as "centring"."""
    m = 4000
    proj = rng.uniform(0, 1000, (m, 2))
    e = rng.normal(0, 0.2, (m, 2))
    c = rng.normal(0, 0.03, (m, 2)) + np.where(np.arange(m)[:, None] < m // 2, [0.01, -0.02], [0.0, 0.0])
    d = rng.normal(0, 0.005, (m, 2))
    correction = e + d
    measured = proj + e + c - correction
    cov = np.broadcast_to(0.03 ** 2 * np.eye(2), (m, 2, 2)).copy()
    image = (np.arange(m) >= m // 2).astype(int)
    b = error_budget(measured, cov, proj + e, proj, np.zeros((m, 2)), correction, image, ["a", "b"])
    assert b["centring_rms_px"] == pytest.approx(np.sqrt((c ** 2).mean()), rel=1e-9)
    assert b["eccentricity_rms_px"] == pytest.approx(np.sqrt((e ** 2).mean()), rel=1e-9)
    assert b["correction_error_rms_px"] == pytest.approx(np.sqrt((d ** 2).mean()), rel=1e-9)
    assert b["total_rms_px"] == pytest.approx(np.sqrt(((c - d) ** 2).mean()), rel=1e-9)
    bias = b["centring_bias_per_image_px"]
    assert np.allclose(bias["a"], c[: m // 2].mean(axis=0)) and np.allclose(bias["b"], c[m // 2:].mean(axis=0))
    assert abs(bias["a"][0] - 0.01) < 0.003 and abs(bias["b"][0]) < 0.003
