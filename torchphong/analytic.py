"""An exact G-buffer of a sphere, by ray-sphere intersection at every pixel centre.

It has no tessellation error, so it serves as the demo input before meshes are drawn and
as the accuracy reference (shaded in float64) for the rasterizer's shading modes.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from .camera import pixel_rays_world
from .gbuffer import GBuffer


def sphere_gbuffer(
    *,
    center: Sequence[float] = (0.0, 0.0, 0.0),
    radius: float = 1.0,
    eye: Sequence[float] = (0.0, 0.0, 3.0),
    target: Sequence[float] = (0.0, 0.0, 0.0),
    up: Sequence[float] = (0.0, 1.0, 0.0),
    fov_y: float = 45.0,
    height: int = 256,
    width: int = 256,
    ka: Sequence[float] = (0.0, 0.0, 0.0),
    kd: Sequence[float] = (1.0, 1.0, 1.0),
    ks: Sequence[float] = (0.0, 0.0, 0.0),
    shininess: float = 1.0,
    ke: Sequence[float] | None = None,
    dtype: torch.dtype = torch.float64,
) -> GBuffer:
    """The G-buffer ``(1, C, H, W)`` of one sphere seen by a pinhole camera (eye outside it),
    of one material.

    Args:
        center: the sphere's centre, world space.
        radius: its radius.
        eye: the camera's position (outside the sphere).
        target: the point the camera looks at.
        up: the camera's up direction.
        fov_y: the vertical field of view, degrees.
        height: the image's height in pixels.
        width: the image's width in pixels.
        ka: the ambient reflectance, linear RGB.
        kd: the diffuse reflectance.
        ks: the specular reflectance.
        shininess: the specular exponent.
        ke: the emission, linear RGB; None (the default) emits no light.
        dtype: of every field.

    Examples:
        >>> g = sphere_gbuffer(height=8, width=6)
        >>> g.position.shape, int(g.mask.sum())
        (torch.Size([1, 3, 8, 6]), 32)
    """
    directions, forward = pixel_rays_world(eye, target, up, fov_y, height, width, dtype=dtype)
    eye_t, center_t = torch.tensor(eye, dtype=dtype), torch.tensor(center, dtype=dtype)
    offset = eye_t - center_t
    b = directions @ offset  # (H, W): half the linear coefficient of |o + t d - c|^2 = r^2
    discriminant = b * b - (offset @ offset - radius * radius)
    hit = discriminant >= 0
    t = -b - discriminant.clamp_min(0).sqrt()
    hit = hit & (t > 0)
    t = torch.where(hit, t, torch.zeros_like(t))
    position = eye_t + t[..., None] * directions
    normal = (position - center_t) / radius
    mask = hit[..., None].to(dtype)

    def image(hwc: torch.Tensor) -> torch.Tensor:
        return (hwc * mask).permute(2, 0, 1).unsqueeze(0).contiguous()

    def constant(values: Sequence[float]) -> torch.Tensor:
        return image(torch.tensor(values, dtype=dtype).expand(height, width, len(values)))

    return GBuffer(
        position=image(position),
        normal=image(normal),
        ka=constant(ka),
        kd=constant(kd),
        ks=constant(ks),
        shininess=constant([shininess]),
        ke=None if ke is None else constant(ke),
        mask=image(torch.ones(height, width, 1, dtype=dtype)),
        depth=image((t[..., None] * directions) @ forward[:, None]),
        face_id=torch.where(hit, 0, -1).to(torch.int64)[None, None],
        eye=eye_t[None],
    )
