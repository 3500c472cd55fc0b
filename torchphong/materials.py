"""Phong materials: ``ka``, ``kd``, ``ks`` (RGB), ``shininess`` and the emission ``ke`` (RGB).

Each field is either constant per batch element, `(B, C)`, or a map over the points,
`(B, C, *S)` (for example a G-buffer's per-pixel maps); ``C`` is 3 for the
reflectances and the emission and 1 for shininess, and ``B = 1`` broadcasts. A term that
is None is *absent*: the reflection model skips it entirely (no ``ks`` means no specular
work, no ``ke`` no emission).
Defaults for files (``kd = 1`` and so on) are applied by the file readers, not here.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ._checks import InputError

#: The material terms: the three reflectances and the emission (shininess goes with ``ks``).
MATERIAL_TERMS = ("ka", "kd", "ks", "ke")
#: The host fact (`torchphong._host_facts`) that a per-vertex material ``(V, C)`` is one value
#: at every vertex.
UNIFORM = "one value at every vertex"
#: The exponent used when a material has ``ks`` but no shininess ([docs/scene-file.md](scene-file.md)).
DEFAULT_SHININESS = 1.0


def one_value(values: Tensor) -> Tensor:
    """``()`` bool: whether the per-vertex material ``values`` ``(V, C)`` are one value at every
    vertex (the fact `UNIFORM`)."""
    return (values == values[:1]).all()


class PhongMaterial(nn.Module):
    """Reflectances and shininess, registered as buffers (``.to()`` and ``state_dict`` work).

    Args:
        ka: RGB ambient reflectance, `(B, 3)` or `(B, 3, *S)`, or None when absent.
        kd: RGB diffuse reflectance, likewise.
        ks: RGB specular reflectance, likewise.
        ke: RGB emission (linear, at least 0), added to the reflected light, likewise.
        shininess: the exponent ``alpha >= 0``, `(B, 1)` or `(B, 1, *S)`, or a
            number when every point shares it (which lets the reflection model choose an
            exact fast path, see `torchphong.specular_power`); only used with ``ks``;
            `DEFAULT_SHININESS` when None.

    Examples:
        >>> m = PhongMaterial(kd=torch.tensor([[0.8, 0.2, 0.2]]))
        >>> m.field("kd", torch.zeros(2, 3, 8, 8)).shape, m.ks is None
        (torch.Size([1, 3, 1, 1]), True)
    """

    def __init__(
        self,
        *,
        ka: Tensor | None = None,
        kd: Tensor | None = None,
        ks: Tensor | None = None,
        shininess: Tensor | float | None = None,
        ke: Tensor | None = None,
    ) -> None:
        super().__init__()
        if ks is not None and shininess is None:
            shininess = DEFAULT_SHININESS
        #: The shininess as a number, or None when it is a tensor (a buffer).
        self.shared_shininess = None
        if isinstance(shininess, (int, float)):
            if not shininess >= 0:
                raise InputError(f"material shininess must be >= 0, got {shininess}")
            self.shared_shininess, shininess = float(shininess), None
        for name, value, channels in (("ka", ka, 3), ("kd", kd, 3), ("ks", ks, 3), ("shininess", shininess, 1),
                                       ("ke", ke, 3)):
            if value is not None:
                value = torch.as_tensor(value)
                if not value.is_floating_point() or value.ndim < 2 or value.shape[1] != channels:
                    raise InputError(
                        f"material {name} must be a floating tensor of shape (B, {channels}) or "
                        f"(B, {channels}, ...), got {tuple(value.shape)} {value.dtype}"
                    )
            self.register_buffer(name, value)

    def field(self, name: str, like: Tensor) -> Tensor | float | None:
        """The field ``name`` in ``like``'s dtype, shaped to broadcast over its points, or None
        (the shininess: a number when it was given as one)."""
        if name == "shininess" and self.shared_shininess is not None:
            return self.shared_shininess
        value = getattr(self, name)
        if value is None:
            return None
        return value.reshape(value.shape + (1,) * (like.ndim - value.ndim)).to(like.dtype)
