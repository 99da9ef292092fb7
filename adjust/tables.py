"""Reading and writing the CSV tables of kembla (docs/files.md).

Input tables are comma separated; ``#`` starts a comment; blank lines are skipped;
surrounding whitespace is ignored. A header line naming the columns is optional: when
the first non-comment line has a non-numeric entry where a number is expected, it is
read as the header and columns are taken by name (in any order, extra columns
ignored); otherwise columns are taken by position. This reads DBAT's ``markpts.txt``
(``image, point, x_px, y_px, sigma_px`` without a header) as it is.

Spaces around fields are stripped, so DBAT's padded tables (``1,    2, 1429.1871``) and
CSV that a person wrote with ``, `` read as well as kembla's own output, which is plain
comma separated without padding (:func:`format_csv`).

Every problem raises :class:`~adjust.errors.InputError` naming file, line and field.
Output is written atomically (a temporary file in the same folder, then renamed), with
the mode of any newly created file: 0o666 less the umask (0644 under umask 022).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import InputError


#: every input file the running command has read (``note_input``): its output folder
#: must not hold one, or a successful run would replace its own input
INPUTS_READ: set = set()


def note_input(path) -> None:
    """Record ``path`` as an input of the running command."""
    INPUTS_READ.add(os.path.abspath(path))


def regular_file(path) -> Path:
    """``path``, refused (InputError) when it exists but is not a regular file: a FIFO
    or a character device would block the read for ever, a folder cannot be read.
    Recorded as an input of the running command."""
    path = Path(path)
    if path.exists() and not path.is_file():
        raise InputError(f"{path}: not a regular file")
    note_input(path)
    return path


def shown(value: str, limit: int = 40) -> str:
    """A field's text for an error line, quoted, cut at ``limit`` characters (a 2 MB id
    is not echoed whole)."""
    value = str(value)
    return repr(value) if len(value) <= limit else repr(value[:limit]) + f"… ({len(value)} characters)"


def is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def read_table(path, columns: list[tuple[str, str]], optional: tuple[str, ...] = (),
               aliases: dict[str, tuple[str, ...]] | None = None,
               by_name_only: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Read a CSV table.

    ``columns``: (name, kind) pairs in positional order, kind "id" (text), "float" or
    "text". Columns named in ``optional`` may be missing (by position: only at the end).
    ``aliases``: other accepted header spellings of a column name.
    ``by_name_only``: optional columns read only from a file with a header.
    Returns name -> array (ids and text as str arrays) plus ``_line`` (line numbers).
    """
    path = Path(path)
    try:
        text = regular_file(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None
    rows, lines, commented = [], [], set()
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if "#" in raw:
            commented.add(n)   # the rest of the line after '#' is a comment
        rows.append([f.strip() for f in line.split(",")])
        lines.append(n)
    names = [c for c, _ in columns]
    kinds = dict(columns)
    aliases = aliases or {}
    order = list(range(len(names)))
    if rows:
        first = rows[0]
        numeric_pos = [i for i, (_, k) in enumerate(columns) if k == "float" and i < len(first)]
        low = [h.lower() for h in first]
        # a header: a non-number where a number belongs, or (tables of text only) every
        # required column named
        named = all(n.lower() in low for n in names if n not in optional)
        if named or any(first[i] and not is_number(first[i]) for i in numeric_pos):  # "" is a missing value
            header = low
            _no_column_twice(path, lines[0], header, names, aliases)
            order = []
            for name in names:
                spellings = (name.lower(),) + tuple(a.lower() for a in aliases.get(name, ()))
                hit = next((header.index(s) for s in spellings if s in header), None)
                if hit is None and name not in optional:
                    raise InputError(f"{path}:{lines[0]}: header has no column '{name}' "
                                     f"(found: {', '.join(first)})")
                order.append(hit)
            rows, lines = rows[1:], lines[1:]
    if not rows:
        raise InputError(f"{path}: no data rows")
    required = [i for i, name in enumerate(names) if name not in optional]
    need = max(required) + 1 if order == list(range(len(names))) else 0
    out: dict[str, list] = {name: [] for name in names}
    present = {name: order[i] is not None for i, name in enumerate(names)}
    if order == list(range(len(names))):
        width = _common_width(path, rows, lines, commented)
        for i, name in enumerate(names):
            present[name] = i < width and name not in by_name_only
    for row, n in zip(rows, lines):
        if len(row) < need:
            raise InputError(f"{path}:{n}: expected at least {need} fields "
                             f"({', '.join(names[:need])}), found {len(row)}")
        for i, name in enumerate(names):
            if not present[name]:
                continue
            pos = order[i]
            if pos >= len(row):
                raise InputError(f"{path}:{n}: field '{name}' is missing")
            val = row[pos]
            if kinds[name] == "float":
                try:
                    x = float(val)
                except ValueError:
                    what = "is empty" if not val else f"{shown(val)} is not a number"
                    raise InputError(f"{path}:{n}: field '{name}' {what}" if not val
                                     else f"{path}:{n}: field '{name}': {what}") from None
                if not math.isfinite(x):
                    raise InputError(f"{path}:{n}: field '{name}': {val} is not finite")
                out[name].append(x)
            else:
                if not val:
                    raise InputError(f"{path}:{n}: field '{name}' is empty")
                if '"' in val:  # the tables kembla writes would not read back
                    raise InputError(f"{path}:{n}: field '{name}': {shown(val)} holds a quote (\"), which CSV "
                                     "readers take for quoting")
                out[name].append(val)
    result = {}
    for name in names:
        if not present[name]:
            continue
        result[name] = np.array(out[name], dtype=float if kinds[name] == "float" else str)
    result["_line"] = np.array(lines)
    return result


def refuse_repeats(path, table: dict, field: str, what: str) -> None:
    """An id listed twice in a table (a point, an image) is refused on its second line,
    naming the first: which of the two rows was meant cannot be known."""
    ids = np.asarray(table[field])
    _, first, inverse = np.unique(ids, return_index=True, return_inverse=True)
    repeats = np.flatnonzero(first[inverse.ravel()] != np.arange(len(ids)))
    if len(repeats):
        k = int(repeats[0])
        raise InputError(f"{path}:{table['_line'][k]}: field '{field}': {what} {shown(ids[k])} is listed twice "
                         f"(also line {table['_line'][first[inverse.ravel()[k]]]})")


def refuse_unknown(path, table: dict, field: str, known, what) -> None:
    """A row naming an id that is not among ``known`` is refused on its line;
    ``what(id)`` ends the message (say which list it is not in)."""
    unknown = [k for k, i in enumerate(table[field]) if i not in known]
    if unknown:
        k = unknown[0]
        raise InputError(f"{path}:{table['_line'][k]}: field '{field}': {what(table[field][k])}")


def _no_column_twice(path, line: int, header: list[str], names, aliases) -> None:
    """A header that names a column twice (``x_px`` twice, or ``x`` and ``x_px``) is
    refused: which of them was meant cannot be known."""
    seen = [h for h in header if h]
    twice = sorted({h for h in seen if seen.count(h) > 1})
    if twice:
        raise InputError(f"{path}:{line}: header names column '{twice[0]}' twice")
    for name in names:
        spellings = [s for s in (name.lower(), *(a.lower() for a in aliases.get(name, ()))) if s in header]
        if len(spellings) > 1:
            raise InputError(f"{path}:{line}: header names column '{name}' twice (as "
                             f"{' and '.join(repr(s) for s in spellings)})")


def _common_width(path, rows, lines, commented=frozenset()) -> int:
    """The number of fields of a table without a header: every row must have the same
    (an extra or a missing column on one row is reported on that row, not later as a
    missing field on another; a '#' on it, which starts a comment, is named)."""
    widths = np.array([len(r) for r in rows])
    values, counts = np.unique(widths, return_counts=True)
    width = int(values[np.argmax(counts)])
    odd = np.flatnonzero(widths != width)
    if len(odd):
        k = int(odd[0])
        hint = " (a '#' on this line starts a comment)" if lines[k] in commented else ""
        raise InputError(f"{path}:{lines[k]}: {widths[k]} fields where the other rows have {width}: "
                         f"{'an extra' if widths[k] > width else 'a missing'} column?{hint}")
    return width


def first_row(path) -> list[str]:
    """The fields of the first non-comment line of a table (empty list if none or
    unreadable); a FIFO or a folder is refused (:func:`regular_file`)."""
    try:
        for raw in regular_file(path).read_text(encoding="utf-8-sig").splitlines():
            line = raw.split("#", 1)[0].strip()
            if line:
                return [f.strip() for f in line.split(",")]
    except (OSError, UnicodeDecodeError):
        pass
    return []


# -- atomic output --------------------------------------------------------------------
def _umask() -> int:
    """The process umask, read without changing it where the system tells it
    (Linux's /proc/self/status); else by setting and restoring it."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def new_file_mode() -> int:
    """The mode ``open(path, "w")`` gives a new file: 0o666 less the umask (0644 under
    the usual umask 022)."""
    return 0o666 & ~_umask()


def new_folder_mode() -> int:
    """The mode ``mkdir`` gives a new folder: 0o777 less the umask (0755 under 022)."""
    return 0o777 & ~_umask()


@contextmanager
def atomic_file(path, mode: str = "wb", encoding: str | None = None):
    """Open a temporary file beside ``path`` for writing; on leaving the block without
    an exception it gets the mode of a newly created file (0o666 less the umask) and is
    renamed onto ``path``; on an exception it is removed and ``path`` left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, new_file_mode())  # mkstemp makes 0600
        with os.fdopen(fd, mode, encoding=encoding) as f:
            yield f
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None:  # a failed write(2): name the file
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise


