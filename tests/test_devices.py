"""A render, its gradients and a relight on each accelerator (``cuda`` where there is one,
skipped where not), against the same on the CPU: the checks a GPU run starts with
(``examples/benchmarks/cuda_check.py`` runs them with its timings)."""

from __future__ import annotations

import pytest
import torch
import trimesh

import torchphong as tp

from .conftest import DEVICES

LIGHTS = [{"type": "ambient", "color": 0.05}, {"type": "point", "position": [1, 2, 3], "color": 1},
          {"type": "spot", "position": [-2, 2, 2], "direction": [1, -1, -1], "cutoff": 30, "exponent": 4,
           "color": 0.8}]
EYES = [[0.0, 0.5, 3.0], [3.0, 0.5, 0.3]]


@pytest.fixture(params=[device for device in DEVICES if device != "cpu"])
def device(request) -> str:
    """The devices other than the CPU, which is the reference here."""
    return request.param


def _render(device: str, antialias: bool, shading: str):
    """Two views of a slightly uneven icosphere on ``device``: the image, and the vertices'
    gradient of a loss of it (both on the CPU)."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    sphere.vertices *= 1 + 0.05 * torch.sin(torch.arange(len(sphere.vertices)) * 0.7).numpy()[:, None]
    meshes = tp.load_mesh(sphere, material={"kd": [0.7, 0.5, 0.3], "ks": 0.4, "shininess": 30}).to(device)
    vertices = meshes.vertices.clone().requires_grad_(True)
    renderer = tp.Renderer(tp.load_lights(LIGHTS), shading=shading, antialias=antialias).to(device)
    cameras = tp.Camera.look_at(torch.tensor(EYES, device=device))
    image = renderer(meshes.replace(vertices=vertices).extend(2), cameras, 48, 56)
    image.square().mean().backward()
    return image.detach().cpu(), vertices.grad.cpu()


@pytest.mark.parametrize("antialias", [False, True], ids=["hard", "antialiased"])
@pytest.mark.parametrize("shading", ["flat", "phong"])
def test_a_render_and_its_gradients_match_the_cpus(device, antialias, shading):
    image, grad = _render(device, antialias, shading)
    expected_image, expected_grad = _render("cpu", antialias, shading)
    torch.testing.assert_close(image, expected_image, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(grad, expected_grad, rtol=1e-4, atol=1e-6)


def test_a_relight_matches_the_cpus(device):
    gbuffer = tp.sphere_gbuffer(height=40, width=48, shininess=50.0)
    lights = tp.load_lights(LIGHTS)
    expected = tp.relight(gbuffer, lights, compile=False)
    got = tp.relight(gbuffer.to(device), lights.to(device), compile=False)
    assert got.device.type == torch.device(device).type
    torch.testing.assert_close(got.cpu(), expected, rtol=1e-5, atol=1e-6)
