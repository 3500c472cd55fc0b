"""A small, vectorized, pure-torch triangle rasterizer. It knows nothing about lighting.

It reads top to bottom as the classic steps:

1. **Clip** triangles against the near plane, and against a guard band `GUARD_BAND`
   pixels around the image (a triangle crossing a plane becomes one or two triangles; one
   wholly in front of ``near`` is dropped, one wholly beyond ``far`` too). The band keeps
   every corner drawn within reach of exact edge functions, however far out the mesh's
   corners project; it lies far outside the image, so it changes no pixel.
2. **Project** to screen space: ``x_screen = (x_ndc + 1) / 2 * W``,
   ``y_screen = (1 - y_ndc) / 2 * H`` (row 0 at the top), snapped to 1/256 pixel as GL
   implementations do. The snap makes the edge functions below integers (in 1/256^2
   square pixels), evaluated exactly in int64 on GPUs and float64 on CPUs (`edge_dtype`).
3. **Candidates**: for each row of pixel centres a triangle spans, the centres between its
   edges on that row; rows are grouped into chunks of about ``chunk_pixels`` candidates,
   so memory is bounded whatever the size of a triangle or an image. Large triangles
   (a box of `TILED_MIN_PIXELS` centres or more), where the tile kernel is compiled and on
   the CPU (whose host reads their lists of tiles for free), instead take every centre of
   the ``TILE x TILE`` tiles their box overlaps, less the tiles wholly outside one of their
   edges: one compiled loop per group of tiles keeps each centre's nearest fragment in a
   register.
4. **Inside test** on pixel centres ``(x + 0.5, y + 0.5)`` with integer edge functions and
   the top-left fill rule: a centre exactly on an edge shared by two triangles belongs to
   exactly one of them, so a closed mesh has no cracks and no double coverage.
5. **Depth test**: the view depth ``sum_i l_i d_i / w_i / sum_i l_i / w_i`` for the
   screen barycentrics ``l`` of the exact (unsnapped) corners, in float32 (`_depth`): the
   integer edge functions, corrected to the exact corners by small planes, weighted. The
   same steps either way a triangle is drawn, so the fragments are the same bits whichever
   way; the nearest fragment wins, ties to the lower face index, by a minimum of packed
   (depth bits, triangle) keys; fragments outside ``[near, far]`` are discarded.
6. **Perspective-correct barycentrics** of each pixel's winner (`_winner_bary`), in
   float32 from the same corrected edge functions: snapping decides coverage only.

Float64 is kept to the per-triangle set-up (clipping, projection, the planes) and to each
row's span; what runs per candidate pixel is integer or float32.

The output [`Fragments`][] name, per pixel, the face hit and its barycentrics with
respect to that *original* face (clipping is invisible to the caller). Nothing here is
differentiable: gradients reach vertex attributes through [`interpolate`][].
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Protocol

import torch
from torch import Tensor

from ._allocator import settle_malloc_thresholds
from ._checks import InputError
from . import _host_facts
from ._host_facts import carry, remember, remembered
from ._numerics import gradients_needed
from ._operators import expanded_zeros, operator
from ._tracing import tracing
from .compiled import compile_lazily, count_kernel_call, kernel_compiles, run_compiled, run_kernel

#: Screen coordinates are snapped to multiples of 1/SUBPIXEL pixel (8 sub-pixel bits, as in
#: Mesa and most GPUs): the edge functions are integers in units of 1/SUBPIXEL^2 square
#: pixels, exact in int64 for corners within 2^17 pixels of the image's corner, where the
#: guard band keeps them (for images up to 2^16 pixels across).
SUBPIXEL = 256
#: Default bound on the candidate (triangle, pixel) pairs examined at once; memory is
#: about 200 bytes per candidate.
DEFAULT_CHUNK_PIXELS = 1 << 18
#: Pixels are grouped in square tiles of TILE x TILE centres (see `_tile_keys`); a
#: power of two.
TILE = 8
#: Triangles whose pixel box holds at least this many centres are drawn tile by tile
#: (where that kernel is compiled); smaller ones on the centres of their rows.
TILED_MIN_PIXELS = 1024
#: The most triangles per tile that one call of the tile kernel tests; a tile with more takes
#: several calls.
TILE_TRIANGLES = 64


@dataclass(frozen=True)
class Fragments:
    """The nearest surface at every pixel of ``B`` images.

    Attributes:
        face_id: ``(B, 1, H, W)`` int64 index into the packed faces; -1 on the background.
        bary: ``(B, 3, H, W)`` perspective-correct barycentrics in that face; 0 on the background.
        depth: ``(B, 1, H, W)`` distance along the viewing axis; 0 on the background.
        mask: ``(B, 1, H, W)`` bool, True where a face covers the pixel centre.
        coverage: ``(B, 1, H, W)`` int64 number of drawn triangles covering each pixel
            centre (before the depth test), when asked for with ``count_coverage``; else None.
    """

    face_id: Tensor
    bary: Tensor
    depth: Tensor
    mask: Tensor
    coverage: Tensor | None = None


def _clip_to(clip: Tensor, depth: Tensor, bary: Tensor, distance: Tensor,
             crossing_depth: Tensor | None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Clip triangles to the side of a plane where ``distance >= 0``.

    Args:
        clip: ``(T, 3, 4)`` clip coordinates of each triangle's corners.
        depth: ``(T, 3)`` their view depth.
        bary: ``(T, 3, 3)`` each corner's barycentrics in the face the triangle comes from.
        distance: ``(T, 3)`` each corner's signed distance to the plane (affine in clip space).
        crossing_depth: ``(T,)`` the view depth of each triangle's crossings, where the plane
            is one of constant depth (the near plane: exactly ``near``); None to interpolate it.

    Returns:
        ``(clip, depth, bary, piece_of)`` of the ``T'`` triangles kept: ``(T', 3, 4)``,
        ``(T', 3)``, ``(T', 3, 3)``, and ``(T',)`` the triangle each comes from. A triangle
        with one corner outside becomes two, with two outside one, with three none. The host
        reads how many of each there are, once.
    """
    outside = distance < 0
    count = outside.sum(dim=1)
    sizes = count.new_zeros(4).scatter_add_(0, count, torch.ones_like(count)).tolist()
    whole, one, two, _ = torch.argsort(count, stable=True).split(sizes)
    pieces = [(clip.index_select(0, whole), depth.index_select(0, whole), bary.index_select(0, whole), whole)]
    for n_outside, chosen in ((1, one), (2, two)):
        if not len(chosen):
            continue
        # Roll the corners so that the lone corner (outside for 1, inside for 2) comes first;
        # a roll keeps the winding.
        lone = outside[chosen] if n_outside == 1 else ~outside[chosen]
        first = lone.to(torch.int64).argmax(dim=1)
        order = (first[:, None] + torch.arange(3, device=first.device)) % 3
        c = torch.take_along_dim(clip.index_select(0, chosen), order[:, :, None], dim=1)
        d = torch.take_along_dim(depth.index_select(0, chosen), order, dim=1)
        b = torch.take_along_dim(bary.index_select(0, chosen), order[:, :, None], dim=1)
        s = torch.take_along_dim(distance.index_select(0, chosen), order, dim=1)
        at_plane = None if crossing_depth is None else crossing_depth.index_select(0, chosen)

        def crossing(i: int, j: int) -> tuple[Tensor, Tensor, Tensor]:
            """Where edge (i, j) meets the plane, interpolated from the lesser of its ends in
            clip coordinates (compared as tuples), so that two triangles sharing the edge
            get bitwise the same point."""
            swap = _lexicographically_greater(c[:, i], c[:, j])
            pick = lambda t: (torch.where(swap.view(-1, *[1] * (t.ndim - 2)), t[:, j], t[:, i]),  # noqa: E731
                              torch.where(swap.view(-1, *[1] * (t.ndim - 2)), t[:, i], t[:, j]))
            (c_lo, c_hi), (d_lo, d_hi), (b_lo, b_hi), (s_lo, s_hi) = pick(c), pick(d), pick(b), pick(s)
            t = s_lo / (s_lo - s_hi)
            depth_there = d_lo + t * (d_hi - d_lo) if at_plane is None else at_plane
            return c_lo + t[:, None] * (c_hi - c_lo), depth_there, b_lo + t[:, None] * (b_hi - b_lo)

        ab, ac = crossing(0, 1), crossing(0, 2)
        corner = lambda k: (c[:, k], d[:, k], b[:, k])  # noqa: E731
        if n_outside == 1:  # corners 1, 2 inside: the quad (ab, 1, 2, ac) as two triangles
            triangles = [(ab, corner(1), corner(2)), (ab, corner(2), ac)]
        else:  # only corner 0 inside: the triangle (0, ab, ac)
            triangles = [(corner(0), ab, ac)]
        for tri in triangles:
            pieces.append((torch.stack([p for p, _, _ in tri], dim=1),
                           torch.stack([q.expand(len(chosen)) for _, q, _ in tri], dim=1),
                           torch.stack([r for _, _, r in tri], dim=1), chosen))
    return tuple(torch.cat(parts) for parts in zip(*pieces))


