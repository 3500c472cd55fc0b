"""The Phong reflection model ([docs/lighting.md](lighting.md)): the only place the formula is written.

Per point ``p`` with normal ``n``, seen from ``eye``, and per colour channel::

    I = ke + ka * A + sum_i [ ka * La_i + att_i * spot_i * ( kd * Ld_i * max(n.l_i, 0)
                                          + ks * Ls_i * max(r_i.v, 0)^alpha * [n.l_i > 0] ) ]

``ke`` is the surface's own emission, added as it is: not lit, not attenuated.

It is shape-agnostic over points: vector fields are ``(B, 3, *S)``, with ``*S`` the pixels
of a G-buffer (Phong shading), the vertices of a mesh (Gouraud) or its faces (flat), and
are worked on as three planes ([`Vectors`][torchphong.vectors.Vectors]).

Work follows the scene: a material without ``ks`` or lights without specular intensities
do no specular work, one without ``ke`` no emission, directional lights no attenuation, point lights no cone, and the
per-light ambient terms that need no per-point work are summed once per batch element.
Each light's terms are scalar weights per point; the light colours are mixed in once,
after the loop over lights (one matrix product per term, `mix_colours`), and so are
the ``kd``/``ks`` products.
"""

from __future__ import annotations

from collections.abc import Collection

import torch
from torch import Tensor

from ._checks import InputError, check_choice, check_vectors
from ._numerics import (compute_dtype, gradients_needed, is_exporting, one_minus_cosine, step, unit, unit_and_length,
                        unit_direction)
from ._tracing import tracing
from .lights import DirectionalLights, LightGroup, Lights, per_point, vector_per_point
from .materials import PhongMaterial
from .specular_power import SPECULAR_POWERS
from .specular_power import specular_power as power_of_highlight
from .vectors import Vectors, broadcast_shapes

CONVENTIONS = ("lecture", "opengl")


def reflect(direction: Vectors, normal: Vectors) -> Vectors:
    """The mirror image ``2 (n.d) n - d`` of unit vectors ``direction`` about ``normal``.

    Both point away from the surface, and so does the result: the reflection ``r`` of the
    direction to the light, or the eye direction mirrored (`specular_one_minus_cosine`).

    Examples:
        >>> to_light = Vectors.of(torch.tensor([[1.0, 0, 1]]).T[None] / 2**0.5)
        >>> reflect(to_light, Vectors.of(torch.tensor([[0.0, 0, 1]]).T[None])).tensor().flatten()
        tensor([-0.7071,  0.0000,  0.7071])
    """
    return normal.scaled(2.0 * normal.dot(direction)) - direction


def specular_one_minus_cosine(normal: Vectors, to_light: Vectors, toward_eye: Vectors, *, half_vector: bool,
                              safe_gradients: bool = True) -> Tensor:
    """``1 - r.v`` (lecture) or ``1 - n.h`` (OpenGL), via `one_minus_cosine`.

    ``r`` is `reflect` of ``l`` about ``n``. Since a reflection is symmetric,
    ``r.v = l.r_v`` with ``r_v = reflect(v, n)``, the eye direction mirrored: the lecture
    convention takes ``toward_eye = r_v``, made once per point, and saves each light the
    reflection (7 of its ~50 passes). ``h = normalize(l + v)`` is the half vector, and
    where ``l = -v`` (no half vector) the cosine counts as 0; the OpenGL convention takes
    ``toward_eye = v``.

    Args:
        normal, to_light, toward_eye: unit vectors, `(B, 3, *S)` (or broadcastable).
        safe_gradients: see `gradients_needed`.

    Returns:
        `(B, 1, *S)`.
    """
    if not half_vector:
        return one_minus_cosine(to_light, toward_eye)
    half, length, _ = unit_and_length(to_light + toward_eye, safe_gradients=safe_gradients)
    # No half vector (length 0, so half = 0): 1 - cos must be 1, and |n - 0|^2 / 2 is 1/2.
    return one_minus_cosine(normal, half) + 0.5 * (1.0 - step(length))


def _add(total: Tensor | None, term: Tensor) -> Tensor:
    """``total + term``, where None stands for a sum with no terms yet."""
    return term if total is None else total + term


