"""The renderer as one graph: a render and its loss trace under ``torch.compile(fullgraph=True)``
and ``torch.export`` with no graph break, their data-dependent steps being operators of
fixed output shapes (``torchphong::rasterize``, ``edge_neighbours``, ``outline_crossings``,
``blend_outlines``), and the traced render gives eager's values and gradients.

Compiled runs use the ``aot_eager`` backend (the graph capture and autograd of inductor,
without its code generation: a minute per test on two cores); the benchmarks page times
inductor.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch._dynamo
import trimesh
from torch import nn

import torchphong as tp
from torchphong import antialias as antialiasing
from torchphong import _numerics as numerics
from torchphong import raster, textures
from torchphong._numerics import reciprocal
from torchphong.textures import texture_images

GALLERY = Path(__file__).resolve().parents[1] / "examples" / "gallery"
SIZE = 20
LIGHTS = [{"type": "point", "position": [2, 2, 3], "color": 1}, {"type": "ambient", "color": 0.1}]


def views(count: int = 3) -> tp.Camera:
    turns = torch.arange(count, dtype=torch.float64) * (2 * torch.pi / count)
    return tp.Camera.look_at(torch.stack([3 * torch.sin(turns), torch.full_like(turns, 0.8),
                                          3 * torch.cos(turns)], dim=1))


class Fit(nn.Module):
    """Per-vertex offsets of a mesh seen from several views, as a fitting loop learns them."""

    def __init__(self, meshes: tp.MeshBatch, renderer: tp.Renderer, cameras: tp.Camera) -> None:
        super().__init__()
        self.meshes, self.renderer, self.cameras = meshes, renderer, cameras
        self.offsets = nn.Parameter(torch.zeros_like(meshes.vertices))

    def forward(self, target: torch.Tensor) -> torch.Tensor:
        """The mean squared error to ``target`` ``(B, 3, H, W)``, rendered at its size."""
        moved = self.meshes.replace(vertices=self.meshes.vertices + self.offsets[self.meshes.welded])
        return (self.renderer(moved, self.cameras, *target.shape[2:]) - target).square().mean()


def fit(antialias: bool, dtype=torch.float64, shading: str = "phong") -> tuple[Fit, torch.Tensor]:
    """A :class:`Fit` of an icosphere in 3 views, and its target: the mesh grown by 5%."""
    meshes = tp.load_mesh(trimesh.creation.icosphere(subdivisions=2), material={"kd": 0.8, "ks": 0.3,
                                                                                "shininess": 20})
    meshes = meshes.to(dtype=dtype).extend(3)
    renderer = tp.Renderer(tp.load_lights(LIGHTS, dtype=dtype), shading=shading, antialias=antialias)
    module = Fit(meshes, renderer, views())
    with torch.no_grad():
        target = module.renderer(meshes.replace(vertices=meshes.vertices * 1.05), module.cameras, SIZE, SIZE)
    return module, target


def loss_and_gradient(module: Fit, run, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    module.zero_grad()
    loss = run(target)
    loss.backward()
    return loss.detach(), module.offsets.grad.clone()


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
@pytest.mark.parametrize("antialias", [False, True], ids=["hard", "antialiased"])
def test_a_render_and_its_loss_have_no_graph_break(antialias, shading):
    module, target = fit(antialias, dtype=torch.float32, shading=shading)
    torch._dynamo.reset()
    explained = torch._dynamo.explain(module)(target)
    assert explained.graph_break_count == 0, [reason.reason for reason in explained.break_reasons]
    assert explained.graph_count == 1


@pytest.mark.parametrize("antialias", [False, True], ids=["hard", "antialiased"])
def test_the_compiled_loss_and_gradients_equal_eagers(antialias):
    """float64: values and gradients to 1e-12 relative (the traced render shades every
    pixel where eager shades the covered ones, and sums in another order)."""
    module, target = fit(antialias)
    eager = loss_and_gradient(module, module, target)
    torch._dynamo.reset()
    compiled = loss_and_gradient(module, torch.compile(module, fullgraph=True, backend="aot_eager"), target)
    assert eager[1].abs().max() > 0
    torch.testing.assert_close(compiled, eager, rtol=1e-12, atol=1e-12 * float(eager[1].abs().max()))


def test_a_textured_mesh_traces_to_eagers_image():
    barrel = tp.load_mesh(GALLERY / "barrel.obj").extend(2)
    renderer = tp.Renderer(tp.load_lights(LIGHTS), antialias=True)
    cameras = views(2)

    def render(vertices: torch.Tensor) -> torch.Tensor:
        return renderer(barrel.replace(vertices=vertices), cameras, 24, 24)

    torch._dynamo.reset()
    compiled = torch.compile(render, fullgraph=True, backend="aot_eager")(barrel.vertices)
    torch.testing.assert_close(compiled, render(barrel.vertices), rtol=1e-5, atol=1e-6)


def test_a_learned_texture_and_uvs_trace_to_eagers_gradients():
    """A floating texture and the UVs as parameters: the traced render's gradients to both
    (sampled at every pixel, a gather per channel) are eager's, in float64."""
    barrel = tp.load_mesh(GALLERY / "barrel.obj").to(dtype=torch.float64)
    (kd,), face_texture = barrel.textures["kd"]
    texture = textures.linear_texels(kd, torch.float64).requires_grad_()
    uv = barrel.uv.clone().requires_grad_()
    renderer = tp.Renderer(tp.load_lights(LIGHTS, dtype=torch.float64))
    cameras = views(2)

    def loss() -> torch.Tensor:
        learned = barrel.replace(uv=uv, textures={**barrel.textures, "kd": ([texture], face_texture)}).extend(2)
        return renderer(learned, cameras, 24, 24).square().sum()

    def gradients(run) -> tuple[torch.Tensor, ...]:
        return torch.autograd.grad(run(), (texture, uv))

    eager = gradients(loss)
    torch._dynamo.reset()
    traced = gradients(torch.compile(loss, fullgraph=True, backend="aot_eager"))
    for traced_gradient, eager_gradient in zip(traced, eager):
        scale = float(eager_gradient.abs().max())
        assert scale > 0
        torch.testing.assert_close(traced_gradient, eager_gradient, rtol=1e-12, atol=1e-12 * scale)


