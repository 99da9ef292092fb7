"""The rendered monitoring study (``experiments.monitoring_study``, docs/deformation.md
"A rendered monitoring study"): two epochs rendered, measured, adjusted and compared,
judged against the deformation epoch 2 was rendered with.

Checked against truth: the targets that moved and by how much are known (k × the
design's d_min), the displacements are compared with them within their 95 % ellipsoids;
the design's prediction against independent formulations (the partition of Ω for one
moved point, k² λ0 at k × d_min)."""

import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from kembla.adjust.congruency import Localisation, PointMovement, partition_reductions, pseudo_inverse
from kembla.adjust.s_transform import s_transform
from kembla.experiments.cli import main
from kembla.experiments.monitoring_truth import expected_outcome, localisation_against_truth

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "monitoring.toml"


def fails(capsys, *args) -> str:
    """Run kembla: exit status 2, one line on stderr and no traceback; the line."""
    rc = main([str(a) for a in args])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def study_copy(folder: Path, old: str = "", new: str = "") -> Path:
    """The shipped study in ``folder``, with ``old`` replaced by ``new`` (once)."""
    text = STUDY.read_text()
    if old:
        assert old in text, old
        text = text.replace(old, new, 1)
    path = folder / "m.toml"
    path.write_text(text)
    return path


# -- the shipped study, end to end ------------------------------------------------------
@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    from kembla.experiments.study import run_study
    out = tmp_path_factory.mktemp("monitoring")
    return run_study(STUDY, out), out


@pytest.mark.slow
def test_the_shipped_study_finds_the_moved_targets_and_flags_no_other(shipped):
    s, out = shipped
    t = s["truth"]
    assert t["moved"] == ["19", "22"] and not t["not_adjusted"]
    assert sorted(t["found"]) == ["19", "22"] and not t["missed"]
    assert t["false_flags"] == [], t["false_flags"]
    assert s["comparison"]["initial_test"]["rejected"] and not s["comparison"]["final_test"]["rejected"]
    for name in ("summary.json", "report.html", "deformation.png", "displacements.csv", "epoch1/summary.json",
                 "epoch2/summary.json", "epoch1/measure/observations.csv", "epoch2/render/truth/targets.csv"):
        assert (out / name).is_file(), name


@pytest.mark.slow
def test_the_shipped_displacements_lie_within_their_ellipsoids_of_the_truth(shipped):
    s, _ = shipped
    m, t = s["model"], s["truth"]
    # the true displacement: k a_min times the model's 1 mm along X
    true = np.array([m["k"] * m["a_min"], 0.0, 0.0])
    assert m["k"] == 2.0
    for r in t["points"]:
        np.testing.assert_allclose(r["true_mm"], true, rtol=1e-12)
        cov = np.diag(np.square(r["sigma_mm"]))
        e = np.subtract(r["estimated_mm"], true)
        assert r["within_95"] and r["quadratic"] <= stats.chi2.ppf(0.95, 3), r
        assert np.all(np.abs(e) < 4 * np.sqrt(np.diag(cov))), r   # each coordinate within 4 sigma too
    assert t["holds"]


@pytest.mark.slow
def test_the_shipped_study_applies_k_squared_lambda0_and_reports_each_epoch(shipped):
    s, _ = shipped
    m, p = s["model"], s["predicted"]
    # λ of the applied deformation by its own pseudo-inverse against a_min's λ0 (eq. 6.33)
    assert p["lambda_global"] == pytest.approx(m["k"] ** 2 * m["lambda0"], rel=1e-6)
    assert p["h"] == m["h"] == s["comparison"]["initial_test"]["h"]
    for e in s["epochs"]:
        assert e["converged"] and e["sigma0"] > 0 and e["image_sigma_px"]["a_posteriori_rms"] > 0
        assert np.isfinite(e["mean_nees"])
    assert [e["render_seed"] for e in s["epochs"]] == [1, 2]


