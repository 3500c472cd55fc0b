"""The default path's compile-or-not policy (``torchphong.compiled``), and that compiled
shading equals eager shading."""

from __future__ import annotations

import queue
import subprocess
import sys
import threading

import pytest
import torch
import trimesh

import torchphong as tp
from torchphong import compiled
from torchphong._threads import torch_threads
from torchphong.relight import specialize

LIGHTS = [{"type": "point", "position": [1, 2, 3], "color": 1}, {"type": "directional", "direction": [0, 0, -1],
                                                                  "diffuse": 0.3}]


@pytest.fixture
def calls(monkeypatch):
    """Record compiled calls (running the stage eagerly, without compiling), and the thread
    of each in ``.threads``; start with no compiled configurations, no work seen, no
    background compilation, no failure and no environment setting."""
    record = Calls()

    def fake_compiled(stage, gbuffer):
        record.append(compiled.configuration(stage, gbuffer))
        record.threads.append(threading.current_thread().name)
        return stage(gbuffer)

    monkeypatch.setattr(compiled, "_compiled_shade", fake_compiled)
    monkeypatch.setattr(compiled, "_compiled_configurations", set())
    monkeypatch.setattr(compiled, "_announced", set())
    monkeypatch.setattr(compiled, "_compile_failure", None)
    monkeypatch.setattr(compiled, "_seen", {})
    monkeypatch.setattr(compiled, "_background", {})
    monkeypatch.delenv("TORCHPHONG_COMPILE", raising=False)
    yield record
    compiled.wait_for_background()


class Calls(list):
    """Compiled calls' configurations, and in ``threads`` the thread each ran in."""

    def __init__(self) -> None:
        super().__init__()
        self.threads: list[str] = []


def _gbuffer(size: int) -> tp.GBuffer:
    return tp.sphere_gbuffer(height=size, width=size, kd=(0.5,) * 3, ks=(0.5,) * 3, shininess=20.0,
                             dtype=torch.float32)


def test_calls_that_keep_coming_compile_in_the_background(calls, monkeypatch):
    """A loop of calls runs eagerly until its configuration has shaded BACKGROUND_MIN_WORK
    pixel-lights; then it is compiled in the background (announced once, on a 2 x 2 copy),
    and calls run compiled once it is ready. No call compiles in the caller's thread, however
    big it is."""
    monkeypatch.setattr(compiled, "BACKGROUND_MIN_WORK", 3 * 32 * 32 * 2)
    lights = tp.load_lights(LIGHTS)  # 2 emitters
    for _ in range(2):
        tp.relight(_gbuffer(32), lights)
    compiled.wait_for_background()
    assert calls == []
    with pytest.warns(compiled.CompileNotice, match="compiling the shading stage"):
        tp.relight(_gbuffer(32), lights)  # the third reaches the threshold: eager itself
    compiled.wait_for_background()
    assert calls.threads == ["torchphong compiler"]
    image = tp.relight(_gbuffer(40), tp.load_lights(LIGHTS))  # other sizes, other light values: compiled
    assert calls.threads == ["torchphong compiler", "MainThread"] and calls[0] == calls[1]
    torch.testing.assert_close(image, tp.relight(_gbuffer(40), lights, compile=False))
    monkeypatch.setattr(compiled, "BACKGROUND_MIN_WORK", 1)
    tp.relight(_gbuffer(256), tp.load_lights(LIGHTS[:1]))  # a new configuration, a big call: eager
    compiled.wait_for_background()
    assert calls.threads.count("MainThread") == 1


def test_a_job_that_says_its_work_decides_once_by_all_of_it(calls, monkeypatch):
    """A declared job compiles (in the call) when its whole work pays back, else never: the
    same path for every frame, whatever came before."""
    monkeypatch.setattr(compiled, "BACKGROUND_MIN_WORK", 1)
    lights = tp.load_lights(LIGHTS)
    stage, gbuffer = specialize(tp.PhongShading(lights), _gbuffer(16))
    for _ in range(3):
        compiled.run_stage(stage, gbuffer, eager=lambda: stage(gbuffer), work=compiled.COMPILE_MIN_WORK - 1)
    compiled.wait_for_background()
    assert calls == []


