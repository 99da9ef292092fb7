"""Pictures of a designed network for ``kembla design --out DIR`` (after SIMPAC's plots,
Marshall 1989 figs. 7.3 and 7.5).

* ``plan.png``: plan view (X right, Y up) of the object outline, the targets coloured
  by their number of rays (control as triangles) and every station with its label and
  its horizontal field of view;
* ``station_<label>.png``: what each station sees (the first 12 stations): the image
  format in pixels (v down) with the visible targets at their projected positions, the
  targets inside the format that the visibility check rejected in grey, and the
  object's edges in perspective;
* ``ellipsoids.png``: the standard error ellipses of the adjusted targets in plan (XY)
  and elevation (XZ), exaggerated by one common factor so that the largest semi-axis is
  about 5 % of the object's extent;
* ``sensitivity.png`` (with deformation models): the minimum detectable deformations
  as arrows (``experiments.sensitivity_plots``).

Figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas (no pyplot,
no global state); every PNG is written to a temporary name in ``out`` and moved into
place with ``os.replace``.
"""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection, PolyCollection
from matplotlib.colors import BoundaryNorm
from matplotlib.figure import Figure
from matplotlib.patches import Polygon, Rectangle, Wedge

from kembla.adjust.design.visibility import VISIBLE
from kembla.adjust.tables import atomic_file
from kembla.adjust.units import mm_per_unit

#: Stations with a picture of their own (SIMPAC drew one per station; a block of
#: aerial photographs would give far too many).
MAX_STATION_PICTURES = 12
#: The largest exaggerated semi-axis as a fraction of the object's extent.
ELLIPSE_FRACTION = 0.05
DPI = 110

_OBJECT_FILL, _OBJECT_EDGE = "0.88", "0.6"
_OBSTRUCTION_FILL, _OBSTRUCTION_EDGE = "0.65", "0.3"


# -- geometry (vectorised) ------------------------------------------------------------
def feature_edges(mesh, angle_deg: float = 1.0) -> np.ndarray:
    """(m, 2, 3) end points of the mesh's outline edges: boundary edges and edges between
    faces meeting at more than ``angle_deg`` (the diagonals of flat faces left out)."""
    adj_edges = np.asarray(mesh.face_adjacency_edges).reshape(-1, 2)
    sharp = adj_edges[np.asarray(mesh.face_adjacency_angles) > np.radians(angle_deg)]
    es = np.asarray(mesh.edges_sorted).reshape(-1, 2)
    uniq, counts = np.unique(es, axis=0, return_counts=True)
    edges = np.concatenate([np.sort(sharp, axis=1), uniq[counts == 1]])
    if len(edges) == 0:
        return np.zeros((0, 2, 3))
    edges = np.unique(edges, axis=0)
    return np.asarray(mesh.vertices)[edges]


def _meshes(design):
    """(mesh, fill colour, edge colour) of the object and every obstruction."""
    return [(design.object_mesh, _OBJECT_FILL, _OBJECT_EDGE)] + \
        [(m, _OBSTRUCTION_FILL, _OBSTRUCTION_EDGE) for m in design.obstructions]


def station_points(design, result, j: int) -> np.ndarray:
    """(k, 2) pixel coordinates (u right, v down) of the targets visible from station j,
    in target order: what :func:`draw_station` plots as the visible targets."""
    vis = result.visibility
    return vis.uv[j][vis.visible[j]]


def _rejected_in_format(design, result, j: int) -> np.ndarray:
    """(k, 2) pixel coordinates of targets in front of station j, projecting inside the
    format, that the visibility check rejected (occluded, back-facing, ...)."""
    vis = result.visibility
    st = design.stations[j]
    cam = design.cameras[st.camera].camera
    uv = vis.uv[j]
    front = ((design.targets.xyz - st.X0) @ st.R.T)[:, 2] < 0
    with np.errstate(invalid="ignore"):
        inside = np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] <= cam.width_px) \
            & (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height_px)
    return uv[(vis.reason[j] != VISIBLE) & inside & front]


