"""Materials and textures that mesh files carry, and sampling textures at interpolated UVs.

What a file gives (each a default that the scene's ``material`` keys override):

- OBJ + MTL: ``Ka``, ``Kd``, ``Ks`` and ``Ns`` as ``ka``, ``kd``, ``ks`` and ``shininess``
  (read here at full precision), ``map_Kd`` and ``map_Ks`` as ``kd`` and ``ks`` textures.
- glTF / GLB: ``baseColorFactor`` as ``kd`` (trimesh holds it in 8 bits) and
  ``baseColorTexture`` as a ``kd`` texture; glTF has no Phong specular term, so ``ks`` and
  the shininess come from the scene.

A texture multiplies its factor (MTL: "multiplied by Kd"; glTF: factor times texture).
Texture images are 8-bit sRGB, decoded to linear RGB (kornia) once at load. Sampling is
bilinear between texel centres with the texture repeated (OpenGL's ``GL_REPEAT`` and
``GL_LINEAR``, no mipmaps), in linear RGB, ``v`` up (``v = 0`` is the bottom row of the image, as in OBJ, and as trimesh
turns glTF's UVs). A texture file that a mesh file names but that cannot be read is an
error naming both, where trimesh alone would drop it silently.
"""

from __future__ import annotations

import contextlib
import json
import os
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from ._checks import InputError
from .limits import check_limit, maximum
from .raster import Fragments, covered, interpolate_at, scatter_hits

#: The MTL texture maps read, and the material term each one multiplies.
MTL_MAPS = {"map_kd": "kd", "map_ks": "ks"}
_MTL_VALUES = {"ka": "ka", "kd": "kd", "ks": "ks", "ns": "shininess"}


def linear_texture(image: Any, where: str) -> Tensor:
    """An 8-bit sRGB image (PIL, or an ``H x W x C`` array) as linear RGB ``(3, H, W)`` float64."""
    array = np.asarray(image.convert("RGB") if hasattr(image, "convert") else image)
    if array.ndim != 3 or array.shape[2] < 3 or array.dtype != np.uint8:
        raise InputError(f"{where}: expected an 8-bit RGB image, got {array.dtype} of shape {array.shape}")
    srgb = torch.from_numpy(np.array(array[..., :3])).permute(2, 0, 1).double() / 255.0
    import kornia  # here, not at import: kornia costs half a second of start-up

    return kornia.color.rgb_to_linear_rgb(srgb)


def _open_image(path: Path, where: str) -> Tensor:
    from PIL import Image

    try:
        with Image.open(path) as image:  # the header only, so far
            check_limit("texture_pixels", image.width * image.height, f"{where}: texture {path}")
            return linear_texture(image, where)
    except OSError as error:
        raise InputError(f"{where}: cannot read texture {path} ({error})") from None


@contextlib.contextmanager
def texture_pixel_limit() -> Iterator[None]:
    """Within: Pillow refuses images of more than the ``texture_pixels`` limit (it raises
    ``DecompressionBombError`` from twice its ``MAX_IMAGE_PIXELS``) before decoding them."""
    from PIL import Image

    before = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = maximum("texture_pixels") // 2
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            yield
    finally:
        Image.MAX_IMAGE_PIXELS = before


#: Set to 1 to let a mesh file name material libraries and textures outside its own folder tree.
ANYWHERE = "TORCHPHONG_ASSETS_ANYWHERE"


def _beside(named: Path, mesh: Path, where: str, what: str) -> Path:
    """``named``, a file that the mesh file ``mesh`` names, if it lies in ``mesh``'s folder tree
    (a scene's assets stay where the scene is) or ``TORCHPHONG_ASSETS_ANYWHERE=1`` allows it."""
    if os.environ.get(ANYWHERE) != "1" and not named.resolve().is_relative_to(mesh.parent.resolve()):
        raise InputError(f"{where}.path: {mesh} names {what} {named}, outside its folder "
                         f"(set {ANYWHERE}=1 to allow that)")
    return named


def obj_materials(path: Path, where: str) -> dict[str, dict[str, Any]]:
    """The materials of an OBJ's MTL libraries: ``{name: {"values": {...}, "maps": {key: path}}}``,
    read here at full precision (trimesh keeps 8-bit colours, and drops a library it cannot
    parse, such as one with a single-number ``Ks``, which the MTL format allows).

    Every MTL library and texture the file names must exist: a missing one is an error
    naming it (trimesh would render the mesh without it).
    """
    materials: dict[str, dict[str, Any]] = {}
    for line in path.read_text(errors="replace").splitlines():
        words = line.split()
        if len(words) < 2 or words[0] != "mtllib":
            continue
        library = _beside(path.parent / line.split(None, 1)[1].strip(), path, where, "material library")
        if not library.is_file():
            raise InputError(f"{where}.path: {path} names material library {library}, which does not exist")
        current = None
        for number, mtl_line in enumerate(library.read_text(errors="replace").splitlines(), start=1):
            mtl_words = mtl_line.split()
            if not mtl_words:
                continue
            key = mtl_words[0].lower()
            if key == "newmtl":
                current = materials.setdefault(" ".join(mtl_words[1:]), {"values": {}, "maps": {}})
            elif current is None or len(mtl_words) < 2:
                continue
            elif key in MTL_MAPS:
                texture = _beside(library.parent / mtl_words[-1], path, where, "texture")  # options come first
                if not texture.is_file():
                    raise InputError(f"{where}.path: {library} line {number} names texture {texture}, "
                                     "which does not exist")
                current["maps"][key] = texture
            elif key in _MTL_VALUES:
                try:
                    numbers = [float(w) for w in mtl_words[1:4]]
                except ValueError:
                    raise InputError(f"{where}.path: {library} line {number}: {mtl_words[0]} needs a number "
                                     "or an RGB triple") from None
                name = _MTL_VALUES[key]
                # "Ks r [g b]": g and b default to r.
                current["values"][name] = numbers[0] if name == "shininess" else (numbers + numbers[:1] * 2)[:3]
    return materials


