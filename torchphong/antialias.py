"""Antialiased silhouette and occlusion edges: an image that moves continuously with the
geometry (but where a pair's segment passes an outline's corner, or an outline turns
through the diagonal and changes axis), with gradients to vertex positions and the
camera (the analytic approach of nvdiffrast's ``antialias``).

Hard rasterization gives every pixel one triangle, so coverage has no gradient. Here,
at every pair of neighbouring pixels (horizontal and vertical) that show different
triangles, the segment between their centres is followed from the nearer one's triangle
(the other may be background) through the triangles it crosses (at most
`MAX_STEPS`) to the first *silhouette* edge (an edge with no neighbour across it
in the same mesh, or a neighbour facing the other way on screen); a pair whose segment
crosses none is left alone (two triangles of one surface, say). At the crossing, ``t``
of the way from one centre to the other (in ``[0, 1]`` up to the rasterizer's snapping:
`END_SLACK`), the pixel on the far side of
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
from . import _host_facts
from ._host_facts import keep_for, kept_for
from ._operators import operator
from ._tracing import tracing
from ._weld import weld
from .compiled import compile_lazily, run_kernel
from .raster import Fragments, _edge, _edge_planes, face_corners, pixel_coordinates

#: The edges of a triangle as the rasterizer numbers them: edge ``i``, opposite corner ``i``,
#: runs from corner ``i + 1`` to ``i + 2`` (mod 3).
_EDGES = tuple(((i + 1) % 3, (i + 2) % 3) for i in range(3))


def screen_corners(clip: Tensor, faces: Tensor, height: int, width: int) -> tuple[Tensor, Tensor, Tensor]:
    """Each face's corners in pixel coordinates, as the rasterizer places them
    (`pixel_coordinates`): ``x, y`` ``(F, 3)``, and ``(F,)``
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
#: The step counts after which `_walk` lists the segments still walking where host reads
#: are free (a host sync each, but after the last), doubling to `MAX_STEPS`: a frame's walk
#: reads at most 6 times whatever its mesh and size, once or twice where a handful of
#: triangles lie between two centres, and takes at most twice the steps that the segments
#: still walking need.
WALK_CHECKS = (4, 8, 16, 32, 64, 128, MAX_STEPS)
#: The steps the walk takes per call of its kernel (`_walk_steps`): each of `WALK_CHECKS`
#: comes after a whole number of them.
WALK_STEP_GROUP = 4


#: How far past its end (a fraction of the centres' distance) a segment may meet its edge:
#: the rasterizer decides coverage on corners snapped to 1/256 pixel, which moves an edge
#: by up to 0.003 pixel, so a far centre it puts outside may be just inside the exact edge.
END_SLACK = 1.0 / 128


def edge_neighbours(clip: Tensor, faces: Tensor, welded: Tensor | None = None) -> Tensor:
    """``(F, 3)``: the face across edge ``e`` of each face where exactly one other face shares
    it, corners welded so that split vertices still meet; -1 for a boundary edge, or one
    that more than two faces share. ``welded`` ``(V,)`` is each vertex's representative (a
    mesh's own topology, `welded`); without it, vertices
    are welded by clip position.

    It is worked out once for the last ``faces`` (and ``welded``) seen, and reused for the
    same tensors unchanged, or else for equal values (one host read): a scene rendered again
    reuses it. Without ``welded`` it is kept while the vertices it welded still coincide: a
    fitting loop that moves the vertices reuses it.
    """
    points = clip.detach()
    if welded is not None:  # the same tensors, unchanged (`torchphong._host_facts`): no host read
        found, neighbour = kept_for((faces, welded), _NEIGHBOURS_FACT)
        if found:
            return neighbour
    if _NEIGHBOURS and _same_topology(points, faces, welded):
        return _kept_with(faces, welded, _NEIGHBOURS["neighbour"])
    given_welded = welded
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
    _NEIGHBOURS.update(faces=faces.clone(), welded=welded.clone(), neighbour=neighbour)
    return _kept_with(faces, given_welded, neighbour)


