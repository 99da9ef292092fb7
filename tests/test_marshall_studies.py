"""The reconstructed Marshall (1989) studies in studies/marshall/ (docs/marshall-tables.md):
every study loads and analyses, and the qualitative conclusions Marshall draws
from his tables 8.2-8.5, 9.2, 9.3, 9.8 and 10.2-10.5 hold between our configurations.

Only our configurations are compared with each other; Marshall's published numbers
enter only as the ordering of table 8.2's rows."""

from functools import cache
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import spearmanr

from kembla.adjust.design.design_file import load_design
from kembla.adjust.design.preanalysis import analyse

STUDIES = Path(__file__).resolve().parents[1] / "studies" / "marshall"
FILES = sorted(STUDIES.glob("*.toml"))


@cache
def run(name: str):
    """(summary, design) of one study, analysed once per test session."""
    design = load_design(STUDIES / name)
    return analyse(design).summary, design


def summary_of(name):
    return run(name)[0]


def sigma_c(name):
    return summary_of(name)["sigma_c_mm"]


def ranges_all_points(s):
    """ΔσXY, ΔσZ over every coordinate of every point, held ones at σ = 0 (Marshall's
    eq. 6.27 "for all points i"); kembla's range_*_mm leave held coordinates out."""
    sig = np.array([[p["sigma_x_mm"], p["sigma_y_mm"], p["sigma_z_mm"]] for p in s["points"]])
    return np.ptp(sig[:, :2]), np.ptp(sig[:, 2])


def test_there_is_a_study_per_published_row():
    names = {p.name for p in FILES}
    assert len(names) >= 40
    assert {f"table8.2-row{r:02d}.toml" for r in range(1, 13)} <= names
    assert {f"table9.3-m{m}.toml" for m in (2, 3, 4, 5)} <= names
    assert {"table10.4-free-all.toml", "table10.4-fixed-21-52-24z.toml"} <= names


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_study_loads_and_analyses(path):
    s, _design = run(path.name)
    # SIMPAC's assumption, kept in every study: every point on every photograph
    assert s["n_targets_adjusted"] == s["n_targets"]
    assert s["n_observations"] == s["n_stations"] * s["n_targets"]
    for k in ("sigma_c_mm", "sigma_xy_mm", "sigma_z_mm", "q"):
        assert np.isfinite(s[k]) and s[k] > 0
    assert np.isfinite(s["limiting"]["sigma_c_mm"])
    assert 0.5 < s["sigma0_simulated"] < 1.5


# ------------------------------------------------------------------ chapter 9
def test_precision_improves_with_stations_most_from_two_to_three():
    """Table 9.3: σc falls as stations are added, by ~30 % from 2 to 3, ~10 % from 4 to 5."""
    s = [sigma_c(f"table9.3-m{m}.toml") for m in (2, 3, 4, 5)]
    assert s[0] > s[1] > s[2] > s[3]
    gain = [1 - s[k + 1] / s[k] for k in range(3)]
    assert gain[0] > gain[1] > gain[2] > 0
    assert gain[0] > 2 * gain[2]
    # roughly the √m law Marshall quotes from Fraser (1984)
    assert s[0] / s[3] == pytest.approx(np.sqrt(5 / 2), rel=0.15)


def test_imaging_geometry_of_table_9_2():
    names = ["table9.2-1-normal.toml", "table9.2-2-normal-convergent.toml", "table9.2-3-convergent-80.toml",
             "table9.2-4-convergent-120.toml", "table9.2-5-convergent-160.toml"]
    s = [summary_of(n) for n in names]
    xy = np.array([r["sigma_xy_mm"] for r in s])
    z = np.array([r["sigma_z_mm"] for r in s])
    c = np.array([r["sigma_c_mm"] for r in s])
    dz = np.array([r["range_z_mm"] for r in s])
    dxy = np.array([r["range_xy_mm"] for r in s])
    # the normal network is the weakest, with depth (Z) about 50 % or more worse than planimetry
    assert np.argmax(c) == 0
    assert z[0] / xy[0] > 1.5
    # adding two convergent photographs to the normal pair mainly helps Z
    assert 1 - z[1] / z[0] > 0.2
    assert 1 - z[1] / z[0] > 2 * (1 - xy[1] / xy[0])
    # 120° is the most nearly isotropic configuration
    assert np.argmin(np.abs(np.log(xy / z))) == 3
    # Z precision and Z homogeneity improve as the convergence angle grows
    assert z[2] > z[3] > z[4]
    assert dz[2] > dz[3] > dz[4]
    # 160° gives the most homogeneous result overall (largest range the smallest)
    assert np.argmin(np.maximum(dxy, dz)) == 4
    # convergent networks beat the normal one
    assert max(c[2:]) < c[0]


