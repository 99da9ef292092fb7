"""Object and obstruction meshes for network design (trimesh).

Built-in primitives: ``box``, ``cylinder``, ``plate``, ``frame`` (a steel frame
resembling the Port Kembla coal loader of Marshall 1989 ch. 10: about 50 x 10 x 40 m of
columns and beams), ``terrain`` (a smooth seeded heightfield, the ground of an aerial
block), or any OBJ/PLY/STL file. Obstructions (``wall``, ``pole``) are
meshes that block sight lines but carry no targets.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from ..errors import InputError


def box(extents, centre=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=np.asarray(extents, float))
    m.apply_translation(np.asarray(centre, float))
    return m


def cylinder(radius: float, height: float, centre=(0.0, 0.0, 0.0), sections: int = 48) -> trimesh.Trimesh:
    """A vertical (Z) cylinder."""
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    m.apply_translation(np.asarray(centre, float))
    return m


def plate(width: float, height: float, thickness: float = 0.01, centre=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    """A thin plate in the XZ plane (its face looks along -Y), like a calibration board."""
    return box((width, thickness, height), centre)


def frame(length: float = 50.0, depth: float = 10.0, height: float = 40.0, bays: int = 4,
          levels: int = 4, section: float = 0.8, centre=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    """Columns and beams of a frame structure, ``bays`` along X, ``levels`` storeys;
    origin at the centre of its footprint, Z up (Marshall 1989 ch. 10, the coal loader)."""
    parts = []
    xs = np.linspace(-length / 2, length / 2, bays + 1)
    ys = (-depth / 2, depth / 2)
    zs = np.linspace(0.0, height, levels + 1)
    for x in xs:
        for y in ys:
            parts.append(box((section, section, height), (x, y, height / 2)))
    for z in zs[1:]:
        for y in ys:
            parts.append(box((length + section, section, section), (0.0, y, z - section / 2)))
        for x in xs:
            parts.append(box((section, depth, section), (x, 0.0, z - section / 2)))
    m = trimesh.util.concatenate(parts)
    m.apply_translation(np.asarray(centre, float))
    return m


TERRAIN_WAVES = 4  # sinusoids summed into a terrain surface


def terrain_heights(x: np.ndarray, y: np.ndarray, relief: float, wavelength: float,
                    rng: np.random.Generator) -> np.ndarray:
    """Heights of a smooth seeded surface at the points (x, y), scaled so that their
    peak-to-peak range is ``relief`` and centred on zero (midway between lowest and
    highest point).

    h(x, y) = Σ_i a_i cos(k_i (x cos θ_i + y sin θ_i) + φ_i), i = 1 … TERRAIN_WAVES,
    with directions θ_i and phases φ_i uniform, amplitudes a_i in [0.5, 1] and
    wavenumbers k_i = 2π / (wavelength · s_i), s_i in [0.75, 1.25], all drawn from ``rng``.
    """
    theta = rng.uniform(0.0, 2 * np.pi, TERRAIN_WAVES)
    phase = rng.uniform(0.0, 2 * np.pi, TERRAIN_WAVES)
    amplitude = rng.uniform(0.5, 1.0, TERRAIN_WAVES)
    k = 2 * np.pi / (wavelength * rng.uniform(0.75, 1.25, TERRAIN_WAVES))
    along = np.multiply.outer(x, np.cos(theta)) + np.multiply.outer(y, np.sin(theta))
    h = (amplitude * np.cos(k * along + phase)).sum(axis=-1)
    spread = float(np.ptp(h))
    if spread == 0.0 or relief == 0.0:
        return np.zeros_like(h)
    return (h - 0.5 * (h.max() + h.min())) * (relief / spread)


def terrain(size, relief: float, wavelength: float, resolution: int = 64, centre=(0.0, 0.0, 0.0),
            seed: int = 1) -> trimesh.Trimesh:
    """A heightfield over ``size`` = [length along X, width along Y] about ``centre``,
    Z up: ``resolution`` cells along the longer side (square-ish cells, at least one
    along the other), each split into two triangles wound counter-clockwise seen from
    above, so every face normal points up. The heights (:func:`terrain_heights`) have
    peak-to-peak ``relief``, midway at ``centre``'s Z, drawn from
    ``np.random.default_rng(seed)``. An open surface: it has no underside."""
    L, W = (float(v) for v in size)
    n_long = int(resolution)
    nx = n_long if L >= W else max(1, int(round(n_long * L / W)))
    ny = n_long if W > L else max(1, int(round(n_long * W / L)))
    x, y = np.meshgrid(np.linspace(-L / 2, L / 2, nx + 1), np.linspace(-W / 2, W / 2, ny + 1))
    z = terrain_heights(x, y, float(relief), float(wavelength), np.random.default_rng(seed))
    vertices = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1) + np.asarray(centre, float)
    v00 = (np.arange(ny)[:, None] * (nx + 1) + np.arange(nx)[None, :]).ravel()  # lower-left corner of each cell
    v10, v01, v11 = v00 + 1, v00 + nx + 1, v00 + nx + 2
    faces = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    return trimesh.Trimesh(vertices, faces, process=False)


def from_file(path: Path, where: str) -> trimesh.Trimesh:
    """A mesh file read by trimesh; only a regular file is opened (a FIFO would block)."""
    if Path(path).exists() and not Path(path).is_file():
        raise InputError(f"{where}: {path}: not a regular file")
    try:
        m = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many kinds for a bad file
        raise InputError(f"{where}: cannot read mesh {path}: {exc}") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise InputError(f"{where}: {path} holds no triangles")
    return m


def build(spec: dict, where: str, base: Path, seed: int = 1) -> trimesh.Trimesh:
    """A mesh from a design-file table: ``shape`` = box | cylinder | plate | frame |
    terrain | wall | pole | file, with the shape's parameters; ``seed`` draws a
    terrain's surface (the design's seed)."""
    shape = spec.get("shape")
    centre = spec.get("centre", [0.0, 0.0, 0.0])
    try:
        if shape == "box":
            return box(spec["extents"], centre)
        if shape == "cylinder":
            return cylinder(spec["radius"], spec["height"], centre)
        if shape == "plate":
            return plate(spec["width"], spec["height"], spec.get("thickness", 0.01), centre)
        if shape == "frame":
            keys = ("length", "depth", "height", "bays", "levels", "section")
            return frame(**{k: spec[k] for k in keys if k in spec}, centre=centre)
        if shape == "terrain":
            return terrain(spec["size"], spec["relief"], spec["wavelength"], spec.get("resolution", 64), centre,
                           seed)
        if shape == "wall":  # a vertical wall: start, end (XY), height, thickness
            a, b = np.asarray(spec["start"], float), np.asarray(spec["end"], float)
            h, t = float(spec["height"]), float(spec.get("thickness", 0.2))
            d = b[:2] - a[:2]
            m = box((np.linalg.norm(d), t, h))
            ang = np.arctan2(d[1], d[0])
            m.apply_transform(trimesh.transformations.rotation_matrix(ang, (0, 0, 1)))
            base_z = a[2] if len(a) > 2 else 0.0
            m.apply_translation([(a[0] + b[0]) / 2, (a[1] + b[1]) / 2, base_z + h / 2])
            return m
        if shape == "pole":  # a vertical pole standing at ``at`` (XYZ of its foot)
            at = np.asarray(spec["at"], float)
            return cylinder(spec.get("radius", 0.1), spec["height"], at + [0, 0, spec["height"] / 2], 16)
        if shape == "file":
            return from_file((base / spec["path"]).resolve(), where)
    except KeyError as exc:
        raise InputError(f"{where}: shape '{shape}' needs field {exc}") from None
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: bad parameters for shape '{shape}': {exc}") from None
    raise InputError(f"{where}: field 'shape': unknown shape {shape!r} "
                     f"(box, cylinder, plate, frame, terrain, wall, pole, file)")
