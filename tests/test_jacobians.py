"""Analytic Jacobians against central finite differences, for every parameter type
(interior, rotation, projection centre, object point) and every observation group."""

from dataclasses import replace

import numpy as np
import pytest

from adjust.auxiliary_observations import auxiliary_groups, control_blocks
from adjust.bundle import apply_step
from adjust.collinearity import image_equations
from adjust.unknowns import build_unknown_index

from networks import kitchen_sink


def residual_vector(net, st, ix, xy, cov):
    img = image_equations(st.io, st.R, st.X0, st.xyz, net.image_block[net.obs_image], net.obs_image,
                          net.obs_point, xy, cov, jacobians=False, space=net.residual_space)
    parts = [img["e"].ravel()]
    parts += [g.e.ravel() for g in auxiliary_groups(net, st, ix)]
    parts.append(control_blocks(net, st, ix)[1].ravel())
    return np.concatenate(parts)


def analytic_jacobian(net, st, ix, xy, cov):
    n = ix.n1 + 3 * ix.n2
    img = image_equations(st.io, st.R, st.X0, st.xyz, net.image_block[net.obs_image], net.obs_image,
                          net.obs_point, xy, cov, space=net.residual_space)
    m = len(net.obs_point)
    rows = []
    J = np.zeros((2 * m, n))
    idx = np.concatenate([ix.io[net.image_block[net.obs_image]], ix.eo[net.obs_image]], 1)
    Jl = np.concatenate([img["J_io"], img["J_eo"]], 2)
    for i in range(m):  # a plain loop is fine in a test: an independent assembly
        for a in range(16):
            if idx[i, a] >= 0:
                J[2 * i:2 * i + 2, idx[i, a]] += Jl[i, :, a]
        p = net.obs_point[i]
        for a in range(3):
            if ix.point_x1[p, a] >= 0:
                J[2 * i:2 * i + 2, ix.point_x1[p, a]] += img["J_pt"][i, :, a]
            elif ix.point_slot[p] >= 0 and not ix.point_fixed[p, a]:
                J[2 * i:2 * i + 2, ix.n1 + 3 * ix.point_slot[p] + a] += img["J_pt"][i, :, a]
    rows.append(J)
    for g in auxiliary_groups(net, st, ix):
        k, r, w = g.J.shape
        Jg = np.zeros((k * r, n))
        for q in range(k):
            for b in range(w):
                if g.idx[q, b] >= 0:
                    Jg[q * r:(q + 1) * r, g.idx[q, b]] += g.J[q, :, b]
        rows.append(Jg)
    slots, _, cJ = control_blocks(net, st, ix)
    Jc = np.zeros((3 * len(slots), n))
    for q, s in enumerate(slots):
        Jc[3 * q:3 * q + 3, ix.n1 + 3 * s:ix.n1 + 3 * s + 3] = cJ[q]
    rows.append(Jc)
    return np.concatenate(rows, axis=0)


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
