"""More figures of the verification report (``experiments.report``), with the readers of
the files they draw from. Like ``report_plots``, each figure is a matplotlib
:class:`~matplotlib.figure.Figure` on the Agg canvas, every axis labelled with its unit.

* :func:`photograph_with_targets` — one rendered photograph with its identified targets
  (labelled with their point ids), the visible targets that were not identified and the
  observations data snooping rejected;
* :func:`target_details` — a few targets at pixel scale with the measured and the true
  centre;
* :func:`thumbnails` — every photograph, reduced, with its identified targets;
* :func:`exterior_errors` — projection-centre and attitude errors per image against
  their predicted 95 % bars;
* :func:`network_3d` — the object, its targets and the stations as camera frusta in
  3-D, equal scale on all axes;
* :func:`reliability_histograms` — redundancy numbers and minimal detectable biases of
  the image observations.

16-bit photographs are shown with :func:`robust_stretch`: black at the median (the
background), white at the 99.95th percentile, linear between.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

from .design_plots import _corner_rays, _meshes, _new_figure, feature_edges
from .report_plots import FIGURE_WIDTH, FONT, grid_height

#: Columns of the CSV tables that hold identifiers, kept as text.
TEXT_COLUMNS = ("image", "point", "reason", "camera", "from", "to", "group", "id", "component")
#: Thumbnails are reduced to about this many pixels across.
THUMBNAIL_PX = 400
_IDENTIFIED, _MISSED, _REJECTED = "#39e639", "#ff4040", "#ffa020"


# -- data -----------------------------------------------------------------------------
def read_columns(path) -> dict | None:
    """A kembla CSV table (header line, comma separated) as column name -> array: floats,
    or text for identifier columns and columns that are not numbers. None when the file
    is absent, empty or unreadable."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        cells = np.char.strip(np.loadtxt(path, delimiter=",", dtype=str, ndmin=2, comments="#"))
    except (OSError, ValueError):
        return None
    if cells.shape[0] < 2:
        return None
    out = {}
    for k, name in enumerate(cells[0]):  # a loop over the columns
        col = cells[1:, k]
        try:
            out[str(name)] = col if name in TEXT_COLUMNS else col.astype(float)
        except ValueError:
            out[str(name)] = col
    return out


def read_photograph(path) -> np.ndarray | None:
    """A rendered photograph as a 2-D array in its native type (16-bit), None when absent."""
    import cv2
    path = Path(path)
    if not path.is_file():
        return None
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        return None
    return img if img.ndim == 2 else img[..., :3].mean(axis=2)


def robust_stretch(img: np.ndarray, low: float = 50.0, high: float = 99.95) -> np.ndarray:
    """The image scaled to [0, 1]: 0 at the ``low`` percentile, 1 at the ``high`` one
    (the maximum when the two are equal), clipped."""
    x = np.asarray(img, float)
    lo, hi = np.percentile(x, [low, high])
    if hi <= lo:
        hi = max(float(x.max()), lo + 1.0)
    return np.clip((x - lo) / (hi - lo), 0.0, 1.0)


def block_mean(img: np.ndarray, f: int) -> np.ndarray:
    """The image reduced by the mean of f × f blocks (the edge rows and columns that do
    not fill a block left out)."""
    if f <= 1:
        return np.asarray(img, float)
    h, w = img.shape[0] // f, img.shape[1] // f
    return np.asarray(img[:h * f, :w * f], float).reshape(h, f, w, f).mean(axis=(1, 3))


