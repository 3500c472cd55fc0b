"""The G-buffer: per-pixel surface samples, the contract between rasterizer and shading.

In Python every image-like field is ``B x C x H x W`` (PyTorch/kornia); on disk a file
holds one frame as ``H x W x C`` arrays ([docs/gbuffer-file.md](gbuffer-file.md)). A field that was not
produced (or is not needed) is None.
"""

from __future__ import annotations

import dataclasses
import math
import os
import struct
import zipfile
import zlib
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import torch
from torch import Tensor
from zlib_ng import zlib_ng

from ._allocator import settle_malloc_thresholds
from ._atomic import atomic_output
from ._checks import DamagedFile, InputError, shape_text
from ._layout import in_memory_order
from ._pinned import pinned
from ._tracing import tracing
from .exr_gbuffer import ChannelMapping, inspect_exr, load_exr_gbuffer
from .limits import check_limit

#: Channels of every image-like field, in file order.
CHANNELS = {
    "position": 3,
    "normal": 3,
    "ka": 3,
    "kd": 3,
    "ks": 3,
    "shininess": 1,
    "ke": 3,
    "mask": 1,
    "depth": 1,
    "face_id": 1,
    "bary": 3,
}
#: Fields a file must hold to be shaded; material maps default as a scene's material does,
#: and a frame without ``ke`` emits no light.
REQUIRED = ("position", "normal", "mask", "eye")
#: Every field shading may read (a stage's ``requires`` is among them): not ``depth``,
#: ``face_id`` or ``bary``.
SHADING_FIELDS = ("position", "normal", "ka", "kd", "ks", "shininess", "ke", "mask", "eye")
MATERIAL_DEFAULTS = {"ka": 0.0, "kd": 1.0, "ks": 0.0, "shininess": 1.0}
#: The fields checked as materials: finite and not negative on covered pixels.
MATERIAL_FIELDS = ("ka", "kd", "ks", "shininess", "ke")


def check_gbuffer_shapes(gbuffer: GBuffer) -> None:
    """An [`InputError`][torchphong._checks.InputError] naming the field of ``gbuffer`` that is not
    a tensor of the
    shape its name asks for, channels first (``(B, C, H, W)``, material maps ``C`` = 3 or
    1; ``eye`` ``(B, 3)``, ``B`` or 1), or not of the others' ``B``, ``H`` and ``W``, or
    the wrong kind (``face_id`` integer, the others floating; ``mask`` may be boolean)."""
    size, first = None, None
    for name, value in gbuffer.fields().items():
        if not isinstance(value, Tensor):
            raise InputError(f"GBuffer.{name} must be a tensor, got {type(value).__name__}")
        if name == "eye":
            if value.ndim != 2 or value.shape[1] != 3:
                raise InputError(f"GBuffer.eye must be (B, 3), got {shape_text(value)}")
            continue
        channels = (CHANNELS[name], 1) if name in ("ka", "kd", "ks", "ke") else (CHANNELS[name],)
        if value.ndim != 4 or value.shape[1] not in channels:
            layout = " (fields are channels first: an H x W x C array is value.permute(2, 0, 1)[None])" \
                if value.ndim == 3 and value.shape[-1] in channels else ""
            raise InputError(f"GBuffer.{name} must be (B, {CHANNELS[name]}, H, W), got {shape_text(value)}{layout}")
        if size is None:
            size, first = (value.shape[0], *value.shape[2:]), name
        elif (value.shape[0], *value.shape[2:]) != size:
            raise InputError(f"GBuffer.{name} is {shape_text(value)}, but {first} is {size[0]} frames of "
                             f"{size[1]} x {size[2]}: every field must have the same B, H and W")
        integer = name == "face_id"
        if (not value.is_floating_point()) != integer and not (name == "mask" and value.dtype == torch.bool):
            kind = "an integer" if integer else "a floating"
            raise InputError(f"GBuffer.{name} must be {kind} tensor, got {value.dtype}")
    if gbuffer.eye is not None and size is not None and gbuffer.eye.shape[0] not in (1, size[0]):
        raise InputError(f"GBuffer.eye is {shape_text(gbuffer.eye)} for {size[0]} frames: give one eye or one per frame")


