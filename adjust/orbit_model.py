"""A smooth orbit: successive projection centres on a polynomial in time.

Over a short arc an orbit is close to a polynomial of low degree d in time (a
circular orbit at 435 km departs from its osculating parabola by ~8 m over 20 s, the
third derivative ω³r of its position). The model observes, for every window of d + 2
successive exposures of one arc, how far the last centre lies from the polynomial
through the d + 1 before it:

    e_k = X0_k − Σ_i L_i(t_k) X0_i = 0 ± σ_orbit,    L_i(t) = Π_{j≠i} (t − t_j)/(t_i − t_j)

(Lagrange's interpolation, i over the window's first d + 1 exposures), in metres per
coordinate, weighted with the model's misfit σ_orbit. The conditions of a window are
linear in the centres, so an orbit that is a polynomial of degree d satisfies them
exactly whatever its spacing in time. With position observations of the centres this
is the orbit's dynamic smoothing of the tracking; alone it ties the centres of a strip
of space photographs together (Ali & Brandenberger 1981: the camera parameters as
observations).
"""

from __future__ import annotations

import numpy as np


def lagrange_extrapolation(times: np.ndarray) -> np.ndarray:
    """(k, d + 2) coefficients c of every window's condition Σ c_i X0_i: −L_i(t_last)
    for the first d + 1 exposures of a window and 1 for its last (``times`` (k, d + 2))."""
    t = np.asarray(times, float)
    before, last = t[:, :-1], t[:, -1:]
    n = before.shape[1]
    other = ~np.eye(n, dtype=bool)
    num = np.where(other[None], last[:, :, None] - before[:, None, :], 1.0).prod(axis=2)
    den = np.where(other[None], before[:, :, None] - before[:, None, :], 1.0).prod(axis=2)
    return np.concatenate([-num / den, np.ones((len(t), 1))], axis=1)


def orbit_windows(image: np.ndarray, time: np.ndarray, arc: np.ndarray, degree: int):
    """The windows of d + 2 successive exposures within each arc: (k, d + 2) image
    indices, in time order, and their coefficients (:func:`lagrange_extrapolation`)."""
    image, time, arc = np.asarray(image, int), np.asarray(time, float), np.asarray(arc)
    width = degree + 2
    order = np.lexsort((time, arc))
    image, time, arc = image[order], time[order], arc[order]
    if len(image) < width:
        return np.zeros((0, width), int), np.zeros((0, width))
    start = np.arange(len(image) - width + 1)
    rows = start[:, None] + np.arange(width)
    same = (arc[rows] == arc[rows[:, :1]]).all(axis=1)
    rows = rows[same]
    return image[rows], lagrange_extrapolation(time[rows])


def check_orbit(image: np.ndarray, time: np.ndarray, arc: np.ndarray, degree: int, sigma_m: float,
                n_images: int) -> None:
    """One clear line for an orbit model that cannot be used."""
    image, time, arc = np.asarray(image), np.asarray(time, float), np.asarray(arc)
    if not (len(image) == len(time) == len(arc)):
        raise ValueError("orbit model: orbit_image, orbit_time and orbit_arc differ in length")
    if len(image) == 0:
        return
    if isinstance(degree, (bool, np.bool_)) or degree < 0 or int(degree) != degree:
        raise ValueError(f"orbit model: the degree must be a whole number >= 0, got {degree!r}")
    if not (np.isfinite(sigma_m) and sigma_m > 0):
        raise ValueError(f"orbit model: the misfit sigma must be positive (m), got {sigma_m!r}")
    if not np.isfinite(time).all():
        raise ValueError("orbit model: every exposure time must be finite")
    if len(np.unique(image)) != len(image) or image.min() < 0 or image.max() >= n_images:
        raise ValueError("orbit model: each image at most once, and only images of the network")
    for a in np.unique(arc):
        t = np.sort(time[arc == a])
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"orbit model: two exposures of arc {a} at the same time")
    longest = max(int((arc == a).sum()) for a in np.unique(arc))
    if longest < degree + 2:
        raise ValueError(f"orbit model: degree {degree} needs {degree + 2} exposures on an arc to add a condition; "
                         f"the longest arc has {longest}")
