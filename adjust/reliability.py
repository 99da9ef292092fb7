"""Reliability of the image observations: redundancy numbers, data snooping, minimal
detectable biases and their effect on the object points (Marshall 1989 §6.3; Baarda
1968; Förstner 1987; Pope 1976).

Everything is computed in the whitened observation space of the final linearisation,
where the observations have unit cofactor and the whitened design matrix is J. The
residual cofactor is then ``R = I − J Q Jᵀ`` with Q the cofactor of the unknowns; its
2 x 2 block of every image observation needs only that observation's unknowns (the 16
camera columns of its image and the 3 of its point), so it is formed blockwise through
the reduced normals (``adjust.covariance.Cofactors``: Q11, and E_k, M_k of each point),
never as the full matrix. R is datum invariant, so the cofactors of the computational
base are used as they are (no S-transformation).

With the whitening L (e = L v, P = Lᵀ L), per coordinate a of an
observation (Baarda's one-dimensional alternative, a bias in that coordinate):

* redundancy number r_a = (Q_vv P)_aa = (L⁻¹ R L)_aa, Σ over all observations = the
  redundancy (minus the auxiliary observations' share); r_i = trace R_i per point;
* w-test w_a = (P v)_a / sqrt((P Q_vv P)_aa) with P Q_vv P = Lᵀ R L, N(0, 1) without a blunder (a priori σ0);
* Pope's τ_a = w_a / σ̂0, compared with the τ distribution's critical value
  τ_c = sqrt(r) t / sqrt(r − 1 + t²), t the Student quantile with r − 1 degrees of
  freedom (Pope 1976);
* minimal detectable bias ∇_a = δ0 / sqrt((P Q_vv P)_aa), δ0 = N⁻¹(1 − α0/2) + N⁻¹(β0)
  (Baarda's non-centrality: 4.13 for α0 = 0.001, β0 = 0.8);
* external reliability: Baarda's δ̄_a = δ0 sqrt((1 − f_a) / f_a), the largest effect of
  an undetected bias of one MDB on any function of the unknowns, in units of that
  function's sigma (datum invariant); and, for an absolute datum, the effect on its own
  object point ∇x = Q_{x,·} Aᵀ P ∇ e_a (object units). In a free network that effect
  depends on the datum, so it is not given;
* testability: an observation component whose redundancy number is below
  ``TESTABLE_REDUNDANCY`` (1e-3) is *not testable*: it has no w, τ, MDB or δ̄ (NaN in
  the arrays, ``testable`` false). Its residual shows less than a thousandth of a
  blunder in it, so any test of it is a test of rounding: R = I − J Q Jᵀ is a
  difference of numbers near 1, good to about 1e-10 in a well-conditioned network and
  to far less in a poorly conditioned one, so a redundancy number of 1e-12 (the only
  scale bar of a free network, the coordinate along the epipolar line of a point seen
  twice) comes out as anything from -1e-9 to 1e-9 and its MDB, δ0 σ / sqrt(r), as an
  arbitrary 1e5 to 1e6 σ. At r = 1e-3 the MDB is already δ0/sqrt(1e-3) ≈ 130 σ (for
  δ0 = 4.13), larger than any blunder the test could be meant to find, while r stays
  seven orders of magnitude above the rounding. Below it the observation is
  controlled by nothing else, and the honest statement is that it cannot be tested;
* the global measures of Marshall (1989) Table 6.2 (after Caspary 1987) that need only
  diagonal blocks: tr(P Q_v P), tr(P Q_l̂ P) = tr P − tr(P Q_v P), the average
  redundancy number f̄ = r / n. Their λ_max need the full matrices and are not formed
  (in the whitened space Q_l̂ is a projection: λ_max = 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

TESTABLE_REDUNDANCY = 1e-3   # below it a component is not testable (module docstring)


@dataclass
class Reliability:
    redundancy: np.ndarray   # (m, 2) redundancy numbers per coordinate
    w: np.ndarray            # (m, 2) Baarda's w-test values
    tau: np.ndarray          # (m, 2) Pope's tau values (w / sigma0)
    mdb_mm: np.ndarray       # (m, 2) minimal detectable bias, image mm
    effect: np.ndarray       # (m, 2, 3) effect of each MDB on its object point, object units (NaN: free network)
    bar_delta: np.ndarray    # (m, 2) Baarda's datum-invariant external reliability δ0 sqrt((1 − f) / f)
    pqvp: np.ndarray         # (m, 2) diagonal of P Q_v P, image mm⁻² (Marshall Table 6.2)
    p: np.ndarray            # (m, 2) diagonal of P, image mm⁻²
    alpha0: float
    beta0: float
    delta0: float
    w_critical: float
    tau_critical: float
    control: "ControlReliability | None" = None   # weighted control points, when there are any
    auxiliary: list = None   # GroupReliability of the other observations (scale bars, exterior, interior priors)
    testable: np.ndarray = None   # (m, 2) bool: redundancy number at least TESTABLE_REDUNDANCY

    def statistic(self, use_tau: bool = False) -> np.ndarray:
        """(m, 2) |w| (or |τ|), 0 where a coordinate is not testable."""
        return np.nan_to_num(np.abs(self.tau if use_tau else self.w), nan=0.0)

    def worst(self, use_tau: bool = False):
        """(observation, statistic) of the largest |w| (or |τ|) over both coordinates
        that can be tested; (0, 0.0) when none can."""
        t = self.statistic(use_tau).max(axis=1)
        i = int(np.argmax(t))
        return i, float(t[i])


@dataclass
class ControlReliability:
    """The same measures for the weighted control points, per coordinate X, Y, Z (object
    units): each point's 3 x 3 whitened residual cofactor is R = I − C⁻¹ Q_x C⁻ᵀ, with
    Σ_c = C Cᵀ its control covariance and Q_x the cofactor of its adjusted coordinates
    (coordinates held fixed have none)."""

    point: np.ndarray        # (k,) point indices
    redundancy: np.ndarray   # (k, 3)
    w: np.ndarray            # (k, 3)
    tau: np.ndarray          # (k, 3)
    mdb: np.ndarray          # (k, 3) object units
    testable: np.ndarray     # (k, 3) bool

    def statistic(self, use_tau: bool = False) -> np.ndarray:
        """|w| (or |τ|), 0 where a component is not testable."""
        return np.nan_to_num(np.abs(self.tau if use_tau else self.w), nan=0.0)


def whitened_tests(R: np.ndarray, Lt: np.ndarray, e: np.ndarray):
    """Per component of a group of observations with whitened residual cofactor blocks
    R (k, r, r), whitening Lt (e = Lt v, P = Ltᵀ Lt) and whitened residuals e (k, r):
    the redundancy numbers f = diag(Lt⁻¹ R Lt), Baarda's w = (Ltᵀ e) / sqrt(diag(Ltᵀ R Lt))
    and diag(P Q_v P) = diag(Ltᵀ R Lt), from which the MDB is δ0 / sqrt(·), and whether
    each component is testable (f ≥ ``TESTABLE_REDUNDANCY``, module docstring; w is NaN
    where it is not). Returns (f, w, diag P Q_v P, testable)."""
    LtT = np.swapaxes(Lt, 1, 2)
    RLt = R @ Lt
    pqp = np.einsum("kaa->ka", LtT @ RLt)
    square = np.all(np.abs(np.linalg.det(Lt)) > 0) if len(Lt) else True
    f = np.einsum("kaa->ka", (np.linalg.inv(Lt) if square else np.linalg.pinv(Lt)) @ RLt)   # pinv: unobserved control components
    testable = (f >= TESTABLE_REDUNDANCY) & (pqp > 0)
    w = np.einsum("kab,kb->ka", LtT, e) / np.sqrt(np.where(testable, pqp, 1.0))
    w[~testable] = np.nan
    return f, w, pqp, testable


def control_reliability(sol, cf, delta0: float, estimated_sigma0: bool) -> ControlReliability | None:
    """Redundancy numbers, w, τ and MDBs of the weighted control (``ControlReliability``).
    Control always comes with an absolute datum (``adjust.bundle``), so the point
    cofactors need no S-transformation."""
    net = sol.net
    pts = net.control_point
    if not len(pts):
        return None
    Qx = cf.point_blocks()[pts]
    from .auxiliary_observations import control_whitening
    Lt = control_whitening(net.control_cov)                             # e = Lt v
    free = ~net.fixed_coordinates[pts]
    J = Lt * free[:, None, :]
    R = np.eye(3) - J @ Qx @ np.swapaxes(J, 1, 2)
    e = np.einsum("kab,kb->ka", Lt, sol.state.xyz[pts] - net.control_xyz)
    f, w, pqp, ok = whitened_tests(R, Lt, e)
    tau, mdb = _tau_and_mdb(sol, w, pqp, ok, delta0, estimated_sigma0)
    return ControlReliability(pts.copy(), f, w, tau, mdb, ok)


def _tau_and_mdb(sol, w, pqp, testable, delta0, estimated_sigma0):
    """Pope's τ = w / σ̂0 and the MDB δ0 / sqrt(diag P Q_v P) (Baarda 1968; Marshall 1989
    §6.3), scaled by σ̂0 with Pope's test; NaN where not ``testable``."""
    s0 = sol.sigma0 if sol.sigma0 > 0 else 1.0
    mdb = delta0 / np.sqrt(np.where(testable, pqp, 1.0)) * (s0 if estimated_sigma0 else 1.0)
    mdb[~testable] = np.nan
    return w / s0, mdb


