"""The blockwise reduction of the normal equations (N̄ by its non-zero row-blocks,
adjust.normals.Coupling) against the dense path and the dense loop-by-loop Jacobian of
tests/dense.py: on a network with 3–4 rays per point and on the shared test networks."""

import numpy as np
import pytest

from kembla.adjust import normals
from kembla.adjust.bundle import solve_bundle
from kembla.adjust.camera import Camera
from kembla.adjust.datum import computational_base
from kembla.adjust.network import CameraSetup, Network, State
from kembla.adjust.normals import back_substitute, linearise, reduce_normals
from kembla.adjust.simulate import look_at, perturbed, simulate_observations
from kembla.adjust.unknowns import build_unknown_index

from dense import analytic_jacobian
from networks import free_network, kitchen_sink


def few_rays(rng, n_images=16, n_points=300):
    """A ring of images, each point seen by the 3 or 4 consecutive images nearest its
    azimuth; c, xp, yp, K1, K2 free. Returns (net, initial)."""
    cam = Camera(c=24.0, width_px=5616, height_px=3744, pixel_pitch_mm=(0.0064, 0.0064),
                 xp=0.05, yp=-0.03, K1=-1.5e-4, K2=2.0e-7)
    az = np.linspace(0.0, 2 * np.pi, n_images, endpoint=False)
    X0 = np.stack([3.0 * np.cos(az), 3.0 * np.sin(az), np.where(np.arange(n_images) % 2, -0.4, 0.8)], 1)
    R = np.stack([look_at(X0[j], np.zeros(3), kappa=np.radians(90.0 * (j % 2))) for j in range(n_images)])
    rays = rng.integers(3, 5, n_points)
    first = rng.integers(0, n_images, n_points)
    theta = az[first] + (rays - 1) / 2 * (2 * np.pi / n_images)
    r = rng.uniform(0.2, 1.0, n_points)
    xyz = np.stack([r * np.cos(theta), r * np.sin(theta), rng.uniform(-0.5, 0.5, n_points)], 1)
    pt = np.repeat(np.arange(n_points), rays)
    img = (first[pt] + np.arange(len(pt)) - np.repeat(np.cumsum(rays) - rays, rays)) % n_images
    setup = CameraSetup.self_calibrating(cam, free=("c", "xp", "yp", "K1", "K2"))
    template = Network([setup], [f"{j}" for j in range(n_images)], np.zeros(n_images, int),
                       [f"{i}" for i in range(n_points)], img, pt, np.zeros((len(img), 2)), np.full(len(img), 0.2))
    truth = State.from_network(template, R, X0, xyz)
    net, _ = simulate_observations(template, truth, [cam], 0.2, rng)
    return net, perturbed(truth, rng, 1e-3, 2.0)


def _cases(rng):
    net, initial = few_rays(rng)
    yield "few rays", net, initial, computational_base(net, initial, False)
    sim = free_network(rng)
    yield "free network", sim.net, sim.initial, computational_base(sim.net, sim.initial, False)
    net, _, initial, _ = kitchen_sink(rng)
    yield "kitchen sink", net, initial, None


def _close(a, b, what):
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(np.abs(b).max(), 1e-300), err_msg=what)


@pytest.mark.parametrize("damping", [0.0, 1e-3])
def test_blockwise_reduction_equals_dense(rng, damping):
    for name, net, initial, fixed in _cases(rng):
        ix = build_unknown_index(net, fixed)
        lin = linearise(net, initial, ix, *net.observations_mm())
        blocks = reduce_normals(lin, damping, method="blocks")
        dense = reduce_normals(lin, damping, method="dense")
        _close(blocks.S, dense.S, f"{name}: S")
        _close(blocks.k, dense.k, f"{name}: k")
        # B = N2_j⁻¹ N̄_jᵀ from the dense N̄, against the one formed from N̄'s blocks
        n1, n2 = lin.N1.shape[0], lin.N2.shape[0]
        B = dense.M @ np.transpose(lin.Nbar.reshape(n1, n2, 3), (1, 2, 0))
        _close(lin.coupling.inverse_times_transpose(blocks.M), B, f"{name}: B")
        dx1 = np.linalg.solve(dense.S, dense.k)
        # the back-substitution from the dense B: M rhs2 - B dx1
        ref = np.einsum("kab,kb->ka", dense.M, lin.rhs2) - np.einsum("kap,p->ka", B, dx1)
        _close(back_substitute(lin, blocks, dx1), ref, f"{name}: back-substitution")