def _lexicographically_greater(a: Tensor, b: Tensor) -> Tensor:
    """``(T,)`` whether each row of ``a`` ``(T, K)`` comes after that of ``b`` as a tuple."""
    greater = torch.zeros(len(a), dtype=torch.bool, device=a.device)
    for k in reversed(range(a.shape[1])):
        greater = (a[:, k] > b[:, k]) | ((a[:, k] == b[:, k]) & greater)
    return greater


#: How far beyond the image (pixels) a drawn triangle may reach: corners farther out are
#: clipped to this band, so that every edge function the rasterizer evaluates is exact.
GUARD_BAND = 2**16


def _guard_distances(clip: Tensor, height: int, width: int) -> list[Tensor]:
    """``4 x (T, 3)``: each corner's signed distance, in clip space, to the four sides of the
    guard band (`GUARD_BAND` pixels around the image), positive within."""
    x, y, w = clip[..., 0], clip[..., 1], clip[..., 3]
    reach_x, reach_y = _band_reach(height, width)
    return [reach_x * w - x, reach_x * w + x, reach_y * w - y, reach_y * w + y]


def _band_reach(height: int, width: int) -> tuple[float, float]:
    """The guard band's edges in NDC: ``|x_ndc| <= reach_x`` and ``|y_ndc| <= reach_y`` within."""
    return 1.0 + 2.0 * GUARD_BAND / width, 1.0 + 2.0 * GUARD_BAND / height


def _clipping_needed(clip: Tensor, depth: Tensor, near: Tensor, height: int, width: int) -> Tensor:
    """``(2,)`` bool: whether triangles ``clip`` ``(F, 3, 4)`` (view depths ``depth``
    ``(F, 3)``, near distances ``near`` ``(F,)``) need clipping to the near plane, and to the
    guard band (`_clip`'s ``clips``)."""
    return torch.stack([(depth < near[:, None]).any(), _reaches_out_of_band(clip, height, width)])


def _clip(clip: Tensor, depth: Tensor, near: Tensor, height: int, width: int,
          clips: Sequence[bool]) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
    """Step 1: triangles clipped to ``depth >= near`` and to the guard band (`_guard_distances`).

    Args:
        clip: ``(F, 3, 4)`` clip coordinates of each face's corners; depth: ``(F, 3)`` their
            view depth; near: ``(F,)`` each face's near distance.
        clips: whether to clip to the near plane, and to the guard band, as read from
            `_clipping_needed`.

    Returns:
        ``(clip, depth, source, bary)`` of the ``T`` triangles kept: ``(T, 3, 4)``,
        ``(T, 3)``, ``(T,)`` the face each came from, and ``(T, 3, 3)`` the barycentrics
        of each corner with respect to that face, or None when no triangle was clipped
        (every corner is then its face's own corner).
    """
    source = torch.arange(len(clip), device=clip.device)
    clips_near, clips_band = clips
    if not (clips_near or clips_band):
        return clip, depth, source, None
    # A corner behind the eye has no meaningful distance to the band, so after near clipping
    # the band's sides are read again. (A crossing lies between its edge's ends: clipping to
    # one side puts no corner outside another.)
    bary = torch.eye(3, dtype=clip.dtype, device=clip.device).expand(len(clip), 3, 3)
    if clips_near:
        clip, depth, bary, piece_of = _clip_to(clip, depth, bary, depth - near[:, None], near)
        source = source.index_select(0, piece_of)
    sides = _out_of_band(clip, height, width).tolist()
    for side, needed in enumerate(sides):
        if needed:
            distance = _guard_distances(clip, height, width)[side]
            clip, depth, bary, piece_of = _clip_to(clip, depth, bary, distance, None)
            source = source.index_select(0, piece_of)
    return clip, depth, source, bary


def _reaches_out_of_band(clip: Tensor, height: int, width: int) -> Tensor:
    """``()`` bool: whether a corner of triangles ``clip`` ``(T, 3, 4)`` lies outside the
    guard band (`_out_of_band` in a few passes, for every frame)."""
    x, y, w = clip[..., 0], clip[..., 1], clip[..., 3]
    reach_x, reach_y = _band_reach(height, width)
    return (torch.maximum(x.abs() - reach_x * w, y.abs() - reach_y * w) > 0).any()


def _out_of_band(clip: Tensor, height: int, width: int) -> Tensor:
    """``(4,)`` bool: whether a corner of triangles ``clip`` ``(T, 3, 4)`` lies outside each
    side of the guard band."""
    return torch.stack(_guard_distances(clip, height, width)).lt(0).flatten(1).any(dim=1)


def face_corners(values: Tensor, faces: Tensor) -> Tensor:
    """Per-vertex ``values`` ``(V, *C)`` at each face's corners: ``(F, 3, *C)`` (one 1-D gather;
    advanced indexing by the ``(F, 3)`` faces was ~4x slower)."""
    return values.index_select(0, faces.reshape(-1)).view(len(faces), 3, *values.shape[1:])


def _starts(counts: Tensor) -> Tensor:
    """``(G,)`` where each of ``G`` groups of ``counts`` items starts in their concatenation."""
    return torch.cumsum(counts, 0) - counts


def _index_in_group(counts: Tensor, total: int) -> Tensor:
    """``(total,)`` each item's index within its group, for groups of ``counts`` ``(G,)``
    items, ``total`` in all."""
    return torch.arange(total, device=counts.device) - torch.repeat_interleave(_starts(counts), counts,
                                                                                output_size=total)


def _edge(ax: Tensor, ay: Tensor, bx: Tensor, by: Tensor, px: Tensor, py: Tensor) -> Tensor:
    """Twice the signed area of (a, b, p); positive when p is to the left of a -> b with y down."""
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


def pixel_coordinates(x: Tensor, y: Tensor, w: Tensor, height: int, width: int) -> tuple[Tensor, Tensor]:
    """Clip coordinates ``x, y, w`` on the screen, in pixels: ``x`` right, ``y`` down, pixel
    ``(i, j)``'s centre at ``(i + 1/2, j + 1/2)``."""
    return (x / w + 1.0) * (0.5 * width), (1.0 - y / w) * (0.5 * height)


def _edge_planes(x: Sequence[Tensor], y: Sequence[Tensor], scale: Tensor) -> list[list[Tensor]]:
    """For edge ``i`` (corners ``i+1 -> i+2``) the ``[A, B, C]`` of
    ``scale * _edge(a, b, p) = A p_x + B p_y + C``, from the corners' ``x, y`` (3 x ``(T,)``)
    and ``scale`` ``(T,)``: ``3 x 3 x (T,)``."""
    planes = []
    for i in range(3):
        ax, ay, bx, by = x[(i + 1) % 3], y[(i + 1) % 3], x[(i + 2) % 3], y[(i + 2) % 3]
        coef_x, coef_y = -(by - ay), bx - ax
        planes.append([coef_x * scale, coef_y * scale, -(coef_x * ax + coef_y * ay) * scale])
    return planes


def _owns_tie(normal_x: Tensor, normal_y: Tensor) -> Tensor:
    """Top-left rule: whether a centre exactly on an edge belongs to the triangle.

    ``(normal_x, normal_y)`` is the edge's inward normal (the ``A, B`` of its oriented edge
    function). The centre belongs if the interior lies to the right of the edge (a left
    edge: normal x > 0) or below a horizontal edge (a top edge: normal x = 0, y > 0). The
    triangle on the other side of the edge has the opposite normal, so exactly one of the
    two owns the centre.
    """
    return (normal_x > 0) | ((normal_x == 0) & (normal_y > 0))


def _plane_columns(planes: Tensor, tri: Tensor) -> Tensor:
    """The plane coefficients ``(T, K)`` of triangles ``tri`` ``(N,)`` as ``K`` columns ``(K, N)``.

    Compiled, each triangle's row is gathered inside the loop; eager passes are faster over
    contiguous columns, so eagerly the columns are gathered as such, by ``torch.gather``
    (1.6-3x faster than ``index_select`` along the columns' axis, measured).
    """
    if tracing():
        return planes.index_select(0, tri).t()
    return torch.gather(planes.t(), 1, tri.expand(planes.shape[1], -1))


def _row_span_pixels(edges: Tensor, row_tri: Tensor, row_y: Tensor, width: int) -> tuple[Tensor, Tensor]:
    """The first column and the number of the pixel centres of the rows ``row_y`` ``(R,)``
    that their triangles ``row_tri`` ``(R,)`` span, from the triangles' integer edge
    functions ``(T, 9)`` (`_Triangles`): ``(R,)`` int64 each. Per row, in the edges' type:
    exactly in int64; in float64 with a margin (the inside test decides).

    On the row, edge ``a i + b j + c > 0`` bounds the column ``i`` from below where
    ``a > 0``, from above where ``a < 0``, and holds everywhere or nowhere where ``a = 0``.
    """
    edge = _plane_columns(edges, row_tri)  # (9, R): a, b, c of each edge
    row = row_y.to(edges.dtype)
    exact = not edges.dtype.is_floating_point
    below, above, holds = [], [], []  # per edge (R,): the bounds on the column, and a = 0 edges' verdict
    for a, b, c in (edge[3 * i:3 * i + 3] for i in range(3)):
        on_row = b * row + c  # exact
        divisor = torch.where(a == 0, 1, a)
        if exact:  # a i + on_row > 0: i >= floor(-on_row / a) + 1 for a > 0, i <= ceil(-on_row / a) - 1 for a < 0
            quotient = torch.div(-on_row, divisor, rounding_mode="floor")
            first, last = quotient + 1, quotient - (quotient * divisor == -on_row).to(quotient.dtype)
        else:  # the column where a sloped edge is 0, either side of it within a margin
            crossing = -on_row / divisor
            first, last = torch.ceil(crossing - 1e-6), torch.floor(crossing + 1e-6)
        below.append(torch.where(a > 0, first, -(2 * width)))
        above.append(torch.where(a < 0, last, 2 * width))
        holds.append((a != 0) | (on_row > 0))
    lo = torch.maximum(torch.maximum(below[0], below[1]), below[2]).clamp(0, width).to(torch.int64)
    hi = torch.minimum(torch.minimum(above[0], above[1]), above[2]).clamp(-1, width - 1).to(torch.int64)
    open_row = holds[0] & holds[1] & holds[2]
    return lo, torch.where(open_row, (hi - lo + 1).clamp(min=0), 0)