@dataclass(frozen=True)
class GBuffer:
    """Per-pixel surface samples of ``B`` frames (nearest surface only).

    Attributes:
        position: ``(B, 3, H, W)`` world-space position; 0 off-mask.
        normal: ``(B, 3, H, W)`` unit world-space shading normal; 0 off-mask.
        ka: ``(B, 3, H, W)`` ambient reflectance.
        kd: ``(B, 3, H, W)`` diffuse reflectance.
        ks: ``(B, 3, H, W)`` specular reflectance.
        shininess: ``(B, 1, H, W)`` specular exponent.
        ke: ``(B, 3, H, W)`` emission (linear RGB, at least 0); None emits no light.
        mask: ``(B, 1, H, W)`` 1 where a surface was hit, else 0 (the background).
        depth: ``(B, 1, H, W)`` distance along the camera's viewing axis.
        face_id: ``(B, 1, H, W)`` int64 index of the face hit, -1 on the background.
        eye: ``(B, 3)`` camera position in world space.
        bary: ``(B, 3, H, W)`` perspective-correct barycentrics in that face (from the
            rasterizer; an extra array in files); 0 on the background.

    Examples:
        >>> import torchphong as tp
        >>> gbuffer = tp.sphere_gbuffer(height=8, width=8)
        >>> gbuffer.batch_size, gbuffer.height, gbuffer.width, gbuffer.normal.shape
        (1, 8, 8, torch.Size([1, 3, 8, 8]))
        >>> gbuffer.rows(2, 4).position.shape  # rows 2 and 3
        torch.Size([1, 3, 2, 8])
    """

    position: Tensor | None = None
    normal: Tensor | None = None
    ka: Tensor | None = None
    kd: Tensor | None = None
    ks: Tensor | None = None
    shininess: Tensor | None = None
    ke: Tensor | None = None
    mask: Tensor | None = None
    depth: Tensor | None = None
    face_id: Tensor | None = None
    eye: Tensor | None = None
    bary: Tensor | None = None

    def __post_init__(self) -> None:
        if tracing():  # shapes are symbols while torch traces: nothing to check, and no guards
            return
        check_gbuffer_shapes(self)
        if self.mask is not None and self.mask.dtype == torch.bool:  # a boolean mask is welcome
            dtype = self.position.dtype if self.position is not None else torch.float32
            object.__setattr__(self, "mask", self.mask.to(dtype))

    def fields(self) -> dict[str, Tensor]:
        """The fields that are present, by name."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}

    def replace(self, **changes: Tensor | None) -> GBuffer:
        """A copy with some fields replaced (or dropped with None)."""
        return dataclasses.replace(self, **changes)

    # Sizes as the shapes give them: ints, or symbols while torch.export traces (no int(),
    # which would fix them to the example's).
    @property
    def batch_size(self) -> int:
        return self.mask.shape[0]

    @property
    def height(self) -> int:
        return self.mask.shape[2]

    @property
    def width(self) -> int:
        return self.mask.shape[3]

    def rows(self, start: int, stop: int) -> GBuffer:
        """The image rows ``start:stop`` of every image-like field (``eye`` is kept)."""
        return self.replace(
            **{name: value[:, :, start:stop] for name, value in self.fields().items() if name != "eye"}
        )

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None, *,
           non_blocking: bool = False) -> GBuffer:
        """Move to ``device`` and cast floating fields to ``dtype`` (``face_id`` stays int64);
        ``non_blocking`` as for `torch.Tensor.to` (asynchronous from pinned memory).

        Casting to a narrower dtype saturates instead of overflowing: float16 cannot hold a
        shininess of 1e5, which becomes 65504 rather than inf.
        """
        changes = {}
        for name, value in self.fields().items():
            if dtype is not None and value.is_floating_point() and value.dtype != dtype:
                limit = torch.finfo(dtype).max
                value = value.clamp(-limit, limit) if torch.finfo(value.dtype).max > limit else value
                value = value.to(dtype)
            changes[name] = value.to(device, non_blocking=non_blocking) if device is not None else value
        return self.replace(**changes)

    def pin_memory(self) -> GBuffer:
        """Every field in pinned (page-locked) memory, for ``DataLoader(pin_memory=True)`` and
        fast copies to a GPU; the fields as they are where pinning is not available."""
        return self.replace(**{name: pinned(value) for name, value in self.fields().items()})

    def dynamic_shapes(self, *, batch: bool = True, size: bool = True) -> list[dict[int, Any] | None]:
        """The ``dynamic_shapes`` entry of this G-buffer for ``torch.export.export``: a
        dynamic batch (``batch``) and image height and width (``size``), the same symbols
        across its fields. torch.export sees a G-buffer as the list of its present fields,
        so the spec is a list in field order, not a ``GBuffer``.

        The example G-buffer must be at least 2 along each dynamic axis (torch.export
        specialises sizes 0 and 1): [`cat`][torchphong.gbuffer.GBuffer.cat] two frames for a dynamic batch.

        Examples:
            >>> from torchphong import PhongShading, load_lights, sphere_gbuffer
            >>> shade = PhongShading(load_lights([{"type": "point", "position": [0, 2, 3], "color": 1}]))
            >>> example = GBuffer.cat([sphere_gbuffer(height=8, width=8)] * 2)
            >>> program = torch.export.export(shade, (example,), dynamic_shapes=(example.dynamic_shapes(),))
            >>> program.module()(GBuffer.cat([sphere_gbuffer(height=5, width=7)] * 3)).shape
            torch.Size([3, 3, 5, 7])
        """
        dims = {"batch": torch.export.Dim("batch") if batch else None,
                "height": torch.export.Dim("height") if size else None,
                "width": torch.export.Dim("width") if size else None}
        sizes = {"batch": self.batch_size, "height": self.height, "width": self.width}
        small = [axis for axis, dim in dims.items() if dim is not None and sizes[axis] < 2]
        if small:
            raise InputError(f"GBuffer.dynamic_shapes: the example must be at least 2 along each dynamic axis "
                             f"(torch.export specialises 1), but its {' and '.join(small)} is 1; "
                             "GBuffer.cat two frames, or pass batch=False / size=False")
        spec = []
        for name, value in self.fields().items():
            axes = {0: dims["batch"]} if name == "eye" else {0: dims["batch"], 2: dims["height"], 3: dims["width"]}
            spec.append({axis: dim for axis, dim in axes.items() if dim is not None} or None)
        return spec

    def detach(self) -> GBuffer:
        return self.replace(**{name: value.detach() for name, value in self.fields().items()})

    @staticmethod
    def cat(frames: list[GBuffer]) -> GBuffer:
        """Concatenate along the batch dimension; all frames must hold the same fields and size."""
        names = [sorted(f.fields()) for f in frames]
        if any(n != names[0] for n in names):
            raise InputError(f"cannot batch G-buffers with different fields: {names}")
        return GBuffer(**{name: torch.cat([getattr(f, name) for f in frames]) for name in names[0]})

    def save(self, path: str | os.PathLike) -> None:
        """Write one frame (``B == 1``) to ``path`` as an ``.npz`` of ``H x W x C`` arrays, atomically."""
        if self.batch_size != 1:
            raise InputError(f"a G-buffer file holds one frame; this G-buffer has B = {self.batch_size}")
        arrays = {}
        for name, value in self.fields().items():
            value = value.detach().cpu()[0]
            if name == "eye":
                arrays[name] = value.to(torch.float32).numpy()
            elif name == "face_id":
                arrays[name] = value.permute(1, 2, 0).to(torch.int64).numpy()
            else:
                arrays[name] = value.permute(1, 2, 0).to(torch.float32).numpy()
        with atomic_output(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)


# So torch.export and torch.compile can take a GBuffer as an input (fields may be None), and
# torch.load(weights_only=True) can read one back (an exported program's example inputs, say).
torch.export.register_dataclass(GBuffer, serialized_type_name="torchphong.GBuffer")
torch.serialization.add_safe_globals([GBuffer])


@dataclass(frozen=True)
class _NpyMember:
    """One ``.npy`` array of an ``.npz``, as its headers describe it."""

    info: zipfile.ZipInfo
    shape: tuple[int, ...]
    fortran_order: bool
    dtype: np.dtype
    #: Where its values start in the member's bytes (after the ``.npy`` header).
    data_offset: int


def _array_headers(path: Path) -> dict[str, _NpyMember]:
    """The arrays of an ``.npz``, by name, read from their headers only."""
    headers = {}
    with zipfile.ZipFile(path) as archive:
        for info in archive.infolist():
            if not info.filename.endswith(".npy"):
                continue
            with archive.open(info) as f:
                version = np.lib.format.read_magic(f)
                read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                shape, fortran_order, dtype = read(f)
                headers[info.filename[: -len(".npy")]] = _NpyMember(info, tuple(shape), fortran_order, dtype, f.tell())
    return headers


def _read_arrays(path: Path, members: dict[str, _NpyMember]) -> dict[str, np.ndarray]:
    """The arrays ``members`` (checked by `inspect_gbuffer`) of the ``.npz`` at ``path``,
    by name, in native byte order, each a view of memory of its own."""
    with zipfile.ZipFile(path) as archive, open(path, "rb", buffering=0) as raw:
        return {name: _npy_array(_member_bytes(archive, raw, member.info), member) for name, member in members.items()}


#: A zip member's local header up to the lengths of the name and extra field that follow it.
LOCAL_HEADER = struct.Struct("<4s22xHH")


def _member_bytes(archive: zipfile.ZipFile, raw: BinaryIO, info: zipfile.ZipInfo) -> bytearray:
    """The bytes of an archive's member, its checksum checked. A stored (uncompressed) one,
    ``np.savez``'s kind, is read from the open file ``raw`` straight into the memory it is
    returned in (``np.load`` reads a member in steps of 256 kB and copies each); others
    through ``zipfile``."""
    if info.compress_type != zipfile.ZIP_STORED or info.flag_bits & 1:  # compressed, or encrypted
        return bytearray(archive.read(info))
    raw.seek(info.header_offset)
    signature, name_length, extra_length = LOCAL_HEADER.unpack(raw.read(LOCAL_HEADER.size))
    if signature != b"PK\x03\x04":
        raise zipfile.BadZipFile(f"bad local header of {info.filename}")
    raw.seek(info.header_offset + LOCAL_HEADER.size + name_length + extra_length)
    data = bytearray(info.file_size)
    view, done = memoryview(data), 0
    while done < len(data):
        got = raw.readinto(view[done:])
        if not got:
            raise EOFError(f"{info.filename} ends early")
        done += got
    if zlib_ng.crc32(data) != info.CRC:  # Python's zlib.crc32: 8x slower
        raise zipfile.BadZipFile(f"bad CRC-32 for {info.filename}")
    return data


def _npy_array(data: bytearray, member: _NpyMember) -> np.ndarray:
    """The array that ``member``'s bytes ``data`` hold: a view of them (a copy where its
    values would not be aligned), in native byte order."""
    array = np.frombuffer(data, dtype=member.dtype, count=math.prod(member.shape), offset=member.data_offset)
    if member.data_offset % member.dtype.alignment:
        array = array.copy()
    array = array.reshape(member.shape, order="F" if member.fortran_order else "C")
    return array.astype(member.dtype.newbyteorder("="), copy=False)  # torch needs native order


def _existing(path: str | os.PathLike) -> Path:
    """``path``, or an [`InputError`][torchphong._checks.InputError] when no file is there."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: G-buffer file does not exist")
    return path


