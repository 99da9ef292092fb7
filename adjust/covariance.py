"""Cofactors of the adjusted unknowns, blockwise, in the datum of the solution.

From the reduced normals S (Marshall 1989 eq. 4.11) the camera-parameter cofactors are
``Q11 = S⁻¹`` (eq. 4.13, first line). Every object point j is written through
a 3 x n1 map E_j and a private 3x3 part so that all cofactors are

    Q(j, k) = E_j Q11 E_kᵀ + δ_jk M_j,    Q(1, k) = Q11 E_kᵀ,

with E_j = -N2_j⁻¹ N̄_jᵀ and M_j = N2_j⁻¹ for a point eliminated by Brown's algorithm
(total error propagation, Marshall eq. 4.13 second line; Ali & Brandenberger 1981
eq. 33), and E_j the selector of its X1 rows, M_j = 0, for a coupled point.
Limiting error propagation (Marshall eq. 4.20) keeps M_j alone.

A free network is S-transformed to inner constraints over the chosen points
(Marshall §8.2): ``Q' = S Q Sᵀ``, ``S = I - G (CᵀG)⁻¹ Cᵀ``. With H = (CᵀG)⁻¹ Cᵀ,
U = H Q and V = H Q Hᵀ, each block is
``Q'(j, k) = Q(j, k) - G_j U_k - U_jᵀ G_kᵀ + G_j V G_kᵀ``; only 7-column products are
ever formed, never the full matrix.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from .bundle import Solution
from .datum import similarity_basis
from .unknowns import build_unknown_index


class Cofactors:
    """Cofactor blocks of a :class:`~adjust.bundle.Solution`, the a priori covariance Q
    (:class:`Covariance` scales them by a variance factor)."""

    def __init__(self, sol: Solution):
        net = sol.net
        st = sol.lin_state if sol.lin_state is not None else sol.state
        self.sol = sol
        n1c = sol.ix.n1
        Qc = sol._cho.inverse()
        Qc /= sol._scale[:, None]
        Qc /= sol._scale[None, :]
        free = sol.datum.kind == "free"
        ix = build_unknown_index(net, None) if free else sol.ix
        self.ix = ix
        where = {lbl: i for i, lbl in enumerate(ix.labels)}
        m = np.array([where[lbl] for lbl in sol.ix.labels], dtype=int)
        n1 = ix.n1
        Q11 = np.zeros((n1, n1))
        Q11[np.ix_(m, m)] = Qc
        npts = net.n_points
        Mp = np.zeros((npts, 3, 3))
        slots = ix.slot_points
        free_mask = ~ix.point_fixed[slots]
        Mp[slots] = sol._red.M * free_mask[:, :, None] * free_mask[:, None, :]
        sel = ix.point_x1 >= 0
        pi, ai = np.nonzero(sel)
        self.n_points, self.n1 = npts, n1
        self._E = None  # the dense E, formed only where asked for (``E``)
        self.M = Mp
        self._columns, self._selector = m, (pi, ai, ix.point_x1[sel])
        self.Q11 = Q11
        self.G1 = None
        if free:
            pts = sol.datum.inner_points
            chosen = np.zeros(npts, bool)
            chosen[np.arange(npts) if pts is None else np.asarray(pts)] = True
            scale = sol.datum_defect == 7
            centre = st.xyz[chosen].mean(axis=0)
            G1, G2 = similarity_basis(net, st, ix, centre, scale=scale)
            if not scale:
                G1, G2 = G1[:, :6], G2[:, :, :6]
            Gp = np.zeros((npts, 3, G1.shape[1]))
            Gp[slots] = G2
            Gp[pi, ai] = G1[ix.point_x1[sel]]
            Gc = Gp * chosen[:, None, None]
            sparse = self.E_is_sparse()  # products with E from the blocks of N̄, one datum column at a time
            ng = Gc.shape[2]
            Zu = (np.stack([self.E_transpose_times(Gc[:, :, g]) for g in range(ng)]) if sparse
                  else np.einsum("kag,kap->gp", Gc, self.E))  # Σ_chosen G_kᵀ E_k
            Y = Zu @ Q11
            E7 = np.linalg.inv(np.einsum("kag,kah->gh", Gc, Gc))
            EY = (np.stack([self.E_times(Y[g]) for g in range(ng)], axis=1) if sparse
                  else np.einsum("gp,kap->kga", Y, self.E))  # (n_points, 7, 3)
            CQ = EY + np.einsum("kag,kab->kgb", Gc, Mp)
            CQC = Y @ Zu.T + np.einsum("kag,kab,kbh->gh", Gc, Mp, Gc)
            self.U = np.einsum("gh,khb->kgb", E7, CQ)  # (npts, 7, 3)
            self.U1 = E7 @ Y
            self.V = E7 @ CQC @ E7.T
            self.G1, self.Gp = G1, Gp
        # output frame: cofactors were formed at lin_state; the solution was moved from
        # there by X -> s R X + t. Positions rotate and scale, camera-frame rotation
        # increments and interior parameters do not.
        F = np.asarray(sol.frame, float)
        self.F = F
        triples = np.concatenate([ix.eo[:, 3:], ix.point_x1[np.unique(np.nonzero(sel)[0])]]).reshape(-1, 3)
        self._position_rows = triples[np.all(triples >= 0, axis=1)]  # X1 rows that rotate with the frame

    # -- E: dense where asked for, else products from the blocks of N̄ -----------------
    @property
    def E(self) -> np.ndarray:
        """The dense (n_points, 3, n1) E of every point (module docstring), formed on first
        use: with many points it does not fit in memory, and where E is mostly zeros
        (:meth:`E_is_sparse`) the cofactors are formed from the blocks of N̄ instead."""
        if self._E is None:
            self._E = self.E_rows(np.arange(self.n_points))
        return self._E

    def E_rows(self, points) -> np.ndarray:
        """(k, 3, n1) rows of E of the chosen points (indices): for an eliminated point
        E_j = -N2_j⁻¹ N̄_jᵀ from the blocks of N̄, for a coupled point the selector of its X1
        rows."""
        points = np.asarray(points, dtype=int)
        red, ix, m = self.sol._red, self.ix, self._columns
        out = np.zeros((len(points), 3, self.n1))
        slot = ix.point_slot[points]
        el = np.flatnonzero(slot >= 0)
        if len(el) == ix.n2:  # every eliminated point: all slots at once, straight into the columns of ix
            out[el] = -red.coupling.inverse_times_transpose(red.M, m, self.n1)[slot[el]]
        elif len(el):
            out[el] = self._eliminated_rows(slot[el])
        pi, ai, cols = self._selector
        where = np.full(self.n_points, -1)
        where[points] = np.arange(len(points))
        keep = where[pi] >= 0
        out[where[pi[keep]], ai[keep], cols[keep]] = 1.0
        return out

    def _eliminated_rows(self, slots: np.ndarray) -> np.ndarray:
        """(k, 3, n1) -N2_j⁻¹ N̄_jᵀ of the chosen point slots, from N̄'s non-zero blocks."""
        red, m = self.sol._red, self._columns
        cp = red.coupling
        where = np.full(cp.n2, -1)
        where[slots] = np.arange(len(slots))
        NbT = np.zeros((len(slots), 3, cp.n1 + 1))  # N̄_jᵀ, column n1 a sink for the rows that are no unknowns
        for p, rows in zip(cp.parts, cp.sink_rows):
            e = np.flatnonzero(where[p.slot] >= 0)
            np.add.at(NbT, (where[p.slot[e]][:, None, None], np.arange(3)[None, :, None], rows[e][:, None, :]),
                      np.swapaxes(p.blocks[e], 1, 2))
        out = np.zeros((len(slots), 3, self.n1))
        out[:, :, m] = -(red.M[slots] @ NbT[:, :, :cp.n1])
        return out

    def E_is_sparse(self) -> bool:
        """Whether N̄'s non-zero blocks hold under a quarter of the dense E's elements
        (few rays per point): then :meth:`E_times` beats a dense product."""
        stored = sum(p.blocks.size for p in self.sol._red.coupling.parts)
        return stored < self.n_points * 3 * self.n1 / 4

    def E_times(self, z: np.ndarray) -> np.ndarray:
        """E z (n_points, 3) for z (n1,): E_j z = -N2_j⁻¹ N̄_jᵀ z over N̄'s non-zero blocks
        (the same as ``(E.reshape(-1, n1) @ z)``, without reading the dense E)."""
        red, slots = self.sol._red, self.ix.slot_points
        out = np.zeros((self.n_points, 3))
        out[slots] = -(red.M @ red.coupling.transpose_times(z[self._columns])[:, :, None])[:, :, 0]
        pi, ai, cols = self._selector
        out[pi, ai] = z[cols]
        return out

    def E_transpose_times(self, x: np.ndarray) -> np.ndarray:
        """Eᵀ x (n1,) for x (n_points, 3): -N̄ N2⁻¹ x over N̄'s non-zero blocks."""
        red, slots = self.sol._red, self.ix.slot_points
        out = np.zeros(self.Q11.shape[0])
        out[self._columns] = -red.coupling.times_points((red.M @ x[slots][:, :, None])[:, :, 0])
        pi, ai, cols = self._selector
        np.add.at(out, cols, x[pi, ai])
        return out

    def _into_frame(self, Q: np.ndarray) -> np.ndarray:
        """T1 Q for Q (n1, k): the position rows (projection centres, coupled points)
        multiplied by F, the other rows as they are (T1 is block diagonal, never formed)."""
        out = np.array(Q, dtype=float, copy=True)
        rows = self._position_rows
        out[rows] = self.F @ Q[rows]
        return out

    # -- blocks ---------------------------------------------------------------------
    def _out(self, Q: np.ndarray) -> np.ndarray:
        """(..., 3, 3) point cofactors into the output frame: F Q Fᵀ."""
        return self.F @ Q @ self.F.T

    def params(self) -> np.ndarray:
        """Cofactors of the X1 unknowns (interior, exterior, coupled points)."""
        Q = self.Q11
        if self.G1 is not None:  # Q - G1 U1 - U1ᵀ G1ᵀ + G1 V G1ᵀ, one (n1, n1) temporary at a time
            G1, U1 = self.G1, self.U1
            Q = Q - G1 @ U1
            Q -= U1.T @ G1.T
            Q += (G1 @ self.V) @ G1.T
        return self._into_frame(self._into_frame(Q).T).T

    def point_blocks(self) -> np.ndarray:
        """(n_points, 3, 3) cofactors of every object point (total error propagation)."""
        slots = self.ix.slot_points
        pi = self._selector[0]
        if self.E_is_sparse() and not np.isin(pi, slots).any():
            # E_j Q11 E_jᵀ = M_j (N̄_jᵀ Q N̄_j) M_j with Q in the solver's columns, from the
            # blocks of N̄; the coupled points' rows of E (selectors) by the dense product
            red, m = self.sol._red, self._columns
            Mj = red.M
            Q = np.zeros((self.n_points, 3, 3))
            Q[slots] = Mj @ red.coupling.quadratic_per_point(self.Q11[np.ix_(m, m)]) @ Mj
            rest = np.setdiff1d(np.arange(self.n_points), slots)
            Er = self.E_rows(rest)
            T = (Er.reshape(-1, self.n1) @ self.Q11).reshape(Er.shape)
            Q[rest] = np.einsum("kap,kbp->kab", T, Er)
            Q += self.M
        else:
            E = self.E
            T = (E.reshape(-1, E.shape[2]) @ self.Q11).reshape(E.shape)
            Q = np.einsum("kap,kbp->kab", T, E) + self.M
        if self.G1 is not None:
            GU = np.einsum("kag,kgb->kab", self.Gp, self.U)
            Q = Q - GU - np.swapaxes(GU, 1, 2) + np.einsum("kag,gh,kbh->kab", self.Gp, self.V, self.Gp)
        return self._out(Q)

    def limiting_point_blocks(self) -> np.ndarray:
        """(n_points, 3, 3) cofactors by limiting error propagation, Q = N2_j⁻¹
        (Marshall 1989 eq. 4.20): camera parameters taken as error free."""
        out = self.M.copy()
        sol, ix = self.sol, self.ix
        sel = ix.point_x1 >= 0
        for i in np.unique(np.nonzero(sel)[0]):
            cols = ix.point_x1[i][ix.point_x1[i] >= 0]
            where = {lbl: n for n, lbl in enumerate(sol.ix.labels)}
            own = [where[ix.labels[c]] for c in cols]
            Nii = sol.lin.N1[np.ix_(own, own)]
            block = np.zeros((3, 3))
            keep = np.flatnonzero(ix.point_x1[i] >= 0)
            block[np.ix_(keep, keep)] = np.linalg.inv(Nii)
            out[i] = block
        return self._out(out)

    def joint(self, points) -> np.ndarray:
        """Full (3k, 3k) cofactor matrix of the chosen points (indices), in order."""
        p = np.asarray(points, dtype=int)
        E = self.E_rows(p).reshape(-1, self.n1)
        Q = E @ self.Q11 @ E.T
        k = len(p)
        for a in range(k):  # private parts on the diagonal blocks (k small)
            Q[3 * a:3 * a + 3, 3 * a:3 * a + 3] += self.M[p[a]]
        if self.G1 is not None:
            G = self.Gp[p].reshape(3 * k, -1)
            U = np.swapaxes(self.U[p], 0, 1).reshape(self.V.shape[0], 3 * k)
            Q = Q - G @ U - U.T @ G.T + G @ self.V @ G.T
        Fk = np.kron(np.eye(k), self.F)
        return Fk @ Q @ Fk.T

    def point_param_cross(self, point: int) -> np.ndarray:
        """(n1, 3) cofactors between the X1 unknowns and one object point."""
        Q = self.Q11 @ self.E_rows([point])[0].T
        if self.G1 is not None:
            G1, Gk, Uk = self.G1, self.Gp[point], self.U[point]
            Q = Q - G1 @ Uk - self.U1.T @ Gk.T + G1 @ self.V @ Gk.T
        return self._into_frame(Q) @ self.F.T


