"""The real DBAT photographs: our measurements against PhotoModeler's marks, and then
adjusted by the core beside DBAT's result."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from kembla.experiments.cli import main
from kembla.measure.run import run_measure

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "dbat-camcal"


def read_obs(path):
    out = {}
    for line in Path(path).read_text().splitlines():
        line = line.split("#")[0].strip()
        if not line or line.startswith("image"):
            continue
        f = [x.strip() for x in line.split(",")]
        out[(f[0], f[1])] = (float(f[2]), float(f[3]))
    return out


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    out = tmp_path_factory.mktemp("dbat-measure")
    assert run_measure(EXAMPLE / "measure.toml", out) == 0
    return out


def test_photomodeler_marks_found_with_the_same_ids(measured):
    pm = read_obs(EXAMPLE / "markpts.txt")
    ours = read_obs(measured / "observations.csv")
    common = [k for k in pm if k in ours]
    assert len(common) >= 0.95 * len(pm)
    wrong = [k for k in ours if k not in pm]
    assert len(wrong) <= 0.01 * len(pm)  # hardly anything identified that PhotoModeler did not mark
    d = np.array([np.subtract(ours[k], pm[k]) for k in common])
    rms = np.sqrt(np.mean(d**2))
    print(f"{len(common)} of {len(pm)} marks found with the same id; RMS difference {rms:.3f} px")
    assert rms < 0.25  # heavily compressed JPEGs: about 0.1-0.2 px expected


def test_our_measurements_adjusted_beside_dbat(measured, tmp_path):
    for name in ("project.toml", "images.txt", "control-fixed.txt"):
        shutil.copy(EXAMPLE / name, tmp_path / name)
    shutil.copy(measured / "observations.csv", tmp_path / "ours.csv")
    text = (tmp_path / "project.toml").read_text().replace('file = "markpts.txt"', 'file = "ours.csv"')
    (tmp_path / "project.toml").write_text(text[:text.index("[output]")])
    assert main(["adjust", str(tmp_path / "project.toml"), "--out", str(tmp_path / "adj"), "--quiet"]) == 0
    s = json.loads((tmp_path / "adj" / "summary.json").read_text())
    print(f"sigma0 from our measurements {s['image_sigma_px']['a_posteriori_rms']:.4f} px (DBAT from PhotoModeler's marks: 0.16148 px)")
    assert s["image_sigma_px"]["a_posteriori_rms"] == pytest.approx(0.16148, rel=0.15)
    # the two measurements of the same photographs differ systematically (0.13 px RMS) and
    # the adjustment's sigma(c) assumes white noise: with uniform weights, our centres give
    # c = 7.4608 (3.6 sigma from DBAT's), and with each weighting c moves by 1-3 sigma
    assert abs(s["cameras"][0]["parameters"]["c"] - 7.457) < 5 * 0.00105
