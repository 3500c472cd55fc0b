"""When torchphong compiles (``torch.compile``), in one place: on request, or for a big job.

Compiled (inductor), the shading stage is one fused loop per frame and runs at about the
speed of a hand-written C loop; eager, it is a few dozen passes over memory, ~4x slower.
But a first compilation costs seconds to a minute (see the benchmarks page), so nothing
compiles unless

- you ask: ``TORCHPHONG_COMPILE=1`` (every stage and kernel, from the first call), or
  ``compile=True`` (``tp.relight``); or
- a job is big enough to pay it back: at least :data:`COMPILE_MIN_WORK` pixel-lights
  (``B * H * W * L``) over the whole job, where the caller says how much is coming
  (``torchphong relight`` does) — about 250 frames of 512x512 with 4 lights; the job's
  first frame then waits for the compilation, and every frame of it is compiled, so its
  outputs are the same bytes however it is split or resumed; or
- calls keep coming: in a loop of calls that say nothing of what is coming (``tp.relight``,
  ``tp.render``), a configuration of the shading stage that has shaded
  :data:`BACKGROUND_MIN_WORK` pixel-lights, or a rasterizer kernel whose inputs have held
  :data:`BACKGROUND_MIN_ELEMENTS`, is compiled in a background thread while the calls
  go on eagerly, and calls run compiled once it is ready: no call waits for a compiler;

and never when gradients are wanted (a training pipeline compiles its own graph, through
which torchphong traces: see the training page of the docs), nor with
``TORCHPHONG_COMPILE=0``. A configuration compiled once stays compiled for the process.
Each first compilation says so, once, with a :class:`CompileNotice` warning, before it
starts. A compiler that fails (no C++ compiler, say) warns once and everything runs
eagerly from then on. Compiled code is shared by every stage of the same configuration
(light kinds and counts, convention, fields read, dtype, device): light *values* are
inputs, so new lights or variants recompile nothing, and shapes are dynamic. Compiled and
eager shading agree to rounding (docs/numerics.md); the rasterizer's kernels agree bitwise.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import os
import queue
import sys
import threading
import warnings
from collections.abc import Callable, Iterator

import torch
from torch import Tensor

from ._checks import InputError
from ._numerics import gradients_needed
from .gbuffer import GBuffer

#: Pixel-lights (``B * H * W * L``) from which a call or job compiles by default: where the
#: eager time saved (~15 ms per million pixel-lights, measured) pays back a ~5 s
#: compilation; about 250 frames of 512x512 with 4 lights.
COMPILE_MIN_WORK = 1 << 28
#: Pixel-lights that one configuration of the shading stage shades, over calls that say
#: nothing of what is coming, before it is compiled in the background: about 32 calls of
#: 512x512 with 4 lights, a second or two of eager work.
BACKGROUND_MIN_WORK = 1 << 25
#: Elements that one rasterizer kernel's inputs have held, over its calls, before it is
#: compiled in the background: about 80 frames of a 20k-face mesh at 512x512.
BACKGROUND_MIN_ELEMENTS = 1 << 24
#: Distinct configurations compiled per process (dynamo's cache entries for the stage).
MAX_CONFIGURATIONS = 64

_compiled_configurations: set[tuple] = set()
_announced: set[tuple] = set()
_compile_failure: str | None = None
#: Work seen per configuration (pixel-lights) or kernel (calls), towards a background compilation.
_seen: dict[tuple, int] = {}
#: The background compilations asked for, by configuration or kernel: what each compiles.
_background: dict[tuple, str] = {}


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
    structure, the G-buffer's fields, dtypes and device, and the grad mode of the call
    (compiled code is specialised to it)."""
    lights = tuple((name, tuple(buffer is None for buffer in group._buffers.values()), group.count)
                   for name, group in stage.lights.named_children())
    fields = tuple((name, value.dtype, value.device.type) for name, value in vars(gbuffer).items()
                   if isinstance(value, Tensor))
    settings = tuple(value for value in vars(stage).values() if isinstance(value, (str, bool, float, tuple)))
    return type(stage).__name__, settings, lights, fields, _grad_mode()


def _grad_mode() -> tuple[bool, bool]:
    """``(inference mode, grad mode)`` of this thread, as compiled code is specialised to them."""
    return torch.is_inference_mode_enabled(), torch.is_grad_enabled()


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
    if work is not None:  # a job that says how much is coming decides once, by all of it
        return work >= COMPILE_MIN_WORK
    _seen[key] = _seen.get(key, 0) + gbuffer.mask.numel() * max(1, light_count(stage))
    if _seen[key] >= BACKGROUND_MIN_WORK:
        example = small_example(gbuffer)
        in_background(key, "the shading stage for this configuration", lambda: _shade_compiled(stage, example))
    return False


def small_example(gbuffer: GBuffer) -> GBuffer:
    """A copy of at most 2 x 2 pixels of ``gbuffer`` (each field's top-left corner), to compile
    on without holding its pixels: compiled shapes are dynamic, and 2 is the smallest size
    that torch.compile does not specialise. Each copy is an inference tensor where its field
    is one (compiled code is specialised to that too)."""
    def corner(name: str, value: Tensor) -> Tensor:
        with torch.inference_mode(value.is_inference()):
            return value.clone() if name == "eye" else value[:, :, :2, :2].clone()

    return gbuffer.replace(**{name: corner(name, value) for name, value in gbuffer.fields().items()})


