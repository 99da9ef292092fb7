"""Datum: invariants between free network and minimal constraints, S-transformed
cofactors against the dense bordered inverse, the similarity null space, defects."""

from dataclasses import replace

import numpy as np
import pytest

from kembla.adjust.bundle import SolverOptions, solve_bundle
from kembla.adjust.covariance import Cofactors
from kembla.adjust.datum import DatumSpec, similarity_basis
from kembla.adjust.errors import AdjustmentError
from kembla.adjust.precision import distance_sigma
from kembla.adjust.project_file import auto_minimal_constraints
from kembla.adjust.simulate import convergent_network
from kembla.adjust.unknowns import build_unknown_index

from dense import analytic_jacobian

TIGHT = SolverOptions(tolerance=1e-13, max_iterations=60)


def _with_scale_bar(sim, rng):
    a, b = 0, int(np.argmax(np.linalg.norm(sim.truth.xyz - sim.truth.xyz[0], axis=1)))
    d = np.linalg.norm(sim.truth.xyz[a] - sim.truth.xyz[b]) + rng.normal(0, 1e-4)
    return replace(sim.net, distance_points=np.array([[a, b]]), distance_value=np.array([d]),
                   distance_sigma=np.array([1e-4]))


def _minimal(net, st, scale_defined):
    fixed = auto_minimal_constraints(st.xyz, np.ones(net.n_points, bool), net.obs_point, scale_defined)
    return replace(net, fixed_coordinates=fixed)


@pytest.mark.parametrize("scale_bar", [False, True])
def test_invariants_free_versus_minimal_constraints(rng, scale_bar):
    sim = convergent_network(rng, n_points=50)
    net = _with_scale_bar(sim, rng) if scale_bar else sim.net
    free = solve_bundle(net, sim.initial, DatumSpec("free"), TIGHT)
    mini_net = _minimal(net, sim.initial, scale_bar)
    mini = solve_bundle(mini_net, sim.initial, DatumSpec("control"), TIGHT)
    assert int(mini_net.fixed_coordinates.sum()) == (6 if scale_bar else 7)
    assert free.datum_defect == (6 if scale_bar else 7) and mini.datum_defect == 0
    assert free.redundancy == mini.redundancy
    assert free.sigma0 == pytest.approx(mini.sigma0, rel=1e-9)
    v1, v2 = free.lin.image["v"], mini.lin.image["v"]
    assert np.abs(v1 - v2).max() < 1e-9 * np.abs(v1).max()
    assert np.allclose(free.state.io, mini.state.io, rtol=1e-9, atol=1e-15)
    if scale_bar:  # distances and their standard errors are datum invariant with scale fixed
        cf1, cf2 = Cofactors(free), Cofactors(mini)
        pairs = rng.choice(net.n_points, size=(10, 2), replace=False)
        for a, b in pairs:
            d1 = np.linalg.norm(free.state.xyz[a] - free.state.xyz[b])
            d2 = np.linalg.norm(mini.state.xyz[a] - mini.state.xyz[b])
            assert d1 == pytest.approx(d2, rel=1e-9)
            s1 = distance_sigma(cf1.joint([a, b]), free.state.xyz[a], free.state.xyz[b])
            s2 = distance_sigma(cf2.joint([a, b]), mini.state.xyz[a], mini.state.xyz[b])
            assert s1 == pytest.approx(s2, rel=1e-9)


def test_similarity_basis_is_null_space_of_image_observations(rng):
    sim = convergent_network(rng, n_points=15)
    st = sim.truth
    ix = build_unknown_index(sim.net)
    xy, cov = sim.net.observations_mm()
    J = analytic_jacobian(sim.net, st, ix, xy, cov)
    G1, G2 = similarity_basis(sim.net, st, ix, st.xyz.mean(axis=0))
    G = np.concatenate([G1, G2.reshape(-1, 7)], axis=0)
    assert np.abs(J @ G).max() < 1e-9 * np.abs(J).max() * np.abs(G).max()


