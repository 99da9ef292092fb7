"""A network and its options written as a project file of ``kembla adjust``
(docs/project-file.md), with its tables: the counterpart of ``adjust.project_file``.

:func:`write_project` writes ``FOLDER/project.toml`` and ``FOLDER/input/*.csv`` so that
``load_project`` gives back the same network (cameras with their status and priors,
images, observations with their 2x2 covariances, approximate coordinates, control,
held coordinates, distances, exterior orientation observations), datum and options.
Numbers are written in Python's shortest round-trip form, so nothing is rounded.

What the format cannot say is refused with a ValueError naming it: weighted control
together with held coordinates (the file holds coordinates either as fixed control or
as minimal constraints, the latter without weighted control), a control or exterior
covariance that is not one sigma per point or image, position and attitude
observations of different images, and solver damping switched off.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .bundle import SolverOptions
from .datum import DatumSpec
from .network import FREE, WEIGHTED, Network
from .tables import format_csv
from .rotation import opk_from_rotation
from .run import ReliabilityOptions
from .tables import atomic_write_text

INPUT = "input"


def toml_value(v) -> str:
    """A TOML literal of a string, bool, number or list of them."""
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    x = float(v)
    return "inf" if x == np.inf else "-inf" if x == -np.inf else "nan" if x != x else repr(x)


def csv_text(header: list, columns: list) -> str:
    """Comma-separated text with a header, laid out like every other table of kembla
    (``adjust.tables.format_csv``), floats in shortest round-trip form."""
    return format_csv(header, [np.asarray(c) for c in columns], float_format="%r")


@dataclass
class ProjectText:
    """The project file and its tables (file name under ``input/`` -> CSV text)."""

    toml: str
    tables: dict


def _isotropic_sigma(cov: np.ndarray, what: str) -> np.ndarray:
    """One sigma per (3, 3) covariance s² I, or a ValueError naming ``what``."""
    s2 = np.einsum("kii->k", cov) / 3
    if not np.allclose(cov, s2[:, None, None] * np.eye(3), rtol=1e-12, atol=1e-300):
        raise ValueError(f"the project file gives {what} one sigma each; these covariances are not s² I")
    return np.sqrt(s2)


def camera_section(setup) -> list:
    cam = setup.camera
    lines = ["[[camera]]", f"id = {toml_value(cam.id)}"]
    if cam.name:
        lines.append(f"name = {toml_value(cam.name)}")
    lines += [f"width_px = {int(cam.width_px)}", f"height_px = {int(cam.height_px)}",
              f"pixel_pitch_mm = {toml_value([float(p) for p in cam.pixel_pitch_mm])}"]
    names = cam.parameter_names
    values = [f"{n} = {toml_value(float(v))}" for n, v in zip(names, cam.io_vector())]
    if cam.model == "fraser":
        lines += values
    else:
        lines.append(f"model = {toml_value(cam.model)}")
        lines.append("parameters = { " + ", ".join(values) + " }")
        if cam.model == "aicon":
            lines.append(f"r0_mm = {toml_value(float(cam.r0_mm))}")
        if cam.model in ("ebner", "gruen") and cam.ap_spacing_mm:
            lines.append(f"ap_spacing_mm = {toml_value(float(cam.ap_spacing_mm))}")
    lines.append(f"free = {toml_value([n for n, s in zip(names, setup.status) if s == FREE])}")
    weighted = [f"{n} = {toml_value(float(sg))}" for n, s, sg in zip(names, setup.status, setup.sigma)
                if s == WEIGHTED]
    if weighted:
        lines.append("weighted = { " + ", ".join(weighted) + " }")
    if setup.per_image:
        lines.append("per_image = true")
    if setup.image_groups is not None:
        groups = {}
        for image, group in setup.image_groups.items():
            groups.setdefault(group, []).append(image)
        lines.append("image_groups = { " + ", ".join(f"{toml_value(g)} = {toml_value(ids)}"
                                                     for g, ids in groups.items()) + " }")
    if setup.group_ties:
        lines.append("group_ties = { " + ", ".join(f"{n} = {toml_value(float(s))}"
                                                   for n, s in setup.group_ties.items()) + " }")
    return lines + [""]


def observations_table(net: Network) -> str:
    """image, point, x_px, y_px and sigma_px, or the 2x2 covariance as sigma_x_px,
    sigma_y_px, rho_xy where the observations' covariances are not σ² I."""
    ids = [np.array(net.image_ids, dtype=object)[net.obs_image], np.array(net.point_ids, dtype=object)[net.obs_point]]
    cov = net.obs_cov_px
    sx, sy = np.sqrt(cov[:, 0, 0]), np.sqrt(cov[:, 1, 1])
    if np.array_equal(sx, sy) and not cov[:, 0, 1].any():
        return csv_text(["image", "point", "x_px", "y_px", "sigma_px"], ids + [*net.obs_uv.T, sx])
    return csv_text(["image", "point", "x_px", "y_px", "sigma_x_px", "sigma_y_px", "rho_xy"],
                    ids + [*net.obs_uv.T, sx, sy, cov[:, 0, 1] / (sx * sy)])


