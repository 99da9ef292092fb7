"""The schema machinery of every input file (project, design, study, measure): pydantic
models whose fields say what each TOML key accepts, and the conversion of a failed
validation into one error line naming the file, the table, the field and what is wrong.

A file kind declares its tables as subclasses of :class:`Table` (unknown keys refused,
no type coercion, finite numbers only) whose fields use the value types below; each
value type checks one thing and says it in the words of the error line
(``must be positive, got 0``). :func:`validate` runs a model over a parsed TOML dict and
raises :class:`~adjust.errors.InputError` with the first problem::

    p.toml: [[camera]] #1: unknown field 'fre' (did you mean 'free'?)
    p.toml: unknown table [datun] (did you mean [datum]?)
    p.toml: [[camera]] #1 field 'width_px': must be a positive whole number (at most 1000000), got 2272.5

The builders of each file kind then turn the validated model into objects.
:func:`field_rows` lists a model's fields for the documentation (docs/*.md hold one
table per file kind, checked against the schemas by tests/test_schemas.py).
"""

from __future__ import annotations

import difflib
import math
import types
import typing
from typing import Annotated, ClassVar

from pydantic import BaseModel, ConfigDict, PlainValidator, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from .errors import InputError


# --- the words of the error lines ---------------------------------------------------

def show(value) -> str:
    """A value as the error line quotes it (TOML's true/false for booleans)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


def problem(what: str, value) -> PydanticCustomError:
    """The error of a value: ``{what}, got {value}``."""
    return PydanticCustomError("value", "{what}, got {got}", {"what": what, "got": show(value)})


def field_problem(at: tuple, message: str) -> PydanticCustomError:
    """An error found by a table's cross-field check, located at the field path ``at``
    (relative to the table that raises it)."""
    return PydanticCustomError("field_problem", "{message}", {"message": message, "at": tuple(at)})


def nearest(key: str, names) -> str | None:
    """The valid name closest to a misspelt one (difflib, ignoring case), or None."""
    low = {n.lower(): n for n in names}
    if key.lower() in low:
        return low[key.lower()]
    match = difflib.get_close_matches(key.lower(), list(low), n=1, cutoff=0.5)
    return low[match[0]] if match else None


class Kind:
    """What a value type accepts, in words, for the documentation's field tables."""

    def __init__(self, text: str):
        self.text = text


def value_type(base, check, kind: str):
    """An annotated type validated by ``check`` (raises :func:`problem`, returns the value)."""
    return Annotated[base, PlainValidator(check), Kind(kind)]


# --- value types ------------------------------------------------------------------------

def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _range_words(lo, hi, lo_open: bool, hi_open: bool) -> str:
    """The wording of a range: 'must be positive', 'must lie between 0 and 1'..."""
    if lo == 0 and hi is None:
        return "must be positive" if lo_open else "must not be negative"
    if lo is not None and hi is not None:
        if lo_open and hi_open:
            return f"must lie between {lo} and {hi} (exclusive)"
        if not lo_open and not hi_open:
            return f"must lie between {lo} and {hi}"
        return f"must be at least {lo} and below {hi}" if hi_open else f"must be above {lo} and at most {hi}"
    if lo is not None:
        return f"must be above {lo}" if lo_open else f"must be at least {lo}"
    if hi is not None:
        return f"must be below {hi}" if hi_open else f"must be at most {hi}"
    return "must be a finite number"


def _inside(v, lo, hi, lo_open, hi_open) -> bool:
    if lo is not None and (v <= lo if lo_open else v < lo):
        return False
    return not (hi is not None and (v >= hi if hi_open else v > hi))


def number(lo=None, hi=None, lo_open: bool = True, hi_open: bool = True):
    """A finite number (int or float, not a boolean or text), optionally within a range
    (open ends by default); returned as float."""
    words = _range_words(lo, hi, lo_open, hi_open)

    def check(v):
        if not _is_number(v):
            raise problem("must be a finite number", v)
        if not _inside(v, lo, hi, lo_open, hi_open):
            if lo == 0 and lo_open and v <= 0:  # the common case, said plainly
                raise problem("must be positive", v)
            raise problem(words, v)
        return float(v)
    return value_type(float, check, _interval(lo, hi, lo_open, hi_open))


def _interval(lo, hi, lo_open: bool, hi_open: bool) -> str:
    """A range as the documentation writes it: number > 0, number in [0.5, 1)."""
    if lo is None and hi is None:
        return "number"
    if hi is None:
        return f"number {'>' if lo_open else '>='} {lo}"
    if lo is None:
        return f"number {'<' if hi_open else '<='} {hi}"
    return f"number in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"


Number = number()
Positive = number(0)
NonNegative = number(0, lo_open=False)