def _kept_with(faces: Tensor, welded: Tensor | None, neighbour: Tensor) -> Tensor:
    """``neighbour``, kept with ``faces`` and a given ``welded`` for their next call unchanged."""
    return neighbour if welded is None else keep_for((faces, welded), _NEIGHBOURS_FACT, neighbour, (neighbour,))


def _same_topology(points: Tensor, faces: Tensor, welded: Tensor | None) -> bool:
    """Whether `_NEIGHBOURS` holds the answer for ``faces`` and ``welded`` (`edge_neighbours`)
    by value (one host read); without ``welded``, while the vertices ``points`` it welded
    still coincide."""
    cached = _NEIGHBOURS
    if cached["faces"].shape != faces.shape or cached["faces"].device != faces.device \
            or len(points) != len(cached["welded"]):
        return False
    same = [(cached["faces"] == faces).all(), (welded == cached["welded"]).all() if welded is not None
            else (points == points[cached["welded"]]).all()]
    return bool(torch.stack(same).all())


#: `edge_neighbours`' last answer: copies of the ``faces`` it is for and of each vertex's
#: welded representative (``weld``), and the neighbours.
_NEIGHBOURS: dict = {}
#: The host fact (`torchphong._host_facts.keep_for`) of a ``faces`` tensor and the ``welded``
#: tensor given with it: their edge neighbours.
_NEIGHBOURS_FACT = "edge neighbours"


def silhouettes(neighbour: Tensor, winding: Tensor) -> Tensor:
    """``(F, 3)`` bool: whether edge ``e`` of each face is a silhouette on screen: it has no
    single neighbour (`edge_neighbours`), or the neighbour is wound the other way
    (``winding``: `facing`)."""
    return (neighbour < 0) | (winding[neighbour.clamp(min=0)] != winding[:, None])


def edge_planes(x: Tensor, y: Tensor, winding: Tensor) -> Tensor:
    """``(F, 3, 3)``: for each face's edges, ``(a, b, c)`` with ``a px + b py + c`` positive
    inside the face (either ``winding``) and zero on the edge: the rasterizer's edge planes."""
    planes = _edge_planes(list(x.unbind(1)), list(y.unbind(1)), winding)
    return torch.stack([torch.stack(plane, dim=1) for plane in planes], dim=1)


def _walk(planes: Tensor, onward: Tensor, triangle: Tensor, ends: Tensor) -> Tensor:
    """The silhouette edge each segment meets, without gradient: ``(K,)`` ``3 * face + edge``,
    or -1 where the segment ends, or walks onto a triangle not in front of the eye, first.

    Every segment takes the same steps (`WALK_STEP_GROUP` at a time: `_walk_steps`), those
    that have stopped held where they are; after each of `WALK_CHECKS` steps but the last,
    those still walking are listed (a host read), and only they go on: the walk where host
    reads are free (`_walked_at_once` is the other).

    Args:
        planes: ``(F, 3, 3)`` edge planes (`edge_planes`).
        onward: ``(F * 3,)`` the face across each edge ``3 * face + edge`` that the walk goes on
            to; -1 for a silhouette edge, -2 where the walk stops (a face behind the eye).
        triangle: ``(K,)`` the face each segment starts in.
        ends: ``(K, 3, 2)`` the segments' two ends, columns ``(x, y, 1)``.
    """
    crossed = torch.full_like(triangle, -1)
    active = torch.arange(len(triangle), device=triangle.device)
    here, after = triangle, torch.zeros(len(triangle), dtype=planes.dtype, device=planes.device)
    ends = ends[:, :2].flatten(1)  # (K, 4): x at both ends, then y
    taken = 0
    for check in WALK_CHECKS:
        if len(active) == 0:
            break
        met, walking = torch.full_like(here, -1), torch.ones_like(here, dtype=torch.bool)
        here, after, met, walking = _steps(check - taken, planes, onward, here, after,
                                           ends.index_select(0, active), met, walking)
        taken = check
        crossed.index_copy_(0, active, met)
        if check < MAX_STEPS:
            going = torch.nonzero(walking).squeeze(1)
            active, here, after = (t.index_select(0, going) for t in (active, here, after))
    return crossed