@dataclass
class GroupReliability:
    """The same measures for one group of the other observations, per component, in
    the observations' own units: ``position`` (projection centres, object units),
    ``attitude`` (rad about the camera axes), ``distance`` (object units), ``interior``
    (interior-parameter priors, their units)."""

    name: str
    labels: list             # (k,) what each observation is: an image, "from-to", "camera:parameter"
    components: tuple        # names of the r components
    redundancy: np.ndarray   # (k, r)
    w: np.ndarray            # (k, r)
    tau: np.ndarray          # (k, r)
    mdb: np.ndarray          # (k, r)
    testable: np.ndarray     # (k, r) bool

    def statistic(self, use_tau: bool = False) -> np.ndarray:
        """|w| (or |τ|), 0 where a component is not testable."""
        return np.nan_to_num(np.abs(self.tau if use_tau else self.w), nan=0.0)


def _group_labels(net, name: str) -> tuple[list, tuple]:
    if name == "position":
        return [net.image_ids[j] for j in net.position_image], ("X0", "Y0", "Z0")
    if name == "attitude":
        return [net.image_ids[j] for j in net.attitude_image], ("rx", "ry", "rz")
    if name == "orbit":
        return [net.image_ids[j] for j in net.orbit_windows()[0][:, -1]], ("X0", "Y0", "Z0")
    if name == "distance":
        return [f"{net.point_ids[a]}-{net.point_ids[b]}" for a, b in net.distance_points], ("length",)
    if name == "interior_ties":
        b1, b2, k, _ = net.group_ties()
        return [f"{net.block_label(p)}-{net.block_label(q)}:{net.block_parameter_names(p)[i]}"
                for p, q, i in zip(b1, b2, k)], ("difference",)
    from .network import WEIGHTED
    b, c = np.nonzero(net.block_status() == WEIGHTED)
    return [f"{net.block_label(i)}:{net.block_parameter_names(i)[k]}" for i, k in zip(b, c)], ("value",)


