"""Pinhole cameras ([docs/concepts.md](concepts.md)).

Frames: ``world`` is right-handed; ``view`` is the camera's frame, OpenGL style: the camera
sits at the origin looking down ``-z``, ``+y`` up, ``+x`` right. Matrices are named
``dest_from_src`` and act on column vectors. Images are ``H x W``, row 0 at the top, and
pixel ``(x, y)`` samples the ray through the image-plane point ``(x + 0.5, y + 0.5)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from ._autocast import without_autocast
from ._checks import InputError, shape_text
from ._tracing import tracing
from .vectors import broadcast_shapes


def look_at(eye: Tensor, target: Tensor, up: Tensor) -> Tensor:
    """``view_from_world`` ``(..., 4, 4)`` for cameras at ``eye`` looking at ``target``, ``up``
    fixing the roll (each ``(..., 3)``, broadcast together).

    Examples:
        >>> eye = torch.tensor([1.0, 2.0, 3.0])
        >>> view_from_world = look_at(eye, torch.zeros(3), torch.tensor([0.0, 1, 0]))
        >>> (view_from_world @ torch.cat([eye, torch.ones(1)])).tolist()  # the eye is the view origin
        [0.0, 0.0, 0.0, 1.0]
    """
    eye, target, up = torch.broadcast_tensors(eye, target, up)
    forward = target - eye
    distance = forward.norm(dim=-1, keepdim=True)
    if bool((distance.detach() == 0.0).any()):
        raise InputError("camera: eye and target coincide")
    forward = forward / distance
    right = torch.linalg.cross(forward, up, dim=-1)
    right_length = right.norm(dim=-1, keepdim=True)
    if bool((right_length.detach() <= 1e-12 * up.detach().norm(dim=-1, keepdim=True)).any()):
        raise InputError("camera: up is parallel to the viewing direction")
    right = right / right_length
    true_up = torch.linalg.cross(right, forward, dim=-1)
    view_from_world_rotation = torch.stack([right, true_up, -forward], dim=-2)  # rows: the view axes in world
    translation = -(view_from_world_rotation @ eye.unsqueeze(-1))
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=eye.dtype, device=eye.device).expand(*eye.shape[:-1], 1, 4)
    return torch.cat([torch.cat([view_from_world_rotation, translation], dim=-1), bottom], dim=-2)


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


def perspective(fov_y: float | Tensor, aspect: float, near: float, far: float, *,
                dtype: torch.dtype = torch.float64) -> Tensor:
    """OpenGL's ``clip_from_view`` ``(..., 4, 4)`` for pinhole cameras of vertical field of view
    ``fov_y`` (degrees, a number or a ``(...)`` tensor); ``w_clip = -z_view`` (the depth).
    Differentiable with respect to a tensor ``fov_y``."""
    f = 1.0 / torch.tan(torch.as_tensor(fov_y, dtype=dtype) * (math.pi / 360.0))
    m = torch.zeros(*f.shape, 4, 4, dtype=dtype, device=f.device)
    m[..., 0, 0], m[..., 1, 1] = f / aspect, f
    m[..., 2, 2], m[..., 2, 3] = (far + near) / (near - far), 2.0 * far * near / (near - far)
    m[..., 3, 2] = -1.0
    return m


def orthographic(height: float, aspect: float, near: float, far: float, *, dtype: torch.dtype = torch.float64) -> Tensor:
    """OpenGL's ``clip_from_view`` (4 x 4) for a view ``height`` world units tall; ``w_clip = 1``."""
    m = torch.eye(4, dtype=dtype)
    m[0, 0], m[1, 1] = 2.0 / (height * aspect), 2.0 / height
    m[2, 2], m[2, 3] = -2.0 / (far - near), -(far + near) / (far - near)
    return m


PROJECTIONS = ("perspective", "orthographic")


