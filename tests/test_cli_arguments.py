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