def test_steps_of_equal_shapes_compile_once_and_sizes_once_with_dynamic_shapes():
    module, target = fit(True, dtype=torch.float32)
    torch._dynamo.reset()
    compiled = torch.compile(module, fullgraph=True, backend="aot_eager", dynamic=True)
    loss_and_gradient(module, compiled, target)
    with torch.no_grad():
        bigger = module.renderer(module.meshes, module.cameras, SIZE + 8, SIZE + 8)
    with torch._dynamo.config.patch(error_on_recompile=True):
        loss_and_gradient(module, compiled, target)  # a step of the same shapes
        loss_and_gradient(module, compiled, bigger)  # another image size: the same graph


def test_a_module_that_renders_exports():
    module, target = fit(True, dtype=torch.float32)
    program = torch.export.export(module, (target,))
    with torch.no_grad():
        torch.testing.assert_close(program.module()(target), module(target))


def test_the_operators_schemas_fake_shapes_and_gradients():
    """``torch.library.opcheck``: each operator's schema, fake (meta) implementation and
    autograd registration agree with what it does, on a real rasterization."""
    module, target = fit(True)
    meshes, cameras = module.meshes, module.cameras.for_images(3)
    clip, depth = cameras.project(meshes.vertices, meshes.vertex_batch)
    raster_args = (clip, depth, meshes.faces, meshes.face_batch, cameras.near.double(), cameras.far.double(), 3,
                   SIZE, SIZE, False, 1 << 18, False, False)
    torch.library.opcheck(torch.ops.torchphong.rasterize.default, raster_args)
    fragments = tp.Renderer(tp.load_lights(LIGHTS)).fragments(meshes, cameras, SIZE, SIZE)
    x, y, in_front = antialiasing.screen_corners(clip, meshes.faces, SIZE, SIZE)
    winding = antialiasing.facing(x, y)
    planes = antialiasing.edge_planes(x, y, winding)
    neighbour_args = (clip, meshes.faces, meshes.welded)
    torch.library.opcheck(torch.ops.torchphong.edge_neighbours.default, neighbour_args)
    crossing_args = (fragments.face_id, fragments.depth, planes, x, y, in_front,
                     antialiasing.edge_neighbours(*neighbour_args), winding)
    torch.library.opcheck(torch.ops.torchphong.outline_crossings.default, crossing_args)
    front, other, crossed = torch.ops.torchphong.outline_crossings(*crossing_args)
    assert (crossed >= 0).sum() > 10 and len(crossed) == 3 * (SIZE * (SIZE - 1) * 2)
    image = torch.rand(3, 3, SIZE, SIZE, dtype=torch.float64, requires_grad=True)
    blend_args = (image, planes.detach().requires_grad_(), front, other, crossed)
    torch.library.opcheck(torch.ops.torchphong.blend_outlines.default, blend_args)
    values = meshes.vertices.detach().requires_grad_()
    interpolation_args = (values, meshes.faces, fragments.face_id, fragments.bary)
    grad = torch.rand(3, 3, SIZE, SIZE, dtype=torch.float64)
    torch.library.opcheck(torch.ops.torchphong.interpolate_backward.default, (grad, *interpolation_args[1:],
                                                                              len(values)))
    torch.library.opcheck(torch.ops.torchphong.interpolation_gradient.default, interpolation_args)
    torch.library.opcheck(torch.ops.torchphong.reciprocal_gradient.default,
                          (torch.rand(3, 1, 4, dtype=torch.float64, requires_grad=True) + 0.5,))
    torch.autograd.gradcheck(lambda image, planes: torch.ops.torchphong.blend_outlines(image, planes, front, other,
                                                                                       crossed), blend_args[:2],
                             fast_mode=True)


