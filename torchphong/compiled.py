"""The default path of the shading stage: ``torch.compile`` when it pays, eager otherwise.

Compiled (inductor), the stage is one fused loop per frame and runs at about the speed of
a hand-written C loop; eager, it is a few dozen passes over memory, ~4x slower. But a
first compilation costs seconds (~6-13 s for a new configuration in a fresh process on 2
cores; ~1.5-6 s when inductor's on-disk cache has it), so by default
(:func:`run_stage` with ``compile=None``) a call is compiled only when

- the caller says how much work is coming (``work``, as ``torchphong relight`` does for its
  whole job) and it is at least :data:`COMPILE_MIN_WORK` pixel-lights; or, not knowing,
  the call alone is that big, or its configuration comes back (a second call of at least
  :data:`REPEAT_MIN_WORK`: a loop over frames), or it is compiled already in this
  process, and
- no gradients are wanted (training pipelines compile their own graphs), and
- the environment does not say ``TORCHPHONG_COMPILE=0`` (``=1`` compiles every call),

and falls back to eager (with one warning) when compilation fails, for example without
a C++ compiler. :func:`run_kernel` applies the same settings to smaller pieces (the
rasterizer's kernels, the interpolation of vertex attributes), compiled from their second
sizeable call (each kernel says what size its eager form takes about a millisecond at),
never with gradients. Compiled code is shared by every stage of the same configuration (light
kinds and counts, convention, fields read, dtype, device): light *values* are inputs, so
new lights or variants recompile nothing, and shapes are dynamic.
"""

from __future__ import annotations

import functools
import os
import warnings
from collections.abc import Callable

import torch
from torch import Tensor

from ._checks import InputError
from ._numerics import gradients_needed
from .gbuffer import GBuffer

#: Pixel-lights (``B * H * W * L``) from which a job compiles by default: where the eager
#: time saved (~15 ms per million pixel-lights, measured) pays back a ~5 s compilation;
#: about 250 frames of 512x512 with 4 lights.
COMPILE_MIN_WORK = 1 << 28
#: Pixel-lights from which a configuration's second call compiles (128x128 with 4 lights):
#: below it eager shading takes about a millisecond.
REPEAT_MIN_WORK = 1 << 16
#: Distinct configurations compiled per process (dynamo's cache entries for the stage).
MAX_CONFIGURATIONS = 64

_seen_configurations: set[tuple] = set()
_compiled_configurations: set[tuple] = set()
_compile_failure: str | None = None


def compile_lazily(function: Callable, **options) -> Callable:
    """``torch.compile(function, **options)``, made on the first call: importing torchphong
    then imports neither ``torch._dynamo`` nor ``torch._inductor`` (seconds of start-up)."""
    compiled = None

    @functools.wraps(function)
    def call(*args, **kwargs):
        nonlocal compiled
        if compiled is None:
            compiled = torch.compile(function, **options)
        return compiled(*args, **kwargs)

    return call


def _shade(stage: torch.nn.Module, gbuffer: GBuffer) -> Tensor:
    return stage(gbuffer)


_compiled_shade = compile_lazily(_shade, fullgraph=True, dynamic=True)


def configuration(stage: torch.nn.Module, gbuffer: GBuffer) -> tuple:
    """What compiled code depends on (not the values): the stage's settings and light
    structure, and the G-buffer's fields, dtypes and device."""
    lights = tuple((name, tuple(buffer is None for buffer in group._buffers.values()), group.count)
                   for name, group in stage.lights.named_children())
    fields = tuple((name, value.dtype, value.device.type) for name, value in vars(gbuffer).items()
                   if isinstance(value, Tensor))
    settings = tuple(value for value in vars(stage).values() if isinstance(value, (str, bool, float, tuple)))
    return type(stage).__name__, settings, lights, fields


def light_count(stage: torch.nn.Module) -> int:
    """The number of emitting lights (per-pixel work) of ``stage``'s lights."""
    return sum(group.count for group in stage.lights.emitters())


def _setting() -> str:
    """``TORCHPHONG_COMPILE``: ``"0"`` (never), ``"1"`` (always) or ``""`` (the policy)."""
    setting = os.environ.get("TORCHPHONG_COMPILE", "")
    if setting not in ("", "0", "1"):
        raise InputError(f"TORCHPHONG_COMPILE must be 0 or 1, got {setting!r}")
    return setting


