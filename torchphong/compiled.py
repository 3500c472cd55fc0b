"""When torchphong compiles (``torch.compile``), in one place: on request, or for a big job.

Compiled (inductor), the shading stage is one fused loop per frame and runs at about the
speed of a hand-written C loop; eager, it is a few dozen passes over memory, ~4x slower.
But a first compilation costs seconds to a minute (see the benchmarks page), so nothing
compiles unless

- you ask: ``TORCHPHONG_COMPILE=1`` (every stage and kernel, from the first call), or
  ``compile=True`` (``tp.relight``); or
- a job is big enough to pay it back: at least `COMPILE_MIN_WORK` pixel-lights
  (``B * H * W * L``) over the whole job, where the caller says how much is coming
  (``torchphong relight`` does) — about 250 frames of 512x512 with 4 lights; the job's
  first frame then waits for the compilation, and every frame of it is compiled, so its
  outputs are the same bytes however it is split or resumed; or
- calls keep coming: in a loop of calls that say nothing of what is coming (``tp.relight``,
  ``tp.render``), a configuration of the shading stage that has shaded
  `BACKGROUND_MIN_WORK` pixel-lights, or the rasterizer's kernels once their inputs
  have held `BACKGROUND_MIN_ELEMENTS` in all, is compiled in a background thread
  while the calls go on eagerly (with one torch thread fewer, `sharing_cores`, so
  that the compiler has a core), and calls run compiled once it is ready: no call waits
  for a compiler;

and never when gradients are wanted (a training pipeline compiles its own graph, through
which torchphong traces: see the training page of the docs), nor with
``TORCHPHONG_COMPILE=0``. A configuration compiled once stays compiled for the process.
Each first compilation says so, once, with a [`CompileNotice`][] warning, before it
starts. A compiler that fails (no C++ compiler, say) warns once and everything runs
eagerly from then on. Compiled code is shared by every stage of the same configuration
(light kinds and counts, convention, fields read, dtype, device, and the calling thread's
grad mode and torch thread count, which compiled code is built for): light *values* are
inputs, so new lights or variants recompile nothing, and shapes are dynamic. Compiled and
eager shading agree to rounding ([docs/numerics.md](numerics.md)); the rasterizer's kernels agree bitwise.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import functools
import os
import queue
import sys
import threading
import warnings
from collections.abc import Callable, Iterator

import torch
from torch import Tensor

from . import _tracing
from ._tracing import tracing
from ._checks import InputError
from ._layout import contiguous_strides
from ._numerics import gradients_needed
from ._threads import torch_threads
from .gbuffer import GBuffer

#: Pixel-lights (``B * H * W * L``) from which a call or job compiles by default: where the
#: eager time saved (~15 ms per million pixel-lights, measured) pays back a ~5 s
#: compilation; about 250 frames of 512x512 with 4 lights.
COMPILE_MIN_WORK = 1 << 28
#: Pixel-lights that one configuration of the shading stage shades, over calls that say
#: nothing of what is coming, before it is compiled in the background: about 32 calls of
#: 512x512 with 4 lights, a second or two of eager work.
BACKGROUND_MIN_WORK = 1 << 25
#: Elements that the rasterizer's kernels' inputs have held, over their calls, before they
#: are compiled in the background (and the shading stages called from then on): about 11
#: frames of a 20k-face mesh at 512x512, a second or two of eager work.
BACKGROUND_MIN_ELEMENTS = 1 << 25
#: Pixels per thread from which inductor builds a loop parallel: twice its
#: ``cpp.min_chunk_size`` of 4096 elements, with room for loops over fewer than every pixel.
PARALLEL_MIN_PIXELS = 2 * 4096
#: Distinct configurations compiled per process (dynamo's cache entries for the stage).
MAX_CONFIGURATIONS = 64

_compiled_configurations: set[tuple] = set()
_announced: set[tuple] = set()
_compile_failure: str | None = None
#: Work seen per configuration of the shading stage (pixel-lights) and by the rasterizer's
#: kernels together (their inputs' elements, under `_KERNELS`), towards a background compilation.
_seen: dict[tuple, int] = {}
#: The key under which `_seen` counts every kernel's calls.
_KERNELS = ("kernels",)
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
    then imports neither ``torch._dynamo`` nor ``torch._inductor`` (seconds of start-up).

    Calls run within `_without_duck_sizing`."""
    compiled = None

    @functools.wraps(function)
    def call(*args, **kwargs):
        nonlocal compiled
        if compiled is None:
            compiled = torch.compile(function, **options)
        with _without_duck_sizing():
            return compiled(*args, **kwargs)

    return call