def test_a_configuration_that_comes_back_stays_eager(calls, monkeypatch):
    """No surprise: a loop of calls too small to pay for a compilation never compiles (at the
    default threshold, which the suite otherwise puts out of reach)."""
    monkeypatch.setattr(compiled, "BACKGROUND_MIN_WORK", 1 << 25)
    other = [{"type": "point", "position": [1, 2, 3], "color": 1}, {"type": "point", "position": [3, 2, 1],
                                                                     "color": 1}]
    for lights in (other, other[::-1], other):
        tp.relight(_gbuffer(256), tp.load_lights(lights))
    assert calls == []


def test_a_first_compilation_is_announced_once(calls):
    lights, gbuffer = tp.load_lights(LIGHTS), _gbuffer(8)
    with pytest.warns(compiled.CompileNotice, match="compiling the shading stage .*TORCHPHONG_COMPILE=0"):
        tp.relight(gbuffer, lights, compile=True)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tp.relight(gbuffer, lights, compile=True)  # compiled already: nothing to say
    assert len(calls) == 2


def test_a_job_compiles_when_its_whole_work_is_big_enough(calls):
    lights = tp.load_lights(LIGHTS)
    stage, gbuffer = specialize(tp.PhongShading(lights), _gbuffer(256))
    for _ in range(3):  # a small job: eager throughout, though its configuration comes back
        compiled.run_stage(stage, gbuffer, eager=lambda: stage(gbuffer), work=compiled.COMPILE_MIN_WORK - 1)
    assert calls == []
    compiled.run_stage(stage, gbuffer, eager=lambda: stage(gbuffer), work=compiled.COMPILE_MIN_WORK)
    assert len(calls) == 1


def test_gradients_and_the_environment_decide(calls, monkeypatch):
    monkeypatch.setattr(compiled, "COMPILE_MIN_WORK", 1 << 14)
    lights = tp.load_lights(LIGHTS)
    big = int(compiled.COMPILE_MIN_WORK**0.5)
    gbuffer = _gbuffer(big)
    learned = gbuffer.replace(kd=gbuffer.kd.clone().requires_grad_())
    tp.relight(learned, lights)
    assert calls == []  # gradients wanted: eager
    monkeypatch.setenv("TORCHPHONG_COMPILE", "0")
    tp.relight(gbuffer, lights)
    assert calls == []
    monkeypatch.setenv("TORCHPHONG_COMPILE", "1")
    tp.relight(_gbuffer(8), lights)
    assert len(calls) == 1
    monkeypatch.setenv("TORCHPHONG_COMPILE", "yes")
    with pytest.raises(ValueError, match="TORCHPHONG_COMPILE must be 0 or 1, got 'yes'"):
        tp.relight(gbuffer, lights)


@pytest.mark.parametrize("learned", ["gbuffer field", "light parameter", "light buffer"])
def test_a_call_that_wants_gradients_never_compiles_by_default(calls, monkeypatch, learned):
    """Not with TORCHPHONG_COMPILE=1, not when its configuration was compiled before, not when
    the gradient is wanted by the stage's learned lights rather than the G-buffer."""
    gbuffer = _gbuffer(16)
    lights = tp.load_lights(LIGHTS)
    if learned == "gbuffer field":
        gbuffer = gbuffer.replace(kd=gbuffer.kd.clone().requires_grad_())
    elif learned == "light parameter":
        lights.point.learn("position")  # an nn.Parameter of the lights module
    else:
        lights.point.diffuse.requires_grad_()  # a buffer that wants its gradient
    assert tp.relight(gbuffer, lights).requires_grad
    tp.relight(gbuffer.detach(), tp.load_lights(LIGHTS), compile=True)  # this configuration, compiled
    assert len(calls) == 1
    for setting in ("", "1"):
        monkeypatch.setenv("TORCHPHONG_COMPILE", setting)
        image = tp.relight(gbuffer, lights)
        image.sum().backward()
        assert len(calls) == 1, setting  # eager, and its gradient flows
    with torch.no_grad():  # no gradient wanted: the compiled configuration again
        tp.relight(gbuffer, lights)
    assert len(calls) == 2


