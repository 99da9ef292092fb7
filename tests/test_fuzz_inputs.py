"""Property-based fuzzing of every kind of input file: project files, observation
tables, design files, study files, measure files and images, each mutated at random
from a shipped example (a value replaced by a nasty one, a field of the file's schema
inserted, lines dropped, duplicated or cut, bytes that are not text, CSV fields
mangled, PNG files broken). Whatever the input, kembla answers with exit status 0, 1 or
2, never a traceback, and for 2 with exactly one ``kembla <command>: error:`` line.

The commands run in-process (``kembla.experiments.cli.main``). A study is stopped when
it is about to render: up to there it reads and checks its files (the schema, the
design, the render plan with its visibility and size checks, the approximations), the
rendering itself is tested elsewhere. Hypothesis runs derandomized, so the examples are
the same in every run."""

import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs

from kembla.experiments.cli import main

ROOT = Path(__file__).resolve().parents[1]
DBAT = ROOT / "examples" / "dbat-camcal"
STUDY = ROOT / "studies" / "cube-render.toml"

pytestmark = pytest.mark.slow

# 200 examples of each kind (KEMBLA_FUZZ_EXAMPLES=N for a longer search)
FUZZ = settings(max_examples=int(os.environ.get("KEMBLA_FUZZ_EXAMPLES", "200")), deadline=None,
                derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large])

# TOML values that are wrong somewhere: empty, out of range, of another type, unclosed,
# huge, not ASCII, dates, the names of other choices
NASTY = ["", "0", "-1", "1", "2", "3.5", "-0.0", "1e400", "-1e400", "nan", "inf", "-inf", "1e-300", "1e300",
         "0.0000001", "999999999999", "-999999999999", "9223372036854775807", "99999999999999999999", "0x10",
         "1_000", "+1", "true", "false", '"text"', '""', '"x"', '"' + "x" * 5000 + '"', '"ü∂ƒ© 日本"', '"\\u0000"',
         '"../../etc/passwd"', '"/"', '"."', "[]", "[1, 2]", "[0, 0, 0]", "[1, 0, 0]", "[1e400, 0, 0]",
         "[[1, 2], [3]]", '["c", "xp", "nonsense"]', '["1", "2"]', '[["1", "2"]]', '[["1", "XYZ"]]', "{}",
         "{a = 1}", '{c = 0.1}', '"', "[[", "[", "{", "1979-05-27", "12:00:00", '"free"', '"minimal"',
         '"control"', '"image"', '"point"', '"camera"', '"a_priori"', '"retro"', '"printed"', '"ellipse"',
         '"lsm"', '"dark"', '"auto"', '"truth"', '"adjustment"', '"coded"', '"design"', '"box"', '"grid"']

# CSV fields that are wrong somewhere: empty, not numbers, numbers Python's float() takes
# but a table should not (1_0, Arabic-Indic and full-width digits), huge, quoted, padded
NASTY_FIELDS = ["", " ", "x", "nan", "NaN", "inf", "-inf", "Infinity", "1e999", "-1e999", "1e300", "-1e300",
                "1e-300", "0", "-0", "-0.1", "-1", "1_0", "٣", "１２", "0x1p3", '"', '""', "'1'", "1,2", "\t",
                "\x00", "\ufeff1", "9" * 400, "ü", "2", "97", "1001", "CP1", "C4040Z", "images/none.JPG", "/",
                "P8250021.JPG"]

JUNK = ["\x00", "\ufeff", "\r", "\r\n", "\x1b[31m", "\u202e", "\ud7ff", "#", "=", "[", "]", '"', "'", "\\", "\t",
        "é", "\U0001F600"]


def _doc_fields(*docs) -> list[tuple[str, str]]:
    """(table, field) of every row of the field tables of these docs: the schema's own
    names (tests/test_schemas.py checks that the docs and the schemas agree)."""
    found = []
    for doc in docs:
        for m in re.finditer(r"^\| `(\[\[?[\w.]+\]\]?)` \| `(\w+)` \|", (ROOT / "docs" / doc).read_text(), re.M):
            found.append((m.group(1), m.group(2)))
    return found


PROJECT_FIELDS = _doc_fields("project-file.md")
DESIGN_FIELDS = _doc_fields("design-file.md")
STUDY_FIELDS = DESIGN_FIELDS + _doc_fields("render.md", "study.md")
MEASURE_FIELDS = _doc_fields("measure.md")