@contextlib.contextmanager
def _without_duck_sizing() -> Iterator[None]:
    """Within, dynamo does not take sizes that happen to be equal in a call it compiles (an
    image's height and width, two counts of triangles) for equal ever after ("duck
    sizing"): a later call where they differ would fail that guard and compile again, in the
    caller's thread after a background compilation. torch's settings are per thread: other
    threads' compilations keep theirs."""
    import torch.fx.experimental._config as shapes  # imported by torch.compile anyway

    before, shapes.use_duck_shape = shapes.use_duck_shape, False
    try:
        yield
    finally:
        shapes.use_duck_shape = before


def _shade(stage: torch.nn.Module, gbuffer: GBuffer) -> Tensor:
    return stage(gbuffer)


_compiled_shade = compile_lazily(_shade, fullgraph=True, dynamic=True)


def configuration(stage: torch.nn.Module, gbuffer: GBuffer) -> tuple:
    """What compiled code depends on (not the values): the stage's settings and light
    structure, the G-buffer's fields, dtypes, devices and inference-ness (dynamo guards on
    each tensor's dispatch keys), and the calling thread's state
    (compiled code is specialised to them; every compiled call's fields are `dense`)."""
    lights = tuple((name, tuple(buffer is None for buffer in group._buffers.values()), group.count)
                   for name, group in stage.lights.named_children())
    fields = tuple((name, value.dtype, value.device.type, value.is_inference()) for name, value in vars(gbuffer).items()
                   if isinstance(value, Tensor))
    settings = tuple(value for value in vars(stage).values() if isinstance(value, (str, bool, float, tuple)))
    return type(stage).__name__, settings, lights, fields, _thread_state()


def _thread_state() -> tuple[bool, bool, int]:
    """``(inference mode, grad mode, torch's threads)`` of this thread, as compiled code is
    specialised to them (inductor's loops are built for a number of threads); the threads
    the caller set, within `sharing_cores`."""
    return torch.is_inference_mode_enabled(), torch.is_grad_enabled(), _lowered_from() or torch.get_num_threads()


#: Per thread, ``threads``: the caller's own count while `sharing_cores` lowers it.
_sharing = threading.local()


def _lowered_from() -> int | None:
    """The caller's own thread count while `sharing_cores` computes with one fewer, else None."""
    return getattr(_sharing, "threads", None)


def sharing_cores() -> contextlib.AbstractContextManager:
    """A context within which, while a background compilation runs, this thread computes
    eagerly with one torch thread fewer, so that the compiler has a core of its own: beside
    eager frames on every core it takes about twice as long. Compiled code is built for the
    caller's own thread count, which `_thread_state` still reports, and is not run
    meanwhile (its guards would not hold) unless asked for, with the caller's threads
    (`_callers_threads`). Traced, or with nothing compiling, it does nothing."""
    if tracing() or _queue.unfinished_tasks == 0 or _lowered_from():
        return contextlib.nullcontext()
    threads = torch.get_num_threads()
    return contextlib.nullcontext() if threads < 2 else _one_thread_fewer(threads)


@contextlib.contextmanager
def _one_thread_fewer(threads: int) -> Iterator[None]:
    _sharing.threads = threads
    try:
        with torch_threads(threads - 1):
            yield
    finally:
        _sharing.threads = None


def _callers_threads() -> contextlib.AbstractContextManager:
    """A context with the caller's own thread count, where `sharing_cores` lowered it."""
    threads = _lowered_from()
    return torch_threads(threads) if threads else contextlib.nullcontext()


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
    if _seen[key] >= BACKGROUND_MIN_WORK or _seen.get(_KERNELS, 0) >= BACKGROUND_MIN_ELEMENTS:  # a render's: with its kernels
        example = compile_example(gbuffer)
        in_background(key, "the shading stage for this configuration", lambda: _shade_compiled(stage, example))
    return False


