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
from kembla.experiments.block_schema import BlockFile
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

BLOCK_STUDIES = [p for p in sorted((STUDIES / "aerial").glob("*.toml")) if "block" in tomllib.loads(p.read_text())]
SHIPPED_STUDIES = sorted(STUDIES.glob("*.toml")) + sorted((STUDIES / "marshall").glob("*.toml")) + [
    p for p in sorted((STUDIES / "aerial").glob("*.toml")) if p not in BLOCK_STUDIES]


@pytest.mark.parametrize("path", SHIPPED_STUDIES, ids=[p.name for p in SHIPPED_STUDIES])
def test_every_shipped_study_validates(path):
    doc = tomllib.loads(path.read_text())
    validate(DesignFile, doc, str(path))
    validate(RenderSection, {"render": doc.get("render", {})}, str(path))
    validate(StudySections, {k: doc[k] for k in ("study", "measure") if k in doc}, str(path))


@pytest.mark.parametrize("path", BLOCK_STUDIES, ids=[p.name for p in BLOCK_STUDIES])
def test_every_shipped_block_study_validates(path):
    from kembla.experiments.block_schema import load_block_file
    load_block_file(path)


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
        "measure.md": MeasureFile, "study.md": StudySections, "aerial.md": BlockFile}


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