def test_coupling_equals_dense_jacobian(rng):
    """N̄ from its blocks is the camera x point part of JᵀJ of the loop-by-loop Jacobian."""
    net, initial = few_rays(rng, n_images=8, n_points=40)
    ix = build_unknown_index(net, computational_base(net, initial, False))
    xy, cov = net.observations_mm()
    lin = linearise(net, initial, ix, xy, cov)
    J = analytic_jacobian(net, initial, ix, xy, cov)
    N = J.T @ J
    _close(lin.Nbar, N[:ix.n1, ix.n1:], "N̄")
    _close(lin.N1, N[:ix.n1, :ix.n1], "N1")


def test_automatic_choice_by_sparsity(rng):
    net, initial = few_rays(rng, n_images=60, n_points=600)
    ix = build_unknown_index(net, computational_base(net, initial, False))
    lin = linearise(net, initial, ix, *net.observations_mm())
    assert lin.coupling.pair_work() < normals.BLOCKWISE_BELOW * 3 * ix.n1 ** 2 * ix.n2  # blockwise
    sim = free_network(rng)  # every point in nearly every image: the dense product
    ix = build_unknown_index(sim.net, computational_base(sim.net, sim.initial, False))
    lin = linearise(sim.net, sim.initial, ix, *sim.net.observations_mm())
    assert lin.coupling.pair_work() > normals.BLOCKWISE_BELOW * 3 * ix.n1 ** 2 * ix.n2


def test_solution_and_cofactors_equal_on_both_paths(rng, monkeypatch):
    """The whole adjustment and every cofactor block, the reduction forced each way."""
    net, initial = few_rays(rng)
    solved = {}
    for name, below in (("dense", 0.0), ("blocks", np.inf)):
        monkeypatch.setattr(normals, "BLOCKWISE_BELOW", below)
        sol = solve_bundle(net, initial)
        solved[name] = (sol, sol.cofactors.params(), sol.cofactors.point_blocks())
    (a, pa, qa), (b, pb, qb) = solved["blocks"], solved["dense"]
    assert a.iterations == b.iterations and a.converged
    _close(a.state.xyz, b.state.xyz, "points")
    _close(a.state.io, b.state.io, "interior")
    assert a.sigma0 == pytest.approx(b.sigma0, rel=1e-10)
    _close(pa, pb, "parameter cofactors")
    _close(qa, qb, "point cofactors")


def test_products_with_E_equal_the_dense_E(rng):
    """Cofactors.E_times / E_transpose_times against the dense E, with coupled points
    (the kitchen sink's distances) and a free network's column map; λ_max by Lanczos
    on them against the eigenvalues of the dense joint covariance."""
    from kembla.adjust.datum import DatumSpec
    from kembla.adjust.precision import lambda_max
    net, initial = few_rays(rng, n_points=150)
    ks, _, ks_initial, _ = kitchen_sink(rng)
    for sol in (solve_bundle(net, initial), solve_bundle(ks, ks_initial, DatumSpec(kind="control"))):
        cf = sol.cofactors
        n, n1 = cf.E.shape[0], cf.E.shape[2]
        z, x = rng.normal(size=n1), rng.normal(size=(n, 3))
        _close(cf.E_times(z), (cf.E.reshape(-1, n1) @ z).reshape(n, 3), "E z")
        _close(cf.E_transpose_times(x), cf.E.reshape(-1, n1).T @ x.ravel(), "Eᵀ x")
    cf = solve_bundle(net, initial).cofactors  # 150 points: λ_max by Lanczos, not the dense matrix
    dense = np.linalg.eigvalsh(cf.joint(np.arange(net.n_points))).max()
    assert lambda_max(cf, 1.0) == pytest.approx(dense, rel=1e-6)


