"""Reliability: redundancy numbers and residual cofactors against a dense
reference (the full design matrix assembled loop by loop), the w-test's distribution
on clean data, and injected blunders found by data snooping."""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust.bundle import SolverOptions, solve_bundle
from kembla.adjust.covariance import Cofactors
from kembla.adjust.datum import DatumSpec
from kembla.adjust.reliability import reliability, residual_cofactor_blocks
from kembla.adjust.simulate import convergent_network

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dense import analytic_jacobian  # noqa: E402
from networks import kitchen_sink  # noqa: E402


def _dense_R(sol):
    """I − A (AᵀA)⁺ Aᵀ of the whole whitened system; the image observations' 2x2 blocks."""
    obs_xy, obs_cov = sol.net.observations_mm()
    st = sol.lin_state if sol.lin_state is not None else sol.state
    A = analytic_jacobian(sol.net, st, sol.ix, obs_xy, obs_cov)
    H = A @ np.linalg.pinv(A.T @ A) @ A.T
    m = len(sol.net.obs_point)
    Rd = np.eye(len(A)) - H
    return np.array([Rd[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(m)]), Rd


@pytest.mark.parametrize("kind", ["free", "kitchen_sink"])
def test_residual_cofactor_blocks_equal_the_dense_ones(kind):
    rng = np.random.default_rng(11)
    if kind == "free":
        sim = convergent_network(rng, n_points=30)
        net, initial, datum = sim.net, sim.initial, DatumSpec("free")
    else:
        net, truth, initial, _ = kitchen_sink(rng, n_points=30)
        datum = DatumSpec("control")
    sol = solve_bundle(net, initial, datum, SolverOptions(tolerance=1e-9))
    R, _ = residual_cofactor_blocks(sol, Cofactors(sol))
    Rd, full = _dense_R(sol)
    assert np.abs(R - Rd).max() < 1e-7
    # the redundancy numbers add up to the redundancy (all observation groups)
    assert np.trace(full) == pytest.approx(sol.redundancy, abs=1e-4)
    rel = reliability(sol)
    if kind == "free":
        assert rel.redundancy.sum() == pytest.approx(sol.redundancy, abs=1e-6)
    assert (rel.redundancy > 0).all() and (rel.redundancy < 1).all()


def test_w_test_is_standard_normal_on_clean_data():
    """Clean simulated data: w ~ N(0, 1) per coordinate (mean 0, variance 1)."""
    ws = []
    for k in range(6):
        sim = convergent_network(np.random.default_rng([7, k]), n_points=60)
        sol = solve_bundle(sim.net, sim.initial, DatumSpec("free"), SolverOptions(tolerance=1e-9))
        ws.append(reliability(sol).w.ravel())
    w = np.concatenate(ws)
    assert abs(w.mean()) < 0.05 and w.var() == pytest.approx(1.0, abs=0.06)


def test_mdb_sized_blunder_is_detected_with_the_stated_power():
    """A bias of k times an observation's MDB has a w-test of about k δ0 ... shifted by
    noise: at k = 1 it exceeds the boundary in about β0 = 80 % of cases."""
    hits, n = 0, 0
    for k in range(20):
        sim = convergent_network(np.random.default_rng([8, k]), n_points=60)
        sol = solve_bundle(sim.net, sim.initial, DatumSpec("free"), SolverOptions(tolerance=1e-9))
        rel = reliability(sol)
        rng = np.random.default_rng([9, k])
        for i in rng.choice(len(sim.net.obs_point), 5, replace=False):  # five single blunders per network
            a = int(rng.integers(2))
            uv = sim.net.obs_uv.copy()
            pitch = sim.net.pixel_pitch()[sim.net.obs_image[i]]
            uv[i, a] += rel.mdb_mm[i, a] / pitch[a] * (1 if a == 0 else -1)  # y up in mm, v down in px
            bad = solve_bundle(replace(sim.net, obs_uv=uv), sol.state, DatumSpec("free"), SolverOptions(tolerance=1e-9))
            r2 = reliability(bad)
            hits += abs(r2.w[i, a]) > r2.w_critical
            n += 1
    assert 0.65 < hits / n < 0.93  # 100 trials around the 80 % power


def test_external_reliability_is_the_effect_of_the_mdb_on_the_point():
    """Absolute datum (control and every other kind of observation): adding one MDB to
    an observation moves its point by the predicted effect (first order), and no
    function of the unknowns by more than δ̄ of its sigma."""
    net, truth, initial, _ = kitchen_sink(np.random.default_rng(12), n_points=30)
    datum = DatumSpec("control")
    sol = solve_bundle(net, initial, datum, SolverOptions(tolerance=1e-10))
    rel = reliability(sol)
    i, a = 17, 0
    uv = net.obs_uv.copy()
    uv[i, a] += rel.mdb_mm[i, a] / net.pixel_pitch()[net.obs_image[i], a]
    moved = solve_bundle(replace(net, obs_uv=uv), sol.state, datum, SolverOptions(tolerance=1e-10))
    k = net.obs_point[i]
    shift = moved.state.xyz[k] - sol.state.xyz[k]
    assert np.allclose(shift, rel.effect[i, a], rtol=0.02, atol=1e-3 * np.abs(rel.effect[i, a]).max())
    sig = np.sqrt(np.diag(Cofactors(sol).point_blocks()[k]))
    assert np.abs(shift / sig).max() <= rel.bar_delta[i, a] * 1.01


def _controlled(seed, n_control=8, sigma=0.002):
    """A convergent network with weighted control on some points (correlated 3 x 3
    covariances) and nothing else besides the images: absolute datum."""
    rng = np.random.default_rng(seed)
    sim = convergent_network(rng, n_points=50)
    truth = sim.truth
    cp = np.arange(n_control)
    A = rng.normal(0, 1, (n_control, 3, 3)) * 0.3 + np.eye(3)
    cov = sigma**2 * A @ np.swapaxes(A, 1, 2)
    xyz = truth.xyz[cp] + np.einsum("kab,kb->ka", np.linalg.cholesky(cov), rng.normal(0, 1, (n_control, 3)))
    net = replace(sim.net, control_point=cp, control_xyz=xyz, control_cov=cov)
    return net, sim.initial


def test_control_redundancy_numbers_close_the_redundancy():
    """Image and control observations only: their redundancy numbers sum to the
    redundancy, each between 0 and 1."""
    net, initial = _controlled(40)
    sol = solve_bundle(net, initial, DatumSpec("control"), SolverOptions(tolerance=1e-10))
    rel = reliability(sol)
    c = rel.control
    assert c is not None and c.redundancy.shape == (8, 3)
    assert ((c.redundancy > 0) & (c.redundancy < 1)).all()
    assert rel.redundancy.sum() + c.redundancy.sum() == pytest.approx(sol.redundancy, abs=1e-6)


def test_control_mdb_moves_its_w_test_by_delta0():
    """One MDB added to a control coordinate raises that coordinate's w by δ0 (the
    non-centrality the MDB is defined by), to first order."""
    net, initial = _controlled(41)
    datum, solver = DatumSpec("control"), SolverOptions(tolerance=1e-11)
    sol = solve_bundle(net, initial, datum, solver)
    rel = reliability(sol)
    for k, a in [(2, 0), (5, 2)]:
        xyz = net.control_xyz.copy()
        xyz[k, a] -= rel.control.mdb[k, a]     # the residual is adjusted minus given: w rises
        moved = reliability(solve_bundle(replace(net, control_xyz=xyz), sol.state, datum, solver))
        assert moved.control.w[k, a] - rel.control.w[k, a] == pytest.approx(rel.delta0, rel=0.01)


def test_a_wrong_control_coordinate_is_named_not_rejected():
    """A control height wrong by 10 sigma: summary.json lists it above the boundary with
    the largest statistic (the similarity fit to the eight control points spreads some of
    it to others), control_residuals.csv carries its w, and the control stays in. On the
    clean control none is listed."""
    from kembla.adjust.results_files import build_results
    from kembla.adjust.run import run_adjustment
    net, initial = _controlled(42)
    clean = build_results(run_adjustment(net, initial=initial, datum=DatumSpec("control"),
                                         solver=SolverOptions(tolerance=1e-10)))
    assert clean.summary["reliability"]["control"]["above_boundary"] == []
    xyz = net.control_xyz.copy()
    xyz[3, 2] += 10 * np.sqrt(net.control_cov[3, 2, 2])
    result = run_adjustment(replace(net, control_xyz=xyz), initial=initial, datum=DatumSpec("control"),
                            solver=SolverOptions(tolerance=1e-10))
    sol, res = result.solution, build_results(result)
    c = res.summary["reliability"]["control"]
    worst = max(c["above_boundary"], key=lambda b: b["statistic"])
    assert worst["point"] == net.point_ids[3] and worst["statistic"] == pytest.approx(c["max_statistic"])
    assert c["n"] == 8 and len(sol.net.control_point) == 8
    header, *rows = res.tables["control_residuals.csv"].splitlines()
    cols = [h.strip() for h in header.split(",")]
    w_z = float(rows[3].split(",")[cols.index("w_Z")])
    assert abs(w_z) > res.summary["reliability"]["boundary"]


def _all_redundancy(rel):
    return (rel.redundancy.sum() + (rel.control.redundancy.sum() if rel.control is not None else 0.0)
            + sum(g.redundancy.sum() for g in rel.auxiliary))


def test_every_observation_kind_closes_the_redundancy():
    """Every kind at once (image points, control on X2 and on coupled points, scale bars,
    observed projection centres and attitudes, an interior prior): all the redundancy
    numbers together sum to the redundancy. Also in a free network with scale bars,
    where the cofactors carry an index of their own."""
    net, truth, initial, _ = kitchen_sink(np.random.default_rng(12), n_points=30)
    sol = solve_bundle(net, initial, DatumSpec("control"), SolverOptions(tolerance=1e-10))
    rel = reliability(sol)
    assert {g.name for g in rel.auxiliary} == {"position", "attitude", "distance", "interior"}
    assert _all_redundancy(rel) == pytest.approx(sol.redundancy, abs=1e-6)
    for g in rel.auxiliary:
        assert ((g.redundancy > 0) & (g.redundancy < 1)).all()
    rng = np.random.default_rng(3)
    sim = convergent_network(rng, n_points=40)
    d = np.array([[0, 1], [2, 3]])
    val = np.linalg.norm(sim.truth.xyz[d[:, 0]] - sim.truth.xyz[d[:, 1]], axis=1) + rng.normal(0, 1e-4, 2)
    free = replace(sim.net, distance_points=d, distance_value=val, distance_sigma=np.full(2, 1e-4))
    sol = solve_bundle(free, sim.initial, DatumSpec("free"), SolverOptions(tolerance=1e-10))
    rel = reliability(sol)
    assert _all_redundancy(rel) == pytest.approx(sol.redundancy, abs=1e-6)


def test_scale_bar_mdb_moves_its_w_test_by_delta0_and_a_wrong_centre_is_named():
    from kembla.adjust.results_files import build_results
    from kembla.adjust.run import run_adjustment
    net, truth, initial, _ = kitchen_sink(np.random.default_rng(12), n_points=30)
    datum, solver = DatumSpec("control"), SolverOptions(tolerance=1e-11)
    sol = solve_bundle(net, initial, datum, solver)
    rel = reliability(sol)
    dist = next(g for g in rel.auxiliary if g.name == "distance")
    value = net.distance_value.copy()
    value[0] -= dist.mdb[0, 0]          # residual = adjusted − observed: w rises
    moved = reliability(solve_bundle(replace(net, distance_value=value), sol.state, datum, solver))
    w2 = next(g for g in moved.auxiliary if g.name == "distance").w[0, 0]
    assert w2 - dist.w[0, 0] == pytest.approx(rel.delta0, rel=0.02)
    pos = net.position_xyz.copy()
    pos[1, 2] += 10 * np.sqrt(net.position_cov[1, 2, 2])
    res = build_results(run_adjustment(replace(net, position_xyz=pos), initial=sol.state, datum=datum, solver=solver))
    bad = res.summary["reliability"]["auxiliary"]["position"]["above_boundary"]
    assert [b["id"] for b in bad] == [net.image_ids[net.position_image[1]]]
    assert "auxiliary_reliability.csv" in res.tables
