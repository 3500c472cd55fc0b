"""Materials and textures that mesh files carry, and sampling textures at interpolated UVs.

What a file gives (each a default that the scene's ``material`` keys override):

- OBJ + MTL: ``Ka``, ``Kd``, ``Ks``, ``Ns`` and ``Ke`` as ``ka``, ``kd``, ``ks``,
  ``shininess`` and the emission ``ke`` (read at full precision, see
  `torchphong.mesh_files`); ``map_Ka``, ``map_Kd``, ``map_Ks`` and ``map_Ke`` as
  ``ka``, ``kd``, ``ks`` and ``ke`` textures.
- glTF / GLB: the base colour, occlusion, normal map, emission and metallic-roughness,
  as `torchphong.gltf_material` maps them (glTF's default emissive factor is 0: an
  emissive texture alone emits nothing).

A texture multiplies its own term's factor, in every shading mode (MTL: "multiplied by
Kd"; glTF: factor times texture). Texture images are sRGB: 8-bit images (palette, grey,
grey-alpha and RGBA ones too; alpha is not used) and 16-bit PNGs are kept as their integer
texels, decoded once per image file, and turned into linear RGB only where sampled, so a
frame costs what its sampled pixels cost, not what the texture holds. Sampling is
bilinear between texel centres with the texture repeated (OpenGL's ``GL_REPEAT`` and
``GL_LINEAR``, no mipmaps), in linear RGB, ``v`` up (``v = 0`` is the bottom row of the
image, as in OBJ, and as trimesh turns glTF's UVs).
"""

from __future__ import annotations

import contextlib
import functools
import io
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ._checks import InputError
from ._tracing import tracing
from .limits import check_limit
from .gltf_material import gltf_material
from .mesh_files import MTL_MAPS
from .unread import notice
from .raster import Fragments, covered, interpolate_at, scatter_hits

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: PNG colour types kornia-rs decodes at 16 bits, and its name for each.
_PNG16_MODES = {0: "mono", 2: "rgb", 6: "rgba"}
#: The code value of 1.0 for each integer texel type (see `linear_texels`).
_FULL_SCALE = {torch.uint8: 255, torch.int32: 65535}


def linear_texels(texels: Tensor, dtype: torch.dtype) -> Tensor:
    """Texel values as linear RGB in ``dtype``: integer texels are sRGB code values (``uint8``
    8-bit, ``int32`` 16-bit), decoded through a table of every code value; floating texels
    are already linear (a user's texture)."""
    if texels.is_floating_point():
        return texels.to(dtype)
    table = _decoding_table.__wrapped__ if tracing() else _decoding_table  # traced, a cache is not state to keep
    return torch.take(table(_FULL_SCALE[texels.dtype], dtype, texels.device), texels.long())


