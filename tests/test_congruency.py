"""Two-epoch deformation analysis: Baarda's S-transformation against its defining
properties and a Helmert fit, the global congruency test's independence of every datum
and its size in a Monte Carlo of real bundle adjustments, the partition of Ω against
explicit S-transformations, the localisation of moved points, and the refusals."""

import numpy as np
import pytest
from scipy import stats

from kembla.adjust.congruency import (Epoch, common_points, congruency_test, epoch_from_result, localise,
                                      scale_observed,
                                      partition_reductions)
from kembla.adjust.datum import helmert_fit
from kembla.adjust.run import run_adjustment
from kembla.adjust.s_transform import datum_basis, s_transform

from epochs import TIGHT, adjust, first_epochs, observe, small_network, with_scale_bar


def _motions(xyz, scale):
    """The test's own basis of the datum motions: translations, ω × X, and X for scale."""
    n = len(xyz)
    cols = [np.tile(e, n) for e in np.eye(3)]
    cols += [np.cross(np.tile(e, (n, 1)), xyz).ravel() for e in np.eye(3)]
    if scale:
        cols.append(xyz.ravel())
    return np.stack(cols, axis=1)


def _random_cofactors(rng, n):
    A = rng.normal(size=(3 * n, 3 * n))
    return A @ A.T / (3 * n) + np.eye(3 * n)


@pytest.mark.parametrize("scale", [False, True])
def test_s_transform_removes_the_datum_motions_and_is_a_projector(rng, scale):
    n = 12
    xyz = rng.uniform(-1, 1, (n, 3)) + 5.0
    datum = np.zeros(n, bool)
    datum[[0, 3, 4, 8, 11]] = True
    G = _motions(xyz, scale)
    for col in G.T:  # S G = 0
        moved, _ = s_transform(col, None, xyz, datum, scale)
        assert np.abs(moved).max() < 1e-12 * np.abs(col).max()
    x = rng.normal(size=3 * n)
    Q = _random_cofactors(rng, n)
    x1, Q1 = s_transform(x, Q, xyz, datum, scale)
    x2, Q2 = s_transform(x1, Q1, xyz, datum, scale)
    assert np.allclose(x2, x1, atol=1e-12) and np.allclose(Q2, Q1, atol=1e-12)  # idempotent
    # any datum of the input gives the same output
    x3, _ = s_transform(x + G @ rng.normal(size=G.shape[1]), None, xyz, datum, scale)
    assert np.allclose(x3, x1, atol=1e-12)
    # inner constraints over the datum points: their mean motion, rotation (and scale) removed
    xb, pb = x1.reshape(n, 3)[datum], xyz[datum] - xyz[datum].mean(axis=0)
    assert np.abs(xb.mean(axis=0)).max() < 1e-12
    assert np.abs(np.cross(pb, xb).sum(axis=0)).max() < 1e-12
    if scale:
        assert abs(np.einsum("ia,ia->", pb, xb)) < 1e-12
    # S Q Sᵀ with the dense S = I − G (Gᵀ E G)⁻¹ Gᵀ E
    E = np.diag(np.repeat(datum, 3).astype(float))
    S = np.eye(3 * n) - G @ np.linalg.solve(G.T @ E @ G, G.T @ E)
    assert np.allclose(Q1, S @ Q @ S.T, atol=1e-12 * np.abs(Q).max())
    assert np.allclose(x1, S @ x, atol=1e-12)


def test_s_transform_accepts_indices_or_a_mask_and_points_in_rows(rng):
    xyz = rng.uniform(-1, 1, (8, 3))
    x = rng.normal(size=(8, 3))
    mask = np.zeros(8, bool)
    mask[[1, 2, 5, 7]] = True
    a, _ = s_transform(x, None, xyz, mask)
    b, _ = s_transform(x.ravel(), None, xyz, [1, 2, 5, 7])
    assert a.shape == (8, 3) and np.allclose(a.ravel(), b)


