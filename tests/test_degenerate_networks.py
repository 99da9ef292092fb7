"""Degenerate and weak networks: resection from four or more points in any
configuration, start orientations for some of the images, a point that runs away
during the iterations, and observations whose redundancy is too small to be tested.

Every expectation is the truth of a simulated network, an independent computation
(the adjusted distance's own standard deviation) or a message naming the real cause."""

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust.bundle import SolverOptions, solve_bundle
from kembla.adjust.datum import DatumSpec
from kembla.adjust.errors import AdjustmentError
from kembla.adjust.network import Network, State
from kembla.adjust.reliability import TESTABLE_REDUNDANCY, reliability
from kembla.adjust.resection import resect
from kembla.adjust.rotation import rotation_from_vector
from kembla.adjust.simulate import convergent_network, look_at, simulate_observations, visible_pairs

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cases_degenerate import (network_with_a_narrow_point, start_orientations, three_control_points,  # noqa: E402
                              write_network_project)
from networks import random_view, write_project_files  # noqa: E402


# -- resection -------------------------------------------------------------------------



@pytest.mark.parametrize("n", [4, 5, 6])
@pytest.mark.parametrize("coplanar", [False, True])
def test_resection_from_four_five_and_six_points_gives_the_truth(n, coplanar):
    """Noiseless rays from n points (coplanar on a tilted plane, or not): the resected
    R and X0 equal the truth to 1e-8, for twenty random orientations each."""
    rng = np.random.default_rng([41, n, coplanar])
    for _ in range(20):
        xyz = rng.uniform(-1, 1, (n, 3))
        if coplanar:  # on a random plane through the centre
            normal = rng.normal(size=3)
            normal /= np.linalg.norm(normal)
            xyz -= np.outer(xyz @ normal, normal)
        R_true, X0_true, xn = random_view(rng, xyz)
        R, X0 = resect(xyz, xn)
        assert np.abs(R - R_true).max() < 1e-8
        assert np.abs(X0 - X0_true).max() < 1e-8


def test_rotations_near_half_a_turn_are_resected():
    """A camera turned by nearly π about an axis (the rotation vector's singular end)."""
    rng = np.random.default_rng(3)
    xyz = rng.uniform(-1, 1, (5, 3))
    for axis in np.eye(3):
        R_true = rotation_from_vector(axis * (np.pi - 1e-3))
        X0 = R_true.T @ np.array([0.0, 0.0, 4.0])
        Xc = (xyz - X0) @ R_true.T
        R, X0r = resect(xyz, -Xc[:, :2] / Xc[:, 2:3])
        assert np.abs(R - R_true).max() < 1e-8 and np.abs(X0r - X0).max() < 1e-8


def test_noisy_rays_resect_near_the_truth():
    """With 1e-4 (normalised) noise on 30 rays, the resection is within its noise."""
    rng = np.random.default_rng(8)
    xyz = rng.uniform(-1, 1, (30, 3))
    R_true, X0_true, xn = random_view(rng, xyz)
    R, X0 = resect(xyz, xn + rng.normal(0, 1e-4, xn.shape))
    assert np.abs(X0 - X0_true).max() < 5e-3
    assert np.abs(R - R_true).max() < 5e-3


def test_resection_names_too_few_and_collinear_points():
    rng = np.random.default_rng(2)
    xyz = rng.uniform(-1, 1, (3, 3))
    _, _, xn = random_view(rng, xyz)
    with pytest.raises(AdjustmentError, match="^only 3 known points"):
        resect(xyz, xn)
    line = np.outer(np.linspace(-1, 1, 5), [1.0, 0.5, 0.2]) + rng.normal(0, 1e-6, (5, 3))
    _, _, xn = random_view(rng, line)
    with pytest.raises(AdjustmentError, match="^the 5 known points are nearly collinear"):
        resect(line, xn)


