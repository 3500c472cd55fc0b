"""The default path's compile-or-not policy (``torchphong.compiled``), and that compiled
shading equals eager shading."""

from __future__ import annotations

import pytest
import torch

import torchphong as tp
from torchphong import compiled
from torchphong.relight import specialize

LIGHTS = [{"type": "point", "position": [1, 2, 3], "color": 1}, {"type": "directional", "direction": [0, 0, -1],
                                                                  "diffuse": 0.3}]


@pytest.fixture
def calls(monkeypatch):
    """Record compiled calls (running the stage eagerly, without compiling) and start with
    no compiled configurations, no failure and no environment setting."""
    record = []

    def fake_compiled(stage, gbuffer):
        record.append(compiled.configuration(stage, gbuffer))
        return stage(gbuffer)

    monkeypatch.setattr(compiled, "_compiled_shade", fake_compiled)
    monkeypatch.setattr(compiled, "_compiled_configurations", set())
    monkeypatch.setattr(compiled, "_announced", set())
    monkeypatch.setattr(compiled, "_compile_failure", None)
    monkeypatch.delenv("TORCHPHONG_COMPILE", raising=False)
    return record


def _gbuffer(size: int) -> tp.GBuffer:
    return tp.sphere_gbuffer(height=size, width=size, kd=(0.5,) * 3, ks=(0.5,) * 3, shininess=20.0,
                             dtype=torch.float32)


def test_small_calls_run_eagerly_and_big_ones_compiled(calls, monkeypatch):
    monkeypatch.setattr(compiled, "COMPILE_MIN_WORK", 1 << 14)
    lights = tp.load_lights(LIGHTS)  # 2 emitters
    tp.relight(_gbuffer(32), lights)
    assert calls == []
    side = int((compiled.COMPILE_MIN_WORK / 2) ** 0.5) + 1
    tp.relight(_gbuffer(side), lights)
    assert len(calls) == 1
    tp.relight(_gbuffer(32), tp.load_lights(LIGHTS))  # the same configuration: compiled already
    assert len(calls) == 2 and calls[0] == calls[1]


def test_a_configuration_that_comes_back_stays_eager(calls):
    """No surprise: a loop of calls too small to pay for a compilation never compiles."""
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


def test_compiled_shading_equals_eager():
    """Really compiled (inductor): every light kind, both conventions' fields, a shared shininess."""
    gbuffer = _gbuffer(24)
    lights = tp.load_lights([{"type": "ambient", "color": 0.1}, *LIGHTS,
                             {"type": "spot", "position": [0, 0, 3], "direction": [0, 0, -1], "cutoff": 30,
                              "exponent": 2, "color": 0.7}])
    with torch.no_grad():
        eager = tp.relight(gbuffer, lights, compile=False)
        fast = tp.relight(gbuffer, lights, compile=True)
    torch.testing.assert_close(fast, eager, rtol=1e-5, atol=1e-6)


def test_kernels_compile_only_on_request(calls, monkeypatch):
    """run_kernel: eager however often it is called; compiled with TORCHPHONG_COMPILE=1
    (announced once for all kernels), never with gradients; a failing compiler warns once."""
    ran = []
    eager = lambda x: ran.append("eager") or x  # noqa: E731
    fake = lambda x: ran.append("compiled") or x  # noqa: E731
    x = torch.zeros(3)
    for _ in range(3):
        compiled.run_kernel("k", eager, fake, x)
    assert ran == ["eager"] * 3
    ran.clear()
    monkeypatch.setenv("TORCHPHONG_COMPILE", "1")
    with pytest.warns(compiled.CompileNotice, match="the renderer's kernels"):
        compiled.run_kernel("k", eager, fake, x)
    compiled.run_kernel("other", eager, fake, x)
    compiled.run_kernel("k", eager, fake, x.clone().requires_grad_())
    assert ran == ["compiled", "compiled", "eager"]
    monkeypatch.setenv("TORCHPHONG_COMPILE", "0")
    compiled.run_kernel("k", eager, fake, x)
    assert ran[-1] == "eager"
    monkeypatch.setenv("TORCHPHONG_COMPILE", "1")

    def broken(x):
        raise RuntimeError("no compiler")

    with pytest.warns(RuntimeWarning, match="no compiler"):
        assert compiled.run_kernel("third", eager, broken, x) is x
    assert compiled.run_kernel("other", eager, fake, x) is x and ran[-1] == "eager"  # not tried again


def test_one_frame_in_many_chunks_runs_the_row_kernel_as_one_decision(calls, monkeypatch):
    """A frame whose candidates take many chunks runs the row kernel eagerly throughout by
    default, however many frames come; with TORCHPHONG_COMPILE=1, compiled in every chunk."""
    from torchphong import raster

    ran = []
    monkeypatch.setattr(raster, "_compiled_row_keys", lambda *args: ran.append("compiled") or raster._row_keys(*args))
    monkeypatch.setattr(raster, "TILED_MIN_PIXELS", 1 << 30)  # rows only
    clip = torch.tensor([[-1.0, -1.0, 0.0, 1.0], [3.0, -1.0, 0.0, 1.0], [-1.0, 3.0, 0.0, 1.0]], dtype=torch.float64)
    size = 264  # the triangle covers the whole image
    options = dict(batch_size=1, height=size, width=size, near=torch.tensor([0.1]), far=torch.tensor([10.0]),
                   chunk_pixels=4 * size)
    frames = [raster.rasterize(clip, torch.ones(3), torch.tensor([[0, 1, 2]]), torch.tensor([0]), **options)
              for _ in range(2)]
    assert ran == [] and bool(frames[0].mask.all())
    monkeypatch.setenv("TORCHPHONG_COMPILE", "1")
    with pytest.warns(compiled.CompileNotice):
        again = raster.rasterize(clip, torch.ones(3), torch.tensor([[0, 1, 2]]), torch.tensor([0]), **options)
    assert len(ran) == -(-size // 4) and torch.equal(frames[0].face_id, again.face_id)
