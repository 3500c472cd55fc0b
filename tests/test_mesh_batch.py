"""A mesh batch from Python: normals that follow the vertices, views by extend, seams that stay
interior, checks when a batch is made, pinned memory."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import torchphong as tp
from torchphong._pinned import pinning_available
from torchphong.camera import Camera
from torchphong.mesh import Mesh, MeshBatch, average_vertex_normals
from torchphong.renderer import Renderer

DIRECTIONAL = [{"type": "directional", "direction": [-0.3, -0.5, -1], "color": 1}]


def sphere_batch(dtype=torch.float64) -> MeshBatch:
    mesh = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=2, radius=0.8))
    return MeshBatch.pack([[(mesh, {"kd": [0.8, 0.6, 0.4]})]]).to(dtype=dtype)


def faceted_box() -> Mesh:
    """A box whose faces have their own corners and the file's face normals (hard edges)."""
    box = trimesh.creation.box(extents=[1.0, 0.8, 0.6])
    corners = box.vertices[box.faces].reshape(-1, 3)
    normals = np.repeat(box.face_normals, 3, axis=0)
    faceted = trimesh.Trimesh(corners, np.arange(len(corners)).reshape(-1, 3), vertex_normals=normals, process=False)
    return Mesh.from_trimesh(faceted)


def rotation(axis: list[float], degrees: float) -> torch.Tensor:
    return torch.tensor(trimesh.transformations.rotation_matrix(math.radians(degrees), axis)[:3, :3])


def test_normals_follow_new_vertices_however_the_batch_is_remade():
    batch = sphere_batch()
    bumpy = batch.vertices * (1 + 0.2 * torch.rand(len(batch.vertices), 1, generator=torch.Generator().manual_seed(0),
                                                    dtype=torch.float64))
    expected = average_vertex_normals(bumpy, batch.faces)
    for moved in (batch.replace(vertices=bumpy), dataclasses.replace(batch, vertices=bumpy)):
        torch.testing.assert_close(moved.vertex_normals, expected, rtol=0, atol=1e-12)
    torch.testing.assert_close(batch.vertex_normals, average_vertex_normals(batch.vertices, batch.faces))


def test_a_directional_light_gives_the_vertices_a_gradient_through_their_normals():
    """Hard coverage has no gradient and a directional light none through positions: what
    reaches the vertices comes through the normals that follow them."""
    batch = sphere_batch()
    vertices = batch.vertices.clone().requires_grad_()
    renderer = Renderer(tp.load_lights(DIRECTIONAL))
    renderer(batch.replace(vertices=vertices), Camera.look_at([0, 0, 3.0]), 24, 24).sum().backward()
    assert vertices.grad.abs().sum() > 0


def test_a_files_normals_turn_exactly_with_a_rigid_motion_and_keep_their_hard_edges():
    mesh = faceted_box()
    assert mesh.normals_given
    batch = MeshBatch.pack([[(mesh, {"kd": 0.5})]])
    assert batch.vertex_normals is batch.rest_normals  # at rest: the file's, exactly
    turn = rotation([0.3, 1.0, 0.2], 70)
    moved = batch.replace(vertices=batch.vertices @ turn.T + torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64))
    torch.testing.assert_close(moved.vertex_normals, mesh.vertex_normals @ turn.T, rtol=0, atol=1e-12)
    stretched = batch.replace(vertices=batch.vertices * torch.tensor([2.0, 0.5, 1.3], dtype=torch.float64))
    torch.testing.assert_close(stretched.vertex_normals, mesh.vertex_normals, rtol=0, atol=1e-12)  # faces stay flat


