"""Object-space units: the one closed set that every input file accepts, with each
unit's length in metres. Readers convert with :func:`mm_per_unit`, which refuses a unit
outside the set instead of falling back to a guess."""

from __future__ import annotations

from .errors import InputError

METRES_PER_UNIT: dict[str, float] = {"m": 1.0, "mm": 0.001, "cm": 0.01, "km": 1000.0}
UNITS: tuple[str, ...] = tuple(METRES_PER_UNIT)
MM_PER_UNIT: dict[str, float] = {u: 1000.0 * f for u, f in METRES_PER_UNIT.items()}


def mm_per_unit(units: str) -> float:
    """Millimetres per object unit; an unknown unit is an InputError."""
    if units not in MM_PER_UNIT:
        raise InputError(f"unknown object unit {units!r} (known: {', '.join(UNITS)})")
    return MM_PER_UNIT[units]
