"""Misuse from Python ends in an InputError that names the argument and the shape or type
expected and given, never deep inside torch."""

from __future__ import annotations

import pytest
import torch
import trimesh

import torchphong as tp
from torchphong.camera import Camera
from torchphong.mesh import Mesh, MeshBatch
from torchphong.renderer import Renderer

LIGHTS = [{"type": "point", "position": [1, 2, 3], "color": 1}]


def small_gbuffer(**changes) -> tp.GBuffer:
    gbuffer = tp.sphere_gbuffer()
    return gbuffer.replace(**{name: value[:, :, :16, :16] for name, value in gbuffer.fields().items()
                              if name != "eye"}).replace(**changes)


@pytest.mark.parametrize("make, message", [
    (lambda g: g.replace(kd=g.kd[0].permute(1, 2, 0)),
     r"GBuffer.kd must be \(B, 3, H, W\), got \(16, 16, 3\) \(fields are channels first"),
    (lambda g: g.replace(normal=torch.zeros(1, 3, 8, 16)), r"GBuffer.normal is \(1, 3, 8, 16\), but position is 1 frames"),
    (lambda g: g.replace(eye=torch.zeros(3)), r"GBuffer.eye must be \(B, 3\), got \(3,\)"),
    (lambda g: g.replace(face_id=torch.zeros(1, 1, 16, 16)), r"GBuffer.face_id must be an integer tensor"),
    (lambda g: g.replace(position=[[0.0]]), r"GBuffer.position must be a tensor, got list"),
])
def test_a_gbuffer_is_checked_when_made(make, message):
    with pytest.raises(tp.InputError, match=message):
        make(small_gbuffer())


def test_a_boolean_mask_shades_as_its_float():
    gbuffer = small_gbuffer()
    lights = tp.load_lights(LIGHTS)
    boolean = gbuffer.replace(mask=gbuffer.mask > 0.5)
    assert boolean.mask.dtype == gbuffer.position.dtype
    assert torch.equal(tp.relight(boolean, lights), tp.relight(gbuffer, lights))


def test_lights_must_be_lights():
    with pytest.raises(tp.InputError, match="lights must be torchphong Lights, got list .*tp.load_lights"):
        tp.relight(small_gbuffer(), LIGHTS)
    with pytest.raises(tp.InputError, match="lights must be torchphong Lights, got str"):
        Renderer("lights.json")
    with pytest.raises(tp.InputError, match="lights must be torchphong Lights, got dict"):
        tp.PhongShading({"type": "ambient"})


def test_camera_fields_are_checked():
    camera = Camera.look_at([0.0, 0.0, 3.0])
    with pytest.raises(tp.InputError, match=r"Camera.view_from_world must be a floating tensor \(B, 4, 4\), got \(1, 3, 3\)"):
        Camera(camera.view_from_world[:, :3, :3], camera.clip_from_view, camera.eye, camera.near, camera.far)
    with pytest.raises(tp.InputError, match=r"got \(4, 4\) \(one camera is a batch of 1"):
        Camera(camera.view_from_world[0], camera.clip_from_view, camera.eye, camera.near, camera.far)
    with pytest.raises(tp.InputError, match="Camera.eye holds 2 cameras, view_from_world 1"):
        Camera(camera.view_from_world, camera.clip_from_view, camera.eye.repeat(2, 1), camera.near, camera.far)


def test_a_wrong_length_material_is_named_before_rendering():
    batch = MeshBatch.pack([[(Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=1)), {"ka": 0.5})]])
    with pytest.raises(tp.InputError, match=r"MeshBatch.materials\['ka'\] must be .*\(42, 3\), got \(41, 3\)"):
        batch.replace(materials={"ka": torch.ones(41, 3, dtype=torch.float64)})