PLAUSIBLE = ["0.01", "0.5", "1", "3", "4", "10", "100", "true", "false", "[0.0, 0.0, 1.0]", "[1, 2]", "[0.1, 0.2]"]


def _value(data) -> str:
    """A TOML value: a nasty one, a plausible one, or a number drawn anywhere in its range."""
    kind = data.draw(hs.sampled_from(["nasty", "nasty", "plausible", "float", "int"]))
    if kind == "plausible":
        return data.draw(hs.sampled_from(PLAUSIBLE))
    if kind == "float":
        x = data.draw(hs.floats(allow_nan=True, allow_infinity=True))
        return {float("inf"): "inf", float("-inf"): "-inf"}.get(x, "nan" if x != x else repr(x))
    if kind == "int":
        return str(data.draw(hs.integers(-2 ** 70, 2 ** 70)))
    return data.draw(hs.sampled_from(NASTY))


FACTORS = [0, -1, 1e-9, 1e-3, 0.1, 0.5, 0.99, 1.01, 2, 10, 1000, 1e9]
_NUMBER = re.compile(r"(?<![\w.])-?\d+(\.\d*)?([eE][-+]?\d+)?(?![\w.])")


def _scaled(text: str, data) -> str:
    """Every number of the text times one factor: values that pass the schema's types
    and may still be absurd (a ring inside the object, a pixel a metre wide)."""
    factor = data.draw(hs.sampled_from(FACTORS))

    def times(m):
        x = float(m.group(0)) * factor
        whole = m.group(1) is None and m.group(2) is None and float(factor).is_integer()
        return str(int(x)) if whole else repr(x)
    return _NUMBER.sub(times, text)


def _mutate_toml(text: str, data, fields: list) -> str:
    """One or two random edits of a TOML file."""
    for _ in range(data.draw(hs.sampled_from([1, 1, 1, 2]))):
        lines = text.splitlines() or [""]
        k = data.draw(hs.integers(0, len(lines) - 1))
        what = data.draw(hs.sampled_from(["value", "value", "scale", "scale", "scale", "insert", "insert", "drop",
                                          "duplicate", "cut", "junk", "rename", "header"]))
        if what == "scale" and "=" in lines[k]:
            key, rest = lines[k].split("=", 1)
            lines[k] = key + "=" + _scaled(rest, data)
        elif what == "value" and "=" in lines[k]:
            lines[k] = lines[k].split("=")[0] + "= " + _value(data)
        elif what == "insert":
            table, name = data.draw(hs.sampled_from(fields))
            line = f"{name} = {_value(data)}"
            header = next((j for j, ln in enumerate(lines) if ln.strip() == table), None)
            if header is None or table.startswith("[["):
                lines += ["", table, line]
            else:
                lines.insert(header + 1, line)
        elif what == "drop":
            del lines[k]
        elif what == "duplicate":
            lines.insert(k, lines[k])
        elif what == "rename" and "=" in lines[k]:
            key, rest = lines[k].split("=", 1)
            lines[k] = key.strip()[:-1] + data.draw(hs.sampled_from(["_", "x", "", "é", " x"])) + " =" + rest
        elif what == "header":
            lines.insert(k, data.draw(hs.sampled_from(["[camera]", "[[camera]]", "[study]", "[render]", "[x]",
                                                       "[[ring]]", "[datum]", "[]", "[[]]", "[render.sensor]"])))
        text = "\n".join(lines) + "\n"
        text = _cut_or_junk(text, what, data)
    return text


def _cut_or_junk(text: str, what: str, data) -> str:
    """The text cut short at a random place, or with junk put in at one ("cut", "junk")."""
    if what == "cut":
        return text[:data.draw(hs.integers(0, len(text)))]
    if what == "junk":
        at = data.draw(hs.integers(0, len(text)))
        return text[:at] + data.draw(hs.sampled_from(JUNK)) + text[at:]
    return text


