"""Sensitivity in network design (Marshall 1989 §6.4): the deformation models against
their closed forms, the design's minimum detectable deformation against an independent
brute-force calculation from its covariance, the design file's refusals and the
optimiser's deformation measure."""

import json

import numpy as np
import pytest
from scipy import optimize, stats

from kembla.adjust.deformation_models import BeamBending, BulgeField, RigidMotion, deformation_model
from kembla.adjust.design.design_file import load_design
from kembla.adjust.design.preanalysis import analyse
from kembla.experiments.cli import main

CUBE = """
[design]
name = "t"
seed = 3
[camera]
catalogue = "jena_umk_10_1318"
[object]
shape = "box"
extents = [0.2, 0.2, 0.2]
[targets]
layout = "cube_array"
size = 5.0
diameter = 0.05
[visibility]
all_visible = true
margin_px = 5000
[analysis]
datum = "free"
[[ring]]
n = 6
convergence_deg = 90
distance = 8.0
axis = [0, 0, 1]
start_deg = 45
"""

LID = """
[[deformation]]
name = "lid"
kind = "rigid"
points = ["1", "2", "3", "4"]
translation = [0.0, 0.0, 0.001]
"""

BULGE = """
[[deformation]]
name = "bulge"
kind = "bulge"
centre = [2.5, 0.0, 0.0]
radius = 2.0
direction = [0.001, 0.0, 0.0]
"""


def design_file(tmp_path, extra="", name="d.toml"):
    p = tmp_path / name
    p.write_text(CUBE + extra)
    return p


# --- the models against closed forms ------------------------------------------------------

def test_a_rigid_motion_moves_its_group_by_the_translation_and_the_small_rotation():
    ids = ["a", "b", "c", "d"]
    xyz = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [5.0, 5.0, 5.0]])
    t = RigidMotion("m", ("a", "b", "c"), np.array([0.1, 0.0, -0.2]), np.zeros(3))
    assert np.allclose(t.at_points(ids, xyz), [[0.1, 0, -0.2]] * 3 + [[0, 0, 0]])
    theta = 0.01  # degrees about Z through the origin: (x, y) moves by θ (−y, x)
    r = RigidMotion("m", ("a", "b", "c"), np.zeros(3), np.array([0.0, 0.0, theta]), np.zeros(3))
    th = np.radians(theta)
    assert np.allclose(r.at_points(ids, xyz), [[0, th, 0], [0, -th, 0], [-2 * th, 0, 0], [0, 0, 0]])
    # about the group's centroid (0, 2/3, 0) by default
    c = RigidMotion("m", ("a", "b", "c"), np.zeros(3), np.array([0.0, 0.0, theta]))
    assert np.allclose(c.at_points(ids, xyz)[2], [-th * (2 - 2 / 3), 0, 0])


