"""Gross errors: blunders injected where the truth is known, found by data
snooping with automatic rejection (adjust.snooping); the rate of detection against the
blunder's size in minimal detectable biases, the false rejections on clean data, and
the solution after rejection against the clean one."""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust.bundle import SolverOptions, solve_bundle
from kembla.adjust.covariance import Cofactors
from kembla.adjust.datum import DatumSpec, helmert_fit
from kembla.adjust.reliability import reliability
from kembla.adjust.simulate import convergent_network, project_state
from kembla.adjust.snooping import snoop

sys.path.insert(0, str(Path(__file__).resolve().parent))
from networks import write_project_files  # noqa: E402

FREE = DatumSpec("free")
SOLVER = SolverOptions(tolerance=1e-8)


def _network(k, n_points=50):
    sim = convergent_network(np.random.default_rng([31, k]), n_points=n_points)
    sol = solve_bundle(sim.net, sim.initial, FREE, SOLVER)
    return sim, sol


def _key(net, i):
    return net.image_ids[net.obs_image[i]], net.point_ids[net.obs_point[i]]


def _agree_with_clean(clean, sol):
    """Common points of two free solutions, aligned: differences within 3 sigma of the
    clean solution's (point by point, per coordinate)."""
    where = {p: i for i, p in enumerate(sol.net.point_ids)}
    common = [i for i, p in enumerate(clean.net.point_ids) if p in where]
    a = clean.state.xyz[common]
    b = sol.state.xyz[[where[clean.net.point_ids[i]] for i in common]]
    s, R, t = helmert_fit(b, a)
    d = s * b @ R.T + t - a
    sig = np.sqrt(np.einsum("kii->ki", Cofactors(clean).point_blocks()[common])) * clean.sigma0
    return np.abs(d / sig).max()


def test_detection_rate_against_the_blunder_size():
    """One blunder of k MDBs in one coordinate of a random observation, 20 networks per
    k: found and removed in at least 95 % of injections from k = 2 on."""
    rates = {}
    for k in (1, 2, 3, 5, 10):
        hit = 0
        for trial in range(20):
            sim, clean = _network(trial)
            rel = reliability(clean)
            rng = np.random.default_rng([32, k, trial])
            i, a = int(rng.integers(len(sim.net.obs_point))), int(rng.integers(2))
            uv = sim.net.obs_uv.copy()
            pitch = sim.net.pixel_pitch()[sim.net.obs_image[i]]
            uv[i, a] += rng.choice([-1, 1]) * k * rel.mdb_mm[i, a] / pitch[a]
            res = snoop(replace(sim.net, obs_uv=uv), clean.state, FREE, SOLVER)
            found = _key(sim.net, i) in {(r.image, r.point) for r in res.rejected}
            hit += found
            if found and k >= 2:
                assert _agree_with_clean(clean, res.solution) < 3.0
        rates[k] = hit / 20
    print("detection rate against k (MDBs):", rates)
    assert all(rates[k] >= 0.95 for k in (2, 3, 5, 10)), rates
    assert rates[1] >= 0.5  # the MDB is the bias found with 80 % power


def test_false_rejections_on_clean_data_stay_within_twice_alpha():
    alpha = 0.01
    rejected = tests = 0
    for trial in range(12):
        sim, clean = _network(100 + trial)
        res = snoop(sim.net, clean.state, FREE, SOLVER, alpha0=alpha)
        rejected += len(res.rejected)
        tests += 2 * len(sim.net.obs_point)
    print(f"false rejections: {rejected} of {tests} coordinate tests ({rejected / tests:.4f}, alpha {alpha})")
    assert rejected / tests <= 2 * alpha


