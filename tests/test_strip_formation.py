"""Strips from independent models (Faig 1976 §6.3.1, Schut) against a simulated truth:
noiseless vertical models of a line of flight, each in its own frame and scale, must
connect into a strip that is a similarity of the ground."""

import numpy as np
import pytest

from kembla.adjust.aerial.point_sets import PointSet, centre_id
from kembla.adjust.aerial.strip_formation import (connect_models, flight_axis_frame, rotation_from_schut,
                                                  schut_normal_equations, schut_rotation_parameters)
from kembla.adjust.datum import helmert_fit
from kembla.adjust.errors import AdjustmentError, InputError
from kembla.adjust.rotation import rotation_from_opk, rotation_from_vector

BASE, HEIGHT, N_MODELS = 600.0, 1500.0, 6


def _random_covariances(rng, n, sigma):
    L = rng.normal(size=(n, 3, 3)) * sigma
    return L @ np.swapaxes(L, 1, 2) + np.eye(3) * sigma ** 2


def simulated_strip(rng, kappas_deg=None):
    """Cameras along a line with small random tilts, models x = s_m R_m (X − C_left).

    Returns the models, the true ground coordinates by point id, and each model's true
    similarity into the first model's frame, X_strip = λ R x + t."""
    n_images = N_MODELS + 1
    centres = np.column_stack([np.arange(n_images) * BASE, rng.uniform(-10, 10, n_images),
                               HEIGHT + rng.uniform(-10, 10, n_images)])
    columns = np.arange(-1, 2 * n_images) * BASE / 2
    gx, gy = np.meshgrid(columns, [-600.0, 0.0, 600.0], indexing="ij")
    ground = np.column_stack([gx.ravel(), gy.ravel(), rng.uniform(-50, 50, gx.size)])
    truth = {f"p{k}": X for k, X in enumerate(ground)} | {centre_id(f"im{k}"): C for k, C in enumerate(centres)}
    if kappas_deg is None:
        kappas_deg = rng.uniform(-10, 10, N_MODELS)
    models, similarities = [], []
    for m in range(N_MODELS):
        left, right = centres[m], centres[m + 1]
        inside = (ground[:, 0] >= left[0] - 0.25 * BASE) & (ground[:, 0] <= right[0] + 0.25 * BASE)
        ids = [f"p{k}" for k in np.flatnonzero(inside)] + [centre_id(f"im{m}"), centre_id(f"im{m + 1}")]
        X = np.array([truth[p] for p in ids])
        omega, phi = np.radians(rng.uniform(-2, 2, 2))
        R = rotation_from_opk(omega, phi, np.radians(kappas_deg[m]))
        s = rng.uniform(0.5, 2.0) * 1e-3
        xyz = s * (X - left) @ R.T
        models.append(PointSet(f"m{m}", np.array(ids, dtype=object), xyz, _random_covariances(rng, len(ids), 1e-5),
                               (f"im{m}", f"im{m + 1}")))
        similarities.append((s, R, left))
    s0, R0, C0 = similarities[0]
    true_sims = {f"m{m}": (s0 / s, R0 @ R.T, s0 * R0 @ (C - C0)) for m, (s, R, C) in enumerate(similarities)}
    return models, truth, true_sims


def _helmert_residual(strip, truth):
    target = np.array([truth[str(p)] for p in strip.point_ids])
    s, R, t = helmert_fit(strip.xyz, target)
    return np.linalg.norm(s * strip.xyz @ R.T + t - target, axis=1).max()


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_noiseless_strip_is_a_similarity_of_the_ground(seed):
    models, truth, _ = simulated_strip(np.random.default_rng(seed))
    strip = connect_models(models, "strip A")
    assert len(strip.point_ids) == len(set().union(*[set(m.point_ids) for m in models]))
    assert _helmert_residual(strip, truth) < 1e-9 * N_MODELS * BASE
    assert strip.images == tuple(f"im{k}" for k in range(N_MODELS + 1))
    assert strip.id == "strip A" and strip.strip == "strip A"


@pytest.mark.parametrize("kappas", [[0, 179.9, 0.5, -179.8, 0, 180], [180, 0, 180, 0, 180, 0]])
def test_kappa_near_180_degrees_between_models(kappas):
    models, truth, true_sims = simulated_strip(np.random.default_rng(7), kappas_deg=np.array(kappas, float))
    strip = connect_models(models, "S")
    assert _helmert_residual(strip, truth) < 1e-9 * N_MODELS * BASE
    for m, (lam, R, t) in strip.meta["similarities"].items():
        assert np.allclose(R, true_sims[m][1], atol=1e-11)


