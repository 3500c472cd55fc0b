"""Typed reading of JSON values, each error naming the key path (``lights[2].position``)."""

from __future__ import annotations

import json
import math
import os
import stat
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ._checks import InputError, path_text
from .limits import check_limit, maximum


def read_json_file(path: str | os.PathLike, what: str) -> Any:
    """The parsed JSON of ``path``, a regular file of at most the ``json_bytes`` limit.

    Raises:
        InputError: naming the file: missing, not a regular file (a FIFO or a device would
            block or never end), too large, not UTF-8, not JSON, or nested too deeply.
    """
    path, name = Path(path), path_text(path)
    try:
        if not stat.S_ISREG(path.stat().st_mode):
            raise InputError(f"{name}: cannot read {what} JSON (not a regular file)")
        with open(path, "rb") as f:
            data = f.read(maximum("json_bytes") + 1)
    except (OSError, ValueError) as error:  # ValueError: a name with a NUL byte
        raise InputError(f"{name}: cannot read {what} JSON ({getattr(error, 'strerror', None) or error})") from None
    check_limit("json_bytes", len(data), f"{name}: {what} JSON")
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(f"{name}: cannot read {what} JSON ({error})") from None
    except RecursionError:
        raise InputError(f"{name}: cannot read {what} JSON (nested too deeply)") from None


#: The largest magnitude of a coordinate (positions, directions, transforms, the camera):
#: squared distances between such points stay finite in float32 (3.4e38).
LARGEST_COORDINATE = 1e18
#: The largest light intensity or attenuation coefficient: lit values stay finite in float32.
LARGEST_INTENSITY = 1e30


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
    value = float(value) if isinstance(value, float) or abs(value) < 1e308 else math.inf  # an int beyond floats
    if not math.isfinite(value):
        raise InputError(f"{where}: must be finite, got {value}")
    if minimum is not None and value < minimum:
        raise InputError(f"{where}: must be >= {minimum:g}, got {value:g}")
    if maximum is not None and value > maximum:
        raise InputError(f"{where}: must be <= {maximum:g}, got {value:g}")
    return value


def vector3(value: Any, where: str, *, minimum: float | None = None, nonzero: bool = False,
            largest: float = LARGEST_COORDINATE) -> list[float]:
    """Three finite numbers of magnitude at most ``largest``; with ``nonzero`` not all zero."""
    if not isinstance(value, list) or len(value) != 3:
        got = f"{len(value)} values" if isinstance(value, list) else json_type(value)
        raise InputError(f"{where}: expected a list of 3 numbers, got {got}")
    vector = [number(v, f"{where}[{i}]", minimum=minimum if minimum is not None else -largest, maximum=largest)
              for i, v in enumerate(value)]
    if nonzero and not any(vector):
        raise InputError(f"{where}: must not be the zero vector")
    return vector


def rgb(value: Any, where: str) -> list[float]:
    """A non-negative RGB triple of at most `LARGEST_INTENSITY`; a single number stands
    for all three channels."""
    if isinstance(value, list):
        return vector3(value, where, minimum=0.0, largest=LARGEST_INTENSITY)
    return [number(value, where, minimum=0.0, maximum=LARGEST_INTENSITY)] * 3


def matrix4(value: Any, where: str) -> np.ndarray:
    """A 4x4 matrix as a list of 4 rows (row-major, applied to column vectors), invertible."""
    if not (isinstance(value, list) and len(value) == 4 and all(isinstance(r, list) and len(r) == 4 for r in value)):
        raise InputError(f"{where}: expected a 4x4 list of rows")
    matrix = np.array([[number(v, f"{where}[{i}][{j}]", minimum=-LARGEST_COORDINATE, maximum=LARGEST_COORDINATE)
                        for j, v in enumerate(row)] for i, row in enumerate(value)])
    if abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
        raise InputError(f"{where}: the 3x3 part is singular")
    return matrix


def json_type(value: Any) -> str:
    """The JSON name of a Python value's type, for error messages."""
    names = {bool: "a boolean", int: "a number", float: "a number", str: "a string", list: "a list",
             dict: "an object", type(None): "null"}
    return names.get(type(value), type(value).__name__)
