"""The space-photography study: the twin against its own truth through the geocentric
frame, the rounding's error distribution, refraction from orbit, the study end to end
through the command line, and its file's refusals."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from kembla.adjust.aerial import image_refinement as refinement
from kembla.experiments.space_study import (control_in_frame, first_method, refined, second_method, figures_of_test,
                                            twin_network)
from kembla.experiments.space_twin import (SpaceSpec, build_twin, exoatmospheric_refraction_constant, observe,
                                           rounded_control, tracked_exterior)

SMALL = SpaceSpec(points=30, control=10)


@pytest.fixture(scope="module")
def twin():
    return build_twin(SMALL)


def test_noiseless_photographs_and_exact_control_give_the_truth(twin):
    quiet = replace(twin, spec=replace(twin.spec, sigma_um=1e-4, map_sigma_m=(1e-3, 1e-3, 1e-3)))
    cxyz, ccov = control_in_frame(quiet, quiet.map_xyz[quiet.is_control], 0.0)
    # the map (pyproj in the twin) and kembla's geocentric frame agree on the control
    assert np.abs(cxyz - quiet.xyz[quiet.is_control]).max() < 1e-6
    fig = figures_of_test(quiet, first_method(twin_network(quiet, quiet.exact_mm, cxyz, ccov)))
    assert max(fig["pass_rmse_m"]) < 1e-3 and max(fig["control_rmse_m"]) < 1e-3


def test_the_second_method_from_an_exact_orbit_gives_the_truth(twin):
    quiet = replace(twin, spec=replace(twin.spec, sigma_um=1e-4, map_sigma_m=(1e-3, 1e-3, 1e-3)))
    cxyz, ccov = control_in_frame(quiet, quiet.map_xyz[quiet.is_control], 0.0)
    exterior = (quiet.X0, np.broadcast_to(1e-6 * np.eye(3), (2, 3, 3)).copy(), quiet.R, np.full((2, 3), 1e-9))
    fig = figures_of_test(quiet, second_method(twin_network(quiet, quiet.exact_mm, cxyz, ccov, exterior)))
    assert max(fig["pass_rmse_m"]) < 1e-3


def test_rounding_to_a_drawn_grid_is_uniform_within_half_a_step(rng):
    xyz = rng.uniform(-5e5, 5e5, (20000, 3))
    e = rounded_control(xyz, 300.0, rng) - xyz
    assert np.abs(e).max() <= 150.0 + 1e-6
    assert np.allclose(e.var(axis=0), 300.0 ** 2 / 12, rtol=0.04)      # 20000 draws: sd of a variance 1 %
    assert np.array_equal(rounded_control(xyz, 0.0, rng), xyz)


def test_rounded_control_is_weighted_by_a_twelfth_of_the_step_squared(twin):
    map_xyz = twin.map_xyz[twin.is_control]
    _, cov = control_in_frame(twin, map_xyz, 600.0)
    # the trace is invariant under the frame's rotation, near-unit scale (UTM's k ≈ 1)
    expected = sum(s ** 2 for s in twin.spec.map_sigma_m) + 3 * 600.0 ** 2 / 12
    assert np.allclose(np.trace(cov, axis1=1, axis2=2), expected, rtol=2e-3)


def test_refraction_from_orbit_is_removed_by_the_textbook_constant():
    spec = replace(SMALL, refraction=True)
    K = exoatmospheric_refraction_constant(spec)
    bertram = refinement.refraction_constant(spec.orbit_height_m, spec.ground_height_m)
    assert 4e-6 < K < 6e-6 and abs(bertram / K - 1) < 0.15
    bent = build_twin(spec)
    plain = build_twin(SMALL)
    moved = np.abs(bent.exact_mm - plain.exact_mm).max()
    assert 1e-4 < moved < 1e-3                                   # 0.1-1 µm at the format's edge
    assert np.abs(refined(bent, bent.exact_mm) - plain.exact_mm).max() < 0.2 * moved


def test_a_noisy_test_predicts_its_own_scatter_roughly(twin):
    """One draw: the pass points' mean NEES near 1 (their errors share the datum's)."""
    rng = np.random.default_rng(4)
    measured = observe(twin, rng)
    cxyz, ccov = control_in_frame(twin, rounded_control(twin.map_xyz[twin.is_control], 500.0, rng), 500.0)
    fig = figures_of_test(twin, first_method(twin_network(twin, measured, cxyz, ccov)))
    assert 0.2 < fig["pass_mean_nees"] < 5
    X0, R = tracked_exterior(twin, 100.0, 0.01, rng)
    exterior = (X0, np.broadcast_to(1e4 * np.eye(3), (2, 3, 3)).copy(), R, np.full((2, 3), np.radians(0.01)))
    second = second_method(twin_network(twin, measured, cxyz, ccov, exterior))
    assert second.notes["one_iteration_gap_sigma"] < 0.1


STUDY = """
source = "test"
[space]
points = 30
control = 10
draws = 2
[[test]]
name = "1"
[[test]]
name = "6"
rounding_m = 500
[[test]]
name = "12"
rounding_m = 500
method = "second"
orbit = "first-method"
[[test]]
name = "12t"
rounding_m = 500
method = "second"
[[published]]
test = "6"
control_rmse_m = [76, 84, 175]
control_avmr_m = [138, 166, 243]
pass_rmse_m = [69, 44, 130]
pass_avmr_m = [149, 168, 325]
"""


def kembla(*args):
    return subprocess.run([sys.executable, "-m", "kembla.experiments.cli", *map(str, args)], capture_output=True,
                          text=True)


@pytest.mark.slow
def test_the_study_runs_from_the_command_line_and_reports_every_test(tmp_path):
    (tmp_path / "s.toml").write_text(STUDY)
    p = kembla("study", tmp_path / "s.toml", "--out", tmp_path / "out")
    assert p.returncode == 0, p.stderr
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [t["name"] for t in s["tests"]] == ["1", "6", "12", "12t"]
    assert s["over_draws"]["6"]["draws"] == 3
    assert set(s["significance"]["tests"]) == {"6", "12", "12t"}
    assert (tmp_path / "out" / "report.html").exists() and (tmp_path / "out" / "rounding.png").exists()
    for name in ("1", "6", "12", "12t"):
        assert any(line.split()[:2] == [name, s_round] for line in p.stdout.splitlines()
                   for s_round in (f"{next(t['rounding_m'] for t in s['tests'] if t['name'] == name):g}",))
    assert "{69 / 44 / 130}" in p.stdout


@pytest.mark.parametrize("edit, words", [
    ("[space]\npoints = 30\ncontrol = 30\n[[test]]\nname = \"1\"\n", "leaves no pass point"),
    ("[space]\nmap_crs = \"EPSG:4326\"\n[[test]]\nname = \"1\"\n", "not a projected CRS"),
    ("[space]\nmap_crs = \"EPSG:999999\"\n[[test]]\nname = \"1\"\n", "PROJ knows"),
    ("[space]\nmap_crs = \"EPSG:2227\"\n[[test]]\nname = \"1\"\n", "not metres"),
    ("[space]\nmap_crs = \"EPSG:32661\"\n[[test]]\nname = \"1\"\n", "not east and north"),
    ("[space]\nmap_crs = \"EPSG:32633\"\n[[test]]\nname = \"1\"\n", "outside the area of use"),
    ("[[test]]\nname = \"1\"\nrounding_m = 6000\n", "rounding_m"),
    ("[[test]]\nname = \"12\"\nmethod = \"second\"\norbit = \"first-method\"\n", "there is none"),
    ("[[test]]\nname = \"1\"\norbit = \"first-method\"\n", "observes no orbit"),
    ("[space]\nrounding = 3\n[[test]]\nname = \"1\"\n", "rounding"),
    ("[[test]]\nname = \"1\"\n[[test]]\nname = \"1\"\n", "more than once"),
])
def test_a_bad_study_file_gets_one_line_and_exit_code_2(tmp_path, edit, words):
    (tmp_path / "s.toml").write_text(edit if edit.startswith("[space]") else "[space]\n" + edit)
    p = kembla("study", tmp_path / "s.toml", "--out", tmp_path / "out")
    assert p.returncode == 2, p.stdout + p.stderr
    assert words in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


@pytest.mark.slow
def test_a_tests_figures_do_not_depend_on_its_place_in_the_file(tmp_path):
    """The rounding grids are drawn per step and the tracked orbit per test name: the
    same tests in another order give the same figures, and docs/space.md's tables list
    every test."""
    from kembla.experiments.space_report import markdown_tables
    head, rest = STUDY.split("[[test]]", 1)
    blocks = ["[[test]]" + b for b in rest.split("[[published]]")[0].split("[[test]]")]
    published = "[[published]]" + rest.split("[[published]]", 1)[1]
    summaries = []
    for order in ((0, 1, 2, 3), (1, 0, 3, 2)):
        folder = tmp_path / "".join(map(str, order))
        folder.mkdir()
        (folder / "s.toml").write_text(head + "".join(blocks[k] for k in order) + published)
        p = kembla("study", folder / "s.toml", "--out", folder / "out")
        assert p.returncode == 0, p.stderr
        summaries.append(json.loads((folder / "out" / "summary.json").read_text()))
    first, second = ({t["name"]: t["draw0"] for t in s["tests"]} for s in summaries)
    for name in first:
        for key in ("control_rmse_m", "pass_rmse_m", "pass_sigma_m"):
            assert np.allclose(first[name][key], second[name][key], rtol=1e-9), (name, key)
    assert summaries[0]["over_draws"]["12t"]["pass_rmse_m"] == summaries[1]["over_draws"]["12t"]["pass_rmse_m"]
    tables = markdown_tables(summaries[0])
    for name in first:
        rows = sum(line.startswith(f"| {name} |") for line in tables.splitlines())
        assert rows == 2 + (name == "6"), name   # Table 2, AVMR, and the significance of a first-method test
    assert "| 6 | 500 m |" in tables and "69 / 44 / 130" in tables