def image_marks(image_id: str, observations: dict | None, truth: dict | None,
                rejected: list | tuple = ()) -> dict:
    """What :func:`photograph_with_targets` marks on one image: ``identified`` (uv, ids)
    from the measured observations, ``missed`` (uv, ids): the truth's visible targets
    that were not identified, at their true ellipse centres, and ``rejected`` (uv, ids):
    identified observations that data snooping removed. Empty where a table is absent."""
    empty = (np.zeros((0, 2)), np.zeros(0, str))
    marks = {"identified": empty, "missed": empty, "rejected": empty}
    ids = np.zeros(0, str)
    if observations is not None:
        sel = observations["image"] == image_id
        ids = observations["point"][sel]
        marks["identified"] = (np.stack([observations["x_px"][sel], observations["y_px"][sel]], axis=1), ids)
        gone = np.array([r["point"] for r in rejected if r.get("image") == image_id], dtype=str)
        hit = np.isin(ids, gone)
        marks["rejected"] = (marks["identified"][0][hit], ids[hit])
    if truth is not None and "visible" in truth:
        sel = (truth["image"] == image_id) & (truth["visible"] > 0) & ~np.isin(truth["point"], ids)
        u, v = ("ellipse_u", "ellipse_v") if "ellipse_u" in truth else ("proj_u", "proj_v")
        marks["missed"] = (np.stack([truth[u][sel], truth[v][sel]], axis=1), truth["point"][sel])
    return marks


# -- the photographs ------------------------------------------------------------------
def _label_points(ax, uv, ids, color):
    # one text artist per label: matplotlib has no collection of texts
    for (u, v), name in zip(uv, ids):
        ax.annotate(str(name), (u, v), xytext=(5, 4), textcoords="offset points", fontsize=FONT - 1, color=color,
                    clip_on=True)


def _pixel_axes(ax, width, height, labels=True):
    ax.set_xlim(0, width)
    ax.set_ylim(height, 0)  # v down
    ax.set_aspect("equal")
    ax.tick_params(labelsize=FONT)
    if labels:
        ax.set_xlabel("u [px]", fontsize=FONT)
        ax.set_ylabel("v [px]", fontsize=FONT)


def photograph_with_targets(img: np.ndarray, marks: dict, image_id: str):
    """The photograph, contrast-stretched, with the identified targets as green circles
    labelled with their point id, the truth's visible targets that were not identified
    as red squares (labelled) and the observations that data snooping rejected as orange
    crosses."""
    H, W = img.shape
    fig = _new_figure((FIGURE_WIDTH, FIGURE_WIDTH * H / W * 0.92 + 0.8))
    ax = fig.add_subplot()
    ax.imshow(robust_stretch(img), cmap="gray", vmin=0, vmax=1, extent=(0, W, H, 0), interpolation="antialiased")
    uv, ids = marks["identified"]
    ax.scatter(uv[:, 0], uv[:, 1], s=90, facecolors="none", edgecolors=_IDENTIFIED, linewidths=0.8,
               label=f"identified ({len(ids)})")
    _label_points(ax, uv, ids, _IDENTIFIED)
    uv, ids = marks["missed"]
    ax.scatter(uv[:, 0], uv[:, 1], s=90, marker="s", facecolors="none", edgecolors=_MISSED, linewidths=0.9,
               label=f"visible in the truth, not identified ({len(ids)})")
    _label_points(ax, uv, ids, _MISSED)
    uv, ids = marks["rejected"]
    if len(ids):
        ax.scatter(uv[:, 0], uv[:, 1], s=120, marker="x", color=_REJECTED, linewidths=1.2,
                   label=f"rejected by data snooping ({len(ids)})")
    _pixel_axes(ax, W, H)
    ax.set_title(f"photograph {image_id} ({W} × {H} px)", fontsize=FONT + 1)
    fig.legend(loc="outside lower center", ncol=3, fontsize=FONT, frameon=False)
    return fig