@pytest.mark.parametrize("scale", [False, True])
def test_s_transform_is_the_linearised_helmert_fit(rng, scale):
    """A small similarity plus noise, fitted back over the datum points by Umeyama's
    method: the residual coordinates equal the S-transformed differences to second
    order."""
    n = 15
    xyz = rng.uniform(-1, 1, (n, 3))
    datum = np.arange(0, n, 2)
    w = rng.normal(0, 1e-5, 3)
    s = 1.0 + (rng.normal(0, 1e-5) if scale else 0.0)
    R = np.eye(3) + np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    moved = s * xyz @ R.T + rng.normal(0, 1e-5, 3) + rng.normal(0, 1e-6, (n, 3))
    s_fit, R_fit, t_fit = helmert_fit(moved[datum], xyz[datum], scale=scale)
    brute = s_fit * moved @ R_fit.T + t_fit - xyz
    linear, _ = s_transform(moved - xyz, None, xyz, datum, scale)
    assert np.abs(linear - brute).max() < 1e-3 * np.abs(brute).max()


def test_datum_basis_columns_are_unit_and_span_the_motions(rng):
    xyz = rng.uniform(-1, 1, (6, 3))
    G = datum_basis(xyz, True)
    assert G.shape == (18, 7) and np.allclose(np.linalg.norm(G, axis=0), 1.0)
    ours = _motions(xyz, True)
    assert np.linalg.matrix_rank(np.concatenate([G, ours], axis=1), tol=1e-10) == 7


def _epochs_in_every_datum(scale_bar):
    """Epoch A adjusted free, with held coordinates and with a held image; epoch B free;
    the same observations in A's three datums."""
    sim = small_network()
    rng = np.random.default_rng(11)
    net_a, net_b = observe(sim, rng), observe(sim, rng)
    if scale_bar:
        net_a, net_b = with_scale_bar(net_a, sim.truth, rng), with_scale_bar(net_b, sim.truth, rng)
    a = {datum: adjust(sim, net_a, datum, TIGHT) for datum in ("free", "minimal", "image")}
    return a, adjust(sim, net_b, "free", TIGHT)


@pytest.mark.parametrize("scale_bar", [False, True])
def test_omega_does_not_depend_on_the_datum_of_either_epoch_nor_on_the_datum_points(scale_bar):
    a, b = _epochs_in_every_datum(scale_bar)
    scale = not scale_bar  # without a distance the scale is a datum choice
    k = 6 if scale_bar else 7
    reference = congruency_test(a["free"], b, scale=scale)
    n = len(b.point_ids)
    assert reference.h == 3 * n - k
    subsets = [None, b.point_ids[:3], b.point_ids[5:18:2], b.point_ids[::-1][:6]]
    for datum, epoch in a.items():
        for first, second in ((epoch, b), (b, epoch)):
            for subset in subsets:
                t = congruency_test(first, second, datum_points=subset, scale=scale)
                assert t.omega == pytest.approx(reference.omega, rel=1e-8), (datum, subset)
                assert t.h == reference.h
                # the reported d and Q_dd in the datum of the subset give the same Ω
                Q_plus = np.linalg.pinv(t.Q_dd, rcond=1e-10, hermitian=True)
                assert t.d.ravel() @ Q_plus @ t.d.ravel() == pytest.approx(reference.omega, rel=1e-8)
        # the same observations in two datums are congruent
        assert congruency_test(a["free"], epoch, scale=scale).omega < 1e-12 * reference.omega


def test_the_datum_points_carry_the_inner_constraints(rng):
    a, b = _epochs_in_every_datum(True)
    t = congruency_test(a["image"], b, datum_points=b.point_ids[:4])
    assert t.datum_ids == b.point_ids[:4]
    assert np.abs(t.d[:4].mean(axis=0)).max() < 1e-12 * np.abs(t.d).max()
    assert np.abs(t.d[4:].mean(axis=0)).max() > 1e-6 * np.abs(t.d).max()


