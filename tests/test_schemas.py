"""Schemas of every input file (project, design, study, measure, render sections):
malformed keys and values give one error line naming the file, the table and the key,
with exit status 2; a one-letter typo of any table or camera field is caught with the
right did-you-mean; every shipped file still validates; and the field tables of the
docs list exactly the fields the schemas accept."""

import re
import shutil
import tomllib
from pathlib import Path

import pytest

from kembla.adjust.design.design_schema import DesignFile
from kembla.adjust.errors import InputError
from kembla.adjust.project_schema import CameraTable, ProjectFile
from kembla.adjust.schema import field_rows, nearest, validate
from kembla.adjust.units import MM_PER_UNIT, mm_per_unit
from kembla.experiments.cli import main
from kembla.experiments.study_schema import StudySections
from kembla.measure.measure_schema import MeasureFile
from kembla.render.settings_schema import RenderSection

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "dbat-camcal"
STUDIES = ROOT / "studies"


def fails(capsys, *args) -> str:
    """Run kembla: exit status 2, one line on stderr and no traceback; the line."""
    rc = main([str(a) for a in args])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def edit(path: Path, old: str, new: str):
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, 1))


@pytest.fixture
def project(tmp_path) -> Path:
    """The DBAT example project (valid), copied with its data files."""
    for name in ("project.toml", "markpts.txt", "images.txt", "control-fixed.txt"):
        shutil.copy(EXAMPLE / name, tmp_path / name)
    return tmp_path / "project.toml"


@pytest.fixture
def study(tmp_path) -> Path:
    """The demo study (valid): a design file with [render], [measure] and [study]."""
    shutil.copy(STUDIES / "cube-ring.toml", tmp_path / "s.toml")
    return tmp_path / "s.toml"


@pytest.fixture
def measure(tmp_path) -> Path:
    """The DBAT example's measure file (valid): images, detection, centre, identification."""
    for name in ("measure.toml", "project.toml", "images.txt"):
        shutil.copy(EXAMPLE / name, tmp_path / name)
    return tmp_path / "measure.toml"


def check(capsys, command, path, old, new, message, key):
    edit(path, old, new)
    line = fails(capsys, command, path, "--out", path.parent / "out")
    assert f"{path.name}: " in line and message in line, line
    assert f"'{key}'" in line or f"[{key}]" in line or f"[[{key}]]" in line, line
    return line