def whole(lo=None, hi=None, most=None):
    """A whole number (a TOML integer: 2272.0 and 2272.5 are refused), optionally
    ``lo <= v <= hi``; ``most``: an upper limit of good sense (a larger value is a
    mistake, not a request), said in parentheses."""
    if lo == 1 and hi is None:
        words = "must be a positive whole number"
    elif lo is not None and hi is not None:
        words = f"must be a whole number from {lo} to {hi}"
    elif lo is not None:
        words = f"must be a whole number >= {lo}"
    else:
        words = "must be a whole number"
    words += f" (at most {most})" if most is not None else ""
    top = hi if most is None else most

    def check(v):
        whole_number = isinstance(v, int) and not isinstance(v, bool)
        if not whole_number or (lo is not None and v < lo) or (top is not None and v > top):
            raise problem(words, v)
        return v
    return value_type(int, check, words.removeprefix("must be ").removeprefix("a "))


PositiveInt = whole(1)
Count = whole(0)
PixelCount = whole(1, most=1_000_000)  # a side of an image format, pixels (film at 1 µm: 180,000)


def _bool(v):
    if not isinstance(v, bool):
        raise problem("must be true or false", v)
    return v


Bool = value_type(bool, _bool, "true or false")


def _text(v):
    if not isinstance(v, str) or not v.strip():
        raise problem("must be non-empty text (in quotes)", v)
    return v


Text = value_type(str, _text, "text")


def _label(v):
    if not isinstance(v, str):
        raise problem("must be text (in quotes)", v)
    return v


Label = value_type(str, _label, "text (may be empty)")


def _id(v):
    if isinstance(v, bool) or not isinstance(v, (str, int)) or (isinstance(v, str) and not v.strip()):
        raise problem("must be an id (text or a whole number)", v)
    return str(v)


Id = value_type(str, _id, "id (text or whole number)")


def choice(values, style: str = "quoted", noun: str = ""):
    """One of a closed set of names. ``style``: "quoted" (must be 'a' or 'b'), "list"
    (must be one of a, b, c) or "named" (unknown {noun} 'x' (known: a, b))."""
    values = tuple(values)
    quoted = [f"'{v}'" for v in values]
    listed = ", ".join(values)

    def check(v):
        if isinstance(v, str) and v in values:
            return v
        if style == "named" and isinstance(v, str):
            raise PydanticCustomError("value", "unknown {noun} '{got}' (known: {known})",
                                      {"noun": noun, "got": v, "known": listed})
        if style == "list":
            raise problem(f"must be one of {listed}", v)
        raise problem("must be " + (quoted[0] if len(quoted) == 1 else
                                    ", ".join(quoted[:-1]) + " or " + quoted[-1]), v)
    return value_type(str, check, "one of " + ", ".join(f'"{v}"' for v in values))


def vector(n: int, positive: bool = False, nonzero: bool = False):
    """A list of ``n`` finite numbers (all positive, or not all zero); returned as a list
    of floats."""
    words = f"must be a list of {n} {'positive ' if positive else ''}numbers" + (", not all zero" if nonzero else "")

    def check(v):
        if not (isinstance(v, list) and len(v) == n and all(_is_number(x) for x in v)):
            raise problem(words, v)
        if (positive and min(v) <= 0) or (nonzero and not any(v)):
            raise problem(words, v)
        return [float(x) for x in v]
    return value_type(list, check, words.removeprefix("must be ").removeprefix("a "))


Vector3 = vector(3)
Direction = vector(3, nonzero=True)


def _numbers(v):
    if not (isinstance(v, list) and all(_is_number(x) for x in v)):
        raise problem("must be a list of numbers", v)
    return [float(x) for x in v]


NumberList = value_type(list, _numbers, "list of numbers")


def _ids(v):
    if not (isinstance(v, list) and all(isinstance(x, (str, int)) and not isinstance(x, bool) for x in v)):
        raise problem("must be a list of ids", v)
    return [str(x) for x in v]


IdList = value_type(list, _ids, "list of ids")


def names_from(allowed, noun: str = "name"):
    """A list of distinct names from ``allowed`` (a string alone is refused)."""
    allowed = tuple(allowed)
    known = ", ".join(allowed)

    def check(v):
        if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
            raise problem(f"must be a list of {noun}s from {known}", v)
        for x in v:
            if x not in allowed:
                raise PydanticCustomError("value", "unknown {noun} '{got}' (known: {known})",
                                          {"noun": noun, "got": x, "known": known})
        twice = sorted({x for x in v if v.count(x) > 1})
        if twice:
            raise problem(f"names '{twice[0]}' more than once", v)
        return list(v)
    return value_type(list, check, f"list of {noun}s from " + known)