@functools.lru_cache(maxsize=16)
def _decoding_table(full_scale: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """The linear value of every sRGB code value ``0 .. full_scale``, made once per kind."""
    import kornia  # here, not at import: kornia costs half a second of start-up

    codes = torch.arange(full_scale + 1, dtype=dtype, device=device) / full_scale
    return kornia.color.rgb_to_linear_rgb(codes.reshape(1, -1, 1).expand(3, -1, -1))[0, :, 0]


def _png16(data: bytes | None) -> np.ndarray | None:
    """A 16-bit grey, RGB or RGBA PNG's texels ``H x W x C`` uint16 (Pillow keeps 8 of their
    bits, or clips grey to 8 bits), or None for any other image."""
    if data is None or data[:8] != _PNG_SIGNATURE or len(data) < 26 or data[24] != 16 or data[25] not in _PNG16_MODES:
        return None
    import kornia_rs

    shape = (int.from_bytes(data[20:24], "big"), int.from_bytes(data[16:20], "big"))
    return np.asarray(kornia_rs.io.decode_image_png_u16(data, shape, _PNG16_MODES[data[25]]))


def image_texels(image: Any, where: str, data: bytes | None = None) -> Tensor:
    """The texels ``(3, H, W)`` of a PIL image (``data``: its file's bytes, when known), as
    `linear_texels` reads them: ``uint8``, or ``int32`` for 16-bit and floating-point
    images."""
    check_limit("texture_pixels", image.width * image.height, f"{where}: texture")
    try:
        sixteen = _png16(data)
        if sixteen is not None:
            array = sixteen.astype(np.int32)
        elif image.mode.startswith("I"):  # 16- or 32-bit grey, read as 16-bit code values
            array = np.clip(np.asarray(image, dtype=np.int64), 0, 65535).astype(np.int32)
        elif image.mode == "F":  # floating-point grey in [0, 1], kept to 16 bits
            array = np.round(np.clip(np.asarray(image, dtype=np.float64), 0.0, 1.0) * 65535).astype(np.int32)
        else:
            array = np.asarray(image.convert("RGB"))
    except (OSError, ValueError) as error:
        raise InputError(f"{where}: cannot decode texture ({error})") from None
    array = array.reshape(array.shape[0], array.shape[1], -1)
    array = np.repeat(array, 3, axis=2) if array.shape[2] == 1 else array[..., :3]
    # Channels interleaved in memory (a view of H x W x 3), so a texel's three are read together.
    return torch.from_numpy(np.array(array)).permute(2, 0, 1)


def _read_texture(path: Path, where: str) -> Tensor:
    from PIL import Image

    try:
        data = path.read_bytes()
        with sized_by_torchphong(), Image.open(io.BytesIO(data)) as image:  # the header only, so far
            return image_texels(image, f"{where}: {path}", data)
    except OSError as error:
        raise InputError(f"{where}: cannot read texture {path} ({error})") from None


@contextlib.contextmanager
def sized_by_torchphong() -> Iterator[None]:
    """Within: Pillow opens an image of any declared size (reading its header only), and the
    ``texture_pixels`` limit is checked by `image_texels` before any decoding. Pillow
    would refuse some (``DecompressionBombError``), and trimesh drops, without a word, a
    texture that Pillow refuses to open."""
    from PIL import Image

    before = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None
    try:
        yield
    finally:
        Image.MAX_IMAGE_PIXELS = before


def _embedded_bytes(image: Any) -> bytes | None:
    """The encoded bytes of an image trimesh opened from a glTF buffer and has not decoded."""
    stream = getattr(image, "fp", None)
    return stream.getvalue() if isinstance(stream, io.BytesIO) else None


class TextureCache:
    """Textures decoded once per image file or embedded image, shared by every mesh that
    names it (within one scene)."""

    def __init__(self) -> None:
        self._decoded: dict[Any, tuple[Any, Tensor]] = {}

    def file(self, path: Path, where: str) -> Tensor:
        key = path.resolve()
        if key not in self._decoded:
            self._decoded[key] = (None, _read_texture(path, where))
        return self._decoded[key][1]

    def image(self, image: Any, where: str) -> Tensor:
        key = id(image)  # the image is held with its texels, so its id is not reused meanwhile
        if key not in self._decoded:
            self._decoded[key] = (image, image_texels(image, where, _embedded_bytes(image)))
        return self._decoded[key][1]

    def data_image(self, image: Any, where: str, channel: int | None = None) -> Tensor:
        """An image that holds data, not colour (an occlusion or a normal map): its texels
        as linear float32 values in [0, 1], not sRGB-decoded; ``channel`` alone on all three
        channels when given (glTF's occlusion is the red one)."""
        return self._as_data((id(image), channel), image, lambda: self.image(image, where), channel)

    def alpha_image(self, image: Any, where: str) -> Tensor | None:
        """The alpha of an image's texels as linear float32 values in [0, 1] on all three
        channels, or None when the image has no alpha (every texel opaque)."""
        key = (id(image), "alpha")
        if key not in self._decoded:
            check_limit("texture_pixels", image.width * image.height, f"{where}: texture")
            sixteen = _png16(_embedded_bytes(image))
            if sixteen is not None and sixteen.ndim == 3 and sixteen.shape[2] == 4:
                alpha = sixteen[..., 3].astype(np.float32) / 65535.0
            elif image.mode in ("RGBA", "LA", "PA", "La", "RGBa") or "transparency" in image.info:
                alpha = np.asarray(image.convert("RGBA"))[..., 3].astype(np.float32) / 255.0
            else:
                alpha = None
            values = None if alpha is None else torch.from_numpy(np.ascontiguousarray(alpha))[None].expand(3, -1, -1)
            self._decoded[key] = (image, None if values is None else values.contiguous())
        return self._decoded[key][1]

    def data_file(self, path: Path, where: str) -> Tensor:
        """`data_image` of an image file."""
        return self._as_data((path.resolve(), "data"), None, lambda: self.file(path, where), None)

    def _as_data(self, key: Any, image: Any, texels_of, channel: int | None) -> Tensor:
        if key not in self._decoded:
            texels = texels_of()
            values = texels.float() / _FULL_SCALE[texels.dtype]
            values = values if channel is None else values[channel:channel + 1].expand(3, -1, -1)
            self._decoded[key] = (image, values.contiguous())
        return self._decoded[key][1]


def file_material(visual: Any, mtl: dict[str, dict[str, Any]], where: str, textures: TextureCache,
                  metallic_roughness: str = "approximate") -> tuple[dict, dict]:
    """``(values, textures)`` that a trimesh visual's file gives: material terms
    (``kd: [r, g, b]``, ``shininess: n``, ``ke: [r, g, b]``) and textures (``kd: (3, H, W)``
    texels).

    Args:
        mtl: the OBJ's `obj_materials` (empty for other
            formats); a mesh is matched to its material by name, or to the only one there is.
        textures: where decoded textures are kept for the other meshes that name them.
        metallic_roughness: how a glTF material's metallic-roughness is read
            (`torchphong.gltf_material`).
    """
    material = getattr(visual, "material", None)
    if hasattr(material, "baseColorFactor"):  # glTF's PBR material
        return gltf_material(material, where, textures, metallic_roughness)
    entry = mtl.get(getattr(material, "name", None)) or (next(iter(mtl.values())) if len(mtl) == 1 else None)
    if entry is None:
        return {}, {}
    maps = {}
    for key, path in entry["maps"].items():
        texels = textures.file(path, f"{where} ({key})")
        if MTL_MAPS[key] != "normal":
            maps[MTL_MAPS[key]] = texels
        elif key == "norm" or looks_like_normal_map(texels):  # "bump" names normal maps too
            maps["normal"] = textures.data_file(path, f"{where} ({key})")
        else:
            notice(path, where, [f"a bump (height) map ({key}): only normal maps are read"])
    return dict(entry["values"]), maps


def looks_like_normal_map(texels: Tensor) -> bool:
    """Whether 8- or 16-bit ``texels`` ``(3, H, W)`` hold tangent-space normals rather than
    heights (grey): coloured, with blue (``+z``, towards the surface's outside) above 0.6
    and above red and green on average."""
    scale = _FULL_SCALE[texels.dtype] if not texels.is_floating_point() else 1.0
    red, green, blue = (float(m) for m in texels.reshape(3, -1).double().mean(dim=1) / scale)
    coloured = bool((texels[0] != texels[2]).any())
    return coloured and blue > 0.6 and blue >= max(red, green)


#: The code value of 1.0 of each integer type a file's vertex colours come in.
_COLOUR_SCALE = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}