# -- refusals ---------------------------------------------------------------------------
def test_a_bad_monitoring_key_is_refused_in_one_line(tmp_path, capsys):
    path = study_copy(tmp_path, 'model = "plate"  ', 'modle = "plate"  ')
    line = fails(capsys, "study", path, "--out", tmp_path / "out")
    assert line.endswith("m.toml: [monitoring]: unknown field 'modle' (did you mean 'model'?)"), line


def test_a_model_that_is_no_deformation_row_is_refused_naming_the_nearest(tmp_path, capsys):
    path = study_copy(tmp_path, 'model = "plate"  ', 'model = "plates"  ')
    line = fails(capsys, "study", path, "--out", tmp_path / "out")
    assert line.endswith("m.toml: [monitoring] field 'model': unknown deformation 'plates' (did you mean "
                         "'plate'?)"), line


@pytest.mark.parametrize("old, new, words", [
    ("seeds = [1, 2]", "seeds = [3, 3]", "field 'seeds': must be two different seeds"),
    ("k = 2.0", "k = -1.0", "field 'k': must not be negative, got -1.0"),
    ("k = 2.0", "k = 2.0\npatch_reach = 0.4", "field 'patch_reach': must be above 0.5 target diameters"),
    ("k = 2.0", "k = 2.0\nalpha = 0.01", "field 'alpha': 0.01 differs from [sensitivity] alpha 0.001"),
])
def test_bad_monitoring_values_are_refused_in_one_line(tmp_path, capsys, old, new, words):
    line = fails(capsys, "study", study_copy(tmp_path, old, new), "--out", tmp_path / "out")
    assert f"m.toml: [monitoring] {words}" in line, line


def test_the_docs_list_exactly_the_monitoring_fields():
    from kembla.adjust.schema import field_rows
    from kembla.experiments.monitoring_schema import MonitoringSections
    text = (ROOT / "docs" / "deformation.md").read_text()
    section = text[text.index("## A rendered monitoring study"):]
    documented = set(re.findall(r"^\| `(\[monitoring\])` \| `(\w+)` \|", section, re.M))
    assert documented == {(table, key) for table, key, *_ in field_rows(MonitoringSections)}


# -- no deformation ---------------------------------------------------------------------
@pytest.mark.slow
def test_no_deformation_finds_nothing(tmp_path):
    """k = 0 on a cheaper render (4 samples per pixel): the epochs are congruent."""
    from kembla.experiments.study import run_study
    path = study_copy(tmp_path, "k = 2.0", "k = 0.0")
    path.write_text(path.read_text().replace("spp = 16", "spp = 4"))
    s = run_study(path, tmp_path / "out")
    t = s["truth"]
    assert t["moved"] == [] and t["found"] == [] and t["false_flags"] == []
    assert s["comparison"]["moved"] == [] and not s["comparison"]["initial_test"]["rejected"]
    assert s["model"]["applied_max_mm"] == 0.0
    assert s["predicted"]["lambda_global"] == 0.0


# -- the truth and the prediction, on their own -----------------------------------------
def _random_cofactors(rng, n):
    xyz = rng.normal(size=(n, 3))
    A = rng.normal(size=(3 * n, 3 * n))
    Q = A @ A.T / (3 * n) + np.eye(3 * n)
    return xyz, s_transform(np.zeros(3 * n), Q, xyz, np.ones(n, bool), True)[1]


