"""Tensors as laid out in memory.

A field read from a G-buffer file is a view of the file's ``H x W x C`` arrays, ``(B, C,
H, W)`` with channels last in memory. Elementwise work follows any layout at full speed,
but a reduction over all elements of a permuted view steps through memory out of order
(about 4x slower for three channels).
"""

from __future__ import annotations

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
