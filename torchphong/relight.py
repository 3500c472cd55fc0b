"""``relight``: the shading stage alone, G-buffer in, image out ([docs/api.md](api.md)).

Before shading, the stage is fitted to the data, eagerly (`specialize`): material
maps that are zero everywhere are dropped (no specular work without a specular pixel),
and a shininess every specular pixel shares becomes a number (the exact fast paths of
`torchphong.specular_power`). Then the stage runs compiled or in eager tiles, as
`torchphong.compiled` decides.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from ._checks import InputError
from ._layout import in_memory_order
from ._numerics import step
from ._tracing import tracing
from .compiled import run_stage, sharing_cores
from .gbuffer import GBuffer
from .lights import Lights
from .shading import PhongShading, check_lights_fit
from .specular_power import shared_shininess

#: Pixels shaded per step in eager mode: a 512x512 frame in one step, larger frames in
#: bands of rows. Bands of about this size keep the temporaries in cache (whole 1024x1024
#: frames: ~1.9x slower, measured), and few enough that the ~10 us dispatch of each of a
#: band's ~200 operations stays small (bands of 64k pixels: 1.1-1.3x slower at 512x512);
#: they also bound the temporary memory to ~100 bytes per pixel of a band, whatever the
#: image size.
DEFAULT_TILE_PIXELS = 1 << 18


def drop_absent_terms(gbuffer: GBuffer) -> GBuffer:
    """The G-buffer without material maps that are zero everywhere (``ka``, ``ks``, ``ke``).

    A frame with no specular material then does no specular work at all, and one that
    emits no light no emission work. This looks at the data, so it runs eagerly, before
    any compiled shading.
    """
    changes = {}
    for name in ("ka", "ke"):
        if getattr(gbuffer, name) is not None and _zero_everywhere(getattr(gbuffer, name)):
            changes[name] = None
    if gbuffer.ks is not None and _zero_everywhere(gbuffer.ks):
        changes.update(ks=None, shininess=None)
    return gbuffer.replace(**changes)


def _zero_everywhere(values: Tensor) -> bool:
    """Whether every element is 0 (one fused min/max pass: comparisons and ``any`` on
    boolean tensors are ~7x slower on CPU)."""
    low, high = torch.aminmax(in_memory_order(values))
    return bool(low == 0) and bool(high == 0)


def fit_to_data(gbuffer: GBuffer) -> tuple[GBuffer, float | None]:
    """``gbuffer`` without absent terms (`drop_absent_terms`), and the shininess every
    hit pixel shares as a number (its map then dropped), or None."""
    gbuffer = drop_absent_terms(gbuffer)
    if gbuffer.ks is None or gbuffer.shininess is None or gbuffer.shininess.requires_grad:
        return gbuffer, None
    shininess = shared_shininess(gbuffer.shininess, step(gbuffer.mask - 0.5))
    return (gbuffer, None) if shininess is None else (gbuffer.replace(shininess=None), shininess)


def specialize(shading: PhongShading, gbuffer: GBuffer) -> tuple[PhongShading, GBuffer]:
    """``shading`` and ``gbuffer`` fitted to the data (`fit_to_data`): they shade equally."""
    gbuffer, shininess = fit_to_data(gbuffer)
    return shading.specialized(shininess=shininess), gbuffer


def shade_in_tiles(shading: PhongShading, gbuffer: GBuffer, tile_pixels: int = DEFAULT_TILE_PIXELS) -> Tensor:
    """``shading(gbuffer)`` evaluated eagerly in bands of rows of about ``tile_pixels`` pixels,
    under the stage's lights [`fixed`][torchphong.lights.Lights.fixed] (the same values, fewer
    operations: eager code may specialise on light values, compiled code may not).

    Returns:
        ``(B, 3, H, W)``, equal to ``shading(gbuffer)``.
    """
    if tile_pixels < 1:
        raise InputError(f"tile_pixels must be positive, got {tile_pixels}")
    shading = shading.with_lights(shading.lights.fixed())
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
    specular_power: str = "exact",
    compile: bool | None = None,
    tile_pixels: int = DEFAULT_TILE_PIXELS,
) -> Tensor:
    """Shade every pixel of ``gbuffer`` under ``lights`` (Phong shading).

    Args:
        gbuffer: [`GBuffer`][torchphong.gbuffer.GBuffer] with ``(B, C, H, W)`` fields.
        lights: [`Lights`][torchphong.lights.Lights] with ``(B, L, ...)`` fields (``B`` = 1 broadcasts), on the
            G-buffer's device; their dtype may differ (they are cast per use).
        convention: ``"lecture"`` or ``"opengl"``, as [`PhongShading`][].
        two_sided: flip normals facing away from the eye, as [`PhongShading`][].
        background: the linear RGB of background pixels, as [`PhongShading`][].
        specular_power: ``"exact"``, ``"schlick"`` or ``"lyon16"``, as [`PhongShading`][].
        compile: True to run the stage compiled (``torch.compile``), False for eager
            tiles, None (default) to let `torchphong.compiled.run_stage` decide:
            compiled for calls big enough to pay back the compilation or whose
            configuration is compiled already, eager otherwise and as the fallback.
        tile_pixels: pixels shaded per eager step (see `DEFAULT_TILE_PIXELS`).

    Raises:
        InputError: a field the shading needs is missing, or the lights do not fit the
            G-buffer (device, batch size).

    Returns:
        ``(B, 3, H, W)`` linear RGB, unclamped, in the G-buffer's dtype.

    Examples:
        >>> import torchphong as tp
        >>> gbuffer = tp.sphere_gbuffer(height=16, width=16, ks=(0.5,) * 3, shininess=20.0)
        >>> lights = tp.parse_lights([{"type": "directional", "direction": [0, 0, -1], "color": 1}])
        >>> image = tp.relight(gbuffer, lights)
        >>> image.shape, bool((image[..., 0, 0] == 0).all())  # a corner is background: black
        (torch.Size([1, 3, 16, 16]), True)
    """
    if gbuffer.mask is None:
        raise InputError("G-buffer has no 'mask', which shading needs")
    check_lights_fit(lights, gbuffer)  # before specialize reads the data
    shading = PhongShading(lights, convention=convention, two_sided=two_sided, background=background,
                           specular_power=specular_power).to(gbuffer.mask.device)
    if tracing():  # inside a user's compiled function: no looks at the data
        return shading(gbuffer)
    shading, gbuffer = specialize(shading, gbuffer)
    with sharing_cores():
        return run_stage(shading, gbuffer, compile=compile, eager=lambda: shade_in_tiles(shading, gbuffer, tile_pixels))
