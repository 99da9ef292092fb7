"""Several cameras, interior orientation free per image, 2x2 observation covariances,
and the diagnostics of networks that cannot be adjusted."""

from dataclasses import replace

import numpy as np
import pytest

from kembla.adjust.bundle import SolverOptions, solve_bundle, factor
from kembla.adjust.covariance import Cofactors
from kembla.adjust.datum import DatumSpec
from kembla.adjust.errors import AdjustmentError
from kembla.adjust.network import CameraSetup
from kembla.adjust.simulate import convergent_network, default_camera, simulate_observations
from kembla.adjust.unknowns import build_unknown_index

from dense import analytic_jacobian


def two_camera_network(rng):
    """Images 1-4 with camera A (shared IO), 5-8 with camera B, whose c, xp, yp are free
    per image; weighted control on six points; a full 2x2 covariance per observation."""
    sim = convergent_network(rng, n_points=30, n_images=8)
    net, truth = sim.net, sim.truth
    camA = net.cameras[0].camera
    camB = replace(default_camera(), id="B", c=16.0, K1=-1e-4)
    setupA = CameraSetup.self_calibrating(camA, free=("c", "xp", "yp", "K1", "K2", "P1", "P2"))
    setupB = CameraSetup.self_calibrating(camB, free=("c", "xp", "yp"), per_image=True)
    image_camera = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    cp = np.arange(6)
    tmpl = replace(net, cameras=[setupA, setupB], image_camera=image_camera, control_point=cp,
                   control_xyz=truth.xyz[cp], control_cov=np.repeat((1e-3 * np.eye(3))[None] ** 2, 6, 0))
    io = np.array([camA.io_vector()] + [camB.io_vector()] * 4)
    io[1:, 0] += rng.normal(0, 0.01, 4)  # each image of camera B its own c
    truth = replace(truth, io=io)
    new, _ = simulate_observations(tmpl, truth, [camA, camB], 0.1, rng)
    cov = np.repeat(np.array([[0.01, 0.004], [0.004, 0.02]])[None], len(new.obs_point), 0)
    return replace(new, obs_cov_px=cov), truth


def test_two_cameras_and_per_image_interior_orientation(rng):
    net, truth = two_camera_network(rng)
    assert net.n_blocks == 5  # camera A, and one block per image of camera B
    initial = truth.copy()
    initial.io[:, 0] *= 1.001
    sol = solve_bundle(net, initial, DatumSpec("control"), SolverOptions(tolerance=1e-10))
    assert sol.converged
    cf = Cofactors(sol)
    Q = cf.params()
    xy, cov = net.observations_mm()
    J = analytic_jacobian(net, sol.state, cf.ix, xy, cov)
    Qd = np.linalg.inv(J.T @ J)[:cf.ix.n1, :cf.ix.n1]
    assert np.abs(Q - Qd).max() < 1e-7 * np.abs(Qd).max()
    # every per-image principal distance of camera B is recovered within its sigma bound
    for b in range(1, 5):
        k = cf.ix.io[b, 0]
        assert abs(sol.state.io[b, 0] - truth.io[b, 0]) < 5 * np.sqrt(Q[k, k]) * sol.sigma0
    assert 0.8 < sol.sigma0 < 1.2  # the 2x2 covariance is what the noise has


def test_camera_without_images_is_named(rng):
    sim = convergent_network(rng, n_points=20)
    extra = CameraSetup.self_calibrating(replace(default_camera(), id="spare"))
    net = replace(sim.net, cameras=sim.net.cameras + [extra])
    with pytest.raises(AdjustmentError, match="camera spare has free interior parameters but no images"):
        solve_bundle(net, replace(sim.initial, io=np.vstack([sim.initial.io, sim.initial.io])))


def test_parallel_rays_are_named(rng):
    sim = convergent_network(rng, n_points=20, n_images=4)
    st = sim.initial.copy()
    st.X0[1] = st.X0[0]  # the second image taken from the same place
    st.R[1] = st.R[0]
    only = np.isin(sim.net.obs_image, [0, 1])
    net = replace(sim.net, obs_image=sim.net.obs_image[only], obs_point=sim.net.obs_point[only],
                  obs_uv=sim.net.obs_uv[only], obs_cov_px=sim.net.obs_cov_px[only],
                  image_ids=sim.net.image_ids, image_camera=sim.net.image_camera)
    keep_images = np.unique(net.obs_image)
    assert len(keep_images) == 2
    net = replace(net, image_ids=[net.image_ids[i] for i in keep_images], image_camera=net.image_camera[keep_images],
                  obs_image=np.searchsorted(keep_images, net.obs_image))
    st = replace(st, R=st.R[keep_images], X0=st.X0[keep_images])
    with pytest.raises(AdjustmentError, match="parallel rays.*same place"):
        solve_bundle(net, st)


def test_singular_reduced_normals_name_the_unknowns(rng):
    sim = convergent_network(rng, n_points=20)
    ix = build_unknown_index(sim.net)
    n = ix.n1
    A = rng.normal(size=(n + 10, n))
    A[:, 3] = A[:, 4]  # two unknowns with identical columns: K1 and K2 of the camera
    with pytest.raises(AdjustmentError, match=r"K1 of camera sim.*K2 of camera sim|K2 of camera sim.*K1 of camera sim"):
        factor(A.T @ A, ix, sim.net, "test")
