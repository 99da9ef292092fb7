"""Gross errors in real data: 20 blunders of 1-5 px injected into PhotoModeler's
marks of the DBAT camcal photographs. With the stochastic model the real photographs
need (examples/dbat-camcal/snooping.toml: weighted control, variance components by
point and image; docs/variance-components.md), Pope's test with automatic rejection
finds every blunder and rejects no more real observations than α allows (criterion:
within twice α of the coordinate tests, as on simulated clean data)."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kembla.adjust.project_file import initial_state, load_project
from kembla.adjust.variance_components import estimate_components, snoop_with_components

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "dbat-camcal"


def _snoop(pr, net):
    vc, ro = pr.variance_components, pr.reliability
    return snoop_with_components(net, initial_state(pr), pr.datum, pr.solver, vc["by"], ro["alpha"], ro["power"],
                                 ro["test"], ro["max_rejections"], ro["robust"], vc["min_redundancy"])


@pytest.fixture(scope="module")
def project():
    return load_project(EXAMPLE / "snooping.toml")


@pytest.fixture(scope="module")
def clean(project):
    return _snoop(project, project.net)


def test_clean_marks_reject_no_more_than_alpha(project, clean):
    res, comp = clean
    tests = 2 * len(project.net.obs_point)
    assert len(res.rejected) <= 2 * project.reliability["alpha"] * tests
    assert res.solution.sigma0 == pytest.approx(1.0, abs=0.05)
    assert comp.converged and comp.estimated["point"].all() and comp.estimated["image"].all()


def test_twenty_injected_blunders_are_all_found(project, clean):
    net = project.net
    rng = np.random.default_rng(20)
    idx = rng.choice(len(net.obs_point), 20, replace=False)
    size = rng.uniform(1.0, 5.0, 20)
    ang = rng.uniform(0, 2 * np.pi, 20)
    uv = net.obs_uv.copy()
    uv[idx] += np.stack([size * np.cos(ang), size * np.sin(ang)], axis=1)
    key = {(net.image_ids[net.obs_image[i]], net.point_ids[net.obs_point[i]]) for i in idx}
    res, comp = _snoop(project, replace(net, obs_uv=uv))
    got = {(r.image, r.point) for r in res.rejected}
    assert key <= got  # every blunder found, the 1.3 px one on a control point included
    real = got - key
    assert len(real) <= 2 * project.reliability["alpha"] * 2 * len(net.obs_point)
    # after rejection the points agree with the clean solution within their sigmas
    from kembla.adjust.covariance import Cofactors
    sol, ref = res.solution, clean[0].solution
    sd = np.sqrt(np.einsum("kii->ki", Cofactors(sol).point_blocks())) * sol.sigma0
    where = {p: k for k, p in enumerate(ref.net.point_ids)}
    d = sol.state.xyz - ref.state.xyz[[where[p] for p in sol.net.point_ids]]
    assert np.abs(d / sd).max() < 1.0


def test_fixed_control_on_the_warped_sheet_shows_in_the_control_points():
    """The DBAT reference's own set-up (the four corners held at Z = 0): three points make
    a plane, so the variance components give way on one control point, whose rays carry
    the sheet's twist (sigma factor 16, against at most 3.6 for any free point); with
    weighted control the twist appears in the adjusted coordinates instead."""
    fixed = load_project(EXAMPLE / "project.toml")
    comp, _ = estimate_components(fixed.net, initial_state(fixed), fixed.datum, fixed.solver, ("point", "image"))
    s = np.sqrt(comp.factors["point"])
    control = np.isin(fixed.net.point_ids, ["1001", "1002", "1003", "1004"])
    assert control.sum() == 4 and control[np.argmax(s)]
    assert s.max() > 3 * s[~control].max()
    weighted = load_project(EXAMPLE / "snooping.toml")
    comp, sol = estimate_components(weighted.net, initial_state(weighted), weighted.datum, weighted.solver,
                                    ("point", "image"))
    z = sol.state.xyz[weighted.net.control_point, 2]
    assert np.abs(z).min() > 0.0004   # every corner more than 0.4 mm off the plane (0.66 mm)


def test_the_weights_move_the_dbat_interior_orientation(project, clean):
    """The estimated weights move the principal point, the decentring terms and the
    affinity by many of their sigmas, while a correct model moves them by less than 3
    (test_variance_components.py): the camera is not one camera through the session
    (docs/variance-components.md). The object points hardly move."""
    from kembla.adjust.variance_components import weight_sensitivity
    res, comp = clean
    ws = weight_sensitivity(res.solution, comp, project.solver)
    io = ws["interior_shift_sigma"]["C4040Z"]
    assert abs(io["xp"]) > 5 and abs(io["yp"]) > 5 and abs(ws["largest_interior"]["shift_sigma"]) > 8
    assert ws["point_shift_sigma_max"] < 1