def test_the_test_statistic_and_its_distribution(rng):
    a, b = _epochs_in_every_datum(True)
    pooled = congruency_test(a["free"], b, alpha=0.05)
    prior = congruency_test(a["free"], b, alpha=0.05, variance="a_priori")
    s2 = (a["free"].vpv + b.vpv) / (a["free"].redundancy + b.redundancy)
    assert pooled.sigma0_squared == pytest.approx(s2) and pooled.f == a["free"].redundancy + b.redundancy
    assert pooled.T == pytest.approx(pooled.omega / (pooled.h * s2))
    assert pooled.critical == pytest.approx(stats.f.ppf(0.95, pooled.h, pooled.f))
    assert pooled.p == pytest.approx(stats.f.sf(pooled.T, pooled.h, pooled.f))
    assert prior.T == pytest.approx(prior.omega / prior.h) and prior.sigma0_squared == 1.0
    assert prior.critical == pytest.approx(stats.chi2.ppf(0.95, prior.h) / prior.h)
    assert prior.p == pytest.approx(stats.chi2.sf(prior.omega, prior.h))
    # d is epoch 1 minus epoch 2
    shifted = Epoch(b.point_ids, b.xyz.copy(), b.Q, b.vpv, b.redundancy)
    shifted.xyz[0] += np.array([0.0, 0.0, 1e-3])
    t = congruency_test(b, shifted)
    assert t.d[0, 2] < -5e-4


def test_epoch_from_result_takes_the_a_priori_cofactors_of_the_chosen_points():
    sim = small_network()
    net = observe(sim, np.random.default_rng(2))
    results = [run_adjustment(net, initial=sim.initial, reliability=None, covariance=c)
               for c in ("a_priori", "a_posteriori")]
    ids = ["5", "2", "9", "20"]
    e1, e2 = (epoch_from_result(r, ids) for r in results)
    assert e1.point_ids == ids and np.allclose(e1.Q, e2.Q, rtol=1e-12)
    sol = results[0].solution
    idx = [sol.net.point_ids.index(p) for p in ids]
    blocks = results[0].covariance.points()[idx]  # a priori: the cofactors
    for k in range(4):
        assert np.allclose(e1.Q[3 * k:3 * k + 3, 3 * k:3 * k + 3], blocks[k], rtol=1e-10)
    assert e1.vpv == sol.cost and e1.redundancy == sol.redundancy
    assert np.allclose(e1.xyz, sol.state.xyz[idx])


def test_the_partition_equals_explicit_s_transforms_onto_the_set_without_each_point():
    a, b = _epochs_in_every_datum(True)
    t = congruency_test(a["minimal"], b)
    n, d, Q, xyz = len(t.point_ids), t.d.ravel(), t.Q_dd, a["minimal"].xyz
    reductions = partition_reductions(d, np.linalg.pinv(Q, rcond=1e-10, hermitian=True))
    for j in range(0, n, 4):
        rest = np.delete(np.arange(n), j)
        rows = (3 * rest[:, None] + np.arange(3)).ravel()
        dF, QF = s_transform(d, Q, xyz, rest)  # datum F = C \ j
        QF_plus = np.linalg.pinv(QF[np.ix_(rows, rows)], rcond=1e-10, hermitian=True)
        omega_F = dF[rows] @ QF_plus @ dF[rows]
        assert t.omega - omega_F == pytest.approx(reductions[j], rel=1e-7, abs=1e-9 * t.omega)
        # Caspary's conditional difference of point j in the datum F
        rj = np.arange(3 * j, 3 * j + 3)
        dbar = dF[rj] - QF[np.ix_(rj, rows)] @ QF_plus @ dF[rows]
        Qbar = QF[np.ix_(rj, rj)] - QF[np.ix_(rj, rows)] @ QF_plus @ QF[np.ix_(rows, rj)]
        assert dbar @ np.linalg.solve(Qbar, dbar) == pytest.approx(reductions[j], rel=1e-7)


