"""Antialiased silhouette and occlusion edges: an image that moves continuously with the
geometry (but where a pair's segment passes an outline's corner, or an outline turns
through the diagonal and changes axis), with gradients to vertex positions and the
camera (the analytic approach of nvdiffrast's ``antialias``).

Hard rasterization gives every pixel one triangle, so coverage has no gradient. Here,
at every pair of neighbouring pixels (horizontal and vertical) that show different
triangles, the segment between their centres is followed from the nearer one's triangle
(the other may be background) through the triangles it crosses (at most
:data:`MAX_STEPS`) to the first *silhouette* edge (an edge with no neighbour across it
in the same mesh, or a neighbour facing the other way on screen); a pair whose segment
crosses none is left alone (two triangles of one surface, say). At the crossing, ``t``
of the way from one centre to the other (in ``[0, 1]`` up to the rasterizer's snapping:
:data:`END_SLACK`), the pixel on the far side of
the midpoint takes a share ``|t - 1/2|`` of the other's colour. Each edge is antialiased
across the axis it is closer to perpendicular to: a steep edge by horizontal pairs, a
flat one by vertical pairs. The edge's position, a function of its corners' screen
coordinates, so enters the image linearly, and with it the gradient. Pixels in no such
pair are returned untouched (their gradients are those of the hard image, bit for bit).
Triangles with a corner at or behind the eye (``w <= 0``; the rasterizer clips those) are
not antialiased.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ._autocast import without_autocast
from ._checks import InputError
from ._weld import weld
from .raster import Fragments, _edge, _edge_planes, face_corners, pixel_coordinates

#: The edges of a triangle as the rasterizer numbers them: edge ``i``, opposite corner ``i``,
#: runs from corner ``i + 1`` to ``i + 2`` (mod 3).
_EDGES = tuple(((i + 1) % 3, (i + 2) % 3) for i in range(3))


def screen_corners(clip: Tensor, faces: Tensor, height: int, width: int) -> tuple[Tensor, Tensor, Tensor]:
    """Each face's corners in pixel coordinates, as the rasterizer places them
    (:func:`~torchphong.raster.pixel_coordinates`): ``x, y`` ``(F, 3)``, and ``(F,)``
    whether every corner is in front of the eye (``w > 0``)."""
    corners = face_corners(clip, faces)  # (F, 3, 4)
    w = corners[..., 3]
    in_front = (w > 0).all(dim=1)
    safe_w = torch.where(w > 0, w, torch.ones((), dtype=w.dtype, device=w.device))
    x, y = pixel_coordinates(corners[..., 0], corners[..., 1], safe_w, height, width)
    return x, y, in_front


def facing(x: Tensor, y: Tensor) -> Tensor:
    """``(F,)`` the sign of each face's signed area on the screen (its winding there), without
    gradient."""
    return torch.sign(_edge(x[:, 0], y[:, 0], x[:, 1], y[:, 1], x[:, 2], y[:, 2])).detach()


#: The most triangles a pixel pair's segment is followed through to its silhouette edge.
#: Near an outline the last triangles are foreshortened slivers that cover no pixel centre,
#: and a dense mesh at a small size puts dozens of them between two centres; the walk ends
#: as soon as every segment has met its edge or its far end, and this only bounds walks
#: that stop advancing (a segment through a vertex, passed back and forth).
MAX_STEPS = 256


#: How far past its end (a fraction of the centres' distance) a segment may meet its edge:
#: the rasterizer decides coverage on corners snapped to 1/256 pixel, which moves an edge
#: by up to 0.003 pixel, so a far centre it puts outside may be just inside the exact edge.
END_SLACK = 1.0 / 128


def edge_neighbours(clip: Tensor, faces: Tensor, welded: Tensor | None = None) -> Tensor:
    """``(F, 3)``: the face across edge ``e`` of each face where exactly one other face shares
    it, corners welded so that split vertices still meet; -1 for a boundary edge, or one
    that more than two faces share. ``welded`` ``(V,)`` is each vertex's representative (a
    mesh's own topology, :attr:`~torchphong.mesh.MeshBatch.welded`); without it, vertices
    are welded by clip position.

    It is worked out once for the last ``faces`` (and ``welded``) seen, compared by value so
    that a scene rendered again reuses it. Without ``welded`` it is kept while the vertices
    it welded still coincide: a fitting loop that moves the vertices reuses it.
    """
    points = clip.detach()
    cached = _NEIGHBOURS.get("faces")
    if cached is not None and cached.shape == faces.shape and cached.device == faces.device \
            and len(points) == len(_NEIGHBOURS["welded"]) and torch.equal(cached, faces) \
            and (torch.equal(welded, _NEIGHBOURS["welded"]) if welded is not None
                 else bool((points == points[_NEIGHBOURS["welded"]]).all())):
        return _NEIGHBOURS["neighbour"]
    welded = weld(points) if welded is None else welded
    corner = welded[faces]  # (F, 3)
    a = torch.stack([corner[:, i] for i, _ in _EDGES], dim=1)
    b = torch.stack([corner[:, j] for _, j in _EDGES], dim=1)
    keys = (torch.minimum(a, b) * len(points) + torch.maximum(a, b)).reshape(-1)
    _, group, count = torch.unique(keys, return_inverse=True, return_counts=True)
    # The two occurrences of an edge that two faces share sit side by side once sorted by group.
    order = torch.argsort(group, stable=True)
    start = torch.cumsum(count, 0) - count
    pair = torch.nonzero(count == 2).squeeze(1)
    first, second = order[start[pair]], order[start[pair] + 1]
    neighbour = torch.full_like(keys, -1)
    neighbour[first], neighbour[second] = second // 3, first // 3
    neighbour = neighbour.view(-1, 3)
    _NEIGHBOURS.update(faces=faces.clone(), welded=welded, neighbour=neighbour)
    return neighbour


#: :func:`edge_neighbours`' last answer: a copy of the ``faces`` it is for, each vertex's
#: welded representative (``weld``) and the neighbours.
_NEIGHBOURS: dict = {}


def silhouettes(neighbour: Tensor, winding: Tensor) -> Tensor:
    """``(F, 3)`` bool: whether edge ``e`` of each face is a silhouette on screen: it has no
    single neighbour (:func:`edge_neighbours`), or the neighbour is wound the other way
    (``winding``: :func:`facing`)."""
    return (neighbour < 0) | (winding[neighbour.clamp(min=0)] != winding[:, None])


def edge_planes(x: Tensor, y: Tensor, winding: Tensor) -> Tensor:
    """``(F, 3, 3)``: for each face's edges, ``(a, b, c)`` with ``a px + b py + c`` positive
    inside the face (either ``winding``) and zero on the edge: the rasterizer's edge planes."""
    planes = _edge_planes(list(x.unbind(1)), list(y.unbind(1)), winding)
    return torch.stack([torch.stack(plane, dim=1) for plane in planes], dim=1)


