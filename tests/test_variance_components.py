"""Variance components (real data): simulated networks whose image noise varies
by point and by image with known factors. The estimate must recover the true factors,
and data snooping with the estimated factors must keep its false-alarm rate at α where
the uniform a priori model rejects many good observations, and still find the blunders."""

from dataclasses import replace

import numpy as np
import pytest

from kembla.adjust.bundle import SolverOptions
from kembla.adjust.datum import DatumSpec
from kembla.adjust.simulate import convergent_network, default_camera, simulate_observations
from kembla.adjust.snooping import snoop
from kembla.adjust.variance_components import estimate_components, snoop_with_components

SIGMA = 0.1
SOLVER = SolverOptions(tolerance=1e-9)


def heterogeneous(seed, n_images=12, n_points=120):
    """A convergent network whose true noise is SIGMA·sqrt(s_point·t_image) with s
    log-uniform in [0.25, 9] and t in [0.5, 2], while the a priori sigma says SIGMA for
    every observation. Returns (net, initial, s, t)."""
    rng = np.random.default_rng([31, seed])
    sim = convergent_network(rng, n_images=n_images, n_points=n_points, sigma_px=SIGMA)
    s = np.exp(rng.uniform(np.log(0.25), np.log(9.0), sim.net.n_points))
    t = np.exp(rng.uniform(np.log(0.5), np.log(2.0), sim.net.n_images))
    t /= np.exp(np.log(t).mean())
    true = SIGMA * np.sqrt(s[sim.net.obs_point] * t[sim.net.obs_image])
    net, _ = simulate_observations(sim.net, sim.truth, [default_camera()], true, rng)
    return replace(net, obs_cov_px=np.full(len(true), SIGMA)), sim.initial, s, t


def test_estimated_factors_are_the_true_ones():
    net, initial, s, t = heterogeneous(0)
    comp, sol = estimate_components(net, initial, DatumSpec("free"), SOLVER, ("point", "image"))
    assert comp.converged and comp.estimated["point"].all() and comp.estimated["image"].all()
    assert sol.sigma0 == pytest.approx(1.0, abs=0.02)
    # each point factor comes from about 20 coordinates: ~30 % scatter in the variance
    err_point = np.log(comp.factors["point"] / s)
    assert abs(np.median(err_point)) < 0.1 and np.std(err_point) < 0.45
    assert np.corrcoef(np.log(comp.factors["point"]), np.log(s))[0, 1] > 0.9
    # an image factor from about 200: ~10 %
    assert np.abs(np.log(comp.factors["image"] / t)).max() < 0.3


def test_one_grouping_recovers_image_factors():
    rng = np.random.default_rng(5)
    sim = convergent_network(rng, n_images=10, n_points=80, sigma_px=SIGMA)
    t = np.linspace(0.5, 3.0, 10)
    net, _ = simulate_observations(sim.net, sim.truth, [default_camera()],
                                   SIGMA * np.sqrt(t[sim.net.obs_image]), rng)
    net = replace(net, obs_cov_px=np.full(len(net.obs_point), SIGMA))
    comp, _ = estimate_components(net, sim.initial, DatumSpec("free"), SOLVER, ("image",))
    assert np.abs(np.log(comp.factors["image"] / t)).max() < 0.3


def test_snooping_with_components_keeps_the_false_alarm_rate_and_finds_blunders():
    alpha, tests, false_uniform, false_vce = 0.001, 0, 0, 0
    found, injected = 0, 0
    for seed in range(3):
        net, initial, s, t = heterogeneous(seed)
        # blunders of 8 true sigmas in one coordinate, on 6 observations
        rng = np.random.default_rng([32, seed])
        idx = rng.choice(len(net.obs_point), 6, replace=False)
        true = SIGMA * np.sqrt(s[net.obs_point[idx]] * t[net.obs_image[idx]])
        uv = net.obs_uv.copy()
        uv[idx, 0] += 8.0 * true * rng.choice([-1, 1], 6)
        bad = replace(net, obs_uv=uv)
        key = {(net.image_ids[net.obs_image[i]], net.point_ids[net.obs_point[i]]) for i in idx}
        tests += 2 * len(net.obs_point)
        res, comp = snoop_with_components(bad, initial, DatumSpec("free"), SOLVER, ("point", "image"), alpha,
                                          test="baarda")
        got = {(r.image, r.point) for r in res.rejected if r.reason == "test"}
        found += len(got & key)
        injected += len(key)
        false_vce += len(got - key)
        uniform = snoop(bad, initial, DatumSpec("free"), SOLVER, alpha, 0.8, "pope", max_rejections=60)
        false_uniform += len({(r.image, r.point) for r in uniform.rejected} - key)
    assert found >= 0.95 * injected
    assert false_vce <= 2 * alpha * tests
    # the uniform a priori model, even with σ0 estimated, rejects good observations of
    # the noisy points (the reason for the components)
    assert false_uniform > 5 * alpha * tests


