"""The verification study: ``kembla demo`` and ``kembla study`` end to end on
rendered images, checked against the truth the renderer used: the demo's prediction is
consistent with its achieved accuracy, a truth camera with an unmodelled term is found
inconsistent, and Monte Carlo draws reproduce the predicted covariance."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "studies"


def kembla(*args, timeout=900):
    return subprocess.run([sys.executable, "-m", "kembla.experiments.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


def needs_fast_renderer():
    pytest.importorskip("mitsuba")
    from kembla.render.variant import choose_variant
    if choose_variant().startswith("scalar"):
        pytest.skip("Mitsuba's scalar variant only: too slow for this test")


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    needs_fast_renderer()
    out = tmp_path_factory.mktemp("demo")
    r = kembla("demo", "--out", out)
    assert r.returncode == 0, r.stderr
    return out


def test_demo_is_consistent_and_reports(demo):
    s = json.loads((demo / "summary.json").read_text())
    for key in ("image_sigma_px", "rmse_mm", "mean_sigma_mm", "mean_nees", "coverage_95", "io_z_scores", "verdict"):
        assert key in s
    assert s["verdict"] == "predicted precision is consistent with achieved accuracy"
    lo, hi = s["mean_nees_interval"]
    assert lo <= s["mean_nees"] <= hi
    assert 150 <= s["n_points"] and 8 <= s["n_images"] <= 12
    # the comparison is against the truth: RMSE and predicted sigma agree to 25 % per axis
    for a in "xyz":
        assert 0.75 < s["rmse_mm"][a] / s["mean_sigma_mm"][a] < 1.33
    # the image error budget: the measurement sigmas are right (normalised errors near 1)
    assert 0.85 < s["error_budget"]["total_over_sigma"] < 1.15
    assert set(s["io_z_scores"]) == {"c", "xp", "yp", "K1", "K2", "P1", "P2"}
    # the report: self-contained, every figure embedded
    page = (demo / "report.html").read_text()
    assert "consistent with achieved accuracy" in page
    assert len(re.findall(r'<img[^>]+src="data:image/png;base64,', page)) >= 9
    assert not re.search(r'(src|href)="(?!data:)', page)
    # the artefacts a user can rerun by hand
    for f in ("adjust/project.toml", "adjust/summary.json", "measure/observations.csv", "render/truth/targets.csv"):
        assert (demo / f).exists()
    r = kembla("adjust", demo / "adjust" / "project.toml", "--out", demo / "readjust", "--quiet")
    assert r.returncode == 0, r.stderr
    again = json.loads((demo / "readjust" / "summary.json").read_text())
    assert again["sigma0"] == pytest.approx(s["sigma0"], rel=1e-6)


def test_demo_rerun_uses_the_cached_renders(demo):
    r = kembla("demo", "--out", demo)
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("cached") >= 8 and "rendered" not in r.stderr


def test_monte_carlo_of_the_demo_reproduces_the_predicted_covariance(demo):
    """12 draws of the demo on Dask's local cluster, each rendered anew: the empirical
    variance of the aligned errors over the predicted variance is within 0.75-1.33 per
    coordinate, the bias part is small, few points have a significant mean error (the
    renderer's sampling noise, frozen, once gave 105 of 193), and a rerun keeps the
    finished draws. (60 draws: docs/study.md.)"""
    r = kembla("demo", "--out", demo, "--draws", 12)
    assert r.returncode == 0, r.stderr
    s = json.loads((demo / "summary.json").read_text())
    mc = s["monte_carlo"]
    assert mc["draws"] == 12 and mc["render_redrawn"]
    for a in "xyz":
        assert 0.75 < mc["variance_ratio"][a] < 1.33, mc["variance_ratio"]
        assert abs(mc["bias_part"][a]) < 0.1, mc["bias_part"]
    assert abs(mc["mean_nees"] - 3.0) < 0.3
    assert mc["significant_mean_errors"]["share"] < 0.15, mc["significant_mean_errors"]
    assert 0 < mc["render_noise_share"] < 0.1
    assert len(list((demo / "draws").glob("draw-*.npz"))) == 12
    r = kembla("demo", "--out", demo, "--draws", 13)
    assert r.returncode == 0, r.stderr
    assert "12 of 13 draws kept" in r.stderr
    assert "Monte Carlo" in (demo / "report.html").read_text()


def test_unmodelled_systematics_are_found(tmp_path):
    needs_fast_renderer()
    r = kembla("study", STUDIES / "unmodelled-systematics.toml", "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["verdict"].startswith("inconsistent")
    assert "unmodelled systematic" in s["verdict"] or "mean NEES" in s["verdict"]
    assert s["mean_nees"] > s["mean_nees_interval"][1]


def test_bad_study_file_gives_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    text = (STUDIES / "cube-ring.toml").read_text().replace("[study]\n", "[study]\ndraw = 3\n")
    bad.write_text(text)
    r = kembla("study", bad, "--out", tmp_path / "o")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "[study]: unknown field 'draw' (did you mean 'draws'?)" in r.stderr
    r = kembla("study", tmp_path / "missing.toml", "--out", tmp_path / "o")
    assert r.returncode == 2 and "missing.toml" in r.stderr


def test_blunders_injected_into_a_rendered_study_are_rejected(demo, tmp_path):
    """The demo's measured observations with five blunders of 0.5 px (about 3 MDBs):
    data snooping on the study's own project file finds all five, and rejects at most
    2 alpha of the clean coordinate tests besides."""
    import shutil
    work = tmp_path / "adjust"
    shutil.copytree(demo / "adjust" / "input", work / "input")
    text = (demo / "adjust" / "project.toml").read_text()
    assert "reject = false" in text  # the study writes its [reliability] section: switch rejection on
    (work / "project.toml").write_text(text.replace("reject = false", "reject = true"))
    lines = (work / "input" / "observations.csv").read_text().splitlines()
    picked = [5, 100, 250, 400, 600]
    for k in picked:
        f = [x.strip() for x in lines[k + 1].split(",")]
        f[2] = f"{float(f[2]) + 0.5:.6f}"
        lines[k + 1] = ",".join(f)
    (work / "input" / "observations.csv").write_text("\n".join(lines) + "\n")
    r = kembla("adjust", work / "project.toml", "--out", tmp_path / "out", "--quiet")
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    got = {(x["image"], x["point"]) for x in s["rejected"]}
    want = {tuple(x.strip() for x in lines[k + 1].split(",")[:2]) for k in picked}
    assert want <= got
    assert len(got - want) <= 2 * 0.001 * s["n_observations"] + 1  # n_observations counts coordinates


def test_the_blunder_study_finds_its_injected_blunders(demo, tmp_path):
    """studies/blunders.toml: the demo with 12 measured observations displaced by
    0.3-2 px and data snooping on: all 12 found, few clean ones rejected, and the
    prediction still consistent with the truth (the renders come from the demo's cache)."""
    import shutil
    shutil.copytree(demo / "render" / "cache", tmp_path / "render" / "cache")
    r = kembla("study", STUDIES / "blunders.toml", "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    assert "rendered" not in r.stderr  # the same scene and cameras: every image from the cache
    s = json.loads((tmp_path / "summary.json").read_text())
    b = s["blunders"]
    assert b["injected"] == 12 and b["found"] == 12, b
    assert b["clean_rejected"] <= 6
    assert s["verdict"] == "predicted precision is consistent with achieved accuracy"
    assert "Blunders: data snooping" in (tmp_path / "report.html").read_text()
    assert "reject = true" in (tmp_path / "adjust" / "project.toml").read_text()


@pytest.mark.parametrize("line, message", [
    ("station_sigma = -1", "[study] field 'station_sigma': must not be negative"),
    ("attitude_sigma_deg = 95", "[study] field 'attitude_sigma_deg': must be at least 0 and below 90"),
    ("redraw_render = 1", "[study] field 'redraw_render': must be true or false"),
])
def test_bad_identification_and_draw_fields(tmp_path, line, message):
    text = (STUDIES / "cube-ring.toml").read_text().replace("[study]\n", f"[study]\n{line}\n")
    bad = tmp_path / "s.toml"
    bad.write_text(text)
    r = kembla("study", bad, "--out", tmp_path / "o")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and message in r.stderr, r.stderr


@pytest.mark.parametrize("line, message", [
    ('background = "plane"', "[measure.centre] field 'background': must be one of median, flat_field"),
    ("gain_dn_per_e = 0", "[measure.centre] field 'gain_dn_per_e': must be positive"),
    ("read_noise_dn = -1", "[measure.centre] field 'read_noise_dn': must not be negative"),
    ("flash_shading = 0", "[measure.centre] field 'flash_shading': must be positive"),
])
def test_bad_measurement_model_fields(tmp_path, line, message):
    text = (STUDIES / "cube-ring.toml").read_text().replace("flash_shading = 3.6", "")
    text = text.replace("[measure.centre]\n", f"[measure.centre]\n{line}\n")
    bad = tmp_path / "s.toml"
    bad.write_text(text)
    r = kembla("study", bad, "--out", tmp_path / "o")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and message in r.stderr, r.stderr