@pytest.mark.parametrize("network", ["few rays", "kitchen sink"])
def test_cofactors_from_blocks_equal_the_dense_products(rng, monkeypatch, network):
    """The point cofactors, the free network's S-transformation and λ_max with E's
    products from the blocks of N̄ against the same with the dense E; the kitchen
    sink has coupled points (distances) and control."""
    from kembla.adjust.covariance import Cofactors
    from kembla.adjust.datum import DatumSpec
    from kembla.adjust.precision import lambda_max
    if network == "few rays":
        sol = solve_bundle(*few_rays(rng, n_points=150))
    else:
        net, _, initial, _ = kitchen_sink(rng, n_points=120)
        sol = solve_bundle(net, initial, DatumSpec(kind="control"))
    out = {}
    for sparse in (True, False):
        monkeypatch.setattr(Cofactors, "E_is_sparse", lambda self, s=sparse: s)
        cf = Cofactors(sol)
        free = cf.G1 is not None
        out[sparse] = (cf.params(), cf.point_blocks(), cf.U if free else 0.0, cf.V if free else 0.0,
                       lambda_max(cf, 1.0))
    for what, a, b in zip(("parameters", "points", "U", "V"), out[True], out[False]):
        _close(np.asarray(a), np.asarray(b), what)
    assert out[True][4] == pytest.approx(out[False][4], rel=1e-8)


@pytest.mark.parametrize("network", ["few rays", "kitchen sink"])
def test_residual_cofactor_blocks_from_N_bar_equal_the_dense_E(rng, network):
    """The image observations' residual cofactor blocks R_i and rows Q_{point,·} J_iᵀ
    from the blocks of N̄ against those from the dense E Q11 product (free network; the
    kitchen sink's coupled points and control), and the observations left out of a
    solution (``readmission_tests``' path)."""
    from types import SimpleNamespace

    from kembla.adjust.collinearity import image_equations
    from kembla.adjust.datum import DatumSpec
    from kembla.adjust.reliability import residual_cofactor_blocks
    if network == "few rays":
        sol = solve_bundle(*few_rays(rng, n_points=150))
    else:
        net, _, initial, _ = kitchen_sink(rng, n_points=120)
        sol = solve_bundle(net, initial, DatumSpec(kind="control"))
    cf = sol.cofactors
    if network == "kitchen sink":  # coupled points are eliminated by no block of N̄
        assert not np.isin(cf._selector[0], cf.ix.slot_points).any() and len(cf._selector[0])
    Rb, Pb = residual_cofactor_blocks(sol, cf, method="blocks")
    Rd, Pd = residual_cofactor_blocks(sol, cf, method="dense")
    _close(Rb, Rd, "R")
    _close(Pb, Pd, "Q_{point,·} Jᵀ")
    # observations outside the solution: the same observations, the linearisation redone
    net, st = sol.net, sol.lin_state if sol.lin_state is not None else sol.state
    xy, cov = net.observations_mm()
    img = image_equations(st.io, st.R, st.X0, st.xyz, net.image_block[net.obs_image], net.obs_image,
                          net.obs_point, xy, cov, space=net.residual_space)
    other = SimpleNamespace(net=net, lin=SimpleNamespace(image=img))
    _close(residual_cofactor_blocks(other, cf, method="blocks")[0],
           residual_cofactor_blocks(other, cf, method="dense")[0], "R, outside")


def test_residual_cofactor_blocks_choice(rng):
    """"auto" takes the blocks of N̄ where E is mostly zeros, the dense E otherwise."""
    from kembla.adjust import reliability
    from kembla.adjust.covariance import Cofactors
    sol = solve_bundle(*few_rays(rng, n_points=150))
    chosen = []
    original = reliability._camera_point_times_A_blocks

    def spy(*args):
        chosen.append("blocks")
        return original(*args)
    for sparse in (True, False):
        cf = Cofactors(sol)
        cf.E_is_sparse = lambda s=sparse: s
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(reliability, "_camera_point_times_A_blocks", spy)
            R = reliability.residual_cofactor_blocks(sol, cf)[0]
        chosen.append(sparse)
        _close(R, reliability.residual_cofactor_blocks(sol, cf, method="dense")[0], "R")
    assert chosen == ["blocks", True, False]
