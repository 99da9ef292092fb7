"""Networks that cannot be adjusted, and renders that cannot be made: the cases of
docs/bad-input.md about geometry rather than file syntax."""

import numpy as np

from networks import ring, write_project
from refusals import STUDIES, Case


def _two_images_from_one_place(d):
    X0 = np.array([[0.0, -3.0, 0.5], [0.0, -3.0, 0.5]])
    p = write_project(d / "p", X0, np.random.default_rng(3).uniform(-0.5, 0.5, (30, 3)), [])
    return ["adjust", str(p.relative_to(d)), "--out", "out"]


def _coplanar_without_kappa(d):
    rng = np.random.default_rng(1)
    xyz = np.c_[rng.uniform(-0.5, 0.5, (60, 2)), np.zeros(60)]
    p = write_project(d / "p", ring(6, 2.0, 57.3), xyz, ["c", "xp", "yp", "K1", "K2", "P1", "P2"])
    return ["adjust", str(p.relative_to(d)), "--out", "out"]


def _nothing_visible(d):
    text = (STUDIES / "cube-render.toml").read_text().replace("min_diameter_px = 3", "min_diameter_px = 300")
    (d / "s.toml").write_text(text)
    return ["render", "s.toml", "--out", "out"]


CASES = [
    Case("two images taken from the same place", "adjust", _two_images_from_one_place, 'kembla adjust: error: 30 point(s) seen only along nearly parallel rays (less than 0.2° apart): 1, 2, 3, 4, 5 and 25 more, in images I1, I2; were these images taken from the same place?'),
    Case("coplanar points, the principal point self-calibrated, no kappa rotations", "adjust",
         _coplanar_without_kappa, 'kembla adjust: error: not converged in 30 iterations: the network is ill-conditioned: correlations rx of image I4 and Z0 of image I4 (+100.00 %); rx of image I3 and Z0 of image I3 (+100.00 %); rx of image I5 and Z0 of image I5 (+100.00 %); yp of camera cam and rx of image I4 (-100.00 %); the points are (nearly) coplanar: a self-calibration needs strongly convergent images rotated about their axes (kappa) to separate the interior orientation from the exterior'),
    Case("a render in which no target is visible", "render", _nothing_visible, 'kembla render: error: s.toml: no target is visible in any image (back-facing 180, too small 180): check the stations, the camera and [visibility]'),
]


def _wrong_column_names(d):
    p = write_project(d / "p", ring(), np.random.default_rng(2).uniform(-0.5, 0.5, (30, 3)), [])
    obs = p.parent / "obs.csv"
    obs.write_text(obs.read_text().replace("image, point, x_px", "img, pt, x_px", 1))
    return ["adjust", str(p.relative_to(d)), "--out", "out"]


CASES.append(Case("wrong column names in the header of an observation table", "adjust", _wrong_column_names, "kembla adjust: error: p/obs.csv:1: header has no column 'image' (found: img, pt, x_px, y_px, sigma_px)"))
