"""torchphong in a training loop: the patterns users write trace under
``torch.compile(fullgraph=True)`` and ``torch.export`` with no graph breaks, G-buffers and
lights batch through a DataLoader, and bad lights are named when they are made.

Graph breaks are counted with ``torch._dynamo.explain``; compiled runs use the
``aot_eager`` backend (the same graph capture and autograd as inductor, without its code
generation, which would cost a minute per test on two cores).
"""

from __future__ import annotations

import runpy
import warnings

import numpy as np
import pytest
import torch
import torch._dynamo
from torch import nn
from torch.utils.data import DataLoader, default_collate

import torchphong as tp
from torchphong.lights import NoIntensityWarning

SIZE = 12


def frame(seed: int = 0, size: int = SIZE) -> tp.GBuffer:
    g = torch.Generator().manual_seed(seed)
    return tp.sphere_gbuffer(height=size, width=size, ka=tuple(torch.rand(3, generator=g).tolist()),
                             kd=tuple(torch.rand(3, generator=g).tolist()), ks=(0.4,) * 3, shininess=12.0)


def graph_breaks(function, *args) -> int:
    torch._dynamo.reset()
    return torch._dynamo.explain(function)(*args).graph_break_count


def compiled_equals_eager(module: nn.Module, *args) -> None:
    """fullgraph compilation gives eager's values and gradients."""
    torch._dynamo.reset()
    eager = module(*args)
    eager.square().sum().backward()
    expected = {name: p.grad.clone() for name, p in module.named_parameters()}
    module.zero_grad()
    compiled = torch.compile(module, fullgraph=True, backend="aot_eager")(*args)
    compiled.square().sum().backward()
    torch.testing.assert_close(compiled, eager, rtol=1e-5, atol=1e-6)
    for name, p in module.named_parameters():
        torch.testing.assert_close(p.grad, expected[name], rtol=1e-4, atol=1e-6, msg=name)


class LightsFromParameters(nn.Module):
    """Learnable point lights and a per-pixel kd, the Lights built inside forward."""

    def __init__(self, batch: int = 1) -> None:
        super().__init__()
        self.position = nn.Parameter(torch.tensor([[[2.0, 2.0, 3.0], [-2.0, 1.0, 2.0]]]).repeat(batch, 1, 1))
        self.color = nn.Parameter(torch.tensor([[[0.8, 0.7, 0.6], [0.3, 0.4, 0.5]]]))
        self.ambient = nn.Parameter(torch.full((1, 1, 3), 0.1))
        self.kd = nn.Parameter(torch.full((1, 3, SIZE, SIZE), 0.5))

    def forward(self, gbuffer: tp.GBuffer) -> torch.Tensor:
        lights = tp.Lights(ambient=tp.AmbientLights(self.ambient),
                           point=tp.PointLights(self.position, diffuse=self.color, specular=self.color))
        return tp.relight(gbuffer.replace(kd=self.kd.expand(gbuffer.batch_size, -1, -1, -1)), lights)


class LearnedLightsModule(nn.Module):
    """A module holding learnable Lights (LightGroup.learn) and the shading module."""

    def __init__(self) -> None:
        super().__init__()
        lights = tp.load_lights([{"type": "spot", "position": [0, 2, 3], "direction": [0, -0.5, -1], "cutoff": 40,
                                  "exponent": 4, "color": 1}, {"type": "directional", "direction": [1, -1, -1],
                                                               "diffuse": 0.4}], dtype=torch.float32)
        lights.spot.learn("position", "diffuse")
        lights.directional.learn("direction")
        self.shade = tp.PhongShading(lights)

    def forward(self, gbuffer: tp.GBuffer) -> torch.Tensor:
        return self.shade(gbuffer)


def test_lights_built_from_parameters_in_forward_trace_whole():
    module, gbuffer = LightsFromParameters(), frame()
    assert graph_breaks(module, gbuffer) == 0
    compiled_equals_eager(module, gbuffer)


def test_a_module_with_learned_lights_traces_whole():
    module, gbuffer = LearnedLightsModule(), frame()
    assert graph_breaks(module, gbuffer) == 0
    compiled_equals_eager(module, gbuffer)


def test_relight_of_batched_per_sample_lights_inside_a_compiled_function():
    """Lights batched by the DataLoader's collate, passed in; relight inside the function."""
    gbuffer = tp.GBuffer.cat([frame(0), frame(1), frame(2)])
    lights = default_collate([tp.load_lights([{"type": "point", "position": [x, 2, 3], "color": 1}],
                                             dtype=torch.float32) for x in (-1.0, 0.0, 1.0)])

    def shade(gbuffer, lights, gain):
        return tp.relight(gbuffer, lights) * gain

    gain = torch.tensor(2.0, requires_grad=True)
    assert graph_breaks(shade, gbuffer, lights, gain) == 0
    expected = shade(gbuffer, lights, gain)
    torch._dynamo.reset()
    got = torch.compile(shade, fullgraph=True, backend="aot_eager")(gbuffer, lights, gain)
    torch.testing.assert_close(got, expected)
    for b in range(3):  # element b lit by its own light
        torch.testing.assert_close(got[b:b + 1], tp.relight(gbuffer.replace(
            **{n: v[b:b + 1] for n, v in gbuffer.fields().items()}), lights[b]) * gain)


