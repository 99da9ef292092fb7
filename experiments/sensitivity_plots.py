"""``sensitivity.png`` of ``kembla design`` (with ``[[deformation]]``): the minimum
detectable deformation d_min = a_min g of every model (Marshall 1989 eq. 6.33) as arrows
on the points it moves, in plan (XY) and elevation (XZ) over the object's outline, all
arrows exaggerated by one common factor so that the longest is about 8 % of the object's
extent (docs/deformation.md)."""

from __future__ import annotations

import numpy as np

from kembla.adjust.units import mm_per_unit

from .design_plots import _draw_outline, _extent, _new_figure, _units

ARROW_FRACTION = 0.08   # the longest exaggerated arrow, as a fraction of the object's extent
PANELS = (("XY", (0, 1)), ("XZ", (0, 2)))


def arrow_data(design, result) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Per detectable model (name, points (k, 3) in object units, d_min (k, 3) in mm)
    of the moved points, from the pre-analysis summary."""
    index = {str(i): k for k, i in enumerate(result.net.point_ids)}
    out = []
    for m in result.summary["sensitivity"]["models"]:
        if not m["detectable"]:
            continue
        k = np.array([index[p["id"]] for p in m["points"]], dtype=int)
        out.append((m["name"], result.truth.xyz[k], np.array([p["d_min_mm"] for p in m["points"]], float)))
    return out


def exaggeration(arrows, extent: float, mm: float) -> float:
    """The common factor that draws the longest d_min (mm) as ARROW_FRACTION of the extent."""
    longest = max((float(np.linalg.norm(d, axis=1).max()) for _, _, d in arrows), default=0.0) / mm
    return ARROW_FRACTION * extent / longest if longest > 0 else 1.0


def draw_sensitivity(design, result):
    """Plan above elevation: the targets, and each model's d_min arrows (one colour per
    model, exaggerated by one factor)."""
    arrows = arrow_data(design, result)
    mm = mm_per_unit(design.units)
    k = exaggeration(arrows, _extent(design), mm)
    span = np.ptp(np.concatenate([design.object_mesh.bounds, result.truth.xyz]), axis=0) + 1e-9 * _extent(design)
    fig = _new_figure((8.0, min(8.0 * (span[1] + span[2]) / span[0], 9.0) + 1.9))
    axes = fig.subplots(2, 1, sharex=True, height_ratios=[span[1], span[2]])
    xyz = result.truth.xyz
    colours = [f"C{j % 10}" for j in range(len(arrows))]
    for ax, (plane, idx) in zip(axes, PANELS):
        _draw_outline(ax, design, idx)
        ax.plot(xyz[:, idx[0]], xyz[:, idx[1]], "k.", ms=2, zorder=3)
        for (name, p, d), colour in zip(arrows, colours):
            ax.quiver(p[:, idx[0]], p[:, idx[1]], k * d[:, idx[0]] / mm, k * d[:, idx[1]] / mm, angles="xy",
                      scale_units="xy", scale=1.0, color=colour, width=0.004, zorder=4, label=name,
                      gid=f"d_min_{plane}_{name}")
        ax.set_aspect("equal")
        ax.set_ylabel(plane[1] + _units(design))
        ax.set_title(f"{'plan' if plane == 'XY' else 'elevation'} ({plane})", fontsize=10)
    axes[0].tick_params(labelbottom=True)
    axes[1].set_xlabel("X" + _units(design))
    if arrows:
        axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(f"{design.name}\nminimum detectable deformation of {len(arrows)} models, arrows × {k:.3g}",
                 fontsize=11)
    return fig
