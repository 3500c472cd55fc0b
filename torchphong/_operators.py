"""The steps whose sizes depend on the data, as ``torch.library`` operators for tracers.

``torch.compile`` and ``torch.export`` cannot follow a step whose outputs' sizes depend on
the values (a ``nonzero``, the covered pixels): the graph breaks there. Registered as an
operator whose fake implementation gives its outputs' shapes from its inputs' alone, the
step is one call in the graph. Traced code calls the operator; eager code calls the
function itself, as an operator's first call imports ``torch._dynamo`` (1-2 s).
"""

from __future__ import annotations

from collections.abc import Callable

import torch


def operator(name: str, function: Callable, fake: Callable, *, backward: Callable | None = None,
             setup_context: Callable | None = None) -> torch._ops.OpOverload:
    """``function`` registered as the operator ``torchphong::name``, with ``fake`` its shapes
    and ``backward`` (after ``setup_context``) its gradient: ``torch.ops.torchphong.name.default``.

    Tagged ``cudagraph_unsafe``: it reads the device's data on the host (sizes that depend on
    the values), which a CUDA graph cannot capture, so ``torch.compile(mode="reduce-overhead")``
    keeps it out of its CUDA graphs."""
    custom = torch.library.custom_op(f"torchphong::{name}", function, mutates_args=(),
                                     tags=(torch.Tag.cudagraph_unsafe,))
    custom.register_fake(fake)
    if backward is not None:
        custom.register_autograd(backward, setup_context=setup_context)
    return getattr(torch.ops.torchphong, name).default
