"""Resource limits: bounds that no real use meets, checked from headers and declared sizes
before anything is allocated, so that a hostile or mistyped input is a clear error instead
of a machine out of memory.

Each limit has a default and an environment variable that overrides it (a positive
integer). The table is `LIMITS`; [docs/limits.md](limits.md) shows the same one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from ._checks import InputError


@dataclass(frozen=True)
class Limit:
    """A bound on one kind of size: its default, the variable that overrides it, what it counts."""

    default: int
    variable: str
    counts: str


LIMITS = {
    "pixels": Limit(1 << 28, "TORCHPHONG_MAX_PIXELS",
                    "pixels of one image or G-buffer frame (width x height, times samples per pixel)"),
    "faces": Limit(1 << 25, "TORCHPHONG_MAX_FACES",
                   "triangles of one mesh (a primitive's predicted count, or a file's after loading)"),
    "texture_pixels": Limit(1 << 26, "TORCHPHONG_MAX_TEXTURE_PIXELS", "pixels of one texture image"),
    "json_bytes": Limit(64 << 20, "TORCHPHONG_MAX_JSON_BYTES",
                        "bytes of a scene, lights, random-lights or mapping file"),
    "variants": Limit(100_000, "TORCHPHONG_MAX_VARIANTS", "light variants per frame"),
}


def maximum(name: str) -> int:
    """The limit ``name`` in force: its environment variable's value, else its default."""
    limit = LIMITS[name]
    text = os.environ.get(limit.variable)
    if text is None:
        return limit.default
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise InputError(f"{limit.variable} must be a positive integer, got {text!r}")
    return value


def check_limit(name: str, value: int, where: str) -> None:
    """Raise unless ``value`` (a count of what limit ``name`` counts) is within the limit."""
    bound = maximum(name)
    if value > bound:
        limit = LIMITS[name]
        amount = f"{value:,}" if value < 10**18 else f"a number of {len(str(value))} digits"
        raise InputError(f"{where}: {amount} is more than the limit of {bound:,} {limit.counts.split(' (')[0]} "
                         f"(set {limit.variable} to raise it)")