_compiled_row_span_pixels = compile_lazily(_row_span_pixels, dynamic=True)

#: The host fact (`torchphong._host_facts`) of a mask, or of flat face ids: the flat indices of
#: its covered pixels.
_COVERED = "covered pixels"
#: Sentinel depth-test key of a pixel no triangle reached.
NEVER = torch.iinfo(torch.int64).max


def _depth(edges: Sequence[Tensor], terms: Sequence[Tensor], u: Tensor, v: Tensor) -> Tensor:
    """Step 5 at candidates: the view depth, float32, ``sum_i e_i d_i / w_i / sum_i e_i / w_i``
    for the exact corners' edge functions ``e_i``, from `_Triangles`' ``depth_terms``.

    ``edges``: the three snapped edge functions (integers, `edge_dtype`); ``terms``: the 12
    depth terms of the candidates' triangles (numerator, then denominator); ``u, v``: float32,
    each centre's offset in pixels from its triangle's box's first centre. Rows and tiles
    evaluate it in these steps, so a triangle gives the same depth bits either way. Inside a
    triangle the weighted edge functions are positive and the corrections small, so float32
    keeps the depth to about 1e-7.
    """
    e = [edge.to(torch.float32) for edge in edges]
    numerator, denominator = ((w0 * e[0] + w1 * e[1] + w2 * e[2]) + (a * u + (b * v + c))
                              for w0, w1, w2, a, b, c in (terms[:6], terms[6:]))
    return numerator / denominator


def _keys(edges: Sequence[Tensor], depth: Tensor, tri: Tensor, near: Tensor, far: Tensor) -> Tensor:
    """Step 4 and the depth test's key at candidates: ``(depth float32 bits << 32) | tri``, or
    `NEVER` outside the triangle or ``[near, far]``.

    ``edges``: the three edge functions (integers, positive inside, the top-left rule folded in);
    ``depth``: float32 (`_depth`).
    """
    inside = torch.minimum(torch.minimum(edges[0], edges[1]), edges[2]) > 0
    bits = depth.view(torch.int32).to(torch.int64)  # positive floats sort as their bits
    return torch.where(inside & (depth >= near) & (depth <= far), (bits << 32) | tri, NEVER)


def _counted(name: str, eager: Callable, compiled: Callable, *args):
    """``eager(*args)``, one call of kernel ``name`` towards compiling it in the background."""
    count_kernel_call(name, compiled, args)
    return eager(*args)


def _row_keys(edges: Tensor, depth_terms: Tensor, origins: Tensor, tri_near: Tensor, tri_far: Tensor,
              row_tri: Tensor, row_y: Tensor, row_start: Tensor, row_of: Tensor) -> tuple[Tensor, Tensor]:
    """`_keys` of ``N`` candidates on row spans, and their columns: ``(N,)`` each.

    Args:
        edges, depth_terms: ``(T, 9)`` and ``(T, 12)`` the triangles' edge functions, ``a, b,
            c`` of each, and depth terms (`_Triangles`); origins: ``(T, 2)`` int64 the
            column and row of their boxes' first centres;
            tri_near, tri_far: ``(T,)`` the clipping distances of each triangle's image.
        row_tri, row_y: ``(R,)`` each row's triangle and its row of pixels; row_start:
            ``(R,)`` the column of its first candidate minus that candidate's index.
        row_of: ``(N,)`` each candidate's row.
    """
    tri, y = row_tri.index_select(0, row_of), row_y.index_select(0, row_of)
    px = row_start.index_select(0, row_of) + torch.arange(len(row_of), device=row_of.device)
    edge = _plane_columns(edges, tri)  # (9, N), exact integers
    column, row = px.to(edges.dtype), y.to(edges.dtype)
    inside = [edge[3 * i] * column + (edge[3 * i + 1] * row + edge[3 * i + 2]) for i in range(3)]
    x0, y0 = _plane_columns(origins, tri)
    depth = _depth(inside, _plane_columns(depth_terms, tri), (px - x0).float(), (y - y0).float())
    return _keys(inside, depth, tri, tri_near.index_select(0, tri), tri_far.index_select(0, tri)), px


def _tile_keys(edge: Tensor, edge_origin: Tensor, depth_terms: Tensor, box_offset: Tensor, tri: Tensor,
               offsets: Tensor, tile_near: Tensor, tile_far: Tensor) -> Tensor:
    """The nearest `_keys` at the ``TILE x TILE`` centres of ``n`` tiles, over ``K``
    triangles each: ``(n, TILE * TILE)``.

    Compiled, this is one loop over the centres with the triangles innermost, which keeps
    the nearest key in a register: no candidate is written to memory.

    Args:
        edge, depth_terms: ``(n, K, 3, 3)`` and ``(n, K, 2, 6)`` the triangles' edge
            functions and depth terms (`_Triangles`); edge_origin, box_offset: ``(n, K, 3)``
            the edge functions' values on the tile's first centre and ``(n, K, 2)`` float32
            that centre's offset from the triangle's box's first centre (`_tile_pairs`);
            tri: ``(n, K)`` the triangles.
        offsets: ``(2, TILE * TILE, 1)`` int64, the centres' columns and rows in the tile.
        tile_near, tile_far: ``(n, 1, 1)`` the clipping distances of each tile's image.
    """
    edge, edge_origin, depth_terms, box_offset = (t[:, None] for t in (edge, edge_origin, depth_terms, box_offset))
    dx, dy = offsets.to(edge.dtype)  # (TILE * TILE, 1) each
    inside = [edge_origin[..., i] + edge[..., i, 0] * dx + edge[..., i, 1] * dy
              for i in range(3)]  # 3 x (n, TILE * TILE, K), exact
    u, v = (box_offset[..., k] + offsets[k].float() for k in range(2))  # exact: small integers
    depth = _depth(inside, depth_terms.flatten(-2).unbind(-1), u, v)
    return _keys(inside, depth, tri[:, None], tile_near, tile_far).amin(dim=2)


def _winner_bary(tris: _Triangles, tri: Tensor, hit: Tensor, height: int, width: int) -> list[Tensor]:
    """Step 6 at the ``M`` pixels ``hit`` (flat indices) won by triangles ``tri`` ``(M,)``:
    ``3 x (M,)`` perspective-correct barycentrics in the winner's face, in the dtype of
    `_Triangles`' ``bary_terms``.

    A quantity affine over the 3D triangle is not affine over its perspective image;
    ``value / w`` is (``w`` the clip w, the view depth under perspective). So the 3D
    barycentrics are ``(e_i / w_i) / sum_j (e_j / w_j)``, for the exact corners' edge
    functions ``e_i`` (proportional to the screen barycentrics): the snapped ones, exact,
    plus their corrections (`_Triangles`' ``bary_terms``), each term positive or small.
    """
    edge = tris.edges.index_select(0, tri)  # (M, 3, 3)
    column, row = _pixel_of(hit, height, width, edge.dtype)
    snapped = [edge[:, i, 0] * column + (edge[:, i, 1] * row + edge[:, i, 2]) for i in range(3)]  # exact
    origin = tris.box.index_select(0, tri)
    terms = tris.bary_terms.index_select(0, tri)  # (M, 3, 4)
    u, v = (column - origin[:, 0]).to(terms.dtype), (row - origin[:, 2]).to(terms.dtype)
    weighted = [(snapped[i].to(terms.dtype) + (terms[:, i, 0] * u + (terms[:, i, 1] * v + terms[:, i, 2])))
                * terms[:, i, 3] for i in range(3)]
    total = weighted[0] + weighted[1] + weighted[2]
    bary = [value / total for value in weighted]
    if tris.corner_bary is None:
        return bary
    # Clipped triangles: back to the barycentrics of their face.
    corner = tris.corner_bary.index_select(0, tri).to(terms.dtype)  # (M, 3 corners, 3)
    return [bary[0] * corner[:, 0, j] + bary[1] * corner[:, 1, j] + bary[2] * corner[:, 2, j] for j in range(3)]


