"""A small, vectorized, pure-torch triangle rasterizer. It knows nothing about lighting.

It reads top to bottom as the classic steps:

1. **Clip** triangles against the near plane (a triangle crossing it becomes one or two
   triangles; one wholly in front of ``near`` is dropped, one wholly beyond ``far`` too).
2. **Project** to screen space: ``x_screen = (x_ndc + 1) / 2 * W``,
   ``y_screen = (1 - y_ndc) / 2 * H`` (row 0 at the top), snapped to 1/256 pixel as GL
   implementations do. The snap makes the edge functions below exact in float64.
3. **Candidates**: for each row of pixel centres a triangle spans, the centres between its
   edges on that row; rows are grouped into chunks of about ``chunk_pixels`` candidates,
   so memory is bounded whatever the size of a triangle or an image.
4. **Inside test** on pixel centres ``(x + 0.5, y + 0.5)`` with exact edge functions and
   the top-left fill rule: a centre exactly on an edge shared by two triangles belongs to
   exactly one of them, so a closed mesh has no cracks and no double coverage.
5. **Perspective-correct barycentrics** (:func:`perspective_correct`) and the view depth,
   from the exact (unsnapped) screen positions: snapping decides coverage only.
6. **Depth test**: the nearest fragment wins, ties to the lower face index, by one
   ``scatter_reduce('amin')`` on a packed (depth bits, face index) key per chunk; fragments
   outside ``[near, far]`` are discarded.

The output :class:`Fragments` name, per pixel, the face hit and its barycentrics with
respect to that *original* face (clipping is invisible to the caller). Nothing here is
differentiable: gradients reach vertex attributes through :func:`interpolate`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ._checks import InputError
from .compiled import run_kernel

#: Screen coordinates are snapped to multiples of 1/SUBPIXEL pixel (8 sub-pixel bits, as in
#: Mesa and most GPUs). Edge functions of snapped coordinates are exact in float64 for
#: vertices within 2^17 pixels of the image.
SUBPIXEL = 256
#: Edge functions of snapped positions at pixel centres are multiples of this (1/SUBPIXEL
#: in the coefficients, 1/2 in the centres, 1/SUBPIXEL^2 in the constant).
TIE_QUANTUM = 1.0 / SUBPIXEL**2
#: Default bound on the candidate (triangle, pixel) pairs examined at once; memory is
#: about 200 bytes per candidate.
DEFAULT_CHUNK_PIXELS = 1 << 18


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


def perspective_correct(screen_bary: Tensor, w: Tensor) -> Tensor:
    """Barycentrics in the triangle itself from barycentrics in its screen-space image.

    A quantity that is affine over the 3D triangle is not affine over its perspective
    image; ``value / w`` is. So the 3D barycentrics are ``(l_i / w_i) / sum_j (l_j / w_j)``
    for screen barycentrics ``l`` and clip ``w`` (the view depth under perspective, 1 under
    an orthographic camera, where this is the identity).

    Args:
        screen_bary: ``(N, 3)``; w: ``(N, 3)``, positive.

    Example:
        >>> perspective_correct(torch.tensor([[0.5, 0.5, 0.0]]), torch.tensor([[1.0, 3.0, 1.0]])).tolist()
        [[0.75, 0.25, 0.0]]
    """
    weighted = screen_bary / w
    total = weighted[..., 0:1] + weighted[..., 1:2] + weighted[..., 2:3]  # a sum over a size-3 dim, unrolled
    return weighted / total


def _clip_near(
    corners_clip: Tensor, corners_depth: Tensor, corners_vertex: Tensor, near: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Clip triangles against ``depth >= near``.

    Args:
        corners_clip: ``(F, 3, 4)`` clip coordinates of each face's corners.
        corners_depth: ``(F, 3)`` their view depth.
        corners_vertex: ``(F, 3)`` their global vertex indices (to order shared edges).
        near: ``(F,)`` each face's near distance.

    Returns:
        ``(clip, depth, source, bary)`` of the ``T`` triangles kept: ``(T, 3, 4)``,
        ``(T, 3)``, ``(T,)`` the face each came from, and ``(T, 3, 3)`` the barycentrics
        of each corner with respect to that face, or None when no triangle was clipped
        (every corner is then its face's own corner).
    """
    faces = torch.arange(len(corners_clip), device=corners_clip.device)
    behind = corners_depth < near[:, None]
    count = behind.sum(dim=1)
    identity = torch.eye(3, dtype=corners_clip.dtype, device=corners_clip.device)
    keep = count == 0
    pieces = [(corners_clip[keep], corners_depth[keep], faces[keep], identity.expand(int(keep.sum()), 3, 3))]
    for n_behind in (1, 2):
        chosen = count == n_behind
        if not bool(chosen.any()):
            continue
        # Roll the corners so that the lone corner (behind for 1, in front for 2) comes first;
        # a roll keeps the winding.
        lone = behind[chosen] if n_behind == 1 else ~behind[chosen]
        first = lone.to(torch.int64).argmax(dim=1)
        order = (first[:, None] + torch.arange(3, device=first.device)) % 3
        clip = torch.take_along_dim(corners_clip[chosen], order[:, :, None], dim=1)
        depth = torch.take_along_dim(corners_depth[chosen], order, dim=1)
        vertex = torch.take_along_dim(corners_vertex[chosen], order, dim=1)
        bary = identity[order]  # (n, 3, 3): corner k of the rolled triangle in the face's barycentrics
        n_near = near[chosen]

        def crossing(a: int, b: int) -> tuple[Tensor, Tensor, Tensor]:
            """Where edge (a, b) meets the near plane, computed from its lower-indexed vertex
            first, so that the two faces sharing the edge get bitwise the same point."""
            swap = (vertex[:, a] > vertex[:, b])[:, None]
            lo, hi = torch.where(swap, b, a), torch.where(swap, a, b)
            pick = lambda t, i: torch.take_along_dim(t, i.view(-1, *([1] * (t.ndim - 1))), dim=1).squeeze(1)  # noqa: E731
            d_lo, d_hi = pick(depth, lo[:, 0]), pick(depth, hi[:, 0])
            t = ((n_near - d_lo) / (d_hi - d_lo))[:, None]
            c_lo, c_hi = pick(clip, lo[:, 0]), pick(clip, hi[:, 0])
            b_lo, b_hi = pick(bary, lo[:, 0]), pick(bary, hi[:, 0])
            return c_lo + t * (c_hi - c_lo), n_near, b_lo + t * (b_hi - b_lo)

        ab, ac = crossing(0, 1), crossing(0, 2)
        corner = lambda k: (clip[:, k], depth[:, k], bary[:, k])  # noqa: E731
        if n_behind == 1:  # corners 1, 2 in front: the quad (ab, 1, 2, ac) as two triangles
            triangles = [(ab, corner(1), corner(2)), (ab, corner(2), ac)]
        else:  # only corner 0 in front: the triangle (0, ab, ac)
            triangles = [(corner(0), ab, ac)]
        for tri in triangles:
            pieces.append((
                torch.stack([c for c, _, _ in tri], dim=1),
                torch.stack([d.expand(len(clip)) for _, d, _ in tri], dim=1),
                faces[chosen],
                torch.stack([b for _, _, b in tri], dim=1),
            ))
    if len(pieces) == 1:
        return pieces[0][0], pieces[0][1], pieces[0][2], None
    return tuple(torch.cat(parts) for parts in zip(*pieces))


