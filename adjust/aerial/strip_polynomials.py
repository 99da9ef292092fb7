"""The strip polynomials: transformations of a strip to the ground (Faig 1976 §5.2, §6.3.2).

Both follow the ``Transformation`` protocol of ``point_sets``. Each is built on a fixed
``StripFrame``: the strip's axis of flight (origin, R_axis, Faig §5.2 eq. 21-23) and a
preliminary ground similarity (s, R_g, t_g), so that

    X = t_g + s R_g (x_f + p(θ, x_f)),      x_f = R_axis (x − origin),

with p the polynomial correction in the axis-of-flight frame. The polynomials carry
their own shift, scale, rotation about the vertical and tilt terms, so the preliminary
similarity needs only to be roughly right; their vertical scale, as in Faig's forms, is
the preliminary similarity's. θ = 0 is the preliminary similarity itself.

The coefficients multiply powers of the axis-of-flight coordinates in the strip's own
units (the cubic ones are of the order of 1/D²): a solver should scale its columns.
``start`` does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..datum import helmert_fit
from ..errors import AdjustmentError, InputError
from .point_sets import PointSet
from .strip_formation import flight_axis_frame

MAX_PLANIMETRIC_DEGREE = 4
MAX_HEIGHT_DEGREE = 4


@dataclass(frozen=True)
class StripFrame:
    """The fixed part of a strip polynomial: axis of flight and preliminary similarity."""
    origin: np.ndarray             # (3,) the axis-of-flight origin, strip frame
    R_axis: np.ndarray             # (3, 3) strip frame -> axis-of-flight frame
    scale: float                   # s of the preliminary similarity
    R_ground: np.ndarray           # (3, 3) R_g
    t_ground: np.ndarray           # (3,) t_g

    def axis_coordinates(self, xyz: np.ndarray) -> np.ndarray:
        """x_f = R_axis (x − origin), (n, 3)."""
        return (xyz - self.origin) @ self.R_axis.T

    def to_ground(self, axis_xyz: np.ndarray) -> np.ndarray:
        """t_g + s R_g x_f, (n, 3)."""
        return self.t_ground + self.scale * axis_xyz @ self.R_ground.T


def _rotation(R, what: str) -> np.ndarray:
    R = np.asarray(R, float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9) \
            or np.linalg.det(R) < 0:
        raise InputError(f"strip frame: {what} must be a 3 x 3 rotation matrix")
    return R


def as_strip_frame(frame) -> StripFrame:
    """A ``StripFrame`` from itself or from (origin, R_axis, (s, R_g, t_g)), checked."""
    if isinstance(frame, StripFrame):
        origin, R_axis, (scale, R_g, t_g) = frame.origin, frame.R_axis, (frame.scale, frame.R_ground, frame.t_ground)
    else:
        try:
            origin, R_axis, (scale, R_g, t_g) = frame
        except (TypeError, ValueError):
            raise InputError("strip frame: expected (origin, R_axis, (scale, R_g, t_g))") from None
    origin, t_g = np.asarray(origin, float), np.asarray(t_g, float)
    if origin.shape != (3,) or t_g.shape != (3,) or not (np.all(np.isfinite(origin)) and np.all(np.isfinite(t_g))):
        raise InputError("strip frame: origin and t_g must be finite 3-vectors")
    if not (np.isscalar(scale) and np.isfinite(scale) and scale > 0):
        raise InputError(f"strip frame: the preliminary scale must be a positive number, got {scale!r}")
    return StripFrame(origin, _rotation(R_axis, "R_axis"), float(scale), _rotation(R_g, "R_g"), t_g)


def preliminary_frame(strip: PointSet, point_ids, ground_xyz: np.ndarray) -> StripFrame:
    """The strip's axis of flight and the similarity from it to the ground that fits
    the given points best (Umeyama's least squares), the frame of a strip polynomial
    (the role of Faig §5.2 eq. 25-30, in three dimensions)."""
    origin, R_axis, _ = flight_axis_frame(strip)
    where = {str(p): k for k, p in enumerate(strip.point_ids)}
    missing = [str(p) for p in point_ids if str(p) not in where]
    if missing:
        raise InputError(f"strip {strip.id}: has no point {missing[0]}")
    ground_xyz = np.asarray(ground_xyz, float)
    local = (np.asarray(strip.xyz, float)[[where[str(p)] for p in point_ids]] - origin) @ R_axis.T
    if ground_xyz.shape != local.shape:
        raise InputError(f"strip {strip.id}: {len(local)} point ids but ground coordinates of shape "
                         f"{ground_xyz.shape}")
    if len(local) < 3 or np.linalg.matrix_rank(local - local.mean(axis=0), tol=1e-9 * np.ptp(local)) < 2:
        raise AdjustmentError(f"strip {strip.id}: the preliminary similarity needs 3 points not on one line")
    s, R_g, t_g = helmert_fit(local, ground_xyz)
    return StripFrame(origin, R_axis, float(s), R_g, t_g)


class _StripPolynomial:
    """X = t_g + s R_g (x_f + p(θ, x_f)); subclasses give p and dp/dθ."""
    names: tuple = ()

    def __init__(self, frame):
        self.frame = as_strip_frame(frame)

    @property
    def n_parameters(self) -> int:
        return len(self.names)

    def _theta(self, theta) -> np.ndarray:
        theta = np.asarray(theta, float)
        if theta.shape != (self.n_parameters,):
            raise InputError(f"{type(self).__name__}: θ must have {self.n_parameters} elements, got shape "
                             f"{theta.shape}")
        return theta

    def correction(self, theta: np.ndarray, axis_xyz: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def correction_jacobian(self, theta: np.ndarray, axis_xyz: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def apply(self, theta: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        """Ground coordinates (n, 3) of strip points (n, 3)."""
        xf = self.frame.axis_coordinates(np.asarray(xyz, float))
        return self.frame.to_ground(xf + self.correction(self._theta(theta), xf))

    def jacobian(self, theta: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        """dX/dθ = s R_g dp/dθ, (n, 3, p)."""
        xf = self.frame.axis_coordinates(np.asarray(xyz, float))
        dp = self.correction_jacobian(self._theta(theta), xf)
        return np.einsum("ab,nbp->nap", self.frame.scale * self.frame.R_ground, dp)

    def update(self, theta: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """θ + δ: every parameter is a coefficient."""
        return self._theta(theta) + self._theta(delta)

    def start(self, xyz: np.ndarray, ground: np.ndarray) -> np.ndarray:
        """θ fitting strip points to ground points by Gauss-Newton least squares from
        θ = 0 (the preliminary similarity).

        The columns are scaled to unit length and each step is the minimum-norm least
        squares solution, so terms the points do not determine (too few points, or
        points badly spread) stay at zero."""
        xyz, ground = np.asarray(xyz, float), np.asarray(ground, float)
        if xyz.ndim != 2 or xyz.shape[1:] != (3,) or ground.shape != xyz.shape or len(xyz) == 0:
            raise InputError(f"{type(self).__name__}.start: needs strip and ground points of equal shape (m, 3), "
                             f"got {xyz.shape} and {ground.shape}")
        if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(ground))):
            raise InputError(f"{type(self).__name__}.start: coordinates are not finite")
        tolerance = 1e-13 * max(float(np.ptp(ground, axis=0).max()), float(np.abs(ground).max()), 1.0)
        theta = np.zeros(self.n_parameters)
        for _ in range(50):                                       # Gauss-Newton iterations
            J = self.jacobian(theta, xyz).reshape(-1, self.n_parameters)
            residual = (ground - self.apply(theta, xyz)).reshape(-1)
            norms = np.linalg.norm(J, axis=0)
            norms = np.where(norms > 0, norms, 1.0)
            step = np.linalg.lstsq(J / norms, residual, rcond=1e-10)[0] / norms
            theta = theta + step
            if not np.all(np.isfinite(theta)):
                raise AdjustmentError(f"{type(self).__name__}.start: the least squares fit diverged")
            if np.abs(J @ step).max() <= tolerance:
                break
        return theta


class USCGSPolynomial(_StripPolynomial):
    """The U.S. Coast and Geodetic Survey strip polynomials (Faig §5.2 eq. 1, 11, 17-20).

    In the axis-of-flight frame, with Δz = z the point's height in that frame::

        x' = x − Δz (3hx² + 2ix + j) + ax³ + bx² + cx − 2dxy − ey + f
        y' = y − Δz (kx² + lx + m)   + 3ax²y + 2bxy + cy + dx² + ex + g
        z' = z [1 + (3hx² + 2ix + j)² + (kx² + lx + m)²]^½
               + hx³ + ix² + jx + kx²y + lxy + my + n

    x' cubic and y' quadratic along the strip with the conformal cross terms of eq. 9
    and 10; the slope corrections Δz tan φ, Δz tan ω of eq. 19, 20; z' with the BZ curve
    and the quadratic cross tilt of eq. 11 (eq. 1 as printed omits lxy, eq. 11 and the
    slope tan ω = kx² + lx + m of eq. 15 have it) and the secant of the resultant tilt,
    eq. 18. Fourteen parameters a..n, named as Faig names them.
    """
    names = tuple("abcdefghijklmn")

    @staticmethod
    def _slopes(theta, x):
        a, b, c, d, e, f, g, h, i, j, k, l, m, n = theta
        return 3 * h * x ** 2 + 2 * i * x + j, k * x ** 2 + l * x + m

    def correction(self, theta: np.ndarray, axis_xyz: np.ndarray) -> np.ndarray:
        """p(θ, x_f) = (x' − x, y' − y, z' − z), (n, 3)."""
        a, b, c, d, e, f, g, h, i, j, k, l, m, n = theta
        x, y, z = axis_xyz.T
        tan_phi, tan_omega = self._slopes(theta, x)
        u = tan_phi ** 2 + tan_omega ** 2
        dx = -z * tan_phi + a * x ** 3 + b * x ** 2 + c * x - 2 * d * x * y - e * y + f
        dy = -z * tan_omega + 3 * a * x ** 2 * y + 2 * b * x * y + c * y + d * x ** 2 + e * x + g
        dz = z * u / (np.sqrt(1 + u) + 1) + h * x ** 3 + i * x ** 2 + j * x + k * x ** 2 * y + l * x * y + m * y + n
        return np.stack([dx, dy, dz], axis=-1)

    def correction_jacobian(self, theta: np.ndarray, axis_xyz: np.ndarray) -> np.ndarray:
        """dp/dθ, (n, 3, 14), analytic."""
        x, y, z = axis_xyz.T
        tan_phi, tan_omega = self._slopes(theta, x)
        secant = np.sqrt(1 + tan_phi ** 2 + tan_omega ** 2)
        gx, gy = z * tan_phi / secant, z * tan_omega / secant   # d(z sec τ)/d tan φ, d tan ω
        one, zero = np.ones_like(x), np.zeros_like(x)
        dx = [x ** 3, x ** 2, x, -2 * x * y, -y, one, zero, -3 * z * x ** 2, -2 * z * x, -z, zero, zero, zero, zero]
        dy = [3 * x ** 2 * y, 2 * x * y, y, x ** 2, x, zero, one, zero, zero, zero, -z * x ** 2, -z * x, -z, zero]
        dz = [zero] * 7 + [x ** 3 + 3 * gx * x ** 2, x ** 2 + 2 * gx * x, x + gx,
                           x ** 2 * y + gy * x ** 2, x * y + gy * x, y + gy, one]
        return np.stack([np.stack(dx, -1), np.stack(dy, -1), np.stack(dz, -1)], axis=1)


def _degree(value, name: str, largest: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= largest:
        raise InputError(f"SchutPolynomial: {name} must be an integer from 1 to {largest}, got {value!r}")
    return int(value)


class SchutPolynomial(_StripPolynomial):
    """Schut's strip polynomials (Faig §6.3.2 eq. 7 and 9), linear in the parameters.

    Planimetry, the conformal polynomial of eq. 9 in w = x + iy, degree P::

        (x' − x) + i (y' − y) = Σ_{k=0..P} (e_{2k+1} + i e_{2k+2}) w^k

    (e1, e2 the shift, e3, e4 scale and rotation, then the higher conformal terms).
    Heights, eq. 7 to degree Q, with its tilt corrections of x and y::

        z' − z = a1 + Σ_{k=1..Q} b_k x^k + Σ_{k=1..Q} c_k x^{k−1} y + d1 (x² + y²)
        x' −= z Σ_k k b_k x^{k−1} + 2xz d1,    y' −= z Σ_k c_k x^{k−1} + 2yz d1

    Schut applies eq. 9 to the height-adjusted coordinates and solves heights and
    planimetry in turn; here the two corrections are added in the one axis-of-flight
    frame (a conformal polynomial in a frame rotated about the vertical is one of the
    same degree in the other), which drops only the products of planimetric and tilt
    coefficients and makes the whole map linear in θ. Parameters, in order:
    e1..e_{2P+2}, a1, b1..b_Q, c1..c_Q, d1.
    """

    def __init__(self, frame, planimetric_degree: int = 2, height_degree: int = 2):
        super().__init__(frame)
        self.planimetric_degree = _degree(planimetric_degree, "planimetric_degree", MAX_PLANIMETRIC_DEGREE)
        self.height_degree = _degree(height_degree, "height_degree", MAX_HEIGHT_DEGREE)
        P, Q = self.planimetric_degree, self.height_degree
        self.names = (tuple(f"e{k}" for k in range(1, 2 * P + 3)) + ("a1",)
                      + tuple(f"b{k}" for k in range(1, Q + 1)) + tuple(f"c{k}" for k in range(1, Q + 1)) + ("d1",))

    def _planimetric_basis(self, x, y) -> np.ndarray:
        """(n, 3, 2P+2): e_{2k+1} moves (Re w^k, Im w^k), e_{2k+2} moves (−Im w^k, Re w^k)."""
        powers = (x + 1j * y)[:, None] ** np.arange(self.planimetric_degree + 1)   # (n, P+1)
        re, im, zero = powers.real, powers.imag, np.zeros_like(powers.real)
        odd = np.stack([re, im, zero], axis=1)                                     # (n, 3, P+1)
        even = np.stack([-im, re, zero], axis=1)
        return np.stack([odd, even], axis=-1).reshape(len(x), 3, -1)

    def _height_basis(self, x, y, z) -> np.ndarray:
        """(n, 3, 2Q+2): the columns of a1, b1..b_Q, c1..c_Q, d1 (eq. 7)."""
        k = np.arange(1, self.height_degree + 1)
        xk = x[:, None] ** k                     # x^k
        xk1 = x[:, None] ** (k - 1)              # x^(k−1)
        zero = np.zeros((len(x), 1))
        one = np.ones((len(x), 1))
        a1 = np.stack([zero, zero, one], axis=1)
        b = np.stack([-z[:, None] * k * xk1, np.zeros_like(xk), xk], axis=1)
        c = np.stack([np.zeros_like(xk), -z[:, None] * xk1, y[:, None] * xk1], axis=1)
        d1 = np.stack([-2 * x * z, -2 * y * z, x ** 2 + y ** 2], axis=-1)[:, :, None]
        return np.concatenate([a1, b, c, d1], axis=2)

    def correction_jacobian(self, theta: np.ndarray, axis_xyz: np.ndarray) -> np.ndarray:
        """dp/dθ, (n, 3, p): the basis of the linear polynomial, independent of θ."""
        x, y, z = axis_xyz.T
        return np.concatenate([self._planimetric_basis(x, y), self._height_basis(x, y, z)], axis=2)

    def correction(self, theta: np.ndarray, axis_xyz: np.ndarray) -> np.ndarray:
        """p(θ, x_f), (n, 3)."""
        return self.correction_jacobian(theta, axis_xyz) @ theta
