"""The BAL reader (adjust/bal_file.py): a synthetic BAL file written here from a known
scene with Snavely's camera model (implemented here independently, with scipy's
rotation-vector conversion) reads back into a kembla network whose collinearity
equations reproduce the file's observations; malformed files give one clear line."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kembla.adjust.bal_file import bal_text, radial_series, read_bal, state_to_bal
from kembla.adjust.bundle import solve_bundle
from kembla.adjust.collinearity import image_equations
from kembla.adjust.errors import InputError
from kembla.adjust.simulate import project_state


def snavely_project(rvec, t, f, k1, k2, X):
    """BAL's model (Agarwal et al. 2010, the BAL page): P = R X + t, p = -P/P_z,
    observation = f (1 + k1 |p|² + k2 |p|⁴) p."""
    P = Rotation.from_rotvec(rvec).apply(X) + t
    p = -P[:, :2] / P[:, 2:3]
    r2 = (p * p).sum(axis=1)
    return (f * (1 + k1 * r2 + k2 * r2 * r2))[:, None] * p


def synthetic_scene(rng, n_cameras=6, n_points=40, radial=False):
    """Cameras on a circle looking at a point cloud (rotations of every size, up to
    nearly π), every point seen by every camera; BAL's parameters and observations."""
    xyz = rng.uniform(-1.0, 1.0, (n_points, 3))
    rvecs, ts = [], []
    for j in range(n_cameras):
        a = 2 * np.pi * j / n_cameras
        centre = np.array([6 * np.cos(a), 6 * np.sin(a), rng.uniform(-1, 1)])
        back = centre / np.linalg.norm(centre)  # camera +z points away from the scene
        x = np.cross([0.0, 0.0, 1.0], back)
        x /= np.linalg.norm(x)
        y = np.cross(back, x)
        R = Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix() @ np.stack([x, y, back])
        rvecs.append(Rotation.from_matrix(R).as_rotvec())
        ts.append(-R @ centre)
    rvecs, ts = np.array(rvecs), np.array(ts)
    f = rng.uniform(400.0, 900.0, n_cameras)
    k = np.column_stack([rng.uniform(-0.2, -0.05, n_cameras), rng.uniform(0.0, 0.05, n_cameras)]) if radial \
        else np.zeros((n_cameras, 2))
    cam, pt = np.divmod(np.arange(n_cameras * n_points), n_points)
    order = rng.permutation(len(cam))  # BAL files need not be sorted
    cam, pt = cam[order], pt[order]
    xy = np.empty((len(cam), 2))
    for j in range(n_cameras):  # a loop over cameras
        sel = cam == j
        xy[sel] = snavely_project(rvecs[j], ts[j], f[j], k[j, 0], k[j, 1], xyz[pt[sel]])
    return dict(obs_camera=cam, obs_point=pt, obs_xy=xy, rotation_vectors=rvecs, translations=ts,
                f=f, k1k2=k, xyz=xyz)


def write_scene(path, scene):
    """The file in BAL's layout, written here by hand (not by the module under test)."""
    lines = [f"{len(scene['f'])} {len(scene['xyz'])} {len(scene['obs_point'])}"]
    lines += [f"{a} {b} {x!r} {y!r}" for a, b, (x, y) in zip(scene["obs_camera"].tolist(), scene["obs_point"].tolist(),
                                                           scene["obs_xy"].tolist())]
    cams = np.column_stack([scene["rotation_vectors"], scene["translations"], scene["f"], scene["k1k2"]])
    lines += [repr(float(v)) for v in cams.ravel()] + [repr(float(v)) for v in scene["xyz"].ravel()]
    path.write_text("\n".join(lines) + "\n")
    return path


def bal_xy_of_pixels(net, uv):
    centre = net.format_centre_px()[net.obs_image]
    return np.stack([uv[:, 0] - centre[:, 0], centre[:, 1] - uv[:, 1]], axis=1)


