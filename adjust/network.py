"""The one network type of kembla: cameras, images, object points, observations.

A :class:`Network` holds what is observed and how each quantity is treated; a
:class:`State` holds the current values of everything that can be estimated. The
solver (``adjust.bundle``) reads both and never changes the network.

Interior orientation is organised in *IO blocks*: one block per camera when all its
images share the interior orientation, or one block per image of that camera when it is
free per image (``per_image``). Every block carries the parameters of its camera's model
(``adjust.camera_models``; ``adjust.camera.IO_NAMES`` for fraser), padded with fixed
zeros to the widest model of the network (``Network.io_width``); each parameter of each
camera is ``FIXED``, ``FREE`` or ``WEIGHTED`` (a prior value with a sigma, the second
method of Ali & Brandenberger).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .camera import IO_NAMES, Camera

FIXED, FREE, WEIGHTED = 0, 1, 2
STATUS_NAMES = {"fixed": FIXED, "free": FREE, "weighted": WEIGHTED}


@dataclass
class CameraSetup:
    """How the interior orientation of one camera is treated.

    ``status``: ints (FIXED / FREE / WEIGHTED), one per parameter of the camera's model
    in its order (``IO_NAMES`` for fraser); ``sigma``: prior standard deviations for
    WEIGHTED parameters (the model's units); the prior values are the camera's own
    parameter values. Both default to every parameter fixed.

    Image-variant interior orientation: ``per_image`` gives every image its own IO
    block; ``image_groups`` (image id -> group name) one block per group instead (a
    focus or zoom setting), and ``group_ties`` (parameter name -> sigma) ties each
    group's parameter to the previous group's by a weighted observation of their
    difference, zero with that sigma (a tiny sigma shares the parameter, a larger one
    lets it drift).
    """

    camera: Camera
    status: np.ndarray | None = None
    sigma: np.ndarray | None = None
    per_image: bool = False
    image_groups: dict | None = None
    group_ties: dict = field(default_factory=dict)

    def __post_init__(self):
        n = len(self.camera.parameter_names)
        self.status = np.full(n, FIXED) if self.status is None else np.asarray(self.status, dtype=int)
        self.sigma = np.full(n, np.inf) if self.sigma is None else np.asarray(self.sigma, dtype=float)
        if self.status.shape != (n,) or self.sigma.shape != (n,):
            raise ValueError(f"camera {self.camera.id}: the {self.camera.model} model has {n} parameters, "
                             f"status and sigma have {self.status.size} and {self.sigma.size}")

    @classmethod
    def self_calibrating(cls, camera: Camera, free=("c", "xp", "yp", "K1", "K2", "K3", "P1", "P2"),
                         per_image: bool = False) -> "CameraSetup":
        names = camera.parameter_names
        status = np.array([FREE if n in free else FIXED for n in names])
        return cls(camera, status, np.full(len(names), np.inf), per_image)


@dataclass
class Network:
    """Everything observed, and the treatment of every quantity.

    Image observations are pixel coordinates (``obs_uv``, (m, 2)) with a 2x2 covariance
    in px² each (``obs_cov_px``); ``obs_image`` and ``obs_point`` index ``image_ids`` and
    ``point_ids``.

    Control points are weighted observations of object coordinates (``control_point``,
    ``control_xyz``, ``control_cov``, (k, 3, 3)); coordinates held fixed (fixed control,
    or minimal constraints) are flagged in ``fixed_coordinates`` (n_points, 3) and keep
    the value of the state they start from.

    Exterior orientation observations: ``position_obs`` (image index, X0, 3x3 covariance)
    and ``attitude_obs`` (image index, observed R_cam_world, sigma in rad about the three
    camera axes). Distances: ``distance_points`` (d, 2), ``distance_value``,
    ``distance_sigma``, in object units. ``residual_space``: "image" (rigorous) or
    "corrected" (DBAT/Australis form), see ``adjust.collinearity``.

    A smooth orbit (``adjust.orbit_model``): the images ``orbit_image`` exposed at
    ``orbit_time`` (s) on arcs ``orbit_arc`` (default one arc) have their projection
    centres on a polynomial of degree ``orbit_degree`` in time, to ``orbit_sigma_m``.
    """

    cameras: list[CameraSetup]
    image_ids: list[str]
    image_camera: np.ndarray
    point_ids: list[str]
    obs_image: np.ndarray
    obs_point: np.ndarray
    obs_uv: np.ndarray
    obs_cov_px: np.ndarray
    control_point: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    control_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    control_cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    fixed_coordinates: np.ndarray | None = None
    position_image: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    position_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    position_cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    attitude_image: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    attitude_R: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    attitude_sigma: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    distance_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))
    distance_value: np.ndarray = field(default_factory=lambda: np.zeros(0))
    distance_sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residual_space: str = "image"
    orbit_image: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    orbit_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    orbit_arc: np.ndarray | None = None
    orbit_degree: int = 2
    orbit_sigma_m: float = 1.0

    def __post_init__(self):
        self.image_camera = np.asarray(self.image_camera, dtype=int)
        self.obs_image = np.asarray(self.obs_image, dtype=int)
        self.obs_point = np.asarray(self.obs_point, dtype=int)
        self.obs_uv = np.asarray(self.obs_uv, dtype=float).reshape(-1, 2)
        cov = np.asarray(self.obs_cov_px, dtype=float)
        if cov.ndim == 1:  # one sigma per observation
            cov = cov[:, None, None] ** 2 * np.eye(2)
        self.obs_cov_px = cov
        if self.fixed_coordinates is None:
            self.fixed_coordinates = np.zeros((len(self.point_ids), 3), bool)
        self.distance_points = np.asarray(self.distance_points, dtype=int).reshape(-1, 2)
        self.orbit_image = np.asarray(self.orbit_image, dtype=int)
        self.orbit_time = np.asarray(self.orbit_time, dtype=float)
        if self.orbit_arc is None or len(self.orbit_arc) == 0 or len(self.orbit_image) == 0:   # one arc
            self.orbit_arc = np.zeros(len(self.orbit_image), int)
        self.orbit_arc = np.asarray(self.orbit_arc)
        from .orbit_model import check_orbit
        check_orbit(self.orbit_image, self.orbit_time, self.orbit_arc, self.orbit_degree, self.orbit_sigma_m,
                    len(self.image_ids))
        self._blocks()

    # -- IO blocks ---------------------------------------------------------------------
    def _blocks(self):
        block_camera, image_block, self.block_group = [], np.zeros(len(self.image_ids), int), []
        for ci, setup in enumerate(self.cameras):
            images = np.flatnonzero(self.image_camera == ci)
            if setup.per_image:
                for j in images:
                    image_block[j] = len(block_camera)
                    block_camera.append(ci)
                    self.block_group.append(None)
            elif setup.image_groups is not None:
                names = [setup.image_groups.get(self.image_ids[j]) for j in images]
                missing = [self.image_ids[j] for j, n in zip(images, names) if n is None]
                if missing:
                    raise ValueError(f"camera {setup.camera.id}: image {missing[0]} is in none of its image groups")
                for group in dict.fromkeys(names):  # the groups in the order of their first image
                    image_block[[j for j, n in zip(images, names) if n == group]] = len(block_camera)
                    block_camera.append(ci)
                    self.block_group.append(group)
            else:
                image_block[images] = len(block_camera)
                block_camera.append(ci)
                self.block_group.append(None)
        self.block_camera = np.asarray(block_camera, dtype=int)
        self.image_block = image_block

    @property
    def n_images(self) -> int:
        return len(self.image_ids)

    @property
    def n_points(self) -> int:
        return len(self.point_ids)

    @property
    def n_blocks(self) -> int:
        return len(self.block_camera)

    @property
    def io_width(self) -> int:
        """Interior parameters held per IO block: the most of any camera's model."""
        return max([len(s.camera.parameter_names) for s in self.cameras] + [len(IO_NAMES)])

    def _per_block(self, rows, fill) -> np.ndarray:
        out = np.full((self.n_blocks, self.io_width), fill)
        for b, c in enumerate(self.block_camera):
            out[b, :len(rows[c])] = rows[c]
        return out

    def block_status(self) -> np.ndarray:
        """(n_blocks, io_width) status of every interior parameter of every IO block
        (the padding beyond a model's parameters FIXED)."""
        return self._per_block([s.status for s in self.cameras], FIXED).astype(int)

    def block_prior(self) -> tuple[np.ndarray, np.ndarray]:
        """(n_blocks, io_width) prior values and sigmas of the interior parameters."""
        vals = self._per_block([s.camera.io_vector() for s in self.cameras], 0.0).astype(float)
        sig = self._per_block([s.sigma for s in self.cameras], np.inf).astype(float)
        return vals, sig

    def block_parameter_names(self, b: int) -> tuple[str, ...]:
        """The names of IO block b's parameters (its camera's model)."""
        return self.cameras[self.block_camera[b]].camera.parameter_names

    def block_constants(self) -> np.ndarray:
        """(n_blocks, 7) constants of the camera-model kernels of every IO block
        (``camera_models.model_constants``)."""
        from .camera_models import model_constants
        rows = [model_constants(s.camera) for s in self.cameras]
        from .camera_models import CONSTANT_NAMES
        return np.array([rows[c] for c in self.block_camera], dtype=float).reshape(-1, len(CONSTANT_NAMES))

    def group_ties(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The weighted ties between the image groups of each camera: (first block,
        second block, parameter index, sigma) of every tie, consecutive groups in order."""
        rows = []
        for ci, setup in enumerate(self.cameras):
            blocks = np.flatnonzero(self.block_camera == ci)
            names = setup.camera.parameter_names
            for b1, b2 in zip(blocks[:-1], blocks[1:]):
                rows += [(b1, b2, names.index(n), s) for n, s in setup.group_ties.items()]
        if not rows:
            return np.zeros(0, int), np.zeros(0, int), np.zeros(0, int), np.zeros(0)
        b1, b2, k, s = (np.array(c) for c in zip(*rows))
        return b1.astype(int), b2.astype(int), k.astype(int), s.astype(float)

    def models(self) -> set[str]:
        return {s.camera.model for s in self.cameras}

    def block_label(self, b: int) -> str:
        cam = self.cameras[self.block_camera[b]]
        if self.block_group[b] is not None:
            return f"{cam.camera.id}@{self.block_group[b]}"
        if cam.per_image:
            j = int(np.flatnonzero(self.image_block == b)[0])
            return f"{cam.camera.id}@{self.image_ids[j]}"
        return cam.camera.id

    def pixel_pitch(self) -> np.ndarray:
        """(n_images, 2) pixel pitch (px, py) in mm of the camera of every image."""
        pitch = np.array([s.camera.pixel_pitch_mm for s in self.cameras], dtype=float).reshape(-1, 2)
        return pitch[self.image_camera]

    def format_centre_px(self) -> np.ndarray:
        """(n_images, 2) pixel coordinates of the format centre of every image."""
        wh = np.array([(s.camera.width_px, s.camera.height_px) for s in self.cameras], dtype=float)
        return 0.5 * wh.reshape(-1, 2)[self.image_camera]

    def observations_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """Image observations in image coordinates (mm, y up) and their 2x2 covariance."""
        pitch = self.pixel_pitch()[self.obs_image]
        centre = self.format_centre_px()[self.obs_image]
        x = (self.obs_uv[:, 0] - centre[:, 0]) * pitch[:, 0]
        y = (centre[:, 1] - self.obs_uv[:, 1]) * pitch[:, 1]
        T = np.zeros((len(x), 2, 2))
        T[:, 0, 0] = pitch[:, 0]
        T[:, 1, 1] = -pitch[:, 1]
        cov = T @ self.obs_cov_px @ T
        return np.stack([x, y], axis=1), cov

    def orbit_windows(self) -> tuple[np.ndarray, np.ndarray]:
        """The orbit model's windows: (k, d + 2) images and coefficients (``adjust.orbit_model``)."""
        from .orbit_model import orbit_windows
        return orbit_windows(self.orbit_image, self.orbit_time, self.orbit_arc, self.orbit_degree)

    def coupled_points(self) -> np.ndarray:
        """Indices of points whose coordinates are correlated with other points'
        through a distance observation; the solver keeps them in the reduced system
        (Marshall 1989 §4.3.2, eq. 4.18)."""
        return np.unique(self.distance_points.ravel())

    def rays_per_point(self) -> np.ndarray:
        return np.bincount(self.obs_point, minlength=self.n_points)


@dataclass
class State:
    """Current values of every estimable quantity.

    ``io``: (n_blocks, 10) interior parameters; ``R``: (n_images, 3, 3) R_cam_world;
    ``X0``: (n_images, 3) projection centres; ``xyz``: (n_points, 3) object points.
    """

    io: np.ndarray
    R: np.ndarray
    X0: np.ndarray
    xyz: np.ndarray

    def copy(self) -> "State":
        return State(self.io.copy(), self.R.copy(), self.X0.copy(), self.xyz.copy())

    @classmethod
    def from_network(cls, net: Network, R, X0, xyz) -> "State":
        io, _ = net.block_prior()
        return cls(io.copy(), np.asarray(R, float).copy(), np.asarray(X0, float).copy(),
                   np.asarray(xyz, float).copy())
