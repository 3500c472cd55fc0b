"""Shape from silhouettes through antialiased edges: deform an icosphere to match a few views.

    python examples/fit_shape.py [--views 4] [--steps 300] [--size 64] [--plot docs/fit_shape.png] [--quick]

The target is a capsule, tilted, seen from ``--views`` cameras around it; its silhouettes
(white under an ambient light, antialiased) are all the fit sees. An icosphere's vertices
move by per-vertex offsets, optimised by Adam on the mean squared difference of the
antialiased silhouettes of every view, rendered as one batch (one camera per image), with
a uniform-Laplacian regulariser that keeps the surface smooth. Only the antialiased
outline gives this loss a gradient: a hard silhouette would have none. It prints the
final intersection over union of the hard silhouettes, per view and in all.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch
import trimesh

import torchphong as tp
from torchphong.camera import Camera
from torchphong.mesh import Mesh, MeshBatch
from torchphong.renderer import Renderer

WHITE = {"ka": 1.0, "kd": 0.0}


def cameras(views: int) -> Camera:
    """``views`` cameras around the origin, 25 degrees above it, spread over half a turn."""
    eyes = [[3.0 * math.sin(math.pi * k / views), 1.4, 3.0 * math.cos(math.pi * k / views)] for k in range(views)]
    return Camera.cat([Camera.look_at(eye, fov_y=40.0) for eye in eyes])


def laplacian(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Each vertex minus the mean of its neighbours (the uniform Laplacian), ``(V, 3)``."""
    edges = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = torch.cat([edges, edges.flip(1)])
    total = torch.zeros_like(vertices).index_add(0, edges[:, 0], vertices[edges[:, 1]])
    count = torch.zeros(len(vertices), dtype=vertices.dtype).index_add(0, edges[:, 0], torch.ones(len(edges),
                                                                                                  dtype=vertices.dtype))
    return vertices - total / count[:, None]


def silhouettes(renderer: Renderer, mesh: Mesh, vertices: torch.Tensor, camera: Camera, size: int) -> torch.Tensor:
    """``(views, H, W)``: the mesh with ``vertices`` seen by every camera, one image each."""
    packed = MeshBatch.pack([[(mesh, WHITE)]]).to(dtype=vertices.dtype)
    return renderer(packed.replace(vertices=vertices).extend(len(camera.eye)), camera, size, size)[:, 0]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=4)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--plot", type=Path, help="the loss curve and the silhouettes before and after (matplotlib)")
    parser.add_argument("--quick", action="store_true", help="3 views of 32x32, 80 steps (a smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.views, args.steps, args.size = 3, 80, 32
    lights = tp.load_lights([{"type": "ambient", "color": 1}])
    smooth, hard = (Renderer(lights, antialias=a) for a in (True, False))
    camera = cameras(args.views)
    capsule = trimesh.creation.capsule(height=0.9, radius=0.45, count=[24, 24])
    capsule.apply_transform(trimesh.transformations.rotation_matrix(math.radians(50), [0.3, 0.2, 1.0]))
    target_mesh = Mesh.from_trimesh(capsule)
    with torch.no_grad():
        target = silhouettes(smooth, target_mesh, target_mesh.vertices, camera, args.size)
        target_hard = silhouettes(hard, target_mesh, target_mesh.vertices, camera, args.size) > 0.5
    sphere = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=3, radius=0.6))
    offsets = torch.zeros_like(sphere.vertices, requires_grad=True)
    optimizer = torch.optim.Adam([offsets], lr=0.01)
    losses, start = [], time.perf_counter()
    for _ in range(args.steps):
        vertices = sphere.vertices + offsets
        loss = torch.nn.functional.mse_loss(silhouettes(smooth, sphere, vertices, camera, args.size), target)
        loss = loss + 0.02 * laplacian(vertices, sphere.faces).square().sum(dim=1).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    seconds = time.perf_counter() - start
    with torch.no_grad():
        vertices = sphere.vertices + offsets
        fitted = silhouettes(hard, sphere, vertices, camera, args.size) > 0.5
        before = silhouettes(hard, sphere, sphere.vertices, camera, args.size) > 0.5
    iou = lambda a, b: float((a & b).sum() / (a | b).sum())  # noqa: E731
    per_view = [iou(fitted[k], target_hard[k]) for k in range(args.views)]
    result = {"iou": iou(fitted, target_hard), "iou_before": iou(before, target_hard), "per_view": per_view,
              "losses": losses, "seconds": seconds}
    print(f"shape from {args.views} silhouettes, {args.steps} steps at {args.size}x{args.size}: IoU "
          f"{result['iou_before']:.3f} -> {result['iou']:.3f} (per view {', '.join(f'{v:.3f}' for v in per_view)}), "
          f"{seconds:.1f} s")
    if args.plot:
        _plot(args.plot, losses, before, target_hard, fitted)
    return result


def _plot(path: Path, losses: list[float], before, target, fitted) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    views = len(target)
    figure, axes = plt.subplots(1, 1 + views, figsize=(2.6 * (1 + views), 2.8))
    axes[0].semilogy(losses)
    axes[0].set(xlabel="step", ylabel="loss", title="shape fit")
    for k, ax in enumerate(axes[1:]):
        rgb = torch.stack([target[k], fitted[k], before[k]], dim=-1).float()  # red target, green fit, blue start
        ax.imshow(rgb.numpy())
        ax.set(title=f"view {k}", xticks=[], yticks=[])
    figure.suptitle("red: target, green: fitted, blue: the starting sphere (yellow: target and fit; white: all three)",
                    fontsize=9)
    figure.tight_layout()
    figure.savefig(path, dpi=100)


if __name__ == "__main__":
    main()
