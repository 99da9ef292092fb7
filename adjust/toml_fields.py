"""Reading a TOML input file and reporting what its schema cannot check, with one clear
error line each (file, field, what is wrong): shared by every input file."""

from __future__ import annotations

import tomllib
from pathlib import Path

from .errors import InputError
from .tables import regular_file


def load_toml(path) -> dict:
    """Parse a TOML file; a missing, special (a FIFO would block for ever, a folder) or
    malformed file is one InputError line."""
    path = Path(path)
    try:
        return tomllib.loads(regular_file(path).read_bytes().decode("utf-8-sig"))  # a BOM is read past
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None


class TomlFields:
    """Errors of one TOML file, after its schema has validated it (``adjust.schema``):
    the checks that need more than the file itself (a named file exists, an id is in a
    data file), each one line naming the file and the field."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def fail(self, where: str, what: str):
        raise InputError(f"{self.path}: {where}: {what}")

    def existing_file(self, name: str, where: str) -> Path:
        """The file ``name`` (relative to the TOML file) given at ``where``; it must exist
        and be a regular file (a FIFO would block the read)."""
        p = (self.path.parent / name).resolve()
        if not p.is_file():
            self.fail(where, f"{'not a regular file' if p.exists() else 'file not found'}: {name}")
        return p
