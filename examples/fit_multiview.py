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
process's peak memory.
"""

from __future__ import annotations

import argparse
import math
import resource
import time
from pathlib import Path

import torch

import torchphong as tp

BARREL = Path(__file__).resolve().parent / "gallery" / "barrel.obj"
LIGHT = [2.5, 3.0, 2.5]
WHITE = tp.load_lights([{"type": "ambient", "color": 1}])


def cameras(views: int) -> tp.Camera:
    """``views`` cameras around the barrel, 20 degrees above it."""
    turns = torch.arange(views, dtype=torch.float64) * (2 * math.pi / views)
    eyes = torch.stack([2.6 * torch.sin(turns), torch.full_like(turns, 0.95), 2.6 * torch.cos(turns)], dim=1)
    return tp.Camera.look_at(eyes, fov_y=40.0)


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


def iou(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a & b).sum() / (a | b).sum())


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=6)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--quick", action="store_true", help="3 views of 48x48, 60 steps (a smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.views, args.steps, args.size = 3, 60, 48
    target_mesh = tp.load_mesh(BARREL)
    camera = cameras(args.views)
    with torch.no_grad():
        target, target_silhouettes = render(target_mesh, camera, torch.tensor(LIGHT), args.size)
        _, target_hard = render(target_mesh, camera, torch.tensor(LIGHT), args.size, antialias=False)
    squash = torch.tensor([0.9, 0.96, 0.9])
    start = target_mesh.replace(vertices=target_mesh.vertices * squash)
    offsets = torch.zeros_like(start.vertices, requires_grad=True)  # one row per vertex; only welded rows are used
    albedo = torch.full_like(start.vertices, 0.6, requires_grad=True)
    light = torch.tensor([1.5, 3.5, 3.0], requires_grad=True)
    optimizer = torch.optim.Adam([{"params": [offsets], "lr": 0.005}, {"params": [albedo], "lr": 0.02},
                                  {"params": [light], "lr": 0.05}])

    def fitted() -> tp.MeshBatch:
        vertices = start.vertices + offsets[start.welded]  # the copies along a seam move together
        return start.replace(vertices=vertices, materials=dict(start.materials, kd=albedo.clamp(0, 1)))

    def losses() -> tuple[torch.Tensor, torch.Tensor]:
        meshes = fitted()
        images, silhouettes = render(meshes, camera, light, args.size)
        image_error = torch.nn.functional.mse_loss(images, target)
        loss = image_error + torch.nn.functional.mse_loss(silhouettes, target_silhouettes)
        smooth = laplacian(meshes.vertices, meshes.faces, meshes.welded).square().sum(dim=1).mean()
        return loss + 0.5 * smooth, image_error

    with torch.no_grad():
        before_error = float(losses()[1])
        before_iou = iou(render(start, camera, light, args.size, antialias=False)[1] > 0.5, target_hard > 0.5)
    history, started = [], time.perf_counter()
    for _ in range(args.steps):
        loss, _ = losses()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        history.append(loss.item())
    seconds = (time.perf_counter() - started) / args.steps
    with torch.no_grad():
        after_error = float(losses()[1])
        after_iou = iou(render(fitted(), camera, light, args.size, antialias=False)[1] > 0.5, target_hard > 0.5)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    result = {"mse": (before_error, after_error), "iou": (before_iou, after_iou), "seconds_per_step": seconds,
              "peak_mb": peak_mb, "light": light.detach().tolist(), "losses": history}
    print(f"{args.views} views of {args.size}x{args.size}, {args.steps} steps: image MSE {before_error:.4f} -> "
          f"{after_error:.5f}, silhouette IoU {before_iou:.3f} -> {after_iou:.3f}, {seconds * 1e3:.0f} ms a step, "
          f"peak memory {peak_mb:.0f} MB; light at {', '.join(f'{x:.2f}' for x in result['light'])} "
          f"(truth {', '.join(f'{x:.2f}' for x in LIGHT)})")
    return result


if __name__ == "__main__":
    main()