def test_swapped_point_ids_in_one_image_are_both_rejected():
    sim, clean = _network(7)
    net = sim.net
    j = 0
    obs = np.flatnonzero(net.obs_image == j)
    a, b = obs[0], obs[len(obs) // 2]
    pts = net.obs_point.copy()
    pts[a], pts[b] = pts[b], pts[a]
    res = snoop(replace(net, obs_point=pts), clean.state, FREE, SOLVER)
    got = {(r.image, r.point) for r in res.rejected}
    assert (net.image_ids[j], net.point_ids[pts[a]]) in got and (net.image_ids[j], net.point_ids[pts[b]]) in got
    assert len(got) <= 4
    assert _agree_with_clean(clean, res.solution) < 3.0


def test_a_spurious_detection_matched_to_a_target_is_rejected():
    """The blob matched to a target is a reflection a few pixels away from it."""
    found = 0
    for trial in range(10):
        sim, clean = _network(200 + trial)
        rng = np.random.default_rng([33, trial])
        i = int(rng.integers(len(sim.net.obs_point)))
        uv = sim.net.obs_uv.copy()
        ang = rng.uniform(0, 2 * np.pi)
        uv[i] += rng.uniform(2.0, 6.0) * np.array([np.cos(ang), np.sin(ang)])
        res = snoop(replace(sim.net, obs_uv=uv), clean.state, FREE, SOLVER)
        found += _key(sim.net, i) in {(r.image, r.point) for r in res.rejected}
    assert found == 10


def test_an_image_with_a_wrong_interior_parameter_is_exposed():
    """One image taken with another lens (K1 changed by 3e-4: about 2.5 px at the
    corner): its observations are the ones rejected, and the others are left alone."""
    sim, clean = _network(300, n_points=60)
    net, truth = sim.net, sim.truth
    j = 2
    st = truth.copy()
    st.io = truth.io.copy()
    st.io[0, 3] += 3e-4
    uv_other, _ = project_state(net, st, [net.cameras[0].camera])
    uv_true, _ = project_state(net, truth, [net.cameras[0].camera])
    sel = net.obs_image == j
    uv = net.obs_uv.copy()
    uv[sel] += uv_other[sel] - uv_true[sel]
    res = snoop(replace(net, obs_uv=uv), clean.state, FREE, SOLVER)
    images = [r.image for r in res.rejected]
    assert len(images) >= 3
    assert np.mean([i == net.image_ids[j] for i in images]) >= 0.8


def test_rejected_observations_are_written_with_their_test_values(tmp_path):
    """kembla adjust with [reliability] reject = true: summary.json lists the rejected
    observations (image, point, w, mdb_px), residuals.csv has the redundancy number, the
    w-test and the MDB of every observation kept, rejected.csv the rest."""
    import json
    from kembla.experiments.cli import main
    sim, clean = _network(400)
    net = sim.net
    uv = net.obs_uv.copy()
    uv[10, 0] += 4.0
    free = ["c", "xp", "yp", "K1", "K2", "K3", "P1", "P2", "B1", "B2"]
    write_project_files(tmp_path, replace(net, obs_uv=uv), sim.initial.xyz, free, c=net.cameras[0].camera.c * 1.01,
                        extra='[reliability]\ntest = "baarda"\nreject = true\n')
    assert main(["adjust", str(tmp_path / "p.toml"), "--out", str(tmp_path / "out"), "--quiet", "--pictures"]) == 0
    assert (tmp_path / "out" / "residuals.png").stat().st_size > 10_000
    assert not (tmp_path / "out" / "variance_components.png").exists()
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [(r["image"], r["point"]) for r in s["rejected"]][:1] == [_key(net, 10)]
    r0 = s["rejected"][0]
    assert r0["w"] > s["reliability"]["boundary"] and r0["mdb_px"] > 0
    head = (tmp_path / "out" / "residuals.csv").read_text().splitlines()[0]
    for col in ("redundancy_x", "w_x", "mdb_x_px"):
        assert col in head
    assert (tmp_path / "out" / "rejected.csv").exists()
    assert s["reliability"]["image_redundancy"] == pytest.approx(s["redundancy"], abs=1e-6)


def test_robust_first_pass_on_badly_contaminated_data():
    """8 % of the observations displaced by 3-15 px: with the Huber pass first, snooping
    finds at least 95 % of them and rejects few clean ones."""
    sim, clean = _network(500, n_points=60)
    net = sim.net
    rng = np.random.default_rng(34)
    bad = rng.choice(len(net.obs_point), int(0.08 * len(net.obs_point)), replace=False)
    uv = net.obs_uv.copy()
    ang = rng.uniform(0, 2 * np.pi, len(bad))
    uv[bad] += rng.uniform(3, 15, len(bad))[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    res = snoop(replace(net, obs_uv=uv), sim.initial, FREE, SOLVER, robust=True, max_rejections=len(bad) + 20)
    got = {(r.image, r.point) for r in res.rejected}
    want = {_key(net, i) for i in bad}
    print(f"robust: {len(got & want)} of {len(want)} blunders found, {len(got - want)} clean rejected")
    assert len(got & want) >= 0.95 * len(want)
    assert len(got - want) <= 0.02 * len(net.obs_point)
    assert _agree_with_clean(clean, res.solution) < 3.0
