"""Simulated networks shared by the tests (truth known, seeded noise)."""

from dataclasses import replace
from pathlib import Path

import numpy as np

from kembla.adjust.network import WEIGHTED, CameraSetup, Network, State
from kembla.adjust.simulate import (convergent_network, default_camera, look_at, simulate_observations,
                                  visible_pairs)


def free_network(rng, **kw):
    """About 8 convergent images of a 3-D target array, full self-calibration."""
    return convergent_network(rng, **kw)


def kitchen_sink(rng, sigma_px=0.1, n_points=40):
    """Every kind of observation at once: weighted control on some points, a distance
    between two points (coupled points), observed projection centres and attitudes of
    two images, a weighted interior parameter. Returns (net, truth, initial, cameras)."""
    sim = convergent_network(rng, n_points=n_points, sigma_px=sigma_px)
    net, truth = sim.net, sim.truth
    cam = net.cameras[0].camera
    setup = replace(net.cameras[0])
    setup.status = setup.status.copy()
    setup.sigma = setup.sigma.copy()
    setup.status[9] = WEIGHTED  # B2 with a prior: the true value with sigma 1e-4
    setup.sigma[9] = 1e-4
    cp = np.array([0, 1, 2, 3, 4])
    ccov = np.repeat((0.002 * np.eye(3))[None] ** 2, len(cp), axis=0)
    cxyz = truth.xyz[cp] + rng.normal(0, 0.002, (len(cp), 3))
    d = np.array([[5, 6], [7, 8]])
    dval = np.linalg.norm(truth.xyz[d[:, 0]] - truth.xyz[d[:, 1]], axis=1) + rng.normal(0, 1e-4, 2)
    pj = np.array([0, 3])
    pos = truth.X0[pj] + rng.normal(0, 0.01, (2, 3))
    from kembla.adjust.rotation import rotation_from_vector
    att = rotation_from_vector(rng.normal(0, 1e-3, (2, 3))) @ truth.R[pj]
    net = replace(net, cameras=[setup], control_point=cp, control_xyz=cxyz, control_cov=ccov,
                  distance_points=d, distance_value=dval, distance_sigma=np.full(2, 1e-4),
                  position_image=pj, position_xyz=pos, position_cov=np.repeat((0.01**2 * np.eye(3))[None], 2, 0),
                  attitude_image=pj, attitude_R=att, attitude_sigma=np.full((2, 3), 1e-3))
    return net, truth, sim.initial, [cam]


def redraw_all(net, truth, cameras, sigma_px, rng):
    """The same network with new noise on every observation: image points, control,
    distances, projection centres, attitudes and interior-parameter priors."""
    from kembla.adjust.rotation import rotation_from_vector
    new, _ = simulate_observations(net, truth, cameras, sigma_px, rng)
    cs = np.sqrt(np.einsum("kii->ki", net.control_cov))
    a, b = net.distance_points[:, 0], net.distance_points[:, 1]
    dtrue = np.linalg.norm(truth.xyz[a] - truth.xyz[b], axis=1)
    ps = np.sqrt(np.einsum("kii->ki", net.position_cov))
    setups = []
    for setup in net.cameras:
        prior = truth.io[0].copy()
        w = setup.status == WEIGHTED
        prior[w] += rng.normal(0, setup.sigma[w])
        setups.append(replace(setup, camera=setup.camera.with_io(prior)))
    return replace(new, cameras=setups,
                   control_xyz=truth.xyz[net.control_point] + rng.normal(0, 1, cs.shape) * cs,
                   distance_value=dtrue + rng.normal(0, net.distance_sigma),
                   position_xyz=truth.X0[net.position_image] + rng.normal(0, 1, ps.shape) * ps,
                   attitude_R=rotation_from_vector(rng.normal(0, 1, net.attitude_sigma.shape) * net.attitude_sigma)
                   @ truth.R[net.attitude_image])


def truth_state(sim) -> State:
    return sim.truth.copy()


def write_project_files(folder, net, approx_xyz, free, c=None, extra=""):
    """A free-network project file of ``net`` (one camera, 0.1 px sigmas) with its
    observation and approximate-point tables, for tests that go through the command
    line. Returns the project file's path."""
    from pathlib import Path
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rows = ["image, point, x_px, y_px, sigma_px"] + [
        f"{net.image_ids[a]}, {net.point_ids[b]}, {u:.6f}, {v:.6f}, 0.1"
        for a, b, (u, v) in zip(net.obs_image, net.obs_point, net.obs_uv)]
    (folder / "obs.csv").write_text("\n".join(rows) + "\n")
    pts = ["id, X, Y, Z"] + [f"{p}, {x:.6f}, {y:.6f}, {z:.6f}" for p, (x, y, z) in zip(net.point_ids, approx_xyz)]
    (folder / "points.csv").write_text("\n".join(pts) + "\n")
    cam = net.cameras[0].camera
    names = ", ".join(f'"{n}"' for n in free)
    (folder / "p.toml").write_text(f"""[[camera]]
id = "cam"
width_px = {cam.width_px}
height_px = {cam.height_px}
pixel_pitch_mm = {cam.pixel_pitch_mm[0]}
c = {cam.c if c is None else c}
free = [{names}]

[observations]
file = "obs.csv"

[points]
file = "points.csv"

[datum]
type = "free"
{extra}""")
    return folder / "p.toml"


def write_project(folder: Path, X0, xyz, free, kappas=None, seed=1):
    """A small simulated project: images at X0 looking at the origin, points xyz."""
    rng = np.random.default_rng(seed)
    cam = default_camera()
    kappas = np.zeros(len(X0)) if kappas is None else np.radians(kappas)
    R = np.stack([look_at(x, np.zeros(3), kappa=k) for x, k in zip(X0, kappas)])
    img, pt = visible_pairs(cam, R, X0, xyz, 10)
    setup = CameraSetup.self_calibrating(cam, free=tuple(free))
    tmpl = Network([setup], [f"I{j + 1}" for j in range(len(X0))], np.zeros(len(X0), int),
                   [str(i + 1) for i in range(len(xyz))], img, pt, np.zeros((len(img), 2)), np.full(len(img), 0.1))
    net, _ = simulate_observations(tmpl, State.from_network(tmpl, R, X0, xyz), [cam], 0.1, rng)
    return write_project_files(folder, net, xyz + rng.normal(0, 0.005, xyz.shape), free)


def ring(n=6, distance=2.5, tilt_deg=35.0):
    az = np.linspace(0, 2 * np.pi, n, endpoint=False)
    t = np.radians(tilt_deg)
    return distance * np.stack([np.cos(az) * np.cos(t), np.sin(az) * np.cos(t), np.full(n, np.sin(t))], 1)


def random_view(rng, xyz):
    """A camera at 2.5-6 units from the points' centre, looking roughly at it, with an
    arbitrary roll: any rotation, large ones included. (R_cam_world, X0, the points'
    noiseless normalised image coordinates)."""
    from kembla.adjust.rotation import rotation_from_vector
    while True:
        R = rotation_from_vector(rng.uniform(-1, 1, 3) * rng.uniform(0, np.pi) / np.sqrt(3))
        X0 = xyz.mean(axis=0) + R.T @ np.array([0.0, 0.0, rng.uniform(2.5, 6.0)]) + rng.normal(0, 0.3, 3)
        Xc = (xyz - X0) @ R.T
        if np.all(Xc[:, 2] < -0.5):
            return R, X0, -Xc[:, :2] / Xc[:, 2:3]
