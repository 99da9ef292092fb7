"""The study's network in memory, from the design's own builder: a study with a scale
bar and a control datum keeps the distance observation (in the adjusted network and in
the project file it writes as a record), the record reproduces the study's adjustment
through ``kembla adjust``, blunders are injected on arrays, steps 3-4 write no file, and
the project-file writer gives back every kind of observation. No rendering: the
observations are the design's exact projections plus seeded noise."""

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust.datum import DatumSpec
from kembla.adjust.errors import InputError
from kembla.adjust.design.design_file import load_design
from kembla.adjust.design.design_network import TargetObservations
from kembla.adjust.design.preanalysis import analyse
from kembla.adjust.project_file import load_project
from kembla.adjust.project_writer import write_project
from kembla.adjust.run import adjust_project, run_adjustment
from kembla.adjust.simulate import project_state
from kembla.experiments.cli import main
from kembla.experiments.measure_adjust import (adjust_study, inject_blunders, measure_and_adjust,
                                               write_adjustment_record)
from kembla.experiments.study_file import STUDY_FIELDS, design_context
from kembla.measure.run import MeasureOptions

sys.path.insert(0, str(Path(__file__).parent))
from networks import kitchen_sink  # noqa: E402

BAR = ("1", "8")
BAR_SIGMA = 1e-4

DESIGN = """
[design]
name = "bar-and-control"
units = "m"
seed = 3

[camera]
catalogue = "machine_vision_2mp"
xp = 0.02
yp = -0.015
K1 = -1.2e-3
K2 = 6.0e-6

[object]
shape = "box"
extents = [1.0, 1.0, 1.0]
centre = [0.0, 0.0, 0.5]

[targets]
layout = "grid"
spacing = 0.3
diameter = 0.012
facing = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]]

[control]
count = 6
{control}

[[scale_bar]]
from = "1"
to = "8"
sigma = 0.0001

[[ring]]
n = 8
convergence_deg = 100
distance = 3.0
axis = [0, 0, 1]
kappa_deg = [0, 90, 180, 270]

[visibility]
margin_px = 10
max_incidence_deg = 75

[analysis]
datum = "{datum}"
self_calibration = ["c", "xp", "yp", "K1", "K2"]
"""

DATUMS = {"weighted control": ("fixed = false\nsigma = 0.0005", "control"),
          "held control": ("fixed = true", "control"),
          "minimal constraints": ("fixed = false\nsigma = 0.0005", "minimal")}


def _design(tmp_path, kind):
    control, datum = DATUMS[kind]
    path = tmp_path / "bar.toml"
    path.write_text(DESIGN.format(control=control, datum=datum))
    return load_design(path)


def _context(design, **study):
    opts = {**STUDY_FIELDS, "approximation_sigma": 0.003, **study}
    return design_context(design, opts, MeasureOptions(), design.seed, design.path)


def _measured(design):
    """The design's visible targets, projected exactly through the true cameras plus
    0.1 px of seeded noise: what a perfect measurement of its photographs would give."""
    a = analyse(design, rng=np.random.default_rng(11))
    net = a.net
    return TargetObservations(net.obs_image, a.observed_targets[net.obs_point], net.obs_uv, net.obs_cov_px), a


def _true_length(design):
    i, k = (design.targets.ids.index(p) for p in BAR)
    return float(np.linalg.norm(design.targets.xyz[i] - design.targets.xyz[k]))


@pytest.mark.parametrize("kind", list(DATUMS))
def test_a_study_with_a_scale_bar_and_control_keeps_the_distance(tmp_path, kind):
    """The adjusted network has the bar as a distance observation of its true length,
    the control (weighted, held) or the minimal constraints of the design; the record
    has the bar as [[distance]]; kembla adjust on the record gives the study's sigma0
    and adjusts the bar to within three sigmas of its true length."""
    design = _design(tmp_path, kind)
    ctx = _context(design)
    observations, analysis = _measured(design)
    study = adjust_study(ctx, observations)
    net = study.result.network
    assert [(net.point_ids[a], net.point_ids[b]) for a, b in net.distance_points] == [BAR]
    assert net.distance_value[0] == pytest.approx(_true_length(design), abs=1e-12)
    assert net.distance_sigma[0] == BAR_SIGMA
    control_ids = [design.targets.ids[k] for k in design.control]
    where = {p: k for k, p in enumerate(net.point_ids)}
    if kind == "weighted control":
        assert sorted(net.point_ids[i] for i in net.control_point) == sorted(control_ids)
        assert net.control_xyz == pytest.approx(design.targets.xyz[[design.targets.ids.index(net.point_ids[i])
                                                                    for i in net.control_point]])
    elif kind == "held control":
        assert net.fixed_coordinates[[where[p] for p in control_ids]].all()
        assert int(net.fixed_coordinates.sum()) == 3 * len(control_ids)
    else:   # six coordinates: scale comes from the bar
        assert int(net.fixed_coordinates.sum()) == 6 and not len(net.control_point)
    # the design's pre-analysis builds the same datum and distance (one builder)
    assert np.array_equal(analysis.net.distance_points, net.distance_points)
    assert np.array_equal(analysis.net.fixed_coordinates, net.fixed_coordinates)

    project = write_adjustment_record(tmp_path / "adjust", ctx, study)
    text = project.read_text()
    assert "[[distance]]" in text and 'from = "1"' in text and 'to = "8"' in text
    assert load_project(project).net.distance_value == pytest.approx(net.distance_value, rel=0, abs=0)
    assert main(["adjust", str(project), "--out", str(tmp_path / "readjust"), "--quiet"]) == 0
    again = json.loads((tmp_path / "readjust" / "summary.json").read_text())
    assert again["sigma0"] == pytest.approx(study.result.sigma0, rel=1e-6)
    header, row = (tmp_path / "readjust" / "distances.csv").read_text().splitlines()[:2]
    d = dict(zip([h.strip() for h in header.split(",")], [f.strip() for f in row.split(",")]))
    assert (d["from"], d["to"]) == BAR
    assert abs(float(d["adjusted"]) - _true_length(design)) < 3 * float(d["sigma_adjusted"])