PROJECT_CASES = [  # (old, new, message, key)
    ("free = [", "fre = [", "[[camera]] #1: unknown field 'fre' (did you mean 'free'?)", "fre"),
    ("[datum]", "[datun]", "unknown table [datun] (did you mean [datum]?)", "datun"),
    ("[datum]", "[solver]\ntolerence = 1e-6\n\n[datum]", "[solver]: unknown field 'tolerence' "
     "(did you mean 'tolerance'?)", "tolerence"),
    ("[[camera]]", '[project]\nunits = "furlong"\n\n[[camera]]', "[project] field 'units': "
     "must be 'm', 'mm', 'cm' or 'km', got 'furlong'", "units"),
    ("width_px = 2272", "width_px = 2272.5", "[[camera]] #1 field 'width_px': must be a positive whole number "
     "(at most 1000000), got 2272.5", "width_px"),
    ("height_px = 1704", "height_px = -1704", "field 'height_px': must be a positive whole number", "height_px"),
    ("width_px = 2272", 'width_px = "2272"', "field 'width_px': must be a positive whole number (at most 1000000), "
     "got '2272'", "width_px"),
    ("c = 7.5", "c = nan", "[[camera]] #1 field 'c': must be a finite number, got nan", "c"),
    ("c = 7.5", "c = true", "field 'c': must be a finite number, got true", "c"),
    ("c = 7.5", "c = -7.5", "field 'c': must be positive, got -7.5", "c"),
    ('free = ["c", ', 'free = ["q", ', "field 'free': unknown parameter 'q' (known: c, xp,", "free"),
    ("c = 7.5", "c = 7.5\nweighted = { B2 = -1e-5 }", "field 'weighted.B2': must be positive", "weighted.B2"),
    ("c = 7.5", "c = 7.5\nweighted = { Q2 = 1e-5 }", "field 'weighted.Q2': unknown parameter 'Q2'", "weighted.Q2"),
    ("c = 7.5", "c = 7.5\nweighted = { B1 = 1e-5 }", "field 'weighted': 'B1' is also in 'free'", "weighted"),
    ("c = 7.5", "c = 7.5\nsensor_mm = [7.25, 5.44]", "field 'sensor_mm': give 'pixel_pitch_mm' or 'sensor_mm', "
     "not both", "sensor_mm"),
    ("pixel_pitch_mm = 0.00319110329", "pixel_pitch_mm = [0.0032, 0]", "field 'pixel_pitch_mm': must be a "
     "positive number or [px, py]", "pixel_pitch_mm"),
    ("c = 7.5", "c = 7.5\nper_image = 1", "field 'per_image': must be true or false, got 1", "per_image"),
    ('camera = "C4040Z"', 'camera = "C4040"', "[images] field 'camera': unknown camera 'C4040' (known: C4040Z)",
     "camera"),
    ('space = "corrected"', 'space = "corected"', "[observations] field 'space': must be 'image' or 'corrected'",
     "space"),
    ('type = "control"', 'type = "fixed"', "[datum] field 'type': must be 'free', 'minimal' or 'control'", "type"),
    ('type = "control"', 'type = "control"\npoints = ["1", "2"]', "[datum] field 'points': inner constraints over "
     "points need type 'free'", "points"),
    ('type = "control"', 'type = "free"\npoints = ["2", "nope"]', "[datum] field 'points': point 'nope' is not "
     "observed", "points"),
    ('type = "control"', 'type = "minimal"\nfixed = [["1", "XYW"]]', "[datum] field 'fixed': entries must be "
     "[point id, 'XYZ']", "fixed"),
    ("fixed = true", "fixed = true\nsigma = 0.001", "[control] field 'sigma': held control (fixed = true) takes "
     "no sigma", "sigma"),
    ("[datum]", "[reliability]\nalpha = 0.7\n\n[datum]", "[reliability] field 'alpha': must lie between 0 and 0.5 "
     "(exclusive), got 0.7", "alpha"),
    ("[datum]", '[reliability]\ntest = "none"\nreject = true\n\n[datum]', "[reliability] field 'reject': rejection "
     "needs a test", "reject"),
    ("[datum]", "[solver]\nmax_iterations = 2.5\n\n[datum]", "[solver] field 'max_iterations': must be a positive "
     "whole number", "max_iterations"),
    ("[datum]", '[[distance]]\nfrom = "2"\nlength = 0.2\nsigma = 1e-4\n\n[datum]', "[[distance]] #1: field 'to' "
     "is missing", "to"),
    ("[datum]", '[[distance]]\nfrom = "2"\nto = "97"\nlength = 0.2\nsigma = 0\n\n[datum]', "[[distance]] #1 field "
     "'sigma': must be positive, got 0", "sigma"),
    ("[datum]", '[[distance]]\nfrom = "2"\nto = "9999"\nlength = 0.2\nsigma = 1e-4\n\n[datum]', "[[distance]] #1 "
     "field 'to': point '9999' is not observed", "to"),
    ("[output]", '[output]\ncovariance = "posterior"', "[output] field 'covariance': must be 'a_posteriori' or "
     "'a_priori'", "covariance"),
    ("[output]", '[output]\njoint_points = ["2", "nope"]', "[output] field 'joint_points': point 'nope' is not "
     "observed", "joint_points"),
    ("[datum]", '[variance_components]\nby = "photo"\n\n[datum]', "[variance_components] field 'by': unknown "
     "grouping 'photo'", "by"),
    ("[images]", '[[camera]]\nid = "C4040Z"\nwidth_px = 2272\nheight_px = 1704\npixel_pitch_mm = 0.0032\nc = 7.5\n\n'
     "[images]", "[[camera]] #2 field 'id': camera id 'C4040Z' is given twice", "id"),
    ("[datum]", '[exterior]\nfile = "eo.txt"\nangles = "opk"\n\n[datum]', "[exterior] field 'angles': must be "
     "'omega_phi_kappa' or 'azimuth_tilt_kappa'", "angles"),
    ("[observations]", "observations = 3\n[observation]", "unknown table [observation] (did you mean "
     "[observations]?)", "observation"),
]


@pytest.mark.parametrize("old, new, message, key", PROJECT_CASES, ids=[c[3] + "-" + str(k) for k, c in
                                                                        enumerate(PROJECT_CASES)])
def test_malformed_project_files(capsys, project, old, new, message, key):
    check(capsys, "adjust", project, old, new, message, key)