def test_the_traced_interpolation_and_reciprocals_gradients_are_eagers(monkeypatch):
    """Traced, the interpolation (every pixel forward, the covered pixels' operator backward)
    and the saturating reciprocal take their gradients from operators: gradcheck, and the
    reciprocal's gradient saturates where eager's does."""
    module, _ = fit(False)
    meshes, cameras = module.meshes, module.cameras
    fragments = tp.Renderer(tp.load_lights(LIGHTS)).fragments(meshes, cameras, SIZE, SIZE)
    values = meshes.vertices.detach().requires_grad_()
    x = torch.tensor([1e-300, 1e-200, 1e-3, 0.5, 4.0], dtype=torch.float64, requires_grad=True)
    eager = torch.autograd.grad(reciprocal(x).sum(), x)[0]
    for module_ in (raster, numerics):
        monkeypatch.setattr(module_, "tracing", lambda: True)
    torch.autograd.gradcheck(lambda values: raster.interpolate(values, meshes.faces, fragments), values,
                             fast_mode=True)
    traced = torch.autograd.grad(reciprocal(x).sum(), x)[0]
    assert torch.equal(traced, eager) and eager[0] == -torch.finfo(torch.float64).max
    torch.autograd.gradcheck(reciprocal, x[2:].detach().requires_grad_())


def test_a_compiled_step_holds_no_autograd_function():
    """torch's AOTAutograd cache keeps no graph holding an ``autograd.Function``: a step's
    graph has none, so a second process loads its compiled step instead of tracing it."""
    module, target = fit(True, dtype=torch.float32)
    targets = []

    def backend(graph, inputs):
        targets.extend(str(node.target) for node in graph.graph.nodes)
        return graph.forward

    torch._dynamo.reset()
    loss_and_gradient(module, torch.compile(module, fullgraph=True, backend=backend), target)
    assert {"torchphong.interpolation_gradient.default", "torchphong.reciprocal_gradient.default"} <= set(targets)
    assert not [target for target in targets if "autograd_function_apply" in target]


def test_traced_texture_and_interpolation_passes_meet_eagers(monkeypatch):
    """Traced, the textures are sampled and the vertex attributes interpolated at every
    pixel, in the graph (a gather per texture channel): the covered pixels hold eager's
    values bit for bit, the background 0."""
    barrel = tp.load_mesh(GALLERY / "barrel.obj").extend(2)
    fragments = tp.Renderer(tp.load_lights(LIGHTS)).fragments(barrel, views(2), 24, 24)
    terms = ["kd", "ks"]
    values = torch.cat([barrel.vertices, barrel.vertex_normals], dim=1)
    eager = texture_images(barrel.textures, terms, barrel.uv, barrel.faces, fragments)
    eager["values"] = raster.interpolate(values, barrel.faces, fragments)
    for module in (raster, textures):
        monkeypatch.setattr(module, "tracing", lambda: True)
    traced = texture_images(barrel.textures, terms, barrel.uv, barrel.faces, fragments)
    traced["values"] = raster.interpolate(values, barrel.faces, fragments)
    assert 0 < int(fragments.mask.sum()) < fragments.mask.numel()
    for name, image in eager.items():
        assert image[fragments.mask.expand_as(image)].abs().max() > 0
        assert torch.equal(traced[name], image), name


def test_every_operator_that_reads_on_the_host_is_kept_out_of_cuda_graphs():
    """An operator that reads sizes on the host, which a CUDA graph cannot capture, is
    tagged so that ``mode="reduce-overhead"`` leaves it out of its graphs; the two that only
    carry gradients read nothing there and stay in."""
    namespace = torch.ops.torchphong
    operators = [getattr(namespace, name).default for name in dir(namespace)
                 if isinstance(getattr(namespace, name, None), torch._ops.OpOverloadPacket)]
    assert {op.name() for op in operators} >= {"torchphong::rasterize", "torchphong::outline_crossings",
                                                "torchphong::interpolate_backward"}
    gradients_only = {"torchphong::interpolation_gradient", "torchphong::reciprocal_gradient"}  # no host reads
    assert all((torch.Tag.cudagraph_unsafe in op.tags) == (op.name() not in gradients_only) for op in operators)