def _edge(ax: Tensor, ay: Tensor, bx: Tensor, by: Tensor, px: Tensor, py: Tensor) -> Tensor:
    """Twice the signed area of (a, b, p); positive when p is to the left of a -> b with y down."""
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


def _edge_coefficients(x: Tensor, y: Tensor, scale: Tensor | float) -> Tensor:
    """``(T, 3, 3)``: for edge ``i`` (corners ``i+1 -> i+2``) the ``(A, B, C)`` of
    ``scale * _edge(a, b, p) = A p_x + B p_y + C``, for corners ``x, y`` ``(T, 3)``."""
    a, b = [1, 2, 0], [2, 0, 1]
    ax, ay, bx, by = x[:, a], y[:, a], x[:, b], y[:, b]
    scale = torch.as_tensor(scale, dtype=x.dtype, device=x.device)
    scale = scale if scale.ndim == 0 else scale.reshape(-1, 1)
    coef_x, coef_y = -(by - ay), bx - ax
    return torch.stack([coef_x, coef_y, -(coef_x * ax + coef_y * ay)], dim=2) * scale[..., None]


def _owns_tie(normal_x: Tensor, normal_y: Tensor) -> Tensor:
    """Top-left rule: whether a centre exactly on an edge belongs to the triangle.

    ``(normal_x, normal_y)`` is the edge's inward normal (the ``A, B`` of its oriented edge
    function). The centre belongs if the interior lies to the right of the edge (a left
    edge: normal x > 0) or below a horizontal edge (a top edge: normal x = 0, y > 0). The
    triangle on the other side of the edge has the opposite normal, so exactly one of the
    two owns the centre.
    """
    return (normal_x > 0) | ((normal_x == 0) & (normal_y > 0))