DESIGN_CASES = [
    ("[[ring]]", "[[rings]]", "unknown table [rings] (did you mean [ring]?)", "rings"),
    ("xp = 0.02", "xq = 0.02", "[camera]: unknown field 'xq' (did you mean 'xp'?)", "xq"),
    ('catalogue = "machine_vision_2mp"', 'catalogue = "machine_vision_3mp"',
     "[camera] field 'catalogue': unknown camera 'machine_vision_3mp' (known: wild_p32,", "catalogue"),
    ('catalogue = "machine_vision_2mp"', 'catalogue = "machine_vision_2mp"\nc = 12.0',
     "[camera] field 'c': not used with 'catalogue'", "c"),
    ('catalogue = "machine_vision_2mp"', "c = 12.0\nwidth_px = 1600\nheight_px = 1200",
     "[camera]: field 'pixel_pitch_mm' is missing", "pixel_pitch_mm"),
    ('units = "m"', 'units = "furlong"', "[design] field 'units': must be 'm', 'mm', 'cm' or 'km'", "units"),
    ("seed = 1", "seed = 1.5", "[design] field 'seed': must be a whole number >= 0, got 1.5", "seed"),
    ('shape = "box"', 'shape = "sphere"', "[object] field 'shape': must be 'box', 'cylinder',", "shape"),
    ("extents = [1.0, 1.0, 1.0]", "extents = [1.0, 1.0]", "[object] field 'extents': must be a list of 3 positive "
     "numbers", "extents"),
    ("extents = [1.0, 1.0, 1.0]", "extents = [1.0, 1.0, 1.0]\nradius = 0.5", "[object] field 'radius': not used by "
     "shape 'box' (it takes extents, centre)", "radius"),
    ("spacing = 0.15\n", "", "[targets]: layout 'grid' needs field 'spacing'", "spacing"),
    ("diameter = 0.012", "diameter = 0", "[targets] field 'diameter': must be positive, got 0", "diameter"),
    ("n = 8", "n = 8.0", "[[ring]] #1 field 'n': must be a positive whole number (at most 10000), got 8.0", "n"),
    ("axis = [0, 0, 1]", "axis = [0, 0, 0]", "[[ring]] #1 field 'axis': must be a list of 3 numbers, not all zero",
     "axis"),
    ("n = 8", 'n = 8\ncamera = "nikon"', "[[ring]] #1 field 'camera': unknown camera 'nikon' (known: "
     "machine_vision_2mp)", "camera"),
    ("convergence_deg = 100", "convergence_deg = 180", "[[ring]] #1 field 'convergence_deg': must lie between 0.0 "
     "and 180.0 (exclusive), got 180", "convergence_deg"),
    ("max_incidence_deg = 75", "max_incidence_deg = -75", "[visibility] field 'max_incidence_deg': must be positive",
     "max_incidence_deg"),
    ('datum = "free"', 'datum = "loose"', "[analysis] field 'datum': must be 'free', 'minimal' or 'control'", "datum"),
    ('self_calibration = ["c"', 'self_calibration = ["K4"', "[analysis] field 'self_calibration': unknown parameter "
     "'K4'", "self_calibration"),
    ("[visibility]", "[[station]]\nposition = [0, -5, 1]\nlook_at = [0, 0, 0.5]\natk_deg = [0, 0, 0]\n\n[visibility]",
     "[[station]] #1 field 'look_at': give only one of", "look_at"),
    ("[visibility]", "[[station]]\nposition = [0, -5, 1]\natk_deg = [0, 0, 0]\nkappa_deg = 90\n\n[visibility]",
     "[[station]] #1 field 'kappa_deg': is for look_at", "kappa_deg"),
    ("[visibility]", '[control]\npoints = ["1", "2", "3"]\n\n[visibility]', "[control]: field 'sigma' is missing",
     "sigma"),
    ("[visibility]", '[control]\npoints = ["1", "2", "99999"]\nsigma = 0.001\n\n[visibility]',
     "[control] field 'points': unknown target '99999'", "points"),
    ("[visibility]", '[optimise]\nmeasure = "sigma"\n\n[visibility]', "[optimise] field 'measure': must be "
     "'sigma_c_mm', 'worst_point_mm' or 'lambda_max'", "measure"),
    ("[visibility]", "[[marker]]\nid = 1\ncentre = [0, -0.5, 0.5]\nnormal = [0, 0, 2]\nsize = 0.2\n\n[visibility]",
     "[[marker]] #1 field 'normal': must not be parallel to 'up'", "normal"),
]


