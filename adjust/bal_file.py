"""Read and write "Bundle Adjustment in the Large" (BAL) problems (Agarwal, Snavely,
Seitz & Szeliski 2010, "Bundle adjustment in the large", ECCV; the file format of
grail.cs.washington.edu/projects/bal).

The format, whitespace-separated numbers::

    n_cameras n_points n_observations
    camera_index point_index x y          (n_observations lines)
    r1 r2 r3 t1 t2 t3 f k1 k2             (9 per camera, one per line)
    X Y Z                                 (3 per point, one per line)

Snavely's camera model: ``P = R(r) X + t``, ``p = -P / P_z``,
``x_obs = f (1 + k1 |p|² + k2 |p|⁴) p``, in pixels from the image centre, x right and
y up; ``R(r)`` is Rodrigues' rotation of the angle-axis vector r.

Mapping to kembla (docs/conventions.md, docs/bal.md): BAL's camera frame is kembla's
(x right, y up, looking along -z), so ``R_cam_world = R(r)`` and ``X0 = -Rᵀ t``; the
image y axis is up in both, so ``x = x_obs``, ``y = y_obs`` in image coordinates. With
a pixel pitch of 1 (one "mm" of kembla's image space is one BAL pixel) the principal
distance is ``c = f``, the principal point (0, 0). The interior orientation is free per
image (one IO block per BAL camera). The pinhole case (k1 = k2 = 0) is the same model
exactly. BAL *distorts* ideal points while kembla *corrects* measured ones, so a
radial BAL camera has no exact kembla equivalent: see :func:`read_bal`'s ``radial``.
"""

from __future__ import annotations

import io
import re
import warnings
from pathlib import Path

import numpy as np

from .camera import IO_NAMES, Camera
from .errors import InputError
from .network import FIXED, FREE, CameraSetup, Network, State
from .rotation import rotation_from_vector, vector_from_rotation

#: A number as BAL files write them (C's printf %e / %f / %d forms).
_NUMBER = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"
_NOT_A_NUMBER = re.compile(rf"(?<!\S)(?!{_NUMBER}(?!\S))\S+")
RADIAL_CHOICES = ("refuse", "series", "zero")


def _fail(path, line: int, what: str):
    raise InputError(f"{path}: line {line}: {what}")


def _tokens_per_line(data: np.ndarray) -> np.ndarray:
    """The number of whitespace-separated tokens on every line of the bytes ``data``,
    counted at once (a token starts where a non-space follows a space or the start)."""
    space = data <= 32  # blank, tab, newline, carriage return, form feed and other controls
    starts = ~space
    starts[1:] &= space[:-1]
    newlines = np.flatnonzero(data == 10)
    line = np.searchsorted(newlines, np.flatnonzero(starts))  # newlines before each token
    return np.bincount(line, minlength=len(newlines) + 1)


def _first_bad_token(path, text: str) -> None:
    """An InputError naming the line of the first token that is not a number."""
    bad = _NOT_A_NUMBER.search(text)
    if bad:
        line = 1 + text.count("\n", 0, bad.start())
        _fail(path, line, f"{bad.group(0)[:40]!r} is not a number")


def _split_lines(path, text: str):
    """The header counts, the observations (m, 4) and the parameter numbers, with every
    token and count checked against the header (the line of the first mismatch named)."""
    per_line = _tokens_per_line(np.frombuffer(text.encode("utf-8"), dtype=np.uint8))
    filled = np.flatnonzero(per_line)
    if not len(filled):
        raise InputError(f"{path}: empty file (a BAL file starts with 'n_cameras n_points n_observations')")
    try:
        with warnings.catch_warnings():  # a token that is not a number ends the parse: found below
            warnings.simplefilter("ignore", DeprecationWarning)
            values = np.fromstring(text, sep=" ")
    except ValueError:
        values = np.zeros(0)
    if len(values) != per_line.sum() or not np.all(np.isfinite(values)):
        _first_bad_token(path, text)
        raise InputError(f"{path}: a value is not a finite number")
    head, counts = int(filled[0]), values[:3]
    if per_line[head] != 3 or np.any(counts != np.round(counts)) or np.any(counts < 1):
        _fail(path, head + 1, f"the header must be three positive integers 'n_cameras n_points "
                              f"n_observations', got {' '.join(f'{v:g}' for v in values[:per_line[head]])!r}")
    n_cameras, n_points, n_obs = (int(v) for v in counts)
    rows = filled[1:n_obs + 1]
    if len(rows) < n_obs:
        _fail(path, len(per_line), f"the header announces {n_obs} observations, the file has only "
                                   f"{len(rows)} non-empty lines after it")
    wrong = np.flatnonzero(per_line[rows] != 4)
    if len(wrong):
        k = int(wrong[0])
        _fail(path, int(rows[k]) + 1, f"observation {k + 1} of {n_obs} has {per_line[rows[k]]} values, "
                                      f"expected 4 'camera_index point_index x y'")
    params = values[3 + 4 * n_obs:]
    expected = 9 * n_cameras + 3 * n_points
    if len(params) != expected:
        _fail(path, int(rows[-1]) + 2, f"after the observations the header announces {expected} parameters "
                                       f"(9 x {n_cameras} cameras + 3 x {n_points} points), the file has "
                                       f"{len(params)}")
    return (n_cameras, n_points), values[3:3 + 4 * n_obs].reshape(n_obs, 4), params, rows + 1


