"""Simulated blocks of independent models for the aerial methods' tests: the truth, the
models formed from it exactly (each model s_m R_m (X − C_left), with both projection
centres), and noise drawn from each model point's own covariance."""

from __future__ import annotations

import numpy as np

from kembla.adjust.aerial.point_sets import PointSet, centre_id
from kembla.adjust.aerial.transformation_block import Control
from kembla.adjust.rotation import rotation_from_vector

BASE, SPACING, HEIGHT = 1000.0, 1600.0, 1500.0


def ground_points(rng, strips: int, photos: int):
    """Points at the six Gruber positions of every model and between the strips."""
    xs = np.arange(0, (photos - 1) * BASE + 1, BASE / 2)
    ys = np.arange(-0.5, strips - 0.5 + 1e-9, 0.5) * SPACING
    gx, gy = np.meshgrid(xs, ys)
    xyz = np.column_stack([gx.ravel(), gy.ravel(), 30 * np.sin(gx.ravel() / 900) + rng.normal(0, 5, gx.size)])
    return np.array([f"p{k}" for k in range(len(xyz))], object), xyz


def block(rng, strips: int = 2, photos: int = 5, sigma_xy: float = 0.05, sigma_z: float = 0.12,
          centre_sigma: float = 0.05):
    ids, xyz = ground_points(rng, strips, photos)
    centres = {}
    for j in range(strips):
        for i in range(photos):
            centres[f"s{j}.{i}"] = np.array([i * BASE, j * SPACING, HEIGHT]) + rng.normal(0, [20, 20, 10])
    models, truth = [], {p: x for p, x in zip(ids, xyz)}
    truth.update({centre_id(k): v for k, v in centres.items()})
    for j in range(strips):
        for i in range(photos - 1):
            left, right = f"s{j}.{i}", f"s{j}.{i + 1}"
            inside = (np.abs(xyz[:, 0] - (i + 0.5) * BASE) <= 0.5 * BASE + 1e-6) & \
                     (np.abs(xyz[:, 1] - j * SPACING) <= 0.5 * SPACING + 1e-6)
            pid = np.concatenate([ids[inside], [centre_id(left), centre_id(right)]])
            X = np.vstack([xyz[inside], centres[left], centres[right]])
            s, R = rng.uniform(0.5e-3, 2e-3), rotation_from_vector(rng.normal(0, [0.02, 0.02, 0.3]))
            local = s * (X - centres[left]) @ R.T
            sig = np.tile([sigma_xy, sigma_xy, sigma_z], (len(X), 1))
            sig[-2:] = centre_sigma
            cov = np.einsum("na,ab->nab", (s * sig) ** 2, np.eye(3))
            models.append(PointSet(f"m{j}.{i}", pid.astype(object), local, cov, (left, right), f"s{j}"))
    return models, truth


def noisy(models, rng):
    out = []
    for m in models:
        L = np.linalg.cholesky(m.cov)
        out.append(PointSet(m.id, m.point_ids, m.xyz + np.einsum("nab,nb->na", L, rng.normal(size=m.xyz.shape)),
                            m.cov, m.images, m.strip))
    return out


def corner_control(truth, strips, photos, sigma=0.02, vertical_every=2):
    """Horizontal and vertical control at the block's corners and heights along the ends."""
    ids = [p for p in truth if not p.startswith("centre:")]
    xyz = np.array([truth[p] for p in ids])
    xmax, ymin, ymax = (photos - 1) * BASE, -0.5 * SPACING, (strips - 0.5) * SPACING
    corner = ((np.isclose(xyz[:, 0], 0) | np.isclose(xyz[:, 0], xmax))
              & (np.isclose(xyz[:, 1], ymin) | np.isclose(xyz[:, 1], ymax)))
    ends = np.isclose(xyz[:, 0], 0) | np.isclose(xyz[:, 0], xmax) | np.isclose(xyz[:, 0] % (vertical_every * BASE), 0)
    use = corner | ends
    sig = np.full((use.sum(), 3), sigma)
    sig[~corner[use], :2] = np.inf
    return Control(np.array(ids, object)[use], xyz[use], sig)
