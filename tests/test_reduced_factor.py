"""The sparse (CHOLMOD) factor of the reduced normals against the dense (LAPACK) one:
solves, the inverse, the automatic choice, refusals of singular systems, and a whole
adjustment with its cofactors on both paths."""

import numpy as np
import pytest

from kembla.adjust import reduced_factor
from kembla.adjust.bundle import solve_bundle
from kembla.adjust.reduced_factor import (DenseFactor, SingularReducedNormals, SparseFactor, factor_scaled,
                                          use_sparse)

from test_few_rays import few_rays


def banded_spd(rng, n=1600, band=40):
    """A Jacobi-scaled SPD matrix with a band of non-zeros (a block's neighbours)."""
    A = np.zeros((n, n))
    for k in range(band):  # a loop over diagonals
        v = rng.normal(0.0, 0.1, n - k)
        A[np.arange(n - k), np.arange(k, n)] = v
    S = A @ A.T + np.eye(n)
    d = np.sqrt(np.diag(S))
    return S / d[:, None] / d[None, :]


def test_sparse_solve_and_inverse_equal_dense(rng):
    S = banded_spd(rng)
    b = rng.normal(size=(S.shape[0], 3))
    dense, sparse = DenseFactor(S), SparseFactor(S)
    assert np.abs(sparse.solve(b) - dense.solve(b)).max() < 1e-10 * np.abs(dense.solve(b)).max()
    Qd, Qs = dense.inverse(), sparse.inverse()
    assert np.abs(Qs - Qd).max() < 1e-10 * np.abs(Qd).max()
    assert np.abs(Qs @ S - np.eye(len(S))).max() < 1e-9


def test_automatic_choice(rng):
    S = banded_spd(rng)
    assert use_sparse(S) and isinstance(factor_scaled(S), SparseFactor)
    full = S + 0.01                       # every element non-zero
    assert not use_sparse(full)
    assert not use_sparse(S[:1000, :1000])  # small: dense whatever the fill


def test_singular_refused_on_both_paths(rng):
    S = banded_spd(rng)
    S[:, 7] = S[7, :] = 0.0
    S[7, 7] = -1.0                        # not positive definite
    for method in ("dense", "sparse"):
        with pytest.raises(SingularReducedNormals):
            factor_scaled(S, method)
    u = rng.normal(size=len(S))
    near = S.copy()
    near[7, 7] = 1.0
    near = near + 1e3 * np.outer(u, u)    # rank-one dominated: condition far above 1e15 after scaling
    near[:, 0] = near[0, :] = near[:, 1] = near[1, :] = 0.0
    near[[0, 1], [0, 1]] = 1.0
    near[0, 1] = near[1, 0] = 1.0 - 1e-17  # two identical unknowns
    for method in ("dense", "sparse"):
        with pytest.raises(SingularReducedNormals):
            factor_scaled(near, method)


def test_adjustment_and_cofactors_equal_on_both_paths(rng, monkeypatch):
    net, initial = few_rays(rng)
    solutions = {}
    for sparse in (False, True):
        monkeypatch.setattr(reduced_factor, "SPARSE_FROM", 0 if sparse else 10 ** 9)
        monkeypatch.setattr(reduced_factor, "SPARSE_BELOW", 1.01)
        sol = solve_bundle(net, initial)
        assert isinstance(sol._cho, SparseFactor if sparse else DenseFactor)
        solutions[sparse] = (sol, sol.cofactors.params(), sol.cofactors.point_blocks())
    (a, Pa, Qa), (b, Pb, Qb) = solutions[False], solutions[True]
    assert a.iterations == b.iterations
    assert np.abs(a.state.xyz - b.state.xyz).max() < 1e-9
    assert np.abs(Pa - Pb).max() < 1e-9 * np.abs(Pa).max()
    assert np.abs(Qa - Qb).max() < 1e-9 * np.abs(Qa).max()