def _mutate_table(text: str, data) -> str:
    """One or two random edits of a CSV/txt table: a field, a row, the header, the
    separators, the encoding."""
    for _ in range(data.draw(hs.sampled_from([1, 1, 1, 2]))):
        rows = text.split("\n")
        k = data.draw(hs.integers(0, len(rows) - 1))
        what = data.draw(hs.sampled_from(["field", "field", "field", "scale", "scale", "scale", "drop", "duplicate",
                                          "cut", "column", "less", "separator", "only_comments", "junk"]))
        fields = rows[k].split(",")
        if what == "scale":
            q = data.draw(hs.integers(0, len(fields) - 1))
            fields[q] = _scaled(fields[q], data)
            rows[k] = ",".join(fields)
        elif what == "field":
            fields[data.draw(hs.integers(0, len(fields) - 1))] = data.draw(hs.sampled_from(NASTY_FIELDS))
            rows[k] = ",".join(fields)
        elif what == "drop":
            del rows[k]
        elif what == "duplicate":
            rows.insert(k, rows[k])
        elif what == "column":
            rows[k] += "," + data.draw(hs.sampled_from(NASTY_FIELDS))
        elif what == "less":
            rows[k] = ",".join(fields[:-1])
        elif what == "separator":
            rows[k] = rows[k].replace(",", data.draw(hs.sampled_from([";", "\t", " ", ", ,", "|"])))
        elif what == "only_comments":
            rows = [r for r in rows if r.startswith("#")]
        text = "\n".join(rows)
        text = _cut_or_junk(text, what, data)
    return text


def _write(path: Path, text: str, data) -> None:
    """Write the text as UTF-8, or now and then in an encoding kembla does not read."""
    encoding = data.draw(hs.sampled_from(["utf-8"] * 18 + ["latin-1", "utf-16"]))
    path.write_bytes(text.encode(encoding, errors="replace"))


def _answer(capfd, command: str, argv: list) -> int:
    """Run ``kembla`` in-process: its exit status, checked to be 0, 1 or 2, with no
    traceback and for 2 exactly one error line of the command."""
    capfd.readouterr()
    rc = main([str(a) for a in argv])
    err = capfd.readouterr().err
    assert "Traceback" not in err, err
    assert rc in (0, 1, 2), err
    if rc == 2:
        errors = [ln for ln in err.splitlines() if ln.startswith(f"kembla {command}: error:")]
        assert len(errors) == 1, err
    stray = [ln for ln in err.splitlines() if not ln.startswith(("kembla ", "  "))]
    assert not stray, err  # nothing from a library: a warning of numpy, OpenCV, libpng
    _log(command, rc, (err.strip().splitlines() or [""])[-1])
    return rc


