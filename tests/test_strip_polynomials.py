"""The strip polynomials (Faig 1976 §5.2 and §6.3.2) as Transformations: analytic
Jacobians against central differences, noiseless recovery of known polynomials from
the identity, the first-degree terms as the infinitesimal similarity they stand for, and
the conformality of Schut's planimetric polynomial."""

import numpy as np
import pytest

from kembla.adjust.aerial.point_sets import PointSet, centre_id
from kembla.adjust.aerial.strip_formation import flight_axis_frame
from kembla.adjust.aerial.strip_polynomials import (SchutPolynomial, StripFrame, USCGSPolynomial,
                                                    as_strip_frame, preliminary_frame)
from kembla.adjust.errors import AdjustmentError, InputError
from kembla.adjust.rotation import rotation_from_opk

LENGTH, WIDTH = 3.6, 1.2          # strip units (a model scale of about 1:1000 ... 1:2000)
HALF = LENGTH / 2


def simulated_strip(rng, n_points=60):
    """A strip in an arbitrary frame: ground points near z = 0, centres 1.5 above."""
    heading = rng.uniform(0, 2 * np.pi)
    axis = np.array([np.cos(heading), np.sin(heading), 0.0])
    across = np.array([-axis[1], axis[0], 0.0])
    start = rng.normal(size=3)
    u = rng.uniform(0, LENGTH, n_points)
    v = rng.uniform(-WIDTH / 2, WIDTH / 2, n_points)
    points = start + u[:, None] * axis + v[:, None] * across + rng.uniform(-0.05, 0.05, n_points)[:, None] * [0, 0, 1]
    stations = np.linspace(0, LENGTH, 7)
    centres = start + stations[:, None] * axis + [0, 0, 1.5] + rng.normal(scale=0.01, size=(7, 3))
    ids = [f"p{k}" for k in range(n_points)] + [centre_id(f"im{k}") for k in range(7)]
    xyz = np.vstack([points, centres])
    return PointSet("S", np.array(ids, dtype=object), xyz, np.zeros((len(ids), 3, 3)),
                    tuple(f"im{k}" for k in range(7)))


def frame_of(strip, rng):
    origin, R_axis, _ = flight_axis_frame(strip)
    R_g = rotation_from_opk(*np.radians(rng.uniform(-1, 1, 2)), rng.uniform(0, 2 * np.pi))
    return StripFrame(origin, R_axis, float(rng.uniform(800, 2000)), R_g, rng.uniform(-1e5, 1e5, 3))


# the total power of x, y each coefficient multiplies (Faig's §5.2 eq. 1, §6.3.2 eq. 7, 9)
USCGS_POWERS = dict(zip("abcdefghijklmn", [3, 2, 1, 2, 1, 0, 0, 3, 2, 1, 3, 2, 1, 0]))


def _power(T, name):
    if isinstance(T, USCGSPolynomial):
        return USCGS_POWERS[name]
    if name[0] == "e":                   # e_{2k+1}, e_{2k+2} multiply w^k
        return (int(name[1:]) - 1) // 2
    return {"a1": 0, "d1": 2}.get(name, int(name[1:]))      # b_k x^k, c_k x^(k-1) y


def units_of(T):
    """Each coefficient's unit: the size that moves a point at the strip's end by about
    half the strip's length (HALF^(1 - power))."""
    return np.array([HALF ** (1 - _power(T, n)) for n in T.names])


def polynomials(frame):
    return [USCGSPolynomial(frame), SchutPolynomial(frame), SchutPolynomial(frame, 3, 3),
            SchutPolynomial(frame, 1, 1), SchutPolynomial(frame, 4, 2)]


def _cases():
    return [(seed, k) for seed in (1, 2) for k in range(5)]


def _setup(seed, k, size=0.01):
    rng = np.random.default_rng(seed)
    strip = simulated_strip(rng)
    T = polynomials(frame_of(strip, rng))[k]
    theta = size * units_of(T) * rng.uniform(-1, 1, T.n_parameters)
    return rng, strip, T, theta


