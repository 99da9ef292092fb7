"""Data snooping on a network where a rejection takes a point's last useful ray away,
and points on weakly intersecting rays in the plain adjustment.

The network: the convergent ring of ``adjust.simulate`` with a second image taken 2 mm
beside the first (the two see the same points along rays 0.04° apart) and one more
point seen only in those two and one other image. Blunders are injected where the truth
is known: on three ordinary observations, and on that point's ray in the third image,
across its epipolar line (so the test can see it). Rejecting it leaves the point two
nearly parallel rays: snooping must drop the point and go on, and the rejected list
must be exactly what is missing from the final network."""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust.bundle import SolverOptions
from kembla.adjust.datum import DatumSpec, helmert_fit
from kembla.adjust.diagnostics import WEAK_INTERSECTION_DEG, intersection_angle_deg
from kembla.adjust.errors import AdjustmentError
from kembla.adjust.network import Network, State
from kembla.adjust.run import ReliabilityOptions, run_adjustment
from kembla.adjust.simulate import convergent_network, look_at, perturbed, project_state
from kembla.adjust.snooping import snoop

sys.path.insert(0, str(Path(__file__).resolve().parent))
from networks import write_project_files  # noqa: E402

SOLVER = SolverOptions(tolerance=1e-8)
TWIN_OFFSET = 0.002      # the second image of the first station, 2 mm beside it
EXTRA = "lone"           # the point seen in the twin images and one more


def _with_twin_and_lone_point(rng, third=2, offset=TWIN_OFFSET, blunder_px=3.0, n_images=8):
    """The network, its truth and approximations, the index of the lone point's
    blunder and the indices of the three ordinary blunders (observation indices)."""
    sim = convergent_network(rng, n_images=n_images, n_points=50)
    net, truth = sim.net, sim.truth
    cam = net.cameras[0].camera
    # the twin: image 0's station moved sideways by ``offset``, looking at the same place
    side = np.cross(truth.X0[0], [0.0, 0.0, 1.0])
    X0 = np.vstack([truth.X0, truth.X0[0] + offset * side / np.linalg.norm(side)])
    R = np.concatenate([truth.R, truth.R[:1]])   # the same attitude
    twin = n_images
    lone_xyz = np.array([0.05, -0.02, 0.08])
    xyz = np.vstack([truth.xyz, lone_xyz])
    lone = len(truth.xyz)
    seen0 = net.obs_point[net.obs_image == 0]
    obs_image = np.concatenate([net.obs_image, np.full(len(seen0), twin), [0, twin, third]])
    obs_point = np.concatenate([net.obs_point, seen0, [lone, lone, lone]])
    template = Network(net.cameras, net.image_ids + [f"{twin + 1}"], np.zeros(n_images + 1, int),
                       net.point_ids + [EXTRA], obs_image, obs_point, np.zeros((len(obs_image), 2)),
                       np.full(len(obs_image), 0.1))
    truth2 = State(truth.io.copy(), R, X0, xyz)
    uv, _ = project_state(template, truth2, [cam])
    uv += rng.normal(0.0, 0.1, uv.shape)
    m = len(obs_image)
    k_lone = m - 1
    # the lone point's epipolar line in the third image: its projections along the ray of image 0
    ray = truth2.xyz[lone] - truth2.X0[0]
    along = State(truth.io, R, X0, np.vstack([xyz, truth2.X0[0] + 1.1 * ray]))
    probe = replace(template, obs_image=np.array([third, third]), obs_point=np.array([lone, len(xyz)]),
                    point_ids=template.point_ids + ["probe"])
    ends, _ = project_state(probe, along, [cam])
    e = (ends[1] - ends[0]) / np.linalg.norm(ends[1] - ends[0])
    uv[k_lone] += blunder_px * np.array([-e[1], e[0]])
    ordinary = rng.choice(np.flatnonzero(np.isin(obs_point, np.flatnonzero(np.bincount(obs_point) >= 5))),
                          3, replace=False)
    uv[ordinary] += rng.choice([-1.0, 1.0], (3, 2)) * 2.5
    bad = replace(template, obs_uv=uv)
    initial = perturbed(truth2, np.random.default_rng(1), 1e-3, 1.0)
    initial.io = sim.initial.io.copy()
    return bad, truth2, initial, k_lone, ordinary


def _pairs(net, idx=None) -> set:
    idx = np.arange(len(net.obs_point)) if idx is None else idx
    return {(net.image_ids[net.obs_image[i]], net.point_ids[net.obs_point[i]]) for i in idx}


@pytest.fixture(scope="module")
def network():
    return _with_twin_and_lone_point(np.random.default_rng(20261216))


def test_the_network_is_as_built(network):
    """The twins' rays 0.04° apart, the lone point's three rays well apart."""
    net, truth, _, k_lone, _ = network
    lone = net.point_ids.index(EXTRA)
    assert intersection_angle_deg(net, truth)[lone] > 20
    twins = np.isin(net.obs_image, [0, net.n_images - 1]) & (net.obs_point == lone)
    assert intersection_angle_deg(net, truth, twins)[lone] == pytest.approx(np.degrees(TWIN_OFFSET / 3.0), rel=0.05)


