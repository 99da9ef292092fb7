"""Least-squares template matching of elliptical targets (all windows at once).

Each window is modelled as I(u, v) = b + a · C(d; α, β, s): a uniform ellipse (centre u0,
v0, shape matrix M, ρ² = pᵀ M p with p = (u − u0, v − v0), which has no singular
orientation for circles) on a flat background, integrated over the square pixel (the box
filter of a sensor or of the renderer) and blurred by a Gaussian of width s (optics,
defocus; s → 0 on a sharp render).

The rim is taken as straight across a pixel. A pixel whose centre lies at the signed
distance d from it (positive inside; d = (1 − ρ)/|∇ρ|, exact for a circle), with the rim
normal n = ∇ρ/|∇ρ| = (±α, ±β) there, is covered by the fraction

    C(d) = P(α X + β Y + s Z < d),  X, Y ~ U(−½, ½), Z ~ N(0, 1):

the distribution function of a trapezoid density (the square pixel projected onto the
normal: two uniform densities of widths α and β, convolved) convolved with a Gaussian.
With Q_s(x) = ½ E[(x + sZ)₊²] = ½ ((x² + s²) Φ(x/s) + x s φ(x/s)), the second
antiderivative of Φ(x/s),

    C(d) = [Q_s(d + c₁) − Q_s(d + c₂) − Q_s(d − c₂) + Q_s(d − c₁)] / (α β),
    c₁ = (α + β)/2,  c₂ = |α − β|/2,

the second difference of Q_s over the trapezoid's corners. C is smooth in d, α, β and s
(even in α − β, α and β; s is kept at or above S_MIN), so Levenberg–Marquardt meets no
kinks, and dQ_s/dx = x Φ + s φ, dQ_s/ds = s Φ give the analytic Jacobian. This model
replaced a Gaussian edge Φ(d/s), whose shape is not that of the box-integrated rim: on
sharp renders at high signal that was 1.2x the Cramér–Rao bound, this model is within
a few per cent of it at every signal level (tests/test_measure.py, docs/measure.md).

The eight parameters (u0, v0, m11, m12, m22, a, b, t = s²) are found by
Levenberg–Marquardt (Marquardt 1963: (JᵀWJ + λ diag JᵀWJ) δ = JᵀW r), weighted by the
pixel variances, with the bound t ≥ S_MIN² held by an active set; the centre's sigma is
from (JᵀWJ)⁻¹ at the solution, the propagated noise of an efficient estimator (it
attains the Cramér–Rao bound when the model fits).
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

S_MIN = 0.03          # px: the least Gaussian blur s (a numerical floor: C stays smooth)
_N_MIN = 1e-4         # floor of the normal's components α, β in C's 1/(αβ)
_SQRT_2PI = np.sqrt(2.0 * np.pi)


def coverage(d, al, be, s, derivatives: bool = False):
    """Fraction C of a unit square pixel on the inner side of a straight edge at the
    signed distance ``d`` from its centre (positive inside), with the edge normal
    (α, β) = (|n_u|, |n_v|) and a Gaussian blur ``s``: C = P(α X + β Y + s Z < d).
    With ``derivatives``, also ∂C/∂d, ∂C/∂α, ∂C/∂β and ∂C/∂s.

    Evaluated at −|d| and reflected (C(d) = 1 − C(−d)): the second difference over the
    corners is then of small numbers, with no cancellation deep inside the target."""
    inside = d > 0
    e = -np.abs(d)
    floor_a, floor_b = al < _N_MIN, be < _N_MIN
    al, be = np.maximum(al, _N_MIN), np.maximum(be, _N_MIN)
    c1, c2 = 0.5 * (al + be), 0.5 * np.abs(al - be)
    ab = al * be
    Q = Qd = Qs = 0.0
    parts = []
    for sign, x in ((1.0, e + c1), (-1.0, e + c2), (-1.0, e - c2), (1.0, e - c1)):  # the four corners
        z = x / s
        Phi = ndtr(z)
        phi = np.exp(-0.5 * z * z) / _SQRT_2PI
        q1 = x * Phi + s * phi                       # dQ_s/dx
        Q = Q + sign * 0.5 * ((x * x + s * s) * Phi + x * s * phi)
        if derivatives:
            Qd = Qd + sign * q1
            Qs = Qs + sign * s * Phi                 # dQ_s/ds
            parts.append(q1)
    F = Q / ab
    C = np.where(inside, 1.0 - F, F)
    if not derivatives:
        return C
    # ∂E/∂c₁ and ∂E/∂c₂ of the second difference E = αβ F; then ∂F/∂α = (∂E/∂α)/(αβ) − F/α
    Ec1 = parts[0] - parts[3]
    Ec2 = parts[2] - parts[1]
    sg = np.sign(al - be)
    Fa = (0.5 * (Ec1 + sg * Ec2)) / ab - F / al
    Fb = (0.5 * (Ec1 - sg * Ec2)) / ab - F / be
    Fa = np.where(floor_a, 0.0, Fa)
    Fb = np.where(floor_b, 0.0, Fb)
    refl = np.where(inside, -1.0, 1.0)
    return C, Qd / ab, refl * Fa, refl * Fb, refl * Qs / ab


def _model(P, U, V, jacobian: bool = False):
    """The window model at the parameters P (k, 8): u0, v0, m11, m12, m22, a, b, t = s².
    With ``jacobian``, also ∂I/∂P (k, S, S, 8), analytic (chain rule through ρ, |∇ρ|
    and the normal)."""
    u0, v0, m11, m12, m22, a, b, t = (P[:, i, None, None] for i in range(8))
    x, y = U - u0, V - v0
    gx, gy = m11 * x + m12 * y, m12 * x + m22 * y            # M p = ½ ∇ρ²
    rho = np.sqrt(np.maximum(x * gx + y * gy, 1e-12))
    G = np.maximum(np.sqrt(gx * gx + gy * gy), 1e-300)        # |M p| = ρ |∇ρ|
    grad = np.maximum(G / rho, 1e-6)                          # |∇ρ|
    d = (1.0 - rho) / grad
    al, be = np.abs(gx) / G, np.abs(gy) / G
    s = np.sqrt(np.maximum(t, S_MIN**2))
    if not jacobian:
        return b + a * coverage(d, al, be, s)
    C, Cd, Ca, Cb, Cs = coverage(d, al, be, s, derivatives=True)
    zero = np.zeros_like(x)
    J = np.empty(C.shape + (8,))
    sx, sy = np.sign(gx), np.sign(gy)
    # ∂(gx, gy, ρ²) per shape parameter: u0, v0, m11, m12, m22
    for q, (dgx, dgy, drho2) in enumerate(((-m11 + zero, -m12 + zero, -2 * gx), (-m12 + zero, -m22 + zero, -2 * gy),
                                           (x, zero, x * x), (y, x, 2 * x * y), (zero, y, y * y))):
        drho = drho2 / (2 * rho)
        dG = (gx * dgx + gy * dgy) / G
        dgrad = dG / rho - grad * drho / rho
        dd = -drho / grad - d * dgrad / grad
        dal = (sx * dgx - al * dG) / G
        dbe = (sy * dgy - be * dG) / G
        J[..., q] = a * (Cd * dd + Ca * dal + Cb * dbe)
    J[..., 5] = C
    J[..., 6] = 1.0
    J[..., 7] = a * Cs / (2 * s)
    return b + a * C, J


def fit(w: np.ndarray, start_uv: np.ndarray, radius: np.ndarray, var: np.ndarray, iterations: int = 100):
    """Fit every window of the stack ``w`` (k, S, S) (window coordinates, pixel centres
    at +0.5) by Levenberg–Marquardt. Returns centres (k, 2), their sigma (k,) and the
    parameters (k, 8). Windows that have converged (centre step below 1e-9 px with
    small damping) leave the iteration."""
    k, S, _ = w.shape
    grid = np.arange(S) + 0.5
    U, V = grid[None, None, :], grid[None, :, None]
    border = np.concatenate([w[:, 0], w[:, -1]], axis=1)
    b0 = np.median(border, axis=1)
    a0 = np.percentile(w.reshape(k, -1), 99, axis=1) - b0
    r2 = 1.0 / radius**2
    P = np.stack([start_uv[:, 0], start_uv[:, 1], r2, np.zeros(k), r2, a0, b0, np.full(k, 0.04)], axis=1)
    Wt = 1.0 / var.reshape(k, -1)
    obs = w.reshape(k, -1)
    lam = np.full(k, 1e-3)
    eye = np.eye(8)

    def evaluate(P, idx):
        f, J = _model(P, U, V, jacobian=True)
        r = obs[idx] - f.reshape(len(idx), -1)
        return (r * r * Wt[idx]).sum(axis=1), r, J.reshape(len(idx), S * S, 8)

    active = np.arange(k)
    cost, r, J = evaluate(P, active)
    for _ in range(iterations):  # a loop over iterations; each works on all active windows
        JW = J * Wt[active, :, None]
        N = np.swapaxes(JW, 1, 2) @ J
        g = (JW * r[:, :, None]).sum(axis=1)
        D = np.einsum("kii->ki", N)
        M = N + (lam[active, None] * D + 1e-12 * D.mean(axis=1, keepdims=True) + 1e-300)[:, :, None] * eye
        bad = ~np.isfinite(M).all(axis=(1, 2)) | ~np.isfinite(g).all(axis=1)
        M[bad] = eye
        g[bad] = 0.0
        dP = np.linalg.solve(M, g[..., None])[..., 0]
        # the blur's bound s² ≥ S_MIN²: where it is held there, solve for the other seven
        held = (P[active, 7] + dP[:, 7] < S_MIN**2) & (P[active, 7] <= S_MIN**2)
        if held.any():
            Mh, gh = M[held], g[held]
            Mh[:, 7, :] = Mh[:, :, 7] = 0.0
            Mh[:, 7, 7] = 1.0
            gh[:, 7] = 0.0
            dP[held] = np.linalg.solve(Mh, gh[..., None])[..., 0]
        trial = P[active] + dP
        trial[:, 7] = np.maximum(trial[:, 7], S_MIN**2)
        c1, r1, J1 = evaluate(trial, active)
        better = c1 < cost
        P[active[better]] = trial[better]
        cost = np.where(better, c1, cost)
        r = np.where(better[:, None], r1, r)
        J = np.where(better[:, None, None], J1, J)
        lam[active] = np.where(better, np.maximum(lam[active] / 10, 1e-10), lam[active] * 10)
        done = (np.abs(dP[:, :2]).max(axis=1) < 1e-9) & (lam[active] < 1e-2) | (lam[active] > 1e12) | bad
        if done.all():
            break
        keep = ~done
        active, cost, r, J = active[keep], cost[keep], r[keep], J[keep]
    _, _, J = evaluate(P, np.arange(k))  # the normal matrix at the solution
    JW = J * Wt[:, :, None]
    N = np.swapaxes(JW, 1, 2) @ J
    D = np.einsum("kii->ki", N)
    ok = np.isfinite(N).all(axis=(1, 2)) & (D[:, :7] > 0).all(axis=1)
    Ns = np.where(ok[:, None, None], N, eye)
    # a blur held at its bound is not estimated: the centre's covariance is that of the other seven
    h = P[:, 7] <= S_MIN**2
    Ns[h, 7, :] = Ns[h, :, 7] = 0.0
    Ns[h, 7, 7] = 1.0
    Q = np.linalg.inv(Ns + (1e-12 * D.mean(axis=1, keepdims=True) * ok[:, None] + 1e-300)[:, :, None] * eye)
    sigma = np.sqrt(np.maximum(0.5 * (Q[:, 0, 0] + Q[:, 1, 1]), 0.0))
    uv = P[:, :2].copy()
    uv[~ok] = np.nan
    sigma[~ok] = np.nan
    return uv, sigma, P