def test_a_compiled_training_step_learns_as_the_eager_one():
    """The loss compiled whole (forward, shading, loss); backward and the optimiser step
    outside, as a training loop runs them. Step by step it is the eager loss, and it falls."""
    gbuffer = frame()
    target = LightsFromParameters()(gbuffer).detach() * 0.5

    def run(compiled: bool) -> list[float]:
        torch.manual_seed(0)
        module = LightsFromParameters()
        optimizer = torch.optim.Adam(module.parameters(), lr=0.05)

        def loss(gbuffer):
            return torch.nn.functional.mse_loss(module(gbuffer), target)

        if compiled:
            assert graph_breaks(loss, gbuffer) == 0
            torch._dynamo.reset()
            loss = torch.compile(loss, fullgraph=True, backend="aot_eager")
        losses = []
        for _ in range(10):
            value = loss(gbuffer)
            optimizer.zero_grad()
            value.backward()
            optimizer.step()
            losses.append(value.item())
        return losses

    eager, compiled = run(False), run(True)
    np.testing.assert_allclose(compiled, eager, rtol=1e-4)
    assert compiled[-1] < 0.5 * compiled[0]


def test_export_of_lights_built_in_forward_with_dynamic_shapes():
    module = LightsFromParameters()
    example = tp.GBuffer.cat([frame(0), frame(1)])
    spec = example.dynamic_shapes(size=False)  # the per-pixel kd parameter fixes the image size
    program = torch.export.export(module, (example,), dynamic_shapes=(spec,))
    bigger = tp.GBuffer.cat([frame(2)] * 5)
    torch.testing.assert_close(program.module()(bigger), module(bigger))


def test_dynamic_shapes_follow_the_gbuffer_fields():
    shade = tp.PhongShading(tp.load_lights([{"type": "point", "position": [0, 2, 3], "color": 1}]))
    example = tp.GBuffer.cat([frame(0), frame(1)])
    spec = example.dynamic_shapes()
    assert len(spec) == len(example.fields()) and spec[list(example.fields()).index("eye")].keys() == {0}
    program = torch.export.export(shade, (example,), dynamic_shapes=(spec,))
    other = tp.GBuffer.cat([frame(3, size=7)] * 3)
    torch.testing.assert_close(program.module()(other), shade(other))
    with pytest.raises(tp.InputError, match="at least 2 along each dynamic axis.*batch"):
        frame().dynamic_shapes()
    without_batch = frame().dynamic_shapes(batch=False)
    assert all(0 not in axes for axes in without_batch if axes) and without_batch[0].keys() == {2, 3}


def test_default_collate_batches_gbuffers_and_lights():
    lights = [tp.load_lights([{"type": "point", "position": [x, 2, 3], "color": 1},
                              {"type": "ambient", "color": 0.1}]) for x in (0.0, 1.0)]
    gbuffer, batched = default_collate([(frame(0), lights[0]), (frame(1), lights[1])])
    assert gbuffer.batch_size == 2 and batched.point.position[:, 0, 0].tolist() == [0.0, 1.0]
    assert tp.collate([{"g": frame(0)}, {"g": frame(1)}])["g"].batch_size == 2
    torch.testing.assert_close(tp.relight(gbuffer, batched)[1:], tp.relight(frame(1), lights[1]))


def test_dataset_over_a_folder_with_random_variants(tmp_path):
    for i in range(3):
        frame(i).save(tmp_path / f"f{i}.npz")
    spec = [{"type": "point", "position": [{"uniform": [-2, 2]}, 2, 3], "color": 1}]
    random = tp.RandomLights(spec, count=2, seed=7)
    dataset = tp.GBufferDataset(tmp_path, lights=random)
    assert len(dataset) == 6
    # Item k is frame k // 2 under its variant k % 2, what the relight job draws for that
    # frame; negative indices count back. Frames and variants all differ, so a swap shows.
    frames = [tp.load_gbuffer(tmp_path / f"f{i}.npz") for i in range(3)]
    drawn = {(i, k): random.lights(f"f{i}", k).point.position for i in range(3) for k in range(2)}
    assert len({tuple(p.flatten().tolist()) for p in drawn.values()}) == 6
    assert len({tuple(f.kd[0, :, 6, 6].tolist()) for f in frames}) == 3
    for index in range(-6, 6):
        gbuffer, lights = dataset[index]
        frame_index, variant = divmod(index % 6, 2)
        assert torch.equal(lights.point.position, drawn[frame_index, variant]), index
        for name, value in frames[frame_index].fields().items():
            assert torch.equal(getattr(gbuffer, name), value), (index, name)
    for index in (6, -7):
        with pytest.raises(IndexError, match=f"index {index} out of range for 6 items"):
            dataset[index]
    loader = DataLoader(dataset, batch_size=4, num_workers=2)
    batches = list(loader)
    assert [b[0].batch_size for b in batches] == [4, 2] and batches[0][1].point.position.shape == (4, 1, 3)
    assert len(tp.GBufferDataset([tmp_path / "f0.npz"])) == 1
    (tmp_path / "empty").mkdir()
    with pytest.raises(tp.InputError, match="no .npz or .exr frames"):
        tp.GBufferDataset(tmp_path / "empty")
    with pytest.raises(tp.InputError, match="no such file or folder"):
        tp.GBufferDataset(tmp_path / "missing")