def test_carried_normals_stay_unit_and_finite_under_any_deformation():
    mesh = faceted_box()
    batch = MeshBatch.pack([[(mesh, {"kd": 0.5})]])
    noise = torch.randn(batch.vertices.shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    vertices = (batch.vertices + 0.3 * noise).requires_grad_()
    normals = batch.replace(vertices=vertices).vertex_normals
    torch.testing.assert_close(normals.norm(dim=1), torch.ones(len(normals), dtype=torch.float64))
    normals.sum().backward()
    assert torch.isfinite(vertices.grad).all()


def test_extend_renders_every_view_as_alone_and_adds_the_gradients_of_its_copies():
    batch = sphere_batch()
    eyes = [[0.0, 0.0, 3.0], [2.0, 1.0, 2.0], [-2.5, 0.5, 1.0]]
    renderer = Renderer(tp.load_lights(DIRECTIONAL), antialias=True)
    vertices = batch.vertices.clone().requires_grad_()
    views = batch.replace(vertices=vertices).extend(3)
    assert views.batch_size == 3 and len(views.vertices) == 3 * len(batch.vertices)
    images = renderer(views, Camera.cat([Camera.look_at(eye) for eye in eyes]), 20, 20)
    images.sum().backward()
    together = vertices.grad.clone()
    alone_sum = torch.zeros_like(together)
    for k, eye in enumerate(eyes):
        vertices.grad = None
        alone = renderer(batch.replace(vertices=vertices), Camera.look_at(eye), 20, 20)
        torch.testing.assert_close(images[k : k + 1], alone, rtol=0, atol=1e-12)
        alone.sum().backward()
        alone_sum += vertices.grad
    torch.testing.assert_close(together, alone_sum)


def test_extend_keeps_each_image_of_a_batch_together():
    sphere, box = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=1)), faceted_box()
    batch = MeshBatch.pack([[(sphere, {"kd": 0.2})], [(box, {"kd": 0.9, "ks": 0.5, "shininess": 8})]])
    twice = batch.extend(2)
    expected = MeshBatch.pack([[(sphere, {"kd": 0.2})]] * 2 + [[(box, {"kd": 0.9, "ks": 0.5, "shininess": 8})]] * 2)
    for name in ("vertices", "faces", "vertex_batch", "face_batch", "welded", "vertex_normals"):
        assert torch.equal(getattr(twice, name), getattr(expected, name)), name
    assert twice.materials.keys() == expected.materials.keys()
    assert all(torch.equal(twice.materials[k], expected.materials[k]) for k in twice.materials)
    with pytest.raises(tp.InputError, match="count must be a positive integer"):
        batch.extend(0)