def _pixel_of(flat: Tensor, height: int, width: int, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """The column and the row in its image of each flat pixel index ``flat`` ``(M,)`` of a
    ``B x height x width`` batch, in ``dtype`` (`edge_dtype`; a float type holds them
    exactly, and divides as vectors where integers do not)."""
    if not dtype.is_floating_point:
        row = flat // width
        return flat - row * width, row % height
    flat = flat.to(dtype)
    row = torch.floor((flat + 0.5) / width)  # the row among all images' rows
    return flat - row * width, row - torch.floor((row + 0.5) / height) * height


def _winners_covered(tris: _Triangles, key: Tensor, height: int,
                     width: int) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
    """Step 6 from the depth-test keys ``(P,)`` of ``P`` pixels, at the covered ones only:
    ``(face, bary, depth, hit)``, ``(P,)`` int64 (-1 on the background), ``(3, P)``
    (`_winner_bary`'s dtype), ``(P,)`` float32 (0 on the background) and ``(N,)`` the flat
    indices of the ``N`` covered pixels."""
    hit = torch.nonzero(key != NEVER).squeeze(1)
    tri = key.index_select(0, hit) & 0xFFFFFFFF
    bary = torch.zeros(3, len(key), dtype=tris.bary_terms.dtype, device=key.device)
    bary.index_copy_(1, hit, torch.stack(_winner_bary(tris, tri, hit, height, width)))
    face = torch.full_like(key, -1).index_copy_(0, hit, tris.source.index_select(0, tri))
    depth = torch.where(face >= 0, (key >> 32).to(torch.int32).view(torch.float32), 0.0)
    return face, bary, depth, hit


def _winners_every_pixel(tris: _Triangles, key: Tensor, height: int,
                         width: int) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
    """`_winners_covered` as one loop over every pixel (for ``torch.compile``): the
    same values, without gathering the covered pixels and scattering back, and so without
    their list (None)."""
    hit = key != NEVER
    tri = torch.where(hit, key & 0xFFFFFFFF, 0)
    # Channel by channel: a (3, P) expression would be one loop per channel, each redoing the gathers.
    bary = torch.stack([torch.where(hit, channel, 0.0) for channel in
                        _winner_bary(tris, tri, torch.arange(len(key), device=key.device), height, width)])
    face = torch.where(hit, tris.source.index_select(0, tri), -1)
    depth = torch.where(hit, (key >> 32).to(torch.int32).view(torch.float32), 0.0)
    return face, bary, depth, None


# Each a few fused loops where eager takes a dozen passes; compiled on request (see
# torchphong.compiled.run_kernel).
_compiled_row_keys = compile_lazily(_row_keys, dynamic=True)
_compiled_tile_keys = compile_lazily(_tile_keys, dynamic=True)
_compiled_winners = compile_lazily(_winners_every_pixel, dynamic=True)


@dataclass(frozen=True)
class _Triangles:
    """The ``T`` triangles in screen space: those drawn, in the order of their source faces,
    then those not drawn, each with an empty box.

    Attributes:
        edges: ``(T, 3, 3)`` (`edge_dtype`), the ``(a, b, c)`` of the edge functions ``a i + b j + c``
            of the snapped corners at the centre of pixel ``(i, j)``, in units of
            1/SUBPIXEL^2 square pixels: times the orientation, so positive inside; edge ``i``
            opposite corner ``i``; the top-left rule folded into ``c``.
        depth_terms: ``(T, 2, 6)`` float32, the numerator and denominator of the view depth
            (`_depth`): each the weights of the three edge functions, then the ``(a, b, c)``
            of its correction plane over the offset from the box's first centre.
        bary_terms: ``(T, 3, 4)`` float32 (float64 for float64 barycentrics), per edge the
            ``(a, b, c)`` of the plane that corrects it to the exact corners' edge function
            (over that offset), and the reciprocal clip ``w`` of the corner opposite
            (`_winner_bary`).
        box: ``(T, 4)`` int64 ``x0, x1, y0, y1`` of the pixel centres the
            snapped triangle's bounding box holds; ``0, -1, 0, -1`` (none) for a triangle
            not drawn.
        source, image: ``(T,)`` the face each came from and the image it is drawn into.
        corner_bary: ``(T, 3, 3)`` barycentrics of each corner in its face, or None when no
            triangle was clipped.
    """

    edges: Tensor
    depth_terms: Tensor
    bary_terms: Tensor
    box: Tensor
    source: Tensor
    image: Tensor
    corner_bary: Tensor | None


def _centre_range(corners: Sequence[Tensor], size: int) -> tuple[Tensor, Tensor]:
    """The first and last pixel centre (of ``size``) between the least and greatest of three
    corners' coordinates, 3 x ``(T,)``: float64 ``(T,)`` each, none where the first is after
    the last."""
    lowest = torch.minimum(torch.minimum(corners[0], corners[1]), corners[2])
    highest = torch.maximum(torch.maximum(corners[0], corners[1]), corners[2])
    return torch.ceil(lowest - 0.5).clamp(min=0), torch.floor(highest - 0.5).clamp(max=size - 1)


def _screen_corners(clip: Tensor, height: int, width: int,
                    cull_backfaces: bool) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Step 2 for triangles of clip-space corners ``clip`` ``(N, 3, 4)``: the corners on the
    screen, snapped to 1/SUBPIXEL pixel for the coverage test and exact for the
    barycentrics (so depth and attributes carry no snapping error), and which to draw.

    Returns:
        ``(x, y, area, exact_x, exact_y, exact_area, box, drawn)``: the snapped corners
        ``(N, 3)`` each and twice their signed area ``(N,)``, the same of the exact corners,
        the first and last columns and rows of pixel centres in the snapped corners' box
        ``(N, 4)`` (float64), and ``(N,)`` bool: the triangles that face the right way (any,
        without culling), are not degenerate, whose area is finite, and whose box holds a
        pixel centre of the image.
    """
    exact_x, exact_y = zip(*(pixel_coordinates(c[:, 0], c[:, 1], c[:, 3], height, width) for c in clip.unbind(1)))
    x = [torch.round(t * SUBPIXEL) / SUBPIXEL for t in exact_x]
    y = [torch.round(t * SUBPIXEL) / SUBPIXEL for t in exact_y]
    area = _edge(x[0], y[0], x[1], y[1], x[2], y[2])
    exact_area = _edge(exact_x[0], exact_y[0], exact_x[1], exact_y[1], exact_x[2], exact_y[2])
    # Edge functions times the orientation are positive inside either winding. With y
    # down, counter-clockwise in NDC (front facing) has negative area here. A triangle whose
    # box holds no centre of the image covers none (small or off-screen ones): no planes.
    columns, rows = _centre_range(x, width), _centre_range(y, height)
    holds_centre = (columns[0] <= columns[1]) & (rows[0] <= rows[1])
    # A triangle whose corners lie so far out that its area overflows float64 (a field of
    # view of 1e-300 degrees, say) has no usable edge functions: it is not drawn.
    finite = torch.isfinite(area) & torch.isfinite(exact_area)
    drawn = ((area < 0) if cull_backfaces else (area != 0)) & (exact_area != 0) & holds_centre & finite
    return (torch.stack(x, 1), torch.stack(y, 1), area, torch.stack(exact_x, 1), torch.stack(exact_y, 1), exact_area,
            torch.stack([*columns, *rows], 1), drawn)


_compiled_screen_corners = compile_lazily(_screen_corners, dynamic=True)


@dataclass(frozen=True)
class _Drawing:
    """How a frame's triangles (`_Triangles`, in their order) are drawn, read by the host
    at once before any is drawn.

    Attributes:
        rows: ``(T,)`` the rows of pixel centres each triangle is drawn on (`_draw_rows`):
            its box's, 0 for one not drawn or drawn tile by tile.
        total_rows: their sum.
        tiled: ``(S,)`` the triangles drawn tile by tile (`_draw_tiles`).
    """

    rows: Tensor
    total_rows: int
    tiled: Tensor


def _screen_triangles(verts_clip: Tensor, verts_depth: Tensor, faces: Tensor, face_batch: Tensor, *, height: int,
                      width: int, near: Tensor, far: Tensor, cull_backfaces: bool, bary_dtype: torch.dtype,
                      tile_chunk: int | None = None) -> tuple[_Triangles, _Drawing]:
    """Steps 1 and 2, and each triangle's planes and box (see `_Triangles`; its ``bary_terms`` in
    ``bary_dtype``), and how they are drawn: those whose box holds `TILED_MIN_PIXELS`
    centres or more, and `tile_chunk` (``chunk_pixels``) tiles at most, tile by tile where
    ``tile_chunk`` is given, the others on rows.

    A triangle not drawn (facing away under culling, degenerate, holding no pixel centre, or
    wholly beyond far) keeps its place with an empty box, so that it has no candidate:
    dropping it would make the host wait for the count of those drawn. The triangles are
    first put on the screen unclipped, and whether they need clipping is read with their
    sizes (one host read); where they do, they are clipped and put on the screen again.
    """
    corners_clip, corners_depth = face_corners(verts_clip, faces), face_corners(verts_depth, faces)
    face_near = near.index_select(0, face_batch)
    beyond = (corners_depth > far.index_select(0, face_batch)[:, None]).all(dim=1)
    # Read with the first pass's sizes; none is read with the second's.
    needed = _clipping_needed(corners_clip, corners_depth, face_near, height, width)
    clips = (False, False)
    for _ in range(2):  # unclipped; then clipped, where the first read says they need it
        # 1. Clip to the near plane and the guard band.
        clip, depth, source, corner_bary = _clip(corners_clip, corners_depth, face_near, height, width, clips)
        # 2. Screen space.
        x, y, area, exact_x, exact_y, exact_area, box, drawn = run_kernel(
            "raster.screen", _screen_corners, _compiled_screen_corners, clip, height, width, cull_backfaces)
        hidden = ~(drawn & ~beyond.index_select(0, source))[:, None]
        box = torch.where(hidden, box.new_tensor([0.0, -1.0, 0.0, -1.0]), box)
        rows = (box[:, 3] - box[:, 2] + 1).to(torch.int64)
        tiled = None if tile_chunk is None else _drawn_in_tiles(box, tile_chunk)
        if tiled is not None:
            rows = torch.where(tiled, 0, rows)
        sizes = torch.stack([rows.sum(), rows.new_zeros(()) if tiled is None else tiled.sum()])
        *clips_read, total_rows, tiled_count = torch.cat([needed, sizes]).tolist()
        if not any(clips_read):
            break
        clips, needed = tuple(clips_read), needed[:0]
    x, y, exact_x, exact_y = (t.masked_fill(hidden, 0.0) for t in (x, y, exact_x, exact_y))  # finite planes
    # Those drawn first (their tables stay as compact as if the others were dropped), in the
    # order of the source faces (clipping appends its pieces): the depth test's ties then go
    # to the lower face.
    order = torch.argsort(source + hidden[:, 0] * len(faces), stable=True)
    edges, depth_terms, bary_terms = run_kernel(
        "raster.triangles", _triangle_planes, _compiled_triangle_planes, order, x, y, area, exact_x, exact_y,
        clip[..., 3].masked_fill(hidden, 1.0), depth, box)
    box = box.index_select(0, order).to(torch.int64)  # within the image, or empty
    source, rows = source.index_select(0, order), rows.index_select(0, order)
    triangles = _Triangles(edges=edges, depth_terms=depth_terms, bary_terms=bary_terms.to(bary_dtype), box=box,
                           source=source, image=face_batch.index_select(0, source),
                           corner_bary=None if corner_bary is None else corner_bary.index_select(0, order))
    # The tiled triangles' indices, without a host read: those tiled sort first.
    tiled = torch.argsort(~tiled.index_select(0, order), stable=True)[:tiled_count] if tiled_count else order[:0]
    return triangles, _Drawing(rows=rows, total_rows=total_rows, tiled=tiled)


def _drawn_in_tiles(box: Tensor, tile_chunk: int) -> Tensor:
    """``(T,)`` bool: whether each triangle of pixel boxes ``box`` ``(T, 4)`` is drawn tile by
    tile (`_screen_triangles`), with at most ``tile_chunk`` tiles."""
    return (_box_cells(box) >= TILED_MIN_PIXELS) & (_box_cells(box // TILE) <= tile_chunk)


def _triangle_planes(order: Tensor, x: Tensor, y: Tensor, area: Tensor, exact_x: Tensor, exact_y: Tensor,
                     clip_w: Tensor, depth: Tensor, box: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The per-triangle set-up of the triangles ``order`` ``(T,)`` (see `_Triangles`), from the
    screen corners of all: ``x, y`` snapped and ``exact_x, exact_y`` ``(N, 3)``, the snapped
    corners' area ``(N,)``, ``clip_w, depth`` ``(N, 3)`` and the boxes ``(N, 4)``. In float64;
    what the pixels read is stored in float32 (the edge functions in `edge_dtype`).

    Column by column (each a ``(T,)`` tensor, stacked at the end): compiled, that is one
    loop over the triangles, where ``(T, 3, 3)`` expressions redo their shared terms per
    element.

    Returns:
        ``(edges, depth_terms, bary_terms)``: ``(T, 3, 3)`` (`edge_dtype`), ``(T, 2, 6)`` float32
        and ``(T, 3, 4)`` float64.
    """
    x, y, exact_x, exact_y, clip_w, depth, box = (t.index_select(0, order)
                                                  for t in (x, y, exact_x, exact_y, clip_w, depth, box))
    orientation = torch.sign(area.index_select(0, order))
    snapped = [(t * SUBPIXEL).to(torch.int64).unbind(1) for t in (x, y)]  # exact: multiples of 1/SUBPIXEL
    edges = _integer_edges(*snapped, orientation.to(torch.int64))
    # Each exact edge function less the snapped one (with its tie-breaking 1), as a plane over
    # the offset (u, v) from the box's first centre (x0, y0): small, so float32 holds it.
    x0, y0 = box[:, 0], box[:, 2]
    exact_x, exact_y = exact_x.unbind(1), exact_y.unbind(1)
    scale = orientation * SUBPIXEL**2
    correction = []
    for i, (a, b, c) in enumerate(edges):
        ax, ay, bx, by = exact_x[(i + 1) % 3], exact_y[(i + 1) % 3], exact_x[(i + 2) % 3], exact_y[(i + 2) % 3]
        exact_a, exact_b = -(by - ay) * scale, (bx - ax) * scale
        exact_there = ((bx - ax) * (y0 + 0.5 - ay) - (by - ay) * (x0 + 0.5 - ax)) * scale
        snapped_there = a.double() * x0 + (b.double() * y0 + c.double())  # exact: an integer below 2^53
        correction.append([exact_a - a.double(), exact_b - b.double(), exact_there - snapped_there])
    # The view depth is sum_i e_i d_i / w_i over sum_i e_i / w_i for the exact edge functions
    # e_i (proportional to the screen barycentrics): each a weighted sum of the snapped ones
    # and one plane that sums their corrections.
    ws, depths = clip_w.unbind(1), depth.unbind(1)
    depth_terms = []
    for weight in ([depths[i] / ws[i] for i in range(3)], [1.0 / ws[i] for i in range(3)]):
        depth_terms += weight + [weight[0] * correction[0][k] + weight[1] * correction[1][k]
                                 + weight[2] * correction[2][k] for k in range(3)]
    bary_terms = [term for i in range(3) for term in (*correction[i], 1.0 / ws[i])]
    edges = torch.stack([coef for edge in edges for coef in edge], dim=1).view(-1, 3, 3)
    return (edges.to(edge_dtype(edges.device)), torch.stack(depth_terms, dim=1).float().view(-1, 2, 6),
            torch.stack(bary_terms, dim=1).view(-1, 3, 4))