def auxiliary_reliability(sol, cf, delta0: float, estimated_sigma0: bool) -> list:
    """``GroupReliability`` of every auxiliary group but the control on coupled points
    (``control_reliability`` has every control point). Each group's observations enter
    X1 unknowns only: R = I − J Q11[idx, idx] Jᵀ, with J the whitened Jacobian of the
    last linearisation and Q11 the cofactor of X1 in the computational base (R is datum
    invariant, as for the image observations)."""
    n1 = cf.Q11.shape[0]
    Qp = np.zeros((n1 + 1, n1 + 1))
    Qp[:n1, :n1] = cf.Q11
    # the groups index the solver's X1; a free network's cofactors have their own index
    where = {lbl: i for i, lbl in enumerate(cf.ix.labels)}
    to_cf = np.array([where[lbl] for lbl in sol.ix.labels] + [n1], int)
    out = []
    for g in sol.lin.groups:
        if g.name == "control":
            continue
        valid = g.idx >= 0
        cols = to_cf[np.where(valid, g.idx, -1)]
        Qg = Qp[cols[:, :, None], cols[:, None, :]]
        J = g.J * valid[:, None, :]
        r = g.e.shape[1]
        R = np.eye(r) - J @ Qg @ np.swapaxes(J, 1, 2)
        f, w, pqp, ok = whitened_tests(R, g.L, g.e)
        tau, mdb = _tau_and_mdb(sol, w, pqp, ok, delta0, estimated_sigma0)
        labels, comps = _group_labels(sol.net, g.name)
        out.append(GroupReliability(g.name, labels, comps, f, w, tau, mdb, ok))
    return out


