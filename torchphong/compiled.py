"""When torchphong compiles (``torch.compile``), in one place: on request, or for a big job.

Compiled (inductor), the shading stage is one fused loop per frame and runs at about the
speed of a hand-written C loop; eager, it is a few dozen passes over memory, ~4x slower.
But a first compilation costs seconds to a minute (see the benchmarks page), so nothing
compiles unless

- you ask: ``TORCHPHONG_COMPILE=1`` (every stage and kernel, from the first call), or
  ``compile=True`` (``tp.relight``); or
- a call or job is big enough to pay it back: at least :data:`COMPILE_MIN_WORK`
  pixel-lights (``B * H * W * L``), counted over the whole job where the caller says how
  much is coming (``torchphong relight`` does) — about 250 frames of 512x512 with 4 lights;

and never when gradients are wanted (a training pipeline compiles its own graph, through
which torchphong traces: see the training page of the docs), nor with
``TORCHPHONG_COMPILE=0``. A configuration compiled once stays compiled for the process.
Each first compilation says so, once, with a :class:`CompileNotice` warning, before it
starts. A compiler that fails (no C++ compiler, say) warns once and everything runs
eagerly from then on, with the same values. Compiled code is shared by every stage of the
same configuration (light kinds and counts, convention, fields read, dtype, device): light
*values* are inputs, so new lights or variants recompile nothing, and shapes are dynamic.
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

#: Pixel-lights (``B * H * W * L``) from which a call or job compiles by default: where the
#: eager time saved (~15 ms per million pixel-lights, measured) pays back a ~5 s
#: compilation; about 250 frames of 512x512 with 4 lights.
COMPILE_MIN_WORK = 1 << 28
#: Distinct configurations compiled per process (dynamo's cache entries for the stage).
MAX_CONFIGURATIONS = 64

_compiled_configurations: set[tuple] = set()
_announced: set[tuple] = set()
_compile_failure: str | None = None


class CompileNotice(UserWarning):
    """Said once per configuration, just before torchphong compiles it (seconds to a minute)."""


def _notice(what: str, key: tuple) -> None:
    """Say, once per ``key``, that ``what`` is about to compile."""
    if key not in _announced:
        _announced.add(key)
        warnings.warn(f"torchphong: compiling {what} with torch.compile, once per process (seconds to a "
                      "minute; TORCHPHONG_COMPILE=0 runs eagerly)", CompileNotice, stacklevel=4)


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
    if setting == "1" or configuration(stage, gbuffer) in _compiled_configurations:
        return True
    if work is None:
        work = gbuffer.mask.numel() * max(1, light_count(stage))
    return work >= COMPILE_MIN_WORK


def _failed(what: str, error: Exception) -> None:
    """Record a compiler failure (no compilation is tried again in this process), loudly."""
    global _compile_failure
    _compile_failure = f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
    warnings.warn(f"torch.compile of {what} failed ({_compile_failure}); running eagerly from now on",
                  RuntimeWarning, stacklevel=3)


def kernel_compiles(name: str, *, args: tuple = ()) -> bool:
    """Whether :func:`run_kernel` runs kernel ``name`` compiled for this call: with
    ``TORCHPHONG_COMPILE=1``, when none of ``args`` needs gradients and the compiler has not
    failed (a single frame's kernels never pay back their compilation by themselves)."""
    return _setting() == "1" and _compile_failure is None and not gradients_needed(
        arg for arg in args if isinstance(arg, Tensor))


def run_compiled(name: str, eager: Callable, compiled: Callable, *args):
    """``compiled(*args)`` (``eager`` under ``torch.compile``, dynamic shapes), or ``eager(*args)``
    (the same values) if compiling fails: then with one warning, and never compiled again."""
    if _compile_failure is not None:
        return eager(*args)
    _notice("the renderer's kernels", ("kernels",))
    try:
        result = compiled(*args)
    except Exception as error:  # noqa: BLE001 - any compiler failure: fall back, once, loudly
        _failed(name, error)
        return eager(*args)
    _compiled_configurations.add(("kernel", name))
    return result


def run_kernel(name: str, eager: Callable, compiled: Callable, *args):
    """``eager(*args)``, or ``compiled(*args)`` (the same values, under ``torch.compile``,
    dynamic shapes, without gradients) where :func:`kernel_compiles`: a part of the
    rasterizer, say."""
    if kernel_compiles(name, args=args):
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
    _notice("the shading stage for this configuration", key)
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