@pytest.mark.parametrize("seed, k", _cases())
def test_jacobian_against_central_differences(seed, k):
    rng, strip, T, theta = _setup(seed, k, size=0.05)
    J = T.jacobian(theta, strip.xyz)
    assert J.shape == (len(strip.xyz), 3, T.n_parameters)
    steps = 1e-5 * units_of(T)
    for p in range(T.n_parameters):
        e = np.zeros(T.n_parameters)
        e[p] = steps[p]
        numeric = (T.apply(theta + e, strip.xyz) - T.apply(theta - e, strip.xyz)) / (2 * steps[p])
        scale = np.abs(numeric).max() + 1e-12 * T.frame.scale
        assert np.abs(J[:, :, p] - numeric).max() <= 1e-7 * scale, T.names[p]


@pytest.mark.parametrize("seed, k", _cases())
def test_start_recovers_a_known_polynomial_from_the_identity(seed, k):
    rng, strip, T, theta_true = _setup(seed, k, size=0.05)
    ground = T.apply(theta_true, strip.xyz)
    theta = T.start(strip.xyz, ground)
    extent = np.ptp(ground, axis=0).max()
    assert np.abs(T.apply(theta, strip.xyz) - ground).max() < 1e-8 * extent
    assert np.abs((theta - theta_true) / units_of(T)).max() < 1e-8


@pytest.mark.parametrize("k", range(5))
def test_theta_zero_is_the_preliminary_similarity(k):
    rng = np.random.default_rng(8)
    strip = simulated_strip(rng)
    frame = frame_of(strip, rng)
    T = polynomials(frame)[k]
    expected = frame.t_ground + frame.scale * (strip.xyz - frame.origin) @ frame.R_axis.T @ frame.R_ground.T
    assert np.allclose(T.apply(np.zeros(T.n_parameters), strip.xyz), expected, rtol=0, atol=1e-9)


def test_a_rough_preliminary_similarity_is_enough():
    """Scale 4 % off, 3 degrees of rotation about the vertical, tilts of 1 degree: the
    polynomial terms take them up, from θ = 0."""
    rng = np.random.default_rng(21)
    strip = simulated_strip(rng)
    T = USCGSPolynomial(frame_of(strip, rng))
    theta_true = dict.fromkeys(T.names, 0.0) | {"c": 0.04, "e": np.radians(3), "j": np.radians(1),
                                                 "m": -np.radians(1), "f": 0.05, "n": -0.02, "b": 0.02 / HALF}
    theta_true = np.array([theta_true[n] for n in T.names])
    ground = T.apply(theta_true, strip.xyz)
    assert np.abs(T.apply(T.start(strip.xyz, ground), strip.xyz) - ground).max() < 1e-8 * np.ptp(ground)


def test_start_with_few_points_fits_them_and_leaves_the_rest_at_zero():
    rng, strip, T, theta_true = _setup(3, 0, size=0.01)
    few = strip.xyz[:3]
    ground = T.apply(theta_true, few)
    theta = T.start(few, ground)
    assert np.abs(T.apply(theta, few) - ground).max() < 1e-8 * np.ptp(ground)
    assert np.all(np.isfinite(theta))


def _infinitesimal_rotation_axis(field, xf):
    """ω with field = ω × x_f + v (least squares), and the largest residual."""
    A = np.concatenate([np.stack([np.cross(np.eye(3)[i], xf) for i in range(3)], axis=-1),
                        np.broadcast_to(np.eye(3), (len(xf), 3, 3))], axis=2)
    sol, *_ = np.linalg.lstsq(A.reshape(-1, 6), field.reshape(-1), rcond=None)
    return sol[:3], np.abs(A.reshape(-1, 6) @ sol - field.reshape(-1)).max()