def test_a_failing_compiler_falls_back_once_with_a_warning(calls, monkeypatch):
    def broken(stage, gbuffer):
        raise RuntimeError("no C++ compiler found\nmore detail")

    monkeypatch.setattr(compiled, "_compiled_shade", broken)
    lights, gbuffer = tp.load_lights(LIGHTS), _gbuffer(12)
    with pytest.warns(RuntimeWarning, match="RuntimeError: no C.. compiler found"):
        image = tp.relight(gbuffer, lights, compile=True)
    torch.testing.assert_close(image, tp.relight(gbuffer, lights, compile=False))
    assert compiled._compile_failure is not None
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # eager from now on, even when asked to compile: no second warning
        tp.relight(gbuffer, lights)
        tp.relight(gbuffer, lights, compile=True)
    assert calls == []


#: Lights of every kind.
EVERY_KIND = [{"type": "ambient", "color": 0.1}, *LIGHTS,
              {"type": "spot", "position": [0, 0, 3], "direction": [0, 0, -1], "cutoff": 30, "exponent": 2,
               "color": 0.7}]


def test_compiled_shading_equals_eager():
    """Really compiled (inductor): every light kind, both conventions' fields, a shared shininess."""
    gbuffer = _gbuffer(24)
    lights = tp.load_lights(EVERY_KIND)
    with torch.no_grad():
        eager = tp.relight(gbuffer, lights, compile=False)
        fast = tp.relight(gbuffer, lights, compile=True)
    torch.testing.assert_close(fast, eager, rtol=1e-5, atol=1e-6)


def test_kernels_compile_in_the_background_or_on_request(calls, monkeypatch):
    """run_kernel: eager until its inputs have held BACKGROUND_MIN_ELEMENTS, then compiled in the
    background (one notice for all kernels) and run compiled once ready; with
    TORCHPHONG_COMPILE=1 compiled from the first call; never with gradients (which do not
    count either) nor with TORCHPHONG_COMPILE=0; a failing compiler warns once."""
    ran = []
    eager = lambda x: ran.append(("eager", threading.current_thread().name)) or x  # noqa: E731
    fake = lambda x: ran.append(("compiled", threading.current_thread().name)) or x  # noqa: E731
    x = torch.zeros(3)
    monkeypatch.setattr(compiled, "BACKGROUND_MIN_ELEMENTS", 9)  # three calls of x
    for _ in range(2):
        compiled.run_kernel("k", eager, fake, x)
    compiled.run_kernel("k", eager, fake, x.clone().requires_grad_())  # not counted
    assert [kind for kind, _ in ran] == ["eager"] * 3
    with pytest.warns(compiled.CompileNotice, match="the renderer's kernels"):
        compiled.run_kernel("k", eager, fake, x)  # the third counted call: eager, and compiling starts
    compiled.wait_for_background()  # the compiler's warm-up call may run before or after the eager one
    assert sorted(ran[-2:]) == [("compiled", "torchphong compiler"), ("eager", "MainThread")]
    compiled.run_kernel("k", eager, fake, x)
    assert ran[-1] == ("compiled", "MainThread")
    compiled.run_kernel("k", eager, fake, x.clone().requires_grad_())
    assert ran[-1] == ("eager", "MainThread")
    monkeypatch.setenv("TORCHPHONG_COMPILE", "0")
    for _ in range(5):
        compiled.run_kernel("zero", eager, fake, x)
    compiled.run_kernel("k", eager, fake, x)
    compiled.wait_for_background()
    assert [kind for kind, _ in ran[-6:]] == ["eager"] * 6
    monkeypatch.setenv("TORCHPHONG_COMPILE", "1")
    compiled.run_kernel("other", eager, fake, x)
    assert ran[-1] == ("compiled", "MainThread")

    def broken(x):
        raise RuntimeError("no compiler")

    with pytest.warns(RuntimeWarning, match="no compiler"):
        assert compiled.run_kernel("third", eager, broken, x) is x
    assert compiled.run_kernel("other", eager, fake, x) is x and ran[-1][0] == "eager"  # not tried again


