"""Numerically safe building blocks shared by the lights and the reflection model.

Every function here keeps outputs *and* gradients finite at the singular points of the
lighting maths: zero-length vectors (background pixels, a light sitting on the surface),
``0^0`` and cosines that round above 1. Each uses the "double where": the unsafe operation
only ever sees safe values, and the result is selected afterwards, so that the backward
pass of the branch not taken multiplies zero by a finite number, never by ``inf``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from torch import Tensor

from ._operators import expanded_zeros, operator
from ._tracing import tracing
from .vectors import Vectors


def _tiny(x: Tensor) -> float:
    """The dtype's smallest normal number: below it a squared length counts as zero."""
    return torch.finfo(x.dtype).tiny


#: ``torch.compiler.is_exporting`` (torch 2.6 and later; earlier, exports count as compiling):
#: true while torch.export (and so the ONNX exporter) traces, where onnxruntime's costs decide.
is_exporting = getattr(torch.compiler, "is_exporting", lambda: False)


def compute_dtype(dtype: torch.dtype) -> torch.dtype:
    """The dtype the lighting maths runs in: float32 for float16/bfloat16 inputs, else ``dtype``.

    Half-precision inputs are evaluated in float32 (as PyTorch's own CPU kernels do with
    their "opmath" type) because ``x * x`` overflows float16 at world scale ~256 and a
    power of a cosine that rounded above 1 explodes; the result is rounded back once.
    """
    return torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype


def gradients_needed(tensors: Iterable[Tensor | None]) -> bool:
    """Whether autograd will differentiate through any of ``tensors``.

    When it will not, the functions here take their *fast* form (``safe_gradients=False``):
    clamps and arithmetic in place of the double where. Both forms give the same values;
    only the fast one's backward would be huge or NaN at the singular points. The fast form
    matters in eager mode, where a ``where`` or comparison on CPU costs 10-25 elementwise
    multiplies (boolean tensors are not vectorised), and makes the shading stage ~2x faster.
    """
    return torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in tensors)


def step(x: Tensor) -> Tensor:
    """``1`` where ``x > 0``, ``0`` where ``x <= 0``, in ``x``'s dtype; its gradient is 0.

    An arithmetic mask, ``ceil(clamp(x * 2^k, 0, 1))``: ``2^k``, the largest finite power of
    two, lifts even the smallest subnormal above 0, and ``ceil`` takes it to 1. Three
    elementwise passes, where a comparison and a conversion cost ~2x more in eager mode
    (boolean tensors are not vectorised, see `gradients_needed`). In an exported graph
    it is the comparison and a ``Cast``: two passes, which onnxruntime runs in ~0.6x the
    time of the three (and ``Sign`` costs it ~8x a ``Mul``). Multiply only finite values by
    it (``inf * 0`` is NaN).
    """
    if is_exporting():
        return (x > 0).to(x.dtype)
    scale = 2.0 ** (math.frexp(torch.finfo(x.dtype).max)[1] - 1)  # the largest power of 2
    return torch.ceil((x * scale).clamp(0.0, 1.0))


class _SaturatingReciprocal(torch.autograd.Function):
    """``1 / x`` for ``x >= tiny``, whose gradient ``-g / x^2`` saturates at the dtype's largest
    finite value: below ``x ~ 1e-19`` in float32 it would overflow to infinity (and a NaN
    where it meets a zero)."""

    @staticmethod
    def forward(x: Tensor) -> Tensor:
        return 1.0 / x

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        ctx.save_for_backward(output)

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        (reciprocal,) = ctx.saved_tensors
        return _saturating_gradient(grad, reciprocal)


def _saturating_gradient(grad: Tensor, reciprocal: Tensor) -> Tensor:
    """``-grad * reciprocal^2``, each product clamped to the dtype's finite range."""
    largest = torch.finfo(reciprocal.dtype).max
    return (-(grad * reciprocal).clamp(-largest, largest) * reciprocal).clamp(-largest, largest)


def _zeros_like_input(x: Tensor) -> Tensor:
    return expanded_zeros(x, x.shape)


def _keep_input(ctx, inputs: tuple, output: Tensor) -> None:
    ctx.save_for_backward(inputs[0])


def _reciprocal_gradient(ctx, grad: Tensor) -> Tensor:
    (x,) = ctx.saved_tensors
    return _saturating_gradient(grad, 1.0 / x)


#: Traced, the gradient of `_SaturatingReciprocal` without an ``autograd.Function`` (whose
#: graphs torch's AOTAutograd cache does not keep): zeros shaped like ``x``, added to
#: ``1 / x`` computed from ``x`` detached (see `torchphong._operators`).
_RECIPROCAL_GRADIENT = operator("reciprocal_gradient", _zeros_like_input, _zeros_like_input,
                                backward=_reciprocal_gradient, setup_context=_keep_input,
                                reads_on_host=False)


def reciprocal(x: Tensor, *, safe_gradients: bool = True) -> Tensor:
    """``1 / x`` for ``x >= finfo.tiny``, with a finite gradient everywhere when ``safe_gradients``."""
    if not (safe_gradients and gradients_needed([x])):
        return 1.0 / x
    if tracing():
        return 1.0 / x.detach() + _RECIPROCAL_GRADIENT(x)
    return _SaturatingReciprocal.apply(x)