def test_each_models_similarity_into_the_strip_frame_is_the_true_one():
    models, _, true_sims = simulated_strip(np.random.default_rng(11))
    sims = connect_models(models, "S").meta["similarities"]
    assert list(sims) == [m.id for m in models]
    for m, (lam, R, t) in sims.items():
        lam_true, R_true, t_true = true_sims[m]
        assert lam == pytest.approx(lam_true, rel=1e-11)
        assert np.allclose(R, R_true, atol=1e-11)
        assert np.allclose(t, t_true, rtol=0, atol=1e-11 * max(np.linalg.norm(t_true), 1.0))


def test_covariances_are_carried_through_the_true_similarities_and_averaged():
    models, _, true_sims = simulated_strip(np.random.default_rng(5))
    strip = connect_models(models, "S")
    expected = {}
    for m in models:
        lam, R, _ = true_sims[m.id]
        for p, C in zip(m.point_ids, m.cov):
            expected.setdefault(p, []).append(lam ** 2 * R @ C @ R.T)
    for p, C, n in zip(strip.point_ids, strip.cov, strip.meta["counts"]):
        assert n == len(expected[p])
        assert np.allclose(C, np.sum(expected[p], axis=0) / n ** 2, rtol=1e-9, atol=0)


def test_schut_normal_equations_are_faigs_printed_elements():
    rng = np.random.default_rng(3)
    x, xp = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    X, Y, Z = x.T
    Xp, Yp, Zp = xp.T
    printed = np.empty((4, 4))
    printed[0, 0] = np.sum((Xp - X) ** 2 + (Yp + Y) ** 2 + (Zp + Z) ** 2)
    printed[1, 1] = np.sum((Xp + X) ** 2 + (Yp - Y) ** 2 + (Zp + Z) ** 2)
    printed[2, 2] = np.sum((Xp + X) ** 2 + (Yp + Y) ** 2 + (Zp - Z) ** 2)
    printed[3, 3] = np.sum((Xp - X) ** 2 + (Yp - Y) ** 2 + (Zp - Z) ** 2)
    printed[0, 1] = printed[1, 0] = -2 * np.sum(Y * Xp + Yp * X)
    printed[0, 2] = printed[2, 0] = -2 * np.sum(X * Zp + Xp * Z)
    printed[1, 2] = printed[2, 1] = -2 * np.sum(Z * Yp + Zp * Y)
    printed[0, 3] = printed[3, 0] = 2 * np.sum(Z * Yp - Zp * Y)
    printed[1, 3] = printed[3, 1] = 2 * np.sum(X * Zp - Xp * Z)
    printed[2, 3] = printed[3, 2] = 2 * np.sum(Y * Xp - Yp * X)
    assert np.allclose(schut_normal_equations(x, xp), printed, rtol=1e-13, atol=1e-12)


def _hamilton(p, q):
    """Quaternion product, scalar last: (a, b, c, d) is d + a i + b j + c k."""
    v1, w1, v2, w2 = p[:3], p[3], q[:3], q[3]
    return np.concatenate([w1 * v2 + w2 * v1 + np.cross(v1, v2), [w1 * w2 - v1 @ v2]])


def test_schuts_rotation_matrix_is_the_quaternion_rotation():
    rng = np.random.default_rng(4)
    for abcd in rng.normal(size=(5, 4)):
        R = rotation_from_schut(abcd)
        q = abcd / np.linalg.norm(abcd)
        conj = q * [-1, -1, -1, 1]
        v = rng.normal(size=3)
        rotated = _hamilton(_hamilton(q, np.append(v, 0.0)), conj)[:3]
        assert np.allclose(R @ v, rotated, atol=1e-13)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-13) and np.linalg.det(R) == pytest.approx(1.0)


@pytest.mark.parametrize("vector", [[0.02, -0.01, 0.3], [0.0, 0.0, np.pi], [0.01, 0.02, np.pi - 1e-3],
                                    [1.0, -2.0, 0.5], [0.0, 0.0, 0.0]])
def test_schuts_equations_recover_any_rotation(vector):
    R_true = rotation_from_vector(np.array(vector))
    x = np.random.default_rng(9).normal(size=(4, 3))
    R = rotation_from_schut(schut_rotation_parameters(schut_normal_equations(x, x @ R_true.T)))
    assert np.allclose(R, R_true, atol=1e-12)


def test_a_half_turn_in_kappa_takes_c_equal_to_one():
    """R = diag(−1, −1, 1) exactly: d = 0, so d = 1 would divide by s'33 = 0."""
    R_true = np.diag([-1.0, -1.0, 1.0])
    x = np.array([[1.0, 2.0, -3.0], [-2.0, 1.0, -4.0], [3.0, -1.0, -2.0]])
    abcd = schut_rotation_parameters(schut_normal_equations(x, x @ R_true.T))
    assert abcd[2] == 1.0
    assert np.allclose(rotation_from_schut(abcd), R_true, atol=1e-14)