def test_a_pinhole_bal_file_projects_back_onto_its_observations(tmp_path):
    scene = synthetic_scene(np.random.default_rng(7))
    net, st = read_bal(write_scene(tmp_path / "scene.txt", scene))
    assert net.n_images == 6 and net.n_points == 40 and net.n_blocks == 6
    np.testing.assert_array_equal(net.obs_image, scene["obs_camera"])
    np.testing.assert_array_equal(st.io[:, 0], scene["f"])
    assert not st.io[:, 1:].any()
    uv, zc = project_state(net, st, [s.camera for s in net.cameras])
    assert np.all(zc < 0)  # in front of the camera, kembla's -z
    xy = bal_xy_of_pixels(net, uv)
    assert np.abs(xy - scene["obs_xy"]).max() < 1e-9
    # the residuals of the solver's own collinearity equations vanish as well
    obs_xy, obs_cov = net.observations_mm()
    out = image_equations(st.io, st.R, st.X0, st.xyz, net.image_block[net.obs_image], net.obs_image,
                          net.obs_point, obs_xy, obs_cov, jacobians=False)
    assert np.abs(out["v"]).max() < 1e-9


def test_rotation_and_translation_map_exactly(tmp_path):
    scene = synthetic_scene(np.random.default_rng(3), n_cameras=5)
    net, st = read_bal(write_scene(tmp_path / "scene.txt", scene))
    np.testing.assert_allclose(st.R, Rotation.from_rotvec(scene["rotation_vectors"]).as_matrix(), atol=1e-14)
    centres = -np.einsum("jba,jb->ja", st.R, scene["translations"])
    np.testing.assert_allclose(st.X0, centres, atol=1e-12)
    back = state_to_bal(net, st)
    np.testing.assert_allclose(back["translations"], scene["translations"], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_rotvec(back["rotation_vectors"]).as_matrix(),
                               Rotation.from_rotvec(scene["rotation_vectors"]).as_matrix(), atol=1e-13)
    np.testing.assert_allclose(back["obs_xy"], scene["obs_xy"], atol=1e-12)


def test_the_module_writer_reads_back_exactly(tmp_path):
    scene = synthetic_scene(np.random.default_rng(11), n_cameras=4, n_points=15)
    path = tmp_path / "written.txt"
    path.write_text(bal_text(**scene))
    net, st = read_bal(path)
    np.testing.assert_array_equal(st.xyz, scene["xyz"])
    np.testing.assert_array_equal(st.io[:, 0], scene["f"])
    # x + W/2 - W/2: exact up to the rounding of the format centre's offset
    np.testing.assert_allclose(bal_xy_of_pixels(net, net.obs_uv), scene["obs_xy"], rtol=0, atol=1e-12)


def test_a_noise_free_pinhole_problem_is_at_its_minimum(tmp_path):
    """kembla's solver starts at the minimum of an exact BAL problem and stays there."""
    scene = synthetic_scene(np.random.default_rng(5))
    net, st = read_bal(write_scene(tmp_path / "scene.txt", scene))
    sol = solve_bundle(net, st)
    assert sol.cost < 1e-16
    assert sol.iterations <= 2


def test_radial_cameras_are_refused_or_converted(tmp_path):
    scene = synthetic_scene(np.random.default_rng(9), radial=True)
    path = write_scene(tmp_path / "radial.txt", scene)
    with pytest.raises(InputError, match=r"camera \d+ has radial distortion k1 = .*radial='series'"):
        read_bal(path)
    # zero: the pinhole variant (distortion dropped), off by the distortion itself
    net, st = read_bal(path, radial="zero")
    uv, _ = project_state(net, st, [s.camera for s in net.cameras])
    dropped = np.abs(bal_xy_of_pixels(net, uv) - scene["obs_xy"]).max()
    assert dropped > 1.0
    # series: kembla's K1..K3 from the reverted series, off by its O(|p|^9) remainder
    net, st = read_bal(path, radial="series")
    np.testing.assert_allclose(st.io[:, 3:6], radial_series(scene["f"], *scene["k1k2"].T))
    uv, _ = project_state(net, st, [s.camera for s in net.cameras])
    gap = np.linalg.norm(bal_xy_of_pixels(net, uv) - scene["obs_xy"], axis=1)
    # the first term dropped, f c9 w⁹ with c9 = 55k1⁴ - 55k1²k2 + 5k2² (taken in absolute values)
    f = scene["f"][scene["obs_camera"]]
    k1, k2 = np.abs(scene["k1k2"][scene["obs_camera"]]).T
    w = np.linalg.norm(scene["obs_xy"], axis=1) / f
    next_term = f * (55 * k1**4 + 55 * k1**2 * k2 + 5 * k2**2) * w**9
    assert np.all(gap < 2 * next_term + 1e-9)
    gap = gap.max()
    assert gap < 1e-3 * dropped