def critical_values(alpha0: float, beta0: float, redundancy: int) -> tuple[float, float, float]:
    """Baarda's boundary value, δ0 and Pope's τ boundary."""
    k = float(stats.norm.ppf(1 - alpha0 / 2))
    delta0 = k + float(stats.norm.ppf(beta0))
    dof = max(redundancy - 1, 1)
    t = float(stats.t.ppf(1 - alpha0 / 2, dof))
    tau = float(np.sqrt(redundancy) * t / np.sqrt(redundancy - 1 + t * t)) if redundancy > 1 else float("nan")
    return k, delta0, tau


def _camera_point_cofactors_dense(cf, net, idx_img):
    """(m, 3, nc) Q(point, camera) = (E_k Q11)[:, c_j] of every observation (point k,
    image j, its nc = n_io + 6 camera columns c_j), and the (n_points, 3, 3) point cofactors
    E_k Q11 E_kᵀ + M_k, from the dense product E Q11 (Marshall 1989 eq. 4.13)."""
    E, n1 = cf.E, cf.Q11.shape[0]
    FE = (E.reshape(-1, n1) @ cf.Q11).reshape(E.shape)              # E_k Q11 = Q(point k, X1)
    FEp = np.concatenate([FE, np.zeros((len(E), 3, 1))], axis=2)
    Qk = np.einsum("kap,kbp->kab", FE, E) + cf.M
    return FEp[net.obs_point[:, None], :, idx_img[net.obs_image]].transpose(0, 2, 1), Qk


def _camera_point_times_A_blocks(cf, net, idx_img, A):
    """(m, 3, 2) Q(point, camera) A_iᵀ and the (n_points, 3, 3) point cofactors from the
    blocks of N̄ (where E is mostly zeros). For an eliminated point E_k = -N2_k⁻¹ N̄_kᵀ
    (Marshall 1989 eq. 4.13), so (E_k Q11)[:, c_j] A_iᵀ = -M_k Σ_e C_eᵀ Q11[rows_e, c_j] A_iᵀ
    over the row-blocks C_e of N̄ of point k (``normal_kernels.point_camera_times_A``, one
    pass over the observations reading only those rows of Q11);
    E_k Q11 E_kᵀ = M_k (N̄_kᵀ Q11 N̄_k) M_k (``Coupling.quadratic_per_point``). Coupled
    points (E a selector of X1 rows) by their dense rows of E."""
    from .normal_kernels import point_camera_times_A
    red, ix, m_cols = cf.sol._red, cf.ix, cf._columns
    n1, m = cf.Q11.shape[0], len(net.obs_point)
    Qp = np.zeros((n1 + 1, n1 + 1))
    Qp[:n1, :n1] = cf.Q11
    cols_p = np.append(m_cols, n1)                     # solver row -> cofactor column, sink n1
    obs_slot = ix.point_slot[net.obs_point]
    parts = list(red.coupling.kernel_parts())
    for at in (0, 4):                                  # the blocks' rows in the cofactors' numbering
        parts[at] = np.ascontiguousarray(cols_p[parts[at]])
    PA = point_camera_times_A(Qp, np.ascontiguousarray(idx_img, dtype=np.int64), np.ascontiguousarray(A),
                              np.ascontiguousarray(net.obs_image, dtype=np.int64), obs_slot.astype(np.int64),
                              np.ascontiguousarray(red.M), *parts)
    up = obs_slot >= 0
    slots = ix.slot_points
    Qk = np.zeros((cf.n_points, 3, 3))
    Qk[slots] = red.M @ red.coupling.quadratic_per_point(cf.Q11[np.ix_(m_cols, m_cols)]) @ red.M
    rest = np.setdiff1d(np.arange(cf.n_points), slots)
    if len(rest):                                      # coupled points: E_k selects their X1 rows
        Er = cf.E_rows(rest)
        FE = np.concatenate([(Er.reshape(-1, n1) @ cf.Q11).reshape(Er.shape), np.zeros((len(rest), 3, 1))], axis=2)
        Qk[rest] = np.einsum("kap,kbp->kab", FE[:, :, :n1], Er)
        where = np.full(cf.n_points, -1)
        where[rest] = np.arange(len(rest))
        o = np.flatnonzero(~up)
        QPC = FE[where[net.obs_point[o]][:, None], :, idx_img[net.obs_image[o]]].transpose(0, 2, 1)
        PA[o] = QPC @ np.swapaxes(A[o], 1, 2)
    return PA, Qk + cf.M


