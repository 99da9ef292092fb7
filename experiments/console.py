"""What the command line prints, and where: results (the summary lines a user reads or a
script parses) on stdout; progress, notes and warnings on stderr. ``--quiet`` silences
progress and notes, never results, warnings or failures. Progress redraws one line
with ``\\r`` only on a terminal; a log file gets one line per step."""

from __future__ import annotations

import sys


class Console:
    def __init__(self, quiet: bool = False, out=None, err=None):
        self.quiet = quiet
        self.out = out if out is not None else sys.stdout
        self.err = err if err is not None else sys.stderr

    def result(self, line: str) -> None:
        """A result: stdout, always."""
        print(line, file=self.out, flush=True)

    def info(self, line: str) -> None:
        """Progress and notes: stderr, unless quiet."""
        if not self.quiet:
            print(line, file=self.err, flush=True)

    def warn(self, line: str) -> None:
        """A warning or a failure: stderr, always."""
        print(line, file=self.err, flush=True)

    def progress(self, k: int, n: int, label: str, how: str) -> None:
        """Step k of n (a bar on a terminal, a line per step otherwise)."""
        if self.quiet:
            return
        if _is_terminal(self.err):
            bar = "#" * int(30 * k / n)
            print(f"\r  [{bar:<30}] {k}/{n} {label}: {how}" + " " * 10, end="" if k < n else "\n",
                  file=self.err, flush=True)
        else:
            print(f"  {k}/{n} {label}: {how}", file=self.err, flush=True)


def _is_terminal(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False