def _row_spans(x: Tensor, y: Tensor, row_y: Tensor) -> tuple[Tensor, Tensor]:
    """The x extent ``(lo, hi)`` of triangles ``(N, 3)`` on the horizontal lines ``row_y`` ``(N,)``
    (empty, ``lo > hi``, where a line misses its triangle)."""
    lo = torch.full_like(row_y, float("inf"))
    hi = torch.full_like(row_y, float("-inf"))
    for a, b in ((0, 1), (1, 2), (2, 0)):
        ya, yb, xa, xb = y[:, a], y[:, b], x[:, a], x[:, b]
        crosses = (torch.minimum(ya, yb) <= row_y) & (row_y <= torch.maximum(ya, yb))
        flat = ya == yb
        t = torch.where(flat, torch.zeros_like(ya), (row_y - ya) / torch.where(flat, torch.ones_like(ya), yb - ya))
        at = xa + t * (xb - xa)
        lo = torch.where(crosses, torch.minimum(lo, torch.where(flat, torch.minimum(xa, xb), at)), lo)
        hi = torch.where(crosses, torch.maximum(hi, torch.where(flat, torch.maximum(xa, xb), at)), hi)
    return lo, hi


def _inside(test_table: Tensor, row_of: Tensor, px: Tensor) -> Tensor:
    """Step 4: whether each candidate's pixel centre is inside its triangle, ``(N,)`` bool.

    ``test_table`` ``(R, 6)``: each row's edge functions ``A (3)``, ``K (3)`` (ties folded
    into ``K``); ``row_of`` ``(N,)`` each candidate's row; ``px`` ``(N,)`` int64 its column.
    """
    row = test_table.index_select(0, row_of)  # (N, 6)
    e = row[:, 0:3] * (px.double() + 0.5)[:, None] + row[:, 3:6]  # (N, 3), exact
    return e.amin(dim=1) > 0


