"""From a network's image observations to the point sets of the non-bundle methods, and
back to start values for the bundle.

``stereo_pairs``: the consecutive photographs of every strip, in flight order, with the
ideal image coordinates (the a priori camera's model applied) of the points both see.
``strip_start``: start values for the bundle from strips formed of those models and
adjusted by polynomials to the control, then every photograph resected from the
points, the USC&GS Block Analytic Aerotriangulation's way of starting its bundle (Faig
1976 §7.2: triplets and polynomial strips give the approximations).
"""

from __future__ import annotations

import numpy as np

from ..errors import AdjustmentError
from ..network import Network, State
from .relative_orientation import StereoPairs, form_models
from .transformation_block import Control


def ideal_coordinates(net: Network) -> tuple[np.ndarray, np.ndarray]:
    """Ideal image coordinates (mm) of every observation through the a priori camera of
    its image, and each observation's sigma (mm: the RMS of its two pixel sigmas)."""
    xy = np.zeros((len(net.obs_image), 2))
    sigma = np.zeros(len(net.obs_image))
    for ci, setup in enumerate(net.cameras):   # the cameras: few
        cam = setup.camera
        sel = net.image_camera[net.obs_image] == ci
        x, y = cam.pixel_to_image(net.obs_uv[sel, 0], net.obs_uv[sel, 1])
        xy[sel] = np.column_stack(cam.ideal_from_measured(x, y))
        var = np.einsum("kaa->ka", net.obs_cov_px[sel]) * np.square(cam.pixel_pitch_mm)
        sigma[sel] = np.sqrt(var.mean(axis=1))
    return xy, sigma


def stereo_pairs(net: Network, strips: dict) -> StereoPairs:
    """``strips``: strip id -> image indices in flight order. One model per consecutive
    pair; its points: those observed in both photographs."""
    xy, sigma = ideal_coordinates(net)
    of_image = [np.flatnonzero(net.obs_image == j) for j in range(net.n_images)]
    model, pid, left, right, sig, cl, cr, images, strip_of = [], [], [], [], [], [], [], [], []
    for sid, order in strips.items():   # strips and their photographs: few
        for a, b in zip(order[:-1], order[1:]):
            common, ia, ib = np.intersect1d(net.obs_point[of_image[a]], net.obs_point[of_image[b]],
                                            return_indices=True)
            ka, kb = of_image[a][ia], of_image[b][ib]
            model.append(np.full(len(common), len(images)))
            pid.append(np.array([net.point_ids[p] for p in common], object))
            left.append(xy[ka])
            right.append(xy[kb])
            sig.append(np.sqrt((sigma[ka] ** 2 + sigma[kb] ** 2) / 2))
            cl.append(net.cameras[net.image_camera[a]].camera.c)
            cr.append(net.cameras[net.image_camera[b]].camera.c)
            images.append((net.image_ids[a], net.image_ids[b]))
            strip_of.append(sid)
    if not images:
        raise AdjustmentError("no strip has two photographs: no stereo model can be formed")
    return StereoPairs(np.concatenate(model), np.concatenate(pid), np.vstack(left), np.vstack(right),
                       np.concatenate(sig), np.array(cl), np.array(cr), images, strip_of)


def network_models(net: Network, strips: dict):
    """The stereo models of every strip (``relative_orientation.form_models``)."""
    return form_models(stereo_pairs(net, strips))


def strips_from_labels(image_ids) -> dict | None:
    """Strip id -> image indices in flight order, from labels "<strip>.<number>" (as a
    design's ``[aerial]`` block names its stations); None when the labels are not of
    that form or no strip has two photographs."""
    out: dict = {}
    for j, label in enumerate(image_ids):
        strip, _, number = str(label).rpartition(".")
        if not strip or not number.isdigit():
            return None
        out.setdefault(strip, []).append((int(number), j))
    strips = {s: [j for _, j in sorted(v)] for s, v in out.items()}
    return strips if any(len(v) > 1 for v in strips.values()) else None


def known_control(net: Network, known_xyz: np.ndarray, known: np.ndarray) -> Control:
    """The points of known position as control for a start: the network's weighted
    control with its sigmas (unobserved components stay unobserved), the other known
    points with a millionth of the network's extent."""
    sigma = np.full((net.n_points, 3), 1e-6 * max(float(np.ptp(known_xyz[known])), 1.0))
    if len(net.control_point):
        sigma[net.control_point] = np.sqrt(np.einsum("kaa->ka", net.control_cov))
    xyz = np.where(np.isfinite(known_xyz), known_xyz, 0.0)
    xyz[net.control_point] = net.control_xyz
    use = known.copy()
    use[net.control_point] = True
    return Control(np.asarray(net.point_ids, object)[use], xyz[use], sigma[use])


def strip_start(net: Network, strips: dict, control: Control, form: str = "uscgs") -> State:
    """Start values for the bundle: every point's ground coordinates from the models
    connected into strips and adjusted by polynomials to the control, every photograph
    resected from them (``initial_values``)."""
    from ..initial_values import approximate_orientations
    from .polynomial_strips import strip_adjustment
    sol = strip_adjustment(network_models(net, strips), control, form)
    where = {str(p): k for k, p in enumerate(sol.point_ids)}
    known = np.array([str(p) in where for p in net.point_ids])
    xyz = np.zeros((net.n_points, 3))
    xyz[known] = sol.xyz[[where[str(p)] for p in np.asarray(net.point_ids, object)[known]]]
    return approximate_orientations(net, xyz, known, strips_fallback=False)