def test_lep_optimistic_against_tep_and_close_to_the_free_network():
    """Table 9.8: LEP underestimates TEP's σc by ~50 % on a good base; LEP ≈ IC (a few %)."""
    for tep, ic in (("table9.8-1-tep.toml", "table9.3-m4.toml"), ("table9.8-2-tep.toml", "table9.3-m3.toml")):
        lep = summary_of(tep)["limiting"]["sigma_c_mm"]
        assert 1.3 < sigma_c(tep) / lep < 1.9
        assert lep == pytest.approx(sigma_c(ic), rel=0.05)
        assert summary_of(tep)["free_network"]["sigma_c_mm"] == pytest.approx(sigma_c(ic), rel=1e-6)
        # LEP's precision is the free network's, its homogeneity is not
        assert summary_of(tep)["limiting"]["range_xy_mm"] > summary_of(ic)["range_xy_mm"]
    # LEP ignores the datum, TEP does not: the poor base 3,2,12 against the good 3,19,21
    good, poor = summary_of("table9.8-1-tep.toml"), summary_of("table9.8-1-tep-poor-base.toml")
    assert poor["sigma_c_mm"] / good["sigma_c_mm"] > 1.5
    assert poor["limiting"]["sigma_c_mm"] == pytest.approx(good["limiting"]["sigma_c_mm"], rel=0.1)


def test_strong_networks_have_q_between_half_and_one_and_a_half():
    for n in ("table9.3-m3.toml", "table9.3-m4.toml", "table9.3-m5.toml", "table9.2-4-convergent-120.toml",
              "table8.5-row25.toml", "table10.4-free-all.toml"):
        assert 0.5 <= summary_of(n)["q"] <= 1.5, n


# ------------------------------------------------------------------ chapter 8
# Marshall's σc of table 8.2, rows 1-12 (used only for the ordering)
MARSHALL_82 = [2.59, 2.84, 3.06, 3.13, 3.17, 3.24, 3.51, 3.55, 3.61, 4.02, 4.62, 6.41]


def test_zero_variance_base_ordering_of_table_8_2():
    s = np.array([sigma_c(f"table8.2-row{r:02d}.toml") for r in range(1, 13)])
    assert np.argmin(s) == 0          # 9,13,10: large triangle through the centroid
    assert np.argmax(s) == 11         # 6,5,7: small triangle far from the centroid
    assert s[11] > 2 * s[0]
    assert s[:6].mean() < s[6:].mean()  # rows 1-6 acceptable, 7-12 poor
    assert spearmanr(s, MARSHALL_82)[0] > 0.9


def test_free_network_gives_the_best_precision_and_homogeneity():
    free = summary_of("table8.5-row25.toml")
    others = [p.name for p in FILES if p.name.startswith("table8.") and p.name != "table8.5-row25.toml"]
    assert free["sigma_c_mm"] < min(sigma_c(n) for n in others)
    for r in range(1, 13):  # against every zero-variance base, in both ranges
        s = summary_of(f"table8.2-row{r:02d}.toml")
        assert free["range_xy_mm"] < s["range_xy_mm"] and free["range_z_mm"] < s["range_z_mm"]


def test_lep_is_datum_independent_and_close_to_the_free_network():
    free = sigma_c("table8.5-row25.toml")
    lep = [summary_of(p.name)["limiting"]["sigma_c_mm"] for p in FILES if p.name.startswith("table8.")]
    assert max(lep) / min(lep) < 1.05
    assert np.all(np.abs(np.array(lep) / free - 1) < 0.05)


def test_inner_constraints_over_a_subset():
    """Table 8.5 row 28: the three datum points are better than the full free network's
    mean, the network as a whole is worse."""
    full, sub = summary_of("table8.5-row25.toml"), summary_of("table8.5-row28.toml")
    assert sub["subsets"]["datum_points"]["sigma_c_mm"] < full["sigma_c_mm"]
    assert sub["sigma_c_mm"] > full["sigma_c_mm"]
    assert sub["range_z_mm"] > full["range_z_mm"]