@pytest.mark.parametrize("old, new, message, key", DESIGN_CASES, ids=[c[3] + "-" + str(k) for k, c in
                                                                       enumerate(DESIGN_CASES)])
def test_malformed_design_files(capsys, study, old, new, message, key):
    check(capsys, "design", study, old, new, message, key)


RENDER_CASES = [
    ("spp = 64", "spp = 64.5", "[render] field 'spp': must be a positive whole number (at most 1000000), "
     "got 64.5", "spp"),
    ("spp = 64", "sp = 64", "[render]: unknown field 'sp' (did you mean 'spp'?)", "sp"),
    ("spp = 64", "spp = 64\ndark_reflectance = 1.5", "[render] field 'dark_reflectance': must lie between 0 and 1, "
     "got 1.5", "dark_reflectance"),
    ("spp = 64", "spp = 64\nflash_offset = [0.1, 0.2, 0.3]", "[render] field 'flash_offset': must be a list of 2 "
     "numbers", "flash_offset"),
    ("spp = 64", 'spp = 64\nvariant = "gpu"', "[render] field 'variant': must be 'cuda', 'llvm' or 'scalar'",
     "variant"),
    ("spp = 64", "spp = 64\nf_number = 2.8", "[render] field 'focus_distance': a lens with f_number > 0 needs a "
     "focus distance > 0", "focus_distance"),
    ("[render.sensor]", "[render.sensors]", "unknown table [render.sensors] (did you mean [render.sensor]?)",
     "render.sensors"),
    ("read_noise_e = 8", "read_nose_e = 8", "[render.sensor]: unknown field 'read_nose_e' (did you mean "
     "'read_noise_e'?)", "read_nose_e"),
    ("bits = 16", "bits = 17", "[render.sensor] field 'bits': must be a whole number from 8 to 16, got 17", "bits"),
    ("bits = 16", "bits = 16\ndemosaicing = \"vng\"", "[render.sensor] field 'demosaicing': needs 'bayer'",
     "demosaicing"),
    ("bits = 16", "bits = 16\njpeg_quality = 75.0", "[render.sensor] field 'jpeg_quality': must be a whole number "
     "from 1 to 100, got 75.0", "jpeg_quality"),
    ("full_well_e = 40000", "full_well_e = inf", "[render.sensor] field 'full_well_e': must be a finite number, "
     "got inf", "full_well_e"),
]


@pytest.mark.parametrize("old, new, message, key", RENDER_CASES, ids=[c[3] + "-" + str(k) for k, c in
                                                                       enumerate(RENDER_CASES)])
def test_malformed_render_sections(capsys, study, old, new, message, key):
    check(capsys, "render", study, old, new, message, key)


MEASURE_CASES = [
    ("[detection]", "[detecton]", "unknown table [detecton] (did you mean [detection]?)", "detecton"),
    ('polarity = "dark"', 'polarity = "darkish"', "[detection] field 'polarity': must be 'bright', 'dark' or 'auto'",
     "polarity"),
    ("block = 101", "block = 101.0", "[detection] field 'block': must be a whole number >= 3, got 101.0", "block"),
    ("min_area = 30", "min_area = 30000", "[detection] field 'max_area': must not be below min_area (30000)",
     "max_area"),
    ("min_area = 30", "min_area = 30\nmin_fill = 1.5", "[detection] field 'min_fill': must be above 0 and at most 1",
     "min_fill"),
    ('estimator = "ellipse"', 'estimator = "elipse"', "[centre] field 'estimator': must be one of centroid, squared, "
     "ellipse, lsm, got 'elipse'", "estimator"),
    ("[centre]", "[centr]", "unknown table [centr] (did you mean [centre]?)", "centr"),
    ('estimator = "ellipse"', 'estimator = "ellipse"\nbackground = "flat_field"\nsigma_flor_px = 0.02',
     "[centre]: unknown field 'sigma_flor_px' (did you mean 'sigma_floor_px'?)", "sigma_flor_px"),
    ('source = "adjustment"', 'source = "adjustmnet"', "[identification] field 'source': must be 'design', 'coded', "
     "'truth' or 'adjustment'", "source"),
    ('source = "adjustment"', 'source = "design"', "[identification]: source 'design' needs field 'design'",
     "design"),
    ('project = "project.toml"\n', "", "[identification]: source 'adjustment' needs field 'project'", "project"),
    ("gate_px = 10", "gate_px = 0", "[identification] field 'gate_px': must be positive, got 0", "gate_px"),
    ('file = "images.txt"', 'file = "images.txt"\nfolder = "images"', "[images] field 'folder': give 'file' or "
     "'folder', not both", "folder"),
    ('file = "images.txt"', 'pattern = "*.jpg"', "[images]: give 'file' (id, path) or 'folder'", "file"),
]