def target_details(img: np.ndarray, uv_measured: np.ndarray, ids, uv_true: np.ndarray | None = None,
                   n: int = 4, half: int = 12):
    """``n`` targets spread over the list at pixel scale (windows of 2·half px, each
    stretched between its own minimum and maximum), with the measured centre (+) and the
    true ellipse centre (×)."""
    H, W = img.shape
    inside = np.flatnonzero((uv_measured[:, 0] > half) & (uv_measured[:, 0] < W - half)
                            & (uv_measured[:, 1] > half) & (uv_measured[:, 1] < H - half))
    pick = inside[np.unique(np.linspace(0, len(inside) - 1, min(n, len(inside))).round().astype(int))]
    fig = _new_figure((FIGURE_WIDTH, grid_height(1, max(len(pick), 1), 1.0)))
    for q, k in enumerate(pick):  # a loop over the (few) panels
        ax = fig.add_subplot(1, len(pick), q + 1)
        u0, v0 = np.floor(uv_measured[k]).astype(int) - half
        win = np.asarray(img[v0:v0 + 2 * half, u0:u0 + 2 * half], float)
        span = max(float(np.ptp(win)), 1e-9)
        ax.imshow((win - win.min()) / span, cmap="gray", extent=(u0, u0 + 2 * half, v0 + 2 * half, v0),
                  interpolation="nearest")
        ax.plot(*uv_measured[k], "+", color=_IDENTIFIED, ms=12, mew=1.5, label="measured")
        if uv_true is not None and np.all(np.isfinite(uv_true[k])):
            ax.plot(*uv_true[k], "x", color=_MISSED, ms=9, mew=1.2, label="true ellipse centre")
        ax.set_title(f"point {ids[k]}", fontsize=FONT)
        ax.xaxis.set_major_locator(MaxNLocator(3))
        ax.yaxis.set_major_locator(MaxNLocator(3))
        _pixel_axes(ax, 1, 1)
        ax.set_xlim(u0, u0 + 2 * half)
        ax.set_ylim(v0 + 2 * half, v0)
        if q == 0:
            ax.legend(fontsize=FONT - 1, loc="lower left", framealpha=0.8)
    return fig


def thumbnails(panels: list, width: int, height: int, cols: int = 4):
    """Every photograph reduced (block mean) and contrast-stretched, with its identified
    targets as green circles and the visible targets that were not identified as red
    squares; ``panels`` holds (image id, image or None, marks of :func:`image_marks`)."""
    n = len(panels)
    cols = max(1, min(cols, n))
    rows = int(np.ceil(n / cols))
    fig = _new_figure((FIGURE_WIDTH, grid_height(rows, cols, height / width)))
    f = max(1, int(round(max(width, height) / THUMBNAIL_PX)))
    for j, (image_id, img, marks) in enumerate(panels):  # a loop over the images
        ax = fig.add_subplot(rows, cols, j + 1)
        if img is not None:
            small = block_mean(img, f)
            ax.imshow(robust_stretch(small), cmap="gray", vmin=0, vmax=1,
                      extent=(0, small.shape[1] * f, small.shape[0] * f, 0), interpolation="antialiased")
        uv, missed = marks["identified"][0], marks["missed"][0]
        ax.scatter(uv[:, 0], uv[:, 1], s=7, facecolors="none", edgecolors=_IDENTIFIED, linewidths=0.6)
        ax.scatter(missed[:, 0], missed[:, 1], s=9, marker="s", facecolors="none", edgecolors=_MISSED,
                   linewidths=0.7)
        ax.xaxis.set_major_locator(MaxNLocator(3))
        ax.yaxis.set_major_locator(MaxNLocator(3))
        _pixel_axes(ax, width, height, labels=False)
        ax.set_title(f"{image_id}: {len(uv)} identified, {len(missed)} missed"
                     + ("" if img is not None else " (no image file)"), fontsize=FONT)
        if j % cols == 0:
            ax.set_ylabel("v [px]", fontsize=FONT)
        if j >= n - cols:
            ax.set_xlabel("u [px]", fontsize=FONT)
    return fig


