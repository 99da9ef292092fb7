"""Fast data snooping: several rejections per readjustment (``per_round="per_point"``)
against the one-at-a-time snooping (``per_round="one"``) on simulated networks with
injected blunders, where the truth is known: the same observations rejected, every
injected blunder among them, and the rejected list exactly what is missing from the
final network; the test of an excluded observation put back against the readjustment
with it; the choice of a round's rejections against a plain loop."""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust.bundle import SolverOptions, solve_bundle
from kembla.adjust.datum import DatumSpec
from kembla.adjust.reliability import readmission_tests, reliability
from kembla.adjust.simulate import convergent_network
from kembla.adjust.snooping import batch_to_reject, snoop, without_observations_and_datum

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_snooping_network import _with_twin_and_lone_point  # noqa: E402

FREE = DatumSpec("free")
SOLVER = SolverOptions(tolerance=1e-8)


def _keys(net, idx=None) -> list:
    idx = np.arange(len(net.obs_point)) if idx is None else idx
    return [(net.image_ids[net.obs_image[i]], net.point_ids[net.obs_point[i]]) for i in idx]


def _with_blunders(net, rng, n, lo_px, hi_px, same_point=0, same_image=0):
    """``n`` observations displaced by ``lo_px``-``hi_px`` in random directions; the
    first ``same_point`` of them in one point, the next ``same_image`` in one image (the
    rays whose tests are correlated most)."""
    point = net.obs_point[0]
    in_point = rng.choice(np.flatnonzero(net.obs_point == point), same_point, replace=False)
    others = np.flatnonzero(net.obs_point != point)
    image = net.obs_image[others[0]]
    in_image = rng.choice(others[net.obs_image[others] == image], same_image, replace=False)
    rest = np.setdiff1d(np.arange(len(net.obs_point)), np.r_[in_point, in_image])
    bad = np.r_[in_point, in_image, rng.choice(rest, n - same_point - same_image, replace=False)].astype(int)
    ang = rng.uniform(0, 2 * np.pi, n)
    uv = net.obs_uv.copy()
    uv[bad] += rng.uniform(lo_px, hi_px, n)[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return replace(net, obs_uv=uv), bad


def _assert_rejected_is_what_is_missing(net, res):
    rejected = _keys(net, None)
    final = set(_keys(res.solution.net))
    assert sorted((r.image, r.point) for r in res.rejected) == sorted(set(rejected) - final)
    assert len(res.rejected) == len(net.obs_point) - len(res.solution.net.obs_point)


CASES = [  # seed, images, points, blunders (of them in one point, in one image), px, test
    (1, 8, 50, 12, 3, 3, (1.0, 5.0), "baarda"),
    (2, 12, 60, 25, 4, 4, (2.0, 20.0), "baarda"),
    (3, 12, 60, 25, 4, 4, (2.0, 20.0), "pope"),
    (4, 20, 80, 60, 5, 5, (5.0, 50.0), "baarda"),
    (5, 8, 40, 10, 2, 2, (0.8, 3.0), "pope"),
]


@pytest.mark.parametrize("case", CASES, ids=[f"seed{c[0]}-{c[1]}img-{c[3]}bl-{c[7]}" for c in CASES])
def test_per_point_rejects_the_same_observations_as_one_at_a_time(case):
    seed, n_img, n_pts, n_bad, in_point, in_image, px, test = case
    rng = np.random.default_rng([41, seed])
    sim = convergent_network(rng, n_images=n_img, n_points=n_pts)
    start = solve_bundle(sim.net, sim.initial, FREE, SOLVER).state   # as tests/test_blunders.py
    net, bad = _with_blunders(sim.net, rng, n_bad, *px, in_point, in_image)
    fast = snoop(net, start, FREE, SOLVER, test=test, max_rejections=3 * n_bad)
    slow = snoop(net, start, FREE, SOLVER, test=test, max_rejections=3 * n_bad, per_round="one")
    got_fast = sorted((r.image, r.point, r.reason) for r in fast.rejected)
    got_slow = sorted((r.image, r.point, r.reason) for r in slow.rejected)
    assert got_fast == got_slow
    assert set(_keys(net, bad)) <= {(r.image, r.point) for r in fast.rejected}   # every blunder found
    assert fast.stopped == slow.stopped == "no observation above the boundary"
    for res in (fast, slow):
        _assert_rejected_is_what_is_missing(net, res)
    # the same observations give the same adjustment
    assert fast.solution.cost == pytest.approx(slow.solution.cost, rel=1e-6)
    assert slow.adjustments == len(slow.rejected)
    assert fast.adjustments < slow.adjustments


def test_the_lone_point_is_dropped_and_the_failed_rejection_kept_as_one_at_a_time():
    """The network of tests/test_snooping_network.py: a rejection leaves a point on two
    nearly parallel rays (dropped, and the snooping goes on), or with a threshold of 0°
    makes the adjustment refuse (the snooping stops, the observation stays)."""
    net, _, initial, _, _ = _with_twin_and_lone_point(np.random.default_rng(20261216))
    for deg in (None, 0.0):
        fast = snoop(net, initial, FREE, SOLVER, min_intersection_deg=deg)
        slow = snoop(net, initial, FREE, SOLVER, min_intersection_deg=deg, per_round="one")
        assert sorted((r.image, r.point, r.reason) for r in fast.rejected) == \
            sorted((r.image, r.point, r.reason) for r in slow.rejected)
        assert [p.as_dict() | {"iteration": 0} for p in fast.removed_points] == \
            [p.as_dict() | {"iteration": 0} for p in slow.removed_points]
        assert fast.stopped.split(":")[0] == slow.stopped.split(":")[0]
        _assert_rejected_is_what_is_missing(net, fast)
    assert fast.stopped.startswith("the adjustment failed after rejecting observation 3/lone (kept")


def test_the_limit_of_rejections_holds_with_several_per_round():
    rng = np.random.default_rng(42)
    sim = convergent_network(rng, n_images=12, n_points=60)
    net, _ = _with_blunders(sim.net, rng, 30, 2.0, 20.0)
    res = snoop(net, sim.initial, FREE, SOLVER, max_rejections=10)
    assert sum(r.reason == "test" for r in res.rejected) == 10
    assert res.stopped == "the limit of 10 rejections was reached"
    _assert_rejected_is_what_is_missing(net, res)
    with pytest.raises(ValueError, match="per_round"):
        snoop(net, sim.initial, FREE, SOLVER, per_round="all")


@pytest.mark.parametrize("test", ["baarda", "pope"])
def test_the_test_of_an_excluded_observation_is_its_test_when_readjusted_with_it(test):
    """``readmission_tests`` (the sequential update) against the w (τ) of each excluded
    observation in the adjustment that has it back."""
    rng = np.random.default_rng(43)
    sim = convergent_network(rng, n_points=40)
    out = np.array([3, 50, 100, 151])
    uv = sim.net.obs_uv.copy()
    uv[out] += [[1.0, 0.0], [0.0, 0.5], [0.2, -0.3], [0.05, 0.05]]
    net = replace(sim.net, obs_uv=uv)
    full = solve_bundle(net, sim.initial, FREE, SOLVER)
    drop = np.zeros(len(net.obs_point), bool)
    drop[out] = True
    without, st, datum, _ = without_observations_and_datum(net, full.state, FREE, drop)
    sol = solve_bundle(without, st, datum, SOLVER)
    excluded = replace(without, obs_image=net.obs_image[out], obs_point=net.obs_point[out], obs_uv=net.obs_uv[out],
                       obs_cov_px=net.obs_cov_px[out])
    stat, critical = readmission_tests(sol, excluded, estimated_sigma0=test == "pope")
    for k, i in enumerate(out):
        d = drop.copy()
        d[i] = False
        back_net, st2, datum2, kept = without_observations_and_datum(net, full.state, FREE, d)
        rel = reliability(solve_bundle(back_net, st2, datum2, SOLVER), estimated_sigma0=test == "pope")
        j = int(np.flatnonzero(kept == i)[0])
        assert stat[k] == pytest.approx(rel.statistic(test == "pope")[j], abs=5e-3)
        assert critical == pytest.approx(rel.tau_critical if test == "pope" else rel.w_critical, rel=1e-12)


def test_a_round_takes_the_largest_of_its_point_and_of_its_image():
    """``batch_to_reject`` against a plain loop over the candidates."""
    rng = np.random.default_rng(44)
    sim = convergent_network(rng, n_images=8, n_points=30)
    net = sim.net
    for trial in range(20):
        stat = np.abs(rng.standard_t(3, len(net.obs_point))) * 1.5
        got = batch_to_reject(net, stat, 3.29, "per_point")
        above = [i for i in range(len(stat)) if stat[i] > 3.29]
        want = [i for i in above
                if all(stat[i] > stat[j] or (stat[i] == stat[j] and i < j) for j in above if j != i
                       and (net.obs_point[j] == net.obs_point[i] or net.obs_image[j] == net.obs_image[i]))]
        assert sorted(got.tolist()) == sorted(want)
        assert got[0] == int(np.argmax(stat)) and np.all(np.diff(stat[got]) <= 0)
        assert len(set(net.obs_point[got])) == len(got) == len(set(net.obs_image[got]))
        assert batch_to_reject(net, stat, 3.29, "one").tolist() == [int(np.argmax(stat))]
    assert not len(batch_to_reject(net, np.zeros(len(net.obs_point)), 3.29, "per_point"))
