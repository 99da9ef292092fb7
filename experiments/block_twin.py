"""A simulated aerial block: the twin of a real block's geometry (Faig 1976 §6.6).

Strips of vertical photographs over terrain given in a map projection with heights;
pass points at the six Gruber positions of every model (on the nadir lines of the
photographs, at the strip's axis and halfway to the next strip, so neighbouring strips
share them); horizontal and vertical control points spread over the block (the corner
ones first). The photographs are taken in the physical world: the points and
projection centres are placed on a sphere (``image_refinement.curved_earth_coordinates``),
every camera looks along its own local vertical (tilted and turned by its seeded
attitude errors), the rays are bent by the standard atmosphere
(``standard_atmosphere_refraction_constant``), and the true camera may carry
systematic errors the adjustments do not model. Image noise is drawn per call of
:func:`observe` from its own generator.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kembla.adjust.aerial import image_refinement as refinement
from kembla.adjust.camera import Camera
from kembla.adjust.errors import AdjustmentError
from kembla.adjust.rotation import rotation_from_vector


@dataclass
class BlockSpec:
    """What a block study file's ``[block]``, ``[camera]`` and ``[control]`` say
    (experiments/block_schema.py)."""
    name: str = "block"
    seed: int = 1
    models_per_strip: tuple = (4, 4)
    photo_scale: float = 10000.0
    overlap: float = 0.6
    sidelap: float = 0.25
    ground_height_m: float = 0.0
    relief_m: float = 0.0
    relief_wavelength_m: float = 5000.0
    position_sigma_m: float = 30.0
    tilt_sigma_deg: float = 0.5
    kappa_sigma_deg: float = 1.0
    alternate_direction: bool = True
    c_mm: float = 152.0
    format_mm: float = 230.0
    sigma_um: float = 4.0
    systematic: dict = field(default_factory=dict)     # true Fraser parameters beyond c (K1, B1, ...)
    horizontal: int = 4
    vertical: int = 10
    sigma_horizontal_m: float = 0.1
    sigma_vertical_m: float = 0.1
    gnss_sigma_m: float = 0.0
    attitude_sigma_deg: float = 0.0
    earth_curvature: bool = True
    refraction: bool = True

    @property
    def flying_height_m(self) -> float:
        """Above the ground: the photo scale times the principal distance."""
        return self.photo_scale * self.c_mm / 1000.0

    @property
    def footprint_m(self) -> float:
        return self.photo_scale * self.format_mm / 1000.0

    @property
    def base_m(self) -> float:
        return self.footprint_m * (1.0 - self.overlap)

    @property
    def strip_spacing_m(self) -> float:
        return self.footprint_m * (1.0 - self.sidelap)


@dataclass
class BlockTwin:
    spec: BlockSpec
    camera: Camera                 # the calibrated camera the adjustments use
    true_camera: Camera            # ... and the one that took the photographs
    image_ids: list
    strips: list                   # strip id of each image
    X0_map: np.ndarray             # (n_images, 3) projection centres in the map frame
    R_map: np.ndarray              # (n_images, 3, 3) R_cam_world in the map frame (the nominal vertical ones turned)
    point_ids: np.ndarray          # (n_points,)
    xyz_map: np.ndarray            # (n_points, 3) map E, N, height
    horizontal_ids: list           # horizontal control candidates, the block's four corners first
    vertical_ids: list             # vertical control candidates
    pairs_image: np.ndarray        # (m,) image index of each visible (image, point)
    pairs_point: np.ndarray        # (m,) point index
    exact_mm: np.ndarray           # (m, 2) the noiseless measured image coordinates

    @property
    def length_m(self) -> float:
        return float(np.ptp(self.X0_map[:, 0]))


def _terrain(spec: BlockSpec, rng, E, N):
    """Smooth seeded relief: a few waves of the given wavelength, peak to peak ``relief_m``."""
    k = 2 * np.pi / spec.relief_wavelength_m
    phases = rng.uniform(0, 2 * np.pi, (3, 2))
    dirs = rng.normal(size=(3, 2))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    z = sum(np.sin(k * (d[0] * E + d[1] * N) + p[0]) for d, p in zip(dirs, phases))
    return spec.ground_height_m + spec.relief_m / 6.0 * z


def stations(spec: BlockSpec, rng):
    """Image ids, strips, projection centres and attitudes (map frame), in flight order."""
    ids, strips, X0, R = [], [], [], []
    for j, n_models in enumerate(spec.models_per_strip):   # the strips: few
        order = range(n_models + 1)
        backwards = spec.alternate_direction and j % 2 == 1
        for i in (reversed(order) if backwards else order):
            ids.append(f"{j + 1}.{(n_models - i if backwards else i) + 1:02d}")
            strips.append(f"strip{j + 1}")
            X0.append([i * spec.base_m, j * spec.strip_spacing_m, spec.ground_height_m + spec.flying_height_m])
            kappa = np.pi if backwards else 0.0
            turn = np.radians(rng.normal(0, [spec.tilt_sigma_deg, spec.tilt_sigma_deg, spec.kappa_sigma_deg]))
            R.append(rotation_from_vector(turn) @ rotation_from_vector(np.array([0.0, 0.0, kappa])))
    X0 = np.array(X0) + rng.normal(0, [spec.position_sigma_m, spec.position_sigma_m, spec.position_sigma_m / 3],
                                   (len(ids), 3))
    return ids, strips, X0, np.array(R)


def ground_points(spec: BlockSpec, rng):
    """Pass points on the nadir lines (x = i·base) at the strips' axes and halfway
    between them (jittered), then the control candidates spread over the block: the
    horizontal ones at the four corners of the photographed area first (the ends of the
    first and the last strip)."""
    longest = max(spec.models_per_strip)
    xs = np.arange(longest + 1) * spec.base_m
    ys = np.arange(-1, 2 * len(spec.models_per_strip)) * spec.strip_spacing_m / 2
    gx, gy = np.meshgrid(xs, ys)
    jitter = rng.normal(0, 0.03 * spec.base_m, (gx.size, 2))
    pass_en = np.column_stack([gx.ravel(), gy.ravel()]) + jitter
    L, W = longest * spec.base_m, (len(spec.models_per_strip) - 1) * spec.strip_spacing_m
    first, last = spec.models_per_strip[0] * spec.base_m, spec.models_per_strip[-1] * spec.base_m
    inset = 0.1 * spec.base_m
    corners = np.array([[inset, -inset], [first - inset, -inset], [inset, W + inset], [last - inset, W + inset]])
    lo, hi = np.array([inset, -0.3 * spec.strip_spacing_m]), np.array([L - inset, W + 0.3 * spec.strip_spacing_m])
    h_en = np.vstack([corners, rng.uniform(lo, hi, (max(spec.horizontal - 4, 0), 2))])[:spec.horizontal]
    v_en = rng.uniform(lo, hi, (spec.vertical, 2))
    en = np.vstack([pass_en, h_en, v_en])
    ids = np.array([f"p{k + 1}" for k in range(len(pass_en))] + [f"h{k + 1}" for k in range(len(h_en))]
                   + [f"v{k + 1}" for k in range(len(v_en))], object)
    xyz = np.column_stack([en, _terrain(spec, rng, en[:, 0], en[:, 1])])
    return ids, xyz, list(ids[len(pass_en):len(pass_en) + len(h_en)]), list(ids[len(pass_en) + len(h_en):])


PIXEL_MM = 0.005   # the comparator's least count, the unit of the observations handed to the bundle


def cameras(spec: BlockSpec) -> tuple[Camera, Camera]:
    """The calibrated camera (c only) and the true one (with the systematic errors)."""
    n = int(round(spec.format_mm / PIXEL_MM))
    nominal = Camera(c=spec.c_mm, width_px=n, height_px=n, pixel_pitch_mm=(PIXEL_MM, PIXEL_MM), id="aerial")
    from dataclasses import replace
    return nominal, replace(nominal, **spec.systematic)


def local_level(C: np.ndarray, radius_m: float) -> np.ndarray:
    """The rotations (n, 3, 3) taking the tangent frame's up to the local up at C (the
    smallest rotation): a vertical photograph at C looks along -(R @ ez)."""
    up = C + [0.0, 0.0, radius_m]
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    axis = np.cross([0.0, 0.0, 1.0], up)
    s = np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.arcsin(np.clip(s, 0, 1))
    return rotation_from_vector(np.where(s > 0, axis / np.where(s > 0, s, 1) * angle, 0.0))


def physical_positions(spec: BlockSpec, X0_map, R_map, xyz_map):
    """Projection centres, attitudes (R_cam_world) and points in the physical frame:
    on the sphere when ``earth_curvature``, the map frame itself otherwise."""
    if not spec.earth_curvature:
        return X0_map, R_map, xyz_map
    centre = X0_map[:, :2].mean(axis=0)
    C = refinement.curved_earth_coordinates(X0_map, centre)
    P = refinement.curved_earth_coordinates(xyz_map, centre)
    return C, R_map @ np.swapaxes(local_level(C, refinement.EARTH_RADIUS_M), 1, 2), P


def build_twin(spec: BlockSpec) -> BlockTwin:
    """The block's geometry and its noiseless photographs (module doc)."""
    rng = np.random.default_rng(spec.seed)
    ids, strips, X0, R = stations(spec, rng)
    pids, xyz, h_ids, v_ids = ground_points(spec, rng)
    C, Rp, P = physical_positions(spec, X0, R, xyz)
    u = np.einsum("iab,ipb->ipa", Rp, P[None] - C[:, None])
    x = -spec.c_mm * u[..., :2] / u[..., 2:]
    half = 0.95 * spec.format_mm / 2
    seen = (u[..., 2] < 0) & np.all(np.abs(x) < half, axis=2)
    seen[:, seen.sum(axis=0) < 2] = False           # a point needs two rays
    keep = seen.any(axis=0)
    pids, xyz, P, seen, x = pids[keep], xyz[keep], P[keep], seen[:, keep], x[:, keep]
    lost = [p for p in h_ids[:4] if p not in set(pids)]
    if lost:
        raise AdjustmentError(f"the corner control point {lost[0]} is seen in fewer than two photographs")
    h_ids, v_ids = [p for p in h_ids if p in set(pids)], [p for p in v_ids if p in set(pids)]
    img, pt = np.nonzero(seen)
    xy = x[img, pt]
    if spec.refraction:
        K = refinement.standard_atmosphere_refraction_constant(X0[img, 2], spec.ground_height_m)
        xy = np.column_stack(refinement.refracted_image_points(xy[:, 0], xy[:, 1], spec.c_mm, K))
    nominal, true = cameras(spec)
    mx, my = true.measured_from_ideal(xy[:, 0], xy[:, 1])
    return BlockTwin(spec, nominal, true, ids, strips, X0, R, pids, xyz, h_ids, v_ids, img, pt,
                     np.column_stack([mx, my]))