# -- exterior orientation -------------------------------------------------------------
def exterior_errors(image_ids, position_mm, position_sigma_mm, attitude_mrad, attitude_sigma_mrad):
    """Per image, the projection-centre error X, Y, Z (mm, after the alignment) and the
    attitude error (rotation vector about the camera axes, mrad), each with its
    predicted ±1.96 σ bar."""
    fig = _new_figure((FIGURE_WIDTH, 3.4))
    x = np.arange(len(image_ids))
    for p, (err, sig, names, unit, what) in enumerate((
            (position_mm, position_sigma_mm, "XYZ", "mm", "projection centre"),
            (attitude_mrad, attitude_sigma_mrad, ("rx", "ry", "rz"), "mrad", "attitude"))):
        ax = fig.add_subplot(1, 2, p + 1)
        for a in range(3):  # a loop over the three components
            ax.errorbar(x + 0.2 * (a - 1), err[:, a], yerr=1.96 * sig[:, a], fmt="o", ms=3.5, capsize=2,
                        lw=0.8, color=f"C{a}", label=names[a])
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xticks(x, image_ids, rotation=45 if len(x) > 6 else 0, fontsize=FONT)
        ax.tick_params(labelsize=FONT)
        ax.set_xlabel("image", fontsize=FONT)
        ax.set_ylabel(f"{what} error [{unit}]", fontsize=FONT)
        ax.set_title(f"{what}: error and predicted 95 % bar", fontsize=FONT)
        lo, hi = ax.get_ylim()
        ax.set_ylim(lo, hi + 0.25 * (hi - lo))  # room for the legend above the bars
        ax.legend(fontsize=FONT, ncol=3, loc="upper center")
    return fig


# -- the network in 3-D ---------------------------------------------------------------
def _frusta(design, depth: float) -> np.ndarray:
    """(8 · n_stations, 2, 3) edges of a pyramid per station: apex at the projection
    centre, base the format's corner rays cut at ``depth`` along the viewing axis."""
    segs = []
    for st in design.stations:  # a loop over stations
        cam = design.cameras[st.camera].camera
        base = st.X0 + _corner_rays(st, cam) * (depth / cam.c)
        segs.append(np.concatenate([np.stack([np.broadcast_to(st.X0, base.shape), base], axis=1),
                                    np.stack([base, np.roll(base, -1, axis=0)], axis=1)]))
    return np.concatenate(segs) if segs else np.zeros((0, 2, 3))


def _object_3d(ax, design, compared, size=5.0, facing=None):
    """The object's faces and edges, the obstructions, and the targets (blue: compared);
    with ``facing`` (a unit vector towards the viewer) only the targets facing it."""
    t = design.targets
    if facing is not None:
        front = t.normal @ facing > 0
        t = type("Front", (), {"xyz": t.xyz[front]})
        compared = compared[front]
    for mesh, fill, edge in _meshes(design):
        ax.add_collection3d(Poly3DCollection(np.asarray(mesh.triangles), facecolors=fill, edgecolors="none",
                                             alpha=0.35))
        ax.add_collection3d(Line3DCollection(feature_edges(mesh), colors=edge, linewidths=0.8))
    ax.scatter(*t.xyz[~compared].T, s=0.6 * size, color="0.5", depthshade=False,
               label=f"target, not compared ({int((~compared).sum())})")
    ax.scatter(*t.xyz[compared].T, s=size, color="tab:blue", depthshade=False,
               label=f"target in the comparison ({int(compared.sum())})")


def _equal_3d(ax, lo, hi, units, elev, azim):
    """Limits lo..hi on the three axes at one scale, the view, labelled axes."""
    span = np.maximum(hi - lo, 1e-3 * max(float((hi - lo).max()), 1e-9))
    ax.set_xlim(lo[0], lo[0] + span[0])
    ax.set_ylim(lo[1], lo[1] + span[1])
    ax.set_zlim(lo[2], lo[2] + span[2])
    ax.set_box_aspect(tuple(span), zoom=0.85)  # a tuple: matplotlib scales an array in place
    ax.view_init(elev=elev, azim=azim)
    ax.tick_params(labelsize=FONT - 1, pad=0)
    for axis, name in ((ax.xaxis, "X"), (ax.yaxis, "Y"), (ax.zaxis, "Z")):
        axis.set_major_locator(MaxNLocator(4))
        axis.set_label_text(name + units, fontsize=FONT)
        axis.labelpad = 2