def unit_and_length(v: Vectors, *, safe_gradients: bool = True) -> tuple[Vectors, Tensor, Tensor]:
    """Unit vector, length and squared length of ``v``.

    A vector whose squared length underflows (``<= finfo.tiny``) is treated as zero: its
    unit vector and length are exactly 0 and its gradient is exactly 0, where
    ``F.normalize`` would give ~1e12 gradients and ``v / v.norm()`` NaN.

    Args:
        v: vectors at points, `(B, 3, *S)` as [`Vectors`][torchphong.vectors.Vectors].
        safe_gradients: False for the fast form (see `gradients_needed`): the squared
            length is clamped at ``finfo.tiny`` instead, so a zero vector still gives exact
            zeros (a vector shorter than ``sqrt(tiny)`` is not exactly zeroed).

    The components are divided by the length, not multiplied by ``rsqrt``: one rounding
    fewer, no slower in eager mode, and one pass fewer in onnxruntime (which has no
    ``Rsqrt``: it was ``Sqrt`` and ``Reciprocal``).

    Returns:
        ``(unit, length, length_sq)``: vectors and `(B, 1, *S)`, `(B, 1, *S)`.

    Examples:
        >>> u, d, d2 = unit_and_length(Vectors.of(torch.tensor([[3.0, 0.0, 4.0], [0.0, 0.0, 0.0]]).T[None]))
        >>> u.shape, d.tolist()
        (torch.Size([1, 3, 2]), [[[5.0, 0.0]]])
    """
    length_sq = v.dot(v)
    if not safe_gradients:
        unit, length = _over_clamped_length(v, length_sq)
        # length_sq / length, not length: exactly 0 for a zero vector.
        return unit, length_sq / length, length_sq
    nonzero = length_sq > _tiny(v)
    safe_length = torch.sqrt(torch.where(nonzero, length_sq, torch.ones_like(length_sq)))
    zero = torch.zeros((), dtype=v.dtype, device=v.device)
    unit = Vectors(*(torch.where(nonzero, c / safe_length, zero) for c in (v.x, v.y, v.z)))
    return unit, torch.where(nonzero, safe_length, zero), torch.where(nonzero, length_sq, zero)


def _over_clamped_length(v: Vectors, length_sq: Tensor) -> tuple[Vectors, Tensor]:
    """The fast form's ``v / sqrt(max(|v|^2, tiny))`` (0 for a zero vector), and that divisor."""
    length = torch.sqrt(length_sq.clamp_min(_tiny(v)))
    return Vectors(v.x / length, v.y / length, v.z / length), length


def unit_direction(v: Vectors, *, safe_gradients: bool = True) -> Vectors:
    """Unit vectors of ``v`` whatever their finite length: divided by their largest component
    first, so that the squared length neither overflows (beyond ~1.8e19 in float32) nor
    underflows (below ~1.1e-19), and both forms agree on every non-zero vector; zero vectors
    map to 0. For normals read from files, which may have any length.

    Exported graphs leave the scaling out (`unit` alone): in onnxruntime its nine
    passes cost ~9 % of a 4-light frame, for normals between 1.1e-19 and 1.8e19 long only.
    """
    if is_exporting():
        return unit(v, safe_gradients=safe_gradients)
    largest = torch.maximum(torch.maximum(v.x.abs(), v.y.abs()), v.z.abs())
    if safe_gradients:
        nonzero = largest > 0
        scale = torch.where(nonzero, largest, torch.ones_like(largest))
        zero = torch.zeros((), dtype=v.dtype, device=v.device)
        scaled = Vectors(*(torch.where(nonzero, c / scale, zero) for c in (v.x, v.y, v.z)))
    else:  # a zero vector divides to 0 by the smallest subnormal number
        scale = largest.clamp_min(torch.finfo(v.dtype).smallest_normal * torch.finfo(v.dtype).eps)
        scaled = Vectors(v.x / scale, v.y / scale, v.z / scale)
    return unit(scaled, safe_gradients=safe_gradients)


def unit(v: Vectors, *, safe_gradients: bool = True) -> Vectors:
    """Unit vectors, zero-length vectors mapped to 0 (see `unit_and_length`; the fast
    form computes no length beside them)."""
    if not safe_gradients:
        return _over_clamped_length(v, v.dot(v))[0]
    return unit_and_length(v, safe_gradients=True)[0]


def unit_field(field: Tensor) -> Tensor:
    """Unit vectors along dim 1 of a ``(B, 3, *S)`` tensor, zero-length ones mapped to 0
    (in the fast form when ``field`` needs no gradient, see `gradients_needed`)."""
    return unit(Vectors.of(field), safe_gradients=gradients_needed([field])).tensor()


def unit_rows(rows: Tensor) -> Tensor:
    """`unit_field` of ``(N, 3)`` rows (vertex normals, tangents): each row a unit
    vector, zero-length ones 0."""
    return unit_field(rows.T[None])[0].T


