"""Welding: rows of points that are equal, found as one (split copies of a vertex, say)."""

from __future__ import annotations

import torch
from torch import Tensor

#: An odd 64-bit multiplier (the golden ratio's, as a signed int64) for `row_keys`.
_MIX = -7046029254386353131


def row_keys(points: Tensor) -> Tensor:
    """``(N,)`` int64 hashes of the rows of ``points`` ``(N, C)``, equal for equal rows: each
    column's bits mixed in by a multiply and a shift (wrapping around), so that rows which
    differ only in their signs (points mirrored through the view axis) differ in hash, as a
    linear combination of the columns would not (a sign flips the top bit, which a product
    by an even number cancels)."""
    bits = points.contiguous().view(torch.int32).to(torch.int64) if points.dtype == torch.float32 else \
        points.double().contiguous().view(torch.int64)
    key = torch.zeros(len(points), dtype=torch.int64, device=points.device)
    for column in bits.unbind(1):
        key = (key ^ column) * _MIX
        key = key ^ (key >> 29)
    return key


def weld(points: Tensor) -> Tensor:
    """``(N,)`` for each row of ``points`` ``(N, C)``, the index of the first row equal to it:
    rows hashed to one integer (`row_keys`; ``torch.unique`` of rows is slow), the hash
    checked, and rows compared in full where two distinct rows share one."""
    first = _first_of_each(torch.unique(row_keys(points), return_inverse=True)[1])
    if bool((points == points[first]).all()):
        return first
    return _first_of_each(torch.unique(points, dim=0, return_inverse=True)[1])  # a hash collision


def _first_of_each(ids: Tensor) -> Tensor:
    """``(N,)`` for each of ``ids`` ``(N,)``, the first position holding the same id."""
    positions = torch.arange(len(ids), device=ids.device)
    size = int(ids.max()) + 1 if len(ids) else 0
    first = torch.full((size,), len(ids), dtype=torch.int64, device=ids.device)
    return first.scatter_reduce(0, ids, positions, "amin")[ids]


def weld_within(points: Tensor, groups: Tensor | None = None) -> Tensor:
    """`weld` of ``points`` ``(N, C)``, rows of different ``groups`` ``(N,)`` (images,
    say) never joined."""
    if groups is None or not len(points):
        return weld(points)
    return weld(torch.cat([points, groups[:, None].to(points.dtype)], dim=1))