def _walk_held(planes: Tensor, onward: Tensor, triangle: Tensor, ends: Tensor, walking: Tensor, first_check: int,
               also_read: Tensor) -> tuple[Tensor, int, list]:
    """`_walk` where a host read makes the device wait (a GPU): every segment takes every
    step until none is walking, which is looked at, with the longest walk and ``also_read``
    ``(n,)``, in one read per check: after ``first_check`` steps, then doubling to
    `MAX_STEPS`.

    Args:
        walking: ``(K,)`` the segments that walk (the others meet no edge); the rest as
            `_walk`.

    Returns:
        ``(crossed, needed, also)``: `_walk`'s ``(K,)``, the steps that the longest walk
        needed (rounded up to `WALK_STEP_GROUP`), and ``also_read``'s values.
    """
    here, after = triangle, torch.zeros(len(triangle), dtype=planes.dtype, device=planes.device)
    ends = ends[:, :2].flatten(1)  # (K, 4): x at both ends, then y
    met = torch.full_like(triangle, -1)
    calls_walked = torch.zeros_like(triangle)  # (K,): the kernel calls after which each still walked
    taken, check = 0, first_check
    while True:
        here, after, met, walking = _steps(check - taken, planes, onward, here, after, ends, met, walking,
                                           calls_walked)
        taken = check
        longest = calls_walked.max() if len(calls_walked) else calls_walked.new_zeros(())
        still_walking, longest, *also = torch.cat([torch.stack([walking.sum(), longest]), also_read]).tolist()
        if not still_walking or taken == MAX_STEPS:
            return met, min(MAX_STEPS, WALK_STEP_GROUP * (longest + 1)), also
        check = min(2 * check, MAX_STEPS)


