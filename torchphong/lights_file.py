"""Lights from JSON ([docs/scene-file.md](scene-file.md), [docs/lights-file.md](lights-file.md)):
validated, then stacked per kind.

A lights file is a list of lights (one variant), a list of such lists (one per variant),
or an object with a ``lights`` key (so a scene file works too; its other keys are left to
the scene reader, except ``convention``, which sets the default attenuation).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import torch

from ._checks import InputError, check_choice
from ._json_values import LARGEST_INTENSITY, check_object, json_type, number, read_json_file, rgb, vector3
from .lights import (
    LECTURE_ATTENUATION,
    OPENGL_ATTENUATION,
    AmbientLights,
    DirectionalLights,
    Lights,
    NoIntensityWarning,
    PointLights,
    SpotLights,
)
from .reflection import CONVENTIONS

_INTENSITIES = ("color", "ambient", "diffuse", "specular")
_KEYS = {
    "ambient": ("type", "color"),
    "directional": ("type", "direction", "attenuation") + _INTENSITIES,
    "point": ("type", "position", "attenuation") + _INTENSITIES,
    "spot": ("type", "position", "direction", "cutoff", "exponent", "attenuation") + _INTENSITIES,
}
_REQUIRED = {"ambient": (), "directional": ("direction",), "point": ("position",),
             "spot": ("position", "direction", "cutoff")}
#: The lecture's name for a directional light.
_ALIASES = {"distant": "directional"}
#: OpenGL's spot cutoff meaning "not a spot".
OPENGL_NO_CUTOFF = 180.0


def _attenuation(value: Any, where: str) -> list[float]:
    coefficients = vector3(value, where, minimum=0.0, largest=LARGEST_INTENSITY)
    if not any(coefficients):
        raise InputError(f"{where}: at least one of [a, b, c] must be positive")
    return coefficients


def _parse_light(entry: Any, where: str, convention: str) -> tuple[str, dict[str, Any]]:
    """One light as ``(kind, fields)`` with every default applied."""
    if not isinstance(entry, dict):
        raise InputError(f"{where}: expected a light object, got {json_type(entry)}")
    if "type" not in entry:
        raise InputError(f"{where}: missing key 'type'")
    if not isinstance(entry["type"], str):
        raise InputError(f"{where}.type: expected a string (one of {', '.join(_KEYS)}), got {json_type(entry['type'])}")
    kind = _ALIASES.get(entry["type"], entry["type"])
    if kind not in _KEYS:
        raise InputError(f"{where}.type: unknown light type {entry['type']!r} (one of {', '.join(_KEYS)})")
    check_object(entry, where, allowed=_KEYS[kind], required=_REQUIRED[kind])
    if not any(key in entry for key in _INTENSITIES):
        warnings.warn(f"{where} ({kind} light) has none of {', '.join(k for k in _INTENSITIES if k in _KEYS[kind])}: "
                      "it adds nothing to the image", NoIntensityWarning, stacklevel=2)
    color = rgb(entry.get("color", 0.0), f"{where}.color")
    if kind == "ambient":
        return kind, {"color": color}
    fields = {
        "ambient": rgb(entry.get("ambient", 0.0), f"{where}.ambient"),
        "diffuse": rgb(entry["diffuse"], f"{where}.diffuse") if "diffuse" in entry else color,
        "specular": rgb(entry["specular"], f"{where}.specular") if "specular" in entry else color,
    }
    default_attenuation = OPENGL_ATTENUATION if convention == "opengl" else LECTURE_ATTENUATION
    attenuation = _attenuation(entry.get("attenuation", list(default_attenuation)), f"{where}.attenuation")
    if kind == "directional":  # attenuation is accepted (as in OpenGL) and has no effect
        fields["direction"] = vector3(entry["direction"], f"{where}.direction", nonzero=True)
        return kind, fields
    fields["position"] = vector3(entry["position"], f"{where}.position")
    fields["attenuation"] = attenuation
    if kind == "spot":
        cutoff = number(entry["cutoff"], f"{where}.cutoff", minimum=0.0)
        if convention == "opengl" and cutoff == OPENGL_NO_CUTOFF:
            return "point", fields
        if cutoff > 90.0:
            allowed = "[0, 90], or 180 under the opengl convention" if convention == "opengl" else "[0, 90]"
            raise InputError(f"{where}.cutoff: must be in {allowed}, got {cutoff:g}")
        fields["direction"] = vector3(entry["direction"], f"{where}.direction", nonzero=True)
        fields["cutoff"] = cutoff
        fields["exponent"] = number(entry.get("exponent", 0.0), f"{where}.exponent", minimum=0.0)
    return kind, fields


def _stack(kind: str, lights: list[dict[str, Any]], dtype: torch.dtype) -> Any:
    """A light group of ``kind`` from parsed lights: ``(1, L, ...)`` tensors, absent terms None."""
    if not lights:
        return None

    def field(name: str) -> torch.Tensor:
        return torch.tensor([light[name] for light in lights], dtype=dtype).unsqueeze(0)

    def intensity(name: str) -> torch.Tensor | None:
        value = field(name)
        return value if bool((value != 0).any()) else None

    if kind == "ambient":
        color = intensity("color")
        return None if color is None else AmbientLights(color)
    terms = {name: intensity(name) for name in ("ambient", "diffuse", "specular")}
    if kind == "directional":
        return DirectionalLights(field("direction"), **terms)
    if kind == "point":
        return PointLights(field("position"), attenuation=field("attenuation"), **terms)
    return SpotLights(field("position"), field("direction"), field("cutoff"),
                      exponent=field("exponent"), attenuation=field("attenuation"), **terms)


def parse_lights(
    entries: Any, *, convention: str = "lecture", dtype: torch.dtype | None = None, where: str = "lights"
) -> Lights:
    """A [`Lights`][torchphong.lights.Lights] from a parsed JSON list of light objects.

    Args:
        entries: the light objects ([docs/lights-file.md](lights-file.md)).
        convention: ``"lecture"`` or ``"opengl"``; it decides which light keys mean what
            ([docs/lighting.md](lighting.md)).
        dtype: of the light tensors; float64 by default, which holds JSON numbers exactly.
            Lights are cast per use to the dtype of the points they shade (see
            `torchphong.lights.offset_to` for why float64 positions help float32 shading).
        where: the name to give the list in errors.

    Raises:
        InputError: naming the entry and the key that is wrong.

    Examples:
        >>> lights = parse_lights([{"type": "point", "position": [1, 2, 3], "color": 1},
        ...                        {"type": "directional", "direction": [0, -1, 0], "diffuse": 0.5}])
        >>> lights.point.count, lights.directional.diffuse.tolist()
        (1, [[[0.5, 0.5, 0.5]]])
    """
    check_choice("convention", convention, CONVENTIONS)
    if not isinstance(entries, list):
        raise InputError(f"{where}: expected a list of lights, got {json_type(entries)}")
    by_kind: dict[str, list[dict[str, Any]]] = {kind: [] for kind in _KEYS}
    for i, entry in enumerate(entries):
        kind, fields = _parse_light(entry, f"{where}[{i}]", convention)
        by_kind[kind].append(fields)
    dtype = dtype or torch.float64
    with warnings.catch_warnings():  # a light without intensities was named above
        warnings.simplefilter("ignore", NoIntensityWarning)
        return Lights(**{kind: _stack(kind, found, dtype) for kind, found in by_kind.items()})


def read_lights_json(source: str | os.PathLike | list | dict) -> tuple[list[list], dict[str, Any], str]:
    """The light lists of every variant in ``source``, the options it sets (``convention``),
    and the name to give in errors (``"FILE: lights"``).

    Raises:
        InputError: the file is unreadable or not one of the three forms.
    """
    where = "lights"
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        source = read_json_file(path, "lights")
        where = f"{path}: lights"
    options: dict[str, Any] = {}
    if isinstance(source, dict):
        if "lights" not in source:
            raise InputError(f"{where}: an object must have a 'lights' key")
        if "convention" in source:
            options["convention"] = source["convention"]
            if source["convention"] not in CONVENTIONS:
                raise InputError(f"{where.rsplit('lights', 1)[0]}convention: must be one of {CONVENTIONS}, "
                                 f"got {source['convention']!r}")
        source = source["lights"]
    if not isinstance(source, list):
        raise InputError(f"{where}: expected a list of lights, got {json_type(source)}")
    if source and all(isinstance(variant, list) for variant in source):
        return source, options, where
    return [source], options, where


def load_light_variants(
    source: str | os.PathLike | list | dict, *, convention: str | None = None, dtype: torch.dtype | None = None
) -> list[Lights]:
    """Every variant's [`Lights`][torchphong.lights.Lights] in a lights file (or parsed JSON value).

    Args:
        source: a path, or the parsed JSON (any of the three forms of a lights file:
            [docs/lights-file.md](lights-file.md)).
        convention: sets the default attenuation; when None, the file's own ``convention``
            key if it is an object that has one, else ``"lecture"``.
        dtype: of the light tensors (default float64, see [`parse_lights`][]).

    Examples:
        >>> variants = load_light_variants([[{"type": "ambient", "color": 0.1}], [{"type": "ambient", "color": 0.3}]])
        >>> len(variants), variants[1].ambient.color.tolist()
        (2, [[[0.3, 0.3, 0.3]]])
    """
    variants, options, where = read_lights_json(source)
    convention = convention or options.get("convention", "lecture")
    many = len(variants) > 1
    return [
        parse_lights(entries, convention=convention, dtype=dtype, where=f"{where}[{k}]" if many else where)
        for k, entries in enumerate(variants)
    ]


def load_lights(
    source: str | os.PathLike | list | dict,
    *,
    convention: str | None = None,
    dtype: torch.dtype | None = None,
    variant: int = 0,
) -> Lights:
    """One variant's [`Lights`][torchphong.lights.Lights] (the first unless ``variant`` says), from
    any of the three forms of a lights file.

    Args:
        source: a lights file's path, or its parsed JSON: a list of lights, a list of such
            lists (one per variant), or an object with a ``"lights"`` key (a scene file
            too) ([docs/lights-file.md](lights-file.md)).
        convention: ``"lecture"`` or ``"opengl"``; None takes the object's
            ``"convention"``, else ``"lecture"``.
        dtype: of the light tensors (default float64, as `parse_lights`).
        variant: which variant to take (negative counts from the last).

    Raises:
        InputError: naming the file, the entry and the key that is wrong, or a variant
            the file does not have.

    Examples:
        >>> lights = load_lights([{"type": "point", "position": [0, 2, 0], "color": 1}])
        >>> lights.point.position.shape, lights.point.ambient is None
        (torch.Size([1, 1, 3]), True)
    """
    variants = load_light_variants(source, convention=convention, dtype=dtype)
    if not -len(variants) <= variant < len(variants):
        raise InputError(f"lights: variant {variant} requested, the file has {len(variants)}")
    return variants[variant]
