"""Block adjustment of independent models (Faig 1976 ch. 6).

``pat_m7``: the simultaneous solution of every model's spatial similarity and every
point's ground coordinates (PAT-M-7, Faig §6.4 eq. 1a-3; SPACE-M, §6.5, solves the same
7-parameter problem with another parameterisation, so its least-squares solution is the
same). ``pat_m43``: PAT-M43's iteration of a planimetric adjustment by 4-parameter
similarities (eq. 4a, 4b; the projection centres left out) and a height adjustment by
tilts and height shifts (eq. 5a-5c, the projection centres in), each model transformed
rigorously after each step, until the corrections vanish. Its precision is its own: the
planimetric cofactors of the last planimetric adjustment, the height cofactors of the
last height adjustment.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..rotation import rotation_from_vector
from .point_sets import PointSet
from .similarity import Height3, Planimetric4, Similarity7
from .transformation_block import BlockSolution, Control, adjust_block, start_values


def pat_m7(models: list[PointSet], control: Control, approximations: dict | None = None) -> BlockSolution:
    """The simultaneous 7-parameter block adjustment of independent models (PAT-M-7)."""
    return adjust_block(models, [Similarity7(m.xyz.mean(axis=0)) for m in models], control, approximations)


def _to_ground(models, control, approximations):
    """The models carried to the ground by their start similarities, with their
    covariances (λ² R C Rᵀ): PAT-M43 iterates on transformed model coordinates."""
    sims = [Similarity7(m.xyz.mean(axis=0)) for m in models]
    thetas, _ = start_values(models, sims, control, approximations)
    out = []
    for m, T, th in zip(models, sims, thetas):
        A = th[3] * rotation_from_vector(th[:3])
        out.append(replace(m, xyz=T.apply(th, m.xyz), cov=A @ m.cov @ A.T))
    return out


def _masked_weights(models, mask_of) -> list[np.ndarray]:
    """Inverse covariances restricted to the components ``mask_of(model)`` (n, 3) selects."""
    out = []
    for m in models:
        mask = mask_of(m)
        C = np.where(mask[:, :, None] & mask[:, None, :], m.cov, 0.0) + np.einsum("na,ab->nab", (~mask).astype(float), np.eye(3))
        out.append(np.linalg.inv(C) * (mask[:, :, None] & mask[:, None, :]))
    return out


def _planimetric_step(models, control):
    ties = [m.subset(~m.is_centre) for m in models]
    T = [Planimetric4(m.xyz.mean(axis=0)) for m in ties]
    P = _masked_weights(ties, lambda m: np.repeat([[True, True, False]], len(m.xyz), axis=0))
    ctrl = replace(control, sigma=np.column_stack([control.sigma[:, :2], np.full(len(control.sigma), np.inf)]))
    sol = adjust_block(ties, T, ctrl, thetas=[np.array([1.0, 0.0, 0.0, 0.0])] * len(ties), weights=P,
                       max_iterations=2, must_converge=False)   # linear: the first step solves it
    moved = []
    for m, Tg, th in zip(models, T, sol.thetas):
        xyz = Tg.apply(th, m.xyz)
        lam = float(np.hypot(th[0], th[1]))
        xyz[:, 2] = Tg.pivot[2] + lam * (m.xyz[:, 2] - Tg.pivot[2])
        A = np.array([[th[0], -th[1], 0.0], [th[1], th[0], 0.0], [0.0, 0.0, lam]])
        moved.append(replace(m, xyz=xyz, cov=A @ m.cov @ A.T))
    return moved, sol


def _height_step(models, control):
    T = [Height3(m.xyz[~m.is_centre].mean(axis=0)) for m in models]   # tilts about the ground points
    P = _masked_weights(models, lambda m: np.column_stack([m.is_centre, m.is_centre, np.ones(len(m.xyz), bool)]))
    ctrl = replace(control, sigma=np.column_stack([np.full((len(control.sigma), 2), np.inf), control.sigma[:, 2]]))
    sol = adjust_block(models, T, ctrl, thetas=[np.zeros(4)] * len(models), weights=P, max_iterations=1,
                       must_converge=False)   # one linear step, then the rigorous transformation
    moved = []
    for m, Tg, th in zip(models, T, sol.thetas):
        R = rotation_from_vector(th[:3])
        moved.append(replace(m, xyz=Tg.apply(th, m.xyz), cov=R @ m.cov @ R.T))
    return moved, sol


def pat_m43(models: list[PointSet], control: Control, approximations: dict | None = None,
            max_iterations: int = 50, tolerance: float = 1e-14) -> BlockSolution:
    """PAT-M43's plan-height iteration (Faig 1976 §6.4); the result carries the
    planimetric cofactors of the last planimetric step and the height cofactors of the
    last height step, and σ0 of the last height step."""
    current = _to_ground(models, control, approximations)
    scale = max(float(np.ptp(np.concatenate([m.xyz for m in current]))), 1.0)
    previous, change = None, float("nan")
    for it in range(1, max_iterations + 1):
        current, plan = _planimetric_step(current, control)
        current, height = _height_step(current, control)
        result = _combined(plan, height, it)
        if previous is not None:
            change = float(np.abs(result.xyz - previous).max())
            if change < tolerance * scale:
                break
        previous = result.xyz
    else:
        from ..errors import AdjustmentError
        raise AdjustmentError(f"PAT-M43's plan-height iteration did not converge in {max_iterations} cycles "
                              f"(last change {change:.3g})")
    return result


def _combined(plan: BlockSolution, height: BlockSolution, iterations: int) -> BlockSolution:
    """X, Y and their cofactors from the planimetric step (the projection centres', which
    it leaves out, from the height step), Z and its cofactor from the height step."""
    where = {p: k for k, p in enumerate(height.point_ids)}
    k = np.array([where[p] for p in plan.point_ids], int)
    xyz = height.xyz.copy()
    xyz[k, :2] = plan.xyz[:, :2]
    Q = np.zeros_like(height.cofactor)
    Q[:, 2, 2] = height.cofactor[:, 2, 2]
    Q[:, :2, :2] = height.cofactor[:, :2, :2]
    Q[k, :2, :2] = plan.cofactor[:, :2, :2]
    return BlockSolution(height.point_ids, xyz, Q, height.thetas, height.sigma0, height.redundancy, iterations,
                         height.residuals, height.control_residuals,
                         sigma0_axes=np.array([plan.sigma0, plan.sigma0, height.sigma0]),
                         joint_cofactor=_CombinedJoint(plan, height, k))


class _CombinedJoint:
    """Joint cofactors of ground points: X, Y from the planimetric step, Z from the
    height step, no correlation between the two (PAT-M43's own precision)."""

    def __init__(self, plan: BlockSolution, height: BlockSolution, plan_index: np.ndarray):
        self.plan, self.height = plan, height
        self.plan_of = {int(h): p for p, h in enumerate(plan_index)}

    def __call__(self, k: np.ndarray) -> np.ndarray:
        Q = np.zeros((3 * len(k), 3 * len(k)))
        z = 3 * np.arange(len(k)) + 2
        Q[np.ix_(z, z)] = self.height.joint_cofactor(k)[np.ix_(z, z)]
        kp = np.array([self.plan_of[int(i)] for i in k], int)   # ground points only: the centres are not in it
        xy = (3 * np.arange(len(k))[:, None] + np.arange(2)).ravel()
        Q[np.ix_(xy, xy)] = self.plan.joint_cofactor(kp)[np.ix_(xy, xy)]
        return Q