def test_blunders_are_injected_on_the_arrays_and_found(tmp_path):
    """Four observations displaced by 1.5-2 px (15-20 sigma) in the arrays, the others
    untouched; data snooping on the study's network finds all four."""
    design = _design(tmp_path, "weighted control")
    ctx = _context(design, inject_blunders=4, blunder_px=[1.5, 2.0], reject_blunders=True)
    observations, _ = _measured(design)
    with_blunders, keys = inject_blunders(ctx, observations, np.random.default_rng(7))
    moved = np.linalg.norm(with_blunders.uv_px - observations.uv_px, axis=1)
    assert (moved > 0).sum() == 4 and ((moved == 0) | ((moved >= 1.5) & (moved <= 2.0))).all()
    assert keys == [(ctx.image_ids[observations.station[i]], ctx.point_ids[observations.target[i]])
                    for i in np.flatnonzero(moved)]
    study = adjust_study(ctx, with_blunders)
    rejected = {(r.image, r.point) for r in study.result.rejected}
    assert set(keys) <= rejected


def _rows(ctx, observations):
    """The observations as ``kembla measure``'s rows, one dict of arrays per image."""
    rows = []
    for j, image_id in enumerate(ctx.image_ids):  # a loop over images
        sel = observations.station == j
        cov = observations.cov_px[sel]
        sx, sy = np.sqrt(cov[:, 0, 0]), np.sqrt(cov[:, 1, 1])
        zero = np.zeros(int(sel.sum()))
        rows.append({"image": np.full(int(sel.sum()), image_id, dtype=object),
                     "point": np.array(ctx.point_ids, dtype=object)[observations.target[sel]],
                     "x_px": observations.uv_px[sel, 0], "y_px": observations.uv_px[sel, 1],
                     "sigma_px": np.sqrt(0.5 * (sx ** 2 + sy ** 2)), "sigma_x_px": sx, "sigma_y_px": sy,
                     "rho_xy": cov[:, 0, 1] / (sx * sy), "ecc_u_px": zero, "ecc_v_px": zero})
    return rows


def test_measure_and_adjust_compares_with_truth_and_writes_no_file(tmp_path, monkeypatch):
    """Steps 3-4 on measured rows (a Monte Carlo draw's path): no file is written (every
    temporary file or folder would fail), the network keeps its bar, and the truth
    comparison of this simulation with held (error-free) control is consistent."""
    import tempfile
    design = _design(tmp_path, "held control")
    ctx = _context(design)
    observations, analysis = _measured(design)
    exact, _ = project_state(analysis.net, analysis.truth, [cc.camera for cc in design.cameras.values()])
    ctx.truth_keys = np.array([f"{ctx.image_ids[s]}\x1f{ctx.point_ids[t]}"
                               for s, t in zip(observations.station, observations.target)], dtype=object)
    ctx.truth_proj = ctx.truth_ellipse = ctx.truth_centre = exact
    rows = _rows(ctx, observations)
    summary = {i: {"matched": int((r["image"] == i).sum()), "found": int((r["image"] == i).sum())}
               for i, r in zip(ctx.image_ids, rows)}
    for name in ("mkdtemp", "mkstemp", "TemporaryDirectory", "NamedTemporaryFile"):
        monkeypatch.setattr(tempfile, name, lambda *a, **k: pytest.fail("a temporary file was made"))
    monkeypatch.chdir(tmp_path)
    before = sorted(tmp_path.rglob("*"))
    res = measure_and_adjust(ctx, {}, measured=(rows, summary, {}))
    assert sorted(tmp_path.rglob("*")) == before
    assert res.summary["distances"] == 1 and res.summary["n_observations"] == len(observations)
    lo, hi = res.summary["mean_nees_interval"]
    assert lo <= res.summary["mean_nees"] <= hi


