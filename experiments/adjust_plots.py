"""Pictures of an adjustment for ``kembla adjust --pictures``.

* ``residuals.png``: the image residuals of every photograph drawn together on the image
  format (pixels, v down), as vectors magnified by one common factor, coloured by the
  larger |w| of the two coordinates; the rejected observations as red crosses at their
  measured positions. A pattern that repeats across the format (a swirl, a radial
  spread) is an unmodelled systematic error; a few long vectors are blunders.
* ``variance_components.png`` (with ``[variance_components]``): the point sigma factors
  at the points' positions on their best-fitting plane, and the factors of the other
  groupings (images, cameras) as bars.

Built on :class:`matplotlib.figure.Figure` (no pyplot); every file is written under a
temporary name and moved into place (``experiments.design_plots._save``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.colors import LogNorm, Normalize
from matplotlib.patches import Rectangle
from matplotlib.ticker import FormatStrFormatter, NullFormatter

from kembla.adjust.results_files import image_residuals_px

from .design_plots import _new_figure, _save


def residual_scale(v_px: np.ndarray, format_px: float, fraction: float = 0.04) -> float:
    """The magnification that draws the 95th percentile residual at ``fraction`` of
    the format's larger side."""
    q = float(np.percentile(np.linalg.norm(v_px, axis=1), 95)) if len(v_px) else 0.0
    return fraction * format_px / q if q > 0 else 1.0


def draw_residuals(sol, rel=None, rejected=()):
    """``residuals.png`` (module docstring)."""
    net = sol.net
    v = image_residuals_px(sol)
    cam = net.cameras[0].camera
    W, H = cam.width_px, cam.height_px
    k = residual_scale(v, max(W, H))
    w = rel.statistic().max(axis=1) if rel is not None else np.linalg.norm(sol.lin.image["e"], axis=1)
    fig = _new_figure((8.5, 8.5 * H / W + 0.9))
    ax = fig.add_subplot(1, 1, 1)
    ax.add_patch(Rectangle((0, 0), W, H, fill=False, edgecolor="0.5", linewidth=0.8))
    crit = rel.w_critical if rel is not None else 3.29
    q = ax.quiver(net.obs_uv[:, 0], net.obs_uv[:, 1], v[:, 0] * k, v[:, 1] * k, w,
                  norm=Normalize(0, max(crit, float(w.max()) if len(w) else crit)), cmap="viridis",
                  angles="xy", scale_units="xy", scale=1, width=0.0018)
    fig.colorbar(q, ax=ax, shrink=0.8, label="|w| (larger coordinate)" if rel is not None else "normalised residual")
    if rejected:
        ax.plot([r.x_px for r in rejected], [r.y_px for r in rejected], "x", color="red", markersize=7,
                label=f"rejected ({len(rejected)})")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlim(-0.02 * W, 1.02 * W)
    ax.set_ylim(1.02 * H, -0.02 * H)   # v down
    ax.set_aspect("equal")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    ref = float(np.percentile(np.linalg.norm(v, axis=1), 95)) if len(v) else 0.0
    ax.set_title(f"image residuals of {net.n_images} images, magnified {k:.0f}x "
                 f"(95 % are below {ref:.3f} px)", fontsize=10)
    return fig


def plane_coordinates(xyz: np.ndarray) -> np.ndarray:
    """(n, 2) coordinates of the points on their best-fitting plane (the two largest
    principal axes)."""
    c = xyz - xyz.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    return c @ vt[:2].T


def draw_components(sol, comp):
    """``variance_components.png`` (module docstring)."""
    net = sol.net
    others = [g for g in comp.by if g != "point"]
    fig = _new_figure((11, 4.6))
    cols = (1 if "point" in comp.by else 0) + len(others)
    n = 0
    if "point" in comp.by:
        n += 1
        ax = fig.add_subplot(1, cols, n)
        where = {p: i for i, p in enumerate(net.point_ids)}
        idx = np.array([where[p] for p in comp.labels["point"] if p in where], int)
        fac = np.array([np.sqrt(f) for p, f in zip(comp.labels["point"], comp.factors["point"]) if p in where])
        uv = plane_coordinates(sol.state.xyz)[idx]
        lo, hi = max(fac.min(), 1e-3), max(fac.max(), fac.min() * 1.01)
        sc = ax.scatter(uv[:, 0], uv[:, 1], c=fac, s=40, cmap="magma_r", norm=LogNorm(lo, hi))
        ticks = [t for t in (0.1, 0.2, 0.3, 0.5, 0.7, 1, 1.5, 2, 3, 5, 7, 10, 20, 50) if lo <= t <= hi]
        cb = fig.colorbar(sc, ax=ax, label="sigma factor of the point", ticks=ticks or None)
        cb.ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
        cb.ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_aspect("equal")
        ax.set_title("point sigma factors on the points' plane", fontsize=10)
        ax.set_xlabel("first principal axis")
        ax.set_ylabel("second principal axis")
    for g in others:
        n += 1
        ax = fig.add_subplot(1, cols, n)
        s = np.sqrt(comp.factors[g])
        ax.bar(np.arange(len(s)), s, color=np.where(comp.estimated[g], "tab:blue", "0.7"))
        ax.axhline(1.0, color="0.3", linewidth=0.8)
        ax.set_xticks(np.arange(len(s)), [str(x) for x in comp.labels[g]], rotation=90, fontsize=7)
        ax.set_ylabel("sigma factor")
        ax.set_title(f"{g} sigma factors (grey: not estimated)", fontsize=10)
    return fig


def draw_all(sol, out, rel=None, rejected=(), comp=None) -> list[Path]:
    """Write the pictures into ``out``; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [_save(draw_residuals(sol, rel, rejected), out / "residuals.png")]
    if comp is not None:
        paths.append(_save(draw_components(sol, comp), out / "variance_components.png"))
    return paths