def residual_cofactor_blocks(sol, cf, method: str = "auto"):
    """(m, 2, 2) whitened residual cofactor blocks R_i = I − J_i Q J_iᵀ and the (m, 3, 2)
    rows Q_{point,·} J_iᵀ for the external reliability.

    With J_i = [A_i B_i] (the n_io + 6 camera columns of its image, 3 of its point k):
    J_i Q J_iᵀ = A_i Q_cc A_iᵀ + B_i Q_kc A_iᵀ + (B_i Q_kc A_iᵀ)ᵀ + B_i Q_kk B_iᵀ
    (Marshall 1989 eq. 4.13 for the blocks of Q). The camera part is one matrix product
    per image (a loop over images, not observations). ``method``: "dense" (Q_kc from
    the dense E Q11), "blocks" (from the blocks of N̄, ``_camera_point_times_A_blocks``)
    or "auto": the blocks where E is mostly zeros (``Cofactors.E_is_sparse``) and no
    point is both eliminated and coupled."""
    net = sol.net
    ix = cf.ix
    J = sol.lin.image["J"]
    m = len(net.obs_point)
    n1 = cf.Q11.shape[0]
    Qp = np.zeros((n1 + 1, n1 + 1))
    Qp[:n1, :n1] = cf.Q11
    idx_img = np.concatenate([ix.io[net.image_block], ix.eo], axis=1)   # (n_images, nc)
    idx_img = np.where(idx_img >= 0, idx_img, n1)
    nc = idx_img.shape[1]
    fixed = ix.point_fixed[net.obs_point] if ix.point_fixed.size else np.zeros((m, 3), bool)
    A = J[:, :, :nc]
    B = J[:, :, nc:] * (~fixed)[:, None, :]
    if method == "auto":
        mixed = np.isin(cf._selector[0], ix.slot_points).any()
        method = "blocks" if cf.E_is_sparse() and not mixed else "dense"
    if method == "blocks":
        PA, Qk = _camera_point_times_A_blocks(cf, net, idx_img, A)
    else:
        QPC, Qk = _camera_point_cofactors_dense(cf, net, idx_img)
        PA = QPC @ np.swapaxes(A, 1, 2)                                 # Q(point, camera) Aᵀ
    AQA = np.empty((m, 2, 2))
    order = np.argsort(net.obs_image, kind="stable")
    starts = np.searchsorted(net.obs_image[order], np.arange(net.n_images + 1))
    for j in range(net.n_images):  # a loop over images, not observations
        sel = order[starts[j]:starts[j + 1]]
        c = idx_img[j]
        Aj = A[sel]
        AQ = (Aj.reshape(-1, nc) @ Qp[np.ix_(c, c)]).reshape(Aj.shape)
        AQA[sel] = AQ @ np.swapaxes(Aj, 1, 2)
    Bt = np.swapaxes(B, 1, 2)
    BPA = B @ PA                                                        # B Q(point, camera) Aᵀ
    QkBt = Qk[net.obs_point] @ Bt
    R = np.eye(2) - (AQA + BPA + np.swapaxes(BPA, 1, 2) + B @ QkBt)
    return R, PA + QkBt


