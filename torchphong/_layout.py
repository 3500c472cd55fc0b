"""Tensors as laid out in memory.

A field read from a G-buffer file is a view of the file's ``H x W x C`` arrays, ``(B, C,
H, W)`` with channels last in memory. Elementwise work follows any layout at full speed,
but a reduction over all elements of a permuted view steps through memory out of order
(about 4x slower for three channels). And compiled code is specialised to its inputs'
strides (see `torchphong.compiled.dense`).
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor


def in_memory_order(values: Tensor) -> Tensor:
    """``values`` with its dimensions permuted into the order they are laid out in memory
    (largest stride first): the same elements, contiguous wherever ``values`` is a dense
    layout, for reductions over all of them.

    Examples:
        >>> import torch
        >>> field = torch.zeros(1, 4, 5, 3).permute(0, 3, 1, 2)  # (1, 3, 4, 5), channels last
        >>> field.is_contiguous(), in_memory_order(field).is_contiguous()
        (False, True)
    """
    order = sorted(range(values.dim()), key=lambda dim: -values.stride(dim))
    return values.permute(order)


def contiguous_strides(shape: Sequence[int]) -> tuple[int, ...]:
    """The strides of a new contiguous tensor of ``shape`` (what ``torch.empty(shape)`` has,
    including along axes of size 1).

    Examples:
        >>> contiguous_strides((2, 3, 1, 4))
        (12, 4, 4, 1)
    """
    strides, step = [], 1
    for size in reversed(shape):
        strides.append(step)
        step *= size
    return tuple(reversed(strides))