def check_gltf_references(path: Path, where: str) -> None:
    """A ``.gltf``'s external buffers and images must exist (a ``.glb`` embeds its own)."""
    try:
        document = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(f"{where}.path: cannot read glTF {path} ({error})") from None
    except RecursionError:
        raise InputError(f"{where}.path: cannot read glTF {path} (nested too deeply)") from None
    if not isinstance(document, dict):
        raise InputError(f"{where}.path: {path} is not a glTF document (its JSON is not an object)")
    for kind in ("buffers", "images"):
        if not isinstance(document.get(kind, []), list):
            raise InputError(f"{where}.path: {path}: glTF {kind!r} must be a list")
        for item in document.get(kind, []):
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and not uri.startswith("data:") and \
                    not _beside(path.parent / uri, path, where, kind[:-1]).is_file():
                raise InputError(f"{where}.path: {path} names {kind[:-1]} {path.parent / uri}, which does not exist")


def file_material(visual: Any, mtl: dict[str, dict[str, Any]], where: str) -> tuple[dict, dict]:
    """``(values, textures)`` that a trimesh visual's file gives: material terms
    (``kd: [r, g, b]``, ``shininess: n``) and textures (``kd: (3, H, W)`` linear).

    Args:
        mtl: the OBJ's :func:`obj_materials` (empty for other formats); a mesh is matched
            to its material by name, or to the only one there is.
    """
    material = getattr(visual, "material", None)
    if hasattr(material, "baseColorFactor"):  # glTF's PBR material
        values, textures = {}, {}
        if material.baseColorFactor is not None:
            values["kd"] = (np.asarray(material.baseColorFactor, dtype=np.float64)[:3] / 255.0).tolist()
        if material.baseColorTexture is not None:
            textures["kd"] = linear_texture(material.baseColorTexture, f"{where} (baseColorTexture)")
        return values, textures
    entry = mtl.get(getattr(material, "name", None)) or (next(iter(mtl.values())) if len(mtl) == 1 else None)
    if entry is None:
        return {}, {}
    textures = {MTL_MAPS[key]: _open_image(path, f"{where} ({key})") for key, path in entry["maps"].items()}
    return dict(entry["values"]), textures


def sample(texture: Tensor, uv: Tensor) -> Tensor:
    """Bilinear, repeated samples of ``texture`` ``(C, H, W)`` at ``uv`` ``(N, 2)``: ``(C, N)``.

    Differentiable with respect to ``texture`` and ``uv``.

    Examples:
        >>> texture = torch.tensor([[[0.0, 1.0], [2.0, 3.0]]])  # row 0 is the top (v = 1)
        >>> sample(texture, torch.tensor([[0.25, 0.75], [0.75, 0.25], [1.25, 0.75]])).tolist()
        [[0.0, 3.0, 0.0]]
    """
    # GL_REPEAT: coordinates wrapped into [0, 1), and the texture padded by one texel from
    # its opposite sides, so that the half texel at each border blends with the other side.
    wrapped = uv - torch.floor(uv)
    height, width = texture.shape[1:]
    padded = F.pad(texture[None], (1, 1, 1, 1), mode="circular")
    x = (wrapped[:, 0] * width + 1.0) / (width + 2.0)
    y = ((1.0 - wrapped[:, 1]) * height + 1.0) / (height + 2.0)  # v up, image rows down
    grid = torch.stack([2.0 * x - 1.0, 2.0 * y - 1.0], dim=1)
    samples = F.grid_sample(padded, grid.view(1, 1, -1, 2), mode="bilinear", padding_mode="border",
                            align_corners=False)
    return samples[0, :, 0]


def sample_textures(textures: Sequence[Tensor], face_texture: Tensor, face: Tensor, uv: Tensor) -> Tensor:
    """The texture value of each of ``N`` points, 1 where its face has no texture.

    Args:
        textures: ``T`` textures ``(C, H_t, W_t)``.
        face_texture: ``(F,)`` int64 index into ``textures`` per face, -1 for none.
        face: ``(N,)`` the face of each point; uv: ``(N, 2)`` its texture coordinates.

    Returns:
        ``(C, N)``.
    """
    which = face_texture.index_select(0, face)
    out = uv.new_ones(textures[0].shape[0], len(face))
    for index, texture in enumerate(textures):
        points = torch.nonzero(which == index).squeeze(1)
        out = out.index_copy(1, points, sample(texture, uv.index_select(0, points)))
    return out


def texture_images(textures: dict[str, tuple[Sequence[Tensor], Tensor]], names: Sequence[str], uv: Tensor,
                   faces: Tensor, fragments: Fragments) -> dict[str, Tensor]:
    """The textures of the terms ``names`` that have one, seen at every pixel: each
    ``(B, 3, H, W)``, 1 on faces without a texture, 0 on the background (the multiplier of
    that term's interpolated factor). The covered pixels' UVs are interpolated once for all.

    Args:
        textures: :attr:`~torchphong.mesh.MeshBatch.textures`, ``{term: (maps, face_texture)}``.
        uv: ``(V, 2)`` per-vertex texture coordinates; faces: ``(F, 3)``.
    """
    names = [name for name in names if name in textures]
    if not names:
        return {}
    hit, face = covered(fragments)
    uv_hit = interpolate_at(uv, faces, fragments, hit, face).t()
    return {name: scatter_hits(sample_textures([m.to(uv.dtype) for m in textures[name][0]], textures[name][1], face,
                                               uv_hit), hit, fragments) for name in names}
