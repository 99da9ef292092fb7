"""How much memory a run will need, estimated from the input's counts before anything
is allocated, and the limit it must stay under.

A design with a target spacing of 0.1 mm, a ring of ten thousand stations or a camera of
1e5 x 1e5 pixels is a mistake in the input, not a request for a terabyte: each stage
multiplies the counts it will meet (targets x stations, observations x unknowns,
pixels x images) by the bytes it keeps per item and refuses, in one line naming the
file and field and giving the estimate and the limit, when that exceeds the limit.

The limit is ``--memory-limit GB`` on the command line, else the environment variable
``KEMBLA_MEMORY_LIMIT_GB``, else half of the physical memory (8 GB where the system does
not tell). GB are 10^9 bytes.

The bytes per item are measured, not guessed: the peak of numpy
allocations (``tracemalloc``) of the visibility check and of an adjustment, and the
peak resident size of a render and a measurement, divided by the counts;
``tests/test_size_limits.py`` checks the estimates against such peaks.
"""

from __future__ import annotations

import math
import os

from .errors import InputError

GB = 1e9
ENVIRONMENT_VARIABLE = "KEMBLA_MEMORY_LIMIT_GB"
FALLBACK_LIMIT_GB = 8.0

# -- measured bytes per item -----------------------------------------------------------
#: target generation: the grid of a face, its inside test, coordinates, normals and the
#: de-duplication of shared edges (``adjust.design.targets.grid_targets``)
BYTES_PER_TARGET = 150
#: visibility, per (image, target) pair: reason, incidence, diameter, projection, the
#: target-to-camera vectors and the sight lines of the candidates
#: (``adjust.design.visibility``)
BYTES_PER_IMAGE_TARGET = 170
#: one sight line against one triangle (Moller-Trumbore temporaries,
#: ``adjust.design.intersect.crossings``), at most a chunk of them at a time
BYTES_PER_SEGMENT_TRIANGLE = 140
#: adjustment, per image observation: whitened residuals, the 2 x 19 Jacobians and
#: their sorted, transposed and multiplied copies, the reliability of each observation
BYTES_PER_OBSERVATION = 2400
#: dense arrays of n1 x 3 n2 floats (camera unknowns x point coordinates) alive at the
#: peak where the network has many rays per point: the factor N-bar diag(L) of the dense
#: reduction, the cofactor maps E of the points and E Q11 (``adjust.normals``,
#: ``adjust.covariance``, ``adjust.reliability``); none where N-bar's blocks are under a
#: quarter of E (few rays per point): then everything is formed from the blocks
DENSE_CROSS_COPIES = 2.5
#: elements of N-bar's blocks per image observation (its 6 x 3 exterior block)
BLOCK_ELEMENTS_PER_OBSERVATION = 18
#: dense n1 x n1 matrices alive at once: N1, the reduced normals, their factor and inverse
DENSE_CAMERA_COPIES = 6
#: render, per pixel of a full frame: the film, its float64 copy, the radiance, the
#: vignetted radiance, the sensor model's electrons and noise, the 16-bit image, the
#: saturation map and its integral image (``render.photographs``)
RENDER_BYTES_PER_PIXEL = 100
#: render, per pixel of the mosaic of crop windows: film and its float64 copy
RENDER_BYTES_PER_WINDOW_PIXEL = 40
#: measure, per pixel: the image, its float copy, the local mean, the threshold and the
#: labels of the blobs (``measure.detect``)
MEASURE_BYTES_PER_PIXEL = 12
#: measure, per pixel of a detection window: the window, signal, variance, background,
#: weights and masks (``measure.centre``)
MEASURE_BYTES_PER_WINDOW_PIXEL = 120

_limit_gb: float | None = None  # --memory-limit of the running command


def set_memory_limit_gb(gb: float | None) -> None:
    """The command line's ``--memory-limit`` (None: the environment or the default)."""
    global _limit_gb
    if gb is not None and not (math.isfinite(gb) and gb > 0):
        raise InputError(f"--memory-limit must be a positive number of GB, got {gb}")
    _limit_gb = gb


def physical_memory_bytes() -> float | None:
    """Physical memory from ``os.sysconf`` (SC_PHYS_PAGES x SC_PAGE_SIZE), None where unknown."""
    try:
        n = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None
    return float(n) if n > 0 else None


def memory_limit_bytes() -> float:
    """``--memory-limit``, else ``KEMBLA_MEMORY_LIMIT_GB``, else half the physical memory (8 GB)."""
    if _limit_gb is not None:
        return _limit_gb * GB
    raw = os.environ.get(ENVIRONMENT_VARIABLE)
    if raw is not None and raw.strip():
        try:
            gb = float(raw)
        except ValueError:
            gb = math.nan
        if not (math.isfinite(gb) and gb > 0):
            raise InputError(f"environment variable {ENVIRONMENT_VARIABLE}: '{raw}' is not a positive number of GB")
        return gb * GB
    phys = physical_memory_bytes()
    return 0.5 * phys if phys else FALLBACK_LIMIT_GB * GB


