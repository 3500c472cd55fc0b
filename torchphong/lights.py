"""Light sources, stacked along a light axis: every field is ``B x L x ...``.

A group holds ``L`` lights of one kind for each of ``B`` batch elements (``B = 1``
broadcasts over the batch), so each sample can have its own lights and a scene mixes any
kinds and counts through [`Lights`][]. Fields are buffers; `LightGroup.learn`
turns chosen ones into ``nn.Parameter`` s. An intensity that a group does not have is
``None``, and the reflection model then does no work for it (no zero tensors).

Every emitting group answers one question,
`incident`: for light ``k`` and points
``(B, 3, *S)``, the unit direction *towards* the light and the scalar ``att * spot`` factor
(``None`` for directional lights, which have neither). Vectors at points are
[`Vectors`][torchphong.vectors.Vectors] (see there for why).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from ._checks import InputError, check_light_field, check_same_batch, check_same_lights
from ._numerics import one_minus_cosine, power_of_cosine, reciprocal, step, unit, unit_and_length
from ._host_facts import remembered
from ._pinned import pinned
from ._tracing import tracing
from .vectors import Vectors

#: ``[a, b, c]`` of ``1 / (a + b d + c d^2)`` when a light does not say: the inverse-square
#: law of a point source (the lecture), and OpenGL's "no attenuation".
LECTURE_ATTENUATION = (0.0, 0.0, 1.0)
OPENGL_ATTENUATION = (1.0, 0.0, 0.0)


def per_point(values: Tensor, like: Tensor | Vectors) -> Tensor:
    """``(B, C)`` -> ``(B, C, 1, ..., 1)`` in ``like``'s dtype, to broadcast over ``like``'s points."""
    return values.reshape(values.shape + (1,) * (like.ndim - values.ndim)).to(like.dtype)


def vector_per_point(values: Tensor, like: Tensor | Vectors) -> Vectors:
    """``(B, 3)`` -> [`Vectors`][torchphong.vectors.Vectors] that broadcast over ``like``'s points
    (sliced per component, which an exported graph folds into constants for static lights)."""
    return Vectors(*(per_point(values[:, i : i + 1], like) for i in range(3)))


def offset_to(position: Tensor, points: Vectors) -> Vectors:
    """``position - points``: from each point to a position `(B, 3)`, in ``points``' dtype.

    When ``position`` is more precise than the points (float64 lights, float32 G-buffer),
    it is split into ``hi + lo`` in the points' dtype and the offset taken as
    ``(hi - p) + lo``: ``hi - p`` is exact for a light near the point (Sterbenz), so a light
    1e-6 away from a surface at distance 1 keeps its distance to ~1e-7 relative, where a
    float32 light position alone would be off by ~10 %.

    Args:
        position: `(B, 3)`.
        points: `(B, 3, *S)`.

    Returns:
        `(B, 3, *S)`.
    """
    high = position.to(points.dtype)
    offset = vector_per_point(high, points) - points
    if torch.finfo(position.dtype).eps < torch.finfo(points.dtype).eps:
        offset = offset + vector_per_point(position - high.to(position.dtype), points)
    return offset


def attenuation(distance: Tensor, distance_sq: Tensor, coefficients: Tensor, *,
                known: tuple[float, float, float] | None = None, safe_gradients: bool = True) -> Tensor:
    """Distance attenuation ``1 / (a + b d + c d^2)``.

    The denominator is clamped at the dtype's smallest normal number, so a light sitting on
    the surface (``d = 0``) under the inverse-square law gives a huge but finite factor.

    Args:
        distance: ``d``, shape `(B, 1, *S)`.
        distance_sq: ``d^2``, same shape (passed in because the caller has it already).
        coefficients: ``[a, b, c]``, shape `(B, 3)`.
        known: the same coefficients as numbers, when they are fixed (see
            [`Lights.fixed`][torchphong.lights.Lights.fixed]): a term with a zero coefficient is
            then not computed, nor
            a product by 1, nor the clamp when ``a`` alone keeps the denominator above it,
            and with ``b = c = 0`` the factor is one number. The sum is taken in the same
            order, so the values are the same.
        safe_gradients: False for the fast form (see `gradients_needed`);
            True keeps the gradient finite down to the smallest denominators.

    Examples:
        >>> d = torch.tensor([[[0.0, 1.0, 2.0]]])
        >>> attenuation(d, d * d, torch.tensor([[0.0, 0.0, 1.0]])).tolist()
        [[[8.507059173023462e+37, 1.0, 0.25]]]
    """
    tiny = torch.finfo(distance_sq.dtype).tiny
    if known is None:
        a, b, c = (per_point(coefficients[:, i : i + 1], distance) for i in range(3))
        denominator = a + b * distance + c * distance_sq
    else:
        denominator = _known_denominator(distance, distance_sq, known)
        if known[0] >= tiny and min(known[1:]) >= 0:
            return reciprocal(denominator, safe_gradients=safe_gradients)  # a >= tiny: no clamp needed
    return reciprocal(denominator.clamp_min(tiny), safe_gradients=safe_gradients)


def _known_denominator(distance: Tensor, distance_sq: Tensor, known: tuple[float, float, float]) -> Tensor:
    """``a + b d + c d^2`` for coefficients known as numbers, zero terms left out."""
    a, b, c = known
    total: Tensor | float = a
    for coefficient, value in ((b, distance), (c, distance_sq)):
        if coefficient != 0:
            term = value if coefficient == 1 else coefficient * value
            total = term if isinstance(total, float) and total == 0 else total + term
    if isinstance(total, float):  # constant: one number, shaped to broadcast
        return torch.full((1,) * distance_sq.ndim, total, dtype=distance_sq.dtype, device=distance_sq.device)
    return total


def spot_falloff(to_light: Vectors, axis: Vectors, exponent: Tensor, cos_cutoff: Tensor, *,
                 safe_gradients: bool = True) -> Tensor:
    """The lecture's spotlight cone: ``max(-l . s, 0)^e`` within the cutoff angle, else 0.

    Args:
        to_light: unit vectors ``l`` from the points to the light, `(B, 3, *S)`.
        axis: the unit spot axis ``s``, broadcastable to ``to_light``.
        exponent: ``e >= 0``, broadcastable to `(B, 1, *S)` (``0^0 = 1``).
        cos_cutoff: cosine of the cutoff angle, broadcastable likewise.
        safe_gradients: see `gradients_needed`.

    Returns:
        `(B, 1, *S)`.

    Examples:
        >>> s = Vectors.of(torch.tensor([0.0, 0.0, -1.0]).view(1, 3, 1))
        >>> l = Vectors.of(torch.tensor([[0.0, 0.6, 0.6], [0.0, 0.0, 0.8], [1.0, 1.0, 1.0]]).T[None])
        >>> spot_falloff(unit(l), s, torch.tensor(2.0), torch.tensor(0.7)).flatten()  # 45 deg, axis, 54.7 deg
        tensor([0.5000, 1.0000, 0.0000])
    """
    # cos(angle) = -l.s, and 1 - cos = |l + s|^2 / 2 (see one_minus_cosine).
    cone = power_of_cosine(one_minus_cosine(to_light, -axis), exponent, safe_gradients=safe_gradients)
    outside = cos_cutoff + to_light.dot(axis)  # > 0 outside the cone, <= 0 inside (cutoff included)
    return cone * (1.0 - step(outside))


def _inverse_square_unless_given(attenuation: Tensor | None, position: Tensor) -> Tensor:
    """``attenuation``, or `LECTURE_ATTENUATION` for every light of ``position`` `(B, L, 3)`."""
    if attenuation is not None:
        return attenuation
    position = torch.as_tensor(position)
    shape = (*position.shape[:-1], 3) if position.ndim else (3,)  # a wrong shape is named by the group's check
    default = position.new_tensor(LECTURE_ATTENUATION) if position.is_floating_point() else torch.tensor(
        LECTURE_ATTENUATION)
    return default.expand(shape).clone()


def check_is_lights(value: object, where: str = "lights") -> None:
    """An [`InputError`][torchphong._checks.InputError] unless ``value`` is a [`Lights`][] (a list
    of light objects
    or a lights file is not: ``tp.load_lights`` makes one of either)."""
    if not isinstance(value, Lights):
        hint = " (tp.load_lights makes Lights of a list of light objects, or of a lights file)" \
            if isinstance(value, (list, tuple, dict, str)) else ""
        raise InputError(f"{where} must be torchphong Lights, got {type(value).__name__}{hint}")


class NoIntensityWarning(UserWarning):
    """A light made with no ambient, diffuse or specular intensity: it adds nothing."""


class LightGroup(nn.Module):
    """Common storage of a group of lights: ``(B, L, ...)`` buffers, optional intensities.

    Every field is checked here: its shape (naming the field and its shape), that the
    fields agree on ``L`` and on ``B`` (1 broadcasts). A group of emitters with no
    intensity at all warns ([`NoIntensityWarning`][]).
    """

    #: Fields of shape ``(B, L, 3)`` (or ``(B, L)`` for names in ``_scalar_fields``).
    _fields: tuple[str, ...] = ()
    _scalar_fields: tuple[str, ...] = ()
    _optional_fields: tuple[str, ...] = ()

    def __init__(self, **fields: Tensor | None) -> None:
        super().__init__()
        shapes = {}
        for name in self._fields:
            value = fields[name]
            if value is None:
                if name not in self._optional_fields:
                    raise InputError(f"{type(self).__name__}.{name} is required")
                self.register_buffer(name, None)
                continue
            value = torch.as_tensor(value)
            if not value.is_floating_point():
                value = value.to(torch.get_default_dtype())
            check_light_field(
                f"{type(self).__name__}.{name}", value, None if name in self._scalar_fields else 3
            )
            shapes[name] = value.shape
            self.register_buffer(name, value)
        check_same_lights(type(self).__name__, shapes)
        check_same_batch(type(self).__name__, shapes)
        self._count = next(iter(shapes.values()))[1]
        intensities = [name for name in ("ambient", "diffuse", "specular") if name in self._fields]
        if intensities and all(fields[name] is None for name in intensities):
            warnings.warn(f"{type(self).__name__} has no ambient, diffuse or specular intensity: these lights "
                          "add nothing to the image", NoIntensityWarning, stacklevel=3)

    @property
    def count(self) -> int:
        """``L``, the number of lights in the group."""
        return self._count

    def fields(self) -> dict[str, Tensor]:
        """The fields present (buffers or parameters), by name."""
        values = {name: getattr(self, name) for name in self._fields}
        return {name: value for name, value in values.items() if value is not None}

    def batch(self, index: int | slice) -> LightGroup:
        """Batch element(s) ``index`` of every field (a field of batch size 1 is shared)."""
        index = slice(index, index + 1 or None) if isinstance(index, int) else index  # -1: to the end
        fields = {name: None if value is None else value if value.shape[0] == 1 else value[index]
                  for name, value in ((name, getattr(self, name)) for name in self._fields)}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NoIntensityWarning)  # said when the group was made
            return type(self)(**fields)

    def learn(self, *names: str) -> LightGroup:
        """Turn the named buffers into ``nn.Parameter`` s (in place) and return ``self``.

        Examples:
            >>> light = PointLights(torch.zeros(1, 1, 3), diffuse=torch.ones(1, 1, 3)).learn("position")
            >>> [name for name, _ in light.named_parameters()]
            ['position']
        """
        for name in names:
            value = getattr(self, name, None)
            if name not in self._fields or value is None:
                raise InputError(f"{type(self).__name__} has no field {name!r} to learn")
            delattr(self, name)
            self.register_parameter(name, nn.Parameter(value.detach().clone()))
        return self

    def intensity(self, name: str, k: int, dtype: torch.dtype) -> Tensor | None:
        """Light ``k``'s ``ambient``/``diffuse``/``specular`` RGB, ``(B, 3)`` in ``dtype``, or None."""
        value = getattr(self, name)
        return None if value is None else value[:, k].to(dtype)


