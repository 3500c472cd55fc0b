"""Numerically safe building blocks shared by the lights and the reflection model.

Every function here keeps outputs *and* gradients finite at the singular points of the
lighting maths: zero-length vectors (background pixels, a light sitting on the surface),
``0^0`` and cosines that round above 1. Each uses the "double where": the unsafe operation
only ever sees safe values, and the result is selected afterwards, so that the backward
pass of the branch not taken multiplies zero by a finite number, never by ``inf``.
"""

from __future__ import annotations

import torch
from torch import Tensor


#: smallest normal number, so it works for float32 and float64 alike.
def _tiny(x: Tensor) -> float:
    """The dtype's smallest normal number: below it a squared length counts as zero."""
    return torch.finfo(x.dtype).tiny


def compute_dtype(dtype: torch.dtype) -> torch.dtype:
    """The dtype the lighting maths runs in: float32 for float16/bfloat16 inputs, else ``dtype``.

    Half-precision inputs are evaluated in float32 (as PyTorch's own CPU kernels do with
    their "opmath" type) because ``x * x`` overflows float16 at world scale ~256 and a
    power of a cosine that rounded above 1 explodes; the result is rounded back once.
    """
    return torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype


def dot(a: Tensor, b: Tensor) -> Tensor:
    """Dot product along dim 1 (the vector axis), kept: ``(B, 3, *S) -> (B, 1, *S)``.

    Written as a sum of products: ``Tensor.norm``/``linalg`` reductions over a channels-first
    dim measured ~100x slower on CPU.
    """
    return (a * b).sum(dim=1, keepdim=True)


def unit_and_length(v: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Unit vector, length and squared length of ``v`` along dim 1.

    A vector whose squared length underflows (``<= finfo.tiny``) is treated as zero: its
    unit vector and length are exactly 0 and its gradient is exactly 0, where
    ``F.normalize`` would give ~1e12 gradients and ``v / v.norm()`` NaN.

    Args:
        v: vectors, shape :math:`(B, 3, *S)`.

    Returns:
        ``(unit, length, length_sq)`` of shapes :math:`(B, 3, *S)`, :math:`(B, 1, *S)`, :math:`(B, 1, *S)`.

    Example:
        >>> u, d, d2 = unit_and_length(torch.tensor([[3.0, 0.0, 4.0], [0.0, 0.0, 0.0]]).T[None])
        >>> u.shape, d.tolist()
        (torch.Size([1, 3, 2]), [[[5.0, 0.0]]])
    """
    length_sq = dot(v, v)
    nonzero = length_sq > _tiny(v)
    safe_sq = torch.where(nonzero, length_sq, torch.ones_like(length_sq))
    inv_length = torch.rsqrt(safe_sq)
    zero = torch.zeros((), dtype=v.dtype, device=v.device)
    unit = torch.where(nonzero, v * inv_length, zero)
    length = torch.where(nonzero, safe_sq * inv_length, zero)
    return unit, length, torch.where(nonzero, length_sq, zero)


def unit(v: Tensor) -> Tensor:
    """Unit vectors along dim 1, zero-length vectors mapped to 0 (see :func:`unit_and_length`)."""
    return unit_and_length(v)[0]


def cosine_power(cosine: Tensor, exponent: Tensor) -> Tensor:
    """``max(cosine, 0) ^ exponent`` with ``0^0 = 1``, safe for exponents from 0 to 1e6 and more.

    The cosine is clamped to [0, 1] first: a cosine of unit vectors can round above 1
    (bfloat16 reaches 1.0156) and ``1.0156 ^ 1000`` is 5e6, not ~1. Cosines at or below
    ``sqrt(finfo.tiny)`` (1e-19 in float32) count as exactly 0, so the derivative
    ``exponent * cosine^(exponent - 1)`` stays finite for exponents below 1; the pow itself
    only ever sees bases in (1e-19, 1], where its value and gradients are finite for any
    finite exponent.

    Args:
        cosine: any shape.
        exponent: broadcastable to ``cosine``, ``>= 0``.

    Example:
        >>> cosine_power(torch.tensor([0.0, 0.0, 0.5, 1.2]), torch.tensor([0.0, 2.0, 2.0, 1e6])).tolist()
        [1.0, 0.0, 0.25, 1.0]
    """
    cosine = cosine.clamp(0.0, 1.0)
    positive = cosine > _tiny(cosine) ** 0.5
    base = torch.where(positive, cosine, torch.ones_like(cosine))
    at_zero = (exponent == 0).to(cosine.dtype)  # 0^0 = 1, 0^e = 0 for e > 0
    return torch.where(positive, base**exponent, at_zero)