def _check_indices(path, obs: np.ndarray, sizes, line_of) -> None:
    """Camera and point indices: integers within the header's counts, and no point
    observed twice in one camera (the line of the first offender named)."""
    for column, name, n in ((0, "camera", sizes[0]), (1, "point", sizes[1])):
        idx = obs[:, column]
        bad = np.flatnonzero((idx != np.round(idx)) | (idx < 0) | (idx >= n))
        if len(bad):
            k = int(bad[0])
            _fail(path, int(line_of[k]), f"{name} index {idx[k]:g} is not an integer in 0..{n - 1} "
                                         f"(the header has {n} {name}s)")
    pairs = obs[:, 0].astype(np.int64) * sizes[1] + obs[:, 1].astype(np.int64)
    repeated = np.ones(len(pairs), bool)
    repeated[np.unique(pairs, return_index=True)[1]] = False  # all but first occurrences
    if repeated.any():
        k = int(np.flatnonzero(repeated)[0])
        _fail(path, int(line_of[k]), f"point {int(obs[k, 1])} is observed twice in camera {int(obs[k, 0])}")


def radial_series(f: np.ndarray, k1: np.ndarray, k2: np.ndarray) -> np.ndarray:
    """kembla's K1, K2, K3 (n, 3) for BAL's radial distortion, by reversion of the
    series: BAL's measured radius ``w = u (1 + k1 u² + k2 u⁴)`` (u = ideal radius / f)
    inverts to ``u = w (1 - k1 w² + (3k1² - k2) w⁴ + (8 k1 k2 - 12 k1³) w⁶ + c9 w⁸ + ...)``
    (Abramowitz & Stegun 1964 eq. 3.6.25), and kembla's correction of the measured
    radius r = f w is ``r (K1 r² + K2 r⁴ + K3 r⁶)``. The models differ by the remainder of the
    series: in the ideal radius by f c9 w⁹ to first order, c9 = 55k1⁴ - 55k1²k2 + 5k2²
    (tests/test_bal_file.py checks it)."""
    f2 = f * f
    return np.stack([-k1 / f2, (3 * k1**2 - k2) / f2**2, (8 * k1 * k2 - 12 * k1**3) / f2**3], axis=1)


