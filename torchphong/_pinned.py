"""Pinned (page-locked) host memory, for fast and asynchronous copies to a GPU."""

from __future__ import annotations

import functools

import torch
from torch import Tensor


@functools.cache
def pinning_available() -> bool:
    """Whether this machine can pin memory: it needs an accelerator (CUDA, say)."""
    accelerator = getattr(torch, "accelerator", None)
    return bool(accelerator.is_available()) if accelerator is not None else torch.cuda.is_available()


def pinned(tensor: Tensor) -> Tensor:
    """``tensor`` in pinned memory where it is on the CPU and pinning is available, else itself."""
    if tensor.device.type != "cpu" or not pinning_available() or tensor.is_pinned():
        return tensor
    return tensor.pin_memory()
