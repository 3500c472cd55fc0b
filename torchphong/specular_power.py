"""The specular power ``max(cos, 0)^alpha``: exact fast paths and opt-in approximations.

The power is the dominant cost of the shading stage wherever the rest is fused (a C loop,
torch.compile): ``exp`` and ``log1p`` cost ~30 cycles where everything else about a
pixel and light costs a few. So:

- ``"exact"`` (the default) chooses its evaluation from what is known in advance. A
  shininess known as a number (one value for every specular pixel, see
  `shared_shininess`) of 0 or 1 needs no power at all, and a small integer
  (`MAX_SQUARING_EXPONENT` at most) is computed by repeated squaring: a handful of
  multiplies, equal to the general path to float rounding (``alpha * eps`` relative, from
  rounding ``cos = 1 - u``). Anything else, and every per-pixel shininess map, takes the
  general `power_of_cosine`.
- Named approximations trade accuracy for speed, each with its error measured over
  ``cos`` in [0, 1] and the stated shininess range (`ERROR_BOUNDS`, absolute, which
  is relative to the highlight's peak of 1; ``tests/test_specular_power.py`` checks them).

Where the power is so small that it is below any output's precision there is nothing to
skip in tensor code (every element costs the same). Repeated squaring into subnormal
numbers measured no slower than without them (flushing its base below the bound to zero
did not change the time). The general path's ``exp`` is another matter: an argument whose
result would be subnormal or zero takes it 15-150x as long, so
`power_of_cosine` stops the argument where the power is
1.1e-19 (in float32) and returns such powers as 0.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ._checks import check_choice
from ._numerics import power_of_cosine

#: The largest integer shininess evaluated by repeated squaring (at most 11 multiplies);
#: above it ``exp(alpha * log1p(-u))`` is as cheap.
MAX_SQUARING_EXPONENT = 64
#: Lyon's ``(1 - alpha u / 2^k)^(2^k)``: this ``k`` (4 squarings).
LYON_SQUARINGS = 4

#: ``name: (the shininess range it is meant for, max |approximation - exact| there)``,
#: measured in float64 on a grid of 1.2e5 cosines (uniform and log-spaced down to 1e-12)
#: and 300 log-spaced shininess values; ``tests/test_specular_power.py`` checks each.
ERROR_BOUNDS = {
    # Schlick (1994): x / (alpha - alpha x + x). No transcendental; broader tails.
    "schlick": ((1.0, 1e6), 0.204),
    # Lyon (1993): max(0, 1 - alpha u / 16)^16. Four squarings; exact shape for alpha >> 16.
    "lyon16": ((16.0, 1e6), 0.0173),
}
SPECULAR_POWERS = ("exact", *ERROR_BOUNDS)


def integer_power(base: Tensor, exponent: int) -> Tensor:
    """``base ** exponent`` for an integer ``exponent >= 1`` by repeated squaring.

    Examples:
        >>> integer_power(torch.tensor([0.5, 2.0]), 5).tolist()
        [0.03125, 32.0]
    """
    result = None
    while True:
        if exponent & 1:
            result = base if result is None else result * base
        exponent >>= 1
        if not exponent:
            return result
        base = base * base


def _static_exact(one_minus_cos: Tensor, exponent: float, safe_gradients: bool) -> Tensor:
    """The exact power for an exponent known as a number: the fast paths, else the general one."""
    if exponent == 0:
        return torch.ones_like(one_minus_cos)  # max(cos, 0)^0 = 1, 0^0 included
    if exponent.is_integer() and exponent <= MAX_SQUARING_EXPONENT:
        return integer_power((1.0 - one_minus_cos).clamp_min(0.0), int(exponent))
    exponent = min(exponent, torch.finfo(one_minus_cos.dtype).max)  # inf * 0 would be NaN
    return power_of_cosine(one_minus_cos, exponent, safe_gradients=safe_gradients)


def _schlick(one_minus_cos: Tensor, exponent: Tensor | float, safe_gradients: bool) -> Tensor:
    """``cos / (cos + alpha u)``, 0 for ``cos <= 0`` (1 when ``alpha`` = 0 too: ``0^0``)."""
    cos = (1.0 - one_minus_cos).clamp_min(0.0)
    denominator = cos + exponent * one_minus_cos
    if not safe_gradients:
        return torch.nan_to_num(cos / denominator, nan=1.0)
    positive = denominator > 0  # 0 only where cos = 0 and alpha = 0
    ratio = cos / torch.where(positive, denominator, torch.ones_like(denominator))
    return torch.where(positive, ratio, torch.ones_like(ratio))


def _lyon(one_minus_cos: Tensor, exponent: Tensor | float, safe_gradients: bool) -> Tensor:
    """``max(0, 1 - alpha u / 2^k)^(2^k)`` with ``k`` = `LYON_SQUARINGS`."""
    del safe_gradients  # clamps and products only: safe as it is
    base = (1.0 - exponent * one_minus_cos * (0.5**LYON_SQUARINGS)).clamp_min(0.0)
    return integer_power(base, 2**LYON_SQUARINGS)


_APPROXIMATIONS = {"schlick": _schlick, "lyon16": _lyon}


def specular_power(one_minus_cos: Tensor, exponent: Tensor | float, *, method: str = "exact",
                   safe_gradients: bool = True) -> Tensor:
    """``max(cos, 0) ^ exponent`` from ``u = 1 - cos`` (``u`` in [0, 2]), with ``0^0 = 1``.

    Args:
        one_minus_cos: ``u``, `(B, 1, *S)` (see `one_minus_cosine`).
        exponent: the shininess, a tensor broadcastable to ``u`` or a number known in
            advance (which enables the exact fast paths).
        method: ``"exact"`` or a name in `ERROR_BOUNDS`.
        safe_gradients: see `gradients_needed`.

    Returns:
        `(B, 1, *S)`, in [0, 1].

    Examples:
        >>> u = torch.tensor([0.0, 0.5, 1.5])
        >>> specular_power(u, 2.0).tolist(), specular_power(u, torch.tensor(2.0)).tolist()
        ([1.0, 0.25, 0.0], [1.0, 0.25, 0.0])
    """
    check_choice("specular_power", method, SPECULAR_POWERS)
    if method != "exact":
        return _APPROXIMATIONS[method](one_minus_cos, exponent, safe_gradients)
    if isinstance(exponent, Tensor):
        return power_of_cosine(one_minus_cos, exponent, safe_gradients=safe_gradients)
    return _static_exact(one_minus_cos, float(exponent), safe_gradients)


def shared_shininess(shininess: Tensor | None, where: Tensor | float) -> float | None:
    """The one shininess value of ``shininess`` at every pixel of ``where``, or None.

    Runs eagerly on the data (before any compiled shading), so that a G-buffer of one
    material takes the exact fast paths. None when the values differ, none are selected,
    or the value is not finite.

    Args:
        shininess: `(B, 1, *S)` map, or None.
        where: the pixels that matter, 1 (selected) or 0, broadcastable to it (1.0: all).

    Examples:
        >>> shared_shininess(torch.tensor([[[8.0, 8.0, 0.0]]]), torch.tensor([[[1.0, 1.0, 0.0]]]))
        8.0
    """
    if shininess is None:
        return None
    # Unselected pixels pushed out of the way, arithmetically (one fused pass each).
    far = torch.finfo(shininess.dtype).max * (1.0 - where)
    low = torch.aminmax(shininess + far).min
    high = torch.aminmax(shininess - far).max
    low, high = float(low), float(high)
    return low if low == high and math.isfinite(low) else None