@pytest.mark.parametrize("old, new, message, key", MEASURE_CASES, ids=[c[3] + "-" + str(k) for k, c in
                                                                        enumerate(MEASURE_CASES)])
def test_malformed_measure_files(capsys, measure, old, new, message, key):
    check(capsys, "measure", measure, old, new, message, key)


def test_a_flat_field_background_needs_dark_targets(capsys, measure):
    edit(measure, 'polarity = "dark"', 'polarity = "bright"')
    check(capsys, "measure", measure, 'estimator = "ellipse"', 'estimator = "ellipse"\nbackground = "flat_field"',
          "[centre] field 'background': 'flat_field' is for dark targets on a lit surface", "background")


STUDY_CASES = [
    ("approximation_sigma = 0.003", "aproximation_sigma = 0.003", "[study]: unknown field 'aproximation_sigma' "
     "(did you mean 'approximation_sigma'?)", "aproximation_sigma"),
    ("approximation_sigma = 0.003", "approximation_sigma = -0.003", "[study] field 'approximation_sigma': must not "
     "be negative", "approximation_sigma"),
    ("approximation_sigma = 0.003", "attitude_sigma_deg = 90", "[study] field 'attitude_sigma_deg': must be at "
     "least 0 and below 90, got 90", "attitude_sigma_deg"),
    ("approximation_sigma = 0.003", "draws = -1", "[study] field 'draws': must be a whole number >= 0, got -1",
     "draws"),
    ("approximation_sigma = 0.003", "blunder_px = [2.0, 1.0]", "[study] field 'blunder_px': must be [smallest, "
     "largest] in px", "blunder_px"),
    ("approximation_sigma = 0.003", "inject_blunders = 1.5", "[study] field 'inject_blunders': must be a whole "
     "number >= 0", "inject_blunders"),
    ("[measure.centre]", "[measure.center]", "unknown table [measure.center] (did you mean [measure.centre]?)",
     "measure.center"),
    ("gate_px = 12.0", 'gate_px = 12.0\nsource = "design"', "[measure.identification]: unknown field 'source' "
     "(known: gate_px, search_px)", "source"),
    ("gate_px = 12.0", "gate_px = -12.0", "[measure.identification] field 'gate_px': must be positive", "gate_px"),
    ('estimator = "centroid"', 'estimator = "centriod"', "[measure.centre] field 'estimator': must be one of "
     "centroid,", "estimator"),
]


@pytest.mark.parametrize("old, new, message, key", STUDY_CASES, ids=[c[3] + "-" + str(k) for k, c in
                                                                      enumerate(STUDY_CASES)])
def test_malformed_study_sections(capsys, study, old, new, message, key):
    check(capsys, "study", study, old, new, message, key)


# --- generated: one-letter typos --------------------------------------------------------

def one_letter_typos(name: str) -> list[str]:
    """A name with one letter wrong: for names of one or two letters, its first letter
    in the other case; for longer ones, the middle letter dropped, and replaced."""
    if len(name) <= 2:
        return [name[0].swapcase() + name[1:]]
    k = len(name) // 2
    other = "q" if name[k] != "q" else "x"
    return [name[:k] + name[k + 1:], name[:k] + other + name[k + 1:]]


TABLE_TYPOS = [(name, typo) for name in ProjectFile.toml_names() for typo in one_letter_typos(name)]
CAMERA_TYPOS = [(name, typo) for name in CameraTable.toml_names() for typo in one_letter_typos(name)]


@pytest.mark.parametrize("name, typo", TABLE_TYPOS, ids=[t for _, t in TABLE_TYPOS])
def test_a_misspelt_table_is_caught_with_its_right_name(capsys, project, name, typo):
    with open(project, "a") as f:
        f.write(f"\n[{typo}]\nx = 1\n")
    line = fails(capsys, "adjust", project, "--out", project.parent / "out")
    assert line.endswith(f"project.toml: unknown table [{typo}] (did you mean [{name}]?)"), line