def held_coordinates(what: str = "point id"):
    """``[[id, "XYZ"], ...]``: coordinates held by minimal constraints."""
    def check(v):
        if not isinstance(v, list):
            raise problem(f"must be a list of [{what}, 'XYZ'] entries", v)
        for entry in v:
            if not (isinstance(entry, list) and len(entry) == 2 and isinstance(entry[0], (str, int))
                    and not isinstance(entry[0], bool) and isinstance(entry[1], str) and entry[1]
                    and set(entry[1]) <= set("XYZ")):
                raise PydanticCustomError("value", "entries must be [{what}, 'XYZ'], got {got}",
                                          {"what": what, "got": show(entry)})
        return [(str(a), b) for a, b in v]
    return value_type(list, check, f"list of [{what}, 'XYZ']")


def _id_pairs(v):
    if not isinstance(v, list):
        raise problem("must be a list of [point id, point id] entries", v)
    for entry in v:
        if not (isinstance(entry, list) and len(entry) == 2
                and all(isinstance(x, (str, int)) and not isinstance(x, bool) for x in entry)):
            raise PydanticCustomError("value", "entries must be [point id, point id], got {got}", {"got": show(entry)})
    return [(str(a), str(b)) for a, b in v]


IdPairs = value_type(list, _id_pairs, "list of [point id, point id]")

ELSEWHERE = "a section read by another command"


def _section(v):
    if not isinstance(v, dict):
        raise problem("must be a table", v)
    return v


Elsewhere = value_type(dict, _section, ELSEWHERE)
"""A section a file may hold that another command validates (a study file's [render]
for ``kembla design``): here it only has to be a table."""


# --- tables -------------------------------------------------------------------------