def network_with_a_weak_image(rng, n_known: int = 5):
    """Eight convergent images of 40 points, and a ninth image that observes only
    ``n_known`` of them (not coplanar). Returns (net, truth)."""
    sim = convergent_network(rng, n_images=8, n_points=40, sigma_px=0.1)
    net, truth = sim.net, sim.truth
    cam = net.cameras[0].camera
    X9 = np.array([0.3, -2.8, 1.2])
    R9 = look_at(X9, np.zeros(3), kappa=0.7)
    seen9 = visible_pairs(cam, R9[None], X9[None], truth.xyz, margin_px=10)[1]
    spread = seen9[np.argsort(np.linalg.norm(truth.xyz[seen9], axis=1))[::-1]][:n_known]
    img = np.concatenate([net.obs_image, np.full(n_known, 8)])
    pt = np.concatenate([net.obs_point, spread])
    R, X0 = np.concatenate([truth.R, R9[None]]), np.concatenate([truth.X0, X9[None]])
    template = Network(net.cameras, [str(j + 1) for j in range(9)], np.zeros(9, int), net.point_ids, img, pt,
                       np.zeros((len(img), 2)), np.full(len(img), 0.1))
    tr = State.from_network(template, R, X0, truth.xyz)
    tr.io = truth.io.copy()
    noisy, _ = simulate_observations(template, tr, [cam], 0.1, rng)
    sv = np.linalg.svd(truth.xyz[spread] - truth.xyz[spread].mean(axis=0), compute_uv=False)
    assert sv[2] > 0.1 * sv[0]  # not coplanar: the case the DLT (six points) could not do
    return noisy, tr


def test_an_image_with_five_known_points_is_oriented_and_adjusted():
    """kembla.adjust.run: approximate values from the approximate coordinates of all
    points, where the ninth image sees only five of them (not coplanar), then a free
    adjustment: the ninth image's orientation is within its precision of the truth."""
    from kembla.adjust.run import approximate_values, run_adjustment
    rng = np.random.default_rng(19)
    net, truth = network_with_a_weak_image(rng)
    approx = truth.xyz + rng.normal(0, 2e-3, truth.xyz.shape)
    initial = approximate_values(net, approx)
    assert np.abs(initial.X0[8] - truth.X0[8]).max() < 0.05
    result = run_adjustment(net, initial=initial, datum=DatumSpec("free"), solver=SolverOptions(tolerance=1e-8))
    sol = result.solution
    assert sol.converged and 0.7 < sol.sigma0 < 1.3
    # the free network's frame sits on the approximations: compare after a similarity fit
    from kembla.adjust.datum import helmert_fit
    s, R, t = helmert_fit(sol.state.xyz, truth.xyz, scale=True)
    X9 = s * R @ sol.state.X0[8] + t
    assert np.linalg.norm(X9 - truth.X0[8]) < 0.02