def _walk(planes: Tensor, onward: Tensor, triangle: Tensor, ends: Tensor) -> Tensor:
    """The silhouette edge each segment meets, without gradient: ``(K,)`` ``3 * face + edge``,
    or -1 where the segment ends, or walks onto a triangle not in front of the eye, first.

    Args:
        planes: ``(F, 3, 3)`` edge planes (:func:`edge_planes`).
        onward: ``(F * 3,)`` the face across each edge ``3 * face + edge`` that the walk goes on
            to; -1 for a silhouette edge, -2 where the walk stops (a face behind the eye).
        triangle: ``(K,)`` the face each segment starts in.
        ends: ``(K, 3, 2)`` the segments' two ends, columns ``(x, y, 1)``.
    """
    crossed = torch.full_like(triangle, -1)
    active = torch.arange(len(triangle), device=triangle.device)
    here, after = triangle, torch.zeros(len(triangle), dtype=planes.dtype, device=planes.device)
    never = torch.full((), 2.0, dtype=planes.dtype, device=planes.device)
    for _ in range(MAX_STEPS):
        if len(active) == 0:
            break
        at = torch.bmm(planes[here], ends[active])  # (k, 3, 2): the edges' planes at both ends
        at_a, at_b = at.unbind(2)
        falling = at_a - at_b
        # Where the segment crosses each edge's line outward; at once where it is out already
        # (a centre that the rasterizer's snapped edges put inside, just outside the exact ones).
        t = torch.maximum(at_a / falling, after[:, None])
        step, edge = torch.where(falling > 0, t, never).min(dim=1)
        edge_id = 3 * here + edge
        across = torch.where(step <= 1.0 + END_SLACK, onward[edge_id], -2)
        met = torch.nonzero(across == -1).squeeze(1)
        crossed[active[met]] = edge_id[met]
        going = torch.nonzero(across >= 0).squeeze(1)
        active, here, after = active[going], across[going], step[going]
    return crossed


def _pairs(face_id: Tensor, depth: Tensor, axis: int) -> tuple[Tensor, Tensor]:
    """Flat pixel indices ``(front, other)`` of the neighbour pairs along ``axis`` (3: x,
    2: y) that show different triangles, the nearer (or the only) triangle's pixel first."""
    batch, _, height, width = face_id.shape
    if axis == 3:
        differ, step = face_id[..., :-1] != face_id[..., 1:], 1
    else:
        differ, step = face_id[:, :, :-1] != face_id[:, :, 1:], width
    b, _, row, column = torch.nonzero(differ).unbind(1)
    first = (b * height + row) * width + column
    second = first + step
    face, near = face_id.reshape(-1), depth.reshape(-1)
    fa, fb = face[first], face[second]
    second_in_front = (fa < 0) | ((fb >= 0) & (near[second] < near[first]))
    return torch.where(second_in_front, second, first), torch.where(second_in_front, first, second)


