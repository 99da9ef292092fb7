"""Sensitivity of a two-epoch network: the minimum detectable deformation (Marshall 1989
§6.4, eq. 6.32-6.33; Niemeier 1985, 1987).

A deformation of known form g (n, 3) and unknown size a, d_A = a g (eq. 6.32), shifts the
global congruency test (``adjust.congruency``): Ω/σ0² is then non-central χ²(h, λ)
with λ = a² gᵀ Q_dd⁺ g / σ0², and T = Ω/(h σ̂0²) non-central F(h, f, λ). The test of
size α detects it with power 1 − β when λ reaches λ0(α, β, h, f), so the smallest
detectable size is (eq. 6.33)

    a_min = σ0 √(λ0 / gᵀ Q_dd⁺ g).

g and Q_dd are S-transformed onto a datum first (``adjust.s_transform``): the part of g
that is a rigid motion (with ``scale``, a similarity) is invisible to the test, and the
quadratic form is then the same in every datum.

Principal directions (Marshall 1989 §6.4, after Niemeier 1987): the largest eigenvalue of
a point's 3×3 cofactor block and its eigenvector, the point's worst-determined
direction. A critical movement is best detected orthogonal to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize, stats

from .congruency import pseudo_inverse
from .s_transform import datum_mask, s_transform


def _power(lam: float, alpha: float, h: int, f: float) -> float:
    """Power of the test of size α at non-centrality λ: χ²(h) for f = inf, else F(h, f)."""
    if lam <= 0.0:   # the size itself (scipy's ncf.sf is wrong at λ = 0)
        return float(alpha)
    if np.isinf(f):
        return float(stats.ncx2.sf(stats.chi2.isf(alpha, h), h, lam))
    return float(stats.ncf.sf(stats.f.isf(alpha, h, f), h, f, lam))


def noncentrality(alpha: float, beta: float, h: int, f: float = np.inf) -> float:
    """λ0: the non-centrality at which the test of size ``alpha`` (χ²(h) for f = inf,
    F(h, f) otherwise) has power 1 − ``beta`` (Niemeier 1985; the values of Baarda's
    nomogram for h = 1: α = 0.001, β = 0.20 gives λ0 = 17.07, δ0 = √λ0 = 4.13)."""
    if not (0.0 < alpha < 1.0 and 0.0 < beta < 1.0 and alpha < 1.0 - beta):
        raise ValueError(f"noncentrality needs 0 < alpha < 1 - beta < 1, got alpha {alpha}, beta {beta}")
    if int(h) != h or h < 1 or not f > 0:
        raise ValueError(f"noncentrality needs whole h >= 1 and f > 0, got h {h}, f {f}")
    h = int(h)
    target = 1.0 - beta
    upper = 10.0 + 2.0 * h
    while _power(upper, alpha, h, f) < target:
        upper *= 2.0
        if upper > 1e12:
            raise ValueError(f"noncentrality: no λ below 1e12 gives power {target:g} at alpha {alpha:g} "
                             f"(h {h}, f {f:g})")
    return float(optimize.brentq(lambda lam: _power(lam, alpha, h, f) - target, 0.0, upper, xtol=1e-12, rtol=1e-12))


@dataclass
class MinimumDeformation:
    """The minimum detectable deformation d_min = a_min g (n, 3) of eq. 6.33, with the
    non-centrality ``lambda0`` and the test's degrees of freedom ``h`` (and ``f``)."""

    a_min: float
    d_min: np.ndarray
    lambda0: float
    h: int
    f: float