def observe(twin: BlockTwin, rng: np.random.Generator) -> np.ndarray:
    """One set of measured image coordinates (mm): the exact ones plus image noise."""
    return twin.exact_mm + rng.normal(0.0, twin.spec.sigma_um / 1000.0, twin.exact_mm.shape)


def observe_exterior(twin: BlockTwin, rng: np.random.Generator):
    """Observed projection centres (GNSS) and attitudes (INS) in the map frame, each
    with its errors drawn, or None where the block has none."""
    spec, n = twin.spec, len(twin.image_ids)
    positions = twin.X0_map + rng.normal(0, spec.gnss_sigma_m, (n, 3)) if spec.gnss_sigma_m > 0 else None
    attitudes = None
    if spec.attitude_sigma_deg > 0:
        turn = rotation_from_vector(rng.normal(0, np.radians(spec.attitude_sigma_deg), (n, 3)))
        attitudes = turn @ twin.R_map
    return positions, attitudes


def refined(twin: BlockTwin, measured_mm: np.ndarray, earth_curvature: bool, refraction: bool) -> np.ndarray:
    """Measured coordinates with the calibrated lens, refraction (Bertram's K, the
    textbook model) and earth curvature removed and put back through the calibrated lens:
    what the bundle and the model formation observe (``image_refinement``)."""
    cam, spec = twin.camera, twin.spec
    xi, yi = cam.ideal_from_measured(measured_mm[:, 0], measured_mm[:, 1])
    for j in range(len(twin.image_ids)) if earth_curvature or refraction else ():   # photographs: one flying height each
        sel = twin.pairs_image == j
        xi[sel], yi[sel] = refinement.refine_image_points(xi[sel], yi[sel], spec.c_mm, twin.X0_map[j, 2],
                                                          spec.ground_height_m, refraction=refraction,
                                                          earth_curvature=earth_curvature)
    mx, my = cam.measured_from_ideal(xi, yi)
    return np.column_stack([mx, my])
