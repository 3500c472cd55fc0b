"""The fit of examples/fit_multiview.py written with PyTorch3D, for a side-by-side comparison.

    python examples/fit_multiview_pytorch3d.py [--views 6] [--steps 200] [--size 96] [--quick]

The same barrel, views, start (squashed 0.9x, 0.96x), light and loss terms, rendered by
PyTorch3D's soft rasterizer (``SoftPhongShader`` and ``SoftSilhouetteShader``, the blur of
its mesh-fitting tutorial), fitting its own target images. Two differences PyTorch3D
imposes: its MTL reader does not take the ``map_Kd -s 1 1 1`` option, so the texture is
read here by hand; and a UV texture cannot be scaled per vertex, so the albedo learnt is
the texture map itself. Needs PyTorch3D (not a dependency of torchphong).
"""

from __future__ import annotations

import argparse
import math
import resource
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from pytorch3d import renderer as p3d
from pytorch3d.io import load_obj
from pytorch3d.loss import mesh_laplacian_smoothing
from pytorch3d.structures import Meshes

BARREL = Path(__file__).resolve().parent / "gallery" / "barrel.obj"
LIGHT = [2.5, 3.0, 2.5]
SIGMA = 1e-4  # the soft rasterizer's blur, as in PyTorch3D's mesh-fitting tutorial


def cameras(views: int) -> p3d.FoVPerspectiveCameras:
    turns = torch.arange(views, dtype=torch.float32) * (2 * math.pi / views)
    eyes = torch.stack([2.6 * torch.sin(turns), torch.full_like(turns, 0.95), 2.6 * torch.cos(turns)], dim=1)
    rotation, translation = p3d.look_at_view_transform(eye=eyes, at=((0.0, 0.0, 0.0),), up=((0.0, 1.0, 0.0),))
    return p3d.FoVPerspectiveCameras(R=rotation, T=translation, fov=40.0)


def renderers(camera, size: int, soft: bool = True):
    """Images (point light, Phong) and silhouettes, soft for fitting or hard for scoring."""
    blur, faces = (math.log(1 / 1e-4 - 1) * SIGMA, 50) if soft else (0.0, 1)
    settings = p3d.RasterizationSettings(image_size=size, blur_radius=blur, faces_per_pixel=faces, bin_size=0)
    rasterizer = p3d.MeshRasterizer(cameras=camera, raster_settings=settings)
    blend = p3d.BlendParams(sigma=SIGMA, gamma=1e-4, background_color=(0.0, 0.0, 0.0))
    images = p3d.MeshRenderer(rasterizer, p3d.SoftPhongShader(cameras=camera, blend_params=blend))
    silhouettes = p3d.MeshRenderer(rasterizer, p3d.SoftSilhouetteShader(blend_params=blend))
    return images, silhouettes


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=6)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--quick", action="store_true", help="3 views of 48x48, 60 steps (a smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.views, args.steps, args.size = 3, 60, 48
    vertices, faces, aux = load_obj(BARREL, load_textures=False)
    texels = np.asarray(Image.open(BARREL.parent / "barrel wood.png").convert("RGB"), dtype=np.float32) / 255.0
    camera = cameras(args.views)
    soft_images, soft_silhouettes = renderers(camera, args.size)
    _, hard_silhouettes = renderers(camera, args.size, soft=False)

    def meshes(positions: torch.Tensor, texture: torch.Tensor) -> Meshes:
        textures = p3d.TexturesUV(maps=texture[None], faces_uvs=[faces.textures_idx], verts_uvs=[aux.verts_uvs])
        return Meshes([positions], [faces.verts_idx], textures).extend(args.views)

    def render(mesh: Meshes, light: torch.Tensor):
        lights = p3d.PointLights(location=light[None], ambient_color=((0.1, 0.1, 0.1),),
                                 specular_color=((0.3, 0.3, 0.3),))
        return soft_images(mesh, lights=lights)[..., :3], soft_silhouettes(mesh)[..., 3]

    def iou(mesh: Meshes, target: torch.Tensor) -> float:
        mask = hard_silhouettes(mesh)[..., 3] > 0.5
        return float((mask & target).sum() / (mask | target).sum())

    with torch.no_grad():
        target_mesh = meshes(vertices, torch.from_numpy(texels))
        target, target_silhouettes = render(target_mesh, torch.tensor(LIGHT))
        target_hard = hard_silhouettes(target_mesh)[..., 3] > 0.5
    start = vertices * torch.tensor([0.9, 0.96, 0.9])
    offsets = torch.zeros_like(start, requires_grad=True)
    texture = torch.from_numpy(0.6 * texels).requires_grad_()
    light = torch.tensor([1.5, 3.5, 3.0], requires_grad=True)
    optimizer = torch.optim.Adam([{"params": [offsets], "lr": 0.005}, {"params": [texture], "lr": 0.02},
                                  {"params": [light], "lr": 0.05}])

    def losses() -> tuple[torch.Tensor, torch.Tensor]:
        mesh = meshes(start + offsets, texture.clamp(0, 1))
        images, silhouettes = render(mesh, light)
        image_error = torch.nn.functional.mse_loss(images, target)
        loss = image_error + torch.nn.functional.mse_loss(silhouettes, target_silhouettes)
        return loss + 0.5 * mesh_laplacian_smoothing(mesh, method="uniform"), image_error

    with torch.no_grad():
        before_error, before_iou = float(losses()[1]), iou(meshes(start, texture), target_hard)
    started = time.perf_counter()
    for _ in range(args.steps):
        loss, _ = losses()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    seconds = (time.perf_counter() - started) / args.steps
    with torch.no_grad():
        after_error, after_iou = float(losses()[1]), iou(meshes(start + offsets, texture.clamp(0, 1)), target_hard)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"PyTorch3D, {args.views} views of {args.size}x{args.size}, {args.steps} steps: image MSE "
          f"{before_error:.4f} -> {after_error:.5f}, silhouette IoU {before_iou:.3f} -> {after_iou:.3f}, "
          f"{seconds * 1e3:.0f} ms a step, peak memory {peak_mb:.0f} MB")
    return {"mse": (before_error, after_error), "iou": (before_iou, after_iou), "seconds_per_step": seconds,
            "peak_mb": peak_mb, "light": light.detach().tolist()}


if __name__ == "__main__":
    main()
