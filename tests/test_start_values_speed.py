"""Start values with the images of a pass resected together: every batched step
against the image-by-image computation it replaces (``adjust.resection.resect``,
``adjust.initial_values.refine_resection``, ``numpy.linalg.lstsq``,
``numpy.polynomial``), and against the truth of noiseless views. The timings are in
bench/bench_start_values.py."""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust import initial_values
from kembla.adjust.errors import AdjustmentError
from kembla.adjust.initial_values import (approximate_orientations, image_batches, padded_slots, refine_resection,
                                          refine_resections)
from kembla.adjust.resection import (grunert_distances, grunert_distances_many, lstsq_many, resect, resect_many)
from kembla.adjust.rotation import rotation_from_vector
from kembla.adjust.simulate import convergent_network

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cases_degenerate import start_orientations, three_control_points  # noqa: E402
from networks import random_view  # noqa: E402


def padded(sets):
    """(xyz, xn) pairs of different lengths as padded (N, K, 3), (N, K, 2), (N, K)."""
    K = max(len(x) for x, _ in sets)
    xyz, xn, mask = np.zeros((len(sets), K, 3)), np.zeros((len(sets), K, 2)), np.zeros((len(sets), K), bool)
    for i, (x, u) in enumerate(sets):
        xyz[i, :len(x)], xn[i, :len(x)], mask[i, :len(x)] = x, u, True
    return xyz, xn, mask


def views(rng, counts, coplanar, noise=0.0):
    out = []
    for n in counts:
        xyz = rng.uniform(-1, 1, (n, 3))
        if coplanar:
            normal = rng.normal(size=3)
            normal /= np.linalg.norm(normal)
            xyz -= np.outer(xyz @ normal, normal)
        R, X0, xn = random_view(rng, xyz)
        out.append((xyz, xn + rng.normal(0, noise, xn.shape) if noise else xn, R, X0))
    return out


@pytest.mark.parametrize("coplanar", [False, True])
def test_batched_resection_of_four_to_thirty_points_gives_the_truth_and_the_per_image_result(coplanar):
    """Noiseless rays, 4, 5, 6, 7, 12 and 30 points (coplanar or not) in one batch, ten
    random orientations each: R and X0 equal the truth to 1e-8 and ``resect`` of each
    image alone to 1e-8."""
    rng = np.random.default_rng([5, coplanar])
    cases = views(rng, [4, 5, 6, 7, 12, 30] * 10, coplanar)
    R, X0, why = resect_many(*padded([(x, u) for x, u, _, _ in cases]))
    assert why == [None] * len(cases)
    for i, (xyz, xn, R_true, X0_true) in enumerate(cases):
        assert np.abs(R[i] - R_true).max() < 1e-8 and np.abs(X0[i] - X0_true).max() < 1e-8
        R1, X01 = resect(xyz, xn)
        assert np.abs(R[i] - R1).max() < 1e-8 and np.abs(X0[i] - X01).max() < 1e-8


def test_batched_resection_of_noisy_rays_is_the_per_image_least_squares_solution():
    """1e-3 noise on the rays: both paths end at the same minimum of the reprojection
    error, within 1e-6 of its precision (a few 1e-3 units here)."""
    rng = np.random.default_rng(11)
    cases = views(rng, [4, 5, 6, 8, 30, 100] * 5, False, noise=1e-3)
    R, X0, _ = resect_many(*padded([(x, u) for x, u, _, _ in cases]))
    for i, (xyz, xn, _, _) in enumerate(cases):
        R1, X01 = resect(xyz, xn)
        assert np.abs(R[i] - R1).max() < 1e-7 and np.abs(X0[i] - X01).max() < 1e-7


