"""sigma0 and the image sigmas of summary.json mean what their names say: sigma0 is
unitless (the a posteriori standard deviation of unit weight, a priori 1), the image
sigma a posteriori is a property of the data, not of the a priori sigmas given."""

import json

import numpy as np
import pytest

from kembla.experiments.cli import main
from networks import ring, write_project

SIGMA_PX = 0.1   # the noise write_project draws, and the a priori sigma it writes


def _adjust(project, out):
    assert main(["adjust", str(project), "--out", str(out), "--quiet"]) == 0
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def summaries(tmp_path_factory):
    """One project adjusted with its true a priori sigmas, and with all of them doubled
    (the observations themselves unchanged)."""
    d = tmp_path_factory.mktemp("sigmas")
    xyz = np.random.default_rng(7).uniform(-0.5, 0.5, (60, 3))
    free = ["c", "xp", "yp", "K1", "K2", "P1", "P2", "B1", "B2"]   # the simulated camera's own parameters
    p = write_project(d / "p", ring(8, 2.5, 30.0), xyz, free, kappas=[0, 90, 180, 270] * 2, seed=11)
    true = _adjust(p, d / "true")
    obs = p.parent / "obs.csv"
    obs.write_text(obs.read_text().replace(f", {SIGMA_PX}\n", f", {2 * SIGMA_PX}\n"))
    doubled = _adjust(p, d / "doubled")
    return true, doubled


def test_sigma0_is_unitless_and_scales_with_the_a_priori_sigmas(summaries):
    true, doubled = summaries
    assert true["sigma0"] == pytest.approx(1.0, abs=0.1)   # the sigmas given are the noise drawn
    assert doubled["sigma0"] == pytest.approx(true["sigma0"] / 2, rel=1e-6)
    assert true["unit_weight_sigma_px"] == true["sigma0"]


def test_the_a_posteriori_image_sigma_is_the_noise_whatever_the_a_priori_sigmas(summaries):
    true, doubled = summaries
    for s, prior in ((true, SIGMA_PX), (doubled, 2 * SIGMA_PX)):
        assert s["image_sigma_px"]["a_priori_rms"] == pytest.approx(prior)
        assert s["image_sigma_px"]["a_posteriori_rms"] == pytest.approx(SIGMA_PX, rel=0.1)
    assert doubled["image_sigma_px"]["a_posteriori_rms"] == pytest.approx(
        true["image_sigma_px"]["a_posteriori_rms"], rel=1e-6)


def test_the_unit_weight_sigma_in_mm_is_on_the_cameras_sensor(summaries):
    true, _ = summaries
    cam = true["cameras"][0]
    from kembla.adjust.simulate import default_camera
    pitch = default_camera().pixel_pitch_mm
    assert cam["unit_weight_sigma_mm"] == pytest.approx([true["sigma0"] * p for p in np.broadcast_to(pitch, 2)])