def test_one_moved_point_has_the_global_noncentrality_of_the_partition(rng):
    """With one point moved, Ω of all points is that point's reduction (Niemeier's
    partition: Ω_C = Ω_{C\\j} + d̄ᵀ Q̄⁻¹ d̄, Ω_{C\\j} = 0 where nothing else moved)."""
    n, j = 9, 4
    xyz, Q_dd = _random_cofactors(rng, n)
    u = np.zeros((n, 3))
    u[j] = rng.normal(size=3)
    p = expected_outcome([str(i) for i in range(n)], xyz, Q_dd, u, alpha=0.01, f=np.inf, scale=True)
    d = s_transform(u.reshape(-1), None, xyz, np.ones(n, bool), True)[0]
    reduction = partition_reductions(d, pseudo_inverse(Q_dd)[0])[j]
    assert p["points"][0]["id"] == str(j)
    assert p["points"][0]["lambda"] == pytest.approx(p["lambda_global"], rel=1e-8)
    assert p["points"][0]["lambda"] == pytest.approx(reduction, rel=1e-8)
    # its power: the non-central χ²(3) at α/n, the Bonferroni level of the last point test
    assert p["points"][0]["power"] == pytest.approx(
        stats.ncx2.sf(stats.chi2.ppf(1 - 0.01 / n, 3), 3, reduction), rel=1e-10)


def test_no_movement_predicts_only_the_false_flags(rng):
    xyz, Q_dd = _random_cofactors(rng, 6)
    p = expected_outcome([str(i) for i in range(6)], xyz, Q_dd, np.zeros((6, 3)), alpha=0.01, f=100.0,
                         scale=False)
    assert p["lambda_global"] == 0.0 and p["power_global"] == pytest.approx(0.01, rel=1e-9)
    assert p["holds"] == pytest.approx(0.98) and p["points"] == []


def _movement(pid, d, cov, significant=True):
    return PointMovement(pid, np.asarray(d, float), np.asarray(cov, float), 20.0, 4.0, 1e-6, significant)


def test_the_localisation_is_judged_against_the_truth():
    cov = np.diag([1e-8, 4e-8, 9e-8])   # σ 0.1, 0.2, 0.3 mm in metres
    truth = {"a": np.array([1e-3, 0.0, 0.0]), "b": np.array([1e-3, 0.0, 0.0]), "c": np.zeros(3),
             "gone": np.array([0.0, 1e-3, 0.0])}
    points = {"a": _movement("a", [1.0e-3 + 0.1e-3, 0.0, 0.0], cov),           # 1 σ off in X
              "s": _movement("s", [0.0, 0.0, 0.5e-3], cov)}                   # a stable point flagged
    loc = Localisation(["a", "s"], ["b", "c", "d", "e"], [], points, final=None)
    t = localisation_against_truth(loc, truth, 1000.0)
    assert t["moved"] == ["a", "b", "gone"] and t["not_adjusted"] == ["gone"]   # a target lost is missed
    assert t["found"] == ["a"] and t["missed"] == ["b", "gone"] and t["false_flags"] == ["s"]
    assert t["points"][0]["quadratic"] == pytest.approx(1.0) and t["points"][0]["within_95"]
    np.testing.assert_allclose(t["points"][0]["error_mm"], [0.1, 0.0, 0.0], atol=1e-12)
    assert t["false_flag_points"][0]["quadratic"] == pytest.approx((0.5 / 0.3) ** 2)
    assert not (t["all_found"] or t["no_false_flag"] or t["holds"])


def test_a_displacement_outside_its_ellipsoid_is_caught():
    cov = np.eye(3) * 1e-8                                  # σ 0.1 mm each
    truth = {"a": np.array([1e-3, 0.0, 0.0])}
    loc = Localisation(["a"], ["b", "c", "d"], [], {"a": _movement("a", [1.3e-3, 0.0, 0.0], cov)}, final=None)
    t = localisation_against_truth(loc, truth, 1000.0)   # 3 σ off: 9 > χ²₃(0.95) = 7.81
    assert t["all_found"] and t["no_false_flag"] and not t["all_within_95"] and not t["holds"]
    assert t["points"][0]["quadratic"] == pytest.approx(9.0)