class AmbientLights(LightGroup):
    """Uniform ambient illumination (the lecture's ambient light source).

    Args:
        color: intensities, `(B, L, 3)`.

    Examples:
        >>> AmbientLights(torch.full((1, 2, 3), 0.1)).total().shape
        torch.Size([1, 3])
    """

    _fields = ("color",)

    def __init__(self, color: Tensor) -> None:
        super().__init__(color=color)

    def total(self) -> Tensor:
        """The summed ambient intensity ``A``, `(B, 3)`."""
        return self.color.sum(dim=1)


class DirectionalLights(LightGroup):
    """Distant lights: a direction of travel, no position, no attenuation.

    Args:
        direction: the way the light travels (need not be unit length), `(B, L, 3)`.
        ambient: RGB intensities `(B, L, 3)`, or None when absent.
        diffuse: likewise.
        specular: likewise.

    Examples:
        >>> light = DirectionalLights(torch.tensor([[[0.0, -1.0, 0.0]]]), diffuse=torch.ones(1, 1, 3))
        >>> light.count, light.direction.shape
        (1, torch.Size([1, 1, 3]))
    """

    _fields = ("direction", "ambient", "diffuse", "specular")
    _optional_fields = ("ambient", "diffuse", "specular")

    def __init__(
        self,
        direction: Tensor,
        *,
        ambient: Tensor | None = None,
        diffuse: Tensor | None = None,
        specular: Tensor | None = None,
    ) -> None:
        super().__init__(direction=direction, ambient=ambient, diffuse=diffuse, specular=specular)

    def incident(self, points: Vectors, k: int, *, safe_gradients: bool = True) -> tuple[Vectors, None]:
        """``(to_light, None)``: ``to_light = -normalize(direction_k)``, `(B, 3, 1, ...)`."""
        return -unit(vector_per_point(self.direction[:, k], points), safe_gradients=safe_gradients), None


