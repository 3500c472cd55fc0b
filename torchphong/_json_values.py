"""Typed reading of JSON values, each error naming the key path (``lights[2].position``)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from ._checks import InputError


def check_object(value: Any, where: str, *, allowed: Iterable[str], required: Iterable[str] = ()) -> dict:
    """Raise unless ``value`` is an object with only ``allowed`` keys and all ``required`` ones."""
    if not isinstance(value, dict):
        raise InputError(f"{where}: expected an object, got {type(value).__name__}")
    allowed = set(allowed)
    unknown = sorted(set(value) - allowed)
    if unknown:
        raise InputError(f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})")
    for key in required:
        if key not in value:
            raise InputError(f"{where}: missing key {key!r}")
    return value


def number(value: Any, where: str, *, minimum: float | None = None, maximum: float | None = None) -> float:
    """A finite JSON number (not a boolean), optionally within ``[minimum, maximum]``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: expected a number, got {json_type(value)}")
    value = float(value)
    if not math.isfinite(value):
        raise InputError(f"{where}: must be finite, got {value}")
    if minimum is not None and value < minimum:
        raise InputError(f"{where}: must be >= {minimum:g}, got {value:g}")
    if maximum is not None and value > maximum:
        raise InputError(f"{where}: must be <= {maximum:g}, got {value:g}")
    return value


def vector3(value: Any, where: str, *, minimum: float | None = None, nonzero: bool = False) -> list[float]:
    """Three finite numbers; with ``nonzero`` not all zero."""
    if not isinstance(value, list) or len(value) != 3:
        got = f"{len(value)} values" if isinstance(value, list) else json_type(value)
        raise InputError(f"{where}: expected a list of 3 numbers, got {got}")
    vector = [number(v, f"{where}[{i}]", minimum=minimum) for i, v in enumerate(value)]
    if nonzero and not any(vector):
        raise InputError(f"{where}: must not be the zero vector")
    return vector


def rgb(value: Any, where: str) -> list[float]:
    """A non-negative RGB triple; a single number stands for all three channels."""
    if isinstance(value, list):
        return vector3(value, where, minimum=0.0)
    return [number(value, where, minimum=0.0)] * 3


def matrix4(value: Any, where: str) -> np.ndarray:
    """A 4x4 matrix as a list of 4 rows (row-major, applied to column vectors), invertible."""
    if not (isinstance(value, list) and len(value) == 4 and all(isinstance(r, list) and len(r) == 4 for r in value)):
        raise InputError(f"{where}: expected a 4x4 list of rows")
    matrix = np.array([[number(v, f"{where}[{i}][{j}]") for j, v in enumerate(row)] for i, row in enumerate(value)])
    if abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
        raise InputError(f"{where}: the 3x3 part is singular")
    return matrix


def json_type(value: Any) -> str:
    """The JSON name of a Python value's type, for error messages."""
    names = {bool: "a boolean", int: "a number", float: "a number", str: "a string", list: "a list",
             dict: "an object", type(None): "null"}
    return names.get(type(value), type(value).__name__)
