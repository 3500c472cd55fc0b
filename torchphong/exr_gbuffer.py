"""G-buffers from multi-channel EXR files, as other renderers write them.

A frame's passes are found by name. Each channel name splits at its last dot into a layer
and a component (``ViewLayer.Normal.X`` -> layer ``ViewLayer.Normal``, component ``X``);
a pass is the layer's last segment, compared without case (``Normal``). Defaults
(`DEFAULT_PASSES`) cover Blender (``Position``, ``Normal``, ``DiffCol``,
``GlossCol``, ``Depth``), Arnold (``P``, ``N``, ``diffuse_albedo``, ``Z``), V-Ray
(``VRayWorldPositions``, ``VRayNormals``, ``VRayDiffuseFilter``) and plain names
(``position``, ``normal``, ``albedo``, ``mask``; ``Emit``, ``emission`` or
``VRaySelfIllumination`` as the emission ``ke``). A mapping file names channels exactly
where the defaults do not fit, and says what the defaults cannot know (`ChannelMapping`)::

    {"channels": {"position": ["P.X", "P.Y", "P.Z"], "kd": ["albedo.R", "albedo.G", "albedo.B"],
                  "mask": "A"},
     "eye": [0, 0, 3],
     "normal_space": "camera", "position_space": "world",
     "camera_to_world": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 3], [0, 0, 0, 1]],
     "normal_encoding": "signed"}

- ``position`` and ``normal`` are required; ``ka``/``kd``/``ks``/``shininess`` default as in
  an ``.npz`` ([docs/gbuffer-file.md](gbuffer-file.md)); ``ke`` and ``depth`` are read when present.
- ``mask``: a ``mask``/``alpha`` pass, else the ``A`` of the colour layer (``A``,
  ``Combined.A``, ``RGBA.A``), else the pixels with a non-zero normal; a pixel is covered
  where it is above ``mask_threshold`` (default 0.5).
- ``eye``: the mapping's, else the origin of camera space when positions are in camera
  space, else from the header's ``worldToCamera`` (Imath's row-vector matrix, as Arnold
  and others write it). Without any of them the frame is an error naming the fix.
- ``normal_space`` / ``position_space``: ``"world"`` (default) or ``"camera"``; camera-space
  data is turned to world space with ``camera_to_world`` (the mapping's, a 4x4 acting on
  column vectors as a scene's ``transform``, else the inverse of ``worldToCamera``).
  ``normal_encoding`` ``"unsigned"`` reads normals stored as ``(n + 1) / 2``.

Needs the OpenEXR bindings (``pip install 'torchphong[exr]'``).
"""

from __future__ import annotations

import os
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ._checks import DamagedFile, InputError
from ._json_values import check_object, json_type, matrix4, number, read_json_file, vector3
from .limits import check_limit

#: Pass names tried for each field when the mapping names no channels (compared without case).
DEFAULT_PASSES = {
    "position": ("position", "p", "pworld", "worldposition", "vrayworldpositions"),
    "normal": ("normal", "n", "nworld", "normals", "vraynormals"),
    "kd": ("kd", "albedo", "diffcol", "diffuse_albedo", "diffusecolor", "diffuse_color", "basecolor",
           "vraydiffusefilter"),
    "ks": ("ks", "glosscol", "specular_albedo", "specularcolor", "specular_color", "vrayreflectionfilter"),
    "ka": ("ka",),
    "shininess": ("shininess",),
    "ke": ("ke", "emit", "emission", "emissive", "vrayselfillumination"),
    "mask": ("mask", "alpha"),
    "depth": ("depth", "z"),
}
#: Component names of a 3-vector pass, in order (compared without case).
COMPONENTS = (("x", "y", "z"), ("r", "g", "b"))
#: Colour layers whose ``A`` is the mask when there is no mask pass.
COLOUR_LAYERS = ("", "combined", "rgba", "beauty", "image")
VECTOR_FIELDS = ("position", "normal", "ka", "kd", "ks", "ke")
SCALAR_FIELDS = ("shininess", "mask", "depth")
SPACES = ("world", "camera")
ENCODINGS = ("signed", "unsigned")
_MAPPING_KEYS = ("channels", "eye", "normal_space", "position_space", "camera_to_world", "normal_encoding",
                 "mask_threshold")


