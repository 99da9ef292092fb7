"""Refusals and warnings of the held-image datum, of points on weakly intersecting
rays and of data snooping when a rejection leaves a point without an intersection."""

import numpy as np

from refusals import Case, copy_example, edit
from test_snooping_network import _two_ray_point, _with_twin_and_lone_point

from networks import write_project_files

ALL_FREE = ("c", "xp", "yp", "K1", "K2", "K3", "P1", "P2", "B1", "B2")


def _held_image(d, fields: str, datum_type: str = "image") -> list[str]:
    """The DBAT example with its [datum] replaced by ``type`` and ``fields``."""
    p = copy_example(d)
    edit(p, '[datum]\ntype = "control"', f'[datum]\ntype = "{datum_type}"\n{fields}')
    return ["adjust", p.name, "--out", "out"]


def _weak_point(d, extra: str = "") -> list[str]:
    """A ring of 9 images and a point seen in two of them, 0.8° apart as seen from it."""
    net, truth, _ = _two_ray_point(np.random.default_rng(7), 0.8)
    approx = truth.xyz + np.random.default_rng(3).normal(0, 1e-3, truth.xyz.shape)
    p = write_project_files(d, net, approx, ALL_FREE, extra=extra)
    return ["adjust", p.name, "--out", "out"]


def _lone_point_snooped(d) -> list[str]:
    """Two images 2 mm apart, a point seen in those and one more with a blunder there,
    and data snooping with rejection."""
    net, truth, _, _, _ = _with_twin_and_lone_point(np.random.default_rng(20261216))
    approx = truth.xyz + np.random.default_rng(3).normal(0, 1e-3, truth.xyz.shape)
    p = write_project_files(d, net, approx, ALL_FREE, extra="\n[reliability]\nreject = true\n")
    return ["adjust", p.name, "--out", "out"]


CASES = [
    Case("a held-image datum naming an image that is not observed", "adjust",
         lambda d: _held_image(d, 'image = "99"\nscale_image = "2"'),
         "kembla adjust: error: project.toml: [datum] field 'image': image '99' is not observed "
         "(did you mean '9'?)"),
    Case("a held-image datum whose scale image is not observed", "adjust",
         lambda d: _held_image(d, 'image = "1"\nscale_image = "P8250022"'),
         "kembla adjust: error: project.toml: [datum] field 'scale_image': image 'P8250022' is not observed "
         "(observed: 1, 2, 3, 4, 5 and 16 more)"),
    Case("a held image with another datum type", "adjust",
         lambda d: _held_image(d, 'image = "1"', datum_type="control"),
         "kembla adjust: error: project.toml: [datum] field 'image': a held image needs type 'image', not 'control'"),
    Case("the scale image of a held-image datum is the held image", "adjust",
         lambda d: _held_image(d, 'image = "1"\nscale_image = "1"'),
         "kembla adjust: error: project.toml: [datum] field 'scale_image': '1' is the held image itself: "
         "scale needs a second image"),
    Case("a held-image datum's scale coordinate not X, Y or Z", "adjust",
         lambda d: _held_image(d, 'image = "1"\nscale_image = "2"\nscale_coordinate = "x"'),
         "kembla adjust: error: project.toml: [datum] field 'scale_coordinate': must be 'X', 'Y' or 'Z', got 'x'"),
    Case("a point seen along two rays 0.8° apart (adjusted without a word before)", "adjust", _weak_point,
         "  warning: 1 point(s) on weakly intersecting rays (less than 2° apart): weak; their coordinates are poorly "
         "determined; [reliability] drop_weak_points = true drops them", exit=0),
    Case("a point seen along two rays 0.8° apart, with drop_weak_points", "adjust",
         lambda d: _weak_point(d, "\n[reliability]\ndrop_weak_points = true\n"),
         "  dropped 1 point(s) on weakly intersecting rays (less than 2° apart): weak ([reliability] drop_weak_points)",
         exit=0),
    Case("data snooping rejects a blunder that leaves its point two nearly parallel rays (the snooping stopped "
         "there, and listed the observation as rejected though it stayed in)", "adjust", _lone_point_snooped,
         "  dropped point lone: after rejecting 3/lone its rays are less than 0.2° apart (0.0311°); "
         "its ray(s) in image(s) 1, 9 left out", exit=0),
]