def test_kembla_adjust_writes_the_components(tmp_path):
    """kembla adjust with [variance_components]: summary.json has every group's sigma
    factor, variance_components.csv one row per group, residuals.csv the sigma factor of
    every observation (its point's times its image's), and the covariance is scaled by
    the estimated model (sigma0 near 1)."""
    import json
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from networks import write_project_files

    from kembla.experiments.cli import main

    def read_table(path):
        import csv
        rows = list(csv.DictReader(path.open(), skipinitialspace=True))
        return {k: [r[k] for r in rows] for k in rows[0]}
    net, initial, s, t = heterogeneous(7, n_images=8, n_points=60)
    free = ["c", "xp", "yp", "K1", "K2", "K3", "P1", "P2", "B1", "B2"]
    toml = write_project_files(tmp_path, net, initial.xyz, free, c=net.cameras[0].camera.c * 1.01,
                               extra='[variance_components]\nby = ["point", "image"]\n')
    assert main(["adjust", str(toml), "--out", str(tmp_path / "out"), "--quiet", "--pictures"]) == 0
    out = tmp_path / "out"
    for name in ("residuals.png", "variance_components.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    vc = summary["variance_components"]
    assert vc["by"] == ["point", "image"] and vc["converged"]
    assert summary["sigma0"] == pytest.approx(1.0, abs=0.03)
    assert abs(vc["against_a_priori_weights"]["largest_interior"]["shift_sigma"]) < 3
    point = vc["groups"]["point"]["sigma_factor"]
    image = vc["groups"]["image"]["sigma_factor"]
    assert len(point) == net.n_points and len(image) == net.n_images
    table = read_table(out / "variance_components.csv")
    assert len(table["grouping"]) == net.n_points + net.n_images
    res = read_table(out / "residuals.csv")
    f = np.array([point[p] * image[i] for i, p in zip(res["image"], res["point"])])
    assert np.allclose(np.asarray(res["sigma_factor"], float), f, rtol=1e-6)
    # the estimated factors follow the true ones
    est = np.array([point[p] for p in net.point_ids]) ** 2
    assert np.corrcoef(np.log(est), np.log(s))[0, 1] > 0.8


def test_groups_short_of_redundancy_keep_factor_one_and_the_camera_grouping():
    """A point factor needs min_redundancy: with a bar above every point's redundancy the
    points keep 1 and the image factors take it all; one camera is one group, whose
    factor is the ratio of true to a priori variance (4 here)."""
    net, initial, s, t = heterogeneous(3, n_images=8, n_points=60)
    comp, _ = estimate_components(net, initial, DatumSpec("free"), SOLVER, ("point", "image"), min_redundancy=50)
    assert not comp.estimated["point"].any() and np.all(comp.factors["point"] == 1.0)
    assert comp.estimated["image"].all()
    rng = np.random.default_rng(9)
    sim = convergent_network(rng, n_images=8, n_points=60, sigma_px=SIGMA)
    noisy, _ = simulate_observations(sim.net, sim.truth, [default_camera()], 2 * SIGMA, rng)
    noisy = replace(noisy, obs_cov_px=np.full(len(noisy.obs_point), SIGMA))
    comp, sol = estimate_components(noisy, sim.initial, DatumSpec("free"), SOLVER, ("camera",))
    assert comp.labels["camera"] == [noisy.block_label(0)]
    assert comp.factors["camera"][0] == pytest.approx(4.0, rel=0.1)
    assert sol.sigma0 == pytest.approx(1.0, abs=0.01)


def test_the_weights_do_not_move_a_correct_model():
    """With the functional model right, the estimated weights change the interior
    orientation and the points by less than their sigmas would allow (the difference of
    two unbiased estimates); on the real DBAT data they move it by 9 (test_blunders_dbat)."""
    from kembla.adjust.variance_components import weight_sensitivity
    for seed in (0, 3):
        net, initial, s, t = heterogeneous(seed)
        comp, sol = estimate_components(net, initial, DatumSpec("free"), SOLVER, ("point", "image"))
        ws = weight_sensitivity(sol, comp, SOLVER)
        assert abs(ws["largest_interior"]["shift_sigma"]) < 3
        assert ws["point_shift_sigma_max"] < 3
        assert ws["sigma0_a_priori_weights"] > 1.3   # the a priori weights fit much worse