def images_table(net: Network, image_paths: dict | None) -> str:
    cams = np.array([net.cameras[c].camera.id for c in net.image_camera], dtype=object)
    ids = np.array(net.image_ids, dtype=object)
    if image_paths:
        return csv_text(["id", "path", "camera"], [ids, np.array([image_paths[i] for i in net.image_ids],
                                                                 dtype=object), cams])
    return csv_text(["id", "camera"], [ids, cams])


def points_table(net: Network, xyz: np.ndarray) -> str:
    return csv_text(["id", "X", "Y", "Z"], [np.array(net.point_ids, dtype=object), *np.asarray(xyz, float).T])


def control_and_datum(net: Network, xyz: np.ndarray, datum: DatumSpec, tables: dict) -> list:
    """``[control]`` and ``[datum]``: weighted control; held coordinates as fixed
    control (whole points) or as minimal constraints; or inner constraints."""
    ids = np.array(net.point_ids, dtype=object)
    held = np.asarray(net.fixed_coordinates, bool)
    if datum.kind == "free":
        lines = ["[datum]", 'type = "free"']
        if datum.inner_points is not None:
            lines.append(f"points = {toml_value([str(p) for p in ids[np.asarray(datum.inner_points)]])}")
        return lines + [""]
    if datum.kind == "image":
        return held_image_datum(net, datum)
    if len(net.control_point) and held.any():
        raise ValueError("the project file cannot hold coordinates besides weighted control: datum 'control' "
                         "holds whole control points only, and 'minimal' has no weighted control")
    if len(net.control_point):
        cp = net.control_point
        tables["control.csv"] = csv_text(["id", "X", "Y", "Z", "sigma"],
                                         [ids[cp], *net.control_xyz.T, _isotropic_sigma(net.control_cov, "control")])
        return ["[control]", f'file = "{INPUT}/control.csv"', "fixed = false", "", "[datum]", 'type = "control"', ""]
    whole = held.all(axis=1)
    if held.any() and not (held.any(axis=1) & ~whole).any():
        cp = np.flatnonzero(whole)
        tables["control.csv"] = csv_text(["id", "X", "Y", "Z"], [ids[cp], *np.asarray(xyz, float)[cp].T])
        return ["[control]", f'file = "{INPUT}/control.csv"', "fixed = true", "", "[datum]", 'type = "control"', ""]
    lines = ["[datum]", f'type = "{"minimal" if held.any() else "control"}"']
    if held.any():
        entries = [[str(ids[i]), "".join("XYZ"[a] for a in range(3) if held[i, a])] for i in np.flatnonzero(held.any(1))]
        lines.append(f"fixed = {toml_value(entries)}")
    return lines + [""]


def held_image_datum(net: Network, datum: DatumSpec) -> list:
    """``[datum] type = "image"`` (``adjust.datum.held_exterior``); the file's held image
    has no control or held coordinates beside it (they would be check points)."""
    if len(net.control_point) or np.asarray(net.fixed_coordinates, bool).any():
        raise ValueError("the project file's datum 'image' takes no control or held coordinates: with it they are "
                         "check points")
    lines = ["[datum]", 'type = "image"']
    for key, j in (("image", datum.image), ("scale_image", datum.scale_image)):
        if j is not None:
            lines.append(f"{key} = {toml_value(str(net.image_ids[j]))}")
    if datum.scale_axis is not None:
        lines.append(f'scale_coordinate = "{"XYZ"[datum.scale_axis]}"')
    return lines + [""]


def exterior_section(net: Network, initial, tables: dict) -> list:
    """``[exterior]`` with ``observed = true``: the observed projection centres and
    attitudes (one sigma each), of the same images when both kinds are observed; the
    columns of the kind not observed are the approximations of ``initial``."""
    pos, att = np.asarray(net.position_image, int), np.asarray(net.attitude_image, int)
    if not len(pos) and not len(att):
        return []
    if len(pos) and len(att) and not np.array_equal(np.sort(pos), np.sort(att)):
        raise ValueError("the project file observes position and attitude of the same images; these differ")
    if initial is None and not (len(pos) and len(att)):
        raise ValueError("exterior observations of one kind need the approximate orientation (initial) "
                         "for the other columns")
    rows = np.sort(pos if len(pos) else att)
    slot = np.full(net.n_images, -1)
    slot[rows] = np.arange(len(rows))
    X0 = np.array(initial.X0[rows], float) if initial is not None else np.zeros((len(rows), 3))
    R = np.array(initial.R[rows], float) if initial is not None else np.zeros((len(rows), 3, 3))
    header, sigmas = [], []
    if len(pos):
        X0[slot[pos]] = net.position_xyz
        sig = np.zeros(len(rows))
        sig[slot[pos]] = _isotropic_sigma(net.position_cov, "projection centres")
        header.append("sigma_xyz")
        sigmas.append(sig)
    if len(att):
        s = net.attitude_sigma
        if not np.allclose(s, s[:, :1], rtol=1e-12):
            raise ValueError("the project file gives attitudes one sigma each; these differ about the three axes")
        R[slot[att]] = net.attitude_R
        sig = np.zeros(len(rows))
        sig[slot[att]] = np.degrees(s[:, 0])
        header.append("sigma_deg")
        sigmas.append(sig)
    angles = np.degrees(np.stack(opk_from_rotation(R), axis=1))
    tables["exterior.csv"] = csv_text(["image", "X0", "Y0", "Z0", "omega_deg", "phi_deg", "kappa_deg"] + header,
                                      [np.array(net.image_ids, dtype=object)[rows], *X0.T, *angles.T] + sigmas)
    return ["[exterior]", f'file = "{INPUT}/exterior.csv"', 'angles = "omega_phi_kappa"', "observed = true", ""]