def _shared_rows(attenuation: Tensor) -> tuple[tuple[float, float, float], ...] | None:
    """The ``(L, 3)`` rows of ``attenuation`` ``(B, L, 3)`` as numbers when every batch element
    has the same, else None (one host read)."""
    rows = attenuation.tolist()
    return tuple(tuple(map(float, light)) for light in rows[0]) if all(row == rows[0] for row in rows[1:]) else None


class PointLights(LightGroup):
    """Omnidirectional lights at ``position`` with ``1 / (a + b d + c d^2)`` attenuation.

    Args:
        position: world-space positions, `(B, L, 3)`.
        ambient: RGB intensities `(B, L, 3)`, or None when absent.
        diffuse: likewise.
        specular: likewise.
        attenuation: ``[a, b, c]`` per light, `(B, L, 3)`.

    Examples:
        >>> light = PointLights(torch.tensor([[[0.0, 0.0, 2.0]]]), diffuse=torch.ones(1, 1, 3),
        ...                     attenuation=torch.tensor([[[0.0, 0.0, 1.0]]]))
        >>> to_light, factor = light.incident(Vectors.of(torch.zeros(1, 3, 4, 5)), 0)
        >>> to_light.shape, factor.shape, factor[0, 0, 0, 0].item()
        (torch.Size([1, 3, 4, 5]), torch.Size([1, 1, 4, 5]), 0.25)
    """

    _fields = ("position", "attenuation", "ambient", "diffuse", "specular")
    _optional_fields = ("ambient", "diffuse", "specular")
    #: Every light's ``(a, b, c)`` as numbers when the group is
    #: [`fixed`][torchphong.lights.PointLights.fixed], else None.
    known_attenuation: tuple[tuple[float, float, float], ...] | None = None

    def __init__(
        self,
        position: Tensor,
        *,
        ambient: Tensor | None = None,
        diffuse: Tensor | None = None,
        specular: Tensor | None = None,
        attenuation: Tensor | None = None,
    ) -> None:
        super().__init__(
            position=position,
            attenuation=_inverse_square_unless_given(attenuation, position),
            ambient=ambient,
            diffuse=diffuse,
            specular=specular,
        )

    def fixed(self) -> PointLights:
        """A copy that knows its attenuation coefficients as numbers (the same buffers), so
        that [`attenuation`][] leaves out zero terms; itself when some field is learned
        or the coefficients differ across the batch. The host reads the coefficients once
        (one host sync), and again only after they change (`torchphong._host_facts`)."""
        learned = any(t.requires_grad for t in (*self.buffers(), *self.parameters()))
        known = None if learned else remembered(self.attenuation, "shared attenuation", _shared_rows)
        if known is None:
            return self
        copy = type(self)(**{name: getattr(self, name) for name in self._fields})
        copy.known_attenuation = known
        return copy

    def _towards(self, points: Vectors, k: int, safe_gradients: bool) -> tuple[Vectors, Tensor]:
        """Unit vectors to light ``k`` `(B, 3, *S)` and the attenuation `(B, 1, *S)`."""
        to_light, distance, distance_sq = unit_and_length(offset_to(self.position[:, k], points),
                                                          safe_gradients=safe_gradients)
        known = None if self.known_attenuation is None else self.known_attenuation[k]
        return to_light, attenuation(distance, distance_sq, self.attenuation[:, k], known=known,
                                     safe_gradients=safe_gradients)

    def incident(self, points: Vectors, k: int, *, safe_gradients: bool = True) -> tuple[Vectors, Tensor]:
        """``(to_light, att)`` for light ``k``: `(B, 3, *S)` and `(B, 1, *S)`."""
        return self._towards(points, k, safe_gradients)