def edge_dtype(device: torch.device) -> torch.dtype:
    """The type the edge functions are held and evaluated in on ``device``. They are integers
    (`_integer_edges`) below 2^53 in magnitude at every pixel centre of an image up to 2^16
    pixels across (the guard band keeps corners within 2^17 pixels), every partial sum too,
    so int64 and float64 both hold them exactly. GPUs take int64 (consumer GPUs run float64 at
    1/32-1/64 of float32's rate); CPUs take float64, whose vector units multiply faster than
    int64's (AVX2 has no 64-bit integer multiply)."""
    return torch.float64 if device.type == "cpu" else torch.int64


def _integer_edges(x: Sequence[Tensor], y: Sequence[Tensor], orientation: Tensor) -> list[list[Tensor]]:
    """For edge ``i`` (corners ``i+1 -> i+2``) the ``[A, B, C]`` of ``A i + B j + C``, twice the
    signed area of the edge and the centre of pixel ``(i, j)`` in 1/SUBPIXEL^2 square pixels,
    times ``orientation`` (+-1, so positive inside), with the top-left rule folded into ``C``:
    ``3 x 3 x (T,)`` int64, from the snapped corners in 1/SUBPIXEL pixels ``x, y`` (3 x ``(T,)``
    int64). Exact: integers throughout."""
    half = SUBPIXEL // 2  # a centre's offset from its pixel's corner
    edges = []
    for i in range(3):
        ax, ay, bx, by = x[(i + 1) % 3], y[(i + 1) % 3], x[(i + 2) % 3], y[(i + 2) % 3]
        across, down = (bx - ax) * orientation, (by - ay) * orientation
        normal_x, normal_y = -down * SUBPIXEL, across * SUBPIXEL
        # "e > 0, or e = 0 on an edge the triangle owns" is, for integers, the one test "e + 1 > 0".
        edges.append([normal_x, normal_y, across * (half - ay) - down * (half - ax) + _owns_tie(normal_x, normal_y)])
    return edges


_compiled_triangle_planes = compile_lazily(_triangle_planes, dynamic=True)


