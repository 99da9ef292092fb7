"""Figures of the verification report (``experiments.report``), each a matplotlib
:class:`~matplotlib.figure.Figure` on the Agg canvas (no pyplot state), every axis
labelled with its unit.

* :func:`coverage` — targets found, identified and expected per image;
* :func:`residuals_in_format` — the adjustment's image residuals per image, exaggerated,
  at their position in the format;
* :func:`errors_against_ellipses` — true point errors (after the alignment) against the
  predicted 95 % error ellipses, plan and elevation, one common exaggeration;
* :func:`sigma_against_error` — predicted sigma against achieved error per coordinate,
  with the 1:1 and 1.96:1 lines;
* :func:`distortion_curves` — true and estimated radial and decentring distortion along
  the format diagonal with the estimate's 95 % band (linear propagation of the
  interior-orientation covariance through ``adjust.camera.correction``);
* :func:`nees_histogram` — per-point NEES against χ²(3), and the Monte Carlo's per-draw
  mean NEES and variance ratios when there are draws.
"""

from __future__ import annotations

import numpy as np
from matplotlib.collections import EllipseCollection, LineCollection
from scipy import stats

from adjust.camera import IO_NAMES, correction

from .design_plots import _new_figure

CHI2_95_2D = float(stats.chi2.ppf(0.95, 2))


def coverage(image_ids, measurement: dict, expected: dict | None = None):
    fig = _new_figure((7.5, 3.2))
    ax = fig.add_subplot()
    x = np.arange(len(image_ids))
    found = [measurement[i].get("found", 0) for i in image_ids]
    matched = [measurement[i].get("matched", 0) for i in image_ids]
    ax.bar(x - 0.2, found, 0.4, label="blobs found", color="0.7")
    ax.bar(x + 0.2, matched, 0.4, label="identified", color="tab:blue")
    if expected:
        ax.plot(x, [expected.get(i, 0) for i in image_ids], "k_", markersize=18, mew=2, label="visible (design)")
    ax.set_xticks(x, image_ids, rotation=45, fontsize=8)
    ax.set_xlabel("image")
    ax.set_ylabel("targets [count]")
    ax.set_title("coverage per image", fontsize=10)
    ax.set_ylim(0, 1.25 * max(max(found, default=1), 1))
    ax.legend(fontsize=8, ncol=3, loc="upper center")
    return fig