def test_snooping_drops_the_point_a_rejection_leaves_on_parallel_rays_and_goes_on(network):
    net, truth, initial, k_lone, ordinary = network
    lines = []
    result = run_adjustment(net, initial=initial, datum=DatumSpec("free"), solver=SOLVER,
                            reliability=ReliabilityOptions(test="baarda", reject=True), log=lines.append)
    assert result.snooping_stopped == "no observation above the boundary"
    tested = {(r.image, r.point) for r in result.rejected if r.reason == "test"}
    assert _pairs(net, np.r_[ordinary, k_lone]) <= tested   # every injected blunder found
    assert len(tested) <= 6
    # the lone point dropped, named, and said so
    assert [p.point for p in result.removed_points] == [EXTRA]
    why = result.removed_points[0]
    assert "less than 0.2° apart" in why.why and sorted(why.images) == sorted(["1", net.image_ids[-1]])
    assert any(line.startswith(f"dropped point {EXTRA}: after rejecting 3/{EXTRA} its rays are less than 0.2° apart")
               for line in lines), lines
    assert any(line.endswith("; stopped: no observation above the boundary") and "1 point(s) dropped" in line
               for line in lines), lines
    # the final network: the original minus exactly the rejected ones and the point's rays
    final = _pairs(result.network)
    lone_rays = _pairs(net, np.flatnonzero(net.obs_point == net.point_ids.index(EXTRA)))
    assert final == _pairs(net) - tested - lone_rays
    assert {(r.image, r.point) for r in result.rejected} == _pairs(net) - final
    assert len(result.rejected) == len(net.obs_point) - len(result.network.obs_point)
    assert EXTRA not in result.network.point_ids
    # the points agree with the truth (the blunders are out), after a similarity transformation
    ids = result.network.point_ids
    true = truth.xyz[[net.point_ids.index(p) for p in ids]]
    s, R, t = helmert_fit(result.state.xyz, true)
    err = s * result.state.xyz @ R.T + t - true
    assert np.sqrt((err ** 2).sum(axis=1)).max() < 1e-3


def test_a_rejection_after_which_the_network_cannot_be_adjusted_is_not_recorded(network):
    """With no point dropped for its parallel rays (a threshold of 0°), the rejection of
    the lone point's blunder makes the adjustment refuse: the snooping stops there, and
    the observation stays in the solution and out of the rejected list (it used to be
    listed as rejected while the final adjustment still had it)."""
    net, _, initial, k_lone, _ = network
    res = snoop(net, initial, DatumSpec("free"), SOLVER, min_intersection_deg=0.0)
    assert res.stopped.startswith(f"the adjustment failed after rejecting observation 3/{EXTRA} (kept")
    assert "nearly parallel rays" in res.stopped
    final = _pairs(res.solution.net)
    assert ("3", EXTRA) in final
    assert {(r.image, r.point) for r in res.rejected} == _pairs(net) - final
    assert not res.removed_points


def _two_ray_point(rng, angle_deg):
    """The convergent ring and one more point seen in two images ``angle_deg`` apart as
    seen from it (image 1 and a ninth image beside it)."""
    sim = convergent_network(rng, n_images=8, n_points=40)
    net, truth = sim.net, sim.truth
    cam = net.cameras[0].camera
    P = np.array([0.1, 0.05, -0.05])
    d = truth.X0[0] - P
    axis = np.cross(d, [0.0, 0.0, 1.0])
    axis /= np.linalg.norm(axis)
    a = np.radians(angle_deg)
    rot = d * np.cos(a) + np.cross(axis, d) * np.sin(a) + axis * (axis @ d) * (1 - np.cos(a))
    X0 = np.vstack([truth.X0, P + rot])
    R = np.concatenate([truth.R, look_at(X0[-1], np.zeros(3))[None]])
    seen = net.obs_point[net.obs_image == 0]
    obs_image = np.concatenate([net.obs_image, np.full(len(seen), 8), [0, 8]])
    obs_point = np.concatenate([net.obs_point, seen, [40, 40]])
    template = Network(net.cameras, net.image_ids + ["9"], np.zeros(9, int), net.point_ids + ["weak"], obs_image,
                       obs_point, np.zeros((len(obs_image), 2)), np.full(len(obs_image), 0.1))
    truth2 = State(truth.io.copy(), R, X0, np.vstack([truth.xyz, P]))
    uv, _ = project_state(template, truth2, [cam])
    net2 = replace(template, obs_uv=uv + rng.normal(0, 0.1, uv.shape))
    initial = perturbed(truth2, np.random.default_rng(2), 1e-3, 1.0)
    initial.io = sim.initial.io.copy()
    return net2, truth2, initial


@pytest.fixture(scope="module")
def weak_network():
    return _two_ray_point(np.random.default_rng(7), 0.8)