def _draw_rows(tris: _Triangles, rows: Tensor, total_rows: int, key: Tensor, coverage: Tensor | None, *, height: int,
               width: int, near: Tensor, far: Tensor, chunk_pixels: int, discard: Discard | None = None) -> None:
    """Steps 3-5 on rows of pixels: the centres on the first ``rows`` ``(T,)`` rows of each
    triangle's box (all of them, or none: `_Drawing`; ``total_rows`` in all), in chunks of
    about ``chunk_pixels``, min-reduced into ``key`` ``(B*H*W,)`` (and counted into
    ``coverage``); fragments that ``discard`` says fail their alpha test take no part in the
    depth test."""
    device = key.device
    edges, depth_terms, origins = tris.edges.reshape(-1, 9), tris.depth_terms.reshape(-1, 12), tris.box[:, 0::2]
    tri_near, tri_far = near.index_select(0, tris.image), far.index_select(0, tris.image)
    item_tri = torch.repeat_interleave(torch.arange(len(rows), device=device), rows, output_size=total_rows)
    item_y = torch.repeat_interleave(tris.box[:, 2], rows, output_size=total_rows) + _index_in_group(rows, total_rows)
    item_x0, item_count = run_kernel("raster.spans", _row_span_pixels, _compiled_row_span_pixels, edges, item_tri,
                                     item_y, width)
    boundaries, candidates = _chunks(item_count, chunk_pixels, width)
    # Compiled or not for the whole call (the same keys either way); eager calls count
    # towards compiling the kernel in the background.
    compiled = kernel_compiles("raster.rows")
    row_keys = partial(run_compiled, "raster.rows", _row_keys, _compiled_row_keys) if compiled else \
        partial(_counted, "raster.rows", _row_keys, _compiled_row_keys)
    for lo, hi, size in zip(boundaries[:-1], boundaries[1:], candidates):
        if lo == hi:
            continue
        counts = item_count[lo:hi]
        row_of = torch.repeat_interleave(torch.arange(len(counts), device=device), counts, output_size=size)  # (N,)
        # column = x0 + (index within the row) = x0 - (row start) + (index within the chunk)
        row_start = item_x0[lo:hi] - _starts(counts)
        row_tri, row_y = item_tri[lo:hi], item_y[lo:hi]
        chunk = (row_tri, row_y, row_start, row_of)
        frag_key, px = row_keys(edges, depth_terms, origins, tri_near, tri_far, *chunk)
        pixel = ((tris.image.index_select(0, row_tri) * height + row_y) * width).index_select(0, row_of) + px
        if discard is not None:
            frag_key = _alpha_tested(tris, discard, frag_key, row_tri.index_select(0, row_of), pixel, height, width)
        key.scatter_reduce_(0, pixel, frag_key, reduce="amin")
        if coverage is not None:  # inside the triangle, before the depth test
            unclipped = torch.full_like(tri_near, torch.inf)
            inside = _row_keys(edges, depth_terms, origins, -unclipped, unclipped, *chunk)[0] != NEVER
            coverage.index_add_(0, pixel, inside.to(torch.int64))