def one_minus_cosine(a: Vectors, b: Vectors) -> Tensor:
    """``1 - a.b`` for unit vectors, as half the squared chord ``|a - b|^2 / 2``.

    Near ``a = b`` this is accurate relative to itself, where ``1 - a.b`` cancels to
    rounding noise: that noise, raised to a shininess ``alpha``, would be a relative error
    of ``alpha * 1e-7`` in float32 (1e-3 at ``alpha`` = 1e4); the chord's is about
    ``sqrt(2 alpha) * 1e-7``.

    Returns:
        `(B, 1, *S)`, in [0, 2].
    """
    chord = a - b
    return 0.5 * chord.dot(chord)


#: Powers up to this many times the square root of the smallest normal number are 0 (see
#: `exp_of_log_power`): a margin for ``exp``'s rounding at that bound.
SUBNORMAL_MARGIN = 1.0 + 2.0**-6


def exp_of_log_power(argument: Tensor) -> Tensor:
    """``exp(argument)`` for a power's logarithm ``argument <= 0``, never subnormal: 0 where
    the power is below the square root of the smallest normal number (1.1e-19 in float32,
    float16 and bfloat16, 1.5e-154 in float64: far below anything an image shows), and that
    number there in exported graphs.

    ``exp`` of an argument below ``log(smallest normal)`` (a subnormal or zero result: most
    pixels of a highlight's falloff, ``-inf`` where ``cos <= 0``) takes torch 15-150x and
    onnxruntime ~20x as long as of any other, and products with subnormal numbers ~10x; so
    the argument stops at that bound's log. In exported graphs the result is left there (a
    select costs onnxruntime more than it saves), which keeps the products after it normal
    numbers too.
    """
    # float16 and bfloat16 are computed in float32 on the CPU: its subnormals are the slow ones.
    floor = math.sqrt(torch.finfo(torch.promote_types(argument.dtype, torch.float32)).tiny)
    power = torch.exp(argument.clamp_min(math.log(floor)))
    return power if is_exporting() else torch.nn.functional.threshold(power, floor * SUBNORMAL_MARGIN, 0.0)


def power_of_cosine(one_minus_cos: Tensor, exponent: Tensor | float, *, safe_gradients: bool = True) -> Tensor:
    """``max(cos, 0) ^ exponent`` from ``u = 1 - cos``, with ``0^0 = 1``; exponents 0 to 1e6 and more.

    Evaluated as ``exp(exponent * log1p(-u))`` where ``cos > 0``: no base above 1 can
    occur (``u >= 0``), values stay in [0, 1], and ``log1p`` never sees ``-1`` (the double
    where), so values and gradients are finite for any exponent (an infinite one is taken as
    the largest finite one). For ``cos <= 0`` the result is 0, or 1 for a zero exponent.

    Args:
        one_minus_cos: ``1 - cos`` (see `one_minus_cosine`), any shape.
        exponent: broadcastable to it, ``>= 0`` (a tensor or a number).
        safe_gradients: False for the fast form (see `gradients_needed`): ``log1p``
            of ``-1`` is let through, its ``-inf`` clamped to the dtype's lowest finite
            value so that ``0^0`` is ``exp(0 * lowest) = 1``, without a select (which
            costs an exported graph nine nodes and eager mode several passes).

    Either way a power below the square root of the dtype's smallest normal number is 0,
    so that none is ever subnormal (`exp_of_log_power`).

    Examples:
        >>> power_of_cosine(torch.tensor([1.0, 1.0, 0.5, 0.0]), torch.tensor([0.0, 2.0, 2.0, 1e6])).tolist()
        [1.0, 0.0, 0.25, 1.0]
    """
    if not safe_gradients:
        u = one_minus_cos.clamp_max(1.0)
        # ONNX has no Log1p: the exporter writes Log(1 + -u), and Log(1 - u) is the same, a pass fewer.
        logarithm = torch.log(1.0 - u) if is_exporting() else torch.log1p(-u)
        if isinstance(exponent, Tensor) or not exponent > 0:  # may be 0: 0 * -inf would be NaN
            logarithm = logarithm.clamp_min(torch.finfo(logarithm.dtype).min)
        if isinstance(exponent, Tensor):  # may be inf: inf * 0 would be NaN at u = 0
            exponent = exponent.clamp_max(torch.finfo(exponent.dtype).max)
        return exp_of_log_power(exponent * logarithm)
    if not isinstance(exponent, Tensor):
        exponent = torch.tensor(exponent, dtype=one_minus_cos.dtype, device=one_minus_cos.device)
    lit = one_minus_cos < 1.0
    u = torch.where(lit, one_minus_cos, torch.zeros_like(one_minus_cos))
    at_zero = (exponent == 0).to(u.dtype)  # 0^0 = 1, 0^e = 0 for e > 0
    # An infinite exponent (float16 turns 65520 into inf) would make inf * 0 = NaN at u = 0.
    exponent = exponent.clamp(max=torch.finfo(exponent.dtype).max)
    return torch.where(lit, exp_of_log_power(exponent * torch.log1p(-u)), at_zero)

