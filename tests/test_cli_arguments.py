"""Command-line arguments and file-system faults: one line, exit 2, no traceback, and
nothing written where the user did not ask for it."""

import os
from pathlib import Path

import pytest

from kembla.experiments.cli import main

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ROOT / "examples" / "dbat-camcal" / "project.toml"
STUDY = ROOT / "studies" / "cube-render.toml"


def one_error_line(capsys, argv):
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


@pytest.mark.parametrize("command", ["adjust", "render", "design", "study"])
def test_out_naming_an_existing_file_is_refused(tmp_path, capsys, command):
    target = tmp_path / "afile"
    target.write_text("keep me")
    source = PROJECT if command == "adjust" else STUDY
    line = one_error_line(capsys, [command, source, "--out", target])
    assert "exists and is not a folder" in line
    assert target.read_text() == "keep me"


def test_zero_workers_are_refused(tmp_path, capsys):
    line = one_error_line(capsys, ["study", STUDY, "--out", tmp_path / "o", "--workers", 0])
    assert "--workers must be at least 1" in line
    assert not (tmp_path / "o").exists()


def test_a_fifo_as_project_file_is_refused_without_blocking(tmp_path, capsys):
    fifo = tmp_path / "project.toml"
    os.mkfifo(fifo)
    line = one_error_line(capsys, ["adjust", fifo, "--out", tmp_path / "o"])
    assert "not a regular file" in line


def test_a_folder_as_project_file_is_refused(tmp_path, capsys):
    line = one_error_line(capsys, ["adjust", tmp_path, "--out", tmp_path / "o"])
    assert "not a regular file" in line


def test_an_output_folder_the_file_system_refuses_is_one_line(tmp_path, capsys):
    line = one_error_line(capsys, ["adjust", PROJECT, "--out", "/proc/kembla-cannot-write-here", "--quiet"])
    assert "/proc/kembla-cannot-write-here" in line


def test_a_file_without_a_render_table_is_not_rendered_with_defaults(tmp_path, capsys):
    text = STUDY.read_text(encoding="utf-8")
    design = tmp_path / "design.toml"
    design.write_text(text[:text.index("[render")], encoding="utf-8")
    line = one_error_line(capsys, ["render", design, "--out", tmp_path / "o"])
    assert "no [render] table" in line
    assert not (tmp_path / "o").exists()


def _no_staging_left(folder: Path):
    return not [p for p in folder.iterdir() if ".staging-" in p.name or ".old-" in p.name]


def test_a_failed_run_leaves_the_earlier_results_as_they_were(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["design", str(STUDY), "--out", str(out), "--no-pictures", "--quiet"]) == 0
    before = (out / "summary.json").read_bytes()
    bad = tmp_path / "bad.toml"
    bad.write_text(STUDY.read_text(encoding="utf-8").replace("[visibility]", "[visibility]\nmargin_px = -5\n#", 1))
    one_error_line(capsys, ["design", bad, "--out", out, "--no-pictures", "--quiet"])
    assert (out / "summary.json").read_bytes() == before
    assert _no_staging_left(tmp_path)


def test_a_rerun_leaves_no_file_of_the_earlier_run(tmp_path):
    out = tmp_path / "o"
    assert main(["design", str(STUDY), "--out", str(out), "--no-pictures", "--quiet"]) == 0
    (out / "from-an-earlier-run.png").write_bytes(b"stale")
    assert main(["design", str(STUDY), "--out", str(out), "--no-pictures", "--quiet"]) == 0
    assert not (out / "from-an-earlier-run.png").exists() and (out / "summary.json").exists()
    assert _no_staging_left(tmp_path)
    assert oct((out / "summary.json").stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def test_a_folder_of_the_users_own_files_is_never_replaced(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    line = one_error_line(capsys, ["design", STUDY, "--out", mine, "--no-pictures"])
    assert "holds files kembla did not write" in line
    assert (mine / "notes.txt").read_text() == "keep" and _no_staging_left(tmp_path)


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _dbat_copy(tmp_path, edit_project=None, edit_marks=None):
    import shutil
    work = tmp_path / "p"
    shutil.copytree(PROJECT.parent, work, ignore=shutil.ignore_patterns("images"))
    if edit_project:
        (work / "project.toml").write_text(edit_project((work / "project.toml").read_text()))
    if edit_marks:
        (work / "markpts.txt").write_text(edit_marks((work / "markpts.txt").read_text()))
    return work / "project.toml"


def _replace_first_mark(column, value):
    def edit(text):
        lines = text.splitlines()
        k = next(i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#"))
        fields = [f.strip() for f in lines[k].split(",")]
        fields[column] = value
        lines[k] = ", ".join(fields)
        return "\n".join(lines) + "\n"
    return edit


def test_an_absurd_principal_distance_is_refused(tmp_path, capsys):
    project = _dbat_copy(tmp_path, edit_project=lambda t: t.replace("c = 7.5", "c = 1e300", 1))
    assert "field 'c': must lie between 0 and 100000" in one_error_line(capsys, ["adjust", project, "--out",
                                                                                 tmp_path / "o", "--quiet"])


def test_an_observation_far_outside_its_image_is_refused(tmp_path, capsys):
    project = _dbat_copy(tmp_path, edit_marks=_replace_first_mark(2, "1e300"))
    line = one_error_line(capsys, ["adjust", project, "--out", tmp_path / "o", "--quiet"])
    assert "field 'x_px': 1e+300 px lies outside image" in line


def test_an_image_sigma_that_is_no_precision_is_refused(tmp_path, capsys):
    project = _dbat_copy(tmp_path, edit_marks=_replace_first_mark(4, "1e-300"))
    line = one_error_line(capsys, ["adjust", project, "--out", tmp_path / "o", "--quiet"])
    assert "field 'sigma_px': 1e-300 px is not the precision of a measurement" in line


def test_an_unreachable_scheduler_is_refused_before_any_work(tmp_path, capsys):
    import socket
    with socket.socket() as s:  # a port nobody listens on: bound, then closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    line = one_error_line(capsys, ["study", STUDY, "--out", tmp_path / "o", "--draws", 2,
                                   "--scheduler", f"tcp://127.0.0.1:{port}", "--quiet"])
    assert f"--scheduler tcp://127.0.0.1:{port}: cannot connect" in line
    assert not (tmp_path / "o").exists()


def test_a_folder_named_like_an_image_is_refused_as_not_a_file(tmp_path):
    from kembla.adjust.camera import Camera
    from kembla.adjust.errors import InputError
    from kembla.measure.run import read_image
    (tmp_path / "R1.1.png").mkdir()
    camera = Camera(c=12.0, width_px=64, height_px=48, pixel_pitch_mm=(0.005, 0.005))
    with pytest.raises(InputError, match="R1.1.png: not a regular file"):
        read_image(tmp_path / "R1.1.png", camera)
    with pytest.raises(InputError, match="R1.2.png: file not found"):
        read_image(tmp_path / "R1.2.png", camera)
