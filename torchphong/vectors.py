"""3-vectors at many points, kept as three planes: the x, y and z of a ``(B, 3, *S)`` field.

The lighting maths is a few dozen products and sums per point and light. Written over
``(B, 3, *S)`` tensors, each vector operation is one pass over three channels and each dot
product a reduction across them, which onnxruntime runs as a slow strided ``ReduceSum``
(~0.4 ms at 512 x 512, eight times a single-plane ``Mul``). Kept apart, the components
make every operation a pass over one ``(B, 1, *S)`` plane and a dot product three
products and two sums: with the colour mixing of `mix_colours`
the exported stage went from 4.4x to ~2.5x the C loop in onnxruntime, and eager PyTorch
measured the same either way. Scalars per point are
``(B, 1, *S)`` tensors, which broadcast against every component.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from ._tracing import tracing


def broadcast_shapes(*shapes: Sequence[int]) -> torch.Size:
    """``torch.broadcast_shapes``, without its first eager call's import of sympy (~1 s of
    a one-frame render): numpy's rule eagerly, torch's while tracing (symbolic sizes)."""
    if tracing():
        return torch.broadcast_shapes(*shapes)
    return torch.Size(np.broadcast_shapes(*(tuple(shape) for shape in shapes)))


class Vectors:
    """The components ``x, y, z`` of vectors at points, each ``(B, 1, *S)`` (or broadcastable).

    Supports ``+``, ``-`` and negation between vectors,
    [`scaled`][torchphong.vectors.Vectors.scaled] by a scalar per
    point and [`dot`][torchphong.vectors.Vectors.dot].

    Attributes:
        x: ``(B, 1, *S)`` the first component.
        y: ``(B, 1, *S)`` the second component.
        z: ``(B, 1, *S)`` the third component.

    Examples:
        >>> v = Vectors.of(torch.tensor([[3.0, 0.0, 4.0]]).T[None])  # one vector, shape (1, 3, 1)
        >>> v.dot(v).tolist(), (v.scaled(2.0) - v).tensor().flatten().tolist()
        ([[[25.0]]], [3.0, 0.0, 4.0])
    """

    __slots__ = ("x", "y", "z")

    def __init__(self, x: Tensor, y: Tensor, z: Tensor) -> None:
        self.x, self.y, self.z = x, y, z

    @staticmethod
    def of(field: Tensor) -> Vectors:
        """The components of ``field`` ``(B, 3, *S)`` (views along dim 1, no copy)."""
        return Vectors(*field.split(1, dim=1))

    def tensor(self) -> Tensor:
        """The vectors as one ``(B, 3, *S)`` tensor."""
        return torch.cat(torch.broadcast_tensors(self.x, self.y, self.z), dim=1)

    @property
    def dtype(self) -> torch.dtype:
        return self.x.dtype

    @property
    def device(self) -> torch.device:
        return self.x.device

    @property
    def ndim(self) -> int:
        """The rank of the ``(B, 3, *S)`` field (what `per_point` reads)."""
        return self.x.ndim

    @property
    def shape(self) -> torch.Size:
        """``(B, 3, *S)``, broadcast over the components."""
        shape = broadcast_shapes(self.x.shape, self.y.shape, self.z.shape)
        return torch.Size((shape[0], 3, *shape[2:]))

    def __add__(self, other: Vectors) -> Vectors:
        return Vectors(self.x + other.x, self.y + other.y, self.z + other.z)

    def __sub__(self, other: Vectors) -> Vectors:
        return Vectors(self.x - other.x, self.y - other.y, self.z - other.z)

    def __neg__(self) -> Vectors:
        return Vectors(-self.x, -self.y, -self.z)

    def scaled(self, factor: Tensor | float) -> Vectors:
        """Each vector times ``factor``, a scalar per point ``(B, 1, *S)`` or a number.

        A method, not ``*``: torch.compile turns ``vectors * tensor`` into a tensor
        operation and fails, where it traces a method call.
        """
        return Vectors(self.x * factor, self.y * factor, self.z * factor)

    def dot(self, other: Vectors) -> Tensor:
        """``x x' + y y' + z z'``, ``(B, 1, *S)``: three passes over the points
        (``addcmul`` multiplies and adds in one), not five."""
        return torch.addcmul(torch.addcmul(self.x * other.x, self.y, other.y), self.z, other.z)
