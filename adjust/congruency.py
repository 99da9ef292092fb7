"""Two-epoch deformation analysis: the global congruency test and the localisation of
the points that moved (Marshall 1989 §6.4, eq. 6.30-6.31; Pelzer 1971; Niemeier 1985;
Caspary 1987 ch. 6).

Each epoch is an adjustment's object points X̂ (n, 3) with their cofactors Q (3n, 3n),
a priori (σ0 = 1: observations weighted by their sigmas), its vᵀPv and redundancy f.
Between two epochs the differences and their cofactors are (eq. 6.31)

    d = X̂1 − X̂2,        Q_dd = Q1 + Q2,

and under the null hypothesis "no point moved" E(d) = 0. The test quantity

    Ω = dᵀ Q_dd⁺ d,      T = Ω / (h σ̂0²)  ~  F(h, f1 + f2)   (σ̂0² pooled)
                          T = Ω / h       ~  χ²(h) / h       (a priori σ0 = 1)

with h the rank of Q_dd and σ̂0² = (vᵀPv1 + vᵀPv2) / (f1 + f2), does not depend on the
datum of either epoch nor on the datum points chosen for d and Q_dd.

The datum. The epochs may have been adjusted in different datums (a free network, held
coordinates, a held image), which differ by a finite similarity. Epoch 2 is first moved
onto epoch 1 by the similarity (``adjust.datum.helmert_fit``) that fits it over the
tested points, its cofactors rotated and scaled with it (a fit over the datum points
instead leaves the second-order remainder of the linearised motion in d: on the test
network Ω then moved by up to 1e-7 of itself between datum choices). Then each epoch's cofactors
are S-transformed (``adjust.s_transform``) to inner constraints over the tested points
with the motions G_i at that epoch's own coordinates, the exact null space of its
normal equations, and both with G1 at epoch 1's, so that Q_dd has one null space; d is
S-transformed with G1. Every step maps a datum-free quantity, so Ω comes out the same,
to rounding, whatever datum either epoch was adjusted in; and for the chosen datum
points Baarda's S-transformation (one G) leaves Ω unchanged, so d and Q_dd are reported
in their datum while Ω and h are computed in the inner-constraint datum of the tested
points (the best conditioned). Scale: with ``scale`` the similarity and G include a
scale, which is then not tested; it must be set when the epochs' scale is a datum
choice (no distance observed), else a scale difference reads as a deformation.

Localisation (Niemeier 1985; Caspary 1987 §6.3): while the global test of the current
congruent set C rejects, the point j is removed whose removal lowers Ω most. With
everything in the datum of C and R = Q_dd⁺, the partition

    Ω_C = Ω_{C\\j} + d̄_jᵀ Q̄_jj⁻¹ d̄_j,     d̄_jᵀ Q̄_jj⁻¹ d̄_j = (R d)_jᵀ (R_jj)⁻¹ (R d)_j,

(d̄_j = d_j − Q_jF Q_FF⁺ d_F, Q̄_jj = Q_jj − Q_jF Q_FF⁺ Q_Fj in the datum of F = C\\j,
the Schur complement of R) gives every candidate's reduction from one pseudo-inverse
per step, not one per candidate. Each step refits the similarity and the datum over
the current set, so points that moved leave the datum as they are found.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from .datum import helmert_fit
from .s_transform import s_matrix_parts, s_transform, transform_cofactors, transform_vector

VARIANCE_MODES = ("pooled", "a_priori")
RANK_TOLERANCE = 1e-10  # eigenvalues below this fraction of the largest count as zero
MIN_ALPHA = 1e-10       # smaller sizes ask for critical values beyond the distributions' numerical tails


@dataclass
class Epoch:
    """One epoch: ``point_ids`` (n), adjusted coordinates ``xyz`` (n, 3), their a
    priori cofactors ``Q`` (3n, 3n, σ0 = 1, point by point X Y Z), the adjustment's
    ``vpv`` (vᵀPv) and ``redundancy`` f."""

    point_ids: list[str]
    xyz: np.ndarray
    Q: np.ndarray
    vpv: float
    redundancy: int

    def __post_init__(self):
        self.point_ids = [str(p) for p in self.point_ids]
        self.xyz = np.asarray(self.xyz, dtype=float)
        self.Q = np.asarray(self.Q, dtype=float)
        n = len(self.point_ids)
        if len(set(self.point_ids)) != n:
            raise ValueError("Epoch: point_ids must be unique")
        if self.xyz.shape != (n, 3):
            raise ValueError(f"Epoch: xyz must have shape ({n}, 3) for {n} point ids, got {self.xyz.shape}")
        if self.Q.shape != (3 * n, 3 * n):
            raise ValueError(f"Epoch: Q must have shape ({3 * n}, {3 * n}), got {self.Q.shape}")
        if not (np.isfinite(self.xyz).all() and np.isfinite(self.Q).all()):
            raise ValueError("Epoch: xyz and Q must be finite")
        if not (self.vpv >= 0 and int(self.redundancy) == self.redundancy and self.redundancy >= 0):
            raise ValueError(f"Epoch: vpv must be >= 0 and redundancy a whole number >= 0, "
                             f"got {self.vpv} and {self.redundancy}")
        self.vpv, self.redundancy = float(self.vpv), int(self.redundancy)

    def select(self, indices) -> "Epoch":
        """The epoch restricted to the points at ``indices`` (in that order)."""
        idx = np.asarray(indices, dtype=int)
        rows = coordinate_rows(idx)
        return Epoch([self.point_ids[i] for i in idx], self.xyz[idx], self.Q[np.ix_(rows, rows)],
                     self.vpv, self.redundancy)


def coordinate_rows(indices) -> np.ndarray:
    """The rows X Y Z of the points at ``indices`` in a (3n,) vector."""
    idx = np.asarray(indices, dtype=int)
    return (3 * idx[:, None] + np.arange(3)).ravel()


def epoch_from_result(result, point_ids=None) -> Epoch:
    """An :class:`Epoch` from an ``adjust.run.AdjustmentResult`` (or its
    ``adjust.bundle.Solution``): the adjusted points (all, or ``point_ids`` in that
    order), their joint cofactors Q (``adjust.covariance.Cofactors.joint``: a priori,
    whichever variance factor the result's ``covariance`` is scaled by), vᵀPv and the
    redundancy."""
    sol = getattr(result, "solution", result)
    ids = list(sol.net.point_ids)
    if point_ids is None:
        idx = np.arange(len(ids))
    else:
        where = {p: i for i, p in enumerate(ids)}
        missing = [str(p) for p in point_ids if str(p) not in where]
        if missing:
            raise ValueError(f"point_ids: not among the adjusted points: {', '.join(missing[:10])}"
                             + (" ..." if len(missing) > 10 else ""))
        idx = np.array([where[str(p)] for p in point_ids], dtype=int)
    Q = sol.cofactors.joint(idx)
    return Epoch([ids[i] for i in idx], sol.state.xyz[idx].copy(), Q, float(sol.cost), int(sol.redundancy))


def common_points(e1: Epoch, e2: Epoch) -> tuple[list[str], Epoch, Epoch]:
    """The ids both epochs share, in epoch 1's order, and both epochs restricted to them.
    Refuses (ValueError) fewer than four common points."""
    where2 = {p: i for i, p in enumerate(e2.point_ids)}
    i1 = [i for i, p in enumerate(e1.point_ids) if p in where2]
    if len(i1) < 4:
        raise ValueError(f"the epochs share {len(i1)} point(s); a congruency test needs at least 4")
    ids = [e1.point_ids[i] for i in i1]
    return ids, e1.select(i1), e2.select([where2[p] for p in ids])


@dataclass
class CongruencyTest:
    """The global congruency test of the points ``point_ids``: Ω = dᵀ Q_dd⁺ d, its
    degrees of freedom ``h`` (the numerical rank of Q_dd) and ``f`` (f1 + f2 with the
    pooled variance, inf a priori), the statistic ``T``, its ``critical`` value at
    ``alpha``, ``p``, ``rejected``; ``d`` (n, 3) = X̂1 − X̂2 (epoch 1 minus epoch 2,
    eq. 6.31) and ``Q_dd`` (3n, 3n) in the datum of ``datum_ids``; ``sigma0_squared``
    the variance factor T is divided by (σ̂0² pooled, or 1)."""

    point_ids: list[str]
    datum_ids: list[str]
    omega: float
    h: int
    f: float
    T: float
    critical: float
    p: float
    rejected: bool
    d: np.ndarray
    Q_dd: np.ndarray
    sigma0_squared: float
    variance: str
    alpha: float


def check_options(alpha: float, variance: str) -> None:
    """Refuse (ValueError) an ``alpha`` outside (0, 1) or an unknown ``variance``."""
    if variance not in VARIANCE_MODES:
        raise ValueError(f"variance must be one of {', '.join(VARIANCE_MODES)}, got {variance!r}")
    if not MIN_ALPHA <= float(alpha) <= 0.5:
        raise ValueError(f"alpha must lie in [{MIN_ALPHA:g}, 0.5], got {alpha!r}")


def variance_factor(e1: Epoch, e2: Epoch, variance: str) -> tuple[float, float]:
    """(σ0², f): pooled, σ̂0² = (vᵀPv1 + vᵀPv2) / (f1 + f2) with f = f1 + f2; a
    priori, (1, inf)."""
    if variance == "a_priori":
        return 1.0, np.inf
    f = e1.redundancy + e2.redundancy
    if f <= 0:
        raise ValueError("variance 'pooled' needs redundancy: both epochs have f = 0; use variance 'a_priori'")
    return (e1.vpv + e2.vpv) / f, float(f)


def statistic_and_critical(quadratic: float, h: int, sigma0_squared: float, f: float,
                      alpha: float) -> tuple[float, float, float]:
    """(T, critical value, p) of T = quadratic / (h σ0²): F(h, f), or χ²(h)/h for f = inf."""
    T = quadratic / (h * sigma0_squared)
    if np.isinf(f):
        return T, stats.chi2.isf(alpha, h) / h, float(stats.chi2.sf(quadratic / sigma0_squared, h))
    return T, float(stats.f.isf(alpha, h, f)), float(stats.f.sf(T, h, f))


def pseudo_inverse(Q: np.ndarray) -> tuple[np.ndarray, int]:
    """(Q⁺, rank) of a symmetric positive semi-definite Q by its eigen-decomposition,
    eigenvalues below ``RANK_TOLERANCE`` of the largest taken as zero."""
    lam, V = np.linalg.eigh(Q)
    keep = lam > RANK_TOLERANCE * max(lam[-1], 0.0)
    Vk = V[:, keep]
    return (Vk / lam[keep]) @ Vk.T, int(keep.sum())


def _block_transform(A: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(I ⊗ A) Q (I ⊗ A)ᵀ for a (3n, 3n) Q ordered point by point."""
    n = Q.shape[0] // 3
    Q4 = Q.reshape(n, 3, n, 3)
    return np.einsum("ab,ibjc,dc->iajd", A, Q4, A).reshape(3 * n, 3 * n)


def _own_datum(Q: np.ndarray, xyz: np.ndarray, mask: np.ndarray, scale: bool) -> np.ndarray:
    """An epoch's cofactors S-transformed onto ``mask`` with the motions at its own
    coordinates (whether its scale may be tested is :func:`check_scale`'s, once per call)."""
    G, H = s_matrix_parts(xyz, mask, scale)
    return transform_cofactors(G, H, Q)


def scale_observed(e: Epoch) -> bool:
    """Whether an epoch's coordinates determine their scale (an observed distance or
    control), whatever datum it was adjusted in: its cofactors S-transformed onto inner
    constraints without scale keep one rank more than with it. With scale a datum
    choice (a free network or minimal constraints without a distance) both ranks are
    3n − 7; comparing the variance of the scale motion alone would see only the free
    network. A datum outside the points (a held image with a held baseline) gives the
    points a variance in scale that is the datum's, not an observation's: it reads as
    observed here, and only the network's observations (a distance, control) can tell."""
    mask = np.ones(len(e.point_ids), bool)
    ranks = [pseudo_inverse(transform_cofactors(*s_matrix_parts(e.xyz, mask, with_scale), e.Q))[1]
             for with_scale in (False, True)]
    return ranks[0] > ranks[1]


def check_scale(a: Epoch, b: Epoch, scale: bool) -> None:
    """Refuse (ValueError) to test the scale of epochs whose scale is a datum choice."""
    if scale:
        return
    for which, e in (("epoch 1", a), ("epoch 2", b)):
        if not scale_observed(e):
            raise ValueError(f"{which}: its scale is a datum choice (no distance observed, no control): a scale "
                             f"difference cannot be tested; use scale=True")


def aligned_difference(e1: Epoch, e2: Epoch, mask: np.ndarray, scale: bool) -> tuple[np.ndarray, np.ndarray]:
    """(d (3n,) = X̂1 − X̂2, Q_dd (3n, 3n)) in the datum of the points ``mask``
    (inner constraints over them), epoch 2 first fitted to epoch 1 over those points
    (module docstring)."""
    s, R, t = helmert_fit(e2.xyz[mask], e1.xyz[mask], scale=scale)
    A = s * R
    x2 = e2.xyz @ A.T + t
    Q1 = _own_datum(e1.Q, e1.xyz, mask, scale)
    Q2 = _own_datum(_block_transform(A, e2.Q), x2, mask, scale)
    G, H = s_matrix_parts(e1.xyz, mask, scale)
    d = transform_vector(G, H, (e1.xyz - x2).ravel())
    return d, Q1 + transform_cofactors(G, H, Q2)


def ids_mask(ids: list[str], chosen, what: str) -> np.ndarray:
    """(n,) bool of the ``chosen`` point ids among ``ids`` (None: all); refuses ids
    that are not among them."""
    if chosen is None:
        return np.ones(len(ids), bool)
    where = {p: i for i, p in enumerate(ids)}
    chosen = [str(p) for p in chosen]
    missing = [p for p in chosen if p not in where]
    if missing:
        raise ValueError(f"{what}: not among the common points: {', '.join(missing[:10])}"
                         + (" ..." if len(missing) > 10 else ""))
    mask = np.zeros(len(ids), bool)
    mask[[where[p] for p in chosen]] = True
    return mask


@dataclass
class _SetTest:
    """A global test with what the localisation needs: d and Q_dd⁺ in the datum of the
    tested points."""

    test: CongruencyTest
    d_inner: np.ndarray
    Q_plus: np.ndarray


def _global_test(a: Epoch, b: Epoch, datum: np.ndarray, scale: bool, alpha: float, variance: str) -> _SetTest:
    """The global test of every point of the (common-point) epochs a and b."""
    n = len(a.point_ids)
    d, Q = aligned_difference(a, b, np.ones(n, bool), scale)
    Q_plus, h = pseudo_inverse(Q)
    if h == 0:
        raise ValueError("Q_dd is zero: the differences have no variance to test against")
    omega = float(d @ Q_plus @ d)
    s2, f = variance_factor(a, b, variance)
    T, critical, p = statistic_and_critical(omega, h, s2, f, alpha)
    d_out, Q_out = (d, Q) if datum.all() else s_transform(d, Q, a.xyz, datum, scale)
    datum_ids = [pid for pid, chosen in zip(a.point_ids, datum) if chosen]
    test = CongruencyTest(list(a.point_ids), datum_ids, omega, h, f, float(T),
                          float(critical), p, bool(T > critical), d_out.reshape(n, 3), Q_out, s2, variance,
                          float(alpha))
    return _SetTest(test, d, Q_plus)


def congruency_test(e1: Epoch, e2: Epoch, datum_points=None, scale: bool = False, alpha: float = 0.05,
                    variance: str = "pooled") -> CongruencyTest:
    """The global congruency test of the points the epochs share (module docstring;
    Marshall 1989 eq. 6.31, Pelzer 1971). ``datum_points``: the ids of the datum of the
    reported d and Q_dd (None: all common points; Ω does not depend on it); ``scale``:
    a scale difference is a datum motion, not tested; ``variance``: "pooled" (T ~ F(h,
    f1 + f2)) or "a_priori" (T ~ χ²(h)/h)."""
    check_options(alpha, variance)
    ids, a, b = common_points(e1, e2)
    check_scale(a, b, scale)
    return _global_test(a, b, ids_mask(ids, datum_points, "datum_points"), scale, alpha, variance).test


def partition_reductions(d: np.ndarray, Q_plus: np.ndarray) -> np.ndarray:
    """(n,) Ω − Ω without point j, for every point j: (R d)_jᵀ (R_jj)⁻¹ (R d)_j with
    R = Q_dd⁺, d and Q_dd in the datum of all n points (module docstring; Niemeier 1985)."""
    n = len(d) // 3
    w = (Q_plus @ d).reshape(n, 3)
    ar = np.arange(n)
    R_jj = Q_plus.reshape(n, 3, n, 3)[ar, :, ar, :]
    return np.einsum("ja,jab,jb->j", w, np.linalg.pinv(R_jj, hermitian=True), w)


def collinear_without_each(xyz: np.ndarray) -> np.ndarray:
    """(n,) bool: whether the points without point j lie on one line (or are fewer
    than three), for every j."""
    n = len(xyz)
    if n < 4:
        return np.ones(n, bool)
    total, outer = xyz.sum(axis=0), np.einsum("ia,ib->ab", xyz, xyz)
    mean = (total - xyz) / (n - 1)
    scatter = (outer - np.einsum("ia,ib->iab", xyz, xyz)) / (n - 1) - np.einsum("ia,ib->iab", mean, mean)
    lam = np.linalg.eigvalsh(scatter)
    return lam[:, 1] <= 1e-18 * np.maximum(lam[:, 2], 1e-300)


@dataclass
class PointMovement:
    """A point outside the congruent set: its ``displacement`` (3,) = X̂2 − X̂1 (epoch
    2 minus epoch 1) relative to the stable points, d̄_j = d_j − Q_jS Q_SS⁺ d_S in their
    datum S (the part of the stable points' noise correlated with it removed; Caspary
    1987), its ``covariance`` σ0² Q̄_jj, Q̄_jj = Q_jj − Q_jS Q_SS⁺ Q_Sj, and the test
    T = d̄_jᵀ Q̄_jj⁻¹ d̄_j / (3 σ0²) ~ F(3, f) (χ²(3)/3 a priori) with its ``critical``
    value, ``p`` and ``significant``."""

    point_id: str
    displacement: np.ndarray
    covariance: np.ndarray
    T: float
    critical: float
    p: float
    significant: bool


@dataclass
class LocalisationStep:
    """One removal: the point ``removed``, Ω of the set before (``omega_before``) and,
    by the partition, without the point (``omega_after``), the global ``T`` of the set
    before, and the point's own ``T_point`` = (Ω_before − Ω_after) / (3 σ0²)."""

    removed: str
    omega_before: float
    omega_after: float
    T: float
    T_point: float


@dataclass
class Localisation:
    """The localisation of moved points (module docstring): ``moved`` ids in the
    order they were removed, ``stable`` the congruent set, ``object_points`` the common
    points left out of the candidates (``datum_points``), ``points`` id ->
    :class:`PointMovement` of every point outside the stable set, ``final`` the global
    test of the stable set, ``steps`` and why it ``stopped`` ("congruent", or "too few
    points" when the set fell to three without being accepted), and the removed points
    ``readmitted`` to the stable set at the end (:func:`localise`)."""

    moved: list[str]
    stable: list[str]
    object_points: list[str]
    points: dict
    final: CongruencyTest
    steps: list = field(default_factory=list)
    stopped: str = "congruent"
    readmitted: list = field(default_factory=list)


def _point_movements(a: Epoch, b: Epoch, stable: np.ndarray, final: CongruencyTest, scale: bool,
                     alpha: float, objects: np.ndarray | None = None) -> dict:
    """:class:`PointMovement` of every point outside ``stable``, in the datum of the
    stable points (conditional on them). The ``objects`` (bool, the points that were not
    candidates for the datum) are tested at α/m, m of them (Bonferroni: together a
    false flag in at most α of the surveys), the others at α."""
    others = np.flatnonzero(~stable)
    if not len(others):
        return {}
    d, Q = aligned_difference(a, b, stable, scale)
    rs, rm = coordinate_rows(np.flatnonzero(stable)), coordinate_rows(others)
    A = Q[np.ix_(rm, rs)] @ pseudo_inverse(Q[np.ix_(rs, rs)])[0]
    m = len(others)
    dbar = (d[rm] - A @ d[rs]).reshape(m, 3)
    ar = np.arange(m)
    Q_mm = Q[np.ix_(rm, rm)].reshape(m, 3, m, 3)[ar, :, ar, :]
    Qbar = Q_mm - np.einsum("jas,sjb->jab", A.reshape(m, 3, -1), Q[np.ix_(rs, rm)].reshape(-1, m, 3))
    s2, f = final.sigma0_squared, final.f
    q = np.einsum("ja,jab,jb->j", dbar, np.linalg.inv(Qbar), dbar)
    objects = np.zeros(len(stable), bool) if objects is None else objects
    alpha_object = alpha / max(int(objects.sum()), 1)
    out = {}
    for k, j in enumerate(others):  # one record per point, the arithmetic above is vectorised
        T, critical, p = statistic_and_critical(float(q[k]), 3, s2, f, alpha_object if objects[j] else alpha)
        out[a.point_ids[j]] = PointMovement(a.point_ids[j], -dbar[k], s2 * Qbar[k], float(T), float(critical), p,
                                            bool(T > critical))
    return out


def _removal(a: Epoch, current: np.ndarray, set_test: _SetTest) -> tuple[int, float]:
    """(index among all points, reduction of Ω) of the point of the current set whose
    removal lowers Ω most, leaving a set not on one line."""
    idx = np.flatnonzero(current)
    t = partition_reductions(set_test.d_inner, set_test.Q_plus)
    t[collinear_without_each(a.xyz[idx])] = -np.inf
    k = int(np.argmax(t))
    return (int(idx[k]), float(t[k])) if np.isfinite(t[k]) else (-1, 0.0)


def point_test_rejects(step_T_point: float, m: int, sigma0_squared: float, f: float, alpha: float) -> bool:
    """Whether the largest single-point reduction of a set of ``m`` points, T_point =
    (Ω − Ω_{C\\j}) / (3 σ0²), exceeds F(3, f) (χ²(3)/3 a priori) at α/m: the
    Bonferroni bound keeps the chance of flagging a point of a congruent set at most α."""
    T, critical, _ = statistic_and_critical(3.0 * sigma0_squared * step_T_point, 3, sigma0_squared, f, alpha / m)
    return T > critical


def _congruent(a: Epoch, b: Epoch, current: np.ndarray, scale: bool, alpha: float, variance: str,
               point_test: bool) -> tuple[bool, _SetTest, int, float]:
    """(whether the set ``current`` is congruent: its global test accepts and, with
    ``point_test``, its best candidate passes the single-point test; the set's test; that
    candidate and its reduction of Ω, -1 and 0 where none can go)."""
    idx = np.flatnonzero(current)
    st = _global_test(a.select(idx), b.select(idx), np.ones(len(idx), bool), scale, alpha, variance)
    j, t = _removal(a, current, st) if len(idx) > 3 else (-1, 0.0)
    congruent = not st.test.rejected and not (point_test and j >= 0 and point_test_rejects(
        t / (3 * st.test.sigma0_squared), len(idx), st.test.sigma0_squared, st.test.f, alpha))
    return congruent, st, j, t


def _readmitted(a: Epoch, b: Epoch, current: np.ndarray, removed: np.ndarray, st: _SetTest, scale: bool,
                alpha: float, variance: str, point_test: bool) -> list[int]:
    """Points ``removed`` from the candidates taken back into the congruent set
    ``current`` (changed in place): each whose own test against the final set accepts, in order of that test, if the set
    stays congruent with it. A point removed early, when the datum still held points
    that moved, can be congruent with the final set."""
    movements = _point_movements(a, b, current, st.test, scale, alpha)
    where = {p: i for i, p in enumerate(a.point_ids)}
    back = []
    for m in sorted((m for m in movements.values() if not m.significant and removed[where[m.point_id]]),
                    key=lambda m: m.T):
        trial = current.copy()
        trial[where[m.point_id]] = True
        if _congruent(a, b, trial, scale, alpha, variance, point_test)[0]:
            current[where[m.point_id]] = True
            back.append(where[m.point_id])
    return back


def localise(e1: Epoch, e2: Epoch, alpha: float = 0.05, scale: bool = False, variance: str = "pooled",
             datum_points=None, point_test: bool = True) -> Localisation:
    """Iterative localisation of the points that moved between the epochs (module
    docstring): the candidates are ``datum_points`` (ids; None: every common point),
    the datum always the current congruent set; ``alpha``, ``scale``, ``variance`` as
    in :func:`congruency_test`. Displacements are epoch 2 minus epoch 1.

    ``point_test``: after the global test accepts, removal goes on while the best
    candidate's own reduction fails the single-point test (:func:`point_test_rejects`).
    The global test of a large set spreads one point's movement over h = 3n − 6 degrees
    of freedom: with 200 points one point moved by 6 σ left T below its critical
    value. Under no movement the two tests together flag a point in at most 2α of the
    surveys. When the set is congruent, removed points whose own test against it accepts
    are taken back where the set stays congruent (``readmitted``)."""
    check_options(alpha, variance)
    ids, a, b = common_points(e1, e2)
    check_scale(a, b, scale)
    candidates = ids_mask(ids, datum_points, "datum_points")
    if candidates.sum() < 3:
        raise ValueError(f"datum_points: {int(candidates.sum())} candidate point(s); at least 3 are needed")
    current, steps, stopped = candidates.copy(), [], "congruent"
    while True:
        congruent, st, j, t = _congruent(a, b, current, scale, alpha, variance, point_test)
        if congruent:
            break
        if j < 0:
            stopped = "too few points"
            break
        steps.append(LocalisationStep(ids[j], st.test.omega, st.test.omega - t, st.test.T,
                                      t / (3 * st.test.sigma0_squared)))
        current[j] = False
    back = (_readmitted(a, b, current, candidates & ~current, st, scale, alpha, variance, point_test)
            if stopped == "congruent" else [])
    if back:
        st = _congruent(a, b, current, scale, alpha, variance, point_test)[1]
    moved = [s.removed for s in steps if not current[ids.index(s.removed)]]
    points = _point_movements(a, b, current, st.test, scale, alpha, ~candidates)
    return Localisation(moved, [p for p, c in zip(ids, current) if c],
                        [p for p, c in zip(ids, candidates) if not c], points, st.test, steps, stopped,
                        [ids[j] for j in back])
