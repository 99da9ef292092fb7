"""Inputs that would need more memory than the machine has, and special files as
inputs: the cases of docs/bad-input.md about resources (``adjust.size_limits``,
``adjust.tables.regular_file``). The cases give ``--memory-limit`` so that the line
does not depend on the memory of the machine that runs them."""

import os

from refusals import Case, copy_example, copy_study, edit

LIMIT = ["--memory-limit", "12"]

HUGE_CAMERA = """[camera]
id = "huge"
c = 50.0
width_px = 100000
height_px = 100000
pixel_pitch_mm = 0.001
"""


def _spacing(d):
    edit(copy_study(d, as_name="d.toml"), "spacing = 0.15", "spacing = 1e-4")
    edit(d / "d.toml", "diameter = 0.012", "diameter = 1e-4\nmargin = 0.012")   # 0.1 mm targets: no overlap
    return ["design", "d.toml", "--out", "out", *LIMIT]


def _huge_camera_study(d):
    """The demo study with a camera of 1e5 x 1e5 pixels instead of its catalogue camera."""
    study = copy_study(d)
    edit(study, 'catalogue = "machine_vision_2mp"', HUGE_CAMERA.replace("[camera]\n", "", 1))
    return study


def _render_huge(d):
    _huge_camera_study(d)
    return ["render", "s.toml", "--out", "out", *LIMIT]


def _measure_huge(d):
    _huge_camera_study(d)
    (d / "images").mkdir()
    (d / "images" / "R1.1.png").write_bytes(b"")   # never read: refused before any image is
    (d / "m.toml").write_text('[images]\nfolder = "images"\n\n[identification]\nsource = "design"\n'
                              'design = "s.toml"\n')
    return ["measure", "m.toml", "--out", "out", *LIMIT]


def _fifo(name, command="adjust"):
    def prepare(d):
        copy_example(d)
        (d / name).unlink()
        os.mkfifo(d / name)
        return [command, "project.toml" if command == "adjust" else "measure.toml", "--out", "out"]
    return prepare


def _tiny_limit(command):
    def prepare(d):
        if command == "adjust":
            copy_example(d)
            return ["adjust", "project.toml", "--out", "out", "--memory-limit", "0.001"]
        copy_study(d)
        return ["design", "s.toml", "--out", "out", "--no-pictures", "--memory-limit", "0.001"]
    return prepare


def _zero_limit(d):
    copy_study(d)
    return ["design", "s.toml", "--out", "out", "--memory-limit", "0"]


CASES = [
    Case("`spacing = 1e-4` with 0.1 mm targets on a 1 m cube (used all 24 GiB and was killed)", "design", _spacing,
         "kembla design: error: d.toml: [targets] spacing = 0.0001 m gives 4.8e8 targets x 8 stations "
         "(about 71 GB for the targets and 648 GB for visibility); the limit is 12 GB "
         "(--memory-limit or KEMBLA_MEMORY_LIMIT_GB)"),
    Case("a camera of 1e5 x 1e5 px (crashed, leaving a half-written cache/scene)", "render", _render_huge,
         "kembla render: error: s.toml: camera 'huge' of 100000 x 100000 px (about 1.0 TB for each image and "
         "39 kB for the scene); the limit is 12 GB (--memory-limit or KEMBLA_MEMORY_LIMIT_GB)"),
    Case("a camera of 1e5 x 1e5 px", "measure", _measure_huge,
         "kembla measure: error: m.toml: image 'R1.1': camera 'huge' of 100000 x 100000 px (about 120 GB); "
         "the limit is 12 GB (--memory-limit or KEMBLA_MEMORY_LIMIT_GB)"),
    Case("a FIFO as the observation table (blocked for ever)", "adjust", _fifo("markpts.txt"),
         "kembla adjust: error: project.toml: [observations] field 'file': not a regular file: markpts.txt"),
    Case("a FIFO as the images table (blocked for ever)", "measure", _fifo("images.txt", "measure"),
         "kembla measure: error: measure.toml: [images] field 'file': not a regular file: images.txt"),
    Case("`--memory-limit 0.001` (1 MB) for the DBAT example", "adjust", _tiny_limit("adjust"),
         "kembla adjust: error: project.toml: the adjustment of 2074 observations of 100 points in 21 images "
         "(about 6.7 MB); the limit is 1.0 MB (--memory-limit or KEMBLA_MEMORY_LIMIT_GB)"),
    Case("`--memory-limit 0.001` (1 MB) for the demo design", "design", _tiny_limit("design"),
         "kembla design: error: s.toml: [targets] spacing = 0.15 m gives 245 targets x 8 stations (about 37 kB "
         "for the targets and 3.6 MB for visibility); the limit is 1.0 MB (--memory-limit or KEMBLA_MEMORY_LIMIT_GB)"),
    Case("`--memory-limit 0`", "design", _zero_limit,
         "kembla design: error: --memory-limit must be a positive number of GB, got 0.0"),
]


def _fifo_targets(d):
    edit(copy_study(d), 'layout = "grid"\nspacing = 0.15', 'layout = "file"\nfile = "t.csv"')
    edit(d / "s.toml", "facing = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]]\n", "")
    os.mkfifo(d / "t.csv")
    return ["design", "s.toml", "--out", "out"]


CASES.append(Case("a FIFO as the target file (blocked for ever)", "design", _fifo_targets,
                  "kembla design: error: t.csv: not a regular file"))
