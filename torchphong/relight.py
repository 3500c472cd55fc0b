"""``relight``: the shading stage alone, G-buffer in, image out (CONTRACT section 8)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from ._checks import InputError
from .gbuffer import GBuffer
from .lights import Lights
from .shading import PhongShading, check_lights_fit

#: Pixels shaded per step in eager mode. Working in row tiles of about this size keeps the
#: temporaries in cache and avoids page faults on fresh allocations (measured ~4x faster
#: than whole 1024x1024 frames); it also bounds the temporary memory to ~100 bytes per
#: pixel of a tile, whatever the image size.
DEFAULT_TILE_PIXELS = 1 << 16


def drop_absent_terms(gbuffer: GBuffer) -> GBuffer:
    """The G-buffer without material maps that are zero everywhere (``ka``, ``ks``).

    A frame with no specular material then does no specular work at all. This looks at
    the data, so it runs eagerly, before any compiled shading.
    """
    changes = {}
    if gbuffer.ka is not None and not bool((gbuffer.ka != 0).any()):
        changes["ka"] = None
    if gbuffer.ks is not None and not bool((gbuffer.ks != 0).any()):
        changes.update(ks=None, shininess=None)
    return gbuffer.replace(**changes)


def shade_in_tiles(shading: PhongShading, gbuffer: GBuffer, tile_pixels: int = DEFAULT_TILE_PIXELS) -> Tensor:
    """``shading(gbuffer)`` evaluated in bands of rows of about ``tile_pixels`` pixels.

    Returns:
        ``(B, 3, H, W)``, equal to ``shading(gbuffer)``.
    """
    if tile_pixels < 1:
        raise InputError(f"tile_pixels must be positive, got {tile_pixels}")
    rows = max(1, tile_pixels // max(1, gbuffer.width))
    if rows >= gbuffer.height:
        return shading(gbuffer)
    bands = [shading(gbuffer.rows(top, top + rows)) for top in range(0, gbuffer.height, rows)]
    return torch.cat(bands, dim=2)


def relight(
    gbuffer: GBuffer,
    lights: Lights,
    *,
    convention: str = "lecture",
    two_sided: bool = False,
    background: Sequence[float] | Tensor = (0.0, 0.0, 0.0),
    tile_pixels: int = DEFAULT_TILE_PIXELS,
) -> Tensor:
    """Shade every pixel of ``gbuffer`` under ``lights`` (Phong shading), eagerly.

    Args:
        gbuffer: :class:`GBuffer` with ``(B, C, H, W)`` fields.
        lights: :class:`Lights` with ``(B, L, ...)`` fields (``B`` = 1 broadcasts), on the
            G-buffer's device; their dtype may differ (they are cast per use).

    Raises:
        InputError: a field the shading needs is missing, or the lights do not fit the
            G-buffer (device, batch size).
        convention, two_sided, background: as :class:`PhongShading`.
        tile_pixels: pixels shaded per step (see :data:`DEFAULT_TILE_PIXELS`).

    Returns:
        ``(B, 3, H, W)`` linear RGB, unclamped, in the G-buffer's dtype.

    For a compiled stage, use ``torch.compile(PhongShading(lights, ...))`` on
    ``drop_absent_terms(gbuffer)`` (what ``torchphong relight --compile`` does).
    """
    if gbuffer.mask is None:
        raise InputError("G-buffer has no 'mask', which shading needs")
    check_lights_fit(lights, gbuffer)  # before drop_absent_terms reads the data
    shading = PhongShading(lights, convention=convention, two_sided=two_sided, background=background)
    return shade_in_tiles(shading.to(gbuffer.mask.device), drop_absent_terms(gbuffer), tile_pixels)