def _corner_rays(station, cam) -> np.ndarray:
    """(4, 3) world directions of the rays through the corners of the format."""
    w, h = cam.format_mm
    x = np.array([-w, w, w, -w]) / 2 - cam.xp
    y = np.array([-h, -h, h, h]) / 2 - cam.yp
    d_cam = np.stack([x, y, np.full(4, -cam.c)], axis=1)
    return d_cam @ station.R  # R_cam_world: world = Rᵀ cam, row-wise d @ R


def field_of_view(design, station):
    """The station's coverage in plan: ``("wedge", theta1_deg, theta2_deg)`` from the
    azimuths of the corner rays about the viewing axis (for a camera looking more or
    less horizontally), or ``("footprint", (4, 2) polygon)`` where the format's corner
    rays meet the plane of the mean target height (a camera looking steeply down or up).
    """
    cam = design.cameras[station.camera].camera
    axis = -station.R[2]
    rays = _corner_rays(station, cam)
    if np.hypot(axis[0], axis[1]) < 0.3:  # steeper than ~73 degrees
        z0 = float(design.targets.xyz[:, 2].mean())
        t = (z0 - station.X0[2]) / rays[:, 2]
        if np.all(t > 0):
            return "footprint", station.X0[:2] + t[:, None] * rays[:, :2]
        # the plane is behind the camera: fall back to the wedge
    az0 = np.arctan2(axis[1], axis[0])
    d = np.angle(np.exp(1j * (np.arctan2(rays[:, 1], rays[:, 0]) - az0)))
    return "wedge", float(np.degrees(az0 + d.min())), float(np.degrees(az0 + d.max()))


def exaggeration(max_semi_axis: float, extent: float, fraction: float = ELLIPSE_FRACTION) -> float:
    """The factor that makes ``max_semi_axis`` about ``fraction`` of ``extent``, rounded
    down to two significant figures."""
    if not (max_semi_axis > 0 and np.isfinite(max_semi_axis)):
        return 1.0
    f = fraction * extent / max_semi_axis
    p = 10.0 ** (np.floor(np.log10(f)) - 1)
    return float(max(np.floor(f / p), 1.0) * p)


def error_ellipses(cov2: np.ndarray):
    """Semi-axes (n, 2), larger first, and angle of the major axis in degrees
    anticlockwise from the first coordinate axis (n,), of (n, 2, 2) covariances."""
    lam, vec = np.linalg.eigh(cov2)  # ascending
    semi = np.sqrt(np.maximum(lam[:, ::-1], 0.0))
    angle = np.degrees(np.arctan2(vec[:, 1, 1], vec[:, 0, 1]))
    return semi, angle


def ellipse_data(design, result):
    """What :func:`draw_ellipses` draws: positions (n, 3) of the adjusted targets,
    {"XY": (semi (n, 2), angle (n,)), "XZ": ...} in object units, and the common
    exaggeration factor."""
    Q = result.cofactors.point_blocks()
    xyz = result.solution.state.xyz
    out = {plane: error_ellipses(Q[:, idx][:, :, idx]) for plane, idx in (("XY", [0, 1]), ("XZ", [0, 2]))}
    biggest = max(float(s.max(initial=0.0)) for s, _ in out.values())
    return xyz, out, exaggeration(biggest, _extent(design))


def _extent(design) -> float:
    pts = np.concatenate([design.object_mesh.bounds, design.targets.xyz])
    return float(np.ptp(pts, axis=0).max())


# -- drawing helpers ------------------------------------------------------------------
def _new_figure(size):
    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _draw_outline(ax, design, axes=(0, 1)):
    """The object and obstructions projected on the plane of coordinates ``axes``:
    triangles filled, outline edges drawn; obstructions darker, on top."""
    a = np.array(axes)
    for z, (mesh, fill, edge) in enumerate(_meshes(design)):
        tri = np.asarray(mesh.triangles)[:, :, a]
        ax.add_collection(PolyCollection(tri, facecolors=fill, edgecolors="none", zorder=1 + z * 0.01))
        seg = feature_edges(mesh)[:, :, a]
        ax.add_collection(LineCollection(seg, colors=edge, linewidths=0.8, zorder=1.5 + z * 0.01))