def _log(command: str, outcome, line: str) -> None:
    """With KEMBLA_FUZZ_LOG=FILE, each example's outcome and last line go to FILE: how
    deep the examples reach (how many pass the schemas, which checks refuse them)."""
    if os.environ.get("KEMBLA_FUZZ_LOG"):
        with open(os.environ["KEMBLA_FUZZ_LOG"], "a", encoding="utf-8") as log:
            log.write(f"{command}\t{outcome}\t{line[:200]}\n")


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A folder for the examples (each in a folder of its own, removed after it)."""
    return tmp_path_factory.mktemp("fuzz")


@contextmanager
def _example_folder(work: Path):
    """A fresh folder under ``work`` for one example, removed after it."""
    folder = Path(tempfile.mkdtemp(dir=work))
    try:
        yield folder
    finally:
        shutil.rmtree(folder)


def _dbat(folder: Path) -> Path:
    for f in DBAT.iterdir():
        if f.is_file():
            shutil.copy(f, folder / f.name)
    return folder / "project.toml"


@FUZZ
@given(data=hs.data())
def test_fuzzed_project_files(work, capfd, data):
    with _example_folder(work) as folder:
        project = _dbat(folder)
        _write(project, _mutate_toml(project.read_text(), data, PROJECT_FIELDS), data)
        _answer(capfd, "adjust", ["adjust", project, "--out", folder / "out", "--quiet"])


@FUZZ
@given(data=hs.data())
def test_fuzzed_observation_tables(work, capfd, data):
    with _example_folder(work) as folder:
        project = _dbat(folder)
        table = folder / data.draw(hs.sampled_from(["markpts.txt", "markpts.txt", "images.txt", "control-fixed.txt"]))
        _write(table, _mutate_table(table.read_text(), data), data)
        _answer(capfd, "adjust", ["adjust", project, "--out", folder / "out", "--quiet"])


@FUZZ
@given(data=hs.data())
def test_fuzzed_design_files(work, capfd, data):
    with _example_folder(work) as folder:
        design = folder / "design.toml"
        _write(design, _mutate_toml(STUDY.read_text(), data, DESIGN_FIELDS), data)
        _answer(capfd, "design", ["design", design, "--out", folder / "out", "--no-pictures", "--quiet"])


class _AboutToRender(Exception):
    """Raised in place of rendering: the study has read and checked its files."""


def _checks_before_rendering(study_path, out, noiseless=False, progress=None, task_map=None):
    """What ``render.photographs.render_study`` does before it renders: the render plan
    (design, settings, visibility, truth, size limits), the sensor; then the study's
    approximations, which come next."""
    from kembla.experiments.study_file import design_context, study_measure_options, study_options
    from kembla.adjust.toml_fields import load_toml
    from kembla.render.photographs import RenderPlan
    from kembla.render.sensor_model import SensorModel
    plan = RenderPlan.from_study(study_path)
    SensorModel.from_dict(plan.settings.sensor)
    doc = load_toml(Path(study_path))
    design_context(plan.design, study_options(Path(study_path), doc), study_measure_options(Path(study_path), doc),
                   plan.settings.seed, study_path)
    raise _AboutToRender


@FUZZ
@given(data=hs.data())
def test_fuzzed_study_files(work, capfd, monkeypatch, data):
    import kembla.render.photographs as photographs
    monkeypatch.setattr(photographs, "render_study", _checks_before_rendering)
    with _example_folder(work) as folder:
        study = folder / "study.toml"
        text = STUDY.read_text() + "\n[study]\ndraws = 0\n\n[measure.centre]\nestimator = \"centroid\"\n"
        _write(study, _mutate_toml(text, data, STUDY_FIELDS), data)
        try:
            _answer(capfd, "study", ["study", study, "--out", folder / "out", "--quiet"])
        except _AboutToRender:
            err = capfd.readouterr().err
            assert "Traceback" not in err and not [ln for ln in err.splitlines() if not ln.startswith("  ")], err
            _log("study", "render", "about to render")


@pytest.fixture(scope="module")
def rendered(work):
    """The study rendered once: its folder (images, truth) and one image's PNG bytes."""
    out = work / "render"
    assert main(["render", str(STUDY), "--out", str(out), "--quiet"]) == 0
    return out


MEASURE_FILE = """[images]
file = "images.txt"

[detection]
polarity = "bright"
block = 51
min_area = 6

[centre]
estimator = "centroid"
margin_px = 4

[identification]
source = "truth"
design = "{design}"
truth = "{truth}"
gate_px = 4
"""


def _measure_folder(folder: Path, rendered: Path, image: bytes | None = None) -> Path:
    """A measure file of image R1.1 of the render, or of these PNG bytes in its place."""
    shutil.copy(STUDY, folder / "study.toml")
    png = folder / "R1.1.png"
    png.write_bytes(image if image is not None else (rendered / "images" / "R1.1.png").read_bytes())
    (folder / "images.txt").write_text("id, path\nR1.1, R1.1.png\n")
    measure = folder / "measure.toml"
    measure.write_text(MEASURE_FILE.format(design="study.toml", truth=rendered.as_posix()))
    return measure


@FUZZ
@given(data=hs.data())
def test_fuzzed_measure_files(work, rendered, capfd, data):
    with _example_folder(work) as folder:
        measure = _measure_folder(folder, rendered)
        _write(measure, _mutate_toml(measure.read_text(), data, MEASURE_FIELDS), data)
        _answer(capfd, "measure", ["measure", measure, "--out", folder / "out", "--quiet"])


BROKEN = ["random", "truncated", "flipped", "header_only"]
OTHER_KIND = ["depth", "colour", "size", "one_pixel", "other_format"]
CONTENT = ["constant", "noise", "inverted", "speckle", "scaled", "shifted", "patch", "saturated"]