def test_kembla_adjust_orients_an_image_that_sees_five_known_points(tmp_path, capsys):
    """The command line, from a project file: the image with five points is adjusted
    (it was refused: 'fewer than four known or intersected points')."""
    from kembla.experiments.cli import main
    rng = np.random.default_rng(23)
    net, truth = network_with_a_weak_image(rng)
    p = write_project_files(tmp_path / "p", net, truth.xyz + rng.normal(0, 2e-3, truth.xyz.shape), free=("c",))
    assert main(["adjust", str(p), "--out", str(tmp_path / "out")]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["n_images"] == 9 and summary["converged"]


# -- start orientations for some images -------------------------------------------------

def test_start_orientations_of_half_the_images_are_used_and_the_rest_resected(tmp_path):
    """Three control points cannot resect any image. With start orientations of four of
    the eight images ([exterior]), those four start from the file's values exactly, the
    points are intersected from them and the other four are resected; the adjustment
    ends at the truth. (The file was ignored unless it listed every image.) Without
    the file the message says why no image could be oriented."""
    from kembla.adjust.project_file import initial_state, load_project
    from kembla.adjust.run import adjust_project
    sim, control = three_control_points()
    given, R_given, X0_given = start_orientations(sim.truth, [0, 2, 4, 6], np.random.default_rng(7))
    path = write_network_project(tmp_path / "p", sim.net, control=control, exterior=(given, R_given, X0_given))
    project = load_project(path)
    start = initial_state(project)
    assert np.abs(start.R[given] - R_given).max() < 1e-12
    assert np.abs(start.X0[given] - X0_given).max() < 1e-12
    others = [1, 3, 5, 7]
    assert np.abs(start.X0[others] - sim.truth.X0[others]).max() < 0.1
    sol = adjust_project(project).solution
    assert sol.converged
    assert np.abs(sol.state.X0 - sim.truth.X0).max() < 5e-3
    # the same project without the start orientations
    path.write_text(path.read_text().replace('[exterior]\nfile = "exterior.csv"\n', ""))
    with pytest.raises(AdjustmentError, match=r"^cannot find approximate orientations by resection \(images 1, 2, "
                                              r"3, 4, 5 and 3 more: only 3 known or intersected points, a resection "
                                              r"needs four\)"):
        initial_state(load_project(path))


def test_a_start_orientation_for_every_image_is_used_as_it_is(tmp_path):
    """All eight images given: no resection, every orientation the file's."""
    from kembla.adjust.project_file import initial_state, load_project
    sim, control = three_control_points()
    given, R, X0 = start_orientations(sim.truth, list(range(8)), np.random.default_rng(8))
    start = initial_state(load_project(write_network_project(tmp_path / "p", sim.net, control=control,
                                                             exterior=(given, R, X0))))
    assert np.abs(start.R - R).max() < 1e-12 and np.abs(start.X0 - X0).max() < 1e-12


# -- a point that runs away -------------------------------------------------------------

@pytest.mark.parametrize("blunder_px, where", [(20.0, r"to behind image 1 that observes it"),
                                               (-20.0, r"to [0-9.e+]+ from the network's centre")])
def test_a_point_that_runs_away_is_named(blunder_px, where):
    """A blunder on a point seen along nearly parallel rays sends it behind the camera
    (the rays diverge) or far beyond the network: the message names that point and its
    images, not another unknown ('the normal equations of point(s) 61 are singular',
    'X0 of image 9 has no observations')."""
    net, _, initial = network_with_a_narrow_point(np.random.default_rng(5), blunder_px)
    with pytest.raises(AdjustmentError, match=rf"^point 61 ran away during iteration \d+ \(moved [0-9.e+]+ object "
                                              rf"units in one step, {where}; the network's radius is 3\): its "
                                              rf"rays are nearly parallel or it is misidentified in images 1, 9$"):
        solve_bundle(net, initial)


def test_the_same_narrow_point_without_a_blunder_converges():
    """No false alarm: the weak point alone, without the blunder, is adjusted."""
    net, _, initial = network_with_a_narrow_point(np.random.default_rng(5), 0.0)
    sol = solve_bundle(net, initial)
    assert sol.converged


# -- observations without redundancy ----------------------------------------------------

def free_network_with_scale_bars(pairs):
    rng = np.random.default_rng(44)
    sim = convergent_network(rng, n_points=30)
    net, truth = sim.net, sim.truth
    d = np.asarray(pairs)
    length = np.linalg.norm(truth.xyz[d[:, 0]] - truth.xyz[d[:, 1]], axis=1)
    sigma = np.full(len(d), 1e-4)
    net = replace(net, distance_points=d, distance_value=length + rng.normal(0, 1e-4, len(d)), distance_sigma=sigma)
    return net, sim.initial


def test_the_only_scale_bar_of_a_free_network_is_not_testable(tmp_path):
    """It defines the scale: redundancy number ~0, so no w, no MDB (they were a w and an
    MDB of 2.5e5 mm), in the arrays, in summary.json and in auxiliary_reliability.csv."""
    from kembla.adjust.results_files import build_results
    from kembla.adjust.run import run_adjustment
    net, initial = free_network_with_scale_bars([[0, 1]])
    result = run_adjustment(net, initial=initial, datum=DatumSpec("free"), solver=SolverOptions(tolerance=1e-9))
    bar = next(g for g in result.reliability.auxiliary if g.name == "distance")
    assert abs(bar.redundancy[0, 0]) < TESTABLE_REDUNDANCY
    assert not bar.testable[0, 0] and np.isnan(bar.w[0, 0]) and np.isnan(bar.mdb[0, 0])
    res = build_results(result)
    aux = res.summary["reliability"]["auxiliary"]["distance"]
    assert aux["not_testable"] == ["1-2"] and aux["above_boundary"] == []
    row = res.tables["auxiliary_reliability.csv"].splitlines()[1].split(",")
    assert row[0] == "distance" and row[-1] == "false" and row[6] == "nan"


def test_two_scale_bars_are_testable_with_baarda_s_mdb():
    """Two bars: each has redundancy; its redundancy number is 1 − σ_adjusted²/σ² (from
    the adjusted distance's own standard deviation, a separate computation) and its MDB
    σ δ0 / sqrt(r) (Baarda 1968; Marshall 1989 §6.3)."""
    from kembla.adjust.results_files import build_results
    from kembla.adjust.run import ReliabilityOptions, run_adjustment
    net, initial = free_network_with_scale_bars([[0, 1], [2, 3]])
    result = run_adjustment(net, initial=initial, datum=DatumSpec("free"), solver=SolverOptions(tolerance=1e-9),
                            reliability=ReliabilityOptions(), covariance="a_priori")
    bar = next(g for g in result.reliability.auxiliary if g.name == "distance")
    assert bar.testable.all() and np.isfinite(bar.mdb).all()
    d = result.precision.distances
    r = 1 - (d.sigma_adjusted[:2] / net.distance_sigma) ** 2
    assert bar.redundancy[:, 0] == pytest.approx(r, rel=1e-6)
    mdb = net.distance_sigma * result.reliability.delta0 / np.sqrt(r)
    assert bar.mdb[:, 0] == pytest.approx(mdb, rel=1e-6)
    assert build_results(result).summary["reliability"]["auxiliary"]["distance"]["not_testable"] == []


def test_image_coordinates_along_the_only_epipolar_line_are_not_testable():
    """A point seen by two images whose epipolar line through it is the image x axis
    (cameras level, the point on their horizon): its x coordinates are fitted exactly by
    the point, r_x = 0, not testable; its y coordinates share the rest (at most 1: four
    observations, three unknowns, the cameras take a little) and are tested."""
    rng = np.random.default_rng(9)
    sim = convergent_network(rng, n_images=8, n_points=40, tilt_deg=0.0, kappas=(0.0,), free=())
    net, truth = sim.net, sim.truth
    cam = net.cameras[0].camera
    xyz = np.concatenate([truth.xyz, [[0.2, 0.3, 0.0]]])
    img, pt = visible_pairs(cam, truth.R, truth.X0, xyz, margin_px=10)
    keep = (pt < 40) | np.isin(img, [0, 1])
    template = Network(net.cameras, net.image_ids, np.zeros(8, int), [str(i + 1) for i in range(41)],
                       img[keep], pt[keep], np.zeros((keep.sum(), 2)), np.full(keep.sum(), 0.1))
    tr = State.from_network(template, truth.R, truth.X0, xyz)
    tr.io = truth.io.copy()
    noisy, _ = simulate_observations(template, tr, [cam], 0.1, rng)
    start = tr.copy()
    start.xyz = xyz + rng.normal(0, 1e-3, xyz.shape)
    rel = reliability(solve_bundle(noisy, start, DatumSpec("free"), SolverOptions(tolerance=1e-9)))
    mine = noisy.obs_point == 40
    assert mine.sum() == 2
    assert (np.abs(rel.redundancy[mine, 0]) < TESTABLE_REDUNDANCY).all()
    assert not rel.testable[mine, 0].any() and np.isnan(rel.mdb_mm[mine, 0]).all()
    assert rel.testable[mine, 1].all() and np.isfinite(rel.mdb_mm[mine, 1]).all()
    assert 0.5 < rel.redundancy[mine, 1].sum() <= 1.0 + 1e-9   # four observations, three unknowns
    i, value = rel.worst()
    assert np.isfinite(value) and rel.testable[i].any()