def inspect_gbuffer(path: str | os.PathLike, mapping: ChannelMapping | None = None) -> tuple[int, int]:
    """Check a G-buffer file's arrays without loading them; return its ``(height, width)``.

    An ``.exr`` is checked against its channel ``mapping`` (see `torchphong.exr_gbuffer`).

    Raises:
        InputError: naming the file and the missing or malformed array.
    """
    path = _existing(path)
    if path.suffix.lower() == ".exr":
        return inspect_exr(path, mapping)
    return _inspect_npz(path)[0]


def _inspect_npz(path: Path) -> tuple[tuple[int, int], dict[str, _NpyMember]]:
    """`inspect_gbuffer` of an ``.npz``: its ``(height, width)``, and its arrays' headers."""
    try:
        headers = _array_headers(path)
    except (OSError, zipfile.BadZipFile, ValueError, EOFError, zlib.error) as error:
        raise DamagedFile(f"{path}: not a readable G-buffer .npz ({error})") from None
    for name in REQUIRED:
        if name not in headers:
            raise InputError(f"{path}: G-buffer has no {name!r} array")
    eye = headers["eye"]
    if eye.shape != (3,) or eye.dtype.kind not in "fiu":
        raise InputError(f"{path}: 'eye' must be 3 numbers, got shape {eye.shape} of {eye.dtype}")
    size = None
    for name, channels in CHANNELS.items():
        if name not in headers:
            continue
        shape, dtype = headers[name].shape, headers[name].dtype
        if len(shape) != 3 or shape[2] != channels:
            raise InputError(f"{path}: {name!r} must be H x W x {channels}, got {shape}")
        if size is not None and shape[:2] != size:
            raise InputError(f"{path}: {name!r} is {shape[0]} x {shape[1]}, other arrays are {size[0]} x {size[1]}")
        size = shape[:2]
        if dtype.kind not in "fiub":
            raise InputError(f"{path}: {name!r} has non-numeric dtype {dtype}")
        check_limit("pixels", shape[0] * shape[1], f"{path}: {name!r} pixels")
    return size, headers