def _want_compiled(stage: torch.nn.Module, gbuffer: GBuffer, work: int | None) -> bool:
    setting = _setting()
    if setting == "0":
        return False
    tensors = [*vars(gbuffer).values(), *stage.buffers(), *stage.parameters()]
    if gradients_needed(t for t in tensors if isinstance(t, Tensor)):
        return False
    key = configuration(stage, gbuffer)
    if setting == "1" or key in _compiled_configurations:
        return True
    if work is not None:
        return work >= COMPILE_MIN_WORK
    work = gbuffer.mask.numel() * max(1, light_count(stage))
    repeated = key in _seen_configurations and work >= REPEAT_MIN_WORK
    _seen_configurations.add(key)
    return repeated or work >= COMPILE_MIN_WORK


def _failed(what: str, error: Exception) -> None:
    """Record a compiler failure (no compilation is tried again in this process), loudly."""
    global _compile_failure
    _compile_failure = f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
    warnings.warn(f"torch.compile of {what} failed ({_compile_failure}); running eagerly from now on",
                  RuntimeWarning, stacklevel=3)


def kernel_compiles(name: str, *, work: int, min_work: int = REPEAT_MIN_WORK, args: tuple = ()) -> bool:
    """Whether :func:`run_kernel` runs kernel ``name`` compiled for this call (and note the
    call): from its second call in this process that handles at least ``min_work``
    elements (``work``; the kernel's count at which its eager form takes about a
    millisecond), when none of ``args`` needs gradients. ``TORCHPHONG_COMPILE`` and a
    failed compiler are honoured as for :func:`run_stage`."""
    setting = _setting()
    key = ("kernel", name)
    wanted = setting == "1" or key in _compiled_configurations or (
        setting == "" and key in _seen_configurations and work >= min_work)
    _seen_configurations.add(key)
    return setting != "0" and wanted and _compile_failure is None and not gradients_needed(
        arg for arg in args if isinstance(arg, Tensor))


def run_compiled(name: str, eager: Callable, compiled: Callable, *args):
    """``compiled(*args)`` (``eager`` under ``torch.compile``, dynamic shapes), or ``eager(*args)``
    (the same values) if compiling fails: then with one warning, and never compiled again."""
    if _compile_failure is not None:
        return eager(*args)
    try:
        result = compiled(*args)
    except Exception as error:  # noqa: BLE001 - any compiler failure: fall back, once, loudly
        _failed(name, error)
        return eager(*args)
    _compiled_configurations.add(("kernel", name))
    return result


def run_kernel(name: str, eager: Callable, compiled: Callable, *args, work: int, min_work: int = REPEAT_MIN_WORK):
    """``eager(*args)``, or ``compiled(*args)`` (the same values, under ``torch.compile``,
    dynamic shapes, without gradients) where :func:`kernel_compiles`: a part of the
    rasterizer, say, which a loop over frames calls again and again."""
    if kernel_compiles(name, work=work, min_work=min_work, args=args):
        return run_compiled(name, eager, compiled, *args)
    return eager(*args)


def run_stage(stage: torch.nn.Module, gbuffer: GBuffer, *, eager: Callable[[], Tensor],
              compile: bool | None = None, work: int | None = None) -> Tensor:
    """``stage(gbuffer)``, compiled or by calling ``eager()`` (the same result).

    Args:
        stage: a shading module taking a :class:`GBuffer`.
        eager: how to run it eagerly (for example in tiles).
        compile: True or False to choose; None for the default policy (module docstring).
        work: the pixel-lights this stage will shade in all (a job's total), for the
            policy; None when unknown.
    """
    if compile is None:
        compile = _want_compiled(stage, gbuffer, work)
    if not compile or _compile_failure is not None:  # a compiler that failed is not tried again
        return eager()
    import torch._dynamo  # only here: compiling is what needs it

    key = configuration(stage, gbuffer)
    try:
        with torch._dynamo.config.patch(cache_size_limit=MAX_CONFIGURATIONS):
            result = _compiled_shade(stage, gbuffer)
    except InputError:
        raise
    except Exception as error:  # noqa: BLE001 - any compiler failure: fall back, once, loudly
        _failed("the shading stage", error)
        return eager()
    _compiled_configurations.add(key)
    return result