def residuals_in_format(image_ids, obs_image, obs_uv, v_px, width, height):
    """One panel per image (up to 12): residual vectors at the measured positions."""
    n = min(len(image_ids), 12)
    cols = min(4, n)
    rows = int(np.ceil(n / cols))
    scale_px = max(width, height) * 0.04
    rms = float(np.sqrt(np.nanmean(v_px**2)))
    k = scale_px / max(3 * rms, 1e-12)  # 3 rms drawn as 4 % of the format
    fig = _new_figure((3.0 * cols, 2.4 * rows + 0.6))
    for j in range(n):
        ax = fig.add_subplot(rows, cols, j + 1)
        sel = obs_image == j
        uv, v = obs_uv[sel], v_px[sel]
        seg = np.stack([uv, uv + k * v], axis=1)
        ax.add_collection(LineCollection(seg, colors="tab:red", linewidths=0.8))
        ax.plot(uv[:, 0], uv[:, 1], ".", ms=1.5, color="k")
        ax.set_xlim(0, width)
        ax.set_ylim(height, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{image_ids[j]}: rms {np.sqrt(np.mean(v**2)) if len(v) else np.nan:.3f} px", fontsize=8)
        ax.tick_params(labelsize=6)
        if j % cols == 0:
            ax.set_ylabel("v [px]", fontsize=7)
        if j >= n - cols:
            ax.set_xlabel("u [px]", fontsize=7)
    fig.suptitle(f"image residuals, exaggerated {k:.0f}x (a bar of 4 % of the format = {3 * rms:.3f} px)",
                 fontsize=10)
    return fig


def _ellipse_params(C2):
    w, V = np.linalg.eigh(C2)
    ang = np.degrees(np.arctan2(V[:, 1, 1], V[:, 0, 1]))
    return np.sqrt(np.maximum(w[:, 1], 0)), np.sqrt(np.maximum(w[:, 0], 0)), ang


def errors_against_ellipses(truth_xyz, errors, cov, units: str, mm: float):
    """Plan (X, Y) and elevation (X, Z): error vectors and 95 % ellipses, one factor."""
    fig = _new_figure((11, 5))
    extent = float(np.ptp(truth_xyz, axis=0).max())
    big = max(float(np.sqrt(np.max(np.linalg.eigvalsh(cov)))) * np.sqrt(CHI2_95_2D),
              float(np.abs(errors).max()), 1e-15)
    k = 0.06 * extent / big
    for p, (a, b) in enumerate(((0, 1), (0, 2))):
        ax = fig.add_subplot(1, 2, p + 1)
        C2 = cov[:, [a, b]][:, :, [a, b]]
        major, minor, ang = _ellipse_params(C2)
        s = np.sqrt(CHI2_95_2D) * k
        ec = EllipseCollection(2 * s * major, 2 * s * minor, ang, units="xy", offsets=truth_xyz[:, [a, b]],
                               offset_transform=ax.transData, facecolors="none", edgecolors="tab:blue",
                               linewidths=0.6)
        ax.add_collection(ec)
        seg = np.stack([truth_xyz[:, [a, b]], truth_xyz[:, [a, b]] + k * errors[:, [a, b]]], axis=1)
        ax.add_collection(LineCollection(seg, colors="tab:red", linewidths=0.9))
        ax.plot(truth_xyz[:, a], truth_xyz[:, b], ".", ms=2, color="k")
        ax.autoscale_view()
        ax.set_aspect("equal")
        ax.set_xlabel(f"{'XYZ'[a]} [{units}]")
        ax.set_ylabel(f"{'XYZ'[b]} [{units}]")
        ax.set_title(f"{'plan' if b == 1 else 'elevation'}: true errors (red) and predicted 95 % ellipses (blue)",
                     fontsize=9)
    fig.suptitle(f"exaggerated {k:.0f}x; largest drawn {big * mm:.3g} mm", fontsize=10)
    return fig


def sigma_against_error(errors, cov, mm: float):
    fig = _new_figure((11, 3.8))
    sig = np.sqrt(np.einsum("kii->ki", cov)) * mm
    e = np.abs(errors) * mm
    top = float(max(sig.max(), e.max())) * 1.1
    for a in range(3):
        ax = fig.add_subplot(1, 3, a + 1)
        ax.plot(sig[:, a], e[:, a], ".", ms=3, alpha=0.7)
        ax.plot([0, top], [0, top], "k-", lw=0.8, label="1:1")
        ax.plot([0, top], [0, 1.96 * top], "k--", lw=0.8, label="1.96:1 (95 %)")
        inside = float(np.mean(e[:, a] <= 1.96 * sig[:, a]))
        ax.set_xlim(0, top)
        ax.set_ylim(0, top)
        ax.set_xlabel(f"predicted sigma {'XYZ'[a]} [mm]")
        ax.set_ylabel(f"|achieved error {'XYZ'[a]}| [mm]")
        ax.set_title(f"{'XYZ'[a]}: {100 * inside:.1f} % within 1.96 sigma", fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
    return fig


def distortion_curves(truth_io: dict, io_estimate: np.ndarray, io_cov: np.ndarray, io_index: np.ndarray,
                      half_diagonal_mm: float):
    """The radial part of Δ (its component along the radius) and the x component of
    the decentring part, along the format diagonal (x̄ = ȳ = r/√2), true and estimated,
    with the estimate's 95 % band."""
    r = np.linspace(0.0, half_diagonal_mm, 120)
    xb = yb = r / np.sqrt(2)

    def parts(io):
        p = dict(zip(IO_NAMES, io))
        rad = correction(xb, yb, p["K1"], p["K2"], p["K3"], 0, 0, 0, 0)
        dec = correction(xb, yb, 0, 0, 0, p["P1"], p["P2"], 0, 0)
        # radial: the component along the radius; decentring: its x component; signed, µm
        return (rad[0] * xb + rad[1] * yb) / np.maximum(r, 1e-12) * 1000, dec[0] * 1000
    truth = np.array([truth_io[n] for n in IO_NAMES])
    t_rad, t_dec = parts(truth)
    e_rad, e_dec = parts(io_estimate)
    # linear propagation: numerical Jacobian of both curves to the free parameters
    free = np.flatnonzero(io_index >= 0)
    J_rad, J_dec = np.zeros((len(r), len(free))), np.zeros((len(r), len(free)))
    for q, k in enumerate(free):  # a loop over the (at most ten) interior parameters
        h = 1e-6 * max(abs(io_estimate[k]), 1e-6)
        d = io_estimate.copy()
        d[k] += h
        pr, pd = parts(d)
        J_rad[:, q], J_dec[:, q] = (pr - e_rad) / h, (pd - e_dec) / h
    C = io_cov[np.ix_(io_index[free], io_index[free])]
    s_rad = np.sqrt(np.maximum(np.einsum("ip,pq,iq->i", J_rad, C, J_rad), 0))
    s_dec = np.sqrt(np.maximum(np.einsum("ip,pq,iq->i", J_dec, C, J_dec), 0))
    fig = _new_figure((11, 3.8))
    for p, (name, t, e, s) in enumerate((("radial (K1 K2 K3)", t_rad, e_rad, s_rad),
                                          ("decentring (P1 P2), x component", t_dec, e_dec, s_dec))):
        ax = fig.add_subplot(1, 2, p + 1)
        ax.fill_between(r, e - 1.96 * s, e + 1.96 * s, color="tab:blue", alpha=0.25, label="estimate, 95 % band")
        ax.plot(r, e, color="tab:blue", label="estimate")
        ax.plot(r, t, "k--", label="truth")
        ax.set_xlabel("radial distance along the diagonal [mm]")
        ax.set_ylabel("distortion [µm]")
        ax.set_title(name, fontsize=9)
        ax.legend(fontsize=7)
    return fig


def nees_histogram(nees, mc: dict | None = None):
    cols = 3 if mc else 1
    fig = _new_figure((4.2 * cols, 3.6))
    ax = fig.add_subplot(1, cols, 1)
    top = max(float(np.percentile(nees, 99.5)), stats.chi2.ppf(0.995, 3))
    bins = np.linspace(0, top, 30)
    ax.hist(np.minimum(nees, top), bins=bins, density=True, color="0.6", label="per-point NEES")
    x = np.linspace(0, top, 200)
    ax.plot(x, stats.chi2.pdf(x, 3), "k-", label="χ²(3)")
    ax.axvline(stats.chi2.ppf(0.95, 3), color="tab:red", ls="--", lw=0.8, label="95 % point")
    ax.set_xlabel("NEES eᵀΣ⁻¹e [-]")
    ax.set_ylabel("density [-]")
    ax.set_title(f"this run: mean {np.mean(nees):.2f} (expected 3)", fontsize=9)
    ax.legend(fontsize=7)
    if mc:
        s = mc["summary"]
        ax = fig.add_subplot(1, cols, 2)
        m = np.array(s["mean_nees_per_draw"])
        ax.hist(m, bins=max(5, len(m) // 3), color="tab:blue", alpha=0.7)
        ax.axvline(3.0, color="k", lw=0.8, label="expected 3")
        ax.set_xlabel("mean NEES of a draw [-]")
        ax.set_ylabel("draws [count]")
        ax.set_title(f"{s['draws']} draws: mean {s['mean_nees']:.2f}", fontsize=9)
        ax.legend(fontsize=7)
        ax = fig.add_subplot(1, cols, 3)
        ratio = [s["variance_ratio"][a] for a in "xyz"]
        ax.bar(["X", "Y", "Z"], ratio, color="tab:green")
        ax.axhspan(0.8, 1.25, color="0.9", zorder=0, label="0.8-1.25")
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xlabel("coordinate")
        ax.set_ylabel("empirical / predicted variance [-]")
        ax.set_title("Monte Carlo variance ratio", fontsize=9)
        ax.legend(fontsize=7)
    return fig