def check_frame_values(gbuffer: GBuffer, path: str | os.PathLike) -> GBuffer:
    """``gbuffer``, one frame read from ``path``, if its values can be shaded: finite positions
    and normals where a surface was hit, a finite eye, finite material maps that are not
    negative (shininess and emission included) there. Fields that are None are not checked.

    Each field costs one pass: its smallest and largest values over every pixel, which
    prove the usual frame sound (background included). Only a field that fails that is
    looked at again on the covered pixels alone, where its values matter.

    Raises:
        DamagedFile: naming the file and the first field that is wrong.
    """
    if not bool(torch.isfinite(gbuffer.eye).all()):
        raise DamagedFile(f"{path}: 'eye' is not finite")
    hit = None
    for name in ("position", "normal", *MATERIAL_FIELDS):
        value = getattr(gbuffer, name)
        if value is None or value.numel() == 0:
            continue
        material = name in MATERIAL_FIELDS
        low, high = (float(x) for x in torch.aminmax(in_memory_order(value)))  # NaN if any value is NaN
        if (low >= 0.0 if material else low > -math.inf) and high < math.inf:
            continue
        hit = gbuffer.mask > 0.5 if hit is None else hit
        low, high = (float(x) for x in torch.aminmax(in_memory_order(torch.where(hit, value, 0.0))))
        if not (math.isfinite(low) and math.isfinite(high)):
            raise DamagedFile(f"{path}: non-finite {name!r} values on covered pixels")
        if material and low < 0.0:
            raise DamagedFile(f"{path}: negative {name!r} values on covered pixels")
    return gbuffer


