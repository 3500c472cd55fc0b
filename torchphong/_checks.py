"""The one validation style of torchphong: raise [`InputError`][] naming what is wrong."""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor


class InputError(ValueError):
    """Bad input from a user: a file, a key, a shape or a value. The CLI maps it to exit 2.

    Examples:
        >>> import torchphong as tp
        >>> try:
        ...     tp.parse_lights([{"type": "laser"}])
        ... except tp.InputError as error:  # also a ValueError
        ...     print(error)
        lights[0].type: unknown light type 'laser' (one of ambient, directional, point, spot)
    """


class DamagedFile(InputError):
    """A file that exists but is damaged: bytes that do not parse, truncated data,
    non-finite values where a surface was hit.

    In a dataset this is one bad frame, reported and skipped. A file that is missing, or
    that reads but lacks what is needed (a channel, an array), is a mistake in the command
    or the mapping, the same for every frame, and stops the job before anything is written.
    """


def shape_text(value: object) -> str:
    """What an error says a value was: a tensor's shape, ``(3, 4)``, or the type of anything else."""
    return str(tuple(value.shape)) if isinstance(value, Tensor) else type(value).__name__


def path_text(path: object) -> str:
    """A file name for a one-line message: as it is, or quoted with escapes where it holds a
    character that does not print (a newline, say)."""
    text = str(path)
    return text if text.isprintable() else repr(text)


def check_vectors(name: str, x: Tensor, *, dim: int = 1, size: int = 3) -> None:
    """Raise unless ``x`` is a floating tensor with ``size`` entries along ``dim``."""
    if not x.is_floating_point():
        raise InputError(f"{name} must be a floating-point tensor, got {x.dtype}")
    if x.ndim < 2 or x.shape[dim] != size:
        raise InputError(f"{name} must have {size} entries along dim {dim}, got {tuple(x.shape)}")


def check_light_field(name: str, x: Tensor, last: int | None) -> None:
    """Raise unless ``x`` is ``(B, L, last)`` (or ``(B, L)`` when ``last`` is None) and floating."""
    want = 2 if last is None else 3
    if not x.is_floating_point():
        raise InputError(f"{name} must be a floating-point tensor, got {x.dtype}")
    if x.ndim != want or (last is not None and x.shape[-1] != last):
        shape = "(B, L)" if last is None else f"(B, L, {last})"
        raise InputError(f"{name} must have shape {shape}, got {tuple(x.shape)}")


def check_same_lights(group: str, shapes: dict[str, Sequence[int]]) -> None:
    """Raise unless every field of a light group has the same light count ``L``."""
    counts = {name: shape[1] for name, shape in shapes.items()}
    if len(set(counts.values())) > 1:
        raise InputError(f"{group}: fields disagree on the number of lights: {counts}")


def check_same_batch(what: str, shapes: dict[str, Sequence[int]]) -> None:
    """Raise unless the fields' batch sizes agree (each 1, which broadcasts, or one ``B``),
    naming two that disagree and their shapes."""
    batched = [(name, tuple(shape)) for name, shape in shapes.items() if shape[0] != 1]
    # Compared pairwise, not hashed: traced (torch.export), the batch sizes are symbols.
    first = batched[0] if batched else None
    other = next(((name, shape) for name, shape in batched[1:] if shape[0] != first[1][0]), None)
    if other is not None:
        raise InputError(f"{what}: batch sizes disagree: {first[0]} has shape {first[1]} but {other[0]} has "
                         f"{other[1]} (each must be 1 or the same B)")


def check_choice(name: str, value: str, choices: Sequence[str]) -> None:
    """Raise unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise InputError(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")
