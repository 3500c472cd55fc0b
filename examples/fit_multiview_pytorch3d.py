"""The fit of examples/fit_multiview.py written with PyTorch3D, for a side-by-side comparison.

    python examples/fit_multiview_pytorch3d.py [--views 6] [--steps 200] [--size 96] [--quick]

The same barrel, views, start, light, loss terms and optimiser (examples/_multiview.py),
rendered by PyTorch3D's soft rasterizer (``SoftPhongShader`` and ``SoftSilhouetteShader``,
the blur of its mesh-fitting tutorial), fitting its own target images. Two differences PyTorch3D
imposes: its MTL reader does not take the ``map_Kd -s 1 1 1`` option, so the texture is
read here by hand; and a UV texture cannot be scaled per vertex, so the albedo learnt is
the texture map itself. Needs PyTorch3D (not a dependency of torchphong).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from pytorch3d import renderer as p3d
from pytorch3d.io import load_obj
from pytorch3d.loss import mesh_laplacian_smoothing
from pytorch3d.structures import Meshes

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the examples folder, for _multiview
from _multiview import (BARREL, FOV_Y, LIGHT, SMOOTHNESS, SQUASH, START_ALBEDO, START_LIGHT,  # noqa: E402
                        adam, arguments, eyes, fit, iou, report)

SIGMA = 1e-4  # the soft rasterizer's blur, as in PyTorch3D's mesh-fitting tutorial


def cameras(views: int) -> p3d.FoVPerspectiveCameras:
    rotation, translation = p3d.look_at_view_transform(eye=eyes(views).float(), at=((0.0, 0.0, 0.0),),
                                                       up=((0.0, 1.0, 0.0),))
    return p3d.FoVPerspectiveCameras(R=rotation, T=translation, fov=FOV_Y)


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
    args = arguments(argv, __doc__.splitlines()[0])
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

    with torch.no_grad():
        target_mesh = meshes(vertices, torch.from_numpy(texels))
        target, target_silhouettes = render(target_mesh, torch.tensor(LIGHT))
        target_hard = hard_silhouettes(target_mesh)[..., 3] > 0.5
    start = vertices * torch.tensor(SQUASH)
    offsets = torch.zeros_like(start, requires_grad=True)
    texture = torch.from_numpy(START_ALBEDO * texels).requires_grad_()
    light = torch.tensor(START_LIGHT, requires_grad=True)

    def losses() -> tuple[torch.Tensor, torch.Tensor]:
        mesh = meshes(start + offsets, texture.clamp(0, 1))
        images, silhouettes = render(mesh, light)
        image_error = torch.nn.functional.mse_loss(images, target)
        loss = image_error + torch.nn.functional.mse_loss(silhouettes, target_silhouettes)
        return loss + SMOOTHNESS * mesh_laplacian_smoothing(mesh, method="uniform"), image_error

    def hard_iou(mesh: Meshes) -> float:
        return iou(hard_silhouettes(mesh)[..., 3] > 0.5, target_hard)

    with torch.no_grad():
        before = float(losses()[1]), hard_iou(meshes(start, texture))
    _, seconds = fit(losses, adam(offsets, texture, light), args.steps)
    with torch.no_grad():
        after = float(losses()[1]), hard_iou(meshes(start + offsets, texture.clamp(0, 1)))
    return report("PyTorch3D", args, (before[0], after[0]), (before[1], after[1]), seconds, light)


if __name__ == "__main__":
    main()
