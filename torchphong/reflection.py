"""The Phong reflection model (CONTRACT section 1): the only place the formula is written.

Per point ``p`` with normal ``n``, seen from ``eye``, and per colour channel::

    I = ka * A + sum_i [ ka * La_i + att_i * spot_i * ( kd * Ld_i * max(n.l_i, 0)
                                     + ks * Ls_i * max(r_i.v, 0)^alpha * [n.l_i > 0] ) ]

It is shape-agnostic over points: vectors lie along dim 1, ``(B, 3, *S)``, with ``*S`` the
pixels of a G-buffer (Phong shading), the vertices of a mesh (Gouraud) or its faces (flat).

Work follows the scene: a material without ``ks`` or lights without specular intensities
do no specular work, directional lights no attenuation, point lights no cone, and the
per-light ambient terms that need no per-point work are summed once per batch element.
The ``kd``/``ks`` products are taken once after the loop over lights, not per light.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ._checks import check_choice, check_vectors
from ._numerics import compute_dtype, dot, one_minus_cosine, power_of_cosine, unit, unit_and_length
from .lights import Lights, per_point
from .materials import PhongMaterial

CONVENTIONS = ("lecture", "opengl")


def specular_one_minus_cosine(
    normal: Tensor, n_dot_l: Tensor, to_light: Tensor, to_eye: Tensor, *, half_vector: bool
) -> Tensor:
    """``1 - r.v`` (lecture) or ``1 - n.h`` (OpenGL), via :func:`one_minus_cosine`.

    ``r = 2 (n.l) n - l`` is the mirror direction of ``l``; ``h = normalize(l + v)`` the half
    vector, and where ``l = -v`` (no half vector) the cosine counts as 0.

    Args:
        normal, to_light, to_eye: unit vectors, :math:`(B, 3, *S)` (or broadcastable).
        n_dot_l: :math:`(B, 1, *S)`.

    Returns:
        :math:`(B, 1, *S)`.
    """
    if not half_vector:
        return one_minus_cosine(2.0 * n_dot_l * normal - to_light, to_eye)
    half, length, _ = unit_and_length(to_light + to_eye)
    return torch.where(length > 0, one_minus_cosine(normal, half), torch.ones_like(length))


def _add(total: Tensor | None, term: Tensor) -> Tensor:
    """``total + term``, where None stands for a sum with no terms yet."""
    return term if total is None else total + term


def phong_illumination(
    position: Tensor,
    normal: Tensor,
    eye: Tensor,
    material: PhongMaterial,
    lights: Lights,
    *,
    convention: str = "lecture",
    two_sided: bool = False,
) -> Tensor:
    """Linear RGB radiance of points under ``lights`` (CONTRACT section 1), unclamped.

    Args:
        position: world-space points, :math:`(B, 3, *S)`.
        normal: surface normals (normalised here; zero-length ones reflect only ambient
            light), :math:`(B, 3, *S)`.
        eye: camera positions, :math:`(B, 3)`.
        material: :class:`PhongMaterial`, constants :math:`(B, C)` or maps :math:`(B, C, *S)`.
        lights: :class:`Lights`; every field :math:`(B, L, ...)`, ``B`` = 1 broadcasts.
        convention: ``"lecture"`` (``r.v``, unattenuated per-light ambient) or ``"opengl"``
            (``n.h``, per-light ambient times ``att * spot``). Default attenuation
            coefficients are a property of the lights (see :mod:`torchphong.lights_file`).
        two_sided: flip normals that face away from the eye.

    Returns:
        :math:`(B, 3, *S)`, in ``position.dtype``; float16/bfloat16 inputs are evaluated in float32.

    Example:
        >>> from torchphong.lights import DirectionalLights
        >>> lights = Lights(directional=DirectionalLights(torch.tensor([[[0.0, 0.0, -1.0]]]),
        ...                                                diffuse=torch.ones(1, 1, 3)))
        >>> rgb = phong_illumination(torch.zeros(2, 3, 4, 4), torch.tensor([0.0, 0, 1]).view(1, 3, 1, 1).expand(2, 3, 4, 4),
        ...                          torch.tensor([[0.0, 0, 3]]), PhongMaterial(kd=torch.ones(1, 3)), lights)
        >>> rgb.shape, rgb[0, :, 0, 0].tolist()
        (torch.Size([2, 3, 4, 4]), [1.0, 1.0, 1.0])
    """
    check_choice("convention", convention, CONVENTIONS)
    check_vectors("position", position)
    check_vectors("normal", normal)
    check_vectors("eye", eye)
    opengl = convention == "opengl"
    out_dtype = position.dtype
    position = position.to(compute_dtype(out_dtype))
    ka, kd, ks = (material.field(name, position) for name in ("ka", "kd", "ks"))
    shininess = material.field("shininess", position) if ks is not None else None

    to_eye = unit(per_point(eye, position) - position)
    n = unit(normal.to(position.dtype))
    if two_sided:
        # Normals facing away from the viewer are flipped, so back faces are lit like fronts.
        n = torch.where(dot(n, to_eye) < 0, -n, n)

    diffuse = specular = local_ambient = None
    for group in lights.emitters():
        for k in range(group.count):
            to_light, falloff = group.incident(position, k)
            n_dot_l = dot(n, to_light)
            light_diffuse = group.intensity("diffuse", k, position) if kd is not None else None
            light_specular = group.intensity("specular", k, position) if ks is not None else None
            if light_diffuse is not None:
                # Below the horizon (n.l <= 0) a light gives no diffuse light.
                weight = n_dot_l.clamp_min(0.0)
                weight = weight if falloff is None else weight * falloff
                diffuse = _add(diffuse, light_diffuse * weight)
            if light_specular is not None:
                one_minus_cos = specular_one_minus_cosine(n, n_dot_l, to_light, to_eye, half_vector=opengl)
                # No highlight from a light below the horizon; none behind the mirror direction
                # (power_of_cosine gives 0 where the cosine is <= 0).
                highlight = torch.where(
                    n_dot_l > 0, power_of_cosine(one_minus_cos, shininess), torch.zeros_like(n_dot_l)
                )
                highlight = highlight if falloff is None else highlight * falloff
                specular = _add(specular, light_specular * highlight)
            if opengl and ka is not None and falloff is not None and group.ambient is not None:
                # OpenGL attenuates each positional light's ambient term too.
                local_ambient = _add(local_ambient, group.intensity("ambient", k, position) * falloff)

    terms = []
    if ka is not None:
        ambient = lights.global_ambient(attenuated_ambient=opengl)
        if ambient is not None:
            terms.append(ka * per_point(ambient, position))
        if local_ambient is not None:
            terms.append(ka * local_ambient)
    if diffuse is not None:
        terms.append(kd * diffuse)
    if specular is not None:
        terms.append(ks * specular)
    rgb = torch.zeros((), dtype=position.dtype, device=position.device)
    for term in terms:
        rgb = rgb + term
    shape = torch.broadcast_shapes(position.shape, rgb.shape)
    return rgb.expand(shape).to(out_dtype)
