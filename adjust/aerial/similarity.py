"""The transformations of independent models to the ground (Faig 1976 §6.4-6.5).

``Similarity7``: the spatial similarity of PAT-M-7 and SPACE-M, X = t + λ R (x − p)
(Faig §6.4 eq. 1a), with the rotation stored as a rotation vector and updated by a small
one, R ← exp([δω]×) R, kembla's one rotation convention (PAT-M writes R with the
Rodrigues-Cayley parameters of eq. 1b; the solution is the same). ``Planimetric4``: the
plane similarity of PAT-M43's horizontal adjustment (eq. 4a), linear in (ā, b̄, X0, Y0).
``Height3``: the levelling of PAT-M43's vertical adjustment (eq. 5a, 5c): two tilts about
the model's x and y axes and a height shift. Each rotates about a fixed pivot p, the
centroid of the set's coordinates, so that its parameters are well conditioned.
"""

from __future__ import annotations

import numpy as np

from ..datum import helmert_fit
from ..rotation import rotation_from_vector, skew, vector_from_rotation


class Similarity7:
    """X = t + λ R(ω) (x − p); θ = (ω₁, ω₂, ω₃, λ, t₁, t₂, t₃) (Faig 1976 §6.4 eq. 1a, 3)."""
    names = ("omega_x", "omega_y", "omega_z", "scale", "X0", "Y0", "Z0")
    n_parameters = 7

    def __init__(self, pivot):
        self.pivot = np.asarray(pivot, float)

    def start(self, xyz, ground):
        s, R, t = helmert_fit(np.asarray(xyz, float), np.asarray(ground, float))
        return np.concatenate([vector_from_rotation(R), [s], t + s * R @ self.pivot])

    def apply(self, theta, xyz):
        R = rotation_from_vector(theta[:3])
        return theta[4:7] + theta[3] * (np.asarray(xyz, float) - self.pivot) @ R.T

    def jacobian(self, theta, xyz):
        """dX/d(δω, δλ, δt) for the step R ← exp([δω]×) R: d(λ R u)/dδω = −λ [R u]×."""
        Ru = (np.asarray(xyz, float) - self.pivot) @ rotation_from_vector(theta[:3]).T
        n = len(Ru)
        J = np.zeros((n, 3, 7))
        J[:, :, :3] = -theta[3] * skew(Ru)
        J[:, :, 3] = Ru
        J[:, :, 4:] = np.eye(3)
        return J

    def update(self, theta, delta):
        R = rotation_from_vector(delta[:3]) @ rotation_from_vector(theta[:3])
        return np.concatenate([vector_from_rotation(R), theta[3:7] + delta[3:7]])


class Planimetric4:
    """X = ā x̃ − b̄ ỹ + X0, Y = b̄ x̃ + ā ỹ + Y0, Z = z, with (x̃, ỹ) = (x, y) − p
    (Faig 1976 §6.4 eq. 4a: linear, no approximations needed)."""
    names = ("a", "b", "X0", "Y0")
    n_parameters = 4

    def __init__(self, pivot):
        self.pivot = np.asarray(pivot, float)

    def start(self, xyz, ground):
        J = self.jacobian(None, xyz)[:, :2].reshape(-1, 4)
        rhs = (np.asarray(ground, float)[:, :2]).reshape(-1)
        return np.linalg.lstsq(J, rhs, rcond=None)[0]

    def apply(self, theta, xyz):
        xyz = np.asarray(xyz, float)
        u = xyz[:, :2] - self.pivot[:2]
        a, b, X0, Y0 = theta
        return np.stack([a * u[:, 0] - b * u[:, 1] + X0, b * u[:, 0] + a * u[:, 1] + Y0, xyz[:, 2]], axis=1)

    def jacobian(self, theta, xyz):
        u = np.asarray(xyz, float)[:, :2] - self.pivot[:2]
        J = np.zeros((len(u), 3, 4))
        J[:, 0, 0], J[:, 0, 1], J[:, 0, 2] = u[:, 0], -u[:, 1], 1.0
        J[:, 1, 0], J[:, 1, 1], J[:, 1, 3] = u[:, 1], u[:, 0], 1.0
        return J

    def update(self, theta, delta):
        return np.asarray(theta, float) + delta


class Height3:
    """X = p + R (x − p) + (0, 0, Z0) with R = exp([δa, δb, 0]×) composed from the
    steps: the tilts about the model's x and y axes and the height shift of PAT-M43's
    vertical adjustment (Faig 1976 §6.4 eq. 5a, 5c). θ = (ω₁, ω₂, ω₃, Z0) holds the
    composed rotation; the solver's step is (δa, δb, δZ0)."""
    names = ("a", "b", "Z0")
    n_parameters = 3

    def __init__(self, pivot):
        self.pivot = np.asarray(pivot, float)

    def start(self, xyz, ground):
        return np.array([0.0, 0.0, 0.0, float(np.mean(np.asarray(ground)[:, 2] - np.asarray(xyz)[:, 2]))])

    def apply(self, theta, xyz):
        R = rotation_from_vector(theta[:3])
        out = self.pivot + (np.asarray(xyz, float) - self.pivot) @ R.T
        out[:, 2] += theta[3]
        return out

    def jacobian(self, theta, xyz):
        Ru = (np.asarray(xyz, float) - self.pivot) @ rotation_from_vector(theta[:3]).T
        J = np.zeros((len(Ru), 3, 3))
        J[:, :, :2] = -skew(Ru)[:, :, :2]
        J[:, 2, 2] = 1.0
        return J

    def update(self, theta, delta):
        R = rotation_from_vector(np.array([delta[0], delta[1], 0.0])) @ rotation_from_vector(theta[:3])
        return np.concatenate([vector_from_rotation(R), [theta[3] + delta[2]]])