def file_vertex_colours(visual: Any, values: dict) -> Tensor | None:
    """The ``(V, 3)`` vertex colours of a trimesh visual (float64, the ``kd`` of each vertex),
    or None. A colour-only visual's 8-bit colours, or the colours a file gives beside its
    UVs or material (glTF's ``COLOR_0``, which trimesh keeps apart as a vertex attribute),
    times a glTF material's ``baseColorFactor`` (``values["kd"]``, from `file_material`),
    as glTF multiplies them."""
    if getattr(visual, "kind", None) == "vertex":
        return torch.from_numpy(np.asarray(visual.vertex_colors)[:, :3].astype(np.float64) / 255.0)
    attributes = getattr(visual, "vertex_attributes", None)
    colours = None if attributes is None else attributes.get("color")
    if colours is None:
        return None
    colours = np.asarray(colours)
    colours = colours.reshape(len(colours), -1)[:, :3].astype(np.float64) / _COLOUR_SCALE.get(colours.dtype, 1.0)
    if hasattr(getattr(visual, "material", None), "baseColorFactor") and "kd" in values:
        colours = colours * np.asarray(values["kd"], dtype=np.float64)
    return torch.from_numpy(np.ascontiguousarray(colours))


def sample(texture: Tensor, uv: Tensor) -> Tensor:
    """Bilinear, repeated samples of ``texture`` ``(C, H, W)`` at ``uv`` ``(N, 2)``: ``(C, N)``
    linear values in ``uv``'s dtype (see `linear_texels`).

    Only the four texels around each point are read and decoded. Differentiable with
    respect to ``uv`` and a floating ``texture``.

    Examples:
        >>> texture = torch.tensor([[[0.0, 1.0], [2.0, 3.0]]])  # row 0 is the top (v = 1)
        >>> sample(texture, torch.tensor([[0.25, 0.75], [0.75, 0.25], [1.25, 0.75]])).tolist()
        [[0.0, 3.0, 0.0]]
    """
    channels, height, width = texture.shape
    # Texel coordinates with texel centres at integers; v up, image rows down; GL_REPEAT
    # wraps the neighbours of border texels to the opposite side.
    x = (uv[:, 0] - torch.floor(uv[:, 0])) * width - 0.5
    y = (1 - (uv[:, 1] - torch.floor(uv[:, 1]))) * height - 0.5
    left, top = torch.floor(x), torch.floor(y)
    fx, fy = x - left, y - top
    column = torch.stack([left, left + 1]).long() % width  # (2, N)
    row = torch.stack([top, top + 1]).long() % height
    corners = (row[:, None] * width + column[None]).reshape(-1)  # (top|bottom) x (left|right) x N
    wx, wy = torch.stack([1 - fx, fx]), torch.stack([1 - fy, fy])
    weights = (wy[:, None] * wx[None]).reshape(4, -1)
    if tracing():  # a gather per channel: compiled, one loop over the points, not over channels within each
        return torch.stack([(linear_texels(plane.reshape(-1).index_select(0, corners), uv.dtype).view(4, -1)
                             * weights).sum(dim=0) for plane in texture])
    # Texels as rows of their channels (a view for the textures files give, see image_texels).
    rows = texture.permute(1, 2, 0).reshape(-1, channels).index_select(0, corners)
    texels = linear_texels(rows, uv.dtype).reshape(4, -1, channels)
    return (texels * weights[..., None]).sum(dim=0).t()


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
        if tracing():  # every point sampled, so that shapes do not depend on the data
            out = torch.where(which == index, sample(texture, uv), out)
            continue
        points = torch.nonzero(which == index).squeeze(1)
        out = out.index_copy(1, points, sample(texture, uv.index_select(0, points)))
    return out


def texture_images(textures: dict[str, tuple[Sequence[Tensor], Tensor]], names: Sequence[str], uv: Tensor,
                   faces: Tensor, fragments: Fragments) -> dict[str, Tensor]:
    """The textures of the terms ``names`` that have one, seen at every pixel: each
    ``(B, 3, H, W)``, 1 on faces without a texture, 0 on the background (the multiplier of
    that term's interpolated factor). The covered pixels' UVs are interpolated once for all
    (traced, every pixel's, in the graph, where the sampling fuses with the shading).

    Args:
        textures: `textures`, ``{term: (maps, face_texture)}``.
        uv: ``(V, 2)`` per-vertex texture coordinates; faces: ``(F, 3)``.
    """
    names = [name for name in names if name in textures]
    if not names:
        return {}
    hit, face = covered(fragments)
    uv_hit = interpolate_at(uv, faces, fragments, hit, face).t()
    return {name: scatter_hits(sample_textures(textures[name][0], textures[name][1], face, uv_hit), hit, fragments) for name in names}