def split_along_a_seam(mesh: trimesh.Trimesh) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The faces on the ``x > 0`` side use copies of their vertices, as a UV seam splits
    them; returns the vertices, the faces and a red-or-blue colour per vertex."""
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces).copy()
    right = vertices[faces].mean(axis=1)[:, 0] > 0
    copies = np.unique(faces[right])
    index = np.arange(len(vertices))
    index[copies] = len(vertices) + np.arange(len(copies))
    faces[right] = index[faces[right]]
    split = np.vstack([vertices, vertices[copies]])
    colours = np.zeros((len(split), 3))
    colours[: len(vertices), 2] = 1.0
    colours[len(vertices):, 0] = 1.0
    return torch.tensor(split), torch.tensor(faces), torch.tensor(colours)


def test_a_seam_stays_interior_when_its_split_copies_drift_apart():
    """Split copies moved apart by 1e-9 (offsets per vertex, untied) still meet across the
    seam: the antialiased image away from the outline is the hard image, pixel for pixel,
    though the two sides' colours differ."""
    vertices, faces, colours = split_along_a_seam(trimesh.creation.icosphere(subdivisions=3, radius=0.8))
    batch = MeshBatch.pack([[(Mesh(vertices, faces), {"ka": 1.0})]])
    batch = batch.replace(materials={"ka": colours})
    drift = 1e-9 * torch.randn(vertices.shape, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    moved = batch.replace(vertices=vertices + drift)
    camera = Camera.look_at([0.0, 0.3, 3.0])
    lights = tp.load_lights([{"type": "ambient", "color": 1}])
    hard = Renderer(lights)(moved, camera, 48, 48)
    smooth = Renderer(lights, antialias=True)(moved, camera, 48, 48)
    covered = (hard.sum(dim=1, keepdim=True) > 0).double()
    interior = -torch.nn.functional.max_pool2d(-covered, 5, stride=1, padding=2) > 0.5  # 2 pixels in from the outline
    seam = interior & (hard[:, :1] > 0) & (torch.nn.functional.max_pool2d(hard[:, 2:], 3, stride=1, padding=1) > 0)
    assert seam.sum() > 10  # the seam crosses the interior
    assert torch.equal(smooth.masked_select(interior.expand_as(smooth)), hard.masked_select(interior.expand_as(hard)))


@pytest.mark.parametrize("change, message", [
    ({"vertices": torch.zeros(5, 2)}, r"vertices must be a floating tensor of shape \(V, 3\), got \(5, 2\)"),
    ({"faces": torch.zeros(4, 3)}, r"faces must be an integer tensor"),
    ({"vertex_batch": torch.zeros(3, dtype=torch.int64)}, r"vertex_batch must be .* \(V,\) = \(162,\), got \(3,\)"),
    ({"materials": {"kd": torch.zeros(161, 3, dtype=torch.float64)}}, r"materials\['kd'\] must be .* \(162, 3\)"),
    ({"materials": {"albedo": torch.zeros(162, 3, dtype=torch.float64)}}, r"unknown term 'albedo'"),
    ({"uv": torch.zeros(162, 3)}, r"uv must be .* \(V, 2\)"),
    ({"batch_size": -1}, r"batch_size must be a non-negative integer"),
    ({"welded": torch.zeros(162)}, r"welded must be an integer tensor"),
])
def test_a_batch_is_checked_when_made(change, message):
    batch = MeshBatch.pack([[(Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=2)), {"kd": 0.5})]])
    for make in (batch.replace, lambda **c: dataclasses.replace(batch, **c)):
        with pytest.raises(tp.InputError, match=message):
            make(**change)


def test_pinned_memory_where_an_accelerator_allows_it():
    """pin_memory() works on every machine; where pinning is available, DataLoader(pin_memory=True)
    hands over pinned batches, G-buffers and lights."""
    batch = sphere_batch(torch.float32)
    gbuffer = tp.sphere_gbuffer()
    lights = tp.load_lights(DIRECTIONAL)
    for value, tensors in ((batch.pin_memory(), lambda b: [b.vertices, b.faces, b.materials["kd"]]),
                           (gbuffer.pin_memory(), lambda g: list(g.fields().values())),
                           (lights.pin_memory(), lambda l: l.tensors())):
        assert all(t.is_pinned() == pinning_available() for t in tensors(value))
    torch.testing.assert_close(batch.pin_memory().vertices, batch.vertices)
    moved = gbuffer.to("cpu", non_blocking=True)
    assert torch.equal(moved.mask, gbuffer.mask)
    assert torch.equal(batch.to("cpu", non_blocking=True).vertices, batch.vertices)


def test_batched_look_at_equals_one_camera_per_view():
    eyes = torch.tensor([[0.0, 0.0, 3.0], [2.0, 1.0, 2.0], [-2.5, 0.5, 1.0]], dtype=torch.float64)
    targets = torch.tensor([[0.0, 0.1, 0.0], [0.2, 0.0, 0.0], [0.0, 0.0, -0.3]], dtype=torch.float64)
    fov = torch.tensor([30.0, 45.0, 60.0], dtype=torch.float64)
    batched = Camera.look_at(eyes, targets, fov_y=fov, near=0.1, far=20.0)
    alone = Camera.cat([Camera.look_at(eyes[k].tolist(), targets[k].tolist(), fov_y=float(fov[k]), near=0.1, far=20.0)
                        for k in range(3)])
    for field in dataclasses.fields(Camera):
        torch.testing.assert_close(getattr(batched, field.name), getattr(alone, field.name), rtol=0, atol=1e-15)
    shared_target = Camera.look_at(eyes)  # one target and up for every eye
    assert shared_target.view_from_world.shape == (3, 4, 4) and shared_target.clip_from_view.shape == (3, 4, 4)


