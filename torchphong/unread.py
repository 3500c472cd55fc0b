"""What a mesh file asks for that torchphong does not read: said, never dropped in silence.

A file that merely *uses* something unread (a normal map, an alpha mode, a glTF extension
in ``extensionsUsed``, an MTL bump map) is drawn without it, and an [`AssetNotice`][]
warning names each such thing once per file. A glTF whose ``extensionsRequired`` lists
one that cannot be honoured (meshopt or quantized geometry, KTX2 textures) is an error naming the extension and what would read it: drawing it anyway
would draw something else.
"""

from __future__ import annotations

import json
import struct
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ._checks import InputError
from .gltf_uv import material_coordinates


class AssetNotice(UserWarning):
    """Said once per mesh file: what it asks for that torchphong does not read."""


#: glTF extensions read (trimesh decodes them, and torchphong maps what they give).
READ_EXTENSIONS = ("KHR_draco_mesh_compression", "EXT_texture_webp", "KHR_materials_pbrSpecularGlossiness",
                   "KHR_texture_transform")
#: Why a required extension cannot be honoured, and what to do, by extension.
_CANNOT_HONOUR = {
    "EXT_meshopt_compression": "meshopt-compressed buffers have no decoder here: write the file without "
                               "meshopt compression (for example gltfpack without -c)",
    "KHR_mesh_quantization": "quantized geometry is read as unscaled integers: write the file with float "
                             "attributes (for example gltfpack -noq)",
    "KHR_texture_basisu": "KTX2 / Basis Universal textures have no decoder here: convert them to PNG or JPEG",
}
#: glTF material properties torchphong does not read, and how a notice names each.
#: MTL statements read (lower case), and those that change nothing a Phong render shows
#: (an index of refraction, a transmission filter; ``d`` and ``Tr`` only when opaque).
_MTL_READ = ("newmtl", "ka", "kd", "ks", "ns", "ke", "illum", "map_ka", "map_kd", "map_ks", "map_ke", "norm",
             "map_bump", "bump")
_MTL_HARMLESS = ("ni", "tf")
_MTL_NAMES = {"map_d": "alpha maps (map_d)", "disp": "displacement maps (disp)", "decal": "decals (decal)",
              "refl": "reflection maps (refl)"}


def notice(path: Path, where: str, unread: Iterable[str]) -> None:
    """Say, as one [`AssetNotice`][], what the mesh file at ``path`` asks for that is
    not read (nothing when ``unread`` is empty)."""
    unread = list(dict.fromkeys(unread))
    if unread:
        warnings.warn(f"{where}.path: {path} asks for what torchphong does not read, so it is drawn without it: "
                      f"{'; '.join(unread)}", AssetNotice, stacklevel=2)


def gltf_document(path: Path, where: str) -> dict[str, Any]:
    """The JSON of a ``.gltf`` (its text) or ``.glb`` (its first chunk), as an object."""
    try:
        data = path.read_bytes()
        if path.suffix.lower() == ".glb":
            magic, _, _, length, kind = struct.unpack_from("<4sIIII", data)
            if magic != b"glTF" or kind != 0x4E4F534A:  # "JSON"
                raise ValueError("no glTF JSON chunk")
            data = data[20:20 + length]
        document = json.loads(data)
    except (OSError, struct.error, ValueError, RecursionError) as error:
        raise InputError(f"{where}.path: cannot read glTF {path} ({type(error).__name__}: {error})") from None
    if not isinstance(document, dict):
        raise InputError(f"{where}.path: {path} is not a glTF document (its JSON is not an object)")
    return document


def check_gltf(document: dict[str, Any], path: Path, where: str, *, metallic_roughness: str = "approximate") -> None:
    """An error for an ``extensionsRequired`` entry of the glTF ``document`` (the file at
    ``path``) that cannot be honoured; a notice for everything else it uses and torchphong
    does not read (its metallic-roughness read as ``metallic_roughness`` says,
    `torchphong.gltf_material`)."""
    required = [name for name in _names(document.get("extensionsRequired")) if name not in READ_EXTENSIONS]
    if required:
        reasons = "; ".join(f"{name}: {_CANNOT_HONOUR.get(name, 'torchphong cannot read it')}" for name in required)
        raise InputError(f"{where}.path: {path} requires glTF extensions that cannot be read ({reasons})")
    notice(path, where, _gltf_unread(document, metallic_roughness))


def _names(value: Any) -> list[str]:
    return [name for name in value if isinstance(name, str)] if isinstance(value, list) else []


def _gltf_unread(document: dict[str, Any], metallic_roughness: str) -> list[str]:
    unread = []
    materials = document.get("materials")
    for material in materials if isinstance(materials, list) else []:
        if not isinstance(material, dict):
            continue
        for key, factor in (("occlusionTexture", "strength"), ("normalTexture", "scale")):
            info = material.get(key)
            if isinstance(info, dict) and info.get(factor, 1) != 1:
                unread.append(f"{key} {factor} {info[factor]} (read as 1)")
        pbr = material.get("pbrMetallicRoughness")
        if isinstance(pbr, dict) and "metallicRoughnessTexture" in pbr and metallic_roughness == "approximate":
            unread.append("metallicRoughnessTexture (its factors are used)")
        if material.get("alphaMode") == "BLEND":
            unread.append("alpha mode BLEND (drawn opaque)")
    unread += material_coordinates(document)[1]
    textures = document.get("textures")
    if any(isinstance(t, dict) and "source" not in t and "EXT_texture_webp" not in (t.get("extensions") or {})
           for t in (textures if isinstance(textures, list) else [])):
        unread.append("textures without a PNG or JPEG source (KTX2 only: dropped)")
    unread += [f"glTF extension {name}" for name in _names(document.get("extensionsUsed"))
               if name not in READ_EXTENSIONS]
    return unread


def mtl_unread(words: list[str]) -> str | None:
    """How a notice names the MTL statement of ``words`` (one line's) when it is not read,
    or None when it is read or changes nothing a Phong render shows."""
    key = words[0].lower()
    if key in _MTL_READ or key in _MTL_HARMLESS or key.startswith("#"):
        return None
    if key in ("d", "tr"):
        opaque = 1.0 if key == "d" else 0.0
        try:
            return None if float(words[-1]) == opaque else f"transparency ({words[0]} {words[-1]}: drawn opaque)"
        except ValueError:
            return None
    return _MTL_NAMES.get(key, f"the MTL statement {words[0]}")