class SpotLights(PointLights):
    """Point lights restricted to a cone: ``max(-l . s, 0)^e`` inside ``cutoff`` degrees, else 0.

    Args:
        position: as [`PointLights`][].
        direction: the spot axis ``s`` (need not be unit length), `(B, L, 3)`.
        cutoff: half-angle of the cone in degrees, in [0, 90], `(B, L)`.
        exponent: ``e >= 0``, `(B, L)`; zeros when None.
        ambient: as [`PointLights`][].
        diffuse: as [`PointLights`][].
        specular: as [`PointLights`][].
        attenuation: as [`PointLights`][].

    Examples:
        >>> spot = SpotLights(torch.tensor([[[0.0, 2.0, 0.0]]]), torch.tensor([[[0.0, -1.0, 0.0]]]),
        ...                   torch.tensor([[30.0]]), exponent=torch.tensor([[4.0]]), diffuse=torch.ones(1, 1, 3))
        >>> spot.count, spot.cutoff.tolist(), spot.attenuation.tolist()  # inverse-square by default
        (1, [[30.0]], [[[0.0, 0.0, 1.0]]])
    """

    _fields = PointLights._fields + ("direction", "cutoff", "exponent")
    _scalar_fields = ("cutoff", "exponent")

    def __init__(
        self,
        position: Tensor,
        direction: Tensor,
        cutoff: Tensor,
        *,
        exponent: Tensor | None = None,
        ambient: Tensor | None = None,
        diffuse: Tensor | None = None,
        specular: Tensor | None = None,
        attenuation: Tensor | None = None,
    ) -> None:
        cutoff = torch.as_tensor(cutoff)
        if exponent is None:
            exponent = torch.zeros(cutoff.shape, dtype=torch.as_tensor(direction).dtype, device=cutoff.device)
        # The point-light fields plus the cone's, validated together by LightGroup.
        LightGroup.__init__(
            self,
            position=position,
            attenuation=_inverse_square_unless_given(attenuation, position),
            ambient=ambient,
            diffuse=diffuse,
            specular=specular,
            direction=direction,
            cutoff=cutoff,
            exponent=exponent,
        )

    def incident(self, points: Vectors, k: int, *, safe_gradients: bool = True) -> tuple[Vectors, Tensor]:
        """``(to_light, att * spot)`` for light ``k``: `(B, 3, *S)` and `(B, 1, *S)`."""
        to_light, att = self._towards(points, k, safe_gradients)
        axis = unit(vector_per_point(self.direction[:, k], points))
        cos_cutoff = torch.cos(self.cutoff[:, k : k + 1] * (math.pi / 180.0))
        falloff = spot_falloff(
            to_light, axis, per_point(self.exponent[:, k : k + 1], points), per_point(cos_cutoff, points),
            safe_gradients=safe_gradients,
        )
        return to_light, att * falloff