def test_one_frame_in_many_chunks_runs_the_row_kernel_as_one_decision(calls, monkeypatch):
    """A frame whose candidates take many chunks runs the row kernel eagerly throughout by
    default (its chunks count towards compiling it in the background, which never runs in
    the frame's thread); with TORCHPHONG_COMPILE=1, compiled in every chunk."""
    from torchphong import raster

    ran = []
    monkeypatch.setattr(raster, "_compiled_row_keys", lambda *args: ran.append(threading.current_thread().name)
                        or raster._row_keys(*args))
    monkeypatch.setattr(raster, "TILED_MIN_PIXELS", 1 << 30)  # rows only
    monkeypatch.setattr(compiled, "BACKGROUND_MIN_ELEMENTS", 1)  # the first chunk starts it
    only_rows = compiled.in_background  # the frame's other kernels are not this test's: not compiled
    monkeypatch.setattr(compiled, "in_background", lambda key, *rest: key[:2] == ("kernel", "raster.rows")
                        and only_rows(key, *rest))
    clip = torch.tensor([[-1.0, -1.0, 0.0, 1.0], [3.0, -1.0, 0.0, 1.0], [-1.0, 3.0, 0.0, 1.0]], dtype=torch.float64)
    size = 264  # the triangle covers the whole image
    options = dict(batch_size=1, height=size, width=size, near=torch.tensor([0.1]), far=torch.tensor([10.0]),
                   chunk_pixels=4 * size)
    chunks = -(-size // 4)
    first = raster.rasterize(clip, torch.ones(3), torch.tensor([[0, 1, 2]]), torch.tensor([0]), **options)
    compiled.wait_for_background()
    assert "MainThread" not in ran and bool(first.mask.all()) and ran == ["torchphong compiler"]
    second = raster.rasterize(clip, torch.ones(3), torch.tensor([[0, 1, 2]]), torch.tensor([0]), **options)
    assert ran.count("MainThread") == chunks  # ready before it began: compiled in every chunk
    ran.clear()
    monkeypatch.setenv("TORCHPHONG_COMPILE", "1")
    monkeypatch.setattr(compiled, "_compiled_configurations", set())
    again = raster.rasterize(clip, torch.ones(3), torch.tensor([[0, 1, 2]]), torch.tensor([0]), **options)
    assert ran == ["MainThread"] * chunks
    assert torch.equal(first.face_id, again.face_id) and torch.equal(first.face_id, second.face_id)


def test_a_background_compilation_really_compiles_and_serves_every_size(monkeypatch):
    """Inductor, in the compiler thread, on the top rows of the frame: calls of other sizes and lights then
    run compiled, within compiled-vs-eager rounding of eager shading; a call in another grad
    mode is another configuration, eager until it has its own compiled code."""
    monkeypatch.setattr(compiled, "BACKGROUND_MIN_WORK", 1)
    monkeypatch.setattr(compiled, "_compiled_configurations", set())
    monkeypatch.setattr(compiled, "_announced", set())
    monkeypatch.setattr(compiled, "_seen", {})
    monkeypatch.setattr(compiled, "_background", {})
    monkeypatch.setattr(compiled, "_compile_failure", None)
    monkeypatch.delenv("TORCHPHONG_COMPILE", raising=False)
    lights = tp.load_lights(EVERY_KIND)  # what test_compiled_shading_equals_eager compiles: inductor's cache serves it
    with torch.no_grad():
        with pytest.warns(compiled.CompileNotice):
            tp.relight(_gbuffer(8), lights)
        compiled.wait_for_background()
        assert len(compiled._compiled_configurations) == 1
        other = tp.load_lights([{**light, "color": 0.5} for light in EVERY_KIND])  # other values, same kinds
        for size in (24, 37):
            torch.testing.assert_close(tp.relight(_gbuffer(size), other), tp.relight(_gbuffer(size), other,
                                                                                     compile=False),
                                       rtol=1e-5, atol=1e-6)
    with torch.inference_mode():
        key = compiled.configuration(specialize(tp.PhongShading(lights), _gbuffer(8))[0], _gbuffer(8))
        assert key not in compiled._compiled_configurations


@pytest.mark.parametrize("batch, height, width", [(1, 512, 512), (3, 40, 700), (1, 60, 50), (2, 1, 3)])
@pytest.mark.parametrize("threads", [1, 2, 16])
def test_the_background_example_holds_enough_pixels_for_every_thread(batch, height, width, threads):
    """compile_example: the top rows of every field (the eye whole) with at least
    PARALLEL_MIN_PIXELS per thread, or the whole frame where it holds fewer, and at least 2 x 2."""
    frame = tp.GBuffer.cat([tp.sphere_gbuffer(height=height, width=width, dtype=torch.float32)] * batch)
    with torch_threads(threads):
        example = compiled.compile_example(frame)
    _, _, rows, columns = example.mask.shape
    assert (rows, columns) == (min(height, max(rows, 2)), min(width, max(columns, 2)))
    assert batch * rows * columns >= min(compiled.PARALLEL_MIN_PIXELS * threads, batch * height * width)
    for name, value in example.fields().items():
        whole = getattr(frame, name)
        expected = whole if name == "eye" else whole[:, :, :rows, :columns]
        torch.testing.assert_close(value, expected, rtol=0, atol=0)
        assert value.is_contiguous()


PARALLEL_LOOPS = """
import torch, torch._inductor.config
from torch._inductor.utils import run_and_get_code
import torchphong as tp
from torchphong import compiled
torch.set_num_threads(2)
frame = tp.sphere_gbuffer(height=256, width=256, dtype=torch.float32)
doubled = torch.compile(lambda mask: mask * 2, dynamic=True)
doubled_on_a_corner = torch.compile(lambda mask: mask * 2, dynamic=True)  # its own code object and cache
with torch.no_grad(), torch._inductor.config.patch(fx_graph_cache=False):  # its own code, not a cached one
    _, code = run_and_get_code(doubled, compiled.compile_example(frame).mask)
    _, corner_code = run_and_get_code(doubled_on_a_corner, frame.mask[:, :, :2, :2].contiguous())
print(bool(code) and all("omp parallel" in source for source in code),
      bool(corner_code) and any("omp parallel" in source for source in corner_code))
"""


def test_loops_compiled_on_the_background_example_are_parallel(tmp_path):
    """inductor builds a loop serial for every size when its example holds too few elements
    per thread: on the example, a pixel loop is built for torch's 2 threads (on a 2 x 2
    corner it is not). In a process of its own: dynamo's state stays out of other tests."""
    done = subprocess.run([sys.executable, "-W", "ignore", "-c", PARALLEL_LOOPS], capture_output=True, text=True,
                          cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True", "False"]


def test_a_process_that_exits_while_compiling_ends_cleanly(tmp_path):
    """Exit during a background compilation: status 0 and nothing on stderr but the notice (a
    compiler stopped by the interpreter's exit would abort the process)."""
    script = ("import torchphong as tp\nfrom torchphong import compiled\ncompiled.BACKGROUND_MIN_WORK = 1\n"
              "tp.relight(tp.sphere_gbuffer(height=16, width=16), tp.load_lights([{'type': 'point', "
              "'position': [1, 2, 3], 'color': 1}]))\nprint('exiting')\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.strip() == "exiting"
    assert "failed" not in done.stderr and "terminate" not in done.stderr, done.stderr


def test_a_process_does_not_wait_at_exit_for_the_compilation_under_way(tmp_path):
    """A program that ends while a background compilation runs ends without it: the
    compilation is given up (one that never ends here), the compiler thread is gone before
    the interpreter finalises, and the exit status is the program's."""
    script = """
import atexit, threading, time
from torchphong import compiled
atexit.register(lambda: print("compiler alive at the end:", compiled._compiler.is_alive()))  # runs last
started = threading.Event()
def forever():
    started.set()
    while True:
        time.sleep(0.001)
compiled.in_background(("test", "forever"), "a compilation that never ends", forever)
started.wait()
print("exiting")
"""
    done = subprocess.run([sys.executable, "-W", "ignore", "-c", script], capture_output=True, text=True,
                          cwd=tmp_path, timeout=600)  # a hang guard only: the verdict is below
    assert done.returncode == 0, done.stderr
    assert done.stdout.split("\n")[:2] == ["exiting", "compiler alive at the end: False"]
    assert "Traceback" not in done.stderr and "Exception" not in done.stderr, done.stderr


def test_a_background_compilation_leaves_other_threads_calls_eager(calls):
    """torch's compiling flag is one for the process: while torchphong compiles in its
    background thread, a call in another thread still checks its data and takes the eager
    path (here: bad face indices are the input error, a shared shininess is a number)."""
    from torchphong._tracing import tracing
    from torchphong.shading import known_shininess

    compiling, release = threading.Event(), threading.Event()
    seen_by_the_compiler = []

    def hold_a_compile_session():
        with torch.compiler._compile_session_context():  # what torch.compile sets while it compiles
            seen_by_the_compiler.append(tracing())
            compiling.set()
            release.wait()

    compiled.in_background(("test", "session"), "a held compile session", hold_a_compile_session)
    compiling.wait()
    try:
        assert torch.compiler.is_compiling()  # the flag, as every thread reads it
        assert not tracing()
        assert known_shininess({"shininess": torch.full((4, 1), 20.0)}) == 20.0
        with pytest.raises(tp.InputError, match="indices must be in"):
            tp.mesh.Mesh(torch.zeros(3, 3), torch.tensor([[0, 1, 3]]))
    finally:
        release.set()
        compiled.wait_for_background()
    assert seen_by_the_compiler == [True]
    assert not torch.compiler.is_compiling()


def test_a_background_compilation_is_for_the_callers_threads(calls, monkeypatch):
    """Compiled code is built for a number of torch threads (and recompiled, in the calling
    thread, for another): a background compilation runs with the caller's count, and a
    kernel compiled for one count runs eagerly, and is compiled again, for another."""
    ran = []
    before = torch.get_num_threads()
    monkeypatch.setattr(compiled, "BACKGROUND_MIN_ELEMENTS", 1)
    x = torch.zeros(3)
    try:
        torch.set_num_threads(1)
        compiled.run_kernel("k", lambda x: x, lambda x: ran.append(torch.get_num_threads()) or x, x)
        compiled.wait_for_background()
        assert ran == [1]  # not the new thread's own default
        assert compiled.kernel_compiles("k")
        torch.set_num_threads(2)
        assert not compiled.kernel_compiles("k")
        compiled.run_kernel("k", lambda x: x, lambda x: ran.append(torch.get_num_threads()) or x, x)
        compiled.wait_for_background()
        assert ran == [1, 2] and compiled.kernel_compiles("k")
    finally:
        torch.set_num_threads(before)


def test_a_compilation_keeps_its_threads_while_the_caller_changes_its_own(monkeypatch):
    """A compiler thread's count is its own even where the caller sets another before the
    compiler first asks (torch sets a thread's count, on its first use, to the count last set
    anywhere): else compiled code and its guards are built for the caller's lowered count, and
    the caller's first compiled call compiles again, in the caller's thread."""
    asked, changed, seen = threading.Event(), threading.Event(), []

    def compile_once():
        asked.set()
        changed.wait()
        seen.append(torch.get_num_threads())

    monkeypatch.setattr(compiled, "_queue", queue.Queue())
    monkeypatch.setattr(compiled, "_compiled_configurations", set())
    compiled._queue.put("the job")  # _compile_one marks it done
    compiler = threading.Thread(target=compiled._compile_one, args=(("test",), "a test", compile_once,
                                                                    (False, False, 2)))
    with torch_threads(2):
        compiler.start()
        asked.wait()
        with torch_threads(1):
            changed.set()
            compiler.join()
    assert seen == [2]
    assert ("test",) in compiled._compiled_configurations


def test_calls_share_the_cores_with_a_background_compilation(calls, monkeypatch):
    """While a compilation is under way, calls compute with one torch thread fewer, count
    their work for the caller's own thread count, and run no compiled code (built for the
    caller's count, its guards would not hold); after it, the caller's count is back."""
    before = torch.get_num_threads()
    monkeypatch.setattr(compiled, "_queue", queue.Queue())
    try:
        torch.set_num_threads(2)
        key = compiled._kernel_key("k")
        monkeypatch.setattr(compiled, "_compiled_configurations", {key})
        with compiled.sharing_cores():  # nothing compiling: nothing changes
            assert torch.get_num_threads() == 2 and compiled.kernel_compiles("k")
        compiled._queue.put("a compilation under way")
        with compiled.sharing_cores():
            assert torch.get_num_threads() == 1
            assert compiled._thread_state()[2] == 2 and compiled._kernel_key("k") == key
            assert not compiled.kernel_compiles("k")
            with compiled._callers_threads():  # what a compiled call asked for runs with
                assert torch.get_num_threads() == 2
            assert torch.get_num_threads() == 1
        compiled._queue.get()
        compiled._queue.task_done()  # the compilation done: the caller's count again
        with compiled.sharing_cores():
            assert torch.get_num_threads() == 2 and compiled.kernel_compiles("k")
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("layout", ["channels last", "broadcast along a row"])
def test_a_background_compilation_serves_frames_laid_out_as_its_own_without_recompiling(calls, monkeypatch, layout):
    """Compiled code is specialised to its inputs' layout: the 2 x 2 example a stage is
    compiled on, and every compiled call, get dense fields, so calls on a frame laid out
    otherwise (as the renderer may hand one over) run compiled without a compilation of
    their own."""
    frame = _gbuffer(16)
    if layout == "channels last":
        frame = frame.replace(**{name: getattr(frame, name).permute(0, 2, 3, 1).contiguous().permute(0, 3, 1, 2)
                                 for name in ("position", "normal")})
    else:
        frame = frame.replace(kd=frame.kd[:, :, :, :1].expand_as(frame.kd))
    lights = tp.load_lights([{"type": "point", "position": [1, 2, 3], "color": 1}])
    monkeypatch.setattr(compiled, "BACKGROUND_MIN_WORK", 1)
    monkeypatch.setattr(compiled, "_compiled_shade", compiled.compile_lazily(compiled._shade, fullgraph=True,
                                                                             dynamic=True))  # really compiled
    with torch.inference_mode():
        stage = tp.PhongShading(lights)
        eager = stage(frame)
        with pytest.warns(compiled.CompileNotice):
            compiled.run_stage(stage, frame, eager=lambda: stage(frame))
        compiled.wait_for_background()
        with torch._dynamo.config.patch(error_on_recompile=True):
            fast = compiled.run_stage(stage, frame, eager=lambda: pytest.fail("ran eagerly"))
        assert compiled._compiled_configurations == {compiled.configuration(stage, frame)}
    torch.testing.assert_close(fast, eager, rtol=1e-5, atol=1e-6)


def test_a_background_compilation_serves_frames_of_other_shapes_without_recompiling(calls, monkeypatch):
    """A frame 8 wide makes an 8 x 8 example here: compiled code that took its height and
    width for equal would fail its guard on the frame itself (and on any frame of other
    sizes) and compile again in the caller's thread."""
    monkeypatch.setattr(compiled, "BACKGROUND_MIN_WORK", 1)
    monkeypatch.setattr(compiled, "PARALLEL_MIN_PIXELS", 64)
    monkeypatch.setattr(compiled, "_compiled_shade", compiled.compile_lazily(compiled._shade, fullgraph=True,
                                                                             dynamic=True))  # really compiled
    lights = tp.load_lights([{"type": "point", "position": [1, 2, 3], "color": 1}])
    with torch.inference_mode(), torch_threads(1):  # every frame made here: of inference tensors
        frame = tp.sphere_gbuffer(height=12, width=8, kd=(0.5,) * 3, dtype=torch.float32)
        stage = tp.PhongShading(lights)
        assert compiled.compile_example(frame).mask.shape[2:] == (8, 8)
        with pytest.warns(compiled.CompileNotice):
            compiled.run_stage(stage, frame, eager=lambda: stage(frame))
        compiled.wait_for_background()
        with torch._dynamo.config.patch(error_on_recompile=True):
            for height, width in ((12, 8), (5, 9)):
                other = tp.sphere_gbuffer(height=height, width=width, kd=(0.5,) * 3, dtype=torch.float32)
                fast = compiled.run_stage(stage, other, eager=lambda: pytest.fail("ran eagerly"))
                torch.testing.assert_close(fast, stage(other), rtol=1e-5, atol=1e-6)


def test_the_renderers_kernels_serve_images_of_other_shapes_without_recompiling(monkeypatch):
    """The kernels compiled in the background on a square image's calls serve a wider one:
    its height and width, equal in the calls they were compiled on, are not assumed equal."""
    monkeypatch.setattr(compiled, "BACKGROUND_MIN_ELEMENTS", 1)
    monkeypatch.setattr(compiled, "_compiled_configurations", set())
    monkeypatch.setattr(compiled, "_background", {})
    monkeypatch.setattr(compiled, "_seen", {})
    monkeypatch.setattr(compiled, "_compile_failure", None)
    monkeypatch.delenv("TORCHPHONG_COMPILE", raising=False)
    meshes = tp.MeshBatch.pack([[(tp.Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=1)),
                                  {"kd": [0.8, 0.3, 0.2]})]]).to(dtype=torch.float32)
    renderer = tp.Renderer(tp.load_lights(LIGHTS))
    square = tp.Camera.look_at([0, 0, 3], [0, 0, 0], [0, 1, 0], aspect=1.0)
    wide = tp.Camera.look_at([0, 0, 3], [0, 0, 0], [0, 1, 0], aspect=24 / 12)
    with torch.inference_mode():
        for _ in range(2):  # the kernels that a frame asks for late are queued on its second
            renderer(meshes, square, 16, 16)
            compiled.wait_for_background()
        assert sum(key[0] == "kernel" for key in compiled._compiled_configurations) >= 5
        with torch._dynamo.config.patch(error_on_recompile=True):
            image = renderer(meshes, wide, 12, 24)
        assert compiled._compile_failure is None  # a recompilation would have failed, and run eagerly
        monkeypatch.setenv("TORCHPHONG_COMPILE", "0")
        torch.testing.assert_close(image, renderer(meshes, wide, 12, 24), rtol=1e-5, atol=1e-6)


def test_duck_sizing_is_off_within_a_compiled_call_in_its_own_thread_only():
    """torch's setting is per thread: a background compilation's leaves the caller's own
    compilations as they were, and each call puts back what it found."""
    import torch.fx.experimental._config as shapes

    before = shapes.use_duck_shape
    entered, leave, seen_there = threading.Event(), threading.Event(), []

    def compiling():
        with compiled._without_duck_sizing():
            seen_there.append(shapes.use_duck_shape)
            entered.set()
            leave.wait()

    other = threading.Thread(target=compiling)
    other.start()
    entered.wait()
    assert shapes.use_duck_shape == before  # the other thread's call is under way
    with compiled._without_duck_sizing():
        assert shapes.use_duck_shape is False
    assert shapes.use_duck_shape == before
    leave.set()
    other.join()
    assert seen_there == [False]


def test_inference_tensors_are_a_configuration_of_their_own():
    """dynamo guards on each tensor's dispatch keys: a frame of inference tensors is not
    served by code compiled for ordinary ones (nor the other way), so it is another
    configuration, compiled in the background, not again in the caller's thread."""
    stage = tp.PhongShading(tp.load_lights([{"type": "point", "position": [1, 2, 3], "color": 1}]))
    ordinary = _gbuffer(4)
    with torch.inference_mode():
        made_in_inference_mode = _gbuffer(4)
        assert compiled.configuration(stage, ordinary) != compiled.configuration(stage, made_in_inference_mode)


def test_empty_inputs_never_compile(monkeypatch):
    """Inductor cannot lower some kernels for size 0 (an empty scene): those calls run eagerly,
    so they never turn the compiler off for the rest of the process."""
    monkeypatch.setenv("TORCHPHONG_COMPILE", "1")
    assert compiled.kernel_compiles("raster.interpolate", args=(torch.ones(4, 3), torch.zeros(2, 3, dtype=torch.int64)))
    assert not compiled.kernel_compiles("raster.interpolate", args=(torch.ones(0, 3), torch.zeros(0, 3, dtype=torch.int64)))
