"""Normal maps in Phong shading: a texture of tangent-space normals perturbs the shading
normal at every pixel.

The tangent frame follows MikkTSpace's convention, the one glTF's and most tools' normal
maps are baked in: the tangent along increasing ``u``, the bitangent along increasing
``v`` (``v`` up, as torchphong's UVs are), so a texel's red channel is ``+x`` along the
tangent, green ``+y`` along the bitangent and blue ``+z`` along the normal (OpenGL's
"Y up" maps). Tangents are worked out from the UVs (glTF's ``TANGENT`` attribute is not
read): per face from its UV gradients, area-weighted onto its vertices, then at each
pixel made orthogonal to the interpolated normal, the bitangent's side kept (mirrored UVs
keep their handedness). Everything is differentiable, like the other textures.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ._numerics import unit_field, unit_rows
from .raster import face_corners

#: The mesh batch's texture key of normal maps (beside the material terms' textures).
NORMAL_MAP = "normal"


def vertex_tangents(vertices: Tensor, faces: Tensor, uv: Tensor) -> tuple[Tensor, Tensor]:
    """``(tangent, bitangent)``, each ``(V, 3)``: the directions of increasing ``u`` and ``v``
    over the faces around each vertex, each face's unit direction weighted by its area; 0
    where the UVs give none (a face whose UVs have no area)."""
    p0, p1, p2 = face_corners(vertices, faces).unbind(1)  # (F, 3) each
    t0, t1, t2 = face_corners(uv.to(vertices.dtype), faces).unbind(1)  # (F, 2) each
    e1, e2, d1, d2 = p1 - p0, p2 - p0, t1 - t0, t2 - t0
    det = d1[:, :1] * d2[:, 1:] - d2[:, :1] * d1[:, 1:]  # (F, 1): twice the face's signed UV area
    has_area = det != 0
    inverse = has_area / torch.where(has_area, det, torch.ones_like(det))
    area = torch.linalg.vector_norm(torch.cross(e1, e2, dim=1), dim=1, keepdim=True)
    per_face = [unit_rows((e1 * d2[:, 1:] - e2 * d1[:, 1:]) * inverse) * area,
                unit_rows((e2 * d1[:, :1] - e1 * d2[:, :1]) * inverse) * area]
    corners = faces.reshape(-1)
    return tuple(vertices.new_zeros(vertices.shape).index_add(0, corners, direction[:, None].expand(-1, 3, -1)
                                                              .reshape(-1, 3)) for direction in per_face)


def mapped_normals(normal: Tensor, tangent: Tensor, bitangent: Tensor, texels: Tensor, mapped: Tensor) -> Tensor:
    """The unit shading normals ``(B, 3, H, W)`` of ``texels`` ``(B, 3, H, W)`` (a normal map's
    values in [0, 1]) in the frame of the interpolated ``normal``, ``tangent`` and
    ``bitangent`` (each ``(B, 3, H, W)``), where ``mapped`` ``(B, 1, H, W)`` (boolean: the
    pixel's face has a normal map); the unit interpolated normal elsewhere."""
    n = unit_field(normal)
    t = unit_field(tangent - n * (n * tangent).sum(dim=1, keepdim=True))
    b = torch.cross(n, t, dim=1)
    side = (b * bitangent).sum(dim=1, keepdim=True)
    b = torch.where(side < 0, -b, b)
    x, y, z = (texels * 2.0 - 1.0).split(1, dim=1)
    return torch.where(mapped, unit_field(x * t + y * b + z * n), n)