def _units(design) -> str:
    return f" [{design.units}]" if design.units else ""


def _save(fig, path: Path) -> Path:
    try:
        with atomic_file(path) as fh:
            # one layout pass more: constrained layout with equal-aspect axes settles on
            # the second pass (on the first, an x label can fall off the bottom)
            fig.draw_without_rendering()
            fig.savefig(fh, format="png", dpi=DPI)
    finally:
        fig.clear()
    return path


def _file_label(label: str, j: int, used: set) -> str:
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", label).strip("._") or f"{j + 1}"
    if name in used:
        name = f"{name}_{j + 1}"
    used.add(name)
    return name


# -- the pictures ---------------------------------------------------------------------
def draw_plan(design, result) -> Figure:
    """Plan view: outline, targets by number of rays, control, stations and their fields of view."""
    t = design.targets
    rays = result.visibility.rays_per_target()
    X0 = np.array([s.X0 for s in design.stations])
    pts = np.concatenate([X0[:, :2], t.xyz[:, :2], design.object_mesh.bounds[:, :2]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.1 * max(float(np.max(hi - lo)), 1e-9)
    lo, hi = lo - pad, hi + pad
    # the drawing at most 6.5 in wide or tall, the colour bar beside it
    scale = 6.5 / max(hi - lo)
    fig = _new_figure((max(scale * (hi[0] - lo[0]) + 2.2, 6.0), max(scale * (hi[1] - lo[1]) + 1.6, 4.0)))
    ax = fig.add_subplot()
    _draw_outline(ax, design)
    centre = t.xyz.mean(axis=0)
    # fields of view: reach across the object from each station
    radius = np.linalg.norm(t.xyz[:, :2] - centre[:2], axis=1).max()
    reach = np.linalg.norm(X0[:, :2] - centre[:2], axis=1) + radius
    fill = 0.25 / len(design.stations)  # overlapping fields stay readable
    edges = []
    for j, st in enumerate(design.stations):  # a loop over stations
        kind, *geo = field_of_view(design, st)
        if kind == "wedge":
            ax.add_patch(Wedge(st.X0[:2], reach[j], geo[0], geo[1], facecolor="tab:blue", alpha=fill,
                               edgecolor="none", zorder=0.5))
            th = np.radians(geo)
            ends = st.X0[:2] + reach[j] * np.stack([np.cos(th), np.sin(th)], axis=1)
            edges += [np.stack([st.X0[:2], e]) for e in ends]
        else:
            ax.add_patch(Polygon(geo[0], facecolor="tab:blue", alpha=fill, edgecolor="none", zorder=0.5))
            edges.append(np.vstack([geo[0], geo[0][:1]]))
    ax.add_collection(LineCollection(edges, colors="tab:blue", alpha=0.45, linewidths=0.6, zorder=0.6))
    # targets, highest drawn last (on top), control as triangles
    n_max = int(max(rays.max(initial=0), 2))
    cmap = matplotlib.colormaps["viridis"].resampled(n_max + 1)
    norm = BoundaryNorm(np.arange(-0.5, n_max + 1.5), cmap.N)
    order = np.argsort(t.xyz[:, 2], kind="stable")
    is_ctl = np.zeros(len(t.ids), bool)
    is_ctl[np.asarray(design.control, int)] = True
    o = order[~is_ctl[order]]
    sc = ax.scatter(t.xyz[o, 0], t.xyz[o, 1], c=rays[o], cmap=cmap, norm=norm, s=18,
                    edgecolors="k", linewidths=0.3, zorder=3, label="target")
    sc.set_gid("targets")
    if is_ctl.any():
        o = order[is_ctl[order]]
        ctl = ax.scatter(t.xyz[o, 0], t.xyz[o, 1], c=rays[o], cmap=cmap, norm=norm, s=70, marker="^",
                         edgecolors="k", linewidths=0.8, zorder=4, label="control")
        ctl.set_gid("control")
    cb = fig.colorbar(sc, ax=ax, shrink=0.9, ticks=np.arange(0, n_max + 1, max(1, (n_max + 1) // 12)))
    cb.set_label("rays per target")
    # stations and labels, the label pushed away from the object
    ax.scatter(X0[:, 0], X0[:, 1], marker="s", s=30, c="tab:red", edgecolors="k", linewidths=0.5, zorder=5,
               label="station")
    out = X0[:, :2] - centre[:2]
    out = out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
    for j, st in enumerate(design.stations):
        dx, dy = out[j]
        ax.annotate(st.label, st.X0[:2], xytext=(10 * dx, 10 * dy), textcoords="offset points", fontsize=8,
                    ha="left" if dx > 0.3 else "right" if dx < -0.3 else "center",
                    va="bottom" if dy > 0.3 else "top" if dy < -0.3 else "center", zorder=6)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("X" + _units(design))
    ax.set_ylabel("Y" + _units(design))
    fig.legend(loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    ax.set_title(f"{design.name}\nplan: {len(design.stations)} stations, {len(t.ids)} targets "
                 f"({len(result.observed_targets)} in two or more images)", fontsize=10)
    return fig


def draw_station(design, result, j: int) -> Figure:
    """Perspective view from station j: format rectangle in pixels, v down."""
    st = design.stations[j]
    cam = design.cameras[st.camera].camera
    W, H = cam.width_px, cam.height_px
    fig = _new_figure((7.0, 7.0 * H / W * 0.95 + 0.9) if W >= H else (6.0 * W / H + 0.9, 6.0))
    ax = fig.add_subplot()
    frame = Rectangle((0, 0), W, H, facecolor="white", edgecolor="k", linewidth=1.2, zorder=0)
    ax.add_patch(frame)
    # the object's edges in perspective (edges with both ends in front of the camera)
    for mesh, _, edge in _meshes(design):
        seg = feature_edges(mesh)
        Xc = (seg.reshape(-1, 3) - st.X0) @ st.R.T
        front = (Xc[:, 2] < 0).reshape(-1, 2).all(axis=1)
        if front.any():
            with np.errstate(divide="ignore", invalid="ignore"):
                uv = cam.project(Xc).reshape(-1, 2, 2)[front]
            lines = ax.add_collection(LineCollection(uv, colors=edge, linewidths=0.7, zorder=1))
            lines.set_clip_path(frame)
    vis = station_points(design, result, j)
    rej = _rejected_in_format(design, result, j)
    g = ax.scatter(rej[:, 0], rej[:, 1], s=14, c="0.7", edgecolors="0.5", linewidths=0.3, zorder=2,
                   label=f"in the format, not seen ({len(rej)})")
    g.set_gid("rejected")
    s = ax.scatter(vis[:, 0], vis[:, 1], s=18, c="tab:blue", edgecolors="k", linewidths=0.3, zorder=3,
                   label=f"visible ({len(vis)})")
    s.set_gid("visible")
    m = 0.03 * max(W, H)
    ax.set_xlim(-m, W + m)
    ax.set_ylim(H + m, -m)  # v down
    ax.set_aspect("equal")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    fig.legend(loc="outside lower center", ncol=2, fontsize=8, frameon=False)
    ax.set_title(f"{design.name}\nstation {st.label} ({st.camera}): {len(vis)} targets visible", fontsize=10)
    return fig


def _ellipse_box(semi, angle_deg):
    """(n, 2) half-extents along the plot axes of ellipses with these semi-axes and angles."""
    t = np.radians(angle_deg)
    a, b = semi[:, 0], semi[:, 1]
    return np.stack([np.hypot(a * np.cos(t), b * np.sin(t)), np.hypot(a * np.sin(t), b * np.cos(t))], axis=1)


def draw_ellipses(design, result) -> Figure:
    """Standard error ellipses of the adjusted targets, plan (XY) above elevation (XZ),
    one scale for both (the X axis shared), exaggerated by one common factor."""
    xyz, ell, k = ellipse_data(design, result)
    bounds = design.object_mesh.bounds
    lims = {}
    for plane, idx in (("XY", [0, 1]), ("XZ", [0, 2])):  # the two panels
        semi, angle = ell[plane]
        half = k * _ellipse_box(semi, angle)
        p = xyz[:, idx]
        lims[plane] = (np.minimum((p - half).min(axis=0, initial=np.inf), bounds[0, idx]),
                       np.maximum((p + half).max(axis=0, initial=-np.inf), bounds[1, idx]))
    x_lo = min(lims["XY"][0][0], lims["XZ"][0][0])
    x_hi = max(lims["XY"][1][0], lims["XZ"][1][0])
    pad = 0.06 * max(x_hi - x_lo, lims["XY"][1][1] - lims["XY"][0][1], lims["XZ"][1][1] - lims["XZ"][0][1], 1e-9)
    xr = x_hi - x_lo + 2 * pad
    yr = {pl: lims[pl][1][1] - lims[pl][0][1] + 2 * pad for pl in lims}
    # inches per object unit: the drawing at most 8.5 in wide and 8.5 in tall
    scale = min(8.5 / xr, 8.5 / (yr["XY"] + yr["XZ"]))
    fig = _new_figure((max(scale * xr + 1.6, 7.0), scale * (yr["XY"] + yr["XZ"]) + 1.9))
    axes = fig.subplots(2, 1, sharex=True, height_ratios=[yr["XY"], yr["XZ"]])
    mm = mm_per_unit(design.units)
    for ax, (plane, idx) in zip(axes, (("XY", (0, 1)), ("XZ", (0, 2)))):
        semi, angle = ell[plane]
        _draw_outline(ax, design, idx)
        ax.add_collection(EllipseCollection(2 * k * semi[:, 0], 2 * k * semi[:, 1], angle, units="xy",
                                            offsets=xyz[:, list(idx)], offset_transform=ax.transData,
                                            facecolors="tab:red", edgecolors="darkred", alpha=0.45,
                                            linewidths=0.6, zorder=3, gid=f"ellipses_{plane}"))
        ax.plot(xyz[:, idx[0]], xyz[:, idx[1]], "k.", ms=1.5, zorder=4)
        ax.set_xlim(x_lo - pad, x_hi + pad)
        ax.set_ylim(lims[plane][0][1] - pad, lims[plane][1][1] + pad)
        ax.set_aspect("equal")
        ax.set_ylabel(plane[1] + _units(design))
        big = float(semi.max(initial=0.0))
        size = f"{big * mm:.3g} mm" if mm else f"{big:.3g} {design.units}"
        ax.set_title(f"{'plan' if plane == 'XY' else 'elevation'} ({plane}): largest semi-axis {size}",
                     fontsize=10)
    axes[0].tick_params(labelbottom=True)
    axes[1].set_xlabel("X" + _units(design))
    fig.suptitle(f"{design.name}\nstandard error ellipses of {len(xyz)} targets, ellipses × {k:g}",
                 fontsize=11)
    return fig


def draw_all(design, result, out) -> list[Path]:
    """Write plan.png, station_<label>.png (first 12 stations), ellipsoids.png and, with
    deformation models, sensitivity.png into ``out`` (created if missing); return their
    paths in that order."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    n_img = result.visibility.reason.shape[0]
    if n_img != len(design.stations):
        raise ValueError(f"the analysis has {n_img} images but the design {len(design.stations)} stations")
    files = [_save(draw_plan(design, result), out / "plan.png")]
    used: set = set()
    for j, st in enumerate(design.stations[:MAX_STATION_PICTURES]):  # a loop over stations
        name = _file_label(st.label, j, used)
        files.append(_save(draw_station(design, result, j), out / f"station_{name}.png"))
    files.append(_save(draw_ellipses(design, result), out / "ellipsoids.png"))
    if result.summary.get("sensitivity"):
        from .sensitivity_plots import draw_sensitivity
        files.append(_save(draw_sensitivity(design, result), out / "sensitivity.png"))
    return files