def test_a_point_on_weakly_intersecting_rays_is_named_in_a_warning(weak_network):
    net, truth, initial = weak_network
    assert 0.2 < intersection_angle_deg(net, truth)[net.point_ids.index("weak")] < WEAK_INTERSECTION_DEG
    lines = []
    result = run_adjustment(net, initial=initial, solver=SOLVER, log=lines.append)
    warning = ("warning: 1 point(s) on weakly intersecting rays (less than 2° apart): weak; their coordinates are "
               "poorly determined; [reliability] drop_weak_points = true drops them")
    assert warning in lines
    assert result.weak_points == ["weak"] and "weak" in result.network.point_ids
    # poorly determined indeed: its depth sigma many times its neighbours'
    k = result.network.point_ids.index("weak")
    sig = np.sqrt(np.einsum("kii->ki", result.covariance.cofactors.point_blocks())) * result.sigma0
    assert sig[k].max() > 20 * np.median(sig.max(axis=1))


def test_drop_weak_points_drops_exactly_those_and_the_adjustment_succeeds(weak_network):
    net, truth, initial = weak_network
    lines = []
    result = run_adjustment(net, initial=initial, solver=SOLVER, log=lines.append,
                            reliability=ReliabilityOptions(drop_weak_points=True))
    assert "dropped 1 point(s) on weakly intersecting rays (less than 2° apart): weak ([reliability] " \
           "drop_weak_points)" in lines
    assert not any(line.startswith("warning:") for line in lines)
    assert result.converged and result.weak_points == []
    assert sorted(result.network.point_ids) == sorted(p for p in net.point_ids if p != "weak")
    assert _pairs(result.network) == _pairs(net, np.flatnonzero(net.obs_point != net.point_ids.index("weak")))
    assert [p.point for p in result.removed_points] == ["weak"]


def test_rays_below_the_refusal_threshold_are_refused_or_dropped():
    """0.1° apart: the plain adjustment refuses, naming the point; with drop_weak_points
    the point goes and the adjustment succeeds."""
    net, truth, initial = _two_ray_point(np.random.default_rng(8), 0.1)
    with pytest.raises(AdjustmentError, match="1 point.s. seen only along nearly parallel rays .less than 0.2° "
                                              "apart.: weak, in images 1, 9"):
        run_adjustment(net, initial=truth, solver=SOLVER)
    result = run_adjustment(net, initial=initial, solver=SOLVER, reliability=ReliabilityOptions(drop_weak_points=True))
    assert result.converged and "weak" not in result.network.point_ids


def test_snooping_with_variance_components_drops_the_point_too(network):
    """The same with the snooping alternated with variance components by image."""
    from kembla.adjust.run import VarianceComponentOptions
    net, _, initial, k_lone, ordinary = network
    lines = []
    result = run_adjustment(net, initial=initial, solver=SOLVER, reliability=ReliabilityOptions(reject=True),
                            variance_components=VarianceComponentOptions(by=("image",)), log=lines.append)
    assert [p.point for p in result.removed_points] == [EXTRA]
    assert any(line.startswith(f"dropped point {EXTRA}:") for line in lines), lines
    tested = {(r.image, r.point) for r in result.rejected if r.reason == "test"}
    assert _pairs(net, np.r_[ordinary, k_lone]) <= tested
    assert {(r.image, r.point) for r in result.rejected} == _pairs(net) - _pairs(result.network)


def test_the_weak_point_warning_is_printed_with_quiet(weak_network, tmp_path, capsys, monkeypatch):
    """A warning, not progress: ``kembla adjust --quiet`` prints it on stderr too, and exits 0."""
    from kembla.experiments.cli import main
    net, truth, _ = weak_network
    approx = truth.xyz + np.random.default_rng(3).normal(0, 1e-3, truth.xyz.shape)
    p = write_project_files(tmp_path, net, approx, ("c", "xp", "yp", "K1", "K2", "K3", "P1", "P2", "B1", "B2"))
    monkeypatch.chdir(tmp_path)
    assert main(["adjust", p.name, "--out", "out", "--quiet"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert [line for line in err if "weakly" in line] == [
        "  warning: 1 point(s) on weakly intersecting rays (less than 2° apart): weak; their coordinates are poorly "
        "determined; [reliability] drop_weak_points = true drops them"]
    import json
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["weak_points"] == ["weak"] and summary["removed_points"] == []
    extra = "\n[reliability]\ndrop_weak_points = true\n"
    p = write_project_files(tmp_path, net, approx, ("c", "xp", "yp", "K1", "K2", "K3", "P1", "P2", "B1", "B2"), extra=extra)
    assert main(["adjust", p.name, "--out", "out", "--quiet"]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["weak_points"] == [] and [r["point"] for r in summary["removed_points"]] == ["weak"]


def test_the_line_of_a_point_dropped_before_the_adjustment_names_no_rejection(weak_network):
    net, _, initial = weak_network
    result = run_adjustment(net, initial=initial, solver=SOLVER, reliability=ReliabilityOptions(drop_weak_points=True))
    assert result.removed_points[0].line() == ("dropped point weak: its rays are less than 2° apart; its ray(s) in "
                                               "image(s) 1, 9 left out")