def in_background(key: tuple, what: str, compile_once: Callable[[], object]) -> None:
    """Compile ``key`` in the background, once per process (announced as every first
    compilation is): ``compile_once()`` runs the compiled code on an example, in this
    thread's grad mode; ``key`` counts as compiled when it returns. One thread compiles,
    one key after another; calls meanwhile go on eagerly."""
    global _compiler
    if key in _background or _compile_failure is not None:
        return
    _notice(what, ("kernels",) if key[0] == "kernel" else key)
    _background[key] = what
    _queue.put((key, what, compile_once, _grad_mode()))  # a thread starts in neither mode: the caller's
    if _compiler is None:
        _compiler = threading.Thread(target=_compile_queued, name="torchphong compiler", daemon=True)
        _compiler.start()
        atexit.register(_finish_at_exit)


def _finish_at_exit() -> None:
    """At exit: the queued compilations are dropped, and the one under way is let finish (a
    compiler stopped half-way by the interpreter's exit aborts the process)."""
    global _closing
    _closing = True
    _queue.put(None)
    if _compiler is not None:
        _compiler.join()


def _compile_queued() -> None:
    while True:
        job = _queue.get()
        if job is None:
            return
        key, what, compile_once, (inference, grad) = job
        try:
            if _compile_failure is None and not _closing:
                with torch.inference_mode(inference), torch.set_grad_enabled(grad), _short_gil_turns():
                    compile_once()
                _compiled_configurations.add(key)
        except Exception as error:  # noqa: BLE001 - any compiler failure: eager from now on, loudly
            if not _closing:  # at exit the compiler's own thread pools refuse work: no failure to report
                _failed(what, error)
        finally:
            _queue.task_done()


_queue: queue.Queue = queue.Queue()
_compiler: threading.Thread | None = None
_closing = False


def wait_for_background() -> None:
    """Wait until the background compilations started so far have finished (benchmarks and
    tests use it; calls never wait)."""
    _queue.join()


#: The interpreter's thread switch interval while a background compilation runs: the
#: compiler is Python, and each of an eager frame's operations waits for it to hand back
#: the interpreter lock (up to the interval, 5 ms by default) before it can go on.
COMPILING_SWITCH_INTERVAL = 1e-4
_compiling = 0


@contextlib.contextmanager
def _short_gil_turns() -> Iterator[None]:
    """Within (in a background compilation), threads take the interpreter lock in turns of
    :data:`COMPILING_SWITCH_INTERVAL`; the interval is restored when the last one ends."""
    global _compiling, _switch_interval
    if _compiling == 0:
        _switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(COMPILING_SWITCH_INTERVAL)
    _compiling += 1
    try:
        yield
    finally:
        _compiling -= 1
        if _compiling == 0:
            sys.setswitchinterval(_switch_interval)


_switch_interval = sys.getswitchinterval()


def _failed(what: str, error: Exception) -> None:
    """Record a compiler failure (no compilation is tried again in this process), loudly."""
    global _compile_failure
    _compile_failure = f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
    warnings.warn(f"torch.compile of {what} failed ({_compile_failure}); running eagerly from now on",
                  RuntimeWarning, stacklevel=3)


def kernel_compiles(name: str, *, args: tuple = ()) -> bool:
    """Whether :func:`run_kernel` runs kernel ``name`` compiled for this call: with
    ``TORCHPHONG_COMPILE=1``, or once its background compilation is ready (not with
    ``TORCHPHONG_COMPILE=0``), when none of ``args`` needs gradients and the compiler has
    not failed."""
    setting = _setting()
    return setting != "0" and _compile_failure is None and (
        setting == "1" or ("kernel", name) in _compiled_configurations) and not gradients_needed(
        arg for arg in args if isinstance(arg, Tensor))


def count_kernel_call(name: str, compiled: Callable, args: tuple) -> None:
    """One eager call of kernel ``name``, towards compiling it (``compiled(*args)``) in the
    background once its inputs have held :data:`BACKGROUND_MIN_ELEMENTS` (not with
    ``TORCHPHONG_COMPILE=0``, nor for calls that need gradients)."""
    key = ("kernel", name)
    tensors = [arg for arg in args if isinstance(arg, Tensor)]
    if _setting() == "0" or gradients_needed(tensors):
        return
    _seen[key] = _seen.get(key, 0) + sum(t.numel() for t in tensors)
    if _seen[key] >= BACKGROUND_MIN_ELEMENTS:
        in_background(key, "the renderer's kernels", lambda: compiled(*args))  # announced once for all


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
    count_kernel_call(name, compiled, args)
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
    key = configuration(stage, gbuffer)
    _notice("the shading stage for this configuration", key)
    try:
        result = _shade_compiled(stage, gbuffer)
    except InputError:
        raise
    except Exception as error:  # noqa: BLE001 - any compiler failure: fall back, once, loudly
        _failed("the shading stage", error)
        return eager()
    _compiled_configurations.add(key)
    return result


def _shade_compiled(stage: torch.nn.Module, gbuffer: GBuffer) -> Tensor:
    import torch._dynamo  # only here: compiling is what needs it

    with torch._dynamo.config.patch(cache_size_limit=MAX_CONFIGURATIONS):
        return _compiled_shade(stage, gbuffer)
