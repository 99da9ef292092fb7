"""The aerial block study: every method on the same simulated photographs, from the
study file to the verdicts, and the file's refusals."""

import json
import subprocess
import sys

import numpy as np
import pytest

from kembla.experiments.block_schema import load_block_file
from kembla.experiments.block_study import block_spec, configuration, twin_network, twin_strips
from kembla.experiments.block_twin import build_twin, observe
from kembla.experiments.triangulation import METHODS, run_methods

SMALL = """
[block]
name = "small"
seed = 3
models_per_strip = [4, 4, 4]
photo_scale = 10000
ground_height_m = 300
relief_m = 80
{block}

[camera]
sigma_um = {sigma}

[control]
horizontal = 6
vertical = 30
sigma_horizontal_m = {control}
sigma_vertical_m = {control}

[[configuration]]
name = "all control"
horizontal = "all"
vertical = "all"

[[configuration]]
name = "corners, 3 bands"
horizontal = "corners"
vertical = "bands"
bands = 3
"""


def write(tmp_path, text, name="b.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def kembla(*args):
    return subprocess.run([sys.executable, "-m", "kembla.experiments.cli", *map(str, args)], capture_output=True,
                          text=True)


def refused(capsys, *args) -> tuple[int, str]:
    """``kembla`` in this process (a refusal needs no subprocess): exit status, stderr."""
    from kembla.experiments.cli import main
    capsys.readouterr()
    try:
        rc = main([str(a) for a in args])
    except SystemExit as exc:
        rc = exc.code
    return rc, capsys.readouterr().err


def test_every_method_recovers_noiseless_photographs_of_a_flat_earth(tmp_path):
    """No noise (1e-6 µm), no refraction, no earth curvature, control to 1 µm: every
    method's check points land on the truth to well below a millimetre at 1:10,000."""
    f = load_block_file(write(tmp_path, SMALL.format(sigma=1e-6, control=1e-6,
                                                      block="earth_curvature = false\nrefraction = false")))
    twin = build_twin(block_spec(f))
    net, strips = twin_network(twin, observe(twin, np.random.default_rng(1))), twin_strips(twin)
    conf = configuration(twin, f.configuration[1], np.random.default_rng(2))
    where = {p: k for k, p in enumerate(twin.point_ids)}
    for name, res in run_methods(net, strips, conf.control, METHODS).items():
        ids = res.has(conf.check_horizontal + conf.check_vertical)
        err = res.xyz[res.index(ids)] - twin.xyz_map[[where[p] for p in ids]]
        assert np.abs(err).max() < 1e-4, (name, np.abs(err).max())


def test_kembla_study_reports_every_method_with_a_verdict(tmp_path):
    p = write(tmp_path, SMALL.format(sigma=4.0, control=0.05, block=""))
    r = kembla("study", p, "--out", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [c["name"] for c in s["configurations"]] == ["all control", "corners, 3 bands"]
    for c in s["configurations"]:
        assert list(c["methods"]) == list(METHODS)
        for m in c["methods"].values():
            assert m["achieved"]["verdict"].startswith(("consistent", "inconsistent: "))
            assert len(m["rmse_m"]) == 3 and len(m["sigma_m"]) == 3
    assert s["configurations"][0]["methods"]["bundle"]["points"] == "control"
    assert s["configurations"][1]["methods"]["bundle"]["points"] == "check"
    verdict_lines = [ln for ln in r.stdout.splitlines() if ln.strip().startswith(("bundle", "independent", "polynomial"))]
    assert len(verdict_lines) == 2 * len(METHODS)                 # one line per method and configuration
    assert all(ln.rstrip().endswith("consistent") or "inconsistent: " in ln for ln in verdict_lines)
    assert (tmp_path / "out" / "report.html").read_text().count("<table>") == 2


@pytest.mark.parametrize("edit, message", [
    (("[camera]", "[camera]\nsigma_nm = 4"), "unknown field 'sigma_nm'"),
    (('vertical = "bands"', 'vertical = "band"'), "vertical"),
    (("models_per_strip = [4, 4, 4]", "models_per_strip = [4, 0]"), "models_per_strip"),
    (("[methods]", "[methods]"), ""),
])
def test_a_bad_block_file_is_one_line_and_exit_2(tmp_path, capsys, edit, message):
    text = SMALL.format(sigma=4.0, control=0.05, block="")
    if not message:
        text += '\n[[published]]\nconfiguration = "nowhere"\nmethod = "pat_m7"\nprogram = "X"\nrmse_m = [1, 1, 1]\n'
        message = "is not a configuration"
    else:
        text = text.replace(*edit, 1)
    rc, err = refused(capsys, "study", write(tmp_path, text), "--out", tmp_path / "out")
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and message in err, err
    assert not (tmp_path / "out").exists()


def test_observed_projection_centres_hold_the_strips_and_ebner_parameters_are_free(tmp_path):
    """GNSS centres (5 cm) go into the bundle as observations and into the other methods
    as control of the models' centres: the polynomial strips' heights, weakest with
    corner control, gain most; PAT-M43's planimetry, which leaves the centres out, gains
    nothing. Ebner's twelve add twelve unknowns to the bundle."""
    ebner = ('[methods]\nself_calibration_model = "ebner"\n'
             'self_calibration = ["b1","b2","b3","b4","b5","b6","b7","b8","b9","b10","b11","b12"]\n')
    base = SMALL.format(sigma=4.0, control=0.05, block="") + ebner
    with_gnss = base.replace("[control]", "[control]\ngnss_sigma_m = 0.05\nattitude_sigma_deg = 0.003")
    runs = {}
    for name, text in (("without", base), ("with", with_gnss)):
        assert kembla("study", write(tmp_path, text, f"{name}.toml"), "--out", tmp_path / name).returncode == 0
        runs[name] = json.loads((tmp_path / name / "summary.json").read_text())["configurations"][1]["methods"]
    for m in ("strips_uscgs", "strips_schut"):   # the strips' heights, held by the centres: half the sigma or less
        assert runs["with"][m]["sigma_m"][2] < 0.5 * runs["without"][m]["sigma_m"][2], m
        assert runs["with"][m]["rmse_m"][2] < runs["without"][m]["rmse_m"][2], m
    assert all(a < b for a, b in zip(runs["with"]["bundle"]["sigma_m"], runs["without"]["bundle"]["sigma_m"]))
    # PAT-M43's planimetric step leaves the projection centres out: its planimetry cannot gain
    assert np.allclose(runs["with"]["pat_m43"]["sigma_m"][:2], runs["without"]["pat_m43"]["sigma_m"][:2], rtol=0.02)
    b, sc = runs["without"]["bundle"], runs["without"]["bundle_self_calibration"]
    assert b["redundancy"] - sc["redundancy"] == 12
    g = runs["with"]["bundle"]["redundancy"] - b["redundancy"]
    assert g == 2 * 3 * 15          # 15 photographs, a centre and an attitude each


def test_parameters_of_another_model_are_refused(tmp_path, capsys):
    text = SMALL.format(sigma=4.0, control=0.05, block="") + '[methods]\nself_calibration_model = "ebner"\n'
    rc, err = refused(capsys, "study", write(tmp_path, text), "--out", tmp_path / "out")
    assert rc == 2 and "'K1' is not a parameter of the ebner model" in err, err