def reliability(sol, cf=None, alpha0: float = 0.001, beta0: float = 0.8, estimated_sigma0: bool = False) -> Reliability:
    """Redundancy numbers, w and τ tests, MDBs and their effect for every image
    observation of the solution ``sol`` (module docstring). ``estimated_sigma0``: the
    MDBs and their effects scaled by σ̂0 (with Pope's test)."""
    from .collinearity import whitening
    cf = cf or sol.cofactors
    net = sol.net
    R, QJt = residual_cofactor_blocks(sol, cf)
    Lt = whitening(net.observations_mm()[1])  # e = Lt v, P = Ltᵀ Lt
    f, w, pqp, ok = whitened_tests(R, Lt, sol.lin.image["e"])
    k, delta0, tau_c = critical_values(alpha0, beta0, sol.redundancy)
    tau, mdb = _tau_and_mdb(sol, w, pqp, ok, delta0, estimated_sigma0)
    # effect of each coordinate's MDB on its point: Q_{x,·} Jᵀ (whitened) · Lt e_a · ∇
    effect = np.swapaxes(QJt @ Lt, 1, 2) * mdb[:, :, None]
    if sol.datum.kind == "free":  # in the solver's computational base, not a datum anyone chose
        effect[:] = np.nan
    bar_delta = np.where(ok, delta0 * np.sqrt(np.maximum(1 - f, 0.0) / np.maximum(f, 1e-300)), np.nan)
    P = np.swapaxes(Lt, 1, 2) @ Lt
    return Reliability(f, w, tau, mdb, effect, bar_delta, pqp, np.einsum("kaa->ka", P), alpha0, beta0, delta0,
                       k, tau_c,
                       control_reliability(sol, cf, delta0, estimated_sigma0),
                       auxiliary_reliability(sol, cf, delta0, estimated_sigma0), ok)



def readmission_tests(sol, excluded, cf=None, alpha0: float = 0.001, beta0: float = 0.8,
                      estimated_sigma0: bool = False):
    """Baarda's w (and Pope's τ) that the observations of the network ``excluded`` —
    ``sol.net`` with other image observations of its images and points, left out of
    ``sol`` — would each have if it alone were added back to the solution.

    Adding one observation with whitened Jacobian J_i and predicted whitened residual
    e_i to a least-squares solution of cofactor Q changes it by the sequential update
    (sequential least squares; Mikhail & Ackermann 1976, the sequential adjustment) with
    S_i = I + J_i Q J_iᵀ: the observation's residual becomes S_i⁻¹ e_i and its residual
    cofactor R_i = S_i⁻¹, and its w-test is that of ``whitened_tests`` with them. J_i Q J_iᵀ
    comes from ``residual_cofactor_blocks`` (R = I − J Q Jᵀ evaluated for observations
    that are not in the solution). Pope's τ uses σ̂0 with the observation in,
    (v'Pv + e_iᵀ S_i⁻¹ e_i) / (r + 2), and the boundary of r + 2. Exact for a linear
    model; for the bundle, to first order at the solution. Returns (statistic (k, 2),
    0 where not testable; the boundary)."""
    from types import SimpleNamespace

    from .collinearity import image_equations, whitening
    cf = cf or sol.cofactors
    st = sol.lin_state if sol.lin_state is not None else sol.state
    obs_xy, obs_cov = excluded.observations_mm()
    img = image_equations(st.io, st.R, st.X0, st.xyz, excluded.image_block[excluded.obs_image],
                          excluded.obs_image, excluded.obs_point, obs_xy, obs_cov, space=excluded.residual_space,
                          const=excluded.block_constants())
    R, _ = residual_cofactor_blocks(SimpleNamespace(net=excluded, lin=SimpleNamespace(image=img)), cf)
    S_inv = np.linalg.inv(2.0 * np.eye(2) - R)            # S = I + J Q Jᵀ = 2 I − R
    e_in = np.einsum("kab,kb->ka", S_inv, img["e"])
    _, w, _, ok = whitened_tests(S_inv, whitening(obs_cov), e_in)
    k, _, _ = critical_values(alpha0, beta0, sol.redundancy)
    if not estimated_sigma0:
        return np.nan_to_num(np.abs(w), nan=0.0), k
    s0 = np.sqrt((sol.cost + np.einsum("ka,ka->k", img["e"], e_in)) / (sol.redundancy + 2))
    return np.nan_to_num(np.abs(w) / s0[:, None], nan=0.0), critical_values(alpha0, beta0, sol.redundancy + 2)[2]