def test_batched_look_at_is_differentiable_in_every_input():
    eyes = torch.tensor([[0.0, 0.5, 3.0], [2.0, 1.0, 2.0]], dtype=torch.float64, requires_grad=True)
    fov = torch.tensor([30.0, 50.0], dtype=torch.float64, requires_grad=True)
    target = torch.tensor([0.1, 0.0, 0.0], dtype=torch.float64, requires_grad=True)

    def matrices(eyes, fov, target):
        camera = Camera.look_at(eyes, target, fov_y=fov)
        return camera.clip_from_view @ camera.view_from_world

    assert torch.autograd.gradcheck(matrices, (eyes, fov, target))


@pytest.mark.parametrize("kwargs, message", [
    ({"eye": [[0.0, 0.0, 3.0]] * 2, "target": [[0.0, 0.0, 0.0]] * 3}, "do not broadcast"),
    ({"eye": [0.0, 3.0]}, r"camera.eye must be 3 numbers or \(N, 3\)"),
    ({"eye": [[0.0, 0.0, 3.0], [0.0, 0.0, 0.0]]}, "eye and target coincide"),
    ({"eye": [[0.0, 0.0, 3.0]] * 2, "fov_y": torch.tensor([30.0, 190.0])}, r"fov_y must be in \(0, 180\)"),
])
def test_batched_look_at_names_what_is_wrong(kwargs, message):
    with pytest.raises(tp.InputError, match=message):
        Camera.look_at(**kwargs)


GALLERY = Path(__file__).resolve().parents[1] / "examples" / "gallery"


def render_as_the_scene(meshes: MeshBatch, scene: tp.Scene) -> torch.Tensor:
    renderer = Renderer(scene.lights, shading=scene.shading, background=scene.background)
    return renderer(meshes, scene.camera, scene.height, scene.width)


def test_load_mesh_applies_the_files_materials_and_textures_as_a_scene_file_does():
    scene = tp.load_scene(GALLERY / "barrel.json")
    meshes = tp.load_mesh(GALLERY / "barrel.obj")
    assert meshes.vertices.dtype == torch.float32 and set(meshes.textures) == {"kd", "ks"}
    expected = tp.render(scene)
    assert torch.equal(render_as_the_scene(meshes, scene), expected)
    # The low-level path too: a term the material leaves out is the file's.
    packed = MeshBatch.pack([[(mesh, {}) for mesh in tp.mesh.load_mesh_file(GALLERY / "barrel.obj")]])
    assert torch.equal(render_as_the_scene(packed.to(dtype=torch.float32), scene), expected)


def test_load_mesh_overrides_are_explicit_and_checked():
    meshes = tp.load_mesh(GALLERY / "barrel.obj", material={"ks": 0.0, "kd": [0.5, 0.25, 0.125]})
    assert "ks" not in meshes.materials and "ks" not in meshes.textures  # no specular work at all
    assert meshes.materials["kd"][0].tolist() == [0.5, 0.25, 0.125]
    assert meshes.materials["ka"][0].tolist() == [1.0, 1.0, 1.0]  # the file's Ka stays
    with pytest.raises(tp.InputError, match="material.kd: coefficients must be in"):
        tp.load_mesh(GALLERY / "barrel.obj", material={"kd": 2.0})
    with pytest.raises(tp.InputError, match=r"material: unknown key .albedo. \(allowed: ka, kd, ke, ks, shininess\)"):
        tp.load_mesh(GALLERY / "barrel.obj", material={"albedo": 0.5})
    with pytest.raises(tp.InputError, match="does not exist"):
        tp.load_mesh(GALLERY / "missing.obj")