def mix_colours(weights: list[Tensor], colours: list[Tensor]) -> Tensor | None:
    """``sum_l colours[l] * weights[l]``: light colours `(B, 3)` times scalar weights
    `(B, 1, *S)`, `(B, 3, *S)`; None when there are no terms.

    The weights are stacked on a light axis and mixed by one matrix product, one pass over
    them instead of two three-channel passes per light (in onnxruntime and eager). Under
    torch.compile the terms are summed light by light instead, which inductor fuses into
    the loop over pixels (a matrix product would end the fused loop and store every weight).

    Examples:
        >>> mix_colours([torch.ones(1, 1, 2), torch.full((1, 1, 2), 2.0)],
        ...             [torch.tensor([[1.0, 0, 0]]), torch.tensor([[0.0, 1, 0]])]).tolist()
        [[[1.0, 1.0], [2.0, 2.0], [0.0, 0.0]]]
    """
    if not weights:
        return None
    if len(weights) == 1 or (tracing() and not is_exporting()):
        total = None
        for weight, colour in zip(weights, colours):
            total = _add(total, per_point(colour, weight) * weight)
        return total
    stacked = torch.cat(torch.broadcast_tensors(*weights), dim=1)  # (B, L, *S)
    matrix = torch.stack(torch.broadcast_tensors(*colours), dim=2)  # (B, 3, L)
    mixed = torch.matmul(matrix, stacked.flatten(2))  # (B, 3, prod(S))
    return mixed.reshape(mixed.shape[:2] + stacked.shape[2:])


def uses_view(lights: Lights, *, specular: bool, two_sided: bool) -> bool:
    """Whether shading needs the view vector (and so ``eye``): for highlights (a specular
    material lit by a light with a specular intensity) or to flip back-facing normals."""
    return two_sided or (specular and any(group.specular is not None for group in lights.emitters()))


def per_point_terms(group: LightGroup, *, terms: Collection[str], opengl: bool) -> tuple[bool, bool, bool]:
    """Which of ``group``'s diffuse, specular and ambient terms need work at every point,
    given the material ``terms`` present (``ka``, ``kd``, ``ks``) and the convention.

    A light term counts where the light has the intensity and the material the matching
    reflectance; an ambient term only where the convention attenuates it (OpenGL's
    positional lights); everywhere else it is part of the global ambient, summed once.
    """
    ambient = "ka" in terms and group.ambient is not None and Lights.ambient_per_point(group, attenuated_ambient=opengl)
    return "kd" in terms and group.diffuse is not None, "ks" in terms and group.specular is not None, ambient


def uses_position(lights: Lights, *, view: bool, terms: Collection[str], opengl: bool) -> bool:
    """Whether shading needs the points' positions: for the view vector, or for a
    positional light that does per-point work (see `per_point_terms`)."""
    return view or any(not isinstance(group, DirectionalLights) and any(per_point_terms(group, terms=terms,
                                                                                       opengl=opengl))
                       for group in lights.emitters())


