"""Every case of docs/bad-input.md, run: the exit status, no traceback, exactly the line
the table shows, and a refused run leaves the earlier results of --out as they were.
The table itself is written from the cases (``KEMBLA_WRITE_DOCS=1`` rewrites it)."""

import os
from pathlib import Path

import pytest

from kembla.experiments.cli import CACHES, main
from refusals import DOC, all_cases, with_table

CASES = all_cases()
EARLIER = "earlier run\n"


def _earlier_output(d: Path, argv: list[str]) -> Path | None:
    """When --out names a folder that does not exist yet, put an earlier run there."""
    if "--out" not in argv:
        return None
    given = Path(argv[argv.index("--out") + 1])
    out = d / given
    if given.is_absolute() or out.exists() or not out.parent.is_dir():
        return None
    out.mkdir()
    (out / ".kembla-output").write_text("")
    (out / "summary.json").write_text(EARLIER)
    return out


def _run(case, d: Path, capsys, monkeypatch) -> tuple[int, list[str]]:
    monkeypatch.chdir(d)
    argv = case.prepare(d)
    out = _earlier_output(d, argv)
    capsys.readouterr()
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own refusals
        rc = exc.code
    err = capsys.readouterr().err.replace(f"{d}{os.sep}", "").replace(str(d), ".")
    assert "Traceback" not in err, err
    if out is not None and case.exit == 2 and not case.partial:
        assert (out / "summary.json").read_text() == EARLIER, "a refused run changed the earlier results"
        caches = {Path(rel).parts[0] for rel in CACHES.get(case.command, ())}   # kept for a rerun
        assert {p.name for p in out.iterdir()} - caches == {".kembla-output", "summary.json"}
    return rc, err.splitlines()


def test_there_are_many_cases_and_no_two_alike():
    assert len(CASES) >= 120
    keys = [c.key for c in CASES]
    assert len(set(keys)) == len(keys), sorted(k for k in keys if keys.count(k) > 1)


@pytest.mark.parametrize("case", [pytest.param(c, id=c.key[:90], marks=[pytest.mark.slow] if c.slow else [])
                                  for c in CASES])
def test_the_user_sees_the_line_of_the_table(case, tmp_path, capsys, monkeypatch):
    rc, lines = _run(case, tmp_path, capsys, monkeypatch)
    assert rc == case.exit, "\n".join(lines)
    if case.exit == 2:
        errors = [ln for ln in lines if ln.startswith(f"kembla {case.command}: error:")]
        assert errors == [case.seen], "\n".join(lines)
    else:
        assert case.seen in lines, "\n".join(lines)


def test_the_table_of_docs_is_written_from_the_cases():
    text = DOC.read_text()
    wanted = with_table(text, CASES)
    if os.environ.get("KEMBLA_WRITE_DOCS") == "1" and text != wanted:
        DOC.write_text(wanted)
        text = wanted
    assert text == wanted, "docs/bad-input.md is out of date: run KEMBLA_WRITE_DOCS=1 pytest tests/test_refusal_table.py"