def _broken_file(data, kind: str, good: bytes) -> bytes:
    if kind == "random":
        return data.draw(hs.binary(max_size=2000))
    if kind == "truncated":
        return good[:data.draw(hs.integers(0, len(good) - 1))]
    if kind == "header_only":
        return good[:data.draw(hs.sampled_from([8, 16, 33, 41]))]
    b = bytearray(good)
    for _ in range(data.draw(hs.integers(1, 8))):
        b[data.draw(hs.integers(0, len(b) - 1))] = data.draw(hs.integers(0, 255))
    return bytes(b)


def _other_kind(data, kind: str, img: np.ndarray):
    """The image as another depth, colour, size or file format: (image, extension)."""
    import cv2
    if kind == "depth":
        return ((img >> 8).astype(np.uint8) if data.draw(hs.booleans()) else img.astype(np.float32)), \
            data.draw(hs.sampled_from([".png", ".tiff"]))
    if kind == "colour":
        return np.dstack([img] * data.draw(hs.sampled_from([3, 4]))), data.draw(hs.sampled_from([".png", ".tiff"]))
    if kind == "size":
        h, w = data.draw(hs.integers(1, 400)), data.draw(hs.integers(1, 400))
        return cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST), ".png"
    if kind == "one_pixel":
        return img[:1, :1], data.draw(hs.sampled_from([".png", ".tiff"]))
    ext = data.draw(hs.sampled_from([".tiff", ".jpg", ".bmp", ".pgm"]))
    return ((img >> 8).astype(np.uint8) if ext in (".jpg", ".bmp") else img), ext


def _other_content(data, kind: str, img: np.ndarray) -> np.ndarray:
    """The camera's size and depth, other pixels."""
    rng = np.random.default_rng(data.draw(hs.integers(0, 2 ** 32 - 1)))
    top = np.iinfo(img.dtype).max
    if kind == "constant":
        return np.full_like(img, data.draw(hs.sampled_from([0, 1, 255, 32768, top])))
    if kind == "noise":
        return rng.integers(0, data.draw(hs.sampled_from([2, 256, top + 1])), img.shape).astype(img.dtype)
    if kind == "inverted":
        return top - img
    if kind == "speckle":
        out = img.copy()
        hit = rng.random(img.shape) < data.draw(hs.sampled_from([0.001, 0.01, 0.1, 0.5]))
        out[hit] = rng.choice([0, top], int(hit.sum()))
        return out
    if kind == "scaled":
        return np.clip(img * data.draw(hs.sampled_from([0.0, 0.001, 0.1, 3.0, 100.0, 1e6])), 0, top).astype(img.dtype)
    if kind == "shifted":
        return np.roll(img, (data.draw(hs.integers(-40, 40)), data.draw(hs.integers(-40, 40))), axis=(0, 1))
    if kind == "patch":
        out = img.copy()
        r, c = data.draw(hs.integers(0, img.shape[0] - 1)), data.draw(hs.integers(0, img.shape[1] - 1))
        out[r:r + data.draw(hs.integers(1, 200)), c:c + data.draw(hs.integers(1, 200))] = data.draw(
            hs.sampled_from([0, top]))
        return out
    return np.where(img > np.median(img), top, img).astype(img.dtype)  # saturated


def _fuzzed_png(data, good: bytes) -> bytes:
    """Bytes for the image file of a camera of 256 x 192 px and 16 bits: a broken PNG
    or random bytes, an image of another depth, colour, size or file format, or one of
    the right size with other pixels (constant, noise, speckle, saturated, ...)."""
    import cv2
    img = cv2.imdecode(np.frombuffer(good, np.uint8), cv2.IMREAD_UNCHANGED)
    kind = data.draw(hs.sampled_from(BROKEN + OTHER_KIND + CONTENT * 2))
    if kind in BROKEN:
        return _broken_file(data, kind, good)
    ext = ".png"
    if kind in OTHER_KIND:
        img, ext = _other_kind(data, kind, img)
    else:
        img = _other_content(data, kind, img)
    ok, enc = cv2.imencode(ext, img)
    assert ok, (kind, ext, img.dtype, img.shape)
    return enc.tobytes()


@FUZZ
@given(data=hs.data())
def test_fuzzed_images(work, rendered, capfd, data):
    with _example_folder(work) as folder:
        png = _fuzzed_png(data, (rendered / "images" / "R1.1.png").read_bytes())
        measure = _measure_folder(folder, rendered, png)
        _answer(capfd, "measure", ["measure", measure, "--out", folder / "out", "--quiet"])