def test_batched_resection_names_what_it_cannot_orient_as_the_per_image_one_does():
    """Three points, points on a line and a good image in one batch: the messages are
    those ``resect`` raises, and the good image is still oriented."""
    rng = np.random.default_rng(2)
    three = rng.uniform(-1, 1, (3, 3))
    line = np.outer(np.linspace(-1, 1, 5), [1.0, 0.5, 0.2]) + rng.normal(0, 1e-6, (5, 3))
    good = rng.uniform(-1, 1, (6, 3))
    sets = [(x, random_view(rng, x)[2]) for x in (three, line, good)]
    R, X0, why = resect_many(*padded(sets))
    for (xyz, xn), message in zip(sets[:2], why[:2]):
        with pytest.raises(AdjustmentError) as exc:
            resect(xyz, xn)
        assert message == str(exc.value)
    assert why[2] is None and np.abs(X0[2] - resect(*sets[2])[1]).max() < 1e-8


def test_grunert_solutions_of_many_triples_equal_numpy_polynomial_roots():
    """Random triples and one whose quartic has no v⁴ term (cos α = 0 and a² − c² = b²:
    the lower degree is solved as ``numpy.polynomial`` does): the same distances."""
    rng = np.random.default_rng(3)
    rays = rng.normal(size=(200, 3, 3))
    xyz = rng.uniform(-1, 1, (200, 3, 3))
    rays[0] = [[0.3, 0.4, -0.866], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    xyz[0] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]]
    rays /= np.linalg.norm(rays, axis=2, keepdims=True)
    s, ok = grunert_distances_many(rays, xyz)
    found = 0
    for t in range(len(rays)):
        ref = sorted(grunert_distances(rays[t], xyz[t]))
        got = sorted(map(tuple, s[t][ok[t]]))
        assert len(got) == len(ref)
        found += len(ref)
        for a, b in zip(got, ref):
            assert np.allclose(a, b, rtol=1e-8, atol=1e-10)
    assert found > 50 and ok[0].any()


def test_batched_least_squares_with_padding_rows_equals_numpy_lstsq():
    rng = np.random.default_rng(4)
    rows = np.array([8, 12, 40, 6])
    J, b = np.zeros((4, 40, 6)), np.zeros((4, 40))
    for i, m in enumerate(rows):
        J[i, :m], b[i, :m] = rng.normal(size=(m, 6)) * [1, 1e3, 1, 1e-3, 1, 1], rng.normal(size=m)
    J[3, :, 5] = J[3, :, 4]  # rank deficient: the minimum-norm solution
    x = lstsq_many(J, b, rows)
    for i, m in enumerate(rows):
        assert np.allclose(x[i], np.linalg.lstsq(J[i, :m], b[i, :m], rcond=None)[0], rtol=1e-9, atol=1e-12)


def test_slots_and_batches_lay_every_row_and_image_out_once():
    batch = np.array([2, 0, 2, 1, 2, 0])
    slot, K = padded_slots(batch, 4)
    assert K == 3 and slot.tolist() == [0, 0, 1, 0, 2, 1]
    count = np.array([5, 300, 7, 0, 120, 120, 9])
    batches = image_batches(count, budget=400)
    assert sorted(np.concatenate(batches).tolist()) == list(range(len(count)))
    assert all(len(b) * max(count[b].max(), 1) <= 400 or len(b) == 1 for b in batches)


@pytest.fixture(scope="module")
def network():
    """Twelve convergent images of 60 points, 0.3 px noise, distortion, and approximate
    coordinates of every point (3 mm errors)."""
    rng = np.random.default_rng(17)
    sim = convergent_network(rng, n_images=12, n_points=60, sigma_px=0.3)
    return sim, sim.truth.xyz + rng.normal(0, 3e-3, sim.truth.xyz.shape)


def test_batched_refinement_equals_the_per_image_refinement(network):
    """Gauss-Newton on the collinearity equations of all twelve images at once, from
    perturbed orientations: each image's result is ``refine_resection``'s to 1e-9."""
    sim, approx = network
    net, io = sim.net, sim.truth.io
    rng = np.random.default_rng(1)
    R0 = rotation_from_vector(rng.normal(0, 3e-3, (net.n_images, 3))) @ sim.truth.R
    X00 = sim.truth.X0 + rng.normal(0, 0.01, sim.truth.X0.shape)
    known = np.ones(net.n_points, bool)
    images = np.arange(net.n_images)
    R, X0 = refine_resections(net, io, R0, X00, approx, images, known)
    for j in images:
        R1, X01 = refine_resection(net, io, R0[j], X00[j], approx, j, known)
        assert np.abs(R[j] - R1).max() < 1e-9 and np.abs(X0[j] - X01).max() < 1e-9
    assert np.abs(X0 - sim.truth.X0).max() < 0.02


