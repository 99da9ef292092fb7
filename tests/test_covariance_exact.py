"""Point marginals against a dense inverse of the whole normal matrix, in the datums
that a comparison with another program's covariance needs: the held image (a datum on
camera parameters only), any such datum reached by an S-transformation, and the
conditional covariance (a point's own 3×3 normal block inverted, what COLMAP's
``BACovariance.get_point_cov`` returns) against the marginal.

The free network's blocks against the bordered inverse are in tests/test_datum.py."""

import numpy as np
import pytest

from kembla.adjust.bundle import SolverOptions, solve_bundle
from kembla.adjust.covariance import Cofactors
from kembla.adjust.datum import DatumSpec
from kembla.adjust.simulate import convergent_network

from dense import analytic_jacobian

TIGHT = SolverOptions(tolerance=1e-13, max_iterations=60)


@pytest.fixture(scope="module")
def sim():
    return convergent_network(np.random.default_rng(7), n_points=25, n_images=6)


def _dense(sol, ix):
    """The whole normal matrix N = JᵀPJ (whitened J, loop-by-loop assembly) at the solution."""
    xy, cov = sol.net.observations_mm()
    J = analytic_jacobian(sol.net, sol.state, ix, xy, cov)
    return J.T @ J


def _point_rows(ix, p):
    return np.arange(ix.n1 + 3 * ix.point_slot[p], ix.n1 + 3 * ix.point_slot[p] + 3)


def test_held_image_marginals_equal_the_dense_inverse(sim):
    """Held image: its six exterior unknowns and one coordinate of another projection
    centre leave the normals; N is then regular and Q = N⁻¹ exactly."""
    sol = solve_bundle(sim.net, sim.initial, DatumSpec("image", image=1, scale_image=4), TIGHT)
    cf = Cofactors(sol)
    Q = np.linalg.inv(_dense(sol, cf.ix))
    n1 = cf.ix.n1
    ref = np.stack([Q[np.ix_(_point_rows(cf.ix, p), _point_rows(cf.ix, p))] for p in range(sim.net.n_points)])
    got = cf.point_blocks()
    assert np.abs(got - ref).max() < 1e-7 * np.abs(ref).max()
    assert np.abs(cf.params() - Q[:n1, :n1]).max() < 1e-7 * np.abs(Q[:n1, :n1]).max()


@pytest.mark.parametrize("datum", [DatumSpec("free"), DatumSpec("image", image=0, scale_image=3)])
def test_the_conditional_covariance_is_the_inverse_of_the_point_block(sim, datum):
    """Limiting error propagation N2_j⁻¹ (Marshall 1989 eq. 4.20) is the inverse of the
    point's own 3×3 block of the whole N, the same in every datum. In a datum on camera
    parameters only (the held image) the marginal exceeds it by E_j Q11 E_jᵀ, positive
    semi-definite; inner constraints over the points also subtract the datum's share,
    so there the marginal may fall below the conditional in some directions."""
    sol = solve_bundle(sim.net, sim.initial, datum, TIGHT)
    cf = Cofactors(sol)
    N = _dense(sol, cf.ix)  # at the output state: in the frame of the output cofactors
    ix = cf.ix
    ref = np.stack([np.linalg.inv(N[np.ix_(_point_rows(ix, p), _point_rows(ix, p))])
                    for p in range(sim.net.n_points)])
    lep = cf.limiting_point_blocks()
    assert np.abs(lep - ref).max() < 1e-8 * np.abs(ref).max()
    gap = np.linalg.eigvalsh(cf.point_blocks() - lep)
    if datum.kind == "image":
        assert gap.min() > -1e-9 * np.abs(ref).max()
    else:
        assert gap.min() < 0 < gap.max()


def test_a_datum_on_camera_parameters_leaves_the_private_part(sim):
    """An S-transformation S = I − G H, H = (CᵀG)⁻¹ Cᵀ, with C zero on the points
    (Marshall §8.2) leaves the points' private parts: from the solver's computational
    base, Q(j, j) = (E_j − G_j H1) Q11 (E_j − G_j H1)ᵀ + M_j and Q11' = S1 Q11 S1ᵀ.
    Checked against the dense inverse of N bordered by C, for a C like COLMAP's
    TWO_CAMS_FROM_WORLD gauge: the six exterior unknowns of one image and a mixed row
    (rotation and position) of another."""
    sol = solve_bundle(sim.net, sim.initial, DatumSpec("free"), TIGHT)
    cf = Cofactors(sol)
    ix, st = cf.ix, sol.lin_state
    n1 = ix.n1
    rng = np.random.default_rng(3)
    C1 = np.zeros((n1, 7))
    C1[ix.eo[2], np.arange(6)] = 1.0
    C1[ix.eo[4], 6] = rng.normal(size=6)
    H1 = np.linalg.solve(C1.T @ cf.G1, C1.T)
    S1 = np.eye(n1) - cf.G1 @ H1
    Q11 = S1 @ cf.Q11 @ S1.T
    A = cf.E - np.einsum("kag,gp->kap", cf.Gp, H1)  # E_j less G_j H1: S's rows of the points
    got = np.einsum("kap,pq,kbq->kab", A, cf.Q11, A) + cf.M
    # the dense reference at the same linearisation state, bordered by C
    xy, cov = sol.net.observations_mm()
    J = analytic_jacobian(sol.net, st, ix, xy, cov)
    N = J.T @ J
    n = N.shape[0]
    C = np.zeros((n, 7))
    C[:n1] = C1
    B = np.block([[N, C], [C.T, np.zeros((7, 7))]])
    Q = np.linalg.inv(B)[:n, :n]
    ref = np.stack([Q[np.ix_(_point_rows(ix, p), _point_rows(ix, p))] for p in range(sim.net.n_points)])
    assert np.abs(got - ref).max() < 1e-6 * np.abs(ref).max()
    assert np.abs(Q11 - Q[:n1, :n1]).max() < 1e-6 * np.abs(Q[:n1, :n1]).max()
