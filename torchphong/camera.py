"""Pinhole cameras (CONTRACT section 3).

Frames: ``world`` is right-handed; ``view`` is the camera's frame, OpenGL style: the camera
sits at the origin looking down ``-z``, ``+y`` up, ``+x`` right. Matrices are named
``dest_from_src`` and act on column vectors. Images are ``H x W``, row 0 at the top, and
pixel ``(x, y)`` samples the ray through the image-plane point ``(x + 0.5, y + 0.5)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from ._checks import InputError


def look_at(eye: Tensor, target: Tensor, up: Tensor) -> Tensor:
    """``view_from_world`` (4 x 4) for a camera at ``eye`` looking at ``target``, ``up`` fixing the roll.

    Example:
        >>> eye = torch.tensor([1.0, 2.0, 3.0])
        >>> view_from_world = look_at(eye, torch.zeros(3), torch.tensor([0.0, 1, 0]))
        >>> (view_from_world @ torch.cat([eye, torch.ones(1)])).tolist()  # the eye is the view origin
        [0.0, 0.0, 0.0, 1.0]
    """
    forward = target - eye
    if float(forward.norm()) == 0.0:
        raise InputError("camera: eye and target coincide")
    forward = forward / forward.norm()
    right = torch.linalg.cross(forward, up)
    if float(right.norm()) <= 1e-12 * float(up.norm()):
        raise InputError("camera: up is parallel to the viewing direction")
    right = right / right.norm()
    true_up = torch.linalg.cross(right, forward)
    world_from_view_rotation = torch.stack([right, true_up, -forward], dim=1)
    view_from_world = torch.eye(4, dtype=eye.dtype, device=eye.device)
    view_from_world[:3, :3] = world_from_view_rotation.T
    view_from_world[:3, 3] = -(world_from_view_rotation.T @ eye)
    return view_from_world


def pixel_rays_world(
    eye: Sequence[float] | Tensor,
    target: Sequence[float] | Tensor,
    up: Sequence[float] | Tensor,
    fov_y: float,
    height: int,
    width: int,
    *,
    dtype: torch.dtype = torch.float64,
) -> tuple[Tensor, Tensor]:
    """Unit world-space directions of the rays through every pixel centre, and the view axis.

    Returns:
        ``(directions, forward)``: ``(H, W, 3)`` unit rays from ``eye``, and the unit
        viewing axis ``(3,)`` (for depth along it).
    """
    if not 0.0 < fov_y < 180.0:
        raise InputError(f"camera.fov_y must be in (0, 180) degrees, got {fov_y}")
    eye, target, up = (torch.as_tensor(v, dtype=dtype) for v in (eye, target, up))
    view_from_world = look_at(eye, target, up)
    world_from_view_rotation = view_from_world[:3, :3].T
    tan_half = math.tan(math.radians(fov_y) / 2.0)
    x = (torch.arange(width, dtype=dtype) + 0.5) / width * 2.0 - 1.0
    y = 1.0 - (torch.arange(height, dtype=dtype) + 0.5) / height * 2.0
    y_grid, x_grid = torch.meshgrid(y, x, indexing="ij")
    directions_view = torch.stack(
        [x_grid * tan_half * width / height, y_grid * tan_half, -torch.ones_like(x_grid)], dim=-1
    )
    directions_world = directions_view @ world_from_view_rotation.T
    directions_world = directions_world / directions_world.norm(dim=-1, keepdim=True)
    return directions_world, -world_from_view_rotation[:, 2]