def compile_example(gbuffer: GBuffer) -> GBuffer:
    """A copy of the top rows of ``gbuffer``'s fields, to compile on without holding its
    pixels (laid out as every compiled call's fields are: `dense`). Compiled shapes are
    dynamic, but inductor builds its loops for the example's sizes: a loop over fewer than
    `PARALLEL_MIN_PIXELS` per thread is built serial, and stays serial for every size; so
    the rows hold enough pixels for every thread (all of them in a smaller frame, as a call
    compiled on the frame itself would), and at least 2 (1 is the size torch.compile
    specialises)."""
    batch, _, height, width = gbuffer.mask.shape
    pixels = PARALLEL_MIN_PIXELS * (_lowered_from() or torch.get_num_threads())
    rows = min(height, max(2, -(-pixels // (batch * width))))  # a ceiling
    return gbuffer.replace(**{name: _dense_copy(value if name == "eye" else value[:, :, :rows])
                              for name, value in gbuffer.fields().items()})


def dense(gbuffer: GBuffer) -> GBuffer:
    """``gbuffer`` with every field laid out densely, in order: a copy of each field whose
    strides are not those of a new contiguous tensor (a broadcast or permuted view, or a
    slice, even along an axis of size 1). Compiled code is specialised to its inputs'
    strides, so every compiled call gets these, and no layout recompiles it in the caller's
    thread."""
    return gbuffer.replace(**{name: _dense_copy(value) for name, value in gbuffer.fields().items()
                              if value.stride() != contiguous_strides(value.shape)})


def _dense_copy(value: Tensor) -> Tensor:
    """A contiguous copy of ``value``, an inference tensor where ``value`` is one (compiled
    code is specialised to that too)."""
    with torch.inference_mode(value.is_inference()):
        return value.clone(memory_format=torch.contiguous_format)


def in_background(key: tuple, what: str, compile_once: Callable[[], object]) -> None:
    """Compile ``key`` in the background, once per process (announced as every first
    compilation is): ``compile_once()`` runs the compiled code on an example, in this
    thread's grad mode; ``key`` counts as compiled when it returns. One thread compiles,
    one key after another; calls meanwhile go on eagerly."""
    global _compiler
    if key in _background or _compile_failure is not None:
        return
    _notice(what, _KERNELS if key[0] == "kernel" else key)
    _background[key] = what
    _queue.put((key, what, compile_once, _thread_state()))  # a new thread has neither the modes nor the threads
    if _compiler is None:
        _compiler = threading.Thread(target=_compile_queued, name="torchphong compiler", daemon=True)
        _compiler.start()
        atexit.register(_finish_at_exit)


class _Abandoned(BaseException):
    """Raised in the compiler thread at exit: the compilation under way is given up."""


def _finish_at_exit() -> None:
    """At exit: the queued compilations are dropped, and the one under way is given up where
    it next runs Python (a compiler left running as the interpreter ends aborts the process,
    and a program should not wait for a compilation it will never use): `_Abandoned`
    is raised in the compiler thread until it ends."""
    global _closing
    _closing = True
    _queue.put(None)
    while _compiler is not None and _compiler.is_alive():
        ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(_compiler.ident), ctypes.py_object(_Abandoned))
        _compiler.join(0.05)


def _compile_queued() -> None:
    try:
        while (job := _queue.get()) is not None:
            _compile_one(*job)
    except _Abandoned:
        pass


def _compile_one(key: tuple, what: str, compile_once: Callable[[], object], state: tuple[bool, bool, int]) -> None:
    inference, grad, threads = state
    try:
        if _compile_failure is None and not _closing:
            # This thread's own count (OpenMP's is per thread). torch sets a thread's count, on its
            # first use, to the count last set in any thread (a caller's, lowered by sharing_cores,
            # say): that happens first, so that ours holds.
            torch.get_num_threads()
            torch.set_num_threads(threads)
            with torch.inference_mode(inference), torch.set_grad_enabled(grad), _short_gil_turns(), \
                    _tracing_in_this_thread():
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


@contextlib.contextmanager
def _short_gil_turns() -> Iterator[None]:
    """Within (a background compilation: one at a time, in the compiler thread), threads take
    the interpreter lock in turns of `COMPILING_SWITCH_INTERVAL`."""
    interval = sys.getswitchinterval()
    sys.setswitchinterval(COMPILING_SWITCH_INTERVAL)
    try:
        yield
    finally:
        sys.setswitchinterval(interval)


@contextlib.contextmanager
def _tracing_in_this_thread() -> Iterator[None]:
    """Within, torch's compiling flag counts for this thread only (`torchphong._tracing`)."""
    _tracing.background_compiler = threading.get_ident()
    try:
        yield
    finally:
        _tracing.background_compiler = None


def _failed(what: str, error: Exception) -> None:
    """Record a compiler failure (no compilation is tried again in this process), loudly."""
    global _compile_failure
    _compile_failure = f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
    warnings.warn(f"torch.compile of {what} failed ({_compile_failure}); running eagerly from now on",
                  RuntimeWarning, stacklevel=3)


def kernel_compiles(name: str, *, args: tuple = ()) -> bool:
    """Whether `run_kernel` runs kernel ``name`` compiled for this call: with
    ``TORCHPHONG_COMPILE=1``, or once its background compilation is ready (not with
    ``TORCHPHONG_COMPILE=0``), when none of ``args`` needs gradients or is empty (an empty
    scene: inductor cannot lower some kernels for size 0) and the compiler has not failed."""
    setting = _setting()
    tensors = [arg for arg in args if isinstance(arg, Tensor)]
    if _lowered_from():  # a thread count the compiled code is not built for
        return False
    return setting != "0" and _compile_failure is None and (
        setting == "1" or _kernel_key(name) in _compiled_configurations) and not gradients_needed(tensors) \
        and all(t.numel() for t in tensors)


def count_kernel_call(name: str, compiled: Callable, args: tuple) -> None:
    """One eager call of kernel ``name``, towards compiling the renderer's kernels in the
    background: once all of them together have been given `BACKGROUND_MIN_ELEMENTS`,
    each is compiled (``compiled(*args)``, queued in the order they are called) from its next
    call on, so a frame's kernels are ready about together. Not with ``TORCHPHONG_COMPILE=0``,
    nor for calls that need gradients (which do not count)."""
    tensors = [arg for arg in args if isinstance(arg, Tensor)]
    if _setting() == "0" or gradients_needed(tensors):
        return
    _seen[_KERNELS] = _seen.get(_KERNELS, 0) + sum(t.numel() for t in tensors)
    if _seen[_KERNELS] >= BACKGROUND_MIN_ELEMENTS:
        in_background(_kernel_key(name), "the renderer's kernels", lambda: compiled(*args))  # announced once for all


def _kernel_key(name: str) -> tuple:
    """What kernel ``name``'s compiled code depends on: the kernel, and the thread state."""
    return "kernel", name, *_thread_state()


def run_compiled(name: str, eager: Callable, compiled: Callable, *args):
    """``compiled(*args)`` (``eager`` under ``torch.compile``, dynamic shapes), or ``eager(*args)``
    (the same values) if compiling fails: then with one warning, and never compiled again."""
    if _compile_failure is not None:
        return eager(*args)
    _notice("the renderer's kernels", _KERNELS)
    try:
        result = compiled(*args)
    except Exception as error:  # noqa: BLE001 - any compiler failure: fall back, once, loudly
        _failed(name, error)
        return eager(*args)
    _compiled_configurations.add(_kernel_key(name))
    return result


def run_kernel(name: str, eager: Callable, compiled: Callable, *args):
    """``eager(*args)``, or ``compiled(*args)`` (the same values, under ``torch.compile``,
    dynamic shapes, without gradients) where `kernel_compiles`: a part of the
    rasterizer, say. Traced (a caller's ``torch.compile``), the function ``compiled`` was
    made from: the caller's graph takes it in."""
    if tracing():
        return compiled.__wrapped__(*args)
    if kernel_compiles(name, args=args):
        return run_compiled(name, eager, compiled, *args)
    count_kernel_call(name, compiled, args)
    return eager(*args)


def run_stage(stage: torch.nn.Module, gbuffer: GBuffer, *, eager: Callable[[], Tensor],
              compile: bool | None = None, work: int | None = None) -> Tensor:
    """``stage(gbuffer)``, compiled or by calling ``eager()`` (the same result).

    Args:
        stage: a shading module taking a [`GBuffer`][torchphong.gbuffer.GBuffer].
        eager: how to run it eagerly (for example in tiles).
        compile: True or False to choose; None for the default policy (module docstring).
        work: the pixel-lights this stage will shade in all (a job's total), for the
            policy; None when unknown.
    """
    if tracing():  # inside a caller's compiled function: its graph takes the stage in
        return stage(gbuffer)
    if compile is None:
        compile = _want_compiled(stage, gbuffer, work) and not _lowered_from()
    if not compile or _compile_failure is not None:  # a compiler that failed is not tried again
        return eager()
    key = configuration(stage, gbuffer)
    _notice("the shading stage for this configuration", key)
    try:
        with _callers_threads():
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

    # A shared shininess is a float that the compiled code specialises to (its exact fast
    # paths); specialised from the start, it costs no second trace.
    with torch._dynamo.config.patch(cache_size_limit=MAX_CONFIGURATIONS, specialize_float=True):
        return _compiled_shade(stage, dense(gbuffer))