def _points(value: Sequence[float] | Tensor, name: str) -> Tensor:
    """A camera's ``eye``, ``target`` or ``up``: ``(3,)`` or ``(N, 3)`` float64 (a float64
    tensor as given, so that gradients reach it)."""
    points = value.to(torch.float64) if isinstance(value, Tensor) else torch.as_tensor(value, dtype=torch.float64)
    if points.ndim not in (1, 2) or points.shape[-1] != 3:
        raise InputError(f"camera.{name} must be 3 numbers or (N, 3), got shape {tuple(points.shape)}")
    return points


@dataclass(frozen=True)
class Camera:
    """``B`` pinhole (or orthographic) cameras over images of one size.

    Attributes:
        view_from_world: ``(B, 4, 4)``.
        clip_from_view: ``(B, 4, 4)`` (OpenGL conventions).
        eye: ``(B, 3)`` world-space camera positions.
        near: ``(B,)`` the near clipping distance along the viewing axis.
        far: ``(B,)`` the far clipping distance along the viewing axis.

    Examples:
        >>> camera = Camera.look_at([0.0, 0.0, 3.0])  # looking at the origin, y up, 60 degrees
        >>> camera.eye.tolist(), camera.view_from_world.shape, camera.near.tolist(), camera.far.tolist()
        ([[0.0, 0.0, 3.0]], torch.Size([1, 4, 4]), [0.01], [100.0])
    """

    view_from_world: Tensor
    clip_from_view: Tensor
    eye: Tensor
    near: Tensor
    far: Tensor

    def __post_init__(self) -> None:
        if tracing():  # traced sizes are symbolic; the tracer checks them
            return
        count = None
        for name, tail, text in (("view_from_world", (4, 4), "(B, 4, 4)"), ("clip_from_view", (4, 4), "(B, 4, 4)"),
                                 ("eye", (3,), "(B, 3)"), ("near", (), "(B,)"), ("far", (), "(B,)")):
            value = getattr(self, name)
            if not isinstance(value, Tensor) or not value.is_floating_point() or value.ndim != 1 + len(tail) \
                    or tuple(value.shape[1:]) != tail:
                hint = " (one camera is a batch of 1: matrix[None])" if isinstance(value, Tensor) \
                    and tuple(value.shape) == tail and tail else ""
                raise InputError(f"Camera.{name} must be a floating tensor {text}, got {shape_text(value)}{hint}")
            if count is None:
                count = len(value)
            elif len(value) != count:
                raise InputError(f"Camera.{name} holds {len(value)} cameras, view_from_world {count}")

    @staticmethod
    def look_at(
        eye: Sequence[float] | Tensor,
        target: Sequence[float] | Tensor = (0.0, 0.0, 0.0),
        up: Sequence[float] | Tensor = (0.0, 1.0, 0.0),
        *,
        aspect: float = 1.0,
        fov_y: float | Tensor = 45.0,
        near: float = 0.01,
        far: float = 100.0,
        projection: str = "perspective",
        ortho_height: float = 2.0,
    ) -> Camera:
        """Cameras from the scene file's camera keys ([docs/concepts.md](concepts.md)): one (``B = 1``) for
        an ``eye`` ``(3,)``, or ``N`` for eyes ``(N, 3)``; ``target`` and ``up`` are ``(3,)``
        or ``(N, 3)`` too, and ``fov_y`` (degrees) a number or ``(N,)``, all broadcast
        together. ``aspect`` is width / height (1, a square image, by default, as in
        PyTorch3D).

        Differentiable with respect to ``eye``, ``target``, ``up`` and ``fov_y`` given as
        tensors: an antialiased render's gradients reach them, as they reach the fields of
        a ``Camera`` built from tensors of one's own (``view_from_world`` ``(B, 4, 4)``, say).

        Examples:
            >>> eyes = torch.tensor([[0.0, 0.0, 3.0], [3.0, 0.0, 0.0], [0.0, 3.0, 0.1]])
            >>> cameras = Camera.look_at(eyes, fov_y=torch.tensor([30.0, 40.0, 50.0]))
            >>> cameras.view_from_world.shape, cameras.clip_from_view.shape
            (torch.Size([3, 4, 4]), torch.Size([3, 4, 4]))
        """
        if not 0.0 < near < far:
            raise InputError(f"camera: need 0 < near < far, got near={near}, far={far}")
        eye_t, target_t, up_t = (_points(value, name) for value, name in ((eye, "eye"), (target, "target"), (up, "up")))
        fov = torch.as_tensor(fov_y, dtype=torch.float64).detach()
        fov_shape = tuple(fov.shape)
        try:
            shape = broadcast_shapes(eye_t.shape[:-1], target_t.shape[:-1], up_t.shape[:-1], fov_shape)
        except (RuntimeError, ValueError):
            shape = None
        if shape is None or len(shape) > 1:
            raise InputError(f"camera: eye {tuple(eye_t.shape)}, target {tuple(target_t.shape)}, up "
                             f"{tuple(up_t.shape)} and fov_y {fov_shape} do not broadcast to (N, 3)")
        count = shape[0] if shape else 1
        if projection == "perspective":
            if not bool(((fov > 0.0) & (fov < 180.0)).all()):
                raise InputError(f"camera.fov_y must be in (0, 180) degrees, got {fov_y}")
            clip_from_view = perspective(fov_y, aspect, near, far).expand(count, 4, 4)
        elif projection == "orthographic":
            if not ortho_height > 0.0:
                raise InputError(f"camera.ortho_height must be positive, got {ortho_height}")
            clip_from_view = orthographic(ortho_height, aspect, near, far).expand(count, 4, 4)
        else:
            raise InputError(f"camera.projection must be one of {PROJECTIONS}, got {projection!r}")
        eye_t = eye_t.expand(count, 3)
        view_from_world = look_at(eye_t, target_t, up_t)
        return Camera(view_from_world, clip_from_view, eye_t, torch.full((count,), near, dtype=torch.float64),
                      torch.full((count,), far, dtype=torch.float64))

    @staticmethod
    def cat(cameras: Sequence[Camera]) -> Camera:
        """Concatenate along the batch dimension."""
        return Camera(*(torch.cat([getattr(c, f.name) for c in cameras]) for f in dataclasses.fields(Camera)))

    def for_images(self, count: int) -> Camera:
        """These cameras for a batch of ``count`` images: themselves when there is one per
        image, a single camera repeated (as PyTorch3D broadcasts it), else a clear error."""
        cameras = len(self.view_from_world)
        if cameras == count:
            return self
        if cameras != 1:
            raise InputError(f"{cameras} cameras for {count} images: give one camera, or one per image")
        return Camera(*(getattr(self, f.name).expand(count, *getattr(self, f.name).shape[1:])
                        for f in dataclasses.fields(Camera)))

    @without_autocast
    def project(self, points_world: Tensor, batch: Tensor) -> tuple[Tensor, Tensor]:
        """Clip coordinates ``(N, 4)`` and view depths ``(N,)`` of points ``(N, 3)`` seen by camera ``batch`` ``(N,)``,
        in the points' dtype (also under ``torch.autocast``).

        One matrix product for a single camera (which then sees every point, whatever
        ``batch`` says); with several, each point's matrix is gathered (``clip_from_world``
        and the view's ``z`` row, ``(B, 4, 4)`` and ``(B, 4)``).
        """
        import kornia  # here, not at import: kornia costs half a second of start-up

        homogeneous = kornia.geometry.conversions.convert_points_to_homogeneous(points_world)  # (N, 4)
        view_from_world = self.view_from_world.to(points_world)
        clip_from_world = self.clip_from_view.to(points_world) @ view_from_world
        minus_view_z = -view_from_world[:, 2]  # the depth is -z in the view frame
        if len(clip_from_world) == 1:
            return homogeneous @ clip_from_world[0].T, homogeneous @ minus_view_z[0]
        clip = (clip_from_world.index_select(0, batch) @ homogeneous[:, :, None]).squeeze(-1)
        return clip, (minus_view_z.index_select(0, batch) * homogeneous).sum(dim=1)
