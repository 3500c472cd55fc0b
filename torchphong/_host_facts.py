"""What the host has read of a tensor, kept with the tensor until it changes.

Reading a tensor's values on the host (``tolist()``, ``item()``, the size of a ``nonzero``)
makes a GPU wait for the host (`torchphong.host_syncs`). A fact read once is kept with the
tensor's memory (its storage, and where in it the tensor lies) and its version counter, so
the next frame that passes the same tensor, or another view of that memory as it is (as a
compiled graph passes one buffer to several operators), asks the device nothing; an in-place
change bumps the version, and the fact is read anew. An inference tensor has no version
counter: its facts are not kept. A change made through ``tensor.data`` goes by another
version counter and is not seen: change a tensor in place (``tensor.copy_(...)``, under
``torch.no_grad()`` where it requires gradients), or make a new one.

Examples:
    >>> import torch
    >>> x = torch.tensor([2.0, 2.0])
    >>> remembered(x, "same", lambda t: bool((t == t[0]).all()))
    True
    >>> x[1] = 3.0  # in place: the version changes
    >>> remembered(x, "same", lambda t: bool((t == t[0]).all()))
    False
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import torch
from torch import Tensor

from ._tracing import tracing

T = TypeVar("T")
#: The device types whose values the host reads for free (it computes them itself): the CPU.
#: There the renderer reads sizes as it goes where that is faster (large triangles drawn
#: tile by tile, the antialiasing pass's pixel pairs listed in two steps, its outline walk
#: checked as it goes); on the others (GPUs) it reads a few per frame, the same few for
#: every mesh and size.
FREE_READ_DEVICES = frozenset({"cpu"})
_ATTRIBUTE = "_torchphong_facts"


def _place(tensor: Tensor) -> tuple:
    """Where ``tensor`` lies in its storage, and as what: two tensors of one storage with
    equal places hold the same elements."""
    return tensor.storage_offset(), tuple(tensor.shape), tuple(tensor.stride()), tensor.dtype


def _facts(tensor: Tensor) -> dict:
    """The facts kept with ``tensor``'s storage (Python keeps the storage's object, and so its
    attributes, for as long as the storage lives)."""
    storage = tensor.untyped_storage()
    facts = getattr(storage, _ATTRIBUTE, None)
    if facts is None:
        facts = {}
        setattr(storage, _ATTRIBUTE, facts)
    return facts


def _keeps(tensor: Tensor) -> bool:
    """Whether facts about ``tensor`` are kept: not while tracing, nor for an inference tensor
    (no version counter) or one without a storage of its own (sparse, say)."""
    return not tracing() and not tensor.is_inference() and tensor.layout == torch.strided


def known(tensor: Tensor, fact: str) -> tuple[bool, Any]:
    """``(True, value)`` when ``fact`` about ``tensor`` (its memory, as it lies there) was kept
    at its current version, else ``(False, None)``."""
    if not _keeps(tensor):
        return False, None
    version, value = _facts(tensor).get((fact, _place(tensor)), (None, None))
    return (True, value) if version == tensor._version else (False, None)


def remember(tensor: Tensor, fact: str, value: Any) -> None:
    """Keep ``value`` as ``fact`` about ``tensor`` at its current version (not on inference
    tensors, nor while tracing)."""
    if _keeps(tensor):
        _facts(tensor)[fact, _place(tensor)] = (tensor._version, value)


def remembered(tensor: Tensor, fact: str, read: Callable[[Tensor], T]) -> T:
    """``fact`` about ``tensor``: as kept, or ``read(tensor)`` (then kept)."""
    found, value = known(tensor, fact)
    if not found:
        value = read(tensor)
        remember(tensor, fact, value)
    return value


def carry(source: Tensor, target: Tensor, fact: str) -> None:
    """Keep on ``target`` what is known of ``fact`` about ``source`` (for a fact that the
    operation from one to the other preserves)."""
    found, value = known(source, fact)
    if found:
        remember(target, fact, value)


def keep_for(sources: tuple[Tensor, ...], fact: str, value: T, outputs: tuple[Tensor, ...] = ()) -> T:
    """Keep ``value``, worked out from the tensors ``sources``, for `kept_for` to give back
    while each of them, and each tensor among ``outputs`` (what ``value`` hands out, which a
    caller might change in place), is unchanged; returns ``value``."""
    first, *others = sources
    remember(first, fact, (tuple(others), tuple(outputs), value))
    for tensor in (*others, *outputs):
        remember(tensor, _seen(fact), None)  # only its version matters
    return value


def kept_for(sources: tuple[Tensor, ...], fact: str) -> tuple[bool, Any]:
    """``(True, value)`` where `keep_for` kept ``value`` for these same tensors ``sources``
    and nothing it names has changed since, else ``(False, None)``."""
    first, *others = sources
    found, kept = known(first, fact)
    if not found:
        return False, None
    kept_others, outputs, value = kept
    same = len(kept_others) == len(others) and all(_same_memory(a, b) for a, b in zip(kept_others, others))
    unchanged = same and all(known(tensor, _seen(fact))[0] for tensor in (*others, *outputs))
    return (True, value) if unchanged else (False, None)


def _seen(fact: str) -> str:
    """The fact that a tensor named by `keep_for`'s ``fact`` was seen at its version (kept
    apart from ``fact`` itself, which the same tensor may hold as a first source too)."""
    return fact + " (seen)"


def _same_memory(a: Tensor, b: Tensor) -> bool:
    """Whether ``a`` and ``b`` are one tensor, or views of one storage that lie in it alike."""
    return a is b or (a.untyped_storage() is b.untyped_storage() and _place(a) == _place(b))
