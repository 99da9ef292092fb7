"""Analytic Jacobians against central finite differences, for every parameter type
(interior, rotation, projection centre, object point) and every observation group."""

from dataclasses import replace

import numpy as np
import pytest

from kembla.adjust.bundle import apply_step
from kembla.adjust.unknowns import build_unknown_index

from dense import analytic_jacobian, residual_vector
from networks import kitchen_sink


@pytest.mark.parametrize("space", ["image", "corrected"])
def test_jacobian_matches_finite_differences(rng, space):
    net, truth, initial, _ = kitchen_sink(rng, n_points=16)
    net = replace(net, residual_space=space)
    st = initial
    ix = build_unknown_index(net)
    xy, cov = net.observations_mm()
    J = analytic_jacobian(net, st, ix, xy, cov)
    kinds = {}
    for col in range(J.shape[1]):
        # a step that changes the whitened residuals by about 1e-4
        h = 1e-4 / np.abs(J[:, col]).max()
        if col < ix.n1:
            kind, _, name = ix.labels[col]
            dx1 = np.zeros(ix.n1)
            dx1[col] = h
            step = (lambda s: apply_step(st, ix, s * dx1, np.zeros((ix.n2, 3))))
            key = f"{kind}:{name}"
        else:
            dx2 = np.zeros(3 * ix.n2)
            dx2[col - ix.n1] = h
            step = (lambda s: apply_step(st, ix, np.zeros(ix.n1), s * dx2.reshape(-1, 3)))
            key = "pt:xyz"
        fd = (residual_vector(net, step(1.0), ix, xy, cov) - residual_vector(net, step(-1.0), ix, xy, cov)) / (2 * h)
        ref = np.abs(J[:, col]).max()
        err = np.abs(fd - J[:, col]).max() / max(ref, 1e-300)
        kinds[key] = max(kinds.get(key, 0.0), err)
    # every parameter type was exercised
    for need in ["io:c", "io:xp", "io:K1", "io:K3", "io:P2", "io:B1", "io:B2", "eo:rx", "eo:Z0", "pt:X", "pt:xyz"]:
        assert need in kinds, need
    bad = {k: v for k, v in kinds.items() if v > 1e-5}
    assert not bad, bad
