"""Writing images: ``.npy`` (float32 linear), ``.png`` (8-bit sRGB), ``.exr`` (linear half).

Every writer is atomic (see `torchphong._atomic`). Arrays on disk are ``H x W x C``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ._atomic import atomic_output
from ._checks import InputError

FORMATS = ("png", "npy", "exr")


def srgb8(rgb: Tensor) -> Tensor:
    """Linear RGB ``(3, H, W)`` -> 8-bit sRGB ``(3, H, W)`` uint8: clamped to [0, 1], then encoded.

    Examples:
        >>> srgb8(torch.tensor([0.0, 0.5, 2.0]).view(3, 1, 1)).flatten().tolist()
        [0, 188, 255]
    """
    import kornia  # here, not at import: kornia costs half a second of start-up

    encoded = kornia.color.linear_rgb_to_rgb(rgb.float().clamp(0.0, 1.0))
    return (encoded * 255.0).round().to(torch.uint8)


def exr_available() -> bool:
    """Whether the optional OpenEXR bindings (``pip install torchphong[exr]``) are installed."""
    try:
        import OpenEXR  # noqa: F401
    except ImportError:
        return False
    return True


def check_format(fmt: str) -> None:
    """Raise unless ``fmt`` is a known format that can be written here."""
    if fmt not in FORMATS:
        raise InputError(f"unknown image format {fmt!r} (one of {', '.join(FORMATS)})")
    if fmt == "exr" and not exr_available():
        raise InputError("EXR output needs the OpenEXR bindings: pip install 'torchphong[exr]'")


def write_image(path: str | os.PathLike, rgb: Tensor) -> None:
    """Write linear RGB ``(3, H, W)`` to ``path``; the suffix picks the format."""
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    check_format(fmt)
    rgb = rgb.detach().to("cpu", torch.float32)
    with atomic_output(path) as tmp:
        if fmt == "npy":
            with open(tmp, "wb") as f:
                np.save(f, rgb.permute(1, 2, 0).contiguous().numpy())
        elif fmt == "png":
            import kornia

            kornia.io.write_image(tmp, srgb8(rgb))
        else:
            import OpenEXR

            pixels = rgb.permute(1, 2, 0).contiguous().numpy().astype(np.float16)
            with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION}, {"RGB": pixels}) as exr:
                exr.write(str(tmp))