def _chunks(item_count: Tensor, chunk_pixels: int, width: int) -> tuple[list[int], list[int]]:
    """Rows of ``item_count`` ``(R,)`` candidates each (at most ``width``) in chunks of about
    ``chunk_pixels`` candidates, as ``(boundaries, candidates)``: chunk ``k`` is rows
    ``boundaries[k]`` to ``boundaries[k + 1]`` and holds ``candidates[k]`` candidates. The
    host reads both at once, for as many chunks as the rows could fill."""
    rows = len(item_count)
    if not rows:
        return [], []
    before = _starts(item_count)  # candidates before each row
    item_chunk = before // chunk_pixels
    # Chunk k starts at the first row whose candidates before it reach k * chunk_pixels.
    # Those past the last chunk start at R (empty).
    bound = min(rows, (rows - 1) * width // chunk_pixels + 1) + 1
    starts = torch.searchsorted(item_chunk, torch.arange(bound, device=item_count.device))
    ends = torch.cat([before, (before[-1] + item_count[-1])[None]]).index_select(0, starts)
    read = torch.cat([starts, ends[1:] - ends[:-1]]).tolist()
    return read[:bound], read[bound:]


class Discard(Protocol):
    """An alpha test (`torchphong.alpha.AlphaTest`): ``tested``, ``(F,)`` boolean, the
    faces that have one; called with faces ``(N,)`` and barycentrics ``(3, N)``, which of
    those fragments fail it (boolean ``(N,)``)."""

    tested: Tensor

    def __call__(self, face: Tensor, bary: Tensor) -> Tensor: ...


def _alpha_tested(tris: _Triangles, discard: Discard, frag_key: Tensor, tri: Tensor, pixel: Tensor, height: int,
                  width: int) -> Tensor:
    """``frag_key`` ``(N,)`` with the fragments of triangles ``tri`` at flat pixels ``pixel``
    that fail their face's alpha test set to `NEVER` (no part in the depth test)."""
    face = tris.source.index_select(0, tri)
    candidates = torch.nonzero(discard.tested.index_select(0, face) & (frag_key != NEVER)).squeeze(1)
    if not len(candidates):
        return frag_key
    tri, pixel = tri.index_select(0, candidates), pixel.index_select(0, candidates)
    bary = torch.stack(_winner_bary(tris, tri, pixel, height, width))
    failed = candidates[discard(face.index_select(0, candidates), bary)]
    return frag_key.index_fill(0, failed, NEVER)


def _box_cells(box: Tensor) -> Tensor:
    """``(S,)`` the cells of each box ``(S, 4)`` of inclusive ``x0, x1, y0, y1``: the pixel
    centres of a pixel box, or the tiles of a tile box (a pixel box ``// TILE``)."""
    return (box[:, 1] - box[:, 0] + 1) * (box[:, 3] - box[:, 2] + 1)


def _tile_pairs(tris: _Triangles, members: Tensor, tile_box: Tensor, count: Tensor, tiles_x: int,
                tiles_y: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The (triangle, tile) pairs of the triangles ``members`` ``(S,)``, whose boxes overlap
    the tiles ``tile_box`` ``(S, 4)`` (``count`` ``(S,)`` tiles each), less those whose tile
    lies wholly outside an edge of the triangle, sorted by tile with each tile's triangles
    in order: ``(tile, pair_tri, edge_origin, box_offset)``, ``(P,)``, ``(P,)``, ``(P, 3)``
    (`edge_dtype`) the values of the triangle's edge functions on the tile's first centre, and
    ``(P, 2)`` float32 that centre's offset from the triangle's box's first centre."""
    pair_tri = torch.repeat_interleave(members, count)  # in triangle order
    pairs = len(pair_tri)
    within = _index_in_group(count, pairs)
    across = torch.repeat_interleave(tile_box[:, 1] - tile_box[:, 0] + 1, count, output_size=pairs)
    tile_x = torch.repeat_interleave(tile_box[:, 0], count, output_size=pairs) + within % across
    tile_y = torch.repeat_interleave(tile_box[:, 2], count, output_size=pairs) + within // across
    first_x, first_y = (tile_x * TILE)[:, None], (tile_y * TILE)[:, None]  # the tile's first pixel
    edges = tris.edges.index_select(0, pair_tri)  # (P, 3, 3)
    a, b = edges[..., 0], edges[..., 1]
    edge_origin = a * first_x.to(a.dtype) + (b * first_y.to(a.dtype) + edges[..., 2])
    # An edge function's greatest value over the tile's centres, exactly: where it is not
    # positive, no centre of the tile is inside (about half the pairs of a 1.3k-face sphere
    # at 1024x1024).
    best = edge_origin + (a.clamp(min=0) + b.clamp(min=0)) * (TILE - 1)
    kept = torch.nonzero((best > 0).all(dim=1)).squeeze(1)
    box_offset = (torch.cat([first_x, first_y], dim=1) - tris.box.index_select(0, pair_tri)[:, 0::2]).float()
    tile = (tris.image.index_select(0, pair_tri) * tiles_y + tile_y) * tiles_x + tile_x
    tile, by_tile = torch.sort(tile.index_select(0, kept), stable=True)  # each tile's triangles stay in order
    kept = kept.index_select(0, by_tile)
    return tile, pair_tri.index_select(0, kept), edge_origin.index_select(0, kept), box_offset.index_select(0, kept)


def _draw_tiles(tris: _Triangles, chosen: Tensor, key: Tensor, batch_size: int, *, height: int, width: int,
                near: Tensor, far: Tensor, chunk_pixels: int) -> None:
    """Steps 3-5 for the triangles ``chosen`` ``(S,)`` tile by tile: every centre of every
    ``TILE x TILE`` tile their boxes overlap, min-reduced into ``key`` ``(B*H*W,)``. Groups
    of triangles with at most ``chunk_pixels`` (triangle, tile) pairs at a time (each of
    ``chosen`` has no more)."""
    device = key.device
    tiles_x, tiles_y = -(-width // TILE), -(-height // TILE)
    nearest = torch.full((batch_size * tiles_y * tiles_x, TILE * TILE), NEVER, dtype=torch.int64, device=device)
    centres = torch.arange(TILE * TILE, device=device)
    offsets = torch.stack([centres % TILE, centres // TILE])[:, :, None]  # (2, TILE * TILE, 1): column, row
    per_call = max(1, chunk_pixels // (TILE * TILE))  # tiles per call (no candidate is stored)
    tile_box = tris.box.index_select(0, chosen) // TILE  # the tiles each box overlaps
    count = _box_cells(tile_box)
    sizes = torch.bincount(_starts(count) // chunk_pixels).tolist()
    groups = [group for group in zip(*(t.split(sizes) for t in (chosen, tile_box, count))) if len(group[0])]
    for index, group in enumerate(groups):
        tile, pair_tri, edge_origin, box_offset = _tile_pairs(tris, *group, tiles_x, tiles_y)
        if not len(tile):  # no tile of the group's boxes has a centre inside its triangles
            continue
        tiles, per_tile = torch.unique_consecutive(tile, return_counts=True)
        first = _starts(per_tile)
        # Tiles with about as many triangles side by side, so that each call pads its
        # tiles' lists to its longest (at least 2: a size of 1 would compile anew).
        for part in torch.argsort(per_tile).split(per_call):
            listed, start, at = per_tile.index_select(0, part), first.index_select(0, part), tiles.index_select(0, part)
            longest = int(listed[-1])
            size = max(2, min(longest, TILE_TRIANGLES))
            image = at // (tiles_y * tiles_x)
            for step in range(0, longest, size):
                # Past the end of a tile's list, its first triangle again (the minimum is the same).
                slot = torch.arange(step, step + size, device=device)
                pair = (start[:, None] + torch.where(slot < listed[:, None], slot, 0)).flatten()  # (n * size,)
                tri = pair_tri.index_select(0, pair)
                n = len(part)
                found = run_compiled("raster.tiles", _tile_keys, _compiled_tile_keys,
                                     tris.edges.index_select(0, tri).view(n, size, 3, 3),
                                     edge_origin.index_select(0, pair).view(n, size, 3),
                                     tris.depth_terms.index_select(0, tri).view(n, size, 2, 6),
                                     box_offset.index_select(0, pair).view(n, size, 2), tri.view(n, size), offsets,
                                     near.index_select(0, image)[:, None, None],
                                     far.index_select(0, image)[:, None, None])
                if index or step:  # tiles may hold an earlier group's or call's keys
                    found = torch.minimum(nearest.index_select(0, at), found)
                nearest.index_copy_(0, at, found)
    # Tiles to rows of pixels (a view), cropped to the image, into key in place.
    nearest = nearest.view(batch_size, tiles_y, tiles_x, TILE, TILE).transpose(2, 3)
    nearest = nearest.reshape(batch_size, tiles_y * TILE, tiles_x * TILE)[:, :height, :width]
    image_key = key.view(batch_size, height, width)
    torch.minimum(image_key, nearest, out=image_key)


def rasterize(
    verts_clip: Tensor,
    verts_depth: Tensor,
    faces: Tensor,
    face_batch: Tensor,
    *,
    batch_size: int,
    height: int,
    width: int,
    near: Tensor,
    far: Tensor,
    cull_backfaces: bool = False,
    chunk_pixels: int = DEFAULT_CHUNK_PIXELS,
    count_coverage: bool = False,
    dtype: torch.dtype | None = None,
    discard: Discard | None = None,
) -> Fragments:
    """Rasterize packed triangles into ``batch_size`` images of ``height x width``.

    Args:
        verts_clip: ``(V, 4)`` clip coordinates (OpenGL: ``x, y, z, w``; ``w > 0`` in front).
        verts_depth: ``(V,)`` distance of each vertex along its camera's viewing axis.
        faces: ``(F, 3)`` int64 vertex indices, counter-clockwise = front facing.
        face_batch: ``(F,)`` int64 image each face is drawn into.
        near: ``(batch_size,)`` near clipping distances along the viewing axis.
        far: ``(batch_size,)`` far clipping distances.
        cull_backfaces: drop triangles that are clockwise on screen.
        chunk_pixels: bound on candidate (triangle, pixel) pairs examined at once on rows,
            on (triangle, tile) pairs tile by tile, and on tiles per call of the tile kernel.
        count_coverage: also count the triangles covering each pixel centre (for tests of
            the fill rule: a closed mesh culled to its front faces covers each centre once).
        dtype: of the fragments' ``bary`` and ``depth`` (None: ``verts_clip``'s). The depth
            is the depth test's, float32; the barycentrics are computed in float64 for a
            float64 ``dtype``, else in float32 (to about 1e-7).
        discard: an alpha test (`Discard`): the fragments that fail it take no part
            in the depth test, so what lies behind them shows. Eager, on rows of pixels
            (traced, a graph break).

    Returns:
        [`Fragments`][].
    """
    dtype = verts_clip.dtype if dtype is None else dtype
    if chunk_pixels < width:
        raise InputError(f"chunk_pixels must be at least the image width {width}, got {chunk_pixels}")
    device = verts_clip.device
    nearest = _RASTERIZE if tracing() else _nearest  # (torchphong._operators)
    if discard is not None:  # the test is Python's to call: eagerly (traced, a graph break)
        nearest = partial(torch.compiler.disable(_nearest) if tracing() else _nearest, discard=discard)
    face, bary, depth, coverage = nearest(
        verts_clip.detach().double(), verts_depth.detach().double(), faces, face_batch, near.detach().double().to(device),
        far.detach().double().to(device), batch_size, height, width, cull_backfaces, chunk_pixels, count_coverage,
        dtype == torch.float64)
    shape = (batch_size, height, width)
    fragments = Fragments(
        face_id=face.view(shape).unsqueeze(1),
        bary=bary.view(3, *shape).transpose(0, 1).to(dtype, memory_format=torch.contiguous_format),
        depth=depth.view(shape).unsqueeze(1).to(dtype),
        mask=(face >= 0).view(shape).unsqueeze(1),
        coverage=coverage.view(shape).unsqueeze(1) if count_coverage else None,
    )
    carry(face, fragments.mask, _COVERED)  # the winners' list (`_nearest`): `covered` needs not look again
    return fragments


def nearest_fragments(verts_clip: Tensor, verts_depth: Tensor, faces: Tensor, face_batch: Tensor, near: Tensor,
                      far: Tensor, batch_size: int, height: int, width: int, cull_backfaces: bool, chunk_pixels: int,
                      count_coverage: bool, float64_bary: bool) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Steps 1-6 ([`rasterize`][]'s arguments, its clip coordinates, depths and clipping
    distances in float64), as flat images of ``P = batch_size * height * width`` pixels:
    ``(face, bary, depth, coverage)``, ``(P,)`` int64 (-1 on the background), ``(3, P)``
    float32 (float64 with ``float64_bary``), ``(P,)`` float32 and ``(P,)`` int64 (``(0,)``
    without ``count_coverage``).

    Traced, it is the operator ``torchphong::rasterize``: one operation whose outputs' shapes
    follow from its arguments, however many triangles cover however many pixels.
    """
    return _nearest(verts_clip, verts_depth, faces, face_batch, near, far, batch_size, height, width, cull_backfaces,
                    chunk_pixels, count_coverage, float64_bary)


def _nearest(verts_clip: Tensor, verts_depth: Tensor, faces: Tensor, face_batch: Tensor, near: Tensor, far: Tensor,
             batch_size: int, height: int, width: int, cull_backfaces: bool, chunk_pixels: int, count_coverage: bool,
             float64_bary: bool,
             discard: Discard | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """`nearest_fragments`, the fragments that ``discard`` says fail their alpha test
    left out of the depth test (all drawn on rows then). Where the winners were found among
    the covered pixels only, their list is kept with ``face`` (`torchphong._host_facts`): the
    covered pixels of its mask, eagerly, and of the operators that read it, traced
    (`fragments_of`)."""
    settle_malloc_thresholds()  # a frame's temporaries stay in the heap for the next frame
    device = verts_clip.device
    with torch.no_grad():
        # Large triangles tile by tile where that kernel is compiled (eager, it would write
        # every candidate to memory many times over) and where host reads are free (its lists
        # of tiles are read several times a frame: `FREE_READ_DEVICES`); the others on rows of
        # pixels. (Bounded memory: a triangle with more tiles than chunk_pixels takes its rows.)
        tiles = not count_coverage and discard is None and device.type in _host_facts.FREE_READ_DEVICES \
            and kernel_compiles("raster.tiles")
        tris, drawing = _screen_triangles(verts_clip, verts_depth, faces, face_batch, height=height, width=width,
                                          near=near, far=far, cull_backfaces=cull_backfaces,
                                          bary_dtype=torch.float64 if float64_bary else torch.float32,
                                          tile_chunk=chunk_pixels if tiles else None)
        pixels = batch_size * height * width
        key = torch.full((pixels,), NEVER, dtype=torch.int64, device=device)
        coverage = torch.zeros(pixels if count_coverage else 0, dtype=torch.int64, device=device)
        options = dict(height=height, width=width, near=near, far=far, chunk_pixels=chunk_pixels)
        _draw_rows(tris, drawing.rows, drawing.total_rows, key, coverage if count_coverage else None, **options,
                   discard=discard)
        if len(drawing.tiled):
            _draw_tiles(tris, drawing.tiled, key, batch_size, **options)

        # 6. The winners' perspective-correct barycentrics, in their faces.
        if len(tris.source) == 0:  # nothing drawn (the compiled loop would gather from empty tables)
            face, bary, depth, hit = _winners_covered(tris, key, height, width)
        else:
            face, bary, depth, hit = run_kernel("raster.winners", _winners_covered, _compiled_winners, tris, key,
                                                height, width)
        if hit is not None:
            remember(face, _COVERED, hit)
        return face, bary, depth, coverage


def _nearest_fragments_shapes(verts_clip: Tensor, verts_depth: Tensor, faces: Tensor, face_batch: Tensor,
                              near: Tensor, far: Tensor, batch_size: int, height: int, width: int,
                              cull_backfaces: bool, chunk_pixels: int,
                              count_coverage: bool, float64_bary: bool) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    pixels = batch_size * height * width
    bary_dtype = torch.float64 if float64_bary else torch.float32
    return (verts_clip.new_empty(pixels, dtype=torch.int64), verts_clip.new_empty(3, pixels, dtype=bary_dtype),
            verts_clip.new_empty(pixels, dtype=torch.float32),
            verts_clip.new_empty(pixels if count_coverage else 0, dtype=torch.int64))


_RASTERIZE = operator("rasterize", nearest_fragments, _nearest_fragments_shapes)

def scatter_hits(on_hits: Tensor, hit: Tensor, fragments: Fragments) -> Tensor:
    """``(C, N)`` values of the covered pixels ``hit`` as a ``(B, C, H, W)`` image, 0 elsewhere."""
    batch, _, height, width = fragments.face_id.shape
    if tracing():  # every pixel is a hit ([`covered`][])
        return torch.where(fragments.mask, on_hits.view(-1, batch, height, width).transpose(0, 1), 0).contiguous()
    # In place into fresh zeros: out of place, index_copy would copy the zeros first.
    out = on_hits.new_zeros(on_hits.shape[0], batch * height * width).index_copy_(1, hit, on_hits)
    return out.view(-1, batch, height, width).transpose(0, 1).contiguous()


def face_values(values: Tensor, fragments: Fragments) -> Tensor:
    """Per-pixel values from per-face ``values`` ``(F, C)``: the value of the face hit.

    Returns:
        ``(B, C, H, W)``, 0 on the background. Differentiable with respect to ``values``.
    """
    hit, face = covered(fragments)
    return scatter_hits(values.index_select(0, face).t(), hit, fragments)


def covered(fragments: Fragments) -> tuple[Tensor, Tensor]:
    """``(hit, face)``: the flat indices ``(N,)`` of the covered pixels and the face hit at each
    (found once per mask: `torchphong._host_facts`).
    Traced, every pixel, so that shapes do not depend on the data (face 0 on the background;
    [`scatter_hits`][] leaves it out)."""
    if tracing():
        face = fragments.face_id.reshape(-1)
        return torch.arange(len(face), device=face.device), face.clamp(min=0)
    hit = remembered(fragments.mask, _COVERED, lambda mask: torch.nonzero(mask.reshape(-1)).squeeze(1))
    return hit, fragments.face_id.reshape(-1).index_select(0, hit)


def interpolate_at(values: Tensor, faces: Tensor, fragments: Fragments, hit: Tensor, face: Tensor) -> Tensor:
    """``sum_i bary_i * values[face_i]`` at the covered pixels ``hit`` of [`covered`][]: ``(C, N)``."""
    # One column at a time, with int32 indices: 1-D gathers of half the index traffic. A
    # gather of rows and its transpose to (3, N) took 3x as long, a strided gather ~4x.
    corners = [column.index_select(0, face) for column in faces.t().to(torch.int32).contiguous()]  # 3 x (N,)
    bary = fragments.bary.transpose(0, 1).reshape(3, -1).index_select(1, hit).to(values.dtype)  # (3, N)
    return torch.stack([bary[0] * channel.index_select(0, corners[0]) + bary[1] * channel.index_select(0, corners[1])
                        + bary[2] * channel.index_select(0, corners[2]) for channel in values.t().contiguous()])


def _interpolate_covered(values: Tensor, faces: Tensor, fragments: Fragments) -> Tensor:
    """[`interpolate`][] in eager passes: the covered pixels only, gathered and scattered back."""
    hit, face = covered(fragments)
    return scatter_hits(interpolate_at(values, faces, fragments, hit, face), hit, fragments)


def _interpolate_every_pixel(values: Tensor, faces: Tensor, fragments: Fragments) -> Tensor:
    """[`interpolate`][] as one loop over every pixel (for ``torch.compile``): no gathers of
    the covered pixels and no scatter back, which in eager passes cost more than the sums."""
    hit = fragments.face_id >= 0  # (B, 1, H, W)
    corners = faces.index_select(0, fragments.face_id.clamp(min=0).flatten())  # (B*H*W, 3)
    bary = fragments.bary.to(values.dtype)
    batch, _, height, width = bary.shape
    corner = [values.index_select(0, corners[:, i]).view(batch, height, width, -1).permute(0, 3, 1, 2) for i in range(3)]
    total = bary[:, 0:1] * corner[0] + bary[:, 1:2] * corner[1] + bary[:, 2:3] * corner[2]
    return torch.where(hit, total, 0.0).contiguous()  # laid out as the eager kernel's (the stage is specialised to it)


_compiled_interpolate = compile_lazily(_interpolate_every_pixel, dynamic=True)


def interpolate(values: Tensor, faces: Tensor, fragments: Fragments) -> Tensor:
    """Per-pixel values from per-vertex ``values`` ``(V, C)``: ``sum_i bary_i * values[face_i]``.

    Background pixels are 0. Differentiable with respect to ``values`` (not through
    coverage): with gradients, only covered pixels are computed, channels first; without,
    one compiled loop where compiling is asked for
    (`torchphong.compiled.run_kernel`), with the same values.

    Traced (a caller's ``torch.compile``), every pixel in the graph, where it fuses with
    what reads it; its gradient is the operator ``torchphong::interpolate_backward``,
    which adds the covered pixels' gradients into the vertices as eager code does (a
    compiled gradient over every pixel adds into them atomically, several times slower),
    carried by the operator ``torchphong::interpolation_gradient``.

    Returns:
        ``(B, C, H, W)``.
    """
    if tracing():
        image = _interpolate_every_pixel(values.detach(), faces, fragments)
        if not gradients_needed([values]):
            return image
        return image + _INTERPOLATION_GRADIENT(values, faces, fragments.face_id, fragments.bary)
    return run_kernel("raster.interpolate", _interpolate_covered, _compiled_interpolate, values, faces, fragments)


def fragments_of(face_id: Tensor, bary: Tensor) -> Fragments:
    """The [`Fragments`][] that [`covered`][] and `interpolate_at` read (no depth), for an
    operator given ``face_id`` ``(B, 1, H, W)`` and ``bary`` ``(B, 3, H, W)``. The covered
    pixels are found once per face ids (`torchphong._host_facts`): the operators of a
    compiled step, each given a view of the rasterizer's output, share its list of winners."""
    mask = face_id >= 0
    hit = remembered(face_id.reshape(-1), _COVERED, lambda flat: torch.nonzero(flat >= 0).squeeze(1))
    remember(mask, _COVERED, hit)
    return Fragments(face_id=face_id, bary=bary, depth=bary[:, :0], mask=mask)


def _interpolation_gradient(grad: Tensor, faces: Tensor, face_id: Tensor, bary: Tensor, vertices: int) -> Tensor:
    """The gradient of [`interpolate`][] with respect to its ``(vertices, C)`` values,
    given ``grad`` ``(B, C, H, W)``: each covered pixel's gradient times its barycentrics,
    added into its face's corners (the operator ``torchphong::interpolate_backward``)."""
    hit, face = covered(fragments_of(face_id, bary))
    on_hits = grad.transpose(0, 1).reshape(grad.shape[1], -1).index_select(1, hit)  # (C, N)
    weights = bary.transpose(0, 1).reshape(3, -1).index_select(1, hit).to(grad.dtype)  # (3, N)
    corners = faces.index_select(0, face)  # (N, 3)
    # Channels first, each channel's row added into in pixel order (on two threads, twice as
    # fast as adding (N, C) rows with index_add_, and the same sums).
    out = grad.new_zeros(grad.shape[1], vertices)
    for i in range(3):
        out.scatter_add_(1, corners[:, i].expand(len(on_hits), -1), weights[i] * on_hits)
    return out.t().contiguous()


_INTERPOLATE_BACKWARD = operator("interpolate_backward", _interpolation_gradient,
                                 lambda grad, faces, face_id, bary, vertices: grad.new_empty(vertices, grad.shape[1]))


def _image_zeros(values: Tensor, faces: Tensor, face_id: Tensor, bary: Tensor) -> Tensor:
    """Zeros shaped as [`interpolate`][]'s ``(B, C, H, W)`` image."""
    return expanded_zeros(values, (face_id.shape[0], values.shape[1], *face_id.shape[2:]))


def _keep_for_gradient(ctx, inputs: tuple, output: Tensor) -> None:
    values, faces, face_id, bary = inputs
    ctx.vertices = values.shape[0]
    ctx.save_for_backward(faces, face_id, bary)


def _covered_pixels_gradient(ctx, grad: Tensor) -> tuple:
    faces, face_id, bary = ctx.saved_tensors
    return _INTERPOLATE_BACKWARD(grad, faces, face_id, bary, ctx.vertices), None, None, None


#: Traced, the gradient of [`interpolate`][] with respect to ``values`` without an
#: ``autograd.Function`` (whose graphs torch's AOTAutograd cache does not keep): zeros added
#: to the image interpolated from ``values`` detached (see `torchphong._operators`).
_INTERPOLATION_GRADIENT = operator("interpolation_gradient", _image_zeros, _image_zeros,
                                   backward=_covered_pixels_gradient, setup_context=_keep_for_gradient,
                                   reads_on_host=False)
