"""``tp.render``: a scene to an image, and the G-buffer behind it ([docs/cli.md](cli.md),
[docs/api.md](api.md))."""

from __future__ import annotations

import torch
from torch import Tensor

from ._checks import InputError
from .limits import check_limit
from .gbuffer import GBuffer
from .mesh import MeshBatch
from .renderer import SHADING_MODES, Renderer
from .scene import Scene


def _setup(scene: Scene, shading: str | None, device: torch.device | str | None, dtype: torch.dtype | None,
           antialias: bool | None = None):
    shading = shading or scene.shading
    if shading not in SHADING_MODES:
        raise InputError(f"shading must be one of {', '.join(SHADING_MODES)}, got {shading!r}")
    dtype = dtype or torch.float32
    device = torch.device(device or "cpu")
    meshes = MeshBatch.pack([scene.meshes]).to(device, dtype)
    renderer = Renderer(scene.lights, shading=shading, convention=scene.convention, two_sided=scene.two_sided,
                        background=scene.background, specular_power=scene.specular_power,
                        antialias=scene.antialias if antialias is None else antialias).to(device)
    return renderer, meshes


def samples_per_side(samples_per_pixel: int) -> int:
    """``s`` for ``s * s`` samples per pixel, or a clear error if it is not a square."""
    side = round(samples_per_pixel ** 0.5)
    if samples_per_pixel < 1 or side * side != samples_per_pixel:
        raise InputError(f"samples_per_pixel must be a square (1, 4, 9, 16, ...), got {samples_per_pixel}")
    return side


def render(scene: Scene, *, shading: str | None = None, device: torch.device | str | None = None,
           dtype: torch.dtype | None = None, samples_per_pixel: int = 1, antialias: bool | None = None) -> Tensor:
    """The scene's image, ``(1, 3, H, W)`` linear RGB (float32 unless ``dtype``).

    Args:
        scene: from [`load_scene`][torchphong.scene.load_scene].
        shading: overrides the scene's ``"flat"`` / ``"gouraud"`` / ``"phong"``.
        device: where to render (default cpu).
        dtype: the precision to render in (default float32).
        samples_per_pixel: ``s * s`` samples on a regular grid in each pixel, averaged (a
            box filter): the image is rendered ``s`` times larger and average-pooled.
        antialias: overrides the scene's ``"antialias"``: antialiased silhouette and
            occlusion edges (`torchphong.antialias`).

    Examples:
        >>> import torchphong as tp
        >>> scene = tp.load_scene({"image": {"width": 32, "height": 24}, "meshes": [{"primitive": "icosphere"}],
        ...                        "lights": [{"type": "point", "position": [1, 2, 3], "color": 1}]})
        >>> image = tp.render(scene)
        >>> image.shape, image.dtype
        (torch.Size([1, 3, 24, 32]), torch.float32)
    """
    check_limit("pixels", scene.width * scene.height * samples_per_pixel, "samples_per_pixel: pixels to render")
    side = samples_per_side(samples_per_pixel)
    renderer, meshes = _setup(scene, shading, device, dtype, antialias)
    image = renderer(meshes, scene.camera, scene.height * side, scene.width * side)
    return image if side == 1 else torch.nn.functional.avg_pool2d(image, side)


def render_with_gbuffer(scene: Scene, *, shading: str | None = None, device: torch.device | str | None = None,
                        dtype: torch.dtype | None = None, antialias: bool | None = None) -> tuple[Tensor, GBuffer]:
    """The image and the full G-buffer of the same rasterization ([docs/gbuffer-file.md](gbuffer-file.md)).

    The G-buffer's ``normal`` is the mode's shading normal: the face normal for flat
    shading, the renormalised interpolated vertex normal otherwise.

    Args:
        scene: from [`load_scene`][torchphong.scene.load_scene].
        shading: overrides the scene's shading mode, as for [`render`][].
        device: where to render (default cpu).
        dtype: the precision to render in (default float32).
        antialias: overrides the scene's ``"antialias"``, as for [`render`][]: the image
            only (the G-buffer is the hard rasterization's).

    Examples:
        >>> import torchphong as tp
        >>> scene = tp.load_scene({"image": {"width": 32, "height": 24}, "meshes": [{"primitive": "icosphere"}],
        ...                        "lights": [{"type": "point", "position": [1, 2, 3], "color": 1}]})
        >>> image, gbuffer = tp.render_with_gbuffer(scene)
        >>> image.shape, gbuffer.normal.shape, gbuffer.face_id.dtype
        (torch.Size([1, 3, 24, 32]), torch.Size([1, 3, 24, 32]), torch.int64)
    """
    renderer, meshes = _setup(scene, shading, device, dtype, antialias)
    return renderer.with_gbuffer(meshes, scene.camera, scene.height, scene.width)