@pytest.mark.parametrize("subset", [None, np.arange(0, 20)])
def test_inner_constraint_cofactors_equal_dense_bordered_inverse(rng, subset):
    sim = convergent_network(rng, n_points=25, n_images=6)
    sol = solve_bundle(sim.net, sim.initial, DatumSpec("free", subset), TIGHT)
    cf = Cofactors(sol)
    st, ix = sol.state, cf.ix  # ix: every exterior parameter an unknown
    xy, cov = sim.net.observations_mm()
    J = analytic_jacobian(sim.net, st, ix, xy, cov)
    N = J.T @ J
    G1, G2 = similarity_basis(sim.net, st, ix, st.xyz.mean(axis=0))
    chosen = np.zeros(sim.net.n_points, bool)
    chosen[np.arange(sim.net.n_points) if subset is None else subset] = True
    C = np.concatenate([np.zeros_like(G1), (G2 * chosen[:, None, None]).reshape(-1, 7)], axis=0)
    n = N.shape[0]
    B = np.block([[N, C], [C.T, np.zeros((7, 7))]])
    Q = np.linalg.inv(B)[:n, :n]
    n1 = ix.n1
    ref_pts = np.stack([Q[n1 + 3 * k:n1 + 3 * k + 3, n1 + 3 * k:n1 + 3 * k + 3] for k in range(ix.n2)])
    got = cf.point_blocks()[ix.slot_points]
    assert np.abs(got - ref_pts).max() < 1e-6 * np.abs(ref_pts).max()
    assert np.abs(cf.params() - Q[:n1, :n1]).max() < 1e-6 * np.abs(Q[:n1, :n1]).max()
    pts = [3, 7, 11]
    joint = cf.joint(pts)
    sl = np.concatenate([np.arange(n1 + 3 * ix.point_slot[p], n1 + 3 * ix.point_slot[p] + 3) for p in pts])
    assert np.abs(joint - Q[np.ix_(sl, sl)]).max() < 1e-6 * np.abs(Q[np.ix_(sl, sl)]).max()
    # inner constraints hold: no net translation/rotation/scale of the chosen points' cofactors
    assert np.abs(C.T @ Q).max() < 1e-6 * np.abs(Q).max()


def test_absolute_datum_cofactors_equal_dense_inverse(rng):
    from networks import kitchen_sink
    net, truth, initial, _ = kitchen_sink(rng, n_points=18)
    sol = solve_bundle(net, initial, DatumSpec("control"), TIGHT)
    cf = Cofactors(sol)
    xy, cov = net.observations_mm()
    J = analytic_jacobian(net, sol.state, cf.ix, xy, cov)
    Q = np.linalg.inv(J.T @ J)
    ix = cf.ix
    n1 = ix.n1
    assert np.abs(cf.params() - Q[:n1, :n1]).max() < 1e-7 * np.abs(Q[:n1, :n1]).max()
    got = cf.point_blocks()
    for p in range(net.n_points):
        if ix.point_slot[p] >= 0:
            sl = slice(n1 + 3 * ix.point_slot[p], n1 + 3 * ix.point_slot[p] + 3)
            ref = Q[sl, sl]
        else:
            ref = Q[np.ix_(ix.point_x1[p], ix.point_x1[p])]
        assert np.abs(got[p] - ref).max() < 1e-7 * np.abs(ref).max()
    # limiting error propagation is never larger than total
    lep = cf.limiting_point_blocks()
    assert np.all(np.einsum("kii->ki", lep) <= np.einsum("kii->ki", got) * (1 + 1e-9))


def test_datum_defect_is_named(rng):
    sim = convergent_network(rng, n_points=20)
    with pytest.raises(AdjustmentError, match="datum defect of 7"):
        solve_bundle(sim.net, sim.initial, DatumSpec("control"))
    with pytest.raises(AdjustmentError, match="datum defect of 6"):
        solve_bundle(_with_scale_bar(sim, rng), sim.initial, DatumSpec("control"))
    one = replace(sim.net, control_point=np.array([0]), control_xyz=sim.truth.xyz[:1],
                  control_cov=np.eye(3)[None] * 1e-6)
    with pytest.raises(AdjustmentError, match="datum defect of 4 .*rotation"):
        solve_bundle(one, sim.initial, DatumSpec("control"))
