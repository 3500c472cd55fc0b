"""glTF texture coordinates as authored: the set a texture names (``texCoord`` 0 or 1) and
its ``KHR_texture_transform`` (offset, rotation, scale, and its own ``texCoord``).

trimesh loads ``TEXCOORD_0`` as it is. So before it reads a file whose textures ask for
more, each primitive of such a material is given the set its textures name as
``TEXCOORD_0``, and each material a name that says which it is; after, the transform is
applied to that material's meshes' UVs and the names are put back. A mesh has one set of
UVs: its base colour texture's coordinates (else its emissive, normal or occlusion
texture's, in that order) are used, and a
texture of the same material that asks for others is said in a notice
(`torchphong.unread`).
"""

from __future__ import annotations

import copy
import io
import json
import math
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: The texture references whose coordinates are used, in the order one is chosen.
SAMPLED = (("pbrMetallicRoughness", "baseColorTexture"), (None, "emissiveTexture"), (None, "normalTexture"),
           (None, "occlusionTexture"))
#: The name a material carries while trimesh reads the file, before its index.
_TAG = "torchphong-material-"


@dataclass(frozen=True)
class TextureCoordinates:
    """Where a material's textures are sampled: the UV set, and a 3 x 3 transform of glTF
    UVs (``v`` down; column vectors) or None."""

    uv_set: int
    transform: np.ndarray | None = None


def coordinates_of(info: dict[str, Any]) -> TextureCoordinates:
    """The coordinates a glTF texture reference ``info`` asks for: ``T * R * S`` of its
    ``KHR_texture_transform`` (as that extension defines them) and its set."""
    uv_set = info.get("texCoord", 0)
    transform = (info.get("extensions") or {}).get("KHR_texture_transform")
    if not isinstance(transform, dict):
        return TextureCoordinates(uv_set if isinstance(uv_set, int) else 0)
    uv_set = transform.get("texCoord", uv_set)
    (ox, oy), rotation, (sx, sy) = (transform.get("offset", (0.0, 0.0)), transform.get("rotation", 0.0),
                                    transform.get("scale", (1.0, 1.0)))
    c, s = math.cos(rotation), math.sin(rotation)
    matrix = np.array([[1, 0, ox], [0, 1, oy], [0, 0, 1]]) @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) \
        @ np.diag([sx, sy, 1.0])
    return TextureCoordinates(uv_set if isinstance(uv_set, int) else 0, matrix)


def _references(material: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """The sampled texture references of a glTF material, by name, in `SAMPLED` order."""
    found = []
    for parent, key in SAMPLED:
        holder = material.get(parent) if parent else material
        info = holder.get(key) if isinstance(holder, dict) else None
        if isinstance(info, dict) and "index" in info:
            found.append((key, info))
    return found


def material_coordinates(document: dict[str, Any]) -> tuple[list[TextureCoordinates], list[str]]:
    """Each material's `TextureCoordinates` (set 0, untransformed, when it has no
    texture), and what its other textures ask for that is not used."""
    chosen, unused = [], []
    materials = document.get("materials")
    for material in materials if isinstance(materials, list) else []:
        references = _references(material) if isinstance(material, dict) else []
        coordinates = [coordinates_of(info) for _, info in references]
        first = coordinates[0] if coordinates else TextureCoordinates(0)
        for (key, _), other in zip(references[1:], coordinates[1:]):
            if other.uv_set != first.uv_set or not _same(other.transform, first.transform):
                unused.append(f"{key}'s own texture coordinates (sampled at {references[0][0]}'s)")
        if first.uv_set > 1:
            unused.append(f"texture coordinate set {first.uv_set} (texCoord {first.uv_set}: sampled at TEXCOORD_0)")
        chosen.append(first)
    return chosen, unused


def _same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and np.allclose(a, b))


def needs_edit(coordinates: list[TextureCoordinates]) -> bool:
    """Whether some material asks for more than trimesh reads (set 1, or a transform)."""
    return any(c.uv_set == 1 or c.transform is not None for c in coordinates)


def edited(document: dict[str, Any], coordinates: list[TextureCoordinates]) -> dict[str, Any]:
    """``document`` with each material named by its index (`_TAG`) and each primitive of
    a material sampled at set 1 given its ``TEXCOORD_1`` as ``TEXCOORD_0``."""
    document = copy.deepcopy(document)
    for index, material in enumerate(document["materials"]):
        if isinstance(material, dict):
            material["name"] = f"{_TAG}{index}"
    for mesh in document.get("meshes") or []:
        for primitive in (mesh.get("primitives") or []) if isinstance(mesh, dict) else []:
            index = primitive.get("material") if isinstance(primitive, dict) else None
            attributes = primitive.get("attributes") if isinstance(primitive, dict) else None
            if isinstance(index, int) and 0 <= index < len(coordinates) and coordinates[index].uv_set == 1 \
                    and isinstance(attributes, dict) and "TEXCOORD_1" in attributes:
                attributes["TEXCOORD_0"] = attributes["TEXCOORD_1"]
    return document


def file_with(document: dict[str, Any], path: Path) -> io.BytesIO:
    """The file at ``path`` (a ``.gltf`` or ``.glb``) with ``document`` as its JSON."""
    text = json.dumps(document).encode()
    if path.suffix.lower() != ".glb":
        return io.BytesIO(text)
    data = path.read_bytes()
    rest = data[20 + struct.unpack_from("<I", data, 12)[0]:]  # the chunks after the JSON (the binary one)
    text += b" " * (-len(text) % 4)  # chunks are 4-byte aligned; JSON pads with spaces
    header = struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(text) + len(rest))
    return io.BytesIO(header + struct.pack("<I4s", len(text), b"JSON") + text + rest)


def apply(loaded: Any, document: dict[str, Any], coordinates: list[TextureCoordinates]) -> None:
    """Transform the UVs of every mesh of ``loaded`` (read from `edited`) by its
    material's transform, and give each material its name in ``document`` back."""
    import trimesh

    meshes = list(loaded.geometry.values()) if isinstance(loaded, trimesh.Scene) else [loaded]
    materials = {}
    for mesh in meshes:
        material = getattr(mesh.visual, "material", None)
        name = getattr(material, "name", None)
        if not (isinstance(name, str) and name.startswith(_TAG)):
            continue
        index = int(name[len(_TAG):])
        materials[id(material)] = (material, index)
        transform = coordinates[index].transform
        if transform is not None and getattr(mesh.visual, "uv", None) is not None:
            uv = np.asarray(mesh.visual.uv, dtype=np.float64)
            # trimesh turned v up (v = 1 - v_glTF); the transform acts on glTF's.
            gltf = np.stack([uv[:, 0], 1.0 - uv[:, 1], np.ones(len(uv))])
            moved = transform @ gltf
            mesh.visual.uv = np.stack([moved[0], 1.0 - moved[1]], axis=1)
    for material, index in materials.values():
        material.name = document["materials"][index].get("name")
