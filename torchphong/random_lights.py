"""Random light variants per sample, seeded and reproducible.

A spec file is a lights file whose values may be distributions::

    {"convention": "lecture",
     "lights": [{"type": "ambient", "color": 0.05},
                {"type": "point", "position": {"uniform": [[-3, 1, 2], [3, 4, 4]]},
                 "color": {"uniform": [0.5, 1.5]}, "attenuation": [1, 0, 0.05]},
                {"type": "directional", "direction": {"choice": [[0, -1, -1], [1, -1, 0]]},
                 "diffuse": {"uniform": [[0.2, 0.2, 0.2], [0.6, 0.5, 0.4]]}}]}

- ``{"uniform": [low, high]}``: uniform between two numbers, or per component between two lists;
- ``{"choice": [a, b, ...]}``: one of the values, with equal probability.

Variant ``k`` of a sample named ``key`` (the input file's stem) is drawn from a generator
seeded by ``(seed, crc32(key), k)``: the same lights whatever the order, batching,
number of workers or resumption of a job. Each draw is a plain lights list, validated as
a lights file is.
"""

from __future__ import annotations

import os
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ._checks import InputError
from ._json_values import check_object, json_type, read_json_file
from .lights import Lights
from .lights_file import parse_lights
from .limits import check_limit
from .reflection import CONVENTIONS


def _draw(value: Any, rng: np.random.Generator, where: str) -> Any:
    """``value`` with every distribution replaced by a draw from ``rng``."""
    if isinstance(value, dict) and set(value) & {"uniform", "choice"}:
        if len(value) != 1:
            raise InputError(f"{where}: a distribution has one key, 'uniform' or 'choice', got {sorted(value)}")
        if "choice" in value:
            options = value["choice"]
            if not isinstance(options, list) or not options:
                raise InputError(f"{where}.choice: expected a non-empty list, got {json_type(options)}")
            return options[int(rng.integers(len(options)))]
        bounds = value["uniform"]
        if not isinstance(bounds, list) or len(bounds) != 2:
            raise InputError(f"{where}.uniform: expected [low, high], got {json_type(bounds)}")
        try:
            low, high = np.asarray(bounds[0], dtype=np.float64), np.asarray(bounds[1], dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{where}.uniform: low and high must be numbers or lists of numbers") from None
        if low.shape != high.shape or low.ndim > 1 or not (np.isfinite(low).all() and np.isfinite(high).all()) \
                or (low > high).any():
            raise InputError(f"{where}.uniform: need finite low <= high of one shape, got {bounds}")
        drawn = np.asarray(rng.uniform(low, high))
        return drawn.tolist() if drawn.ndim else float(drawn)
    if isinstance(value, dict):
        return {key: _draw(item, rng, f"{where}.{key}") for key, item in value.items()}
    if isinstance(value, list):
        return [_draw(item, rng, f"{where}[{i}]") for i, item in enumerate(value)]
    return value


class RandomLights:
    """``count`` random light variants per sample from a spec (see the module docstring).

    Args:
        entries: the spec's lights list: lights-file entries whose numbers may be
            distributions (module docstring).
        count: the light variants drawn per sample.
        seed: the job's seed; a sample's draws depend on it and the sample's key only.
        convention: ``"lecture"`` or ``"opengl"``, as for a lights file.
        where: the name to give the spec in errors.

    Raises:
        InputError: ``entries`` is not a list of valid entries, or ``count`` is below 1
            or above the variants limit (`torchphong.limits`).

    Examples:
        >>> spec = RandomLights([{"type": "point", "position": {"uniform": [[-1, 1, 2], [1, 2, 3]]}, "color": 1}],
        ...                     count=2, seed=7)
        >>> first, again = spec.lights("frame_0001", 0), spec.lights("frame_0001", 0)
        >>> bool(torch.equal(first.point.position, again.point.position))  # the same draw, whatever the order
        True
    """

    def __init__(self, entries: Any, *, count: int = 1, seed: int = 0, convention: str = "lecture",
                 where: str = "random lights") -> None:
        if not isinstance(entries, list):
            raise InputError(f"{where}: expected a list of lights, got {json_type(entries)}")
        if count < 1:
            raise InputError(f"variants must be positive, got {count}")
        check_limit("variants", count, "variants")
        if convention not in CONVENTIONS:
            raise InputError(f"{where}: convention must be one of {CONVENTIONS}, got {convention!r}")
        self.entries, self.count, self.seed, self.convention, self.where = entries, count, seed, convention, where
        self.lights("validation", 0)  # a first draw checks the spec (every error names its key)

    @staticmethod
    def load(path: str | os.PathLike, *, count: int = 1, seed: int = 0, convention: str | None = None) -> RandomLights:
        """Read a spec file; ``convention`` overrides the file's own."""
        path = Path(path)
        document = read_json_file(path, "random lights")
        check_object(document, str(path), allowed=("lights", "convention"), required=("lights",))
        return RandomLights(document["lights"], count=count, seed=seed,
                            convention=convention or document.get("convention", "lecture"), where=f"{path}: lights")

    def draw(self, key: str, k: int) -> list[dict]:
        """Variant ``k`` of sample ``key``: a plain lights list (JSON values)."""
        rng = np.random.default_rng([self.seed, zlib.crc32(key.encode()), k])
        return _draw(self.entries, rng, self.where)

    def parse(self, drawn: list[dict], *, dtype: torch.dtype | None = None) -> Lights:
        """A drawn lights list as [`Lights`][torchphong.lights.Lights] (validated)."""
        return parse_lights(drawn, convention=self.convention, dtype=dtype, where=self.where)

    def lights(self, key: str, k: int, *, dtype: torch.dtype | None = None) -> Lights:
        """Variant ``k`` of sample ``key`` as [`Lights`][torchphong.lights.Lights]."""
        return self.parse(self.draw(key, k), dtype=dtype)
