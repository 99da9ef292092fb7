"""Dense, loop-by-loop assembly of the Jacobian: an independent reference for the
vectorised, blockwise code in adjust/ (small networks only)."""

import numpy as np

from kembla.adjust.auxiliary_observations import auxiliary_groups, control_blocks
from kembla.adjust.collinearity import image_equations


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


