"""DataLoader-ready G-buffers: a Dataset over frames on disk, and batching.

``torch.utils.data.default_collate`` batches [`GBuffer`][] and
[`Lights`][torchphong.lights.Lights] items (this module registers them with it), so a
``DataLoader`` over [`GBufferDataset`][], or over a user's own dataset of G-buffers and
lights, needs no ``collate_fn``: a batch of ``N`` items is one ``GBuffer`` of ``B = N``
frames and one ``Lights`` whose element ``b`` lights frame ``b``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import Dataset, default_collate
from torch.utils.data._utils.collate import default_collate_fn_map

from ._checks import InputError
from .gbuffer import GBuffer, load_gbuffer
from .lights import Lights
from .random_lights import RandomLights
from .relight_job import expand_inputs


def _collate_gbuffers(batch: Sequence[GBuffer], *, collate_fn_map: dict | None = None) -> GBuffer:
    return GBuffer.cat(list(batch))


def _collate_lights(batch: Sequence[Lights], *, collate_fn_map: dict | None = None) -> Lights:
    return Lights.cat(list(batch))


default_collate_fn_map[GBuffer] = _collate_gbuffers
default_collate_fn_map[Lights] = _collate_lights


def collate(batch: Sequence[Any]) -> Any:
    """``torch.utils.data.default_collate``, which batches G-buffers
    ([`GBuffer.cat`][torchphong.gbuffer.GBuffer.cat]) and
    lights ([`Lights.cat`][torchphong.lights.Lights.cat]) like tensors, inside tuples, lists and dicts too.

    Args:
        batch: the samples of one batch, as a dataset returns them.

    Examples:
        >>> from torchphong import load_lights, sphere_gbuffer
        >>> frame = sphere_gbuffer(height=4, width=4)
        >>> lights = load_lights([{"type": "point", "position": [0, 2, 3], "color": 1}])
        >>> gbuffer, batched = collate([(frame, lights), (frame, lights)])
        >>> gbuffer.batch_size, batched.point.position.shape
        (2, torch.Size([2, 1, 3]))
    """
    return default_collate(batch)


class GBufferDataset(Dataset):
    """The G-buffer frames of files or folders (``.npz``, ``.exr``), one item per frame, or per
    frame and light variant.

    Args:
        sources: files, or folders whose ``.npz`` and ``.exr`` files are taken in name order.
        lights: None (items are G-buffers); one [`Lights`][torchphong.lights.Lights] for every
            frame; or [`RandomLights`][torchphong.random_lights.RandomLights], whose ``count``
            variants per frame make ``count`` items of it. Variant ``k`` of frame
            ``name.npz`` is the one ``torchphong relight --random-lights`` draws for it
            with the same seed.
        mapping: the channel mapping of EXR files (see `torchphong.exr_gbuffer`).
        dtype: cast the G-buffers' floating fields to it (None keeps float32, as stored).

    Items are ``GBuffer`` (fields ``(1, C, H, W)``) or ``(GBuffer, Lights)``; batch them
    with the default ``collate_fn`` (frames of one size).

    Raises:
        InputError: no frames found, or a source that does not exist.

    Examples:
        >>> import tempfile, torchphong as tp
        >>> folder = tempfile.mkdtemp()
        >>> for name in ("a", "b"):
        ...     tp.sphere_gbuffer(height=8, width=8).save(f"{folder}/{name}.npz")
        >>> frames = GBufferDataset(folder)
        >>> len(frames), frames[0].normal.shape
        (2, torch.Size([1, 3, 8, 8]))
    """

    def __init__(self, sources: str | os.PathLike | Sequence[str | os.PathLike], *,
                 lights: Lights | RandomLights | None = None, mapping: Any = None,
                 dtype: torch.dtype | None = None) -> None:
        sources = [sources] if isinstance(sources, (str, os.PathLike)) else list(sources)
        missing = [str(s) for s in sources if not Path(s).exists()]
        if missing:
            raise InputError(f"GBufferDataset: no such file or folder: {', '.join(missing)}")
        self.frames = expand_inputs(sources)
        if not self.frames:
            raise InputError(f"GBufferDataset: no .npz or .exr frames in {', '.join(map(str, sources))}")
        if lights is not None and not isinstance(lights, (Lights, RandomLights)):
            raise InputError(f"GBufferDataset: lights must be Lights or RandomLights, got {type(lights).__name__}")
        self.lights, self.mapping, self.dtype = lights, mapping, dtype
        self.variants = lights.count if isinstance(lights, RandomLights) else 1

    def __len__(self) -> int:
        return len(self.frames) * self.variants

    def __getitem__(self, index: int) -> GBuffer | tuple[GBuffer, Lights]:
        if not -len(self) <= index < len(self):
            raise IndexError(f"GBufferDataset index {index} out of range for {len(self)} items")
        frame, variant = divmod(index % len(self), self.variants)
        path = self.frames[frame]
        gbuffer = load_gbuffer(path, self.mapping)
        if self.dtype is not None:
            gbuffer = gbuffer.to(dtype=self.dtype)
        if self.lights is None:
            return gbuffer
        if isinstance(self.lights, RandomLights):
            return gbuffer, self.lights.lights(path.stem, variant)
        return gbuffer, self.lights