def test_flight_axis_frame_of_a_hand_made_strip():
    ids = np.array([centre_id("a"), "p", centre_id("b"), centre_id("c")], dtype=object)
    xyz = np.array([[1.0, 2.0, 10.0], [5.0, 5.0, 0.0], [3.0, 3.0, 10.5], [4.0, 6.0, 11.0]])
    strip = PointSet("S", ids, xyz, np.zeros((4, 3, 3)), ("a", "b", "c"))
    origin, R_axis, D = flight_axis_frame(strip)
    assert D == pytest.approx(5.0)
    assert np.allclose(origin, [2.5, 4.0, 0.0])     # midway in plan, at the ground point's height
    xf = (xyz - origin) @ R_axis.T
    assert np.allclose(xf[[0, 3]], [[-2.5, 0, 10.0], [2.5, 0, 11.0]])
    assert np.allclose(R_axis @ R_axis.T, np.eye(3)) and np.allclose(R_axis[2], [0, 0, 1])
    assert np.allclose(xf[1], [0.6 * 2.5 + 0.8 * 1, -0.8 * 2.5 + 0.6 * 1, 0.0])


def test_flight_axis_frame_of_a_connected_strip_keeps_the_scale():
    models, truth, _ = simulated_strip(np.random.default_rng(2))
    strip = connect_models(models, "S")
    origin, R_axis, D = flight_axis_frame(strip)
    xf = (strip.xyz - origin) @ R_axis.T
    where = {p: k for k, p in enumerate(strip.point_ids)}
    first, last = xf[where[centre_id("im0")]], xf[where[centre_id(f"im{N_MODELS}")]]
    assert np.allclose([first[0], first[1], last[0], last[1]], [-D / 2, 0, D / 2, 0], atol=1e-12 * D)
    assert np.ptp(np.linalg.norm(strip.xyz - origin, axis=1) - np.linalg.norm(xf, axis=1)) < 1e-12 * D


def _drop(model, keep):
    return model.subset(np.asarray(keep))


def test_refusals():
    models, _, _ = simulated_strip(np.random.default_rng(1))
    with pytest.raises(AdjustmentError, match="share no projection centre"):
        connect_models([models[0], models[2]], "S")
    m1 = models[1]
    common = np.isin(m1.point_ids, models[0].point_ids) & ~m1.is_centre
    keep = ~common
    keep[np.flatnonzero(common)[0]] = True
    with pytest.raises(AdjustmentError, match="share 1 points besides"):
        connect_models([models[0], _drop(m1, keep)], "S")
    with pytest.raises(InputError, match="no models"):
        connect_models([], "S")
    bad = PointSet("m1", m1.point_ids, m1.xyz, m1.cov, ("im1",))
    with pytest.raises(InputError, match="images must be"):
        connect_models([models[0], bad], "S")
    bad = PointSet("m1", m1.point_ids, m1.xyz[:, :2], m1.cov, m1.images)
    with pytest.raises(InputError, match="xyz"):
        connect_models([models[0], bad], "S")
    twice = np.array(list(m1.point_ids[:-1]) + [m1.point_ids[0]], dtype=object)
    with pytest.raises(InputError, match="occurs twice"):
        connect_models([models[0], PointSet("m1", twice, m1.xyz, m1.cov, m1.images)], "S")
    with pytest.raises(InputError, match="not finite"):
        connect_models([PointSet("m0", models[0].point_ids, models[0].xyz * np.nan, models[0].cov,
                                 models[0].images)], "S")


def test_common_points_on_a_line_through_the_centre_are_refused():
    ids = np.array([centre_id("a"), centre_id("b"), "p", "q"], dtype=object)
    line = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, -2], [1, 2, -4]])    # p, q on a line through b
    cov = np.zeros((4, 3, 3))
    ids2 = np.array([centre_id("b"), centre_id("c"), "p", "q"], dtype=object)
    second = np.array([[0.0, 0, 0], [1, 0.5, 0], [0, 1, -2], [0, 2, -4]])
    models = [PointSet("m0", ids, line, cov, ("a", "b")), PointSet("m1", ids2, second, cov, ("b", "c"))]
    with pytest.raises(AdjustmentError, match="one line"):
        connect_models(models, "S")


def test_flight_axis_refusals():
    strip = PointSet("S", np.array([centre_id("a"), centre_id("b")], dtype=object),
                     np.array([[0.0, 0, 0], [0, 0, 5.0]]), np.zeros((2, 3, 3)), ("a", "b"))
    with pytest.raises(AdjustmentError, match="coincide in plan"):
        flight_axis_frame(strip)
    with pytest.raises(InputError, match="has no point"):
        flight_axis_frame(PointSet("S", strip.point_ids, strip.xyz, strip.cov, ("a", "z")))
    with pytest.raises(InputError, match="two images"):
        flight_axis_frame(PointSet("S", strip.point_ids, strip.xyz, strip.cov, ("a",)))