@pytest.mark.parametrize("kind, name, axis", [("uscgs", "j", [0, -1, 0]), ("uscgs", "m", [1, 0, 0]),
                                              ("uscgs", "e", [0, 0, 1]), ("schut", "b1", [0, -1, 0]),
                                              ("schut", "c1", [1, 0, 0]), ("schut", "e4", [0, 0, 1])])
def test_the_first_degree_terms_are_rotations(kind, name, axis):
    """Faig's tilt and swing terms (j, m, e; b1, c1, e4) move the points, to first order,
    as a rigid rotation about the axis-of-flight frame's axes."""
    rng = np.random.default_rng(4)
    strip = simulated_strip(rng)
    frame = StripFrame(*flight_axis_frame(strip)[:2], 1.0, np.eye(3), np.zeros(3))
    T = USCGSPolynomial(frame) if kind == "uscgs" else SchutPolynomial(frame)
    xf = frame.axis_coordinates(strip.xyz)
    column = T.correction_jacobian(np.zeros(T.n_parameters), xf)[:, :, T.names.index(name)]
    omega, residual = _infinitesimal_rotation_axis(column, xf)
    assert residual < 1e-12
    assert np.allclose(omega, axis, atol=1e-12)


@pytest.mark.parametrize("kind, names_x, names_y", [
    ("uscgs", "hij", "klm"),
    ("schut", ["b1", "b2", "b3", "d1"], ["c1", "c2", "c3", "d1"]),
])
def test_the_slope_corrections_follow_the_height_surface(kind, names_x, names_y):
    """A point at height z above a surface tilted by the height terms is displaced by
    −z times the slope (Faig §5.2 eq. 19-20, §6.3.2 eq. 7): the x correction of h, i, j
    (b_k, d1) is −z ∂Δz/∂x, the y correction of k, l, m (c_k, d1) is −z ∂Δz/∂y."""
    rng = np.random.default_rng(5)
    frame = StripFrame(np.zeros(3), np.eye(3), 1.0, np.eye(3), np.zeros(3))
    T = USCGSPolynomial(frame) if kind == "uscgs" else SchutPolynomial(frame, 2, 3)
    xf = rng.uniform(-HALF, HALF, (30, 3))
    h = 1e-6
    for axis, names in ((0, names_x), (1, names_y)):
        for name in names:
            theta = np.zeros(T.n_parameters)
            theta[T.names.index(name)] = 1e-9 * units_of(T)[T.names.index(name)]
            step = np.eye(3)[axis] * h
            slope = (T.correction(theta, xf + step)[:, 2] - T.correction(theta, xf - step)[:, 2]) / (2 * h)
            moved = T.correction(theta, xf)[:, axis]
            assert np.allclose(moved, -xf[:, 2] * slope, rtol=1e-6, atol=1e-20), name


def test_the_scale_terms_scale_the_plan():
    rng = np.random.default_rng(4)
    strip = simulated_strip(rng)
    frame = StripFrame(*flight_axis_frame(strip)[:2], 1.0, np.eye(3), np.zeros(3))
    xf = frame.axis_coordinates(strip.xyz)
    plan = xf * [1, 1, 0]
    for T, name in [(USCGSPolynomial(frame), "c"), (SchutPolynomial(frame), "e3")]:
        column = T.correction_jacobian(np.zeros(T.n_parameters), xf)[:, :, T.names.index(name)]
        assert np.allclose(column, plan, atol=1e-14)


@pytest.mark.parametrize("degree", [1, 2, 3, 4])
def test_schuts_planimetric_polynomial_is_conformal(degree):
    """With the height terms zero, (x, y) -> (x', y') satisfies Cauchy-Riemann."""
    rng = np.random.default_rng(degree)
    frame = StripFrame(np.zeros(3), np.eye(3), 1.0, np.eye(3), np.zeros(3))
    T = SchutPolynomial(frame, planimetric_degree=degree, height_degree=1)
    theta = np.zeros(T.n_parameters)
    n_plan = 2 * degree + 2
    theta[:n_plan] = rng.uniform(-0.1, 0.1, n_plan) / HALF ** np.repeat(np.arange(degree + 1), 2)
    xf = rng.uniform(-HALF, HALF, (20, 3))
    h = 1e-6
    dx = (T.apply(theta, xf + [h, 0, 0]) - T.apply(theta, xf - [h, 0, 0])) / (2 * h)
    dy = (T.apply(theta, xf + [0, h, 0]) - T.apply(theta, xf - [0, h, 0])) / (2 * h)
    assert np.allclose(dx[:, 0], dy[:, 1], atol=1e-8) and np.allclose(dx[:, 1], -dy[:, 0], atol=1e-8)
    assert np.allclose(dx[:, 2], 0) and np.allclose(dy[:, 2], 0)


