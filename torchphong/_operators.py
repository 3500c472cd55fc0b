"""The steps whose sizes depend on the data, as ``torch.library`` operators for tracers.

``torch.compile`` and ``torch.export`` cannot follow a step whose outputs' sizes depend on
the values (a ``nonzero``, the covered pixels): the graph breaks there. Registered as an
operator whose fake implementation gives its outputs' shapes from its inputs' alone, the
step is one call in the graph. Traced code calls the operator; eager code calls the
function itself, as an operator's first call imports ``torch._dynamo`` (1-2 s).

An operator also gives traced code a gradient of its own without an ``autograd.Function``
(torch's AOTAutograd cache keeps no graph that holds one, so each process would trace
the whole step again): its value is zeros (one element in memory, expanded), added to a
result computed in the graph from detached inputs, and its registered backward gives
those inputs their gradient.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor


def operator(name: str, function: Callable, fake: Callable, *, backward: Callable | None = None,
             setup_context: Callable | None = None, reads_on_host: bool = True) -> torch._ops.OpOverload:
    """``function`` registered as the operator ``torchphong::name``, with ``fake`` its shapes
    and ``backward`` (after ``setup_context``) its gradient: ``torch.ops.torchphong.name.default``.

    Tagged ``cudagraph_unsafe`` where it ``reads_on_host`` the device's data (sizes that
    depend on the values), which a CUDA graph cannot capture, so
    ``torch.compile(mode="reduce-overhead")`` keeps it out of its CUDA graphs."""
    tags = (torch.Tag.cudagraph_unsafe,) if reads_on_host else ()
    custom = torch.library.custom_op(f"torchphong::{name}", function, mutates_args=(), tags=tags)
    custom.register_fake(fake)
    if backward is not None:
        custom.register_autograd(backward, setup_context=setup_context)
    return getattr(torch.ops.torchphong, name).default


def expanded_zeros(like: Tensor, shape: Sequence[int]) -> Tensor:
    """Zeros of ``shape`` in ``like``'s dtype and device, one element in memory: the value of
    an operator that carries a gradient (module docstring)."""
    return like.new_zeros(()).expand(*shape)