def compare_paths(net, known_xyz, known, io, given=None, tol=1e-8):
    new = approximate_orientations(net, known_xyz, known, io, given)
    old = approximate_orientations(net, known_xyz, known, io, given, batched=False)
    assert np.abs(new.R - old.R).max() < tol and np.abs(new.X0 - old.X0).max() < tol
    assert np.abs(new.xyz - old.xyz).max() < tol
    return new


def test_start_values_from_approximate_coordinates_equal_the_image_by_image_path(network, monkeypatch):
    """Every image resected in one pass, in one batch and in batches of a few images."""
    sim, approx = network
    known = np.ones(sim.net.n_points, bool)
    start = compare_paths(sim.net, approx, known, sim.truth.io)
    assert np.abs(start.X0 - sim.truth.X0).max() < 0.02
    monkeypatch.setattr(initial_values, "BATCH_POINTS", 150)
    compare_paths(sim.net, approx, known, sim.truth.io)


def test_start_values_grown_from_a_few_control_points_equal_the_image_by_image_path(monkeypatch):
    """Six control points seen only by the first five of ten images: those are resected
    in the first pass, the points intersected from them, the other five resected from
    the intersected points in the second; the same in both paths."""
    rng = np.random.default_rng(29)
    sim = convergent_network(rng, n_images=10, n_points=50, sigma_px=0.2)
    control = np.arange(6)
    keep = ~(np.isin(sim.net.obs_point, control) & (sim.net.obs_image >= 5))
    net = replace(sim.net, obs_image=sim.net.obs_image[keep], obs_point=sim.net.obs_point[keep],
                  obs_uv=sim.net.obs_uv[keep], obs_cov_px=sim.net.obs_cov_px[keep])
    known = np.isin(np.arange(net.n_points), control)
    passes = []
    together = initial_values.resect_images_together

    def counted(net, io, rays, xyz, have, images, *args):
        passes.append(len(images))
        return together(net, io, rays, xyz, have, images, *args)
    monkeypatch.setattr(initial_values, "resect_images_together", counted)
    start = compare_paths(net, sim.truth.xyz, known, sim.truth.io)
    assert passes == [10, 5]
    assert np.abs(start.X0 - sim.truth.X0).max() < 0.05


def test_start_orientations_and_refusals_are_the_same_in_both_paths():
    """Given orientations of half the images with three control points: the same start;
    without them the same message (no image has four known points)."""
    sim, control = three_control_points()
    net = sim.net
    known = np.zeros(net.n_points, bool)
    known[control[0]] = True
    xyz = np.zeros((net.n_points, 3))
    xyz[control[0]] = control[1]
    given, R, X0 = start_orientations(sim.truth, [0, 2, 4, 6], np.random.default_rng(7))
    mask = np.zeros(net.n_images, bool)
    mask[given] = True
    io = net.block_prior()[0]
    RR, XX = np.tile(np.eye(3), (net.n_images, 1, 1)), np.zeros((net.n_images, 3))
    RR[given], XX[given] = R, X0
    compare_paths(net, xyz, known, io, given=(RR, XX, mask))
    messages = []
    for batched in (True, False):
        with pytest.raises(AdjustmentError) as exc:
            approximate_orientations(net, xyz, known, io, batched=batched)
        messages.append(str(exc.value))
    assert messages[0] == messages[1] and "only 3 known or intersected points" in messages[0]


def test_start_values_of_the_dbat_photographs_equal_the_image_by_image_path():
    """Real measurements: the 21 photographs of examples/dbat-camcal, resected from its
    four coplanar control points, the 100 targets intersected."""
    from kembla.adjust.project_file import load_project
    project = load_project(Path(__file__).resolve().parents[1] / "examples" / "dbat-camcal" / "project.toml")
    net = project.net
    compare_paths(net, project.initial_known, project.known, net.block_prior()[0], given=project.initial_eo)