def _steps(count: int, planes: Tensor, onward: Tensor, here: Tensor, after: Tensor, ends: Tensor, met: Tensor,
           walking: Tensor, calls_walked: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``count`` more steps (a multiple of `WALK_STEP_GROUP`) of `_walk_steps`' segments
    ``ends`` ``(k, 4)``, returning its four; ``calls_walked`` ``(k,)``, where given, counts
    for each segment the calls after which it is still walking."""
    for _ in range(count // WALK_STEP_GROUP):
        here, after, met, walking = run_kernel("antialias.walk", _walk_steps, _compiled_walk_steps, planes, onward,
                                               here, after, *ends.unbind(1), met, walking)
        if calls_walked is not None:
            calls_walked.add_(walking)
    return here, after, met, walking


def _walk_steps(planes: Tensor, onward: Tensor, here: Tensor, after: Tensor, ax: Tensor, bx: Tensor, ay: Tensor,
                by: Tensor, met: Tensor, walking: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """`WALK_STEP_GROUP` steps of `_walk`'s segments from ``(ax, ay)`` to ``(bx, by)``, each
    ``(k,)``: each in triangle ``here``, ``after`` of the way along, ``walking`` or stopped,
    having met edge ``met`` (-1: none). Returns the four after the steps. Compiled (where the
    renderer's kernels are), one loop over the segments.

    Args:
        planes: ``(F, 3, 3)`` edge planes; onward: ``(F * 3,)`` (`_walk`).
    """
    for _ in range(WALK_STEP_GROUP):
        a, b, c = planes.index_select(0, here).unbind(2)  # (k, 3) each: every edge of the triangle
        at_a = a * ax[:, None] + b * ay[:, None] + c
        at_b = a * bx[:, None] + b * by[:, None] + c
        falling = at_a - at_b
        # Where the segment crosses each edge's line outward; at once where it is out already
        # (a centre that the rasterizer's snapped edges put inside, just outside the exact ones).
        t = torch.maximum(at_a / falling, after[:, None])
        step, edge = torch.where(falling > 0, t, 2.0).min(dim=1)
        edge_id = 3 * here + edge
        across = torch.where(walking & (step <= 1.0 + END_SLACK), onward.index_select(0, edge_id), -2)
        met = torch.where(across == -1, edge_id, met)
        walking = across >= 0
        here, after = torch.where(walking, across, here), torch.where(walking, step, after)
    return here, after, met, walking


_compiled_walk_steps = compile_lazily(_walk_steps, dynamic=True)


def _pairs_listed(face_id: Tensor, depth: Tensor, neighbour: Tensor, silhouette: Tensor,
                  in_front: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The neighbour pairs whose segment may cross an outline, horizontal then vertical: those
    that show different triangles, the nearer (or the only) one in front of the eye, and not
    two triangles of one surface side by side across an edge that is no silhouette (most
    pairs). Their index among the `_pair_count` pairs (``B * H * (W - 1)`` horizontal, then
    ``B * (H - 1) * W`` vertical) and their flat pixel indices ``(front, other)``, the nearer
    triangle's pixel first: ``(K,)`` each. Where host reads are free: the pairs that differ
    are listed, then those of them to walk (two reads, and only those that differ tested)."""
    face = face_id.reshape(-1)
    differ = torch.cat([(face_id[..., :-1] != face_id[..., 1:]).reshape(-1),
                        (face_id[:, :, :-1] != face_id[:, :, 1:]).reshape(-1)])
    pair = torch.nonzero(differ).squeeze(1)
    front, other = _pair_pixels(pair, face_id, depth)
    keep = torch.nonzero(_walked(face.index_select(0, front), face.index_select(0, other), neighbour, silhouette,
                                 in_front)).squeeze(1)
    return tuple(t.index_select(0, keep) for t in (pair, front, other))


#: What the last frame of each shape (its ``face_id``'s, its faces' count, its device) told
#: `_walked_at_once`: how many pixel pairs it walked and the steps its walk needed.
_LAST_WALKS: dict[tuple, tuple[int, int]] = {}
#: The most shapes `_LAST_WALKS` holds; it starts again when full.
_WALKS_KEPT = 64
#: The pairs that `_walked_at_once` lists beyond those the last frame walked: a quarter more,
#: and at least this many.
PAIRS_MARGIN = 64


def _walked_at_once(face_id: Tensor, depth: Tensor, planes: Tensor, onward: Tensor, neighbour: Tensor,
                    silhouette: Tensor, in_front: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """`_pairs_listed` and their `_walk`, ``(pair, front, other, crossed)``, where a host read
    makes the device wait (a GPU): every pair is tested, and the frame reads the host once
    where it is like the frame of its shape before (`_LAST_WALKS`: a loop of frames). Those
    to walk are listed without a read, as many as the last frame walked and `PAIRS_MARGIN`
    more (the rest, ``pair`` `_pair_count`, meet no edge), and walk as far as the last
    frame's walk needed (`_walk_held`); the look at the walk reads how many there were.
    Where they were more, or on a shape's first frame, they are listed (a read) and walked
    again."""
    pairs = _pair_count(face_id)
    face = face_id.reshape(-1)
    front, other = _pair_pixels(torch.arange(pairs, device=face_id.device), face_id, depth)
    triangle, beyond = face.index_select(0, front), face.index_select(0, other)
    differ = triangle != beyond
    triangle = triangle.clamp(min=0)  # a face for every pair (those not walked stay there)
    walked = differ & _walked(triangle, beyond, neighbour, silhouette, in_front)
    key = tuple(face_id.shape), len(planes), str(face_id.device)
    listed, needed = _LAST_WALKS.get(key, (None, WALK_STEP_GROUP))
    for _ in range(2):  # as many as the last frame listed; then as they are, where they were more
        if listed is None:
            pair = torch.nonzero(walked).squeeze(1)
        else:
            pair = torch.nonzero_static(walked, size=listed, fill_value=pairs).squeeze(1)
        within = pair.clamp(max=pairs - 1)
        pair_front, pair_other = front.index_select(0, within), other.index_select(0, within)
        crossed, needed, (count,) = _walk_held(
            planes, onward, triangle.index_select(0, within),
            _ends(pair_front, pair_other, *face_id.shape[2:], planes.dtype), pair < pairs, needed, walked.sum()[None])
        if listed is None or count <= listed:
            break
        listed = None
    if len(_LAST_WALKS) >= _WALKS_KEPT:
        _LAST_WALKS.clear()
    _LAST_WALKS[key] = min(pairs, count + max(count // 4, PAIRS_MARGIN)), needed
    return pair, pair_front, pair_other, crossed


def _walked(triangle: Tensor, beyond: Tensor, neighbour: Tensor, silhouette: Tensor, in_front: Tensor) -> Tensor:
    """Whether the segments of pixel pairs that show different triangles, the nearer
    ``triangle`` and ``beyond`` (-1: background) ``(K,)``, are walked (`_pairs_listed`):
    ``triangle`` in front of the eye, and not joined to ``beyond`` across an edge that is no
    silhouette."""
    joined = ((neighbour.index_select(0, triangle) == beyond[:, None])
              & ~silhouette.index_select(0, triangle)).any(dim=1)
    return in_front.index_select(0, triangle) & ~joined


def _pair_pixels(pair: Tensor, face_id: Tensor, depth: Tensor) -> tuple[Tensor, Tensor]:
    """The flat pixel indices ``(front, other)`` ``(K,)`` of pairs ``pair`` ``(K,)`` (indices
    among the `_pair_count` pairs of ``face_id``, ``depth`` ``(B, 1, H, W)``), the nearer
    (or the only) triangle's pixel first."""
    batch, _, height, width = face_id.shape
    horizontal_pairs = batch * height * (width - 1)
    vertical = pair >= horizontal_pairs
    # Each axis' pairs as (image, row, column) of its first pixel, in images of W - 1 or W columns.
    index = torch.where(vertical, pair - horizontal_pairs, pair)
    columns = torch.where(vertical, width, width - 1)
    rows = torch.where(vertical, height - 1, height)
    first = index // (rows * columns) * (height * width) + index % (rows * columns) // columns * width \
        + index % columns
    second = first + torch.where(vertical, width, 1)
    face, near = face_id.reshape(-1), depth.reshape(-1)
    fa, fb = face.index_select(0, first), face.index_select(0, second)
    second_in_front = (fa < 0) | ((fb >= 0) & (near.index_select(0, second) < near.index_select(0, first)))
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
        fragments: the rasterization of ``faces`` ([`rasterize`][torchphong.raster.rasterize]).
        clip: ``(V, 4)`` clip coordinates of the vertices, as rasterized; gradients reach
            whatever they were computed from (vertex positions, camera matrices).
        faces: ``(F, 3)`` int64 vertex indices, as rasterized.
        welded: ``(V,)`` each vertex's representative, whose faces meet across their edges
            (`welded`); None welds by clip position.

    Returns:
        ``(B, C, H, W)``, differentiable with respect to ``image`` and ``clip``.
    """
    if image.ndim != 4 or image.shape[0] != fragments.face_id.shape[0] or image.shape[2:] != fragments.face_id.shape[2:]:
        raise InputError(f"antialias: image {tuple(image.shape)} does not match fragments "
                         f"{tuple(fragments.face_id.shape)} (B x C x H x W)")
    _, _, height, width = image.shape
    if len(faces) == 0:
        return image
    # Positions in pixels need float32 at least (float16 holds 1/2 pixel at 1024).
    geometry = torch.promote_types(image.dtype, torch.float32)
    x, y, in_front = screen_corners(clip.to(geometry), faces, height, width)
    winding = facing(x, y)
    planes = edge_planes(x, y, winding)
    # Traced, each data-dependent step is an operator whose outputs' shapes follow from its
    # inputs' (the crossings listed among every pixel pair); eagerly, the same functions are
    # called directly.
    traced = tracing()
    neighbour = (_EDGE_NEIGHBOURS if traced else edge_neighbours)(clip.detach(), faces, welded)
    crossing = (_OUTLINE_CROSSINGS if traced else outline_crossings)(
        fragments.face_id, fragments.depth, planes.detach(), x.detach(), y.detach(), in_front, neighbour, winding)
    return (_BLEND_OUTLINES if traced else _blend)(image, planes, *crossing)


def outline_crossings(face_id: Tensor, depth: Tensor, planes: Tensor, x: Tensor, y: Tensor, in_front: Tensor,
                      neighbour: Tensor, winding: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The pixel pairs whose segment may cross an outline, and the edge it crosses, without
    gradient: ``(front, other, crossed)`` ``(K,)`` each, the flat pixel indices of each
    pair's nearer and other pixel, and the edge ``3 * face + edge`` it is antialiased
    across, -1 for a pair that it found crosses none (`_listed_crossings`' arguments)."""
    return _listed_crossings(face_id, depth, planes, x, y, in_front, neighbour, winding)[1:]


def _listed_crossings(face_id: Tensor, depth: Tensor, planes: Tensor, x: Tensor, y: Tensor, in_front: Tensor,
                      neighbour: Tensor, winding: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """`outline_crossings`, and first each pair's index among every pair (the ``B * H *
    (W - 1)`` horizontal ones, then the vertical ones): ``(pair, front, other, crossed)``.
    The pairs walked are listed, those that meet no edge to antialias across with
    ``crossed`` -1: listing only the others would cost a host sync. On a device whose host
    reads wait, the list may end with entries of no pair (``pair`` `_pair_count`, the
    last pair's pixels, ``crossed`` -1: `_walked_at_once`).

    Args:
        face_id, depth: the fragments' ``(B, 1, H, W)``.
        planes: ``(F, 3, 3)`` the faces' edge planes (`edge_planes`); x, y: ``(F, 3)``
            their corners on the screen; in_front: ``(F,)`` whether each is in front of the
            eye (`screen_corners`); neighbour: ``(F, 3)`` (`edge_neighbours`);
            winding: ``(F,)`` (`facing`).
    """
    silhouette = silhouettes(neighbour, winding)
    batch, _, height, width = face_id.shape
    # Each segment is followed through the triangles it crosses to a silhouette edge.
    onward = torch.where(silhouette, -1, torch.where(in_front[neighbour.clamp(min=0)], neighbour, -2)).reshape(-1)
    if face_id.device.type in _host_facts.FREE_READ_DEVICES:
        pair, front, other = _pairs_listed(face_id, depth, neighbour, silhouette, in_front)
        crossed = _walk(planes, onward, face_id.reshape(-1).index_select(0, front),
                        _ends(front, other, height, width, planes.dtype))
    else:
        pair, front, other, crossed = _walked_at_once(face_id, depth, planes, onward, neighbour, silhouette, in_front)
    horizontal = pair < batch * height * (width - 1)
    # Each edge is antialiased across the axis it is closer to perpendicular to (as in
    # nvdiffrast): a steep edge by horizontal pairs, a flat one by vertical pairs.
    edge_id = crossed.clamp(min=0)
    face, start, end = edge_id // 3, (edge_id + 1) % 3, (edge_id + 2) % 3  # edge i: corners i+1 -> i+2
    steep = (y[face, end] - y[face, start]).abs() >= (x[face, end] - x[face, start]).abs()
    return pair, front, other, torch.where((crossed >= 0) & (steep == horizontal), crossed, -1)


def _ends(front: Tensor, other: Tensor, height: int, width: int, dtype: torch.dtype) -> Tensor:
    """``(K, 3, 2)`` the segments between the centres of pixels ``front`` and ``other``
    ``(K,)``: columns ``(x, y, 1)``, one per end."""
    ax, ay = _centre(front, height, width, dtype)
    bx, by = _centre(other, height, width, dtype)
    ones = torch.ones_like(ax)
    return torch.stack([torch.stack([ax, bx], 1), torch.stack([ay, by], 1), torch.stack([ones, ones], 1)], 1)


def _blend(image: Tensor, planes: Tensor, front: Tensor, other: Tensor, crossed: Tensor) -> Tensor:
    """``image`` ``(B, C, H, W)`` with the colours of each pair of pixels ``front, other``
    ``(K,)`` shared where its segment crosses the edge ``crossed`` ``(K,)`` of the faces'
    edge ``planes`` ``(F, 3, 3)``: the crossing ``t`` as a function of the planes (the
    gradient's path), and the pixel on the far side of the midpoint takes ``|t - 1/2|`` of
    the other's colour. Pairs with ``crossed`` -1 are left alone."""
    flat = image.flatten(2)  # (B, C, H * W)
    _, _, _, _, share, difference = _crossing_shares(image, planes, front, other, crossed)
    into_other = torch.where(share > 0, share, torch.zeros_like(share)) * difference
    into_front = torch.where(share < 0, share, torch.zeros_like(share)) * difference
    return _added_at_pixels(flat, torch.cat([other, front]), torch.cat([into_other, into_front])).view_as(image)


def _crossing_shares(image: Tensor, planes: Tensor, front: Tensor, other: Tensor,
                     crossed: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """What `_blend` computes per pair before it adds: ``(ends, at_a, at_b, ratio,
    share, difference)``, the segments (`_ends`, ``(K, 3, 2)``), the plane of the edge
    each crosses at its two ends and where along the segment it crosses (``(K,)`` each), the
    share ``(K, 1)`` (> 0: the edge lies in the other pixel's half; 0 where ``crossed`` is -1)
    and the colour difference ``(K, C)`` of the front and other pixels."""
    ends = _ends(front, other, *image.shape[2:], planes.dtype)
    crosses = crossed >= 0
    at_a, at_b = (planes.view(-1, 1, 3).index_select(0, crossed.clamp(min=0)) @ ends).squeeze(1).unbind(1)
    # A pair that crosses nothing gets a finite ratio (0), so that no gradient through it is 0 * inf.
    at_a, at_b = torch.where(crosses, at_a, 0.0), torch.where(crosses, at_b, -1.0)
    ratio = at_a / (at_a - at_b)
    share = (torch.where(crosses, ratio.clamp(-END_SLACK, 1 + END_SLACK) - 0.5, 0.0)).unsqueeze(1).to(image.dtype)
    flat = image.flatten(2)
    return ends, at_a, at_b, ratio, share, _at_pixels(flat, front) - _at_pixels(flat, other)


def _at_pixels(flat: Tensor, pixel: Tensor) -> Tensor:
    """``(K, C)`` the values of images ``flat`` ``(B, C, H * W)`` at flat pixel indices ``pixel`` ``(K,)``."""
    pixels = flat.shape[2]
    return flat[pixel // pixels, :, pixel % pixels]


def _added_at_pixels(flat: Tensor, pixel: Tensor, values: Tensor) -> Tensor:
    """Images ``flat`` ``(B, C, H * W)`` with ``values`` ``(K, C)`` added at flat pixel indices
    ``pixel`` ``(K,)`` (out of place)."""
    pixels = flat.shape[2]
    target, channel = pixel[:, None], torch.arange(flat.shape[1], device=flat.device)[None, :]
    return flat.index_put((target // pixels, channel, target % pixels), values, accumulate=True)


def _every_pair(face_id: Tensor, depth: Tensor, planes: Tensor, x: Tensor, y: Tensor, in_front: Tensor,
                neighbour: Tensor, winding: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """`outline_crossings` at every pixel pair, ``P = B * H * (W - 1) + B * (H - 1) *
    W`` of them (the operator ``torchphong::outline_crossings``): ``(P,)`` each, ``crossed``
    -1 where a pair crosses no outline (and pixel 0 twice where it was not walked)."""
    pair, *crossing = _listed_crossings(face_id, depth, planes, x, y, in_front, neighbour, winding)
    pairs = _pair_count(face_id) + 1  # and a last, where entries of no pair go (`_walked_at_once`)
    every = [face_id.new_zeros(pairs, dtype=torch.int64), face_id.new_zeros(pairs, dtype=torch.int64),
             face_id.new_full((pairs,), -1, dtype=torch.int64)]
    return tuple(whole.index_copy_(0, pair, part)[:-1] for whole, part in zip(every, crossing))


def _pair_count(face_id: Tensor) -> int:
    """The horizontal and vertical pixel pairs of images ``(B, 1, H, W)``."""
    batch, _, height, width = face_id.shape
    return batch * (height * (width - 1) + (height - 1) * width)


def _every_pair_shapes(face_id: Tensor, depth: Tensor, planes: Tensor, x: Tensor, y: Tensor, in_front: Tensor,
                       neighbour: Tensor, winding: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    pairs = _pair_count(face_id)
    return tuple(face_id.new_empty(pairs, dtype=torch.int64) for _ in range(3))


def _blend_every_pair(image: Tensor, planes: Tensor, front: Tensor, other: Tensor, crossed: Tensor) -> Tensor:
    """`_blend` of the pairs among ``front, other, crossed`` ``(P,)`` that cross an edge
    (``crossed`` -1 for the others): the operator ``torchphong::blend_outlines``."""
    return _blend(image, planes, *_crossing_pairs(front, other, crossed))


def _crossing_pairs(front: Tensor, other: Tensor, crossed: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``front, other, crossed`` at the pairs that cross an edge (``crossed`` >= 0)."""
    kept = torch.nonzero(crossed >= 0).squeeze(1)
    return tuple(t.index_select(0, kept) for t in (front, other, crossed))


def _blend_gradients(grad: Tensor, image: Tensor, planes: Tensor, front: Tensor, other: Tensor,
                     crossed: Tensor) -> tuple[Tensor, Tensor]:
    """The gradients of `_blend_every_pair` with respect to ``image`` and ``planes``,
    given ``grad`` ``(B, C, H, W)`` of its output (the operator
    ``torchphong::blend_outlines_backward``): the chain rule through `_blend`, step by
    step backwards, as autograd takes it eagerly."""
    front, other, crossed = _crossing_pairs(front, other, crossed)
    ends, at_a, at_b, ratio, share, difference = _crossing_shares(image, planes, front, other, crossed)
    flat_grad = grad.flatten(2)
    to_other, to_front = _at_pixels(flat_grad, other), _at_pixels(flat_grad, front)
    # Through the difference: each pair moves share x grad between its two pixels.
    moved = torch.where(share > 0, share, 0.0) * to_other + torch.where(share < 0, share, 0.0) * to_front
    image_grad = _added_at_pixels(flat_grad, torch.cat([front, other]), torch.cat([moved, -moved])).view_as(image)
    # Through the share: the clamp, the ratio at_a / (at_a - at_b), then the planes at both ends.
    share_grad = (difference * torch.where(share > 0, to_other, torch.where(share < 0, to_front, 0.0))).sum(dim=1)
    inside = (ratio >= -END_SLACK) & (ratio <= 1 + END_SLACK)
    ratio_grad = torch.where(inside, share_grad.to(ratio.dtype), 0.0) / (at_a - at_b) ** 2
    plane_grad = (-at_b * ratio_grad)[:, None] * ends[:, :, 0] + (at_a * ratio_grad)[:, None] * ends[:, :, 1]
    planes_grad = planes.new_zeros(planes.numel() // 3, 3).index_add_(0, crossed, plane_grad).view_as(planes)
    return image_grad, planes_grad


def _save_blend_inputs(ctx, inputs: tuple, output: Tensor) -> None:
    ctx.save_for_backward(*inputs)


def _blend_backward(ctx, grad: Tensor) -> tuple:
    image, planes, front, other, crossed = ctx.saved_tensors
    return *_BLEND_OUTLINES_BACKWARD(grad, image, planes, front, other, crossed), None, None, None


def _neighbour_shapes(clip: Tensor, faces: Tensor, welded: Tensor | None) -> Tensor:
    return faces.new_empty(faces.shape, dtype=torch.int64)


def _neighbours_copied(clip: Tensor, faces: Tensor, welded: Tensor | None) -> Tensor:
    """`edge_neighbours`, a copy (an operator's output is its own)."""
    return edge_neighbours(clip, faces, welded).clone()


_OUTLINE_CROSSINGS = operator("outline_crossings", _every_pair, _every_pair_shapes)
_EDGE_NEIGHBOURS = operator("edge_neighbours", _neighbours_copied, _neighbour_shapes)
_BLEND_OUTLINES = operator("blend_outlines", _blend_every_pair,
                           lambda image, planes, front, other, crossed: torch.empty_like(image),
                           backward=_blend_backward, setup_context=_save_blend_inputs)
_BLEND_OUTLINES_BACKWARD = operator(
    "blend_outlines_backward", _blend_gradients,
    lambda grad, image, planes, front, other, crossed: (torch.empty_like(image), torch.empty_like(planes)))