def _centre(pixel: Tensor, height: int, width: int, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """The centres ``(x, y)`` of flat pixel indices ``b * H * W + row * W + column``."""
    within = pixel % (height * width)
    return (within % width).to(dtype) + 0.5, (within // width).to(dtype) + 0.5


@without_autocast
def antialias(image: Tensor, fragments: Fragments, clip: Tensor, faces: Tensor, welded: Tensor | None = None) -> Tensor:
    """``image`` with its silhouette and occlusion edges antialiased (module docstring); its
    geometry is worked in float32 or better, under ``torch.autocast`` too.

    Args:
        image: ``(B, C, H, W)``, the hard image of ``fragments`` (any shading: your own too).
        fragments: the rasterization of ``faces`` (:func:`~torchphong.raster.rasterize`).
        clip: ``(V, 4)`` clip coordinates of the vertices, as rasterized; gradients reach
            whatever they were computed from (vertex positions, camera matrices).
        faces: ``(F, 3)`` int64 vertex indices, as rasterized.
        welded: ``(V,)`` each vertex's representative, whose faces meet across their edges
            (:attr:`~torchphong.mesh.MeshBatch.welded`); None welds by clip position.

    Returns:
        ``(B, C, H, W)``, differentiable with respect to ``image`` and ``clip``.
    """
    if image.ndim != 4 or image.shape[0] != fragments.face_id.shape[0] or image.shape[2:] != fragments.face_id.shape[2:]:
        raise InputError(f"antialias: image {tuple(image.shape)} does not match fragments "
                         f"{tuple(fragments.face_id.shape)} (B x C x H x W)")
    batch, channels, height, width = image.shape
    if len(faces) == 0:
        return image
    # Positions in pixels need float32 at least (float16 holds 1/2 pixel at 1024).
    geometry = torch.promote_types(image.dtype, torch.float32)
    x, y, in_front = screen_corners(clip.to(geometry), faces, height, width)
    neighbour = edge_neighbours(clip, faces, welded)
    winding = facing(x, y)
    silhouette = silhouettes(neighbour, winding)
    planes = edge_planes(x, y, winding)
    (front_x, other_x), (front_y, other_y) = (_pairs(fragments.face_id, fragments.depth, axis) for axis in (3, 2))
    front, other = torch.cat([front_x, front_y]), torch.cat([other_x, other_y])
    horizontal = torch.arange(len(front), device=front.device) < len(front_x)
    face_of = fragments.face_id.reshape(-1)
    triangle, beyond = face_of[front], face_of[other]
    # Two triangles of one surface, side by side across an edge that is no silhouette: no
    # outline between their pixels (most pairs).
    joined = ((neighbour[triangle] == beyond[:, None]) & ~silhouette[triangle]).any(dim=1)
    keep = in_front[triangle] & ~joined
    front, other, horizontal, triangle = front[keep], other[keep], horizontal[keep], triangle[keep]
    ax, ay = _centre(front, height, width, geometry)
    bx, by = _centre(other, height, width, geometry)
    # Follow each segment through the triangles it crosses to a silhouette edge.
    onward = torch.where(silhouette, -1, torch.where(in_front[neighbour.clamp(min=0)], neighbour, -2)).reshape(-1)
    ones = torch.ones_like(ax)
    ends = torch.stack([torch.stack([ax, bx], 1), torch.stack([ay, by], 1), torch.stack([ones, ones], 1)], 1)
    crossed = _walk(planes.detach(), onward, triangle, ends)
    # Each edge is antialiased across the axis it is closer to perpendicular to (as in
    # nvdiffrast): a steep edge by horizontal pairs, a flat one by vertical pairs.
    edge_id = crossed.clamp(min=0)
    face, start, end = edge_id // 3, (edge_id + 1) % 3, (edge_id + 2) % 3  # edge i: corners i+1 -> i+2
    steep = (y[face, end] - y[face, start]).detach().abs() >= (x[face, end] - x[face, start]).detach().abs()
    across = (crossed >= 0) & (steep == horizontal)
    front, other, crossed, ends = front[across], other[across], crossed[across], ends[across]
    # Where the segment crosses that edge, as a function of the corners (the gradient's path).
    at_a, at_b = (planes.view(-1, 1, 3)[crossed] @ ends).squeeze(1).unbind(1)
    t = (at_a / (at_a - at_b)).clamp(-END_SLACK, 1 + END_SLACK)  # the walk's bounds, up to rounding
    share = (t - 0.5).unsqueeze(1).to(image.dtype)  # > 0: the edge lies in the other pixel's half
    pixels = height * width
    flat = image.flatten(2)  # (B, C, H * W)
    difference = flat[front // pixels, :, front % pixels] - flat[other // pixels, :, other % pixels]  # (K, C)
    into_other = torch.where(share > 0, share, torch.zeros_like(share)) * difference
    into_front = torch.where(share < 0, share, torch.zeros_like(share)) * difference
    target = torch.cat([other, front])[:, None]
    channel = torch.arange(channels, device=image.device)[None, :]
    blended = flat.index_put((target // pixels, channel, target % pixels), torch.cat([into_other, into_front]),
                             accumulate=True)
    return blended.view_as(image)