def test_targets_the_design_does_not_expect_to_find_are_neither_missed_nor_false_flags():
    """A smooth model's tails: moved, but too little for the single-point test."""
    cov = np.eye(3) * 1e-8
    truth = {"a": np.array([1e-3, 0.0, 0.0]), "tail": np.array([1e-5, 0.0, 0.0]), "tail2": np.array([2e-5, 0, 0])}
    points = {"a": _movement("a", [1.0e-3, 0.0, 0.0], cov), "tail2": _movement("tail2", [0.2e-3, 0.0, 0.0], cov)}
    loc = Localisation(["a", "tail2"], ["tail", "c", "d", "e"], [], points, final=None)
    t = localisation_against_truth(loc, truth, 1000.0, expected={"a"})
    assert t["moved"] == ["a"] and t["slightly_moved"] == ["tail", "tail2"]
    assert t["missed"] == [] and t["false_flags"] == [] and t["found"] == ["a"] and t["holds"]


def test_the_truth_is_judged_in_the_localisations_datum():
    """A stable set that holds a point that moved a little: the true displacement of a
    moved point as the estimate sees it is conditional on the stable points; with none of
    them moved it is u itself."""
    from kembla.adjust.congruency import CongruencyTest, Epoch
    from kembla.experiments.monitoring_truth import truth_in_datum
    rng = np.random.default_rng(5)
    n = 8
    xyz = rng.uniform(-1, 1, (n, 3))
    A = rng.normal(size=(3 * n, 3 * n))
    Q = 1e-8 * (A @ A.T / (3 * n) + np.eye(3 * n))
    ids = [str(i) for i in range(n)]
    e1 = Epoch(ids, xyz, Q, 1.0, 10)
    from kembla.adjust.s_transform import s_transform
    stable_ids = ids[1:]
    mask = np.isin(ids, stable_ids)
    _, Qs = s_transform(np.zeros(3 * n), Q, xyz, mask, True)
    test = CongruencyTest(ids, stable_ids, 0.0, 3 * n - 7, np.inf, 0.0, 1.0, 1.0, False, np.zeros((n, 3)), Qs,
                          1.0, "a_priori", 0.05)
    u = {"0": np.array([1e-3, 0.0, 0.0])}
    np.testing.assert_allclose(truth_in_datum(u, test, e1, True)["0"], u["0"], atol=1e-15)
    u["3"] = np.array([0.0, 2e-4, 0.0])            # a stable point moved a little
    got = truth_in_datum(u, test, e1, True)["0"]
    full = np.zeros(3 * n)
    full[0] = 1e-3
    full[10] = 2e-4
    us = s_transform(full, None, xyz, mask, True)[0]
    rs, rm = np.arange(3, 3 * n), np.arange(3)
    want = us[rm] - Qs[np.ix_(rm, rs)] @ np.linalg.pinv(Qs[np.ix_(rs, rs)]) @ us[rs]
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert np.abs(got - u["0"]).max() > 1e-6       # no longer u itself


def test_a_beam_of_named_targets_moves_those_targets_only():
    """The beam's field bends every target under its span; a beam given by named targets
    is the design's g only on them, so epoch 2 moves patches of those targets."""
    from kembla.adjust.design.design_file import load_design
    from kembla.experiments.monitoring_schema import MonitoringOptions
    from kembla.experiments.monitoring_study import epoch2_deformation
    text = STUDY.read_text().replace('model = "plate"', 'model = "beam"') + """
[[deformation]]
name = "beam"
kind = "beam"
start = [0.45, 0.3, 1.0]
end = [-0.45, 0.3, 1.0]
direction = [0.0, 0.0, -0.001]
points = ["19", "20", "21"]
"""
    import tempfile
    from pathlib import Path
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "m.toml"
        path.write_text(text)
        design = load_design(path)
    model = next(m for m in design.deformations if m.name == "beam")
    d = epoch2_deformation(design, {"a_min": 1.0}, MonitoringOptions("beam", 1.0, 0.001, "pooled", (1, 2), 0.75))
    moved = {p for p, u in zip(design.targets.ids, d.at_targets) if np.any(u != 0)}
    g = model.at_points(design.targets.ids, design.targets.xyz)
    assert moved == {p for p, u in zip(design.targets.ids, g) if np.any(u != 0)} and moved <= {"19", "20", "21"}
    np.testing.assert_allclose(d.at_targets, g, atol=1e-15)