def test_names_and_counts():
    frame = StripFrame(np.zeros(3), np.eye(3), 1.0, np.eye(3), np.zeros(3))
    assert USCGSPolynomial(frame).names == tuple("abcdefghijklmn")
    T = SchutPolynomial(frame)
    assert T.names == ("e1", "e2", "e3", "e4", "e5", "e6", "a1", "b1", "b2", "c1", "c2", "d1")
    assert T.n_parameters == 12 and SchutPolynomial(frame, 3, 1).n_parameters == 12
    theta = np.arange(12.0)
    assert np.array_equal(T.update(theta, np.ones(12)), theta + 1)


def test_preliminary_frame_of_a_similar_ground_is_exact():
    rng = np.random.default_rng(6)
    strip = simulated_strip(rng)
    s, R, t = 1500.0, rotation_from_opk(0.01, -0.02, 1.0), np.array([5e5, 6e6, 200.0])
    ground = t + s * strip.xyz @ R.T
    frame = preliminary_frame(strip, strip.point_ids[:10], ground[:10])
    T = SchutPolynomial(frame)
    assert np.abs(T.apply(np.zeros(T.n_parameters), strip.xyz) - ground).max() < 1e-9 * np.ptp(ground)
    with pytest.raises(AdjustmentError, match="3 points"):
        preliminary_frame(strip, strip.point_ids[:2], ground[:2])
    with pytest.raises(InputError, match="has no point"):
        preliminary_frame(strip, ["nowhere"], ground[:1])


@pytest.mark.parametrize("degrees", [(0, 2), (2, 0), (5, 2), (2, 5), (2.5, 2), (True, 2), ("2", 2)])
def test_schut_refuses_degrees_outside_what_is_sensible(degrees):
    frame = StripFrame(np.zeros(3), np.eye(3), 1.0, np.eye(3), np.zeros(3))
    with pytest.raises(InputError, match="degree"):
        SchutPolynomial(frame, *degrees)


@pytest.mark.parametrize("frame, match", [
    ((np.zeros(3), np.eye(3) * 2, (1.0, np.eye(3), np.zeros(3))), "R_axis"),
    ((np.zeros(3), np.eye(3), (1.0, -np.eye(3), np.zeros(3))), "R_g"),
    ((np.zeros(3), np.eye(3), (-1.0, np.eye(3), np.zeros(3))), "scale"),
    ((np.zeros(2), np.eye(3), (1.0, np.eye(3), np.zeros(3))), "origin"),
    ((np.zeros(3), np.eye(3)), "expected"),
])
def test_bad_frames_are_refused(frame, match):
    with pytest.raises(InputError, match=match):
        as_strip_frame(frame)
    with pytest.raises(InputError, match=match):
        USCGSPolynomial(frame)


def test_bad_parameters_and_points_are_refused():
    T = USCGSPolynomial((np.zeros(3), np.eye(3), (1.0, np.eye(3), np.zeros(3))))
    with pytest.raises(InputError, match="14 elements"):
        T.apply(np.zeros(13), np.zeros((2, 3)))
    with pytest.raises(InputError, match="equal shape"):
        T.start(np.zeros((4, 3)), np.zeros((3, 3)))
    with pytest.raises(InputError, match="not finite"):
        T.start(np.full((4, 3), np.nan), np.zeros((4, 3)))
