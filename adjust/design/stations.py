"""Camera stations: convergent rings, normal pairs and strips, aerial strips and blocks,
explicit stations. Every station is a projection centre X0 and R_cam_world.

Convergence angle (Marshall 1989 §9.2.1): the apex angle of the cone through the
stations whose apex is the centre of the target array; a ring of stations with
convergence γ sees the centre at γ/2 off the cone axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rotation import rotation_from_atk, rotation_from_opk
from ..simulate import look_at


@dataclass
class Station:
    X0: np.ndarray
    R: np.ndarray
    camera: str
    label: str = ""


def _basis(axis):
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    ref = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(ref, a)
    e1 /= np.linalg.norm(e1)
    return a, e1, np.cross(a, e1)


def _up_for(view):
    """World 'up' for look_at: +Z unless the camera looks (nearly) vertically."""
    return (0.0, 0.0, 1.0) if abs(view[2]) < 0.95 * np.linalg.norm(view) else (0.0, 1.0, 0.0)


def _kappa(kappas, k):
    return np.radians(kappas[k % len(kappas)]) if kappas else 0.0


def ring(n: int, convergence_deg: float, distance: float, centre, axis=(0.0, -1.0, 0.0),
         start_deg: float = 0.0, kappa_deg=(), camera: str = "", label: str = "ring") -> list[Station]:
    """``n`` stations on the cone with apex angle ``convergence_deg`` about ``axis``
    (from the centre towards the cameras), ``distance`` from the centre, all aimed at it."""
    a, e1, e2 = _basis(axis)
    h = np.radians(convergence_deg) / 2
    out = []
    for k in range(n):  # stations (few)
        phi = np.radians(start_deg) + 2 * np.pi * k / n
        X0 = np.asarray(centre, float) + distance * (np.cos(h) * a + np.sin(h) * (np.cos(phi) * e1 + np.sin(phi) * e2))
        out.append(Station(X0, look_at(X0, centre, up=_up_for(np.asarray(centre) - X0), kappa=_kappa(kappa_deg, k)),
                           camera, f"{label}{k + 1}"))
    return out


def normal_strip(n: int, base_distance_ratio: float, distance: float, centre, axis=(0.0, -1.0, 0.0),
                 kappa_deg=(), camera: str = "", label: str = "normal", direction=None) -> list[Station]:
    """``n`` stations on a line across ``axis`` (along ``direction`` when given), base
    B = ratio·distance apart, camera axes parallel (the "normal" case), the strip
    centred on the object."""
    a, e1, _ = _basis(axis)
    if direction is not None:
        e1 = np.asarray(direction, float) - np.dot(direction, a) * a
        e1 /= np.linalg.norm(e1)
    B = base_distance_ratio * distance
    out = []
    for k in range(n):
        X0 = np.asarray(centre, float) + distance * a + (k - (n - 1) / 2) * B * e1
        target = X0 - distance * a
        out.append(Station(X0, look_at(X0, target, up=_up_for(-a), kappa=_kappa(kappa_deg, k)), camera,
                           f"{label}{k + 1}"))
    return out


def aerial_grid(ground_size, footprint, overlap: float = 0.6, sidelap: float = 0.2) -> tuple[int, int, float, float]:
    """Photographs along (nx) and strips across (ny) of an aerial block, the base and the
    strip spacing (:func:`aerial_block`)."""
    L, W = ground_size
    base = footprint[0] * (1 - overlap)
    spacing = footprint[1] * (1 - sidelap)
    nx = max(2, int(np.ceil(L / base)) + 1)
    ny = max(1, int(np.ceil(max(W - footprint[1], 0) / spacing)) + 1)
    return nx, ny, base, spacing


def aerial_block(centre, flying_height: float, ground_size, footprint, overlap: float = 0.6,
                 sidelap: float = 0.2, kappa_deg=(), camera: str = "", label: str = "strip") -> list[Station]:
    """Vertical photographs over ``ground_size`` (length along X, width along Y) at
    ``flying_height`` above ``centre``; ``footprint`` the ground coverage of one photo
    (along, across); base = along·(1 - overlap), strip spacing = across·(1 - sidelap)."""
    nx, ny, base, spacing = aerial_grid(ground_size, footprint, overlap, sidelap)
    out = []
    for j in range(ny):
        for i in range(nx):
            x = (i - (nx - 1) / 2) * base
            y = (j - (ny - 1) / 2) * spacing
            X0 = np.asarray(centre, float) + [x, y, flying_height]
            R = look_at(X0, X0 - [0, 0, 1.0], up=(0.0, 1.0, 0.0), kappa=_kappa(kappa_deg, i + j * nx))
            out.append(Station(X0, R, camera, f"{label}{j + 1}.{i + 1}"))
    return out


def explicit(position, camera: str = "", atk_deg=None, opk_deg=None, look_at_point=None,
             kappa_deg: float = 0.0, label: str = "") -> Station:
    X0 = np.asarray(position, float)
    if atk_deg is not None:
        R = rotation_from_atk(*np.radians(atk_deg))
    elif opk_deg is not None:
        R = rotation_from_opk(*np.radians(opk_deg))
    else:
        target = np.asarray(look_at_point, float)
        R = look_at(X0, target, up=_up_for(target - X0), kappa=np.radians(kappa_deg))
    return Station(X0, R, camera, label)
