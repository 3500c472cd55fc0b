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
    monkeypatch.setattr(compiled, "_seen_configurations", set())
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


def test_a_configuration_that_comes_back_compiles_on_its_second_call(calls):
    side = int((compiled.REPEAT_MIN_WORK / 2) ** 0.5) + 1
    other = [{"type": "point", "position": [1, 2, 3], "color": 1}, {"type": "point", "position": [3, 2, 1],
                                                                     "color": 1}]
    tp.relight(_gbuffer(side), tp.load_lights(other))
    assert calls == []
    tp.relight(_gbuffer(side), tp.load_lights(other[::-1]))  # other values, same configuration
    assert len(calls) == 1
    for _ in range(3):
        tp.relight(_gbuffer(8), tp.load_lights(LIGHTS))  # tiny calls never compile
    assert len(calls) == 1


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


def test_kernels_compile_from_their_second_sizeable_call(calls, monkeypatch):
    """run_kernel: eager first, compiled from the second call of at least REPEAT_MIN_WORK
    elements (or the kernel's own ``min_work``); never with TORCHPHONG_COMPILE=0, always with =1; a failing compiler warns once."""
    ran = []
    eager = lambda x: ran.append("eager") or x  # noqa: E731
    fake = lambda x: ran.append("compiled") or x  # noqa: E731
    x = torch.zeros(3)
    big, small = compiled.REPEAT_MIN_WORK, compiled.REPEAT_MIN_WORK - 1
    for work in (big, small, big, small):
        compiled.run_kernel("k", eager, fake, x, work=work)
    assert ran == ["eager", "eager", "compiled", "compiled"]  # once compiled, it stays compiled
    ran.clear()
    for work in (100, 99, 100):  # a kernel whose eager form is slow per element says so
        compiled.run_kernel("slow", eager, fake, x, work=work, min_work=100)
    assert ran == ["eager", "eager", "compiled"]
    monkeypatch.setenv("TORCHPHONG_COMPILE", "0")
    ran.clear()
    compiled.run_kernel("k", eager, fake, x, work=big)
    monkeypatch.setenv("TORCHPHONG_COMPILE", "1")
    compiled.run_kernel("other", eager, fake, x, work=1)
    assert ran == ["eager", "compiled"]

    def broken(x):
        raise RuntimeError("no compiler")

    with pytest.warns(RuntimeWarning, match="no compiler"):
        assert compiled.run_kernel("third", eager, broken, x, work=1) is x
    assert compiled.run_kernel("other", eager, fake, x, work=1) is x and ran[-1] == "eager"  # not tried again


def test_one_frame_in_many_chunks_is_one_call_of_the_row_kernel(calls, monkeypatch):
    """A frame whose candidates take many chunks runs the row kernel eagerly throughout
    (its chunks are not a loop over frames, and a cold compilation costs seconds); the next
    such frame compiles it."""
    from torchphong import raster

    ran = []
    monkeypatch.setattr(raster, "_compiled_row_keys", lambda *args: ran.append("compiled") or raster._row_keys(*args))
    monkeypatch.setattr(raster, "TILED_MIN_PIXELS", 1 << 30)  # rows only
    clip = torch.tensor([[-1.0, -1.0, 0.0, 1.0], [3.0, -1.0, 0.0, 1.0], [-1.0, 3.0, 0.0, 1.0]], dtype=torch.float64)
    size = int(compiled.REPEAT_MIN_WORK ** 0.5) + 8  # the triangle covers the whole image
    options = dict(batch_size=1, height=size, width=size, near=torch.tensor([0.1]), far=torch.tensor([10.0]),
                   chunk_pixels=4 * size)
    first = raster.rasterize(clip, torch.ones(3), torch.tensor([[0, 1, 2]]), torch.tensor([0]), **options)
    assert ran == [] and bool(first.mask.all())
    second = raster.rasterize(clip, torch.ones(3), torch.tensor([[0, 1, 2]]), torch.tensor([0]), **options)
    assert len(ran) == -(-size // 4) and torch.equal(first.face_id, second.face_id)