def _moved_network(seed, n_moved=3, size_sigma=10.0):
    """Epoch 1 free, epoch 2 of the same network with ``n_moved`` points moved by
    ``size_sigma`` standard deviations of their difference, in random directions."""
    sim = small_network()
    rng = np.random.default_rng(seed)
    e1 = adjust(sim, observe(sim, rng))
    moved = rng.choice(len(sim.truth.xyz), n_moved, replace=False)
    directions = rng.normal(size=(n_moved, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    blocks = np.stack([2 * e1.Q[3 * j:3 * j + 3, 3 * j:3 * j + 3] for j in moved])
    sigma = np.sqrt(np.einsum("ja,jab,jb->j", directions, blocks, directions))
    displacement = np.zeros_like(sim.truth.xyz)
    displacement[moved] = size_sigma * sigma[:, None] * directions
    net2 = observe(sim, rng, displacement)
    return sim, e1, net2, [sim.net.point_ids[j] for j in moved], displacement


def test_localisation_finds_exactly_the_moved_points_in_any_datum():
    sim, e1, net2, moved, displacement = _moved_network(4)
    results = {datum: localise(e1, adjust(sim, net2, datum, TIGHT), scale=True) for datum in ("free", "image")}
    ref = results["free"]
    assert sorted(ref.moved) == sorted(moved) and ref.stopped == "congruent" and not ref.final.rejected
    assert len(ref.stable) == len(e1.point_ids) - 3 and ref.object_points == []
    limit = stats.chi2.ppf(0.95, 3)
    for pid in moved:
        m = ref.points[pid]
        error = m.displacement - displacement[sim.net.point_ids.index(pid)]
        assert error @ np.linalg.solve(m.covariance, error) < limit, pid
        assert m.significant
    other = results["image"]
    assert other.moved == ref.moved and other.stable == ref.stable
    for s, t in zip(ref.steps, other.steps):
        assert (s.omega_before, s.omega_after) == pytest.approx((t.omega_before, t.omega_after), rel=1e-8)
    assert other.final.omega == pytest.approx(ref.final.omega, rel=1e-8)
    for pid in moved:
        assert np.allclose(other.points[pid].displacement, ref.points[pid].displacement, rtol=1e-7)


def test_localisation_tests_object_points_against_the_candidates():
    sim, e1, net2, moved, displacement = _moved_network(4)
    e2 = adjust(sim, net2)
    candidates = [p for p in e1.point_ids if p not in moved[:1]]
    result = localise(e1, e2, scale=True, datum_points=candidates)
    assert result.object_points == moved[:1] and moved[0] in result.points
    assert sorted(result.moved) == sorted(moved[1:])
    assert result.points[moved[0]].significant


def test_localisation_of_congruent_epochs_removes_nothing():
    sim = small_network()
    rng = np.random.default_rng(1)
    e1, e2 = adjust(sim, observe(sim, rng)), adjust(sim, observe(sim, rng), "image")
    result = localise(e1, e2, scale=True, alpha=0.001)
    assert result.moved == [] and result.points == {} and not result.final.rejected


def test_localisation_stops_at_three_points():
    rng = np.random.default_rng(3)
    n = 5
    xyz = rng.uniform(-1, 1, (n, 3))
    Q = 1e-6 * np.eye(3 * n)
    e1 = Epoch([str(i) for i in range(n)], xyz, Q, 10.0, 10)
    e2 = Epoch(e1.point_ids, xyz + rng.normal(0, 1.0, (n, 3)), Q, 10.0, 10)
    result = localise(e1, e2, variance="a_priori")
    assert result.stopped == "too few points" and len(result.stable) == 3 and len(result.moved) == 2


def _refusal(call, words):
    with pytest.raises(ValueError) as err:
        call()
    message = str(err.value)
    assert "\n" not in message and all(w in message for w in words), message


def test_refusals_are_one_line():
    rng = np.random.default_rng(5)
    xyz = rng.uniform(-1, 1, (6, 3))
    line = np.outer(np.linspace(0, 1, 6), [1.0, 2.0, 3.0])
    Q = np.eye(18)
    x = np.zeros(18)
    _refusal(lambda: s_transform(x, Q, xyz, [0, 1]), ["at least 3", "got 2"])
    _refusal(lambda: s_transform(x, Q, line, [0, 2, 4]), ["one line"])
    _refusal(lambda: s_transform(np.zeros(5), Q, xyz, [0, 1, 2]), ["x: expected 18"])
    _refusal(lambda: s_transform(x, np.eye(9), xyz, [0, 1, 2]), ["Q: expected shape"])
    _refusal(lambda: s_transform(x, Q, xyz, np.ones(4, bool)), ["one entry per point"])
    e = Epoch([str(i) for i in range(6)], xyz, Q, 1.0, 3)
    few = Epoch(["0", "1", "2", "x"], xyz[:4], np.eye(12), 1.0, 3)
    _refusal(lambda: common_points(e, few), ["share 3 point(s)", "at least 4"])
    _refusal(lambda: congruency_test(e, e, variance="posterior"), ["variance must be one of"])
    _refusal(lambda: congruency_test(e, e, alpha=1.5), ["alpha must lie in"])
    _refusal(lambda: congruency_test(e, e, datum_points=["0", "nope"]), ["datum_points", "nope"])
    none = Epoch(e.point_ids, xyz, Q, 0.0, 0)
    _refusal(lambda: congruency_test(none, none), ["redundancy", "a_priori"])
    _refusal(lambda: localise(e, e, datum_points=["0", "1"]), ["2 candidate point(s)"])
    _refusal(lambda: Epoch(["a", "a"], xyz[:2], np.eye(6), 1.0, 1), ["unique"])
    _refusal(lambda: Epoch(["a", "b"], xyz[:3], np.eye(6), 1.0, 1), ["xyz must have shape (2, 3)"])
    _refusal(lambda: Epoch(["a", "b"], xyz[:2], np.eye(5), 1.0, 1), ["Q must have shape (6, 6)"])
    _refusal(lambda: Epoch(["a", "b"], xyz[:2], np.eye(6), -1.0, 1), ["vpv must be >= 0"])


def test_a_free_network_without_a_distance_needs_scale_in_the_datum():
    sim = small_network()
    rng = np.random.default_rng(9)
    e1, e2 = adjust(sim, observe(sim, rng)), adjust(sim, observe(sim, rng))
    _refusal(lambda: congruency_test(e1, e2), ["epoch 1", "scale is a datum choice", "scale=True"])


@pytest.mark.parametrize("datum", ["free", "minimal"])
def test_whether_scale_is_observed_does_not_depend_on_a_datum_on_the_points(datum):
    """Minimal constraints fix the scale at the approximations: a datum choice, like the
    free network's, which the variance of the scale motion alone does not show. (A held
    image fixes it by a held baseline, outside the points: their cofactors cannot show
    it, and the command line decides from the observations instead.)"""
    sim = small_network()
    rng = np.random.default_rng(19)
    bare = adjust(sim, observe(sim, rng), datum)
    measured = adjust(sim, with_scale_bar(observe(sim, rng), sim.truth, rng), datum)
    assert not scale_observed(bare) and scale_observed(measured)
    _refusal(lambda: congruency_test(bare, measured), ["epoch 1", "scale is a datum choice"])
    assert not congruency_test(bare, measured, scale=True, alpha=0.001).rejected
    sol = run_adjustment(observe(sim, rng), initial=sim.initial, reliability=None)
    _refusal(lambda: epoch_from_result(sol, ["1", "zz"]), ["point_ids", "zz"])


@pytest.mark.slow
def test_the_global_test_rejects_congruent_epochs_at_its_size():
    """Monte Carlo: 200 pairs of independent bundle adjustments of the same network
    (epoch 1 free, epoch 2 with a held image), no deformation."""
    draws, alpha = 200, 0.05
    sim = small_network()
    rng = np.random.default_rng(20261215)
    first = first_epochs(101, draws)
    rejected = {"pooled": 0, "a_priori": 0}
    for e1 in first:
        e2 = adjust(sim, observe(sim, rng), "image")
        for variance in rejected:
            rejected[variance] += congruency_test(e1, e2, scale=True, alpha=alpha, variance=variance).rejected
    se = np.sqrt(alpha * (1 - alpha) / draws)
    for variance, count in rejected.items():
        assert abs(count / draws - alpha) < 3 * se, (variance, count)


@pytest.mark.slow
def test_localisation_finds_the_moved_points_and_covers_their_displacements_in_a_monte_carlo():
    """60 networks, each with 3 points moved by 10 σ: the set found is exactly the
    moved one unless the final global test rejects a congruent set (probability α), and
    the 95 % ellipsoids hold the true displacements 95 % of the time."""
    draws, alpha = 60, 0.05
    exact, inside, total = 0, 0, 0
    for seed in range(1000, 1000 + draws):
        sim, e1, net2, moved, displacement = _moved_network(seed)
        result = localise(e1, adjust(sim, net2, "image"), scale=True, alpha=alpha)
        exact += sorted(result.moved) == sorted(moved)
        for pid in set(moved) & set(result.points):
            m = result.points[pid]
            error = m.displacement - displacement[sim.net.point_ids.index(pid)]
            inside += error @ np.linalg.solve(m.covariance, error) < stats.chi2.ppf(0.95, 3)
            total += 1
    assert exact / draws > 1 - alpha - 3 * np.sqrt(alpha * (1 - alpha) / draws)
    assert total >= 3 * draws - 3 and abs(inside / total - 0.95) < 3 * np.sqrt(0.95 * 0.05 / total)


def _large_network_one_point_moved(n_points=200, size_sigma=6.0, seed=11):
    """200 points, one moved by ``size_sigma`` standard deviations of its difference:
    the global test's h = 3n − 7 dilutes it."""
    sim = small_network(seed=5, n_points=n_points)
    rng = np.random.default_rng(seed)
    e1 = adjust(sim, observe(sim, rng))
    j = 17
    direction = np.array([0.0, 0.0, 1.0])
    sigma = np.sqrt(direction @ (2 * e1.Q[3 * j:3 * j + 3, 3 * j:3 * j + 3]) @ direction)
    displacement = np.zeros_like(sim.truth.xyz)
    displacement[j] = size_sigma * sigma * direction
    return e1, adjust(sim, observe(sim, rng, displacement), "image"), sim.net.point_ids[j]


@pytest.mark.slow
def test_the_single_point_test_finds_a_point_the_global_test_of_a_large_set_hides():
    e1, e2, moved = _large_network_one_point_moved()
    hidden = localise(e1, e2, scale=True, point_test=False)
    assert hidden.moved == [] and not hidden.final.rejected      # the global test alone misses it
    found = localise(e1, e2, scale=True)
    assert found.moved == [moved] and found.points[moved].significant and not found.final.rejected


@pytest.mark.slow
def test_localisation_of_congruent_epochs_flags_a_point_in_at_most_twice_alpha_of_the_surveys():
    """200 pairs of epochs, nothing moved: the global test flags at rate α, the
    single-point test (Bonferroni α/n) adds at most α more."""
    draws, alpha = 200, 0.05
    sim = small_network()
    rng = np.random.default_rng(77)
    flagged = sum(bool(localise(e1, adjust(sim, observe(sim, rng), "image"), scale=True, alpha=alpha).moved)
                  for e1 in first_epochs(78, draws))
    se = np.sqrt(2 * alpha * (1 - 2 * alpha) / draws)
    print(f"congruent epochs: a point flagged in {flagged} of {draws} surveys (alpha {alpha})")
    assert alpha - 3 * np.sqrt(alpha * (1 - alpha) / draws) < flagged / draws < 2 * alpha + 3 * se