def atomic_write_bytes(path, data: bytes):
    """Write bytes to path atomically (temporary file in the same folder, then rename)."""
    with atomic_file(path, "wb") as f:
        f.write(data)


def atomic_write_text(path, text: str):
    """Write UTF-8 text to path atomically (temporary file in the same folder, then
    rename); the file gets mode 0o666 less the umask, like any newly created file."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, obj):
    atomic_write_text(path, json.dumps(obj, indent=2, allow_nan=True) + "\n")


#: The one CSV dialect kembla writes (docs/files.md): comma separated, no padding, one
#: header row, '.' as decimal mark, "\n" line ends, no quoting (no field holds a comma).
CSV_SEPARATOR = ","


def format_csv(header: list[str], columns: list, float_format: str = "%.12g") -> str:
    """CSV text from a header and equal-length columns: plain commas, no padding, so
    ``csv.DictReader`` and ``pandas.read_csv`` read it without options. Floats with
    ``float_format`` (12 significant digits; ``"%r"`` for shortest round trip), never
    locale-dependent. One %-format per row: the fastest way Python has to print a table."""
    cols = [np.asarray(c) for c in columns]
    fmt = CSV_SEPARATOR.join(float_format if c.dtype.kind == "f" else "%s" for c in cols)
    rows = zip(*(c.tolist() for c in cols))
    return CSV_SEPARATOR.join(header) + "\n" + "".join(map((fmt + "\n").__mod__, rows))
