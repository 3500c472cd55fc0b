"""Multi-view inverse rendering of a textured mesh: its shape, its albedo and a light, from 6 views.

    python examples/fit_multiview.py [--views 6] [--steps 200] [--size 96] [--quick]

The target is the textured barrel of examples/gallery (an OBJ with its MTL and textures,
split along its UV seams), rendered antialiased from ``--views`` cameras around it under a
point light. The fit starts from the barrel squashed (its radius 0.9x, its height 0.96x),
a grey albedo and the light moved, and optimises with Adam, in one batched render per step:

- an offset per *welded* vertex (``offsets[meshes.welded]``), so the copies of a vertex
  along a seam move together and the seams stay interior;
- a per-vertex albedo factor (it multiplies the file's texture);
- the light's position.

The loss is the mean squared difference of the antialiased images and of the antialiased
silhouettes, plus a uniform-Laplacian regulariser. It prints the image error and the
hard silhouettes' intersection over union before and after, the time per step and the
process's peak memory. The views, the truth, the start, the optimiser and the report are
examples/_multiview.py's, shared with the same fit in PyTorch3D.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

import torchphong as tp

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the examples folder, for _multiview
from _multiview import (BARREL, FOV_Y, LIGHT, SMOOTHNESS, SQUASH, START_ALBEDO, START_LIGHT,  # noqa: E402
                        adam, arguments, eyes, fit, iou, report)

WHITE = tp.load_lights([{"type": "ambient", "color": 1}])


def point_light(position: torch.Tensor) -> tp.Lights:
    """An ambient term and a point light at ``position`` ``(3,)`` (gradients reach it)."""
    return tp.Lights(ambient=tp.AmbientLights(torch.full((1, 1, 3), 0.1)),
                     point=tp.PointLights(position.view(1, 1, 3), diffuse=torch.ones(1, 1, 3),
                                          specular=torch.full((1, 1, 3), 0.3)))


def laplacian(vertices: torch.Tensor, faces: torch.Tensor, welded: torch.Tensor) -> torch.Tensor:
    """``(V, 3)`` each welded vertex minus the mean of its neighbours (split copies as one)."""
    faces = welded[faces]
    edges = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = torch.cat([edges, edges.flip(1)])
    total = torch.zeros_like(vertices).index_add(0, edges[:, 0], vertices[edges[:, 1]])
    count = torch.zeros(len(vertices), dtype=vertices.dtype).index_add(0, edges[:, 0], torch.ones(len(edges)))
    return (vertices - total / count.clamp_min(1)[:, None])[count > 0]


def render(meshes: tp.MeshBatch, camera: tp.Camera, light: torch.Tensor, size: int, antialias: bool = True):
    """``(views, 3, H, W)`` images and ``(views, H, W)`` silhouettes of ``meshes`` (one image)."""
    views = meshes.extend(len(camera.eye))
    images = tp.Renderer(point_light(light), antialias=antialias)(views, camera, size, size)
    silhouettes = tp.Renderer(WHITE, antialias=antialias)(views.replace(materials={"ka": torch.ones_like(
        views.vertices)}, textures={}, uv=None), camera, size, size)[:, 0]
    return images, silhouettes


def main(argv: list[str] | None = None) -> dict:
    args = arguments(argv, __doc__.splitlines()[0])
    target_mesh = tp.load_mesh(BARREL)
    camera = tp.Camera.look_at(eyes(args.views), fov_y=FOV_Y)
    with torch.no_grad():
        target, target_silhouettes = render(target_mesh, camera, torch.tensor(LIGHT), args.size)
        _, target_hard = render(target_mesh, camera, torch.tensor(LIGHT), args.size, antialias=False)
    start = target_mesh.replace(vertices=target_mesh.vertices * torch.tensor(SQUASH))
    offsets = torch.zeros_like(start.vertices, requires_grad=True)  # one row per vertex; only welded rows are used
    albedo = torch.full_like(start.vertices, START_ALBEDO, requires_grad=True)
    light = torch.tensor(START_LIGHT, requires_grad=True)

    def fitted() -> tp.MeshBatch:
        vertices = start.vertices + offsets[start.welded]  # the copies along a seam move together
        return start.replace(vertices=vertices, materials=dict(start.materials, kd=albedo.clamp(0, 1)))

    def losses() -> tuple[torch.Tensor, torch.Tensor]:
        meshes = fitted()
        images, silhouettes = render(meshes, camera, light, args.size)
        image_error = torch.nn.functional.mse_loss(images, target)
        loss = image_error + torch.nn.functional.mse_loss(silhouettes, target_silhouettes)
        smooth = laplacian(meshes.vertices, meshes.faces, meshes.welded).square().sum(dim=1).mean()
        return loss + SMOOTHNESS * smooth, image_error

    def hard_iou(meshes: tp.MeshBatch) -> float:
        return iou(render(meshes, camera, light, args.size, antialias=False)[1] > 0.5, target_hard > 0.5)

    with torch.no_grad():
        before = float(losses()[1]), hard_iou(start)
    history, seconds = fit(losses, adam(offsets, albedo, light), args.steps)
    with torch.no_grad():
        after = float(losses()[1]), hard_iou(fitted())
    result = report("torchphong", args, (before[0], after[0]), (before[1], after[1]), seconds, light)
    return {**result, "losses": history}


if __name__ == "__main__":
    main()
