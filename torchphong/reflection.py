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
from ._numerics import compute_dtype, cosine_power, dot, unit
from .lights import Lights, per_point
from .materials import PhongMaterial

CONVENTIONS = ("lecture", "opengl")


def specular_cosine(
    n_dot_l: Tensor, n_dot_v: Tensor, to_light: Tensor, to_eye: Tensor, *, half_vector: bool
) -> Tensor:
    """The cosine raised to the shininess: ``r.v`` (lecture) or ``n.h`` (OpenGL).

    ``r = 2 (n.l) n - l`` is never formed: ``r.v = 2 (n.l)(n.v) - l.v``. With the half
    vector ``h = normalize(l + v)``: ``n.h = (n.l + n.v) / |l + v|``, and 0 where ``l = -v``.

    Args:
        n_dot_l, n_dot_v: :math:`(B, 1, *S)`.
        to_light, to_eye: unit vectors, :math:`(B, 3, *S)` (or broadcastable).
    """
    l_dot_v = dot(to_light, to_eye)
    if not half_vector:
        return 2.0 * n_dot_l * n_dot_v - l_dot_v
    half_length_sq = dot(to_light, to_light) + dot(to_eye, to_eye) + 2.0 * l_dot_v
    nonzero = half_length_sq > torch.finfo(half_length_sq.dtype).tiny
    safe = torch.where(nonzero, half_length_sq, torch.ones_like(half_length_sq))
    return torch.where(nonzero, (n_dot_l + n_dot_v) * torch.rsqrt(safe), torch.zeros_like(safe))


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
    n_dot_v = dot(n, to_eye)
    if two_sided:
        # Normals facing away from the viewer are flipped, so back faces are lit like fronts.
        facing_away = n_dot_v < 0
        n = torch.where(facing_away, -n, n)
        n_dot_v = n_dot_v.abs()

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
                cosine = specular_cosine(n_dot_l, n_dot_v, to_light, to_eye, half_vector=opengl)
                # No highlight from a light below the horizon; none behind the mirror direction
                # (cosine_power clamps the cosine at 0).
                highlight = torch.where(
                    n_dot_l > 0, cosine_power(cosine, shininess), torch.zeros_like(cosine)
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