def phong_illumination(
    position: Tensor | None,
    normal: Tensor,
    eye: Tensor | None,
    material: PhongMaterial,
    lights: Lights,
    *,
    convention: str = "lecture",
    two_sided: bool = False,
    specular_power: str = "exact",
) -> Tensor:
    """Linear RGB radiance of points under ``lights`` ([docs/lighting.md](lighting.md)), unclamped.

    Args:
        position: world-space points, `(B, 3, *S)`; may be None when
            `uses_position` says the scene does not need it.
        normal: surface normals (normalised here; zero-length ones reflect only ambient
            light), `(B, 3, *S)`.
        eye: camera positions, `(B, 3)`; may be None when `uses_view` says so.
        material: [`PhongMaterial`][torchphong.materials.PhongMaterial], constants `(B, C)` or maps
            `(B, C, *S)`.
        lights: [`Lights`][torchphong.lights.Lights]; every field `(B, L, ...)`, ``B`` = 1 broadcasts.
        convention: ``"lecture"`` (``r.v``, unattenuated per-light ambient) or ``"opengl"``
            (``n.h``, per-light ambient times ``att * spot``). Default attenuation
            coefficients are a property of the lights (see `torchphong.lights_file`).
        two_sided: flip normals that face away from the eye.
        specular_power: how ``max(cos, 0)^alpha`` is evaluated: ``"exact"`` or an
            approximation (see `torchphong.specular_power`). A shininess given to
            ``material`` as a number takes the exact fast paths.

    Returns:
        `(B, 3, *S)`, in ``normal.dtype``; float16/bfloat16 inputs are evaluated in float32.
        Without gradients to keep (see `gradients_needed`)
        the maths takes its fast form, with the same values.

    Examples:
        >>> from torchphong.lights import DirectionalLights
        >>> lights = Lights(directional=DirectionalLights(torch.tensor([[[0.0, 0.0, -1.0]]]),
        ...                                                diffuse=torch.ones(1, 1, 3)))
        >>> rgb = phong_illumination(torch.zeros(2, 3, 4, 4), torch.tensor([0.0, 0, 1]).view(1, 3, 1, 1).expand(2, 3, 4, 4),
        ...                          torch.tensor([[0.0, 0, 3]]), PhongMaterial(kd=torch.ones(1, 3)), lights)
        >>> rgb.shape, rgb[0, :, 0, 0].tolist()
        (torch.Size([2, 3, 4, 4]), [1.0, 1.0, 1.0])
    """
    check_choice("convention", convention, CONVENTIONS)
    check_choice("specular_power", specular_power, SPECULAR_POWERS)
    check_vectors("normal", normal)
    opengl = convention == "opengl"
    out_dtype = normal.dtype
    safe = gradients_needed([position, normal, eye, *material.buffers(), *lights.tensors()])
    n = unit_direction(Vectors.of(normal.to(compute_dtype(out_dtype))), safe_gradients=safe)
    ka, kd, ks = (material.field(name, n) for name in ("ka", "kd", "ks"))
    shininess = material.field("shininess", n) if ks is not None else None
    terms = [name for name, value in (("ka", ka), ("kd", kd), ("ks", ks)) if value is not None]
    highlights = uses_view(lights, specular=ks is not None, two_sided=False)
    view = highlights or two_sided
    if uses_position(lights, view=view, terms=terms, opengl=opengl):
        if position is None:
            raise InputError("position is needed for positional lights and highlights, got None")
        check_vectors("position", position)
        position = Vectors.of(position.to(n.dtype))
    else:
        position = None  # directional lights only: not read, whatever was passed
    if view:
        if eye is None:
            raise InputError("eye is needed for highlights and two-sided shading, got None")
        check_vectors("eye", eye)
        to_eye = unit(vector_per_point(eye, n) - position, safe_gradients=safe)
    if two_sided:
        # Normals facing away from the viewer are flipped, so back faces are lit like fronts.
        n = n.scaled(1.0 - 2.0 * step(-n.dot(to_eye)))
    if highlights:
        # What each light's highlight cosine is taken against: see specular_one_minus_cosine.
        toward_eye = to_eye if opengl else reflect(to_eye, n)

    # Per term, each light's scalar weight per point and its colour, mixed after the loop.
    weights: dict[str, list[Tensor]] = {"diffuse": [], "specular": [], "ambient": []}
    colours: dict[str, list[Tensor]] = {"diffuse": [], "specular": [], "ambient": []}
    for group in lights.emitters():
        lit_diffuse, lit_specular, lit_ambient = per_point_terms(group, terms=terms, opengl=opengl)
        if not (lit_diffuse or lit_specular or lit_ambient):
            continue  # nothing of this group needs per-point work (its ambient is global)
        for k in range(group.count):
            # Directional lights read only the points' shape, which the normals have too.
            to_light, falloff = group.incident(n if position is None else position, k, safe_gradients=safe)
            n_dot_l = n.dot(to_light) if lit_diffuse or lit_specular else None
            if lit_diffuse:
                # Below the horizon (n.l <= 0) a light gives no diffuse light.
                weight = n_dot_l.clamp_min(0.0)
                weights["diffuse"].append(weight if falloff is None else weight * falloff)
            if lit_specular:
                one_minus_cos = specular_one_minus_cosine(n, to_light, toward_eye, half_vector=opengl,
                                                          safe_gradients=safe)
                # No highlight from a light below the horizon; none behind the mirror direction
                # (the power is 0 where the cosine is <= 0).
                highlight = step(n_dot_l) * power_of_highlight(one_minus_cos, shininess, method=specular_power,
                                                               safe_gradients=safe)
                weights["specular"].append(highlight if falloff is None else highlight * falloff)
            if lit_ambient:  # OpenGL attenuates a positional light's ambient term too
                weights["ambient"].append(falloff)
            for term, lit in (("diffuse", lit_diffuse), ("specular", lit_specular), ("ambient", lit_ambient)):
                if lit:
                    colours[term].append(group.intensity(term, k, n.dtype))
    diffuse, specular, local_ambient = (mix_colours(weights[term], colours[term])
                                        for term in ("diffuse", "specular", "ambient"))

    rgb = material.field("ke", n)  # the emission: None when absent
    if ka is not None:
        ambient = lights.global_ambient(attenuated_ambient=opengl)
        ambient = local_ambient if ambient is None else _add(local_ambient, per_point(ambient, n))
        if ambient is not None:
            rgb = _add(rgb, ka * ambient)
    if diffuse is not None:
        rgb = _add(rgb, kd * diffuse)
    if specular is not None:
        rgb = _add(rgb, ks * specular)
    if rgb is None:  # nothing in the scene reflects or emits: black
        rgb = torch.zeros((), dtype=n.dtype, device=n.device)
    shape = broadcast_shapes(n.shape, rgb.shape)
    return rgb.expand(shape).to(out_dtype)