def test_the_project_writer_gives_back_every_kind_of_observation(tmp_path):
    """Weighted control, two scale bars, observed projection centres and attitudes, a
    weighted interior parameter: the loaded network equals the written one (numbers
    round-trip exactly) and its adjustment the in-memory one."""
    net, truth, initial, _ = kitchen_sink(np.random.default_rng(5))
    path = write_project(tmp_path, net, initial.xyz, datum=DatumSpec("control"))
    back = load_project(path)
    order = [back.net.point_ids.index(p) for p in net.point_ids]
    assert back.net.image_ids == net.image_ids
    for name in ("obs_uv", "obs_cov_px", "control_xyz", "control_cov", "distance_value", "distance_sigma",
                 "position_xyz", "position_cov", "attitude_sigma"):
        assert np.array_equal(getattr(back.net, name), getattr(net, name)), name
    assert np.abs(back.net.attitude_R - net.attitude_R).max() < 1e-15
    free = np.ones(net.n_points, bool)
    free[net.control_point] = False   # the control file's coordinates are the control points' approximations
    assert np.array_equal(back.initial_known[order][free], initial.xyz[free])
    assert np.array_equal(back.net.cameras[0].status, net.cameras[0].status)
    assert np.array_equal(back.net.cameras[0].sigma, net.cameras[0].sigma)
    direct = run_adjustment(net, initial=initial, datum=DatumSpec("control"))
    assert adjust_project(back).sigma0 == pytest.approx(direct.sigma0, rel=1e-9)


def test_the_writer_refuses_what_the_format_cannot_say(tmp_path):
    """Weighted control together with held coordinates has no project-file form."""
    net, truth, initial, _ = kitchen_sink(np.random.default_rng(5))
    held = np.zeros((net.n_points, 3), bool)
    held[10, 2] = True
    with pytest.raises(ValueError, match="weighted control"):
        write_project(tmp_path, replace(net, fixed_coordinates=held), initial.xyz, datum=DatumSpec("control"))


def test_monte_carlo_does_not_import_the_study():
    """The draws import steps 2-4 (experiments.measure_adjust), not the loop that runs them."""
    code = ("import sys, kembla.experiments.monte_carlo; "
            "assert 'kembla.experiments.study' not in sys.modules, 'cycle'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_a_rendered_study_with_a_scale_bar_and_held_control(tmp_path):
    """End to end on a small render (72 targets, 8 images, a few seconds): the study's
    adjusted network and its record keep the bar, and kembla adjust on the record gives
    the study's sigma0."""
    pytest.importorskip("mitsuba")
    from kembla.render.variant import choose_variant
    if choose_variant().startswith("scalar"):
        pytest.skip("Mitsuba's scalar variant only: too slow for this test")
    from kembla.experiments.study import run_study
    ring = (Path(__file__).resolve().parents[1] / "studies" / "cube-ring.toml").read_text()
    study = tmp_path / "bar-study.toml"
    study.write_text(DESIGN.format(**dict(zip(("control", "datum"), DATUMS["held control"])))
                     + "\n" + ring[ring.index("[render]"):])
    s = run_study(study, tmp_path / "out", report=False)
    assert s["distances"] == 1 and s["datum"] == "control"
    project = tmp_path / "out" / "adjust" / "project.toml"
    assert "[[distance]]" in project.read_text() and "fixed = true" in project.read_text()
    assert main(["adjust", str(project), "--out", str(tmp_path / "readjust"), "--quiet"]) == 0
    again = json.loads((tmp_path / "readjust" / "summary.json").read_text())
    assert again["sigma0"] == pytest.approx(s["sigma0"], rel=1e-6)
    header, row = (tmp_path / "out" / "adjust" / "distances.csv").read_text().splitlines()[:2]
    d = dict(zip([h.strip() for h in header.split(",")], [f.strip() for f in row.split(",")]))
    design = load_design(study)
    assert (d["from"], d["to"]) == BAR and float(d["observed"]) == pytest.approx(_true_length(design), abs=1e-9)
    assert abs(float(d["adjusted"]) - _true_length(design)) < 3 * float(d["sigma_adjusted"])


def test_more_blunders_than_half_the_observations_are_refused_not_clamped(tmp_path):
    design = _design(tmp_path, "weighted control")
    observations, _ = _measured(design)
    ctx = _context(design, inject_blunders=len(observations), blunder_px=[1.5, 2.0], reject_blunders=True)
    with pytest.raises(InputError, match="inject_blunders.*more than half"):
        inject_blunders(ctx, observations, np.random.default_rng(7))