def read_bal(path, radial: str = "refuse", free=("c",), sigma_px: float = 1.0) -> tuple[Network, State]:
    """Read a BAL problem into kembla's network and its initial state.

    One IO block per BAL camera (``per_image``), pixel pitch 1 (kembla's mm are BAL's
    pixels), c = f, xp = yp = 0; ``free``: the interior parameters estimated per image
    (default c, as BAL's f; the others fixed); ``sigma_px``: the standard deviation of
    every image coordinate (BAL gives none; 1 makes v'Pv the sum of squared pixel
    residuals, twice Ceres' cost).

    ``radial`` says what to do with cameras whose k1 or k2 is not zero:
    "refuse" (InputError naming the first such camera), "series" (kembla's K1..K3 from
    :func:`radial_series`: a different model, equal up to O(|p|⁹) terms), or "zero"
    (k1 = k2 = 0 set: the pinhole variant of the problem).
    """
    if radial not in RADIAL_CHOICES:
        raise ValueError(f"radial must be one of {RADIAL_CHOICES}, got {radial!r}")
    text = Path(path).read_text(encoding="utf-8", errors="replace")
    sizes, obs, params, line_of = _split_lines(path, text)
    n_cameras, n_points = sizes
    _check_indices(path, obs, sizes, line_of)
    cams = params[:9 * n_cameras].reshape(n_cameras, 9)
    xyz = params[9 * n_cameras:].reshape(n_points, 3)
    f, k = cams[:, 6], cams[:, 7:9]
    if np.any(f <= 0):
        j = int(np.flatnonzero(f <= 0)[0])
        raise InputError(f"{path}: camera {j}: focal length f = {f[j]:g} must be positive")
    radial_cams = np.flatnonzero(np.any(k != 0, axis=1))
    if len(radial_cams) and radial == "refuse":
        j = int(radial_cams[0])
        raise InputError(f"{path}: camera {j} has radial distortion k1 = {k[j, 0]:g}, k2 = {k[j, 1]:g} "
                         f"({len(radial_cams)} of {n_cameras} cameras have some): BAL distorts ideal points "
                         f"and kembla corrects measured ones, so the models differ; read it with "
                         f"radial='series' (kembla's K1..K3 from the reverted series) or radial='zero' "
                         f"(the pinhole variant)")
    interior = np.zeros((n_cameras, len(IO_NAMES)))
    interior[:, 0] = f
    if radial == "series":
        interior[:, 3:6] = radial_series(f, k[:, 0], k[:, 1])
    R = rotation_from_vector(cams[:, :3])
    X0 = -np.einsum("jba,jb->ja", R, cams[:, 3:6])
    network = bal_network(obs[:, 0].astype(int), obs[:, 1].astype(int), obs[:, 2:4], n_cameras, n_points,
                          float(np.median(f)), free, sigma_px)
    return network, State(interior, R, X0, xyz)


def bal_network(obs_camera, obs_point, obs_xy, n_cameras: int, n_points: int, c: float,
                free=("c",), sigma_px: float = 1.0) -> Network:
    """The kembla network of BAL observations (image coordinates, y up, pixels): one
    camera with pixel pitch 1 and interior orientation per image, a format of even
    integer size that holds every observation (its centre is BAL's origin exactly)."""
    half = np.ceil(np.abs(obs_xy).max(axis=0)) + 1.0 if len(obs_xy) else np.ones(2)
    width, height = (int(2 * h) for h in half)
    camera = Camera(c=c, width_px=width, height_px=height, pixel_pitch_mm=(1.0, 1.0), id="bal")
    status = np.array([FREE if n in free else FIXED for n in IO_NAMES])
    setup = CameraSetup(camera, status, np.full(len(IO_NAMES), np.inf), per_image=True)
    uv = np.stack([obs_xy[:, 0] + 0.5 * width, 0.5 * height - obs_xy[:, 1]], axis=1)
    return Network([setup], np.arange(n_cameras).astype(str).tolist(), np.zeros(n_cameras, int),
                   np.arange(n_points).astype(str).tolist(), obs_camera, obs_point, uv,
                   np.full(len(obs_point), float(sigma_px)))


def bal_text(obs_camera, obs_point, obs_xy, rotation_vectors, translations, f, k1k2, xyz) -> str:
    """A BAL problem as text (the format of the module docstring), every number with
    17 significant digits so that it reads back exactly."""
    cams = np.column_stack([rotation_vectors, translations, f, k1k2]).ravel()
    table = np.column_stack([obs_camera, obs_point, obs_xy])
    out = io.StringIO()
    out.write(f"{len(f)} {len(xyz)} {len(obs_point)}\n")
    np.savetxt(out, table, fmt=["%d", "%d", "%.17g", "%.17g"])
    np.savetxt(out, np.concatenate([cams, np.asarray(xyz, float).ravel()]), fmt="%.17g")
    return out.getvalue()


def state_to_bal(net: Network, st: State) -> dict:
    """BAL's camera parameters (r, t, f) and observations of a kembla network read by
    :func:`read_bal`, the inverse mapping: r = log R, t = -R X0, f = c; x, y from the
    pixel coordinates (pixel pitch 1, origin at the format centre)."""
    wh = net.format_centre_px()[net.obs_image]
    xy = np.stack([net.obs_uv[:, 0] - wh[:, 0], wh[:, 1] - net.obs_uv[:, 1]], axis=1)
    t = -np.einsum("jab,jb->ja", st.R, st.X0)
    return {"rotation_vectors": vector_from_rotation(st.R), "translations": t,
            "f": st.io[net.image_block, 0], "obs_xy": xy}
