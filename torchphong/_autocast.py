"""Geometry that ``torch.autocast`` must not narrow: projections and edge positions are worked
in the dtype they are given (float32 or better), so that coverage and antialiased edges
under autocast are float32's."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TypeVar

import torch
from torch import Tensor

Result = TypeVar("Result")


def without_autocast(function: Callable[..., Result]) -> Callable[..., Result]:
    """``function`` run with autocast off on the device of its first tensor argument."""

    @functools.wraps(function)
    def run(*args, **kwargs) -> Result:
        device = next((arg.device.type for arg in args if isinstance(arg, Tensor)), "cpu")
        if not torch.is_autocast_enabled(device):
            return function(*args, **kwargs)
        with torch.autocast(device, enabled=False):
            return function(*args, **kwargs)

    return run