def _fragments(hit_table: Tensor, local: Tensor, px: Tensor, tri: Tensor, img: Tensor, source: Tensor,
               near: Tensor, far: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Steps 5 and 6 for ``M`` covered candidates: ``(bary, key, face)``.

    ``bary`` ``(M, 3)`` perspective-correct in the drawn triangle; ``key`` ``(M,)`` int64,
    the depth's float32 bits above the face index (nearest wins, ties to the lower index),
    or the largest int64 outside ``[near, far]``; ``face`` ``(M,)`` the source face.

    Args:
        hit_table: ``(R, 12)`` each row's screen-barycentric ``A (3)``, ``K (3)``, clip ``w (3)``
            and view depth ``(3)``; local: ``(M,)`` each candidate's row; px: ``(M,)`` columns;
        tri, img: ``(M,)`` the drawn triangle and its image; source: ``(T,)`` each triangle's
            face; near, far: ``(B,)``.
    """
    row = hit_table.index_select(0, local)  # (M, 12)
    screen_bary = row[:, 0:3] * (px.double() + 0.5)[:, None] + row[:, 3:6]
    bary = perspective_correct(screen_bary, row[:, 6:9])
    frag_depth = bary[:, 0] * row[:, 9] + bary[:, 1] * row[:, 10] + bary[:, 2] * row[:, 11]
    visible = (frag_depth >= near.index_select(0, img)) & (frag_depth <= far.index_select(0, img))
    depth_bits = frag_depth.float().view(torch.int32).to(torch.int64)  # positive floats sort as ints
    face = source.index_select(0, tri)
    return bary, torch.where(visible, (depth_bits << 32) | face, torch.iinfo(torch.int64).max), face


# Each a few fused loops where eager takes a dozen passes; compiled from their second
# sizeable call (see torchphong.compiled.run_kernel).
_compiled_inside = torch.compile(_inside, dynamic=True)
_compiled_fragments = torch.compile(_fragments, dynamic=True)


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
) -> Fragments:
    """Rasterize packed triangles into ``batch_size`` images of ``height x width``.

    Args:
        verts_clip: ``(V, 4)`` clip coordinates (OpenGL: ``x, y, z, w``; ``w > 0`` in front).
        verts_depth: ``(V,)`` distance of each vertex along its camera's viewing axis.
        faces: ``(F, 3)`` int64 vertex indices, counter-clockwise = front facing.
        face_batch: ``(F,)`` int64 image each face is drawn into.
        near, far: ``(batch_size,)`` clipping distances along the viewing axis.
        cull_backfaces: drop triangles that are clockwise on screen.
        chunk_pixels: bound on candidate (triangle, pixel) pairs examined at once.
        count_coverage: also count the triangles covering each pixel centre (for tests of
            the fill rule: a closed mesh culled to its front faces covers each centre once).

    Returns:
        :class:`Fragments`.
    """
    if chunk_pixels < width:
        raise InputError(f"chunk_pixels must be at least the image width {width}, got {chunk_pixels}")
    device = verts_clip.device
    with torch.no_grad():
        verts_clip, verts_depth = verts_clip.detach().double(), verts_depth.detach().double()
        near, far = near.double().to(device), far.double().to(device)
        # 1. Clip against the near plane; drop what lies wholly beyond far.
        corners_depth = verts_depth[faces]
        beyond = (corners_depth > far[face_batch][:, None]).all(dim=1)
        kept = torch.nonzero(~beyond).squeeze(1)
        clip, depth, source, corner_bary = _clip_near(
            verts_clip[faces[kept]], corners_depth[kept], faces[kept], near[face_batch[kept]]
        )
        source = kept[source]
        image = face_batch[source]

        # 2. Screen space; the coverage test uses positions snapped to 1/SUBPIXEL pixel,
        #    the barycentrics the exact ones (so depth and attributes carry no snapping error).
        ndc = clip[..., :2] / clip[..., 3:4]
        exact_x, exact_y = (ndc[..., 0] + 1.0) * (0.5 * width), (1.0 - ndc[..., 1]) * (0.5 * height)
        x = torch.round(exact_x * SUBPIXEL) / SUBPIXEL
        y = torch.round(exact_y * SUBPIXEL) / SUBPIXEL
        area = _edge(x[:, 0], y[:, 0], x[:, 1], y[:, 1], x[:, 2], y[:, 2])
        exact_area = _edge(exact_x[:, 0], exact_y[:, 0], exact_x[:, 1], exact_y[:, 1], exact_x[:, 2], exact_y[:, 2])
        # Edge functions times the orientation are positive inside either winding. With y
        # down, counter-clockwise in NDC (front facing) has negative area here.
        orientation = torch.sign(area)
        drawn = ((area < 0) if cull_backfaces else (area != 0)) & (exact_area != 0)
        order = torch.nonzero(drawn).squeeze(1)
        x, y, area, orientation = x[order], y[order], area[order], orientation[order]
        exact_x, exact_y, exact_area = exact_x[order], exact_y[order], exact_area[order]
        clip_w, depth, source, image = clip[order, :, 3], depth[order], source[order], image[order]
        corner_bary = None if corner_bary is None else corner_bary[order]

        # Each edge function as A x + B y + C per triangle, times the orientation (so that it is
        # positive inside); exact for snapped coordinates. Edge i is opposite corner i.
        edge_coef = _edge_coefficients(x, y, orientation)  # (T, 3, 3)
        # The top-left rule folded into C: the edge functions of snapped positions at pixel
        # centres are multiples of TIE_QUANTUM, so adding half of it where the triangle owns
        # the edge makes "e > 0, or e = 0 on an owned edge" the one test "e' > 0", exactly.
        edge_coef[..., 2] += _owns_tie(edge_coef[..., 0], edge_coef[..., 1]) * (0.5 * TIE_QUANTUM)
        bary_coef = _edge_coefficients(exact_x, exact_y, 1.0 / exact_area[:, None])  # screen barycentrics

        # 3. Candidate pixels: for every row of pixel centres a triangle spans, the centres
        #    between its edges on that row (widened by 1e-6 px: the exact test decides).
        y0 = torch.ceil(y.min(dim=1).values - 0.5).clamp(min=0).to(torch.int64)
        y1 = torch.floor(y.max(dim=1).values - 0.5).clamp(max=height - 1).to(torch.int64)
        rows = (y1 - y0 + 1).clamp(min=0)
        item_tri = torch.repeat_interleave(torch.arange(len(rows), device=device), rows)
        item_y = y0.index_select(0, item_tri) + torch.arange(len(item_tri), device=device) \
            - (torch.cumsum(rows, 0) - rows).index_select(0, item_tri)
        item_x0, item_x1 = _row_spans(x.index_select(0, item_tri), y.index_select(0, item_tri), item_y.double() + 0.5)
        spanned = item_x0 <= item_x1  # a row can miss its triangle by rounding: no candidates
        item_x0 = torch.where(spanned, torch.ceil(item_x0 - 0.5 - 1e-6), 0.0).clamp(min=0).to(torch.int64)
        item_x1 = torch.where(spanned, torch.floor(item_x1 - 0.5 + 1e-6), -1.0).clamp(max=width - 1).to(torch.int64)
        item_count = (item_x1 - item_x0 + 1).clamp(min=0)
        item_start = torch.cumsum(item_count, 0) - item_count
        item_chunk = item_start // chunk_pixels

        pixels = batch_size * height * width
        key = torch.full((pixels,), torch.iinfo(torch.int64).max, dtype=torch.int64, device=device)
        # Rows (copied in fast), in the float32 of Fragments.bary: half the memory to fill and write.
        winner_bary = torch.zeros(pixels, 3, dtype=torch.float32, device=device)
        winner_face = torch.full((pixels,), -1, dtype=torch.int64, device=device)
        coverage = torch.zeros(pixels, dtype=torch.int64, device=device) if count_coverage else None
        boundaries = torch.searchsorted(item_chunk, torch.arange(int(item_chunk[-1]) + 2 if len(item_chunk) else 0,
                                                                    device=device)).tolist()
        never = torch.iinfo(torch.int64).max
        for lo, hi in zip(boundaries[:-1], boundaries[1:]):
            if lo == hi:
                continue
            # Per-row tables of this chunk, so that each candidate needs one row of one table.
            # Along a row the edge function is A x + K with K = B y + C (still exact).
            # ``test_table``: A (3), K (3); ``hit_table``: screen-barycentric A (3) and K (3),
            # clip w (3), view depth (3).
            rows_tri, row_y = item_tri[lo:hi], item_y[lo:hi].double()[:, None] + 0.5
            row_coef, row_bary = edge_coef.index_select(0, rows_tri), bary_coef.index_select(0, rows_tri)
            test_table = torch.cat([row_coef[..., 0], row_coef[..., 1] * row_y + row_coef[..., 2]], 1)
            hit_table = torch.cat([row_bary[..., 0], row_bary[..., 1] * row_y + row_bary[..., 2],
                                   clip_w.index_select(0, rows_tri), depth.index_select(0, rows_tri)], 1)
            counts = item_count[lo:hi]
            row_of = torch.repeat_interleave(torch.arange(len(counts), device=device), counts)  # (N,)
            # px = x0 + (index within the row) = x0 - (row start) + (index within the chunk)
            start_x = item_x0[lo:hi] - (torch.cumsum(counts, 0) - counts)
            px = start_x.index_select(0, row_of) + torch.arange(len(row_of), device=device)

            # 4. Inside test at pixel centres, top-left rule on ties (folded into K).
            inside = run_kernel("raster.inside", _inside, _compiled_inside, test_table, row_of, px, work=len(px))
            hit = torch.nonzero(inside).squeeze(1)
            local = row_of.index_select(0, hit)  # the row of each hit
            px = px.index_select(0, hit)
            tri = rows_tri.index_select(0, local)
            img = image.index_select(0, tri)
            pixel = (img * height + item_y[lo:hi].index_select(0, local)) * width + px
            if coverage is not None:
                coverage.index_add_(0, pixel, torch.ones_like(px))
            # 5. Perspective-correct barycentrics and depth; 6. their depth-test keys.
            bary, frag_key, frag_face = run_kernel("raster.fragments", _fragments, _compiled_fragments, hit_table,
                                                   local, px, tri, img, source, near, far, work=len(px))
            visible = frag_key != never
            # 6. Depth test: nearest wins, ties to the lower face index; outside [near, far] never.
            key.scatter_reduce_(0, pixel, frag_key, reduce="amin")
            won = torch.nonzero((frag_key == key.index_select(0, pixel)) & visible).squeeze(1)
            won_pixel = pixel.index_select(0, won)
            winner_face.index_copy_(0, won_pixel, frag_face.index_select(0, won))
            face_bary = bary.index_select(0, won)
            if corner_bary is not None:  # clipped triangles: back to the barycentrics of their face
                face_bary = torch.bmm(face_bary[:, None, :],
                                      corner_bary.index_select(0, tri.index_select(0, won))).squeeze(1)
            winner_bary.index_copy_(0, won_pixel, face_bary.to(torch.float32))

        mask = winner_face >= 0
        depth_image = torch.where(mask, (key >> 32).to(torch.int32).view(torch.float32), 0.0)
        shape = (batch_size, height, width)
        return Fragments(
            face_id=winner_face.view(shape).unsqueeze(1),
            bary=winner_bary.view(*shape, 3).permute(0, 3, 1, 2).contiguous(),
            depth=depth_image.view(shape).unsqueeze(1),
            mask=mask.view(shape).unsqueeze(1),
            coverage=None if coverage is None else coverage.view(shape).unsqueeze(1),
        )


def scatter_hits(on_hits: Tensor, hit: Tensor, fragments: Fragments) -> Tensor:
    """``(C, N)`` values of the covered pixels ``hit`` as a ``(B, C, H, W)`` image, 0 elsewhere."""
    batch, _, height, width = fragments.face_id.shape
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
    """``(hit, face)``: the flat indices ``(N,)`` of the covered pixels and the face hit at each."""
    hit = torch.nonzero(fragments.mask.reshape(-1)).squeeze(1)
    return hit, fragments.face_id.reshape(-1).index_select(0, hit)


def interpolate_at(values: Tensor, faces: Tensor, fragments: Fragments, hit: Tensor, face: Tensor) -> Tensor:
    """``sum_i bary_i * values[face_i]`` at the covered pixels ``hit`` of :func:`covered`: ``(C, N)``."""
    # One column at a time, with int32 indices: 1-D gathers of half the index traffic. A
    # gather of rows and its transpose to (3, N) took 3x as long, a strided gather ~4x.
    corners = [column.index_select(0, face) for column in faces.t().to(torch.int32).contiguous()]  # 3 x (N,)
    bary = fragments.bary.transpose(0, 1).reshape(3, -1).index_select(1, hit).to(values.dtype)  # (3, N)
    return torch.stack([bary[0] * channel.index_select(0, corners[0]) + bary[1] * channel.index_select(0, corners[1])
                        + bary[2] * channel.index_select(0, corners[2]) for channel in values.t().contiguous()])


def interpolate(values: Tensor, faces: Tensor, fragments: Fragments) -> Tensor:
    """Per-pixel values from per-vertex ``values`` ``(V, C)``: ``sum_i bary_i * values[face_i]``.

    Only covered pixels are computed, channels first throughout (no image-sized
    transposes); background pixels are 0. Differentiable with respect to ``values`` (not
    through coverage).

    Returns:
        ``(B, C, H, W)``.
    """
    hit, face = covered(fragments)
    return scatter_hits(interpolate_at(values, faces, fragments, hit, face), hit, fragments)