class Covariance:
    """The covariance of a solution: its cofactors times a variance factor, σ0² Q with
    the a posteriori σ0 (``scaled_by = "a_posteriori"``) or Q with the a priori σ0 = 1
    (``"a_priori"``). Every block is returned already scaled."""

    def __init__(self, cofactors: Cofactors, variance_factor: float, scaled_by: str):
        self.cofactors = cofactors
        self.variance_factor = float(variance_factor)
        self.scaled_by = scaled_by

    @property
    def parameter_labels(self) -> list:
        """The X1 unknowns in the order of :meth:`parameters` (``adjust.unknowns`` labels)."""
        return list(self.cofactors.ix.labels)

    def parameters(self) -> np.ndarray:
        """(n1, n1) covariance of the X1 unknowns (interior, exterior, coupled points)."""
        return self.cofactors.params() * self.variance_factor

    def points(self) -> np.ndarray:
        """(n_points, 3, 3) covariance of every object point by total error propagation
        (Marshall 1989 eq. 4.13)."""
        return self.cofactors.point_blocks() * self.variance_factor

    def limiting_points(self) -> np.ndarray:
        """(n_points, 3, 3) covariance by limiting error propagation, σ² N2_j⁻¹
        (Marshall 1989 eq. 4.20)."""
        return self.cofactors.limiting_point_blocks() * self.variance_factor

    def joint(self, points) -> np.ndarray:
        """(3k, 3k) joint covariance of the chosen points (indices), in order."""
        return self.cofactors.joint(points) * self.variance_factor

    def point_parameters(self, point: int) -> np.ndarray:
        """(n1, 3) covariance between the X1 unknowns and one object point."""
        return self.cofactors.point_param_cross(point) * self.variance_factor