#: The light kinds of [`Lights`][], in order.
KINDS = ("ambient", "directional", "point", "spot")


class Lights(nn.Module):
    """The lights of one scene variant, one optional group per kind.

    Args:
        ambient: the [`AmbientLights`][], or None when the scene has none.
        directional: the [`DirectionalLights`][], or None.
        point: the [`PointLights`][], or None.
        spot: the [`SpotLights`][], or None.

    Examples:
        >>> lights = Lights(point=PointLights(torch.zeros(1, 2, 3), diffuse=torch.ones(1, 2, 3)))
        >>> [type(g).__name__ for g in lights.emitters()]
        ['PointLights']
    """

    def __init__(
        self,
        *,
        ambient: AmbientLights | None = None,
        directional: DirectionalLights | None = None,
        point: PointLights | None = None,
        spot: SpotLights | None = None,
    ) -> None:
        super().__init__()
        self.ambient = ambient
        self.directional = directional
        self.point = point
        self.spot = spot
        if not tracing():  # traced sizes are symbolic; the tracer checks them
            shapes = {}
            for kind in KINDS:
                group = getattr(self, kind)
                shapes.update({} if group is None else {f"{kind}.{n}": v.shape for n, v in group.fields().items()})
            check_same_batch("lights", shapes)

    @staticmethod
    def cat(variants: Sequence[Lights]) -> Lights:
        """Concatenate along the batch axis: sample ``b`` lit by ``variants[b]``.

        Every variant must have the same kinds and counts of lights (and the same
        intensities present), as the variants of one scene or random spec do.
        """
        groups = {}
        for kind in KINDS:
            present = [getattr(v, kind) for v in variants]
            if all(g is None for g in present):
                continue
            if any(g is None for g in present) or len({g.count for g in present}) != 1:
                raise InputError(f"cannot batch lights with different {kind} lights")
            fields = {}
            for name in present[0]._fields:
                values = [getattr(g, name) for g in present]
                if any((v is None) != (values[0] is None) for v in values):
                    raise InputError(f"cannot batch {kind} lights with and without {name!r}")
                fields[name] = None if values[0] is None else torch.cat(values)
            groups[kind] = type(present[0])(**fields)
        return Lights(**groups)

    def pin_memory(self) -> Lights:
        """Its tensors in pinned (page-locked) memory, for ``DataLoader(pin_memory=True)`` and
        fast copies to a GPU (``lights.to(device, non_blocking=True)``); as they are where
        pinning is not available. In place, as `torch.nn.Module.to`; returns itself."""
        return self._apply(pinned)

    def fixed(self) -> Lights:
        """These lights for shading with fixed values: point and spot groups that know their
        attenuation coefficients as numbers
        ([`PointLights.fixed`][torchphong.lights.PointLights.fixed]), so the inverse-square
        law costs one product per point and OpenGL's default none. The values are the same.

        For stages whose lights are constants: an exported model with static lights, and
        eager shading. Compiled code keeps light values as inputs (new values recompile
        nothing), so it takes the lights as they are.
        """
        return Lights(ambient=self.ambient, directional=self.directional,
                      point=None if self.point is None else self.point.fixed(),
                      spot=None if self.spot is None else self.spot.fixed())

    def __getitem__(self, index: int | slice) -> Lights:
        """The lights of batch element(s) ``index`` (an int keeps the batch axis, of size 1).

        Examples:
            >>> lights = Lights(point=PointLights(torch.rand(4, 2, 3), diffuse=torch.ones(1, 2, 3)))
            >>> lights[1].point.position.shape, lights[1:3].point.position.shape
            (torch.Size([1, 2, 3]), torch.Size([2, 2, 3]))
        """
        if not isinstance(index, (int, slice)):
            raise InputError(f"lights are indexed by an int or a slice of batch elements, got {type(index).__name__}")
        groups = {kind: getattr(self, kind) for kind in KINDS}
        return Lights(**{kind: None if group is None else group.batch(index) for kind, group in groups.items()})

    def groups(self) -> list[LightGroup]:
        """The groups present (ambient, directional, point, spot), in that order."""
        return [g for g in (self.ambient, self.directional, self.point, self.spot) if g is not None]

    def tensors(self) -> list[Tensor]:
        """Every field of every group (buffers and parameters), read by name: what
        ``torch.compile`` traces through where ``buffers()`` of a module built inside the
        compiled function would break the graph."""
        return [value for group in self.groups() for value in group.fields().values()]

    def emitters(self) -> list[LightGroup]:
        """The groups with a direction (directional, point, spot), in that order."""
        return [g for g in (self.directional, self.point, self.spot) if g is not None]

    @staticmethod
    def ambient_per_point(group: LightGroup, *, attenuated_ambient: bool) -> bool:
        """Whether ``group``'s ambient term varies per point: under a convention that
        attenuates it (OpenGL), for positional lights; directional ones have no attenuation."""
        return attenuated_ambient and not isinstance(group, DirectionalLights)

    def global_ambient(self, *, attenuated_ambient: bool) -> Tensor | None:
        """The ambient intensity that needs no per-point work, `(B, 3)`, or None if zero.

        That is the ambient lights' sum ``A`` plus each emitter's own ambient term, except
        where the convention attenuates it (OpenGL's point and spot lights), which the
        reflection model then adds per point.
        """
        terms = [self.ambient.total()] if self.ambient is not None else []
        for group in self.emitters():
            if group.ambient is not None and not self.ambient_per_point(group, attenuated_ambient=attenuated_ambient):
                terms.append(group.ambient.sum(dim=1))
        return sum(terms[1:], terms[0]) if terms else None