def load_gbuffer(path: str | os.PathLike, mapping: ChannelMapping | None = None, *,
                 fields: Collection[str] | None = None) -> GBuffer:
    """Read a G-buffer ``.npz`` ([docs/gbuffer-file.md](gbuffer-file.md)) as ``(1, C, H, W)`` tensors: views of
    the file's ``H x W x C`` arrays, so channels last in memory (no copy but the read).

    Unknown arrays are ignored. Missing material maps take the scene defaults
    (``ka = 0``, ``kd = 1``, ``ks = 0``, ``shininess = 1``), and a frame without ``ke``
    emits no light; ``position``, ``normal``, ``mask`` and ``eye`` are required. A multi-channel ``.exr`` as other renderers write
    it is read through its channel ``mapping`` (see `torchphong.exr_gbuffer`).

    Args:
        path: a ``.npz`` G-buffer file, or a multi-channel ``.exr``.
        mapping: for an ``.exr``, which channels hold which field (`torchphong.exr_gbuffer`);
            None finds them by their usual names. Not used for ``.npz``.
        fields: the fields to read (``mask`` and ``eye`` always are), for example a shading
            stage's [`requires`][torchphong.shading.PhongShading.requires]; the others are None.
            None reads every field.

    Raises:
        InputError: naming the file and the missing or malformed array.

    Examples:
        >>> import tempfile, torchphong as tp
        >>> path = tempfile.mkdtemp() + "/frame.npz"
        >>> tp.sphere_gbuffer(height=8, width=8).save(path)
        >>> gbuffer = tp.load_gbuffer(path, fields=["normal", "kd"])
        >>> gbuffer.normal.shape, gbuffer.position is None
        (torch.Size([1, 3, 8, 8]), True)
    """
    settle_malloc_thresholds()  # a frame's arrays are megabytes, taken and freed frame after frame
    wanted = set(CHANNELS) if fields is None else {*fields, "mask"}
    if Path(path).suffix.lower() == ".exr":
        return load_exr_gbuffer(path, mapping, fields=wanted)
    (height, width), headers = _inspect_npz(_existing(path))
    try:
        arrays = _read_arrays(path, {name: member for name, member in headers.items()
                                     if name == "eye" or (name in CHANNELS and name in wanted)})
    except (OSError, zipfile.BadZipFile, ValueError, EOFError, zlib.error) as error:  # data past the headers
        raise DamagedFile(f"{path}: G-buffer data cannot be read ({type(error).__name__}: {error})") from None
    arrays_read = {}
    for name, array in arrays.items():
        if name == "eye":
            arrays_read[name] = torch.from_numpy(array.astype(np.float32)).unsqueeze(0)
        else:  # a view of the file's H x W x C layout, as (1, C, H, W): channels last in memory
            dtype = torch.int64 if name == "face_id" else torch.float32
            arrays_read[name] = torch.from_numpy(array).to(dtype).permute(2, 0, 1).unsqueeze(0)
    for name, value in MATERIAL_DEFAULTS.items():
        if name not in arrays_read and name in wanted:
            arrays_read[name] = torch.full((1, CHANNELS[name], height, width), value)
    return check_frame_values(GBuffer(**arrays_read), path)