def minimum_detectable_deformation(g: np.ndarray, Q_dd: np.ndarray, xyz: np.ndarray, alpha: float = 0.05,
                                   beta: float = 0.20, sigma0: float = 1.0, scale: bool = False,
                                   f: float = np.inf, h: int | None = None,
                                   datum_points=None) -> MinimumDeformation:
    """a_min = σ0 √(λ0 / gᵀ Q_dd⁺ g) (Marshall 1989 eq. 6.33) for the deformation form
    ``g`` (n, 3) or (3n,), with the cofactors of the differences ``Q_dd`` (3n, 3n, e.g.
    ``CongruencyTest.Q_dd``) at the points ``xyz`` (n, 3). g and Q_dd are S-transformed
    onto ``datum_points`` (bool mask or indices; None: all points; the result does not
    depend on it), with a scale among the datum motions when ``scale``. λ0 from
    :func:`noncentrality` with ``f`` (inf: the χ² test with the a priori σ0; f1 + f2:
    the F test with the pooled variance); ``h`` defaults to the rank of Q_dd, the
    global congruency test's degrees of freedom. Refuses (ValueError) a g that is a
    datum motion throughout, or one Q_dd gives no information on."""
    xyz = np.asarray(xyz, float)
    n = len(xyz)
    g = np.asarray(g, float).reshape(-1)
    if g.size != 3 * n:
        raise ValueError(f"g: expected {3 * n} values (3 per point), got {g.size}")
    mask = np.ones(n, bool) if datum_points is None else datum_mask(datum_points, n)
    gs, Qs = s_transform(g, Q_dd, xyz, mask, scale)
    g_inner, _ = s_transform(g, None, xyz, np.ones(n, bool), scale)  # orthogonal projection: its size is meaningful
    if not np.linalg.norm(g_inner) > 1e-9 * np.linalg.norm(g):
        raise ValueError("g: the deformation is a " + ("similarity" if scale else "rigid") + " motion of the "
                         "points (or zero), which the congruency test cannot see")
    Q_plus, rank = pseudo_inverse(Qs)
    q = float(gs @ Q_plus @ gs)
    if not q > 0:
        raise ValueError("g: the deformation lies in the null space of Q_dd")
    h = rank if h is None else int(h)
    lam0 = noncentrality(alpha, beta, h, f)
    a_min = float(sigma0 * np.sqrt(lam0 / q))
    return MinimumDeformation(a_min, (a_min * g).reshape(n, 3), lam0, h, f)


def _point_blocks(Q_dd_or_blocks: np.ndarray) -> np.ndarray:
    """(n, 3, 3) diagonal blocks of a (3n, 3n) matrix, or the blocks as given."""
    Q = np.asarray(Q_dd_or_blocks, float)
    if Q.ndim == 3 and Q.shape[1:] == (3, 3):
        return Q
    if Q.ndim == 2 and Q.shape[0] == Q.shape[1] and Q.shape[0] % 3 == 0:
        n = Q.shape[0] // 3
        ar = np.arange(n)
        return Q.reshape(n, 3, n, 3)[ar, :, ar, :]
    raise ValueError(f"expected a (3n, 3n) matrix or (n, 3, 3) blocks, got shape {Q.shape}")


def principal_directions(Q_dd_or_blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per point the largest eigenvalue (n,) of its 3×3 cofactor block and its unit
    eigenvector (n, 3), the worst-determined direction (Marshall 1989 §6.4), from a
    (3n, 3n) matrix or (n, 3, 3) blocks."""
    lam, V = np.linalg.eigh(_point_blocks(Q_dd_or_blocks))
    return lam[:, -1], V[:, :, -1]


def angle_to_principal(g: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(n,) angle in degrees, 0 to 90, between each point's movement g_j (n, 3) and its
    principal direction (n, 3); NaN where the point does not move."""
    g = np.asarray(g, float).reshape(-1, 3)
    u = np.asarray(directions, float).reshape(-1, 3)
    norm = np.linalg.norm(g, axis=1) * np.linalg.norm(u, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.abs(np.einsum("ja,ja->j", g, u)) / norm
    return np.where(norm > 0, np.degrees(np.arccos(np.clip(cos, 0.0, 1.0))), np.nan)