def test_reversion_of_the_radial_series_to_the_order_kept():
    """u = w(1 - k1 w² + (3k1² - k2) w⁴ + (8k1k2 - 12k1³) w⁶) inverts w = u(1 + k1u² + k2u⁴)
    to O(w⁹): halving w divides the error by about 2⁹, and the error is the next term of
    the reversion, (55k1⁴ - 55k1²k2 + 5k2²) w⁹."""
    k1, k2, f = -0.15, 0.04, 1.0
    K = radial_series(np.array([f]), np.array([k1]), np.array([k2]))[0]

    def error(u):
        w = u * (1 + k1 * u**2 + k2 * u**4)
        return abs(w * (1 + K[0] * w**2 + K[1] * w**4 + K[2] * w**6) - u)

    assert 2**8 < error(0.1) / error(0.05) < 2**10
    u = 0.1
    w = u * (1 + k1 * u**2 + k2 * u**4)
    assert error(u) == pytest.approx(abs(55 * k1**4 - 55 * k1**2 * k2 + 5 * k2**2) * w**9, rel=0.05)


GOOD = "2 2 4\n0 0 1.5 -2.0\n1 0 0.5 1.0\n0 1 3.0 2.0\n1 1 -1.0 0.25\n" + "\n".join(
    ["0.0"] * 6 + ["500"] + ["0"] * 2 + ["0.1", "0.0", "0.0", "0", "0", "0", "600", "0", "0"]
    + ["0", "0", "-5", "1", "1", "-5"]) + "\n"


@pytest.mark.parametrize("text, message", [
    ("", r"empty file"),
    ("2 2\n", r"line 1: the header must be three positive integers"),
    ("2 2 0\n", r"line 1: the header must be three positive integers"),
    ("2 2.5 4\n", r"line 1: the header must be three positive integers"),
    (GOOD.replace("1 0 0.5 1.0", "1 0 0.5"), r"line 3: observation 2 of 4 has 3 values, expected 4"),
    (GOOD.replace("3.0 2.0", "3.0 abc"), r"line 4: 'abc' is not a number"),
    (GOOD.replace("600", "6OO"), r"line \d+: '6OO' is not a number"),
    (GOOD.replace("1 1 -1.0", "2 1 -1.0"), r"line 5: camera index 2 is not an integer in 0\.\.1"),
    (GOOD.replace("0 1 3.0", "0 7 3.0"), r"line 4: point index 7 is not an integer in 0\.\.1"),
    (GOOD.replace("0 1 3.0", "0 -1 3.0"), r"line 4: point index -1 is not an integer"),
    (GOOD.replace("1 1 -1.0", "1 0 -1.0"), r"line 5: point 0 is observed twice in camera 1"),
    (GOOD[:GOOD.rindex("-5")], r"announces 24 parameters .* the file has 23"),
    (GOOD + "7\n", r"announces 24 parameters .* the file has 25"),
    (GOOD.replace("2 2 4", "2 2 9"), r"line 6: observation 5 of 9 has 1 values, expected 4"),
    (GOOD.replace("2 2 4", "2 2 90"), r"announces 90 observations, the file has only 28"),
    (GOOD.replace("\n500\n", "\n-500\n"), r"camera 0: focal length f = -500 must be positive"),
    (GOOD.replace("3.0 2.0", "3.0 nan"), r"'nan' is not a number"),
])
def test_malformed_files_are_refused_with_one_line(tmp_path, text, message):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        read_bal(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_the_well_formed_example_reads(tmp_path):
    path = tmp_path / "good.txt"
    path.write_text(GOOD.replace("\n", "  \r\n"))  # trailing blanks and CRLF are whitespace
    net, st = read_bal(path)
    assert net.n_images == 2 and net.n_points == 2 and len(net.obs_point) == 4
    np.testing.assert_allclose(st.io[:, 0], [500, 600])