def format_bytes(n: float) -> str:
    """Bytes in decimal units, two significant digits (``1.4 TB``); beyond PB in powers of ten."""
    for unit, size in (("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= 1e3 * 1e15:
            return f"{format_count(n)} B"
        if n >= size:
            return f"{n / size:.1f} {unit}" if n / size < 10 else f"{n / size:.0f} {unit}"
    return f"{n:.0f} B"


def format_count(n: float) -> str:
    """A count as it is up to a million, beyond in powers of ten (``6.0e9``)."""
    if n < 1e6:
        return f"{int(round(n))}"
    mantissa, exponent = f"{n:.1e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def check_size(estimate_bytes, what: str, where: str) -> None:
    """Refuse, with one line, a run whose estimated memory exceeds the limit.

    ``estimate_bytes``: bytes, or {purpose: bytes} (summed; each part is named);
    ``what``: the input that needs it ("[targets] spacing = 0.0001 m gives 5.0e8
    targets x 8 stations"); ``where``: the file. The line reads
    ``<where>: <what> (about 1.4 TB for visibility and 9 TB for the adjustment); the
    limit is 12 GB (--memory-limit or KEMBLA_MEMORY_LIMIT_GB)``."""
    parts = estimate_bytes if isinstance(estimate_bytes, dict) else {"": estimate_bytes}
    total = float(sum(parts.values()))
    limit = memory_limit_bytes()
    if total <= limit:
        return
    shown = " and ".join(f"{format_bytes(b)}{' for ' + k if k else ''}" for k, b in parts.items() if b > 0)
    raise InputError(f"{where}: {what} (about {shown}); the limit is {format_bytes(limit)} "
                     f"(--memory-limit or {ENVIRONMENT_VARIABLE})")


# -- estimates -------------------------------------------------------------------------
def targets_bytes(n_targets: float) -> float:
    """Generating and holding ``n_targets`` targets."""
    return BYTES_PER_TARGET * float(n_targets)


def visibility_bytes(n_images: float, n_targets: float, n_triangles: float,
                     chunk: float = 500_000) -> float:
    """Peak of ``adjust.design.visibility.visibility``: its (image, target) arrays plus
    one chunk of sight-line x triangle tests (every pair taken as a candidate: an upper
    bound, about twice the peak when half the pairs face away)."""
    pairs = float(n_images) * float(n_targets)
    return BYTES_PER_IMAGE_TARGET * pairs + BYTES_PER_SEGMENT_TRIANGLE * min(pairs * float(n_triangles), chunk)


def adjustment_bytes(n_observations: float, n_camera_unknowns: float, n_points: float) -> float:
    """Peak of an adjustment with its covariance and reliability (``adjust.run``):
    per-observation arrays, the dense n1 x 3 n2 arrays of camera unknowns and point
    coordinates where there are many rays per point (``DENSE_CROSS_COPIES``), and the
    n1 x n1 reduced normals, their factor and inverse (Marshall 1989 eq. 4.11, 4.13)."""
    n1, n2, m = float(n_camera_unknowns), float(n_points), float(n_observations)
    cross = n1 * 3.0 * n2
    dense = BLOCK_ELEMENTS_PER_OBSERVATION * m >= cross / 4  # ``Cofactors.E_is_sparse`` false
    return 8.0 * ((DENSE_CROSS_COPIES * cross if dense else 0.0) + DENSE_CAMERA_COPIES * n1 * n1) \
        + BYTES_PER_OBSERVATION * m


def camera_unknowns(n_images: float, n_blocks: float, n_coupled_points: float = 0) -> float:
    """n1 of Brown's partition: six exterior unknowns per image, at most ten interior
    per camera block, three per point kept in X1 (an upper bound)."""
    return 6.0 * float(n_images) + 10.0 * float(n_blocks) + 3.0 * float(n_coupled_points)


def render_image_bytes(width_px: float, height_px: float, windows_px: float = 0.0) -> float:
    """One rendered image: the full-frame arrays and the film of its crop windows."""
    return RENDER_BYTES_PER_PIXEL * float(width_px) * float(height_px) \
        + RENDER_BYTES_PER_WINDOW_PIXEL * float(windows_px)


def measure_image_bytes(width_px: float, height_px: float) -> float:
    """Reading and thresholding one image."""
    return MEASURE_BYTES_PER_PIXEL * float(width_px) * float(height_px)


def measure_windows_bytes(n_windows: float, window_px: float) -> float:
    """Centring ``n_windows`` windows of ``window_px`` x ``window_px`` pixels at once."""
    return MEASURE_BYTES_PER_WINDOW_PIXEL * float(n_windows) * float(window_px) ** 2


def check_network_size(net, where: str, what: str = "the adjustment") -> None:
    """Refuse a network (``adjust.network.Network``) whose adjustment would exceed the
    memory limit: :func:`adjustment_bytes` of its observations, images, camera blocks
    and points."""
    m = len(net.obs_point)
    n1 = camera_unknowns(net.n_images, net.n_blocks)
    check_size(adjustment_bytes(m, n1, net.n_points),
               f"{what} of {format_count(m)} observations of {format_count(net.n_points)} points in "
               f"{format_count(net.n_images)} images", where)
