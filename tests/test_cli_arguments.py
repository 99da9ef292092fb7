"""Command-line arguments and file-system faults: one line, exit 2, no traceback, and
nothing written where the user did not ask for it."""

import os
from pathlib import Path

import pytest

from kembla.experiments.cli import main

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "cube-render.toml"


def one_error_line(capsys, argv):
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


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


def test_a_measure_run_in_which_every_image_fails_keeps_the_earlier_results(tmp_path, capsys, monkeypatch):
    """Each bad image is named on its own line; when none could be measured, the run
    fails as a whole and the earlier observations stay (they were replaced by an empty
    table, with "wrote observations.csv" on stdout)."""
    import shutil
    example = ROOT / "examples" / "dbat-camcal"
    for name in ("measure.toml", "project.toml", "images.txt", "markpts.txt", "control-fixed.txt"):
        shutil.copy(example / name, tmp_path / name)
    (tmp_path / "two.txt").write_text("1, a.png\n2, b.png\n")
    (tmp_path / "a.png").write_bytes(b"not a png")
    (tmp_path / "b.png").write_bytes(b"not a png either")
    text = (tmp_path / "measure.toml").read_text().replace('file = "images.txt"', 'file = "two.txt"', 1)
    (tmp_path / "measure.toml").write_text(text)
    out = tmp_path / "out"
    out.mkdir()
    (out / "observations.csv").write_text("earlier\n")
    (out / ".kembla-output").write_text("")
    monkeypatch.chdir(tmp_path)
    assert main(["measure", "measure.toml", "--out", "out", "--quiet"]) == 2
    captured = capsys.readouterr()
    assert captured.err.replace(f"{tmp_path}/", "").splitlines() == ["kembla measure: error: a.png: cannot read the image",
                                         "kembla measure: error: b.png: cannot read the image",
                                         "kembla measure: error: none of the 2 images could be measured "
                                         "(each said why above)"]
    assert "wrote" not in captured.out
    assert (out / "observations.csv").read_text() == "earlier\n"


def test_an_input_reached_through_a_link_inside_out_is_still_refused(tmp_path, capsys, monkeypatch):
    """--out named through a symbolic link to the folder that holds an input: the
    check compares the resolved paths, so the input is not deleted by the run."""
    import shutil
    example = ROOT / "examples" / "dbat-camcal"
    real = tmp_path / "real"
    real.mkdir()
    for name in ("project.toml", "markpts.txt", "images.txt", "control-fixed.txt"):
        shutil.copy(example / name, real / name)
    (real / ".kembla-output").write_text("")
    (tmp_path / "link").symlink_to(real)
    monkeypatch.chdir(tmp_path)
    assert main(["adjust", "real/project.toml", "--out", "link", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "an input of this run" in err[0], err
    assert (real / "markpts.txt").exists()
