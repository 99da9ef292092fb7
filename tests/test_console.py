"""What the command line prints and where: results on stdout, progress and notes on
stderr, ``--quiet`` silencing progress but never results, warnings or failures, and
no carriage-return progress in a log file."""

import io

from kembla.experiments.console import Console


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_results_go_to_stdout_progress_to_stderr():
    out, err = io.StringIO(), io.StringIO()
    c = Console(False, out, err)
    c.result("sigma0 = 1.0")
    c.info("iteration 1")
    c.warn("warning: something")
    c.progress(1, 2, "I1", "rendered")
    assert out.getvalue() == "sigma0 = 1.0\n"
    assert err.getvalue().splitlines() == ["iteration 1", "warning: something", "  1/2 I1: rendered"]


def test_quiet_silences_progress_never_results_or_warnings():
    out, err = io.StringIO(), io.StringIO()
    c = Console(True, out, err)
    c.result("NOT converged in 30 iterations")
    c.info("iteration 1")
    c.progress(1, 2, "I1", "rendered")
    c.warn("  NOT converged in 30 iterations")
    assert out.getvalue() == "NOT converged in 30 iterations\n"
    assert err.getvalue() == "  NOT converged in 30 iterations\n"


def test_a_progress_bar_only_on_a_terminal():
    log, tty = io.StringIO(), Terminal()
    for k in (1, 2):
        Console(False, io.StringIO(), log).progress(k, 2, f"I{k}", "cached")
        Console(False, io.StringIO(), tty).progress(k, 2, f"I{k}", "cached")
    assert "\r" not in log.getvalue() and len(log.getvalue().splitlines()) == 2
    assert tty.getvalue().count("\r") == 2


def test_kembla_adjust_prints_its_result_on_stdout_even_when_quiet(tmp_path, capsys):
    from pathlib import Path
    from kembla.experiments.cli import main
    project = Path(__file__).resolve().parents[1] / "examples" / "dbat-camcal" / "project.toml"
    assert main(["adjust", str(project), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    cap = capsys.readouterr()
    assert "converged in" in cap.out and "sigma0 =" in cap.out
    assert cap.err == ""
