"""Gross errors in real data (issue 7): 20 blunders of 1-5 px injected into PhotoModeler's
marks of the DBAT camcal photographs, found by Pope's τ test (σ0 estimated: the marks'
a priori 0.1 px is 1.6x too small) with automatic rejection."""

from dataclasses import replace
from pathlib import Path

import numpy as np

from adjust.project_file import initial_state, load_project
from adjust.snooping import snoop

PROJECT = Path(__file__).resolve().parents[1] / "examples" / "dbat-camcal" / "project.toml"


def test_twenty_injected_blunders_are_all_found():
    pr = load_project(PROJECT)
    net = pr.net
    rng = np.random.default_rng(20)
    idx = rng.choice(len(net.obs_point), 20, replace=False)
    size = rng.uniform(1.0, 5.0, 20)
    ang = rng.uniform(0, 2 * np.pi, 20)
    uv = net.obs_uv.copy()
    uv[idx] += np.stack([size * np.cos(ang), size * np.sin(ang)], axis=1)
    bad = replace(pr, net=replace(net, obs_uv=uv))
    key = {(net.image_ids[net.obs_image[i]], net.point_ids[net.obs_point[i]]) for i in idx}
    res = snoop(bad.net, initial_state(bad), pr.datum, pr.solver, 0.001, 0.8, "pope")
    got = {(r.image, r.point) for r in res.rejected}
    assert key <= got  # every blunder found, the 1.3 px one included
    # the real observations rejected are the data's own: the same test rejects them on the
    # clean marks too (a heavy tail, docs/reliability.md); the blunders add none
    clean = snoop(net, initial_state(pr), pr.datum, pr.solver, 0.001, 0.8, "pope")
    real = got - key
    assert len(real - {(r.image, r.point) for r in clean.rejected}) <= 2
    assert res.solution.sigma0 < 1.4 and abs(res.solution.sigma0 - clean.solution.sigma0) < 0.01
