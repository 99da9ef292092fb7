"""The fused collinearity kernels (``adjust.image_kernels``, what kembla runs) against an
independent array implementation (tests/reference_collinearity.py), on networks with
every interior parameter non-zero, correlated observation covariances and both residual
spaces. The Jacobians are also checked against finite differences (tests/test_jacobians.py)."""

import numpy as np
import pytest

from kembla.adjust import collinearity

import reference_collinearity as reference
from networks import kitchen_sink


def strong_distortion(io: np.ndarray) -> np.ndarray:
    """Interior parameters with every correction term large enough to matter."""
    io = io.copy()
    io[:, 3:10] = [2e-4, -3e-7, 4e-10, 3e-5, -2e-5, 1e-4, -5e-5]
    return io


def correlated(cov: np.ndarray, rng) -> np.ndarray:
    cov = cov.copy()
    rho = rng.uniform(-0.6, 0.6, len(cov))
    cov[:, 0, 1] = cov[:, 1, 0] = rho * np.sqrt(cov[:, 0, 0] * cov[:, 1, 1])
    return cov


@pytest.mark.parametrize("space", ["image", "corrected"])
@pytest.mark.parametrize("distorted", [False, True])
def test_kernels_match_array_implementation(rng, space, distorted):
    net, truth, initial, _ = kitchen_sink(rng, n_points=40)
    st = initial
    io = strong_distortion(st.io) if distorted else st.io
    xy, cov = net.observations_mm()
    cov = correlated(cov, rng)
    args = (io, st.R, st.X0, st.xyz, net.image_block[net.obs_image], net.obs_image, net.obs_point, xy, cov)
    got = collinearity.image_equations(*args, space=space)
    want = reference.image_equations(*args, space=space)
    for key in ("e", "v", "zc", "J"):
        scale = np.abs(want[key]).max()
        assert np.abs(got[key] - want[key]).max() <= 1e-11 * scale, key
    assert got["J_pt"].shape == want["J_pt"].shape


def test_residuals_alone_equal_the_full_evaluation(rng):
    net, truth, initial, _ = kitchen_sink(rng, n_points=20)
    st = initial
    xy, cov = net.observations_mm()
    args = (strong_distortion(st.io), st.R, st.X0, st.xyz, net.image_block[net.obs_image], net.obs_image,
            net.obs_point, xy, cov)
    out, at = collinearity.image_residuals(*args)
    full = collinearity.image_equations(*args)
    assert np.array_equal(out["e"], full["e"])
    assert np.array_equal(collinearity.add_image_jacobians(out, at)["J"], full["J"])


def test_unknown_space_refused(rng):
    net, truth, initial, _ = kitchen_sink(rng, n_points=12)
    xy, cov = net.observations_mm()
    with pytest.raises(ValueError, match="unknown residual space"):
        collinearity.image_residuals(initial.io, initial.R, initial.X0, initial.xyz, net.image_block[net.obs_image],
                                     net.obs_image, net.obs_point, xy, cov, space="forward")