def network_3d(design, compared=None, elev: float = 22.0, azim: float = -60.0):
    """Three 3-D panels at one scale on all axes each: the whole network (object, targets
    and the stations as camera frusta with their labels), then the object alone from two
    opposite sides with the targets that face the viewer: faces light, edges grey,
    obstructions darker, targets as dots (blue: in the truth comparison, grey: not)."""
    t = design.targets
    compared = np.zeros(len(t.ids), bool) if compared is None else np.asarray(compared, bool)
    X0 = np.array([s.X0 for s in design.stations]).reshape(-1, 3)
    scene = np.concatenate([X0, t.xyz, design.object_mesh.bounds])
    fr = _frusta(design, 0.12 * float(np.ptp(scene, axis=0).max()))
    allp = np.concatenate([scene, fr.reshape(-1, 3)])
    obj = np.concatenate([t.xyz, design.object_mesh.bounds])
    pad = 0.06 * float(np.ptp(obj, axis=0).max())
    units = f" [{design.units}]" if design.units else ""
    fig = _new_figure((FIGURE_WIDTH, 4.0))
    grid = fig.add_gridspec(1, 3, width_ratios=(1.5, 1, 1))
    ax = fig.add_subplot(grid[0], projection="3d")
    _object_3d(ax, design, compared, size=3.0)
    ax.add_collection3d(Line3DCollection(fr, colors="tab:red", linewidths=0.8, label="station (frustum)"))
    for st in design.stations:  # one label per station
        ax.text(*st.X0, f" {st.label}", fontsize=FONT - 1, color="tab:red")
    _equal_3d(ax, allp.min(axis=0), allp.max(axis=0), units, elev, azim)
    ax.set_title("the network", fontsize=FONT)
    fig.legend(loc="outside lower center", ncol=3, fontsize=FONT, frameon=False)
    for p, az in enumerate((azim, azim + 180.0)):  # the object from two sides
        ax = fig.add_subplot(grid[p + 1], projection="3d")
        el, a = np.radians(elev), np.radians(az)
        _object_3d(ax, design, compared, facing=np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a),
                                                          np.sin(el)]))
        _equal_3d(ax, obj.min(axis=0) - pad, obj.max(axis=0) + pad, units, elev, az)
        ax.set_title(f"the object from azimuth {az:g}°", fontsize=FONT)
    return fig


# -- reliability ----------------------------------------------------------------------
def reliability_histograms(redundancy: np.ndarray, mdb_px: np.ndarray | None = None):
    """Histograms of the redundancy numbers of the image coordinates (x and y, 0 to 1,
    with the 0.1 line below which a blunder hardly shows in its residual) and, when
    given, of their minimal detectable biases in pixels."""
    cols = 2 if mdb_px is not None else 1
    fig = _new_figure((FIGURE_WIDTH * cols / 2, 3.2))
    ax = fig.add_subplot(1, cols, 1)
    ax.hist([redundancy[:, 0], redundancy[:, 1]], bins=np.linspace(0, 1, 26), label=["x", "y"])
    ax.axvline(0.1, color="tab:red", ls="--", lw=0.8, label="0.1")
    ax.set_xlabel("redundancy number [-]", fontsize=FONT)
    ax.set_ylabel("observations [count]", fontsize=FONT)
    ax.tick_params(labelsize=FONT)
    ax.legend(fontsize=FONT)
    if mdb_px is not None:
        ax = fig.add_subplot(1, cols, 2)
        finite = mdb_px[np.isfinite(mdb_px).all(axis=1)]
        ax.hist([finite[:, 0], finite[:, 1]], bins=25, label=["x", "y"])
        ax.set_xlabel("minimal detectable bias [px]", fontsize=FONT)
        ax.set_ylabel("observations [count]", fontsize=FONT)
        ax.tick_params(labelsize=FONT)
        ax.legend(fontsize=FONT)
    return fig