@dataclass(frozen=True)
class ChannelMapping:
    """How an EXR's channels become G-buffer fields (see the module docstring)."""

    channels: dict[str, tuple[str, ...]] = field(default_factory=dict)
    eye: tuple[float, float, float] | None = None
    normal_space: str = "world"
    position_space: str = "world"
    camera_to_world: np.ndarray | None = None
    normal_encoding: str = "signed"
    mask_threshold: float = 0.5


def _choice(value: Any, where: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise InputError(f"{where}: must be one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def parse_mapping(document: Any, where: str = "mapping") -> ChannelMapping:
    """A `ChannelMapping` from a parsed mapping JSON, every error naming the key."""
    check_object(document, where, allowed=_MAPPING_KEYS)
    channels = {}
    for name, value in check_object(document.get("channels", {}), f"{where}.channels",
                                    allowed=VECTOR_FIELDS + SCALAR_FIELDS).items():
        count = 3 if name in VECTOR_FIELDS else 1
        names = [value] if isinstance(value, str) else value
        if not (isinstance(names, list) and len(names) == count and all(isinstance(n, str) for n in names)):
            raise InputError(f"{where}.channels.{name}: expected {count} channel name(s), got {json_type(value)}")
        channels[name] = tuple(names)
    return ChannelMapping(
        channels=channels,
        eye=tuple(vector3(document["eye"], f"{where}.eye")) if "eye" in document else None,
        normal_space=_choice(document.get("normal_space", "world"), f"{where}.normal_space", SPACES),
        position_space=_choice(document.get("position_space", "world"), f"{where}.position_space", SPACES),
        camera_to_world=matrix4(document["camera_to_world"], f"{where}.camera_to_world")
        if "camera_to_world" in document else None,
        normal_encoding=_choice(document.get("normal_encoding", "signed"), f"{where}.normal_encoding", ENCODINGS),
        mask_threshold=number(document.get("mask_threshold", 0.5), f"{where}.mask_threshold"),
    )


def load_mapping(path: str | os.PathLike) -> ChannelMapping:
    """Read and validate a mapping file."""
    path = Path(path)
    document = read_json_file(path, "channel mapping")
    return parse_mapping(document, str(path))


def _split(name: str) -> tuple[str, str]:
    """``(pass, component)`` of a channel name, lower case: ``ViewLayer.Normal.X`` -> ``(normal, x)``;
    a name without a dot is a pass of its own (``Z`` -> ``(z, "")``)."""
    layer, _, component = name.rpartition(".")
    if not layer:
        return name.lower(), ""
    return layer.rpartition(".")[2].lower(), component.lower()


def _find_vector(names: list[str], passes: tuple[str, ...]) -> tuple[str, ...] | None:
    found = []
    for candidate in passes:
        layers: dict[str, dict[str, str]] = {}
        for name in names:
            pass_name, component = _split(name)
            if pass_name == candidate and component:
                layers.setdefault(name.rpartition(".")[0], {})[component] = name
        for components in layers.values():
            for order in COMPONENTS:
                if all(c in components for c in order):
                    found.append(tuple(components[c] for c in order))
                    break
        if found:
            break
    if len(found) > 1:
        raise InputError(f"several layers could be it: {', '.join(f[0].rpartition('.')[0] for f in found)}; "
                         "name the channels in a mapping file")
    return found[0] if found else None


def _find_scalar(names: list[str], passes: tuple[str, ...]) -> tuple[str] | None:
    for candidate in passes:
        found = [name for name in names if _split(name)[0] == candidate]
        if len(found) > 1:
            raise InputError(f"several channels could be it: {', '.join(found)}; name one in a mapping file")
        if found:
            return (found[0],)
    return None


def resolve_channels(names: list[str], mapping: ChannelMapping, where: str) -> dict[str, tuple[str, ...]]:
    """The channels of each field present, from the mapping or the default pass names.

    Raises:
        InputError: a mapped channel the file lacks, no ``position`` or ``normal``, or an
            ambiguous default, naming ``where`` (the file) and the field.
    """
    resolved = {}
    for name in VECTOR_FIELDS + SCALAR_FIELDS:
        if name in mapping.channels:
            missing = [c for c in mapping.channels[name] if c not in names]
            if missing:
                raise InputError(f"{where}: has no channel {missing[0]!r} (mapped to {name}); it has "
                                 f"{', '.join(sorted(names))}")
            resolved[name] = mapping.channels[name]
            continue
        try:
            found = (_find_vector if name in VECTOR_FIELDS else _find_scalar)(names, DEFAULT_PASSES[name])
        except InputError as error:
            raise InputError(f"{where}: {name}: {error}") from None
        if found is None and name == "mask":  # the A of the colour layer: A, Combined.A, ...
            alphas = [n for n in names if n.rpartition(".")[2] == "A"
                      and n.rpartition(".")[0].rpartition(".")[2].lower() in COLOUR_LAYERS]
            found = (alphas[0],) if alphas else None
        if found is not None:
            resolved[name] = found
    for name in ("position", "normal"):
        if name not in resolved:
            raise InputError(f"{where}: no {name} channels (tried passes {', '.join(DEFAULT_PASSES[name])}; "
                             f"it has {', '.join(sorted(names))}); name them in a mapping file (--mapping)")
    return resolved


def _openexr():
    try:
        import OpenEXR
    except ImportError:
        raise InputError("reading .exr G-buffers needs the OpenEXR bindings: pip install 'torchphong[exr]'") from None
    return OpenEXR


def _read(path: Path, *, header_only: bool):
    try:
        return _openexr().File(str(path), separate_channels=True, header_only=header_only)
    except InputError:
        raise
    except Exception as error:  # the bindings raise RuntimeError and others for unreadable files
        raise DamagedFile(f"{path}: not a readable EXR ({error})") from None


def _parts(exr, path: Path) -> tuple[dict, list[str]]:
    """The first part's header and every part's channel names."""
    try:
        names = [channel.name for part in exr.parts for channel in part.header["channels"]]
        header = exr.parts[0].header
    except (IndexError, KeyError, TypeError, AttributeError):
        raise DamagedFile(f"{path}: not a readable EXR (no part with channels)") from None
    if len(set(names)) != len(names):
        raise InputError(f"{path}: channel names repeat across the file's parts")
    return header, names


def _size(header: dict, path: Path) -> tuple[int, int]:
    low, high = header["dataWindow"]
    height, width = int(high[1]) - int(low[1]) + 1, int(high[0]) - int(low[0]) + 1
    if height < 1 or width < 1:
        raise DamagedFile(f"{path}: the dataWindow is empty ({width} x {height})")
    check_limit("pixels", height * width, f"{path}: dataWindow pixels")
    return height, width


def _camera_to_world(header: dict, mapping: ChannelMapping, path: Path, why: str) -> np.ndarray:
    if mapping.camera_to_world is not None:
        return mapping.camera_to_world
    if "worldToCamera" in header:  # Imath: row vectors, p_camera = p_world M
        world_to_camera = np.asarray(header["worldToCamera"], dtype=np.float64)
        if world_to_camera.shape != (4, 4) or not np.isfinite(world_to_camera).all() \
                or abs(np.linalg.det(world_to_camera[:3, :3])) < 1e-12:
            raise DamagedFile(f"{path}: the header's worldToCamera is not an invertible 4x4 matrix")
        return np.linalg.inv(world_to_camera).T
    raise InputError(f"{path}: {why} needs camera_to_world in the mapping (the header has no worldToCamera)")


def _eye(header: dict, mapping: ChannelMapping, path: Path) -> np.ndarray:
    if mapping.eye is not None:
        return np.asarray(mapping.eye, dtype=np.float64)
    if mapping.position_space == "camera" or "worldToCamera" in header:
        return _camera_to_world(header, mapping, path, "the eye")[:3, 3]
    raise InputError(f"{path}: no eye position: give \"eye\" in the mapping file (--mapping), or write "
                     "worldToCamera in the EXR header")


def inspect_exr(path: str | os.PathLike, mapping: ChannelMapping | None = None) -> tuple[int, int]:
    """Check an EXR G-buffer's header against the mapping without reading pixels; ``(height, width)``."""
    path, mapping = Path(path), mapping or ChannelMapping()
    header, names = _parts(_read(path, header_only=True), path)
    resolve_channels(names, mapping, str(path))
    _eye(header, mapping, path)
    return _size(header, path)


def load_exr_gbuffer(path: str | os.PathLike, mapping: ChannelMapping | None = None, *,
                     fields: Collection[str] | None = None):
    """Read an EXR G-buffer as a [`GBuffer`][torchphong.gbuffer.GBuffer] of ``(1, C, H, W)`` float32
    fields (world space; material maps defaulting as for an ``.npz``), worked in float32.

    Args:
        fields: the fields to read, as [`load_gbuffer`][torchphong.gbuffer.load_gbuffer] takes them
            (``mask`` and ``eye`` always); None reads every field.
    """
    from .gbuffer import CHANNELS, MATERIAL_DEFAULTS, GBuffer, check_frame_values

    path, mapping = Path(path), mapping or ChannelMapping()
    exr = _read(path, header_only=False)
    header, names = _parts(exr, path)
    resolved = resolve_channels(names, mapping, str(path))
    wanted = set(CHANNELS) if fields is None else {*fields, "mask"}
    height, width = _size(header, path)
    pixels = {}
    for part in exr.parts:
        pixels.update({name: channel.pixels for name, channel in part.channels.items()})
    arrays = {}
    for name, channels in resolved.items():
        if name not in wanted and not (name == "normal" and "mask" not in resolved):  # normals may give the mask
            continue
        planes = [np.asarray(pixels[c], dtype=np.float32) for c in channels]
        if any(p.shape != (height, width) for p in planes):
            raise InputError(f"{path}: {name} channels are not {height} x {width} (subsampled channels are not read)")
        arrays[name] = np.stack(planes)  # (C, H, W)
    if mapping.normal_encoding == "unsigned" and "normal" in arrays:
        arrays["normal"] = arrays["normal"] * np.float32(2.0) - np.float32(1.0)
    for name, space in (("position", mapping.position_space), ("normal", mapping.normal_space)):
        if space == "camera" and name in arrays:
            matrix = _camera_to_world(header, mapping, path, f"{name}_space 'camera'")
            flat = arrays[name].reshape(3, -1)
            if name == "position":
                flat = matrix[:3, :3].astype(np.float32) @ flat + matrix[:3, 3:4].astype(np.float32)
            else:  # normals by the inverse transpose, renormalised
                flat = np.linalg.inv(matrix[:3, :3]).T.astype(np.float32) @ flat
                length = np.linalg.norm(flat, axis=0, keepdims=True)
                flat = np.divide(flat, length, out=np.zeros_like(flat), where=length > 0)
            arrays[name] = flat.reshape(3, height, width)
    if "mask" in arrays:
        mask = arrays["mask"] > mapping.mask_threshold
    else:
        mask = np.abs(arrays["normal"]).sum(axis=0, keepdims=True) > 0
    covered = torch.from_numpy(mask)[None]
    # Off the mask every field is 0 (docs/gbuffer-file.md), whatever the renderer left there.
    gbuffer = {name: torch.where(covered, torch.from_numpy(value)[None], 0.0) for name, value in arrays.items()
               if name != "mask" and name in wanted}
    gbuffer["mask"] = covered.float()
    for name, value in MATERIAL_DEFAULTS.items():
        if name in wanted:
            gbuffer.setdefault(name, torch.full((1, CHANNELS[name], height, width), value))
    gbuffer["eye"] = torch.from_numpy(_eye(header, mapping, path)).float()[None]
    return check_frame_values(GBuffer(**gbuffer), path)