def distance_sections(net: Network) -> list:
    lines = []
    for (a, b), length, sigma in zip(net.distance_points, net.distance_value, net.distance_sigma):
        lines += ["[[distance]]", f"from = {toml_value(net.point_ids[a])}", f"to = {toml_value(net.point_ids[b])}",
                  f"length = {toml_value(float(length))}", f"sigma = {toml_value(float(sigma))}", ""]
    return lines


def option_sections(solver: SolverOptions, reliability, variance_components, covariance: str) -> list:
    """``[solver]``, ``[output]``, ``[reliability]`` and ``[variance_components]``."""
    if not solver.damping:
        raise ValueError("the project file has no switch for the solver's damping")
    lines = ["[solver]", f"max_iterations = {int(solver.max_iterations)}",
             f"tolerance = {toml_value(float(solver.tolerance))}", "",
             "[output]", f"covariance = {toml_value(covariance)}", ""]
    ro = reliability
    lines += ["[reliability]", f"test = {toml_value(ro.test if ro else 'none')}"]
    if ro is not None:
        lines += [f"alpha = {toml_value(float(ro.alpha))}", f"power = {toml_value(float(ro.power))}",
                  f"reject = {toml_value(bool(ro.reject))}", f"robust = {toml_value(bool(ro.robust))}",
                  f"drop_weak_points = {toml_value(bool(ro.drop_weak_points))}"]
        if ro.max_rejections is not None:
            lines.append(f"max_rejections = {int(ro.max_rejections)}")
    lines.append("")
    vc = variance_components
    if vc is not None:
        lines += ["[variance_components]", f"by = {toml_value(list(vc.by))}",
                  f"min_redundancy = {toml_value(float(vc.min_redundancy))}",
                  f"tolerance = {toml_value(float(vc.tolerance))}", f"max_iterations = {int(vc.max_iterations)}", ""]
    return lines


def project_text(network: Network, approximations: np.ndarray, *, datum: DatumSpec | None = None,
                 solver: SolverOptions | None = None, reliability: ReliabilityOptions | None = ReliabilityOptions(),
                 variance_components=None, covariance: str = "a_posteriori", units: str = "m",
                 image_paths: dict | None = None, initial=None, comment: str | None = None) -> ProjectText:
    """The project file of ``network`` and its tables, in memory (:func:`write_project`)."""
    net = network
    if len(net.orbit_image):
        raise ValueError("the project file has no orbit model (successive centres on a polynomial in time)")
    datum = datum or DatumSpec()
    tables = {"images.csv": images_table(net, image_paths), "observations.csv": observations_table(net),
              "points.csv": points_table(net, approximations)}
    lines = [f"# {line}" for line in (comment or "").splitlines()]
    lines += ["[project]", f"units = {toml_value(units)}", ""]
    for setup in net.cameras:
        lines += camera_section(setup)
    lines += ["[images]", f'file = "{INPUT}/images.csv"', "",
              "[observations]", f'file = "{INPUT}/observations.csv"', f"space = {toml_value(net.residual_space)}", "",
              "[points]", f'file = "{INPUT}/points.csv"', ""]
    lines += control_and_datum(net, approximations, datum, tables)
    lines += exterior_section(net, initial, tables)
    lines += distance_sections(net)
    lines += option_sections(solver or SolverOptions(), reliability, variance_components, covariance)
    return ProjectText("\n".join(lines), tables)


def write_project(folder, network: Network, approximations: np.ndarray, **options) -> Path:
    """Write ``folder/project.toml`` and its tables under ``folder/input/``
    (docs/project-file.md); returns the project file's path.

    ``approximations``: (n_points, 3) approximate coordinates of the network's points,
    the values held coordinates keep. Keywords: ``datum``, ``solver``,
    ``reliability`` (``adjust.run.ReliabilityOptions``, default Baarda's test without
    rejection; None: test "none"),
    ``variance_components``, ``covariance``, ``units`` as for
    ``adjust.run.run_adjustment``; ``image_paths`` (image id -> path written in
    images.csv, relative to ``input/``); ``initial`` (a State, for exterior
    orientation observations of one kind); ``comment`` (lines at the top)."""
    folder = Path(folder)
    text = project_text(network, approximations, **options)
    for name, table in text.tables.items():
        atomic_write_text(folder / INPUT / name, table)
    atomic_write_text(folder / "project.toml", text.toml)
    return folder / "project.toml"