@pytest.mark.parametrize("name, typo", CAMERA_TYPOS, ids=[t for _, t in CAMERA_TYPOS])
def test_a_misspelt_camera_field_is_caught_with_its_right_name(capsys, project, name, typo):
    edit(project, "c = 7.5\n", f"c = 7.5\n{typo} = 1\n")
    line = fails(capsys, "adjust", project, "--out", project.parent / "out")
    assert line.endswith(f"project.toml: [[camera]] #1: unknown field '{typo}' (did you mean '{name}'?)"), line


def test_did_you_mean_ignores_case_and_gives_up_on_nonsense():
    assert nearest("FREE", ["free", "c"]) == "free"
    assert nearest("zzzzzz", ["free", "c", "weighted"]) is None


# --- every shipped file and the files kembla writes ---------------------------------------

SHIPPED_STUDIES = sorted(STUDIES.glob("*.toml")) + sorted((STUDIES / "marshall").glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED_STUDIES, ids=[p.name for p in SHIPPED_STUDIES])
def test_every_shipped_study_validates(path):
    doc = tomllib.loads(path.read_text())
    validate(DesignFile, doc, str(path))
    validate(RenderSection, {"render": doc.get("render", {})}, str(path))
    validate(StudySections, {k: doc[k] for k in ("study", "measure") if k in doc}, str(path))


def test_the_shipped_projects_and_measure_file_load():
    from kembla.adjust.project_file import load_project
    for name in ("project.toml", "snooping.toml"):
        assert load_project(EXAMPLE / name).net.n_images == 21
    validate(MeasureFile, tomllib.loads((EXAMPLE / "measure.toml").read_text()), "measure.toml")


def test_a_written_project_file_validates(tmp_path, rng):
    writer = pytest.importorskip("kembla.adjust.project_writer")
    from kembla.adjust.simulate import convergent_network
    sim = convergent_network(rng, n_points=20, n_images=5, sigma_px=0.1)
    path = writer.write_project(tmp_path, sim.net, sim.truth.xyz)
    validate(ProjectFile, tomllib.loads(Path(path).read_text()), str(path))


def test_object_units_are_one_closed_set(project):
    assert MM_PER_UNIT == {"m": 1000.0, "mm": 1.0, "cm": 10.0, "km": 1e6}
    with pytest.raises(InputError, match="unknown object unit 'furlong'"):
        mm_per_unit("furlong")
    edit(project, "[[camera]]", '[project]\nunits = "mm"\n\n[[camera]]')
    from kembla.adjust.project_file import load_project
    assert load_project(project).units == "mm"


# --- the docs list exactly the fields the schemas accept ---------------------------------

DOCS = {"project-file.md": ProjectFile, "design-file.md": DesignFile, "render.md": RenderSection,
        "measure.md": MeasureFile, "study.md": StudySections}


def documented_fields(doc: Path) -> set[tuple[str, str]]:
    """(table, field) of every row of the doc's field tables (header ``| table | field |``)."""
    rows, inside = set(), False
    for line in doc.read_text().splitlines():
        if line.startswith("| table | field |"):
            inside = True
            continue
        if not line.startswith("|"):
            inside = False
        elif inside and not line.startswith("|---"):
            cells = [c.strip().strip("`") for c in line.strip("|").split("|")]
            rows.add((cells[0], cells[1]))
    return rows


@pytest.mark.parametrize("doc", DOCS, ids=list(DOCS))
def test_the_docs_list_exactly_the_schema_fields(doc):
    documented = documented_fields(ROOT / "docs" / doc)
    accepted = {(table, key) for table, key, *_ in field_rows(DOCS[doc])}
    assert not accepted - documented, f"in the schema, not in docs/{doc}: {sorted(accepted - documented)}"
    assert not documented - accepted, f"in docs/{doc}, not in the schema: {sorted(documented - accepted)}"


def test_the_documented_errors_are_the_ones_given():
    """The example lines of docs/project-file.md's Fields section are real."""
    text = (ROOT / "docs" / "project-file.md").read_text()
    assert "[[camera]] #1: unknown field 'fre' (did you mean 'free'?)" in text
    assert re.search(r"unknown table \[datun\] \(did you mean \[datum\]\?\)", text)
