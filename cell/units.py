"""Parsing of the numbers in description files (plain numbers or multiples of pi)."""
from __future__ import annotations

import math
import re

_PI_EXPR = re.compile(r"^\s*(?P<sign>-)?\s*(?P<k>\d+(\.\d*)?\s*\*\s*)?pi\s*(/\s*(?P<den>\d+(\.\d*)?))?\s*$")


def parse_angle(value: object, field: str = "") -> float:
    """A float from a number or a string like ``pi``, ``-pi/2``, ``2*pi``."""
    from scancell.cell.errors import CellConfigError

    if isinstance(value, bool):
        raise CellConfigError(field, f"expected a number, got {value!r}")
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        m = _PI_EXPR.match(value)
        if m:
            k = float(m.group("k").rstrip().rstrip("*")) if m.group("k") else 1.0
            den = float(m.group("den")) if m.group("den") else 1.0
            return (-1.0 if m.group("sign") else 1.0) * k * math.pi / den
    raise CellConfigError(field, f"expected a number or a multiple of pi such as 'pi/2', got {value!r}")
