"""The Cholesky factor of the Jacobi-scaled reduced normals S (Marshall 1989 eq. 4.11),
dense (LAPACK) or sparse (CHOLMOD), and the solves and the inverse Q11 = S⁻¹ (eq. 4.13)
from it.

The reduced normals of a block whose images see only their neighbours (an aerial block,
a long façade) are mostly zeros; CHOLMOD's supernodal factor with a fill-reducing
ordering (through cholespy, which ships it with METIS) then takes a fraction of the
dense factor's n³/3 work. It is chosen where S has at least ``SPARSE_FROM`` unknowns and
under ``SPARSE_BELOW`` of its elements are non-zero; the dense factor otherwise, and for
every diagnosis of a singular system (``adjust.diagnostics``).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

SPARSE_FROM = 1500     # unknowns: below, the dense factor is fast whatever the fill
SPARSE_BELOW = 0.10    # fraction of non-zero elements of S under which CHOLMOD is used
INVERSE_CHUNK = 512    # columns of the identity solved at a time for the inverse


class SingularReducedNormals(ValueError):
    """The reduced normals are not (numerically) positive definite."""


class DenseFactor:
    """LAPACK's Cholesky factor of the scaled normals S / d dᵀ."""

    def __init__(self, Ss: np.ndarray):
        try:
            self.cho = sla.cho_factor(Ss, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            raise SingularReducedNormals("not positive definite") from None
        diag = np.abs(np.diag(self.cho[0]))
        if diag.min() ** 2 < 1e-15 * diag.max() ** 2:
            raise SingularReducedNormals("condition number above 1e15")

    def solve(self, b: np.ndarray) -> np.ndarray:
        return sla.cho_solve(self.cho, b, check_finite=False)

    def inverse(self) -> np.ndarray:
        """(S / d dᵀ)⁻¹, solved for the identity's columns."""
        return self.solve(np.eye(len(self.cho[0])))


class SparseFactor:
    """CHOLMOD's supernodal Cholesky factor of the scaled normals (cholespy)."""

    def __init__(self, Ss: np.ndarray):
        from cholespy import CholeskySolverD, MatrixType
        ii, jj = np.nonzero(Ss)
        self.n = Ss.shape[0]
        try:
            self.solver = CholeskySolverD(self.n, ii.astype(np.int32), jj.astype(np.int32),
                                          np.ascontiguousarray(Ss[ii, jj]), MatrixType.COO)
        except (ValueError, RuntimeError):
            raise SingularReducedNormals("not positive definite") from None
        # no pivots to read: a solve of a known vector, which loses its digits where the
        # dense factor's condition test would fail
        z = np.ones(self.n)
        x = self.solve(Ss @ z)
        if not np.all(np.isfinite(x)) or np.abs(x - z).max() > 1e-4:
            raise SingularReducedNormals("condition number too large")

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(b, dtype=np.float64)
        x = np.zeros_like(b)
        self.solver.solve(b, x)
        return x

    def inverse(self) -> np.ndarray:
        out = np.empty((self.n, self.n))
        for c in range(0, self.n, INVERSE_CHUNK):  # chunks of the identity's columns
            eye = np.zeros((self.n, min(INVERSE_CHUNK, self.n - c)))
            eye[np.arange(c, c + eye.shape[1]), np.arange(eye.shape[1])] = 1.0
            out[:, c:c + eye.shape[1]] = self.solve(eye)
        return (out + out.T) / 2


def use_sparse(Ss: np.ndarray) -> bool:
    """Whether CHOLMOD's factor should be used for S (module docstring)."""
    n = Ss.shape[0]
    return n >= SPARSE_FROM and np.count_nonzero(Ss) < SPARSE_BELOW * n * n


def factor_scaled(Ss: np.ndarray, method: str = "auto"):
    """The factor of the Jacobi-scaled normals: "dense", "sparse" or "auto"
    (:func:`use_sparse`). Raises :class:`SingularReducedNormals` where the dense factor
    fails (a sparse one that fails is retried dense, so that both accept the same
    networks)."""
    if method == "auto":
        method = "sparse" if use_sparse(Ss) else "dense"
    if method == "sparse":
        try:
            return SparseFactor(Ss)
        except SingularReducedNormals:
            pass  # the dense factor decides, with its own condition test, as for every network
    return DenseFactor(Ss)