def test_a_beam_deflects_by_its_direction_at_mid_span_and_not_at_the_supports():
    b = BeamBending("b", np.array([0.0, 0.0, 0.0]), np.array([4.0, 0.0, 0.0]), np.array([0.0, 0.0, -0.01]),
                    radius=0.5)
    xyz = np.array([[2.0, 0.0, 0.0], [0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [1.0, 0.3, 0.0], [5.0, 0.0, 0.0],
                    [2.0, 0.6, 0.0], [-1.0, 0.0, 0.0]])
    g = b.field(xyz)
    assert np.allclose(g[0], [0, 0, -0.01]) and np.allclose(g[1:3], 0, atol=1e-15)
    assert np.allclose(g[3], [0, 0, -0.01 * np.sin(np.pi / 4)])   # a quarter along, off the axis
    assert np.allclose(g[4:], 0)                                  # beyond the span, outside the radius
    named = BeamBending("b", b.start, b.end, b.direction, points=("m",))
    assert np.allclose(named.at_points(["m", "x"], xyz[[0, 0]]), [[0, 0, -0.01], [0, 0, 0]])


def test_a_bulge_is_its_direction_at_the_centre_and_exp_minus_half_at_the_radius():
    d = np.array([0.0, 0.002, 0.0])
    b = BulgeField("u", np.array([1.0, 1.0, 1.0]), 0.5, d)
    xyz = np.array([[1.0, 1.0, 1.0], [1.5, 1.0, 1.0], [1.0, 1.0, 1.0 + 1.49], [1.0, 1.0, 1.0 + 1.51]])
    g = b.field(xyz)
    assert np.allclose(g[0], d) and np.allclose(g[1], np.exp(-0.5) * d)
    assert np.allclose(g[2], np.exp(-0.5 * 1.49 ** 2 / 0.25) * d) and np.allclose(g[3], 0)


def test_a_model_is_built_from_its_table_row():
    m = deformation_model({"name": "lid", "kind": "rigid", "points": ["1", 2], "translation": [0, 0, 1]})
    assert isinstance(m, RigidMotion) and m.points == ("1", "2") and not m.smooth
    assert deformation_model({"name": "b", "kind": "bulge", "centre": [0, 0, 0], "radius": 1.0,
                              "direction": [0, 0, 1]}).smooth


# --- the minimum detectable deformation against a brute-force calculation ---------------------

def similarity_basis(xyz, scale):
    """(3n, 6 or 7): translations, small rotations and scale of all points, row-major
    by point: the datum motions (built here independently of the code under test)."""
    n = len(xyz)
    c = xyz - xyz.mean(axis=0)
    cols = [np.tile(e, n) for e in np.eye(3)]
    cols += [np.cross(e, c).reshape(-1) for e in np.eye(3)]
    if scale:
        cols.append(c.reshape(-1))
    return np.stack(cols, axis=1)


def noncentrality(alpha, beta, h, f):
    """λ0 of a test of h dof at level α with power 1 − β (χ², or F with f dof)."""
    if np.isinf(f):
        crit = stats.chi2.ppf(1 - alpha, h)
        return optimize.brentq(lambda lam: stats.ncx2.sf(crit, h, lam) - (1 - beta), 1e-9, 1e4)
    crit = stats.f.ppf(1 - alpha, h, f)
    return optimize.brentq(lambda lam: stats.ncf.sf(crit, h, f, lam) - (1 - beta), 1e-9, 1e4)


def brute_force_a_min(a, g, scale, f, alpha=0.05, beta=0.20):
    """a_min = σ0 √(λ0 / gᵀ Q_dd⁺ g) (Marshall 1989 eq. 6.33) with Q_dd = 2 Q projected
    onto the datum of all points, its pseudo-inverse from its eigendecomposition."""
    n = a.net.n_points
    Q_dd = 2.0 * a.cofactors.joint(np.arange(n))
    G = similarity_basis(a.truth.xyz, scale)
    P = np.eye(3 * n) - G @ np.linalg.solve(G.T @ G, G.T)
    Qs = P @ Q_dd @ P.T
    w, V = np.linalg.eigh(0.5 * (Qs + Qs.T))
    keep = w > 1e-10 * w.max()
    pinv = (V[:, keep] / w[keep]) @ V[:, keep].T
    h = int(keep.sum())
    gv = g.reshape(-1)
    return np.sqrt(noncentrality(alpha, beta, h, f) / (gv @ pinv @ gv)), h


@pytest.fixture(scope="module")
def cube_analysis(tmp_path_factory):
    p = design_file(tmp_path_factory.mktemp("cube"), LID + BULGE)
    d = load_design(p)
    return d, analyse(d)


@pytest.mark.parametrize("variance", ["pooled", "a_priori"])
def test_a_min_matches_a_brute_force_calculation_from_the_covariance(tmp_path, variance):
    d = load_design(design_file(tmp_path, LID + BULGE + f'[sensitivity]\nvariance = "{variance}"\n'))
    a = analyse(d)
    sens = a.summary["sensitivity"]
    assert sens["scale"] is True  # neither scale bars nor control
    f = 2.0 * a.solution.redundancy if variance == "pooled" else np.inf
    ids = [str(i) for i in a.net.point_ids]
    for model, row in zip(d.deformations, sens["models"]):
        g = model.at_points(ids, a.truth.xyz)
        a_min, h = brute_force_a_min(a, g, True, f)
        assert row["h"] == h == 3 * a.net.n_points - 7
        assert row["a_min"] == pytest.approx(a_min, rel=1e-6)
        assert row["d_min_max_mm"] == pytest.approx(a_min * np.linalg.norm(g, axis=1).max() * 1000, rel=1e-6)


def test_with_control_the_s_transform_datum_has_no_scale(tmp_path):
    p = design_file(tmp_path, LID + '[control]\npoints = ["5", "9", "13", "17"]\nsigma = 0.001\n')
    p.write_text(p.read_text().replace('datum = "free"', 'datum = "control"'))
    d = load_design(p)
    a = analyse(d)
    row = a.summary["sensitivity"]["models"][0]
    assert a.summary["sensitivity"]["scale"] is False
    g = d.deformations[0].at_points([str(i) for i in a.net.point_ids], a.truth.xyz)
    a_min, h = brute_force_a_min(a, g, False, 2.0 * a.solution.redundancy)
    assert row["h"] == h == 3 * a.net.n_points - 6
    assert row["a_min"] == pytest.approx(a_min, rel=1e-6)


def test_doubling_the_shape_halves_a_min_and_keeps_d_min(tmp_path):
    one = analyse(load_design(design_file(tmp_path, LID, "one.toml"))).summary["sensitivity"]["models"][0]
    two = analyse(load_design(design_file(tmp_path, LID.replace("0.001]", "0.002]"), "two.toml")))
    two = two.summary["sensitivity"]["models"][0]
    assert two["a_min"] == pytest.approx(one["a_min"] / 2, rel=1e-9)
    assert two["d_min_max_mm"] == pytest.approx(one["d_min_max_mm"], rel=1e-9)


def test_a_rigid_motion_of_every_adjusted_point_is_not_detectable(cube_analysis):
    from kembla.adjust.design.sensitivity_design import model_sensitivity
    d, a = cube_analysis
    ids = [str(i) for i in a.net.point_ids]
    n = len(ids)
    Q = a.cofactors.joint(np.arange(n))
    w, V = np.linalg.eigh(Q.reshape(n, 3, n, 3)[np.arange(n), :, np.arange(n), :])
    everything = RigidMotion("all", tuple(ids), np.array([0.0, 0.0, 0.001]), np.array([0.0, 0.01, 0.0]))
    row = model_sensitivity(everything, ids, a.truth.xyz, 2 * Q, d.sensitivity, np.inf, w[:, -1], V[:, :, -1],
                            1000.0, d.targets)
    assert not row["detectable"] and row["a_min"] is None and row["d_min_max_mm"] is None


def test_a_network_too_large_for_the_dense_cofactors_is_one_line(cube_analysis, monkeypatch):
    from kembla.adjust import size_limits
    from kembla.adjust.design.sensitivity_design import sensitivity_summary
    from kembla.adjust.errors import InputError
    d, a = cube_analysis
    monkeypatch.setattr(size_limits, "memory_limit_bytes", lambda: 1000.0)
    with pytest.raises(InputError, match=r"the sensitivity of 21 points \(\[\[deformation\]\]: dense 63 x 63"):
        sensitivity_summary(d, a.net, a.truth.xyz, a.cofactors, a.solution.redundancy)


def test_risks_out_of_reach_of_a_small_redundancy_are_one_line(cube_analysis):
    """α = 1e-10 and β = 1e-6 are allowed, but no λ0 reaches that power with f = 2."""
    from dataclasses import replace
    from kembla.adjust.design.sensitivity_design import SensitivityOptions, sensitivity_summary
    from kembla.adjust.errors import InputError
    d, a = cube_analysis
    d = replace(d, sensitivity=SensitivityOptions(alpha=1e-10, beta=1e-6))
    with pytest.raises(InputError, match=r"\[sensitivity\]: alpha 1e-10 and beta 1e-06 need a larger redundancy"):
        sensitivity_summary(d, a.net, a.truth.xyz, a.cofactors, 1)


def projected_blocks(Q, xyz, scale):
    """(n, 3, 3) blocks of P Q Pᵀ, P the orthogonal projection off the datum motions of all
    points (the S-transformation onto all of them, formed here as a dense matrix)."""
    n = len(xyz)
    G = similarity_basis(xyz, scale)
    P = np.eye(3 * n) - G @ np.linalg.solve(G.T @ G, G.T)
    return (P @ Q @ P.T).reshape(n, 3, n, 3)[np.arange(n), :, np.arange(n), :]


MINIMAL = '[analysis]\ndatum = "minimal"\nfixed = [["5", "XYZ"], ["9", "XYZ"], ["13", "Z"]]\n'


@pytest.mark.parametrize("datum", ["free", "minimal"])
def test_each_moved_point_is_compared_with_its_worst_direction_in_the_datum_of_a_min(tmp_path, datum):
    """The worst direction and its σ come from one epoch's cofactors projected off the
    similarity motions of all points (as a_min's), not from the design's own datum."""
    p = design_file(tmp_path, LID)
    if datum == "minimal":
        p.write_text(p.read_text().replace('[analysis]\ndatum = "free"\n', MINIMAL))
    d = load_design(p)
    a = analyse(d)
    assert a.summary["datum"] == datum and a.summary["sensitivity"]["scale"] is True
    n = a.net.n_points
    blocks = projected_blocks(a.cofactors.joint(np.arange(n)), a.truth.xyz, True)
    index = {str(i): k for k, i in enumerate(a.net.point_ids)}
    lid = a.summary["sensitivity"]["models"][0]
    assert [p["id"] for p in lid["points"]] == ["1", "2", "3", "4"]
    for p in lid["points"]:
        w, V = np.linalg.eigh(blocks[index[p["id"]]])
        assert p["sigma_worst_mm"] == pytest.approx(np.sqrt(w[-1]) * 1000, rel=1e-6)
        assert abs(np.dot(p["worst_direction"], V[:, -1])) == pytest.approx(1.0, abs=1e-9)
        angle = np.degrees(np.arccos(min(abs(V[2, -1]), 1.0)))  # the lid moves along Z
        assert p["angle_deg"] == pytest.approx(angle, abs=1e-6)
        assert p["near_worst"] == (angle < 30.0)


COAL_LOADER_DATUMS = {  # (text, its replacement) in the study file
    "free": [],
    "minimal": [('datum = "free"', 'datum = "minimal"\nfixed = [["21", "XYZ"], ["23", "XYZ"], ["24", "Z"]]')],
    "control": [('datum = "free"', 'datum = "control"'),
                ("[analysis]", '[control]\npoints = ["21", "22", "23", "24"]\nsigma = 0.005\n\n[analysis]')],
}


def coal_loader_in_datum(tmp_path, datum):
    """studies/coal-loader-sensitivity.toml with its datum free, minimal (21, 23, 24z held)
    or on weighted control 21-24 (σ 5 mm), the S-transform's datum with scale in all three."""
    from pathlib import Path
    study = Path(__file__).resolve().parents[1] / "studies" / "coal-loader-sensitivity.toml"
    text = study.read_text().replace('file = "marshall/', f'file = "{(study.parent / "marshall").as_posix()}/')
    for was, now in COAL_LOADER_DATUMS[datum]:
        assert was in text
        text = text.replace(was, now)
    text = text.replace('variance = "pooled"', 'variance = "pooled"\nscale = true')
    p = tmp_path / f"coal-loader-{datum}.toml"
    p.write_text(text)
    return load_design(p)


def test_the_worst_directions_and_their_flags_do_not_depend_on_the_datum(tmp_path):
    """The coal loader's axles: the same flags, directions and σ along them whether the
    design's datum is free, minimal or weighted control (which adds a little information)."""
    rows = {}
    for datum in COAL_LOADER_DATUMS:
        s = analyse(coal_loader_in_datum(tmp_path, datum)).summary
        assert s["datum"] == datum and s["sensitivity"]["scale"] is True
        rows[datum] = {m["name"]: m for m in s["sensitivity"]["models"]}
    free = rows["free"]
    for datum in ("minimal", "control"):
        for name, m in rows[datum].items():
            assert [p["near_worst"] for p in m["points"]] == [p["near_worst"] for p in free[name]["points"]]
            for p, q in zip(m["points"], free[name]["points"]):
                assert abs(np.dot(p["worst_direction"], q["worst_direction"])) > np.cos(np.radians(1.0))
                assert p["angle_deg"] == pytest.approx(q["angle_deg"], abs=0.5)
                assert p["sigma_worst_mm"] == pytest.approx(q["sigma_worst_mm"], rel=0.02)
            assert m["a_min"] == pytest.approx(free[name]["a_min"], rel=0.01)
    assert free["axles-Y"]["n_near_worst"] == 2 and free["axles-X"]["n_near_worst"] == 0


def test_the_design_command_prints_and_writes_the_sensitivity(tmp_path, capsys):
    p = design_file(tmp_path, LID + BULGE)
    assert main(["design", str(p), "--out", str(tmp_path / "out"), "--no-pictures"]) == 0
    out = capsys.readouterr().out
    assert "sensitivity: F test" in out and "lid" in out and "bulge" in out
    s = json.loads((tmp_path / "out" / "summary.json").read_text())["sensitivity"]
    assert [m["name"] for m in s["models"]] == ["lid", "bulge"] and s["test"] == "F"
    assert all(m["detectable"] and m["d_min_max_mm"] > 0 for m in s["models"])


def test_the_sensitivity_picture_draws_each_d_min_on_its_point(cube_analysis, tmp_path):
    from kembla.experiments.design_plots import draw_all
    from kembla.experiments.sensitivity_plots import draw_sensitivity
    d, a = cube_analysis
    assert (tmp_path / "sensitivity.png") in draw_all(d, a, tmp_path)
    fig = draw_sensitivity(d, a)
    index = {str(i): k for k, i in enumerate(a.net.point_ids)}
    factors = []
    for m in a.summary["sensitivity"]["models"]:
        q = next(c for c in fig.axes[1].collections if c.get_gid() == f"d_min_XZ_{m['name']}")
        k = [index[p["id"]] for p in m["points"]]
        dz = np.array([p["d_min_mm"] for p in m["points"]])[:, [0, 2]]
        assert np.allclose(q.get_offsets(), a.truth.xyz[k][:, [0, 2]])
        arrows = np.stack([q.U, q.V], axis=1)
        factors.append(np.linalg.norm(arrows) / np.linalg.norm(dz))
        assert np.allclose(arrows, dz * factors[-1])
    assert np.allclose(factors, factors[0])   # one exaggeration for every model


# --- the design file's refusals -------------------------------------------------------

REFUSALS = [
    (LID.replace('translation = [0.0, 0.0, 0.001]\n', ''),
     "[[deformation]] #1: kind 'rigid' needs field 'translation' or 'rotation_deg'"),
    (LID.replace('"4"]', '"99"]'), "[[deformation]] #1 field 'points': unknown target '99'"),
    (LID.replace("0.001]", "0.0]"), "[[deformation]] #1 field 'translation': the shape is zero"),
    (BULGE.replace("[2.5, 0.0, 0.0]", "[50.0, 0.0, 0.0]"), "[[deformation]] #1: deformation 'bulge' moves no target"),
    (BULGE + "start = [0.0, 0.0, 0.0]\n", "[[deformation]] #1 field 'start': not used by kind 'bulge'"),
    (BULGE.replace("radius = 2.0\n", ""), "[[deformation]] #1: kind 'bulge' needs field 'radius'"),
    (LID + LID, "[[deformation]] #2 field 'name': deformation 'lid' is given twice"),
    (LID.replace('["1", "2", "3", "4"]', "[" + ", ".join(f'"{i}"' for i in range(1, 22)) + "]"),
     "[[deformation]] #1 field 'points': a rigid motion of every target is a motion of the datum"),
    ("[sensitivity]\nalpha = 0.1\n", "[sensitivity]: no [[deformation]] to test"),
    (LID + "[sensitivity]\nalpha = 1.5\n", "[sensitivity] field 'alpha': must lie between 0"),
    (LID + "[sensitivity]\nalpha = 0.9\nbeta = 0.2\n", "[sensitivity] field 'alpha': 0.9 is outside [1e-10, 0.5]"),
    (LID + "[sensitivity]\nalpha = 1e-17\n", "[sensitivity] field 'alpha': 1e-17 is outside [1e-10, 0.5]"),
    (LID + "[sensitivity]\nalpha = 0.05\nbeta = 0.95\n",
     "[sensitivity] field 'beta': 0.95 is outside [1e-06, 1 - alpha = 0.95): the power 1 - beta must exceed"),
    (LID + "[sensitivity]\nbeta = 1e-7\n", "[sensitivity] field 'beta': 1e-07 is outside [1e-06, 1 - alpha"),
    (LID + '[optimise]\nmeasure = "deformation_mm"\ndeformation = "roof"\n',
     "[optimise] field 'deformation': unknown deformation 'roof' (known: lid)"),
    ('[optimise]\nmeasure = "deformation_mm"\n', "[optimise] field 'measure': 'deformation_mm' needs a [[deformation]]"),
]


@pytest.mark.parametrize("extra, message", REFUSALS, ids=[m.split(": ", 1)[-1][:40] for _, m in REFUSALS])
def test_a_bad_deformation_is_one_line_and_exit_status_2(tmp_path, capsys, extra, message):
    p = design_file(tmp_path, extra)
    rc = main(["design", str(p), "--out", str(tmp_path / "out"), "--no-pictures"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert message in lines[0], lines[0]


# --- the optimiser's deformation measure ------------------------------------------------

OPTIMISE = """
[optimise]
measure = "deformation_mm"
deformation = "lid"
[[optimise.candidate_ring]]
n = 6
convergence_deg = 60
distance = 8.0
axis = [0, 0, 1]
[[optimise.candidate_ring]]
n = 6
convergence_deg = 120
distance = 8.0
axis = [0, 0, 1]
start_deg = 30
"""


@pytest.mark.slow
def test_the_optimiser_meets_a_minimum_detectable_deformation(tmp_path):
    from kembla.adjust.design.optimise import criterion_value, optimise
    d = load_design(design_file(tmp_path, LID + BULGE + OPTIMISE))
    out = optimise(d)
    assert out["measure"] == "deformation_mm" and out["met"]
    by_label = {s.label: s for s in d.candidates}
    s = analyse(d, [by_label[label] for label in out["stations"]]).summary  # evaluated again
    lid = next(m for m in s["sensitivity"]["models"] if m["name"] == "lid")
    assert out["value"] == pytest.approx(lid["d_min_max_mm"], rel=1e-9)
    assert lid["d_min_max_mm"] <= out["target"] and len(out["stations"]) < len(d.candidates)
    worst = max(m["d_min_max_mm"] for m in s["sensitivity"]["models"])
    assert criterion_value(s, "deformation_mm") == pytest.approx(worst)


def test_the_shipped_coal_loader_example_finds_the_depth_its_worst_direction():
    """Five normal stations looking along +Y: depth (Y) is every point's worst direction,
    so the axles' movement along Y lies near it and needs a larger d_min than along X."""
    from pathlib import Path
    d = load_design(Path(__file__).resolve().parents[1] / "studies" / "coal-loader-sensitivity.toml")
    models = {m["name"]: m for m in analyse(d).summary["sensitivity"]["models"]}
    along_y, along_x = models["axles-Y"], models["axles-X"]
    assert all(abs(p["worst_direction"][1]) > 0.8 for p in along_y["points"])
    assert along_y["n_near_worst"] > 0 and along_x["n_near_worst"] == 0
    assert along_y["d_min_max_mm"] > 1.5 * along_x["d_min_max_mm"]


EDGE = """
[design]
name = "edge"
seed = 3
[camera]
catalogue = "jena_umk_10_1318"
[object]
shape = "box"
extents = [0.2, 0.2, 0.2]
centre = [0.0, 0.0, -3.0]
[targets]
layout = "file"
file = "targets.csv"
diameter = 0.05
[visibility]
margin_px = 10
max_incidence_deg = 70
[analysis]
datum = "free"
[[ring]]
n = 6
convergence_deg = 60
distance = 10.0
axis = [0, 0, 1]
[[deformation]]
name = "edge"
kind = "bulge"
centre = [2.5, 0.0, 0.3]
radius = 0.6
direction = [0.001, 0.0, 0.0]
[optimise]
measure = "deformation_mm"
target = 1.3
[[optimise.candidate_ring]]
n = 6
convergence_deg = 120
distance = 10.0
axis = [0, 0, 1]
[[optimise.candidate_ring]]
n = 6
convergence_deg = 100
distance = 10.0
axis = [0, 0, 1]
start_deg = 30
"""


def edge_design(tmp_path):
    """A 5 x 5 grid of upward-facing targets and target 't' on the +X edge facing +X,
    a bulge centred on t: the hand-made ring of steep stations sees t in one image only
    (incidence limit 70°), so t is not adjusted; low candidate stations on the +X side see it."""
    grid = [f"{k + 1},{x},{y},0.0,0,0,1" for k, (x, y) in
            enumerate((x, y) for x in np.linspace(-2, 2, 5) for y in np.linspace(-2, 2, 5))]
    (tmp_path / "targets.csv").write_text("\n".join(["id,X,Y,Z,nx,ny,nz"] + grid + ["t,2.5,0.0,0.3,1,0,0"]) + "\n")
    p = tmp_path / "edge.toml"
    p.write_text(EDGE)
    return load_design(p)


def test_d_min_max_is_over_the_adjusted_targets_and_the_optimiser_counts_an_unseen_move_as_infinite(tmp_path):
    from kembla.adjust.design.optimise import criterion_value
    s = analyse(edge_design(tmp_path)).summary
    edge = s["sensitivity"]["models"][0]
    assert edge["not_adjusted"] == ["t"] and edge["detectable"]
    assert edge["d_min_max_point"] != "t" and np.isfinite(edge["d_min_max_mm"])
    assert criterion_value(s, "deformation_mm") == np.inf


@pytest.mark.slow
def test_the_optimiser_does_not_gain_by_not_seeing_a_moved_target(tmp_path):
    """Without t the largest |d_min| is that of t's neighbours (the bulge at 0.62 of its
    peak), smaller than with t: the chosen network must still adjust t and meet the target."""
    from kembla.adjust.design.optimise import optimise
    d = edge_design(tmp_path)
    out = optimise(d)
    by_label = {s.label: s for s in d.candidates}
    edge = analyse(d, [by_label[label] for label in out["stations"]]).summary["sensitivity"]["models"][0]
    assert out["met"] and edge["not_adjusted"] == []
    assert out["value"] == pytest.approx(edge["d_min_max_mm"], rel=1e-9) and edge["d_min_max_mm"] <= 1.3


@pytest.mark.slow
def test_at_a_min_the_global_test_sees_the_axles_but_localisation_rarely_recovers_the_group(tmp_path):
    """d_min is that of the global congruency test: epochs drawn from the design's
    cofactors (noise N(0, Q_X), vᵀPv ~ χ²(f)) with the axles moved by a_min g are
    rejected in 1 − β of the surveys, but localisation finds exactly the four axles in few."""
    from kembla.adjust.congruency import Epoch, congruency_test, localise
    d = coal_loader_in_datum(tmp_path, "free")
    a = analyse(d)
    n, ids, xyz, f1 = a.net.n_points, [str(i) for i in a.net.point_ids], a.truth.xyz, a.solution.redundancy
    Q = a.cofactors.joint(np.arange(n))
    w, V = np.linalg.eigh(Q)
    root = V * np.sqrt(np.clip(w, 0.0, None))
    model = next(m for m in d.deformations if m.name == "axles-Y")
    g = model.at_points(ids, xyz)
    a_min = next(m for m in a.summary["sensitivity"]["models"] if m["name"] == "axles-Y")["a_min"]
    rng = np.random.default_rng(7)
    surveys, rejected, exact = 300, 0, 0
    for _ in range(surveys):  # a loop over simulated surveys
        e1, e2 = (Epoch(ids, xyz + (root @ rng.standard_normal(3 * n)).reshape(n, 3) + k * a_min * g, Q,
                        float(rng.chisquare(f1)), f1) for k in (0, 1))
        rejected += congruency_test(e1, e2, scale=True, alpha=0.05, variance="pooled").rejected
        exact += set(localise(e1, e2, alpha=0.05, scale=True, variance="pooled").moved) == set(model.points)
    assert abs(rejected / surveys - 0.80) < 3 * np.sqrt(0.16 / surveys)
    assert exact / surveys < 0.15
