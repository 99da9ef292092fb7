"""Malformed observation tables, missing files, command-line arguments and output
folders: the cases of docs/bad-input.md that are not about one schema field."""

import os

from refusals import STUDIES, Case, append, copy_example, copy_study, edit

ADJUST = ["adjust", "project.toml", "--out", "out"]


def _project(*edits, text=None, file="markpts.txt"):
    """A prepare: the DBAT example with (old, new) edits of ``file``, or ``text`` appended."""
    def prepare(d):
        copy_example(d)
        for old, new in edits:
            edit(d / file, old, new)
        if text is not None:
            append(d / file, text)
        return ADJUST
    return prepare


def _first_row_field(column, value, file="markpts.txt"):
    """A prepare: the DBAT example with one field of the first data row of ``file`` replaced."""
    def prepare(d):
        copy_example(d)
        lines = (d / file).read_text().splitlines()
        k = next(i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#"))
        fields = [f.strip() for f in lines[k].split(",")]
        fields[column] = value
        lines[k] = ", ".join(fields)
        (d / file).write_text("\n".join(lines) + "\n")
        return ADJUST
    return prepare


def _extra_column_on_images(d):
    copy_example(d)
    lines = (d / "images.txt").read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#"))
    lines[k] += ", C4040Z"
    (d / "images.txt").write_text("\n".join(lines) + "\n")
    return ADJUST


def _points_file(text):
    """A prepare: the DBAT example with a [points] file of ``text``."""
    def prepare(d):
        copy_example(d)
        (d / "points.txt").write_text(text)
        append(d / "project.toml", '\n[points]\nfile = "points.txt"\n')
        return ADJUST
    return prepare


def _missing(name):
    def prepare(d):
        copy_example(d)
        (d / name).unlink()
        return ADJUST
    return prepare


def _fifo_project(d):
    os.mkfifo(d / "project.toml")
    return ADJUST


def _folder_project(d):
    (d / "project.toml").mkdir()
    return ADJUST


def _out_is_a_file(command):
    def prepare(d):
        source = str(copy_example(d).name) if command == "adjust" else copy_study(d, "cube-render.toml").name
        (d / "afile").write_text("keep me")
        return [command, source, "--out", "afile"]
    return prepare


def _out_of_users_files(d):
    copy_study(d, "cube-render.toml")
    (d / "mine").mkdir()
    (d / "mine" / "notes.txt").write_text("keep")
    return ["design", "s.toml", "--out", "mine", "--no-pictures"]


def _out_under_proc(d):
    copy_example(d)
    return ["adjust", "project.toml", "--out", "/proc/kembla-cannot-write-here", "--quiet"]


def _study_args(*extra, study="cube-render.toml"):
    def prepare(d):
        copy_study(d, study)
        return ["study", "s.toml", "--out", "out", *map(str, extra)]
    return prepare


def _empty_observations(d):
    copy_example(d)
    (d / "markpts.txt").write_text("# nothing\n")
    return ADJUST


PORT = 9   # the discard port: nothing listens on it on a test machine


def _no_render_table(command):
    def prepare(d):
        text = (STUDIES / "cube-render.toml").read_text()
        (d / "d.toml").write_text(text[:text.index("[render")])
        return [command, "d.toml", "--out", "out"]
    return prepare


def _missing_study(d):
    return ["study", "missing.toml", "--out", "out"]


CASES = [
    Case("malformed TOML", "adjust", _project(("[images]", "[images"), file="project.toml"),
         "kembla adjust: error: project.toml: not valid TOML: Expected ']' at the end of a table declaration (at line 18, column 8)"),
    Case("not a number in an observation table", "adjust", _project((" 1,    3, 1217.8557", " 1,    3, 12x7.8557")),
         "kembla adjust: error: markpts.txt:4: field 'x_px': '12x7.8557' is not a number"),
    Case("a truncated row of an observation table", "adjust",
         _project((" 1,    3, 1217.8557, 1456.1798, 0.1", " 1,    3, 1217.8557")), 'kembla adjust: error: markpts.txt:4: 3 fields where the other rows have 5: a missing column?'),
    Case("an extra column on one row of a file without a header (\"camera missing\" on another line)", "adjust",
         _extra_column_on_images, 'kembla adjust: error: images.txt:3: 3 fields where the other rows have 2: an extra column?'),
    Case("an empty number field (\"header has no column 'image'\")", "adjust",
         _project((" 1,    3, 1217.8557", " 1,    3, ")), "kembla adjust: error: markpts.txt:4: field 'x_px' is empty"),
    Case("an unknown image id in the observations", "adjust", _project((" 1,    3, 1217.8557", "99,    3, 1217.8557")),
         "kembla adjust: error: markpts.txt:4: field 'image': unknown image '99' (not in images.txt)"),
    Case("an unknown point id (a points file that does not list it)", "adjust", _points_file("# id, X, Y, Z\n2, 0.28, 1.14, 0\n"), "kembla adjust: error: markpts.txt:4: field 'point': unknown point '3' (not in points.txt or the control file)"),
    Case("nan in an observation table", "adjust", _project(("1456.1798", "nan")), "kembla adjust: error: markpts.txt:4: field 'y_px': nan is not finite"),
    Case("a negative image sigma", "adjust", _project(("1456.1798, 0.1", "1456.1798, -0.1")), "kembla adjust: error: markpts.txt:4: field 'sigma_px': must be positive, got -0.1"),
    Case("a duplicated observation", "adjust", _project(text=" 1,    3, 1217.9, 1456.2, 0.1\n"), "kembla adjust: error: markpts.txt:2077: duplicated observation of point '3' in image '1' (also line 4)"),
    Case("a target seen in one image", "adjust", _project(text=" 1, 555, 1000.0, 1000.0, 0.1\n"), 'kembla adjust: error: 1 point(s) seen in fewer than two images and not controlled: 555; each needs at least two rays'),
    Case("a datum that fixes neither rotation nor scale", "adjust",
         _project(('type = "control"', 'type = "minimal"\nfixed = [["1001", "XYZ"]]'), file="project.toml"), "kembla adjust: error: datum defect of 4 (rotation about X; rotation about Y; rotation about Z; scale): the observations do not fix them; add control points, fixed coordinates or scale bars, or use datum 'free'"),
    Case("a camera with zero principal distance", "adjust", _project(("c = 7.5", "c = 0"), file="project.toml"), "kembla adjust: error: project.toml: [[camera]] #1 field 'c': must be positive, got 0"),
    Case("`c = 1e300` (an SVD traceback)", "adjust", _project(("c = 7.5", "c = 1e300"), file="project.toml"), "kembla adjust: error: project.toml: [[camera]] #1 field 'c': must lie between 0 and 100000.0 (exclusive), got 1e+300"),
    Case("`x_px = 1e300` (a traceback)", "adjust", _first_row_field(2, "1e300"), "kembla adjust: error: markpts.txt:3: field 'x_px': 1e+300 px lies outside image '1' (its format is 2272 x 1704 px)"),
    Case("an observation at x = -50000 px (\"singular … K2, K3\")", "adjust", _first_row_field(2, "-50000"), "kembla adjust: error: markpts.txt:3: field 'x_px': -50000 px lies outside image '1' (its format is 2272 x 1704 px)"),
    Case("`sigma_px = 1e-300` (numpy warnings, then \"points behind camera\")", "adjust",
         _first_row_field(4, "1e-300"), "kembla adjust: error: markpts.txt:3: field 'sigma_px': 1e-300 px is not the precision of a measurement (between 1e-06 and 10000 px)"),
    Case("the observation file missing", "adjust", _missing("markpts.txt"), "kembla adjust: error: project.toml: [observations] field 'file': file not found: markpts.txt"),
    Case("the images file missing", "adjust", _missing("images.txt"), "kembla adjust: error: project.toml: [images] field 'file': file not found: images.txt"),
    Case("the control file missing", "adjust", _missing("control-fixed.txt"), "kembla adjust: error: project.toml: [control] field 'file': file not found: control-fixed.txt"),
    Case("an observation file without data rows", "adjust", _empty_observations, 'kembla adjust: error: markpts.txt: no data rows'),
    Case("an unknown `[variance_components]` grouping", "adjust",
         _project(("[datum]", '[variance_components]\nby = ["point", "photo"]\n\n[datum]'), file="project.toml"), "kembla adjust: error: project.toml: [variance_components] field 'by': unknown grouping 'photo' (known: point, image, camera), got ['point', 'photo']"),
    Case("a misspelt `[variance_components]` field", "adjust",
         _project(("[datum]", '[variance_components]\nby = ["image"]\nmin_redundncy = 3\n\n[datum]'),
                  file="project.toml"), "kembla adjust: error: project.toml: [variance_components]: unknown field 'min_redundncy' (did you mean 'min_redundancy'?)"),
    Case("a FIFO as the project file (blocked for ever)", "adjust", _fifo_project, 'kembla adjust: error: project.toml: not a regular file'),
    Case("a folder as the project file", "adjust", _folder_project, 'kembla adjust: error: project.toml: not a regular file'),
    Case("`--out` an existing file", "adjust", _out_is_a_file("adjust"), 'kembla adjust: error: --out afile: exists and is not a folder'),
    Case("`--out` an existing file", "render", _out_is_a_file("render"), 'kembla render: error: --out afile: exists and is not a folder'),
    Case("`--out` an existing file", "design", _out_is_a_file("design"), 'kembla design: error: --out afile: exists and is not a folder'),
    Case("`--out` an existing file", "study", _out_is_a_file("study"), 'kembla study: error: --out afile: exists and is not a folder'),
    Case("`--out` a folder of the user's own files", "design", _out_of_users_files, 'kembla design: error: --out mine: holds files kembla did not write; give a new or an empty folder'),
    Case("`--out` under /proc (a traceback)", "adjust", _out_under_proc, 'kembla adjust: error: --out /proc/kembla-cannot-write-here: cannot write there: No such file or directory'),
    Case("`--workers 0` (ran two workers)", "study", _study_args("--workers", 0), 'kembla study: error: --workers must be at least 1, got 0'),
    Case("`--draws 1` (nan variances, 100 % false alarms)", "study", _study_args("--draws", 1),
         "kembla study: error: --draws: a Monte Carlo needs at least 2 draws (0 for none), got 1"),
    Case("`--draws -1`", "study", _study_args("--draws", -1), 'kembla study: error: --draws must be >= 0'),
    Case("an unreachable `--scheduler` (found after the study's own run and a 30 s wait)", "study",
         _study_args("--draws", 2, "--scheduler", f"tcp://127.0.0.1:{PORT}", "--quiet"), 'kembla study: error: --scheduler tcp://127.0.0.1:9: cannot connect (Connection refused)'),
    Case("a render file without `[render]` (rendered with defaults)", "render", _no_render_table("render"), 'kembla render: error: d.toml: no [render] table: a study or render file needs one, even if empty (its fields and defaults: docs/render.md)'),
    Case("a study file without `[render]`", "study", _no_render_table("study"), 'kembla study: error: d.toml: no [render] table: a study or render file needs one, even if empty (its fields and defaults: docs/render.md)'),
    Case("a missing study file", "study", _missing_study, 'kembla study: error: missing.toml: study file not found'),
]


def _measure_one(image):
    """A prepare: the DBAT example's measure file on one image, written by ``image(path)``."""
    def prepare(d):
        copy_example(d)
        (d / "one.txt").write_text("# id, path\n1, x.png\n")
        edit(d / "measure.toml", 'file = "images.txt"', 'file = "one.txt"')
        image(d / "x.png")
        return ["measure", "measure.toml", "--out", "out"]
    return prepare


def _black_image(path):
    import cv2
    import numpy as np
    cv2.imwrite(str(path), np.zeros((1704, 2272), np.uint8))


def _small_image(path):
    import cv2
    import numpy as np
    cv2.imwrite(str(path), np.full((100, 120), 128, np.uint8))


CASES += [
    Case("a folder named like an image (`x.png`)", "measure", _measure_one(lambda p: p.mkdir()), 'kembla measure: error: x.png: not a regular file'),
    Case("an image that is not one", "measure", _measure_one(lambda p: p.write_bytes(b"not a png")), 'kembla measure: error: x.png: cannot read the image'),
    Case("an image missing", "measure", _measure_one(lambda p: None), 'kembla measure: error: x.png: file not found'),
    Case("an image of another size than the camera", "measure", _measure_one(_small_image), 'kembla measure: error: x.png: image is 120 x 100 px, the camera 2272 x 1704'),
    Case("an all-black image (\"0 of 0 identified\", exit 0)", "measure", _measure_one(_black_image), 'kembla measure: error: x.png: no target found (pixel values 0 to 0): check the exposure, [detection] polarity and sizes'),
]


def _not_converging_quietly(d):
    copy_example(d)
    edit(d / "project.toml", "[datum]", "[solver]\nmax_iterations = 2\n\n[datum]")
    return [*ADJUST, "--quiet"]


CASES += [
    Case("`--quiet` and an adjustment that does not converge (exit 1, nothing printed)", "adjust",
         _not_converging_quietly, '  NOT converged in 2 iterations; sigma0 = 1.6127, image sigma 0.1613 px a posteriori (0.1 px a priori, RMS), redundancy 3725', exit=1),
]


def _input_inside_out(d):
    """The observations read from the folder the results are to replace."""
    copy_example(d)
    (d / "out").mkdir()
    (d / "out" / ".kembla-output").write_text("")
    (d / "markpts.txt").rename(d / "out" / "markpts.txt")
    edit(d / "project.toml", 'file = "markpts.txt"', 'file = "out/markpts.txt"')
    return ADJUST


def _out_is_here(d):
    copy_example(d)
    return ["adjust", "project.toml", "--out", "."]


CASES += [
    Case("an input file inside `--out` (a successful run deleted it with the earlier results)", "adjust",
         _input_inside_out, 'kembla adjust: error: --out out: holds markpts.txt, an input of this run; give another folder'),
    Case("`--out .` (failed after saying it wrote, leaving a staging folder inside)", "adjust", _out_is_here, 'kembla adjust: error: --out .: is the current folder or holds it; give a folder below it'),
]


def _header(new_header):
    """A prepare: the DBAT example's observations under a header of our own."""
    def prepare(d):
        copy_example(d)
        text = (d / "markpts.txt").read_text()
        (d / "markpts.txt").write_text(new_header + "\n" + text)
        return ADJUST
    return prepare


def _exterior(rows, observed=False):
    """A prepare: the DBAT example with an [exterior] file of ``rows``."""
    def prepare(d):
        copy_example(d)
        (d / "eo.txt").write_text("image, X0, Y0, Z0, omega_deg, phi_deg, kappa_deg\n" + "\n".join(rows) + "\n")
        edit(d / "project.toml", "[datum]", '[exterior]\nfile = "eo.txt"\n'
             + ("observed = true\n" if observed else "") + "\n[datum]")
        return ADJUST
    return prepare


def _numeric_labels(d):
    copy_example(d)
    lines = [ln for ln in (d / "control-fixed.txt").read_text().splitlines() if not ln.startswith("#")]
    (d / "control-fixed.txt").write_text("\n".join(ln.replace(",CP", ",") for ln in lines) + "\n")
    edit(d / "project.toml", "fixed = true", "fixed = true")
    return ADJUST


def _control_sigma_twice(d):
    copy_example(d)
    edit(d / "project.toml", 'file = "control-fixed.txt"', 'file = "control-weighted.txt"\nsigma = 0.5')
    edit(d / "project.toml", "fixed = true", "fixed = false")
    return ADJUST


EO_ROW = "1, 0.5, -0.3, 1.6, -39.8, 0.5, -180"
CASES += [
    Case("`[observations] sigma_px` and a sigma column in the file (the column won without a word)", "adjust",
         _project(("[observations]", "[observations]\nsigma_px = 0.5"), file="project.toml"), "kembla adjust: error: project.toml: [observations]: field 'sigma_px': markpts.txt has its own sigma column; give one or the other"),
    Case("`[control] sigma` and a sigma column in the control file (the column won without a word)", "adjust",
         _control_sigma_twice, "kembla adjust: error: project.toml: [control]: field 'sigma': control-weighted.txt has its own sigma column; give one or the other"),
    Case("a header naming a column twice (the first was used)", "adjust",
         _header("image, point, x_px, x_px, y_px, sigma_px"), "kembla adjust: error: markpts.txt:1: header names column 'x_px' twice"),
    Case("a header naming one column by two of its spellings (`x` and `x_px`)", "adjust",
         _header("image, point, x, x_px, sigma_px"), "kembla adjust: error: markpts.txt:1: header names column 'x_px' twice (as 'x_px' and 'x')"),
    Case("an id with a quote in it (the CSV outputs did not read back)", "adjust",
         _project((" 1,    3, 1217.8557", ' 1,    "q3, 1217.8557')), 'kembla adjust: error: markpts.txt:4: field \'point\': \'"q3\' holds a quote ("), which CSV readers take for quoting'),
    Case("a control file of 5 numeric columns without a header, with fixed control (the label read as X)",
         "adjust", _numeric_labels, 'kembla adjust: error: control-fixed.txt: 5 numeric columns without a header: the second could be a label or the fifth a sigma; name them in a header line (id, label, X, Y, Z or id, X, Y, Z, sigma)'),
    Case("an approximate point listed twice in `[points]`", "adjust", _points_file("id, X, Y, Z\n2, 0.28, 1.14, 0\n2, 5, 5, 5\n"), "kembla adjust: error: points.txt:3: field 'id': point '2' is listed twice (also line 2)"),
    Case("an image of the `[exterior]` file that is not observed (ignored without a word)", "adjust",
         _exterior([EO_ROW, "99, 0, 0, 1, 0, 0, 0"]), "kembla adjust: error: eo.txt:3: field 'image': image '99' is not observed (an orientation for no image: a typing error?)"),
    Case("an image listed twice in the `[exterior]` file", "adjust", _exterior([EO_ROW, EO_ROW]), "kembla adjust: error: eo.txt:3: field 'image': image '1' is listed twice (also line 2)"),
    Case("observed exterior orientations without sigma columns (not observed at all, without a word)", "adjust",
         _exterior([EO_ROW], observed=True), "kembla adjust: error: project.toml: [exterior]: field 'observed': true needs the columns sigma_xyz and sigma_deg in eo.txt"),
    Case("a scale bar from a point to itself (an SVD traceback)", "adjust",
         _project(("[datum]", '[[distance]]\nfrom = "2"\nto = "2"\nlength = 0.2\nsigma = 1e-4\n\n[datum]'),
                  file="project.toml"), "kembla adjust: error: project.toml: [[distance]] #1: field 'to': '2' is also 'from': a distance needs two points"),
    Case("an output distance from a point to itself (numpy warnings and a row of nan)", "adjust",
         _project(('distances = [["2", "97"]', 'distances = [["2", "2"]'), file="project.toml"), "kembla adjust: error: project.toml: [output]: field 'distances': ['2', '2'] is one point, not a distance"),
]


CASES += [
    Case("`--memory-limit abc` (argparse's usage and the error: three lines)", "adjust",
         lambda d: [*ADJUST, "--memory-limit", "abc"], "kembla adjust: error: argument --memory-limit: invalid float value: 'abc' (see kembla adjust --help)"),
    Case("no `--out` (argparse's usage and the error: three lines)", "adjust", lambda d: ["adjust", "project.toml"],
         'kembla adjust: error: the following arguments are required: --out (see kembla adjust --help)'),
]


def _unobserved_control(d):
    copy_example(d)
    append(d / "control-fixed.txt", "9999,CPX,0.5,0.5,0\n")
    return ADJUST


CASES += [
    Case("a control point that no image observes (a misspelt id lost a control point without a word)", "adjust",
         _unobserved_control, '  warning: 1 control point(s) of control-fixed.txt observed in no image: 9999; they take no part in the adjustment', exit=0),
]


CASES += [
    Case("a `#` inside an id (\"a missing column?\", without saying why)", "adjust",
         _project((" 1,    3, 1217.8557", " 1,  a#3, 1217.8557")), "kembla adjust: error: markpts.txt:4: 2 fields where the other rows have 5: a missing column? (a '#' on this line starts a comment)"),
    Case("a 100,000-character field (echoed whole in the error line)", "adjust",
         _project((" 1,    3, 1217.8557", " 1,    3, 1217.8557" + "x" * 100000)), "kembla adjust: error: markpts.txt:4: field 'x_px': '1217.8557xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx'… (100009 characters) is not a number"),
]
