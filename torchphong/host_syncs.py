"""Counting the operations that would make a GPU wait for the host (a *host sync*).

On a GPU, an operation whose output size or value the host must know before it can go on
(``nonzero``, ``unique``, ``Tensor.item()``, ``bool(tensor)``, boolean indexing, ...)
stops the host until the device has caught up, and breaks a ``torch.compile`` graph.
[`HostSyncs`][] counts them as they are dispatched, on any device, so the count of a
CPU run is what a GPU run would wait for.

Examples:
    >>> import torch
    >>> x = torch.arange(6.0)
    >>> with HostSyncs() as syncs:
    ...     _ = x[x > 2]                  # boolean indexing: the output size depends on the data
    ...     _ = bool((x > 4).any())       # a value the host reads
    ...     _ = torch.unique(x)
    ...     _ = x.tolist()
    >>> syncs.total, sorted(syncs.by_op)
    (4, ['_local_scalar_dense', '_unique2', 'index', 'tolist'])
"""

from __future__ import annotations

from collections import Counter

import torch
from torch.overrides import TorchFunctionMode
from torch.utils._python_dispatch import TorchDispatchMode

#: Operations whose output size or value depends on the data (the host must wait for it).
SYNCING_OPS = frozenset({
    "_local_scalar_dense",  # item(), bool(), int(), float() of a tensor
    "nonzero", "argwhere", "masked_select", "equal", "bincount",
    "_unique", "_unique2", "unique_dim", "unique_consecutive", "unique_dim_consecutive",
})


def _boolean_indices(args: tuple) -> bool:
    """Whether an ``index`` / ``index_put`` call indexes by a boolean mask (a hidden ``nonzero``)."""
    indices = args[1] if len(args) > 1 else ()
    return any(isinstance(i, torch.Tensor) and i.dtype in (torch.bool, torch.uint8) for i in indices or ())


class _ListsRead(TorchFunctionMode):
    """Counts ``Tensor.tolist()`` into ``by_op``: it reads the values on the host without
    dispatching an operation."""

    def __init__(self, by_op: Counter[str]) -> None:
        super().__init__()
        self.by_op = by_op

    def __torch_function__(self, func, types, args=(), kwargs=None):
        if func is torch.Tensor.tolist:
            self.by_op["tolist"] += 1
        return func(*args, **(kwargs or {}))


class HostSyncs(TorchDispatchMode):
    """Within, counts every dispatched operation that would synchronise a GPU with the host
    (`SYNCING_OPS`, boolean indexing, and ``repeat_interleave`` of a tensor of repeats
    without ``output_size``), and every ``Tensor.tolist()``.

    Attributes:
        by_op: ``{operation name: count}``.
    """

    def __init__(self) -> None:
        super().__init__()
        self.by_op: Counter[str] = Counter()

    def __enter__(self) -> HostSyncs:
        self._lists = _ListsRead(self.by_op)
        self._lists.__enter__()
        return super().__enter__()

    def __exit__(self, *exc) -> None:
        super().__exit__(*exc)
        self._lists.__exit__(*exc)

    @property
    def total(self) -> int:
        """How many operations would have synchronised."""
        return sum(self.by_op.values())

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        name = func.overloadpacket.__name__
        if name in SYNCING_OPS or (name in ("index", "index_put", "index_put_") and _boolean_indices(args)) or (
                name == "repeat_interleave" and isinstance(args[0] if args else None, torch.Tensor)
                and kwargs.get("output_size") is None and func._overloadname in ("Tensor", "self_Tensor")):
            self.by_op[name] += 1
        return func(*args, **kwargs)