class Table(BaseModel):
    """A TOML table: unknown keys are refused with the nearest valid one, values are
    never coerced (no "1" for 1, no 1 for true), and NaN or infinity is no number.
    ``SECTIONS``: the table holds tables (a file's top level, ``[measure]``), so an
    unknown key is called an unknown table."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, populate_by_name=False)
    SECTIONS: ClassVar[bool] = False

    @classmethod
    def toml_names(cls) -> list[str]:
        """The keys this table accepts, in the order of its fields."""
        return [f.alias or name for name, f in cls.model_fields.items()]

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data):
        if not isinstance(data, dict):
            raise problem("must be a table", data)
        names = cls.toml_names()
        for key, value in data.items():
            if key not in names:
                near = nearest(key, names)
                looks_like_a_table = isinstance(value, dict) or (
                    isinstance(value, list) and value and all(isinstance(x, dict) for x in value))
                is_table = looks_like_a_table and (cls.SECTIONS or (near is not None and cls.holds_table(near)))
                raise PydanticCustomError("unknown_key", "unknown field '{key}'",
                                          {"key": key, "near": near or "", "known": ", ".join(names),
                                           "table": bool(is_table)})
        return data

    @classmethod
    def holds_table(cls, key: str) -> bool:
        """Whether the key names a table (or an array of tables) of this one."""
        f = _field(cls, key)
        return f is not None and _unwrap(f.annotation) is not None

    def given(self) -> set[str]:
        """The TOML keys the file set (not defaulted)."""
        fields = type(self).model_fields
        return {fields[n].alias or n for n in self.model_fields_set}

    def as_dict(self) -> dict:
        """The keys the file set, with their validated values (TOML names)."""
        return self.model_dump(by_alias=True, include=self.model_fields_set)


def _unwrap(annotation):
    """(model class, is_array) of a field holding a table or an array of tables, else None."""
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _unwrap(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            found = _unwrap(arg)
            if found:
                return found
        return None
    if origin is list:
        args = typing.get_args(annotation)
        inner = _unwrap(args[0]) if args else None
        return (inner[0], True) if inner and not inner[1] else None
    if isinstance(annotation, type) and issubclass(annotation, Table):
        return annotation, False
    return None


def _field(model, key):
    for name, f in model.model_fields.items():
        if (f.alias or name) == key:
            return f
    return None


def _locate(model, raw, loc) -> tuple[str, list, list]:
    """Split an error location into the table label (``[[camera]] #1``, ``[render.sensor]``),
    the dotted names of the tables and the rest (the field path)."""
    names, label = [], ""
    i = 0
    while i < len(loc) and isinstance(loc[i], str) and model is not None:
        f = _field(model, loc[i])
        sub = _unwrap(f.annotation) if f is not None else None
        if sub is None:
            break
        model, many = sub
        names.append(loc[i])
        raw = raw.get(loc[i]) if isinstance(raw, dict) else None
        i += 1
        label = f"[{'.'.join(names)}]"
        if many:
            single = isinstance(raw, dict)  # a single table where an array is accepted
            if i < len(loc) and isinstance(loc[i], int):
                k = loc[i]
                i += 1
                raw = raw if single else (raw[k] if isinstance(raw, list) and k < len(raw) else None)
                label = label if single else f"[[{'.'.join(names)}]] #{k + 1}"
            elif not single:
                label = f"[[{'.'.join(names)}]]"
    rest = [p for p in loc[i:] if p != "[key]"]
    return label, names, rest


def _field_path(rest) -> str:
    out = ""
    for p in rest:
        out += f" item {p + 1}" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _line(source: str, label: str, field: str, message: str) -> str:
    text = source
    if label:
        text = f"{text}: {label}" if text else label
    if field:
        text = f"{text} field '{field}'" if text else f"field '{field}'"
    return f"{text}: {message}" if text else message


def describe(model, raw, error: dict, source: str) -> str:
    """One error line for one pydantic error of ``model`` validating ``raw``."""
    ctx = error.get("ctx") or {}
    loc = tuple(error["loc"]) + tuple(ctx.get("at", ()))
    label, names, rest = _locate(model, raw, loc)
    kind = error["type"]
    if kind == "unknown_key":
        key, near = ctx["key"], ctx["near"]
        if ctx["table"]:
            prefix = "".join(n + "." for n in names)
            hint = f"did you mean [{prefix}{near}]?" if near else f"known: {ctx['known']}"
            return _line(source, "", "", f"unknown table [{prefix}{key}] ({hint})")
        hint = f"did you mean '{near}'?" if near else f"known: {ctx['known']}"
        return _line(source, label, "", f"unknown field '{key}' ({hint})")
    if kind == "missing":
        if not rest:
            return _line(source, label, "", "section is missing" if not label.startswith("[[")
                         else "at least one table is required")
        return _line(source, label, "", f"field '{_field_path(rest)}' is missing")
    if kind in ("too_short", "list_type") and not rest and label.startswith("[["):
        tables = f"[[{'.'.join(names)}]]"
        return _line(source, label, "", f"must be one or more {tables} tables, got {show(error.get('input'))}")
    message = error["msg"] if kind in ("value", "field_problem") else _pydantic_words(error)
    return _line(source, label, _field_path(rest), message)


def _pydantic_words(error: dict) -> str:
    """The words of an error that pydantic raised itself (a table where a value was
    expected, a value where a table was)."""
    words = {"dict_type": "must be a table", "model_type": "must be a table", "list_type": "must be a list",
             "too_short": "must not be empty"}
    return f"{words.get(error['type'], error['msg'])}, got {show(error.get('input'))}"


def validate(model: type[Table], data: dict, source: str):
    """Validate a parsed TOML dict; the first problem is an InputError line that starts
    with ``source`` (the file name, or the file and table a dict came from)."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        first = next((e for e in errors if e["type"] == "unknown_key"), errors[0])
        raise InputError(describe(model, data, first, source)) from None


# --- the documentation's field tables ---------------------------------------------------

def toml_text(value) -> str:
    """A default value as TOML writes it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_text(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_text(v)}" for k, v in value.items()) + "}"
    return repr(value)


def _kind(f) -> str:
    sub = _unwrap(f.annotation)
    if sub is not None:
        return "array of tables" if sub[1] else "table"
    if isinstance(f.json_schema_extra, dict) and "accepts" in f.json_schema_extra:
        return f.json_schema_extra["accepts"]
    for m in f.metadata:
        if isinstance(m, Kind):
            return m.text
    args = typing.get_args(f.annotation)
    for a in args:
        for m in getattr(a, "__metadata__", ()):
            if isinstance(m, Kind):
                return m.text
    return "table of values" if typing.get_origin(f.annotation) is dict else "value"


def field_rows(model: type[Table], path: str = "", many: bool = False) -> list[tuple[str, str, str, str, str]]:
    """(table, field, accepts, default, meaning) of every field of a model and of its
    tables, depth first: the rows of the documentation's field tables. Sections that
    another command reads (:data:`Elsewhere`) are left to that command's table."""
    table = (f"[[{path}]]" if many else f"[{path}]") if path else ""
    rows = []
    for name, f in model.model_fields.items():
        key = f.alias or name
        sub = _unwrap(f.annotation)
        if sub is not None:
            rows += field_rows(sub[0], f"{path}.{key}" if path else key, sub[1])
            continue
        if any(isinstance(m, Kind) and m.text == ELSEWHERE for m in f.metadata):
            continue
        default = "required" if f.is_required() else ("—" if f.default is None else toml_text(f.default))
        rows.append((table, key, _kind(f), default, f.description or ""))
    return rows


def markdown_table(rows) -> str:
    """The documentation's field table of ``field_rows``."""
    out = ["| table | field | accepts | default | meaning |", "|---|---|---|---|---|"]
    out += [f"| `{t}` | `{k}` | {a} | {'`' + d + '`' if d not in ('required', '—') else d} | {m} |"
            for t, k, a, d, m in rows]
    return "\n".join(out)

