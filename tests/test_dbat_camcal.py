"""The real DBAT camcal data set against DBAT's own result (reference/dbat-report.txt):
a program nobody on this project wrote."""

import json
from pathlib import Path

import pytest

from kembla.experiments.cli import main

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "dbat-camcal"

# DBAT 0.9.2.0, fixed control, reference/dbat-report.txt
DBAT_SIGMA0_PX = 0.16148
DBAT_C, DBAT_C_SIGMA = 7.457, 0.00105
DBAT = {"K1": 4.58861e-3, "K2": -4.51351e-5, "K3": -2.05253e-6, "P1": -6.12803e-5, "P2": -4.41171e-5}
DBAT_SIGMA = {"c": 0.00105, "xp": 0.00082, "yp": 0.00098, "K1": 2.21e-5, "K2": 2.65e-6, "K3": 1.01e-7,
              "P1": 3.52e-6, "P2": 3.94e-6, "B1": 2.08e-5}


@pytest.fixture(scope="module")
def summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("dbat")
    assert main(["adjust", str(EXAMPLE / "project.toml"), "--out", str(out), "--quiet"]) == 0
    return json.loads((out / "summary.json").read_text())


def test_sigma0_and_iterations(summary):
    assert summary["image_sigma_px"]["a_posteriori_rms"] == pytest.approx(DBAT_SIGMA0_PX, rel=0.01)
    assert summary["iterations"] <= 12
    assert summary["redundancy"] == 3725 and summary["n_unknowns"] == 423
    assert summary["n_observations"] == 4148


def test_camera_constant_within_dbat_sigma(summary):
    p = summary["cameras"][0]["parameters"]
    # DBAT's aspect scales x before the distortion and leaves the y scale to c, so its c
    # is our c (docs/dbat-camcal.md derives the mapping from DBAT's source)
    assert abs(p["c"] - DBAT_C) < DBAT_C_SIGMA


def test_distortion_and_sigmas_agree_with_dbat(summary):
    cam = summary["cameras"][0]
    for name, ref in DBAT.items():
        assert abs(cam["parameters"][name] - ref) < 1.0 * DBAT_SIGMA[name], name
    for name, ref in DBAT_SIGMA.items():
        assert cam["sigmas"][name] == pytest.approx(ref, rel=0.05), name
    # the principal point, converted to DBAT's corner-based convention (y down)
    pitch = 5.43764 / 1704
    assert cam["parameters"]["xp"] + 1136 * pitch == pytest.approx(3.61546, abs=2 * 0.00082)
    assert 852 * pitch - cam["parameters"]["yp"] == pytest.approx(2.61329, abs=2 * 0.00098)
    # DBAT reports K2-K3 correlated at -97.9 %
    high = {(a, b): r for a, b, r in cam["correlations_above_0.95"]}
    assert high[("K2", "K3")] == pytest.approx(-0.979, abs=0.01)
