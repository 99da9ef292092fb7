"""Reading fields of a parsed TOML file with one clear error line each (file, field,
what is wrong): shared by the project file and the design file."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from .errors import InputError


def load_toml(path) -> dict:
    """Parse a TOML file; a missing or malformed file is one InputError line."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None


class TomlFields:
    def __init__(self, path: Path):
        self.path = Path(path)

    def fail(self, where: str, what: str):
        raise InputError(f"{self.path}: {where}: {what}")

    def file(self, table: dict, key: str, where: str) -> Path:
        """A file named relative to the TOML file; it must exist."""
        val = table.get(key)
        if not isinstance(val, str) or not val:
            self.fail(where, f"field '{key}' must name a file")
        p = (self.path.parent / val).resolve()
        if not p.is_file():
            self.fail(f"{where} field '{key}'", f"file not found: {val}")
        return p

    def number(self, table: dict, key: str, where: str, default=None, positive=False, lo=None, hi=None):
        """A finite number, optionally positive or strictly between lo and hi."""
        val = table.get(key, default)
        if val is None:
            self.fail(where, f"field '{key}' is missing")
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not np.isfinite(val):
            self.fail(f"{where} field '{key}'", f"must be a finite number, got {val!r}")
        if positive and val <= 0:
            self.fail(f"{where} field '{key}'", f"must be positive, got {val!r}")
        if (lo is not None and val <= lo) or (hi is not None and val >= hi):
            self.fail(f"{where} field '{key}'", f"must lie between {lo} and {hi} (exclusive), got {val!r}")
        return float(val)

    def vector(self, table: dict, key: str, where: str, n: int = 3, default=None) -> np.ndarray:
        val = table.get(key, default)
        if val is None:
            self.fail(where, f"field '{key}' is missing")
        if not (isinstance(val, list) and len(val) == n and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in val)):
            self.fail(f"{where} field '{key}'", f"must be a list of {n} numbers, got {val!r}")
        return np.asarray(val, float)
