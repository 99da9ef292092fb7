"""The datum: what fixes position, orientation and scale of the network (Marshall 1989 ch. 8).

Image observations are invariant under a similarity transformation of object space
(three translations, three rotations, one scale), so on their own they leave a datum
defect of seven. The defect is removed by

* inner constraints over all object points or a chosen subset ("free network",
  partial minimum trace, Marshall §8.2): implemented as a solution in a computational
  base followed by an S-transformation ``S = I - G (CᵀG)⁻¹ Cᵀ`` of solution and
  cofactors, where the columns of G span the similarity motions (the null space of the
  design matrix) and C is G restricted to the chosen points;
* minimal constraints: seven coordinates held fixed (zero-variance computational base);
* a held image ("image", the datum of DBAT's reference runs, which clear the estimation
  flags ``cEO`` of camera 1 and of the largest coordinate of another camera's
  projection centre relative to it): the six exterior unknowns of one image and one
  coordinate of a second image's projection centre (for scale) keep their approximate
  values; they leave the normals, as held point coordinates do. It is the free
  network's computational base (``computational_base``) with the images chosen, and
  neither moved afterwards nor S-transformed: the shape is the free network's, the
  frame and the cofactors those of the held image;
* control: fixed (possibly over-constrained) or weighted control points, exterior
  orientation observations or distances.

``similarity_basis`` returns G for the parametrisation of ``adjust.unknowns``:
translation t, rotation ω (about the centroid c of the chosen points), scale s act as

    X  -> X + t + ω × (X - c) + s (X - c)
    X0 -> X0 + t + ω × (X0 - c) + s (X0 - c)
    δθ -> -R ω          (R_cam_world ← R exp(-[ω]×))

and leave interior parameters unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .network import Network, State
from .rotation import skew
from .unknowns import UnknownIndex

MOTION_NAMES = ("translation X", "translation Y", "translation Z",
                "rotation about X", "rotation about Y", "rotation about Z", "scale")


DATUM_KINDS = ("free", "control", "image")


@dataclass
class DatumSpec:
    """``kind``: "free" (inner constraints), "control" (defined by control, fixed
    coordinates and other observations) or "image" (a held image, module docstring), as
    the project file's ``[datum] type`` says ("minimal" is "control" with held
    coordinates). ``inner_points``: indices of the points the inner constraints run
    over (None: all points). With "image": ``image`` the index of the held image
    (None: the image with the most observations), ``scale_image`` the image one of whose
    projection-centre coordinates is held (None: the farthest from the held image;
    none when distances define scale), ``scale_axis`` that coordinate, 0, 1 or 2 for
    X, Y, Z (None: the largest component of the baseline between the two)."""

    kind: str = "free"
    inner_points: np.ndarray | None = None
    image: int | None = None
    scale_image: int | None = None
    scale_axis: int | None = None

    def __post_init__(self):
        if self.kind not in DATUM_KINDS:
            raise ValueError(f"datum kind must be one of {', '.join(DATUM_KINDS)}, got {self.kind!r}")
        if self.kind != "image" and (self.image, self.scale_image, self.scale_axis) != (None, None, None):
            raise ValueError("a held image (image, scale_image, scale_axis) needs datum kind 'image'")
        if self.scale_axis not in (None, 0, 1, 2):
            raise ValueError(f"scale_axis must be 0, 1 or 2 (X, Y, Z), got {self.scale_axis!r}")


def _motion(xyz: np.ndarray, centre: np.ndarray, scale: bool) -> np.ndarray:
    """(n, 3, 7) displacement of points under the seven unit motions."""
    n = len(xyz)
    d = xyz - centre
    G = np.zeros((n, 3, 7))
    G[:, :, 0:3] = np.eye(3)
    G[:, :, 3:6] = -skew(d)  # ω × d = -[d]× ω
    if scale:
        G[:, :, 6] = d
    return G


def similarity_basis(net: Network, st: State, ix: UnknownIndex, centre: np.ndarray,
                     scale: bool = True):
    """G in X1 (n1, 7) and per X2 block (n2, 3, 7)."""
    G1 = np.zeros((ix.n1, 7))
    gX0 = _motion(st.X0, centre, scale)
    gR = np.zeros((net.n_images, 3, 7))
    gR[:, :, 3:6] = -st.R
    g_eo = np.concatenate([gR, gX0], axis=1)  # (n_img, 6, 7)
    sel = ix.eo >= 0
    G1[ix.eo[sel]] = g_eo[sel]
    gP = _motion(st.xyz, centre, scale)
    sel = ix.point_x1 >= 0
    G1[ix.point_x1[sel]] = gP[sel]
    G2 = gP[ix.slot_points] * (~ix.point_fixed[ix.slot_points])[:, :, None]
    return G1, G2


def constraint_responses(net: Network, st: State, ix: UnknownIndex, centre: np.ndarray) -> np.ndarray:
    """How every non-image observation (and held coordinate) responds to the seven
    similarity motions: rows (m, 7). The datum defect is 7 - rank of this matrix."""
    gP = _motion(st.xyz, centre, True)
    rows = [gP[net.fixed_coordinates]]
    rows.append(gP[net.control_point].reshape(-1, 7))
    if len(net.position_image):
        rows.append(_motion(st.X0[net.position_image], centre, True).reshape(-1, 7))
    if len(net.attitude_image):
        g = np.zeros((len(net.attitude_image), 3, 7))
        g[:, :, 3:6] = -st.R[net.attitude_image]
        rows.append(g.reshape(-1, 7))
    held = ix.eo < 0   # exterior unknowns a held-image datum keeps (none otherwise)
    if held.any():
        g = np.zeros((net.n_images, 6, 7))
        g[:, :3, 3:6] = -st.R
        g[:, 3:] = _motion(st.X0, centre, True)
        rows.append(g[held])
    if len(net.distance_value):
        a, b = net.distance_points[:, 0], net.distance_points[:, 1]
        u = st.xyz[a] - st.xyz[b]
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        rows.append(np.einsum("ka,kab->kb", u, gP[a] - gP[b]))
    return np.concatenate([r.reshape(-1, 7) for r in rows], axis=0)


def datum_defect(net: Network, st: State, ix: UnknownIndex) -> tuple[int, list[str]]:
    """Size of the datum defect left by the observations, and the motions not fixed.

    Each column of the response matrix is normalised (the motions have different
    units), then its rank is read from the singular values.
    """
    involved = np.zeros(net.n_points, bool)
    involved[net.control_point] = True
    involved |= net.fixed_coordinates.any(axis=1)
    involved[net.distance_points.ravel()] = True
    # the motions about the held points and held projection centres: their names then say
    # "scale", not "translation X + scale", when scale is what is left
    held_centres = st.X0[(ix.eo[:, 3:] < 0).all(axis=1)]
    anchors = np.concatenate([st.xyz[involved], held_centres])
    centre = anchors.mean(axis=0) if len(anchors) else st.xyz.mean(axis=0)
    A = constraint_responses(net, st, ix, centre)
    if A.shape[0] == 0:
        return 7, list(MOTION_NAMES)
    col = np.linalg.norm(A, axis=0)
    scaled = A / np.where(col > 0, col, 1.0)
    _, s, Vt = np.linalg.svd(scaled, full_matrices=True)
    s = np.concatenate([s, np.zeros(7 - len(s))])[:7]
    rank = int((s > 1e-8 * max(s[0], 1e-300)).sum())
    names = []
    for v in Vt[rank:]:
        big = np.flatnonzero(np.abs(v) > 0.3)
        names.append(" + ".join(MOTION_NAMES[i] for i in big))
    return 7 - rank, names


def computational_base(net: Network, st: State, scale_defined: bool) -> np.ndarray:
    """Exterior parameters held fixed to give a free network a nonsingular system.

    The first image with the most observations keeps its six parameters; when no
    observation defines scale, one coordinate of a second projection centre (the
    largest component of the longest baseline) is held as well.
    """
    rays = np.bincount(net.obs_image, minlength=net.n_images)
    j1 = int(np.argmax(rays))
    fixed = np.zeros((net.n_images, 6), bool)
    fixed[j1] = True
    if not scale_defined:
        base = st.X0 - st.X0[j1]
        j2 = int(np.argmax(np.linalg.norm(base, axis=1)))
        fixed[j2, 3 + int(np.argmax(np.abs(base[j2])))] = True
    return fixed


def held_exterior(net: Network, st: State, datum: "DatumSpec") -> np.ndarray | None:
    """(n_images, 6) bool of the exterior unknowns (δθ, X0) a held-image datum keeps at
    their approximate values in ``st`` (module docstring; DBAT's reference-run datum);
    None for another kind. Scale is held only when no distance defines it or a scale
    image is named."""
    from .errors import AdjustmentError
    if datum.kind != "image":
        return None
    rays = np.bincount(net.obs_image, minlength=net.n_images)
    j1 = int(np.argmax(rays)) if datum.image is None else int(datum.image)
    observed = set(net.position_image.tolist()) | set(net.attitude_image.tolist())
    if j1 in observed:
        raise AdjustmentError(f"datum 'image' holds image {net.image_ids[j1]}, which also has an observed "
                              f"position or attitude: hold another image or use datum 'control'")
    fixed = np.zeros((net.n_images, 6), bool)
    fixed[j1] = True
    if datum.scale_image is None and (len(net.distance_value) or net.n_images < 2):
        return fixed
    base = st.X0 - st.X0[j1]
    j2 = int(np.argmax(np.linalg.norm(base, axis=1))) if datum.scale_image is None else int(datum.scale_image)
    if j2 == j1:
        raise AdjustmentError(f"datum 'image': the scale image is the held image {net.image_ids[j1]}; "
                              f"name another image")
    axis = int(np.argmax(np.abs(base[j2]))) if datum.scale_axis is None else int(datum.scale_axis)
    fixed[j2, 3 + axis] = True
    return fixed


def helmert_fit(source: np.ndarray, target: np.ndarray, scale: bool = True):
    """Similarity (s, R, t) minimising Σ |s R x + t - y|² (Umeyama 1991)."""
    mx, my = source.mean(axis=0), target.mean(axis=0)
    xs, ys = source - mx, target - my
    U, D, Vt = np.linalg.svd(ys.T @ xs)
    d = np.sign(np.linalg.det(U @ Vt))
    Sg = np.diag([1.0, 1.0, d])
    R = U @ Sg @ Vt
    s = float(np.trace(np.diag(D) @ Sg) / (xs**2).sum()) if scale else 1.0
    t = my - s * R @ mx
    return s, R, t


def transform_state(st: State, s: float, R: np.ndarray, t: np.ndarray) -> State:
    """Apply X -> s R X + t to object points and projection centres (images unchanged)."""
    out = st.copy()
    out.xyz = s * st.xyz @ R.T + t
    out.X0 = s * st.X0 @ R.T + t
    out.R = st.R @ R.T
    return out