def test_dataset_items_in_the_dtype_asked_for_and_fixed_lights(tmp_path):
    for i in range(2):
        frame(i).save(tmp_path / f"f{i}.npz")
    lights = tp.load_lights([{"type": "point", "position": [1, 2, 3], "color": 1}])
    stored = tp.load_gbuffer(tmp_path / "f1.npz")
    for dtype in (None, torch.float64, torch.float16):
        gbuffer, given = tp.GBufferDataset(tmp_path, lights=lights, dtype=dtype)[1]
        assert given is lights
        for name, value in gbuffer.fields().items():
            expected = torch.int64 if name == "face_id" else dtype or torch.float32
            assert value.dtype == expected, (dtype, name)
            torch.testing.assert_close(value, getattr(stored, name).to(expected), rtol=1e-3, atol=1e-3)
    assert isinstance(tp.GBufferDataset(tmp_path)[0], tp.GBuffer)  # no lights: the G-buffer alone


def test_lights_are_checked_when_made():
    with pytest.raises(tp.InputError, match=r"PointLights.position must have shape \(B, L, 3\), got \(1, 1, 4\)"):
        tp.PointLights(torch.zeros(1, 1, 4), diffuse=torch.ones(1, 1, 3))
    with pytest.raises(tp.InputError, match=r"PointLights: batch sizes disagree: position has shape \(2, 1, 3\) but "
                                            r"diffuse has \(3, 1, 3\)"):
        tp.PointLights(torch.zeros(2, 1, 3), diffuse=torch.ones(3, 1, 3))
    with pytest.raises(tp.InputError, match=r"lights: batch sizes disagree: directional.direction .*point.position"):
        tp.Lights(point=tp.PointLights(torch.zeros(2, 1, 3), diffuse=torch.ones(2, 1, 3)),
                  directional=tp.DirectionalLights(torch.zeros(3, 1, 3), diffuse=torch.ones(3, 1, 3)))
    with pytest.warns(NoIntensityWarning, match="PointLights has no ambient, diffuse or specular"):
        tp.PointLights(torch.zeros(1, 1, 3))
    with pytest.warns(NoIntensityWarning, match=r"lights\[1\] \(point light\) has none of color"):
        tp.load_lights([{"type": "ambient", "color": 0.1}, {"type": "point", "position": [0, 1, 2]}])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tp.load_lights([{"type": "point", "position": [0, 1, 2], "color": 0}])  # said, though zero: no warning


def test_lights_index_by_batch_element():
    lights = tp.Lights(point=tp.PointLights(torch.rand(4, 2, 3), diffuse=torch.ones(1, 2, 3)),
                       ambient=tp.AmbientLights(torch.rand(4, 1, 3)))
    one, some = lights[2], lights[1:3]
    assert one.point.position.shape == (1, 2, 3) and torch.equal(one.point.position, lights.point.position[2:3])
    assert torch.equal(some.ambient.color, lights.ambient.color[1:3]) and some.point.diffuse.shape == (1, 2, 3)
    assert torch.equal(lights[-1].point.position, lights.point.position[3:])
    with pytest.raises(tp.InputError, match="int or a slice"):
        lights["a"]


def test_small_things():
    vertices = torch.tensor([[-1.0, -1, 0], [1, -1, 0], [0, 1, 0]], dtype=torch.float64)
    mesh = tp.mesh.Mesh(vertices, torch.tensor([[0, 1, 2]]))  # normals computed
    assert mesh.vertex_normals.tolist() == [[0.0, 0.0, 1.0]] * 3
    with pytest.raises(tp.InputError, match=r"Mesh.faces: indices must be in \[0, 3\)"):
        tp.mesh.Mesh(vertices, torch.tensor([[0, 1, 3]]))
    camera = tp.camera.Camera.look_at([0, 0, 3])  # square image, looking at the origin, y up
    batch = tp.mesh.MeshBatch.pack([[(mesh, {"kd": 1.0})]])
    fragments = tp.renderer.rasterize_meshes(batch, camera, 8, 8)
    assert fragments.bary.dtype == torch.float64 and fragments.depth.dtype == torch.float64
    half = tp.renderer.rasterize_meshes(batch.to(dtype=torch.float32), camera, 8, 8)
    assert half.bary.dtype == torch.float32
    torch.testing.assert_close(half.bary, fragments.bary.float())


def test_training_example_quick():
    results = runpy.run_path("examples/train_relighting.py")["main"](["--quick", "--backend", "aot_eager",
                                                                       "--workers", "1"])
    assert set(results) == {"eager", "compiled"}
    np.testing.assert_allclose(results["compiled"]["losses"], results["eager"]["losses"], rtol=1e-4)