def test_loose_priors_on_many_points_homogeneous_but_not_precise():
    """Table 8.4 rows 20, 21: loose weights on many points give homogeneous precision,
    not better precision than the best zero-variance base (row 1)."""
    best = summary_of("table8.2-row01.toml")
    bxy, bz = ranges_all_points(best)
    for n in ("table8.4-row20.toml", "table8.4-row21.toml"):
        s = summary_of(n)
        assert s["sigma_c_mm"] > best["sigma_c_mm"]
        assert s["range_xy_mm"] < bxy and s["range_z_mm"] < bz
        assert s["range_z_mm"] < best["range_z_mm"]


def test_excess_weighted_control_does_not_improve_on_the_best_minimal_base():
    best = sigma_c("table8.2-row01.toml")
    for n in ("table8.4-row22.toml", "table8.4-row23.toml", "table8.3-row15-as-3mm.toml"):
        assert sigma_c(n) > best


# ------------------------------------------------------------------ chapter 10
ORIG = ["table10.2-fixed-21-23-24z.toml", "table10.2-fixed-21-24-22z.toml", "table10.2-fixed-22-23-21z.toml",
        "table10.2-weighted-21-24.toml"]


def test_coal_loader_datum_choice():
    """Tables 10.2/10.3: the free network is best, inner constraints over the control
    points next, and every datum on the control (minimal or weighted) worse still; the
    weighted over-constraint does not improve on the minimal one."""
    free, free_c = sigma_c("table10.2-free-all.toml"), sigma_c("table10.2-free-21-24.toml")
    assert free < free_c < min(sigma_c(n) for n in ORIG)

    def ax(n):
        return summary_of(n)["subsets"]["axles"]["sigma_c_mm"]

    assert ax("table10.2-free-all.toml") < ax("table10.2-free-21-24.toml") < min(ax(n) for n in ORIG)
    assert sigma_c("table10.2-weighted-21-24.toml") > 0.95 * sigma_c("table10.2-fixed-21-23-24z.toml")


def test_coal_loader_original_network_is_weak_in_y():
    """The normal network resolves Y (the viewing direction) worst, for every datum, and
    the worst axles are the top ones, farthest from the control at the base."""
    axles = {"40", "41", "42", "44", "45", "47", "48", "49"}
    for n in ["table10.2-free-all.toml", "table10.2-free-21-24.toml"] + ORIG:
        mx, my, mz = summary_of(n)["subsets"]["axles"]["max_sigma_mm"]
        assert my > mx and my > mz, n
        pts = [p for p in summary_of(n)["points"] if p["id"] in axles]
        worst = max(pts, key=lambda p: p["sigma_x_mm"] ** 2 + p["sigma_y_mm"] ** 2 + p["sigma_z_mm"] ** 2)
        assert worst["id"] in {"47", "48", "49"}, n


def test_redesign_improves_the_axles():
    """Tables 10.4/10.5: four convergent stations beat the five normal ones on the axles,
    in precision, in Y and in homogeneity, for the free network and for a fixed datum."""
    o, r = summary_of("table10.2-free-all.toml")["subsets"]["axles"], summary_of("table10.4-free-all.toml")["subsets"]["axles"]
    assert r["sigma_c_mm"] < 0.8 * o["sigma_c_mm"]
    assert r["max_sigma_mm"][1] < o["max_sigma_mm"][1]
    assert r["range_xy_mm"] < o["range_xy_mm"]
    of = summary_of("table10.2-fixed-21-23-24z.toml")["subsets"]["axles"]
    rf = summary_of("table10.4-fixed-21-52-24z.toml")["subsets"]["axles"]
    assert rf["sigma_c_mm"] < of["sigma_c_mm"]
    # and even against the wide-base variant of the original network
    assert r["sigma_c_mm"] < summary_of("table10.2-free-all-wide-base.toml")["subsets"]["axles"]["sigma_c_mm"]
    # the free network is the best datum for the redesign too
    assert sigma_c("table10.4-free-all.toml") < sigma_c("table10.4-fixed-21-52-24z.toml")