def test_load_mesh_of_a_trimesh_object_leaves_it_unchanged():
    box = trimesh.creation.box()
    split = trimesh.Trimesh(box.vertices[box.faces].reshape(-1, 3), np.arange(36).reshape(-1, 3), process=False)
    meshes = tp.load_mesh(split, material={"kd": 0.5}, dtype=torch.float64)
    assert len(split.vertices) == 36  # averaging merges a copy's duplicates, not the caller's mesh's
    assert len(meshes.vertices) == 8
    torch.testing.assert_close(meshes.vertex_normals.norm(dim=1), torch.ones(8, dtype=torch.float64))


def test_one_call_renders_n_views_with_their_gbuffers():
    meshes = tp.load_mesh(GALLERY / "barrel.obj")
    eyes = torch.tensor([[1.6, 1.1, 2.2], [-2.0, 1.0, 1.0], [0.5, 2.5, -1.5]])
    cameras = tp.Camera.look_at(eyes, [0.0, -0.05, 0.0], fov_y=40.0)
    scene = tp.load_scene(GALLERY / "barrel.json")
    renderer = tp.Renderer(scene.lights, antialias=True)
    images, gbuffer = renderer.with_gbuffer(meshes.extend(3), cameras, 32, 32)
    assert images.shape == (3, 3, 32, 32) and gbuffer.mask.shape == (3, 1, 32, 32)
    for k in range(3):
        alone = renderer(meshes, tp.Camera.look_at(eyes[k], [0.0, -0.05, 0.0], fov_y=40.0), 32, 32)
        torch.testing.assert_close(images[k : k + 1], alone, rtol=0, atol=1e-6)
    assert torch.equal(gbuffer.eye, cameras.eye.float())


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
@pytest.mark.parametrize("antialiased", [False, True], ids=["hard", "antialiased"])
def test_autocast_moves_no_edge(dtype, antialiased):
    """Projection, rasterization and the antialiasing geometry stay float32 under autocast:
    the image is float32's, coverage and edges alike."""
    meshes = tp.load_mesh(trimesh.creation.icosphere(subdivisions=3, radius=0.8),
                          material={"kd": 0.8, "ks": 0.3, "shininess": 10}).extend(2)
    cameras = Camera.look_at(torch.tensor([[0.3, 0.2, 3.0], [2.0, 1.0, 2.0]]))
    renderer = Renderer(tp.load_lights(DIRECTIONAL), antialias=antialiased)
    expected = renderer(meshes, cameras, 48, 48)
    with torch.autocast("cpu", dtype=dtype):
        image = renderer(meshes, cameras, 48, 48)
    assert torch.equal(image, expected)


def test_making_cameras_and_batches_imports_no_sympy():
    """torch.broadcast_shapes imports sympy on its first eager call (~1 s and 30 MB): cameras,
    batches and a render of them stay clear of it."""
    code = ("import sys, torch, trimesh, torchphong as tp\n"
            "meshes = tp.load_mesh(trimesh.creation.icosphere(subdivisions=1)).extend(2)\n"
            "cameras = tp.Camera.look_at(torch.tensor([[0.0, 0.0, 3.0], [3.0, 0.0, 0.0]]), fov_y=torch.tensor([30.0, 40.0]))\n"
            "tp.Renderer(tp.load_lights([{'type': 'ambient', 'color': 1}]), antialias=True)(meshes, cameras, 8, 8)\n"
            "print('sympy' in sys.modules)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                          env={**os.environ, "TORCHPHONG_COMPILE": "0"})
    assert done.stdout.strip() == "False"


def test_load_mesh_takes_a_transform_as_a_scene_file_does():
    shift = np.eye(4)
    shift[:3, 3] = [1.0, 2.0, 3.0]
    plain = tp.load_mesh(GALLERY / "barrel.obj", dtype=torch.float64)
    for given in (shift, torch.tensor(shift), shift.tolist()):
        moved = tp.load_mesh(GALLERY / "barrel.obj", transform=given, dtype=torch.float64)
        torch.testing.assert_close(moved.vertices, plain.vertices + torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    with pytest.raises(tp.InputError, match="transform: expected a 4x4 list of rows"):
        tp.load_mesh(GALLERY / "barrel.obj", transform=np.eye(3))
