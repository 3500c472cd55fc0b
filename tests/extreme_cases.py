"""One extreme case of the lighting maths, measured: what ``test_extremes`` asserts and
``examples/extreme_grid.py`` tabulates.

A case is one surface point at the origin with normal ``+z`` scaled by ``normal_scale``
(0: a zero-length normal), one light of ``kind`` at ``distance`` whose direction makes
``incidence`` degrees with the normal (beyond 90: behind the surface), an eye at
``eye_angle`` degrees, a ``shininess``, a convention and a dtype, plus a background pixel
holding NaN beside it. It is shaded by torchphong with gradients (the safe form), without
(the fast form), and by the float64 reference of docs/lighting.md on the same inputs
rounded to the dtype.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

import torchphong as tp

from . import reference

DTYPES = [torch.float16, torch.bfloat16, torch.float32, torch.float64]
#: (relative, absolute-per-unit-of-light) bounds of the docs' "Numerics and tolerances" table: half types
#: are evaluated in float32 and rounded once (float16: 2^-11, bfloat16: 2^-8, relative).
BOUNDS = {torch.float16: (1e-3, 1e-4), torch.bfloat16: (8e-3, 1e-3), torch.float32: (2e-4, 1e-5),
          torch.float64: (1e-9, 1e-12)}
KINDS = ("point", "spot", "directional")
CONVENTIONS = ("lecture", "opengl")


@dataclass(frozen=True)
class Case:
    dtype: torch.dtype
    kind: str
    convention: str
    distance: float
    incidence: float
    normal_scale: float
    eye_angle: float
    shininess: float


@dataclass(frozen=True)
class Measured:
    """A case's result. ``bound_used``: the worst channel's error against the reference as
    a fraction of the stated bound for it (at most 1 holds it); ``fast_bound_used`` the
    same for the fast form against the safe one. ``absolute_error`` is per unit of the
    light's contribution ``S``, ``relative_error`` over channels above 1e-3 ``S``. Gradients
    count as finite where the dtype can hold the float64 gradient."""

    expected: np.ndarray
    got: np.ndarray
    bound_used: float
    fast_bound_used: float
    absolute_error: float
    relative_error: float
    outputs_finite: bool
    gradients_finite: bool
    background_gradients_zero: bool
    holds_the_answer: bool


def round_to(x, dtype: torch.dtype) -> np.ndarray:
    """``x`` as the dtype holds it, back in float64."""
    return torch.tensor(np.asarray(x, np.float64)).to(dtype).double().numpy()


def _compute(dtype: torch.dtype) -> torch.dtype:
    return torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype


def _geometry(case: Case) -> tuple[dict, np.ndarray, np.ndarray]:
    """The light (a scene-file dict), the normal and the eye; plain floats."""
    t = math.radians(case.incidence)
    to_light = np.array([math.sin(t), 0.0, math.cos(t)])
    light = {"type": case.kind, "ambient": 0.25, "diffuse": [1.0, 0.5, 0.25], "specular": [0.5, 1.0, 2.0]}
    if case.kind == "directional":
        light["direction"] = (-to_light).tolist()
    else:
        light["position"] = (case.distance * to_light).tolist()
        light["attenuation"] = [0.0, 0.0, 1.0] if case.distance > 1e-3 else [1.0, 0.5, 0.25]
    if case.kind == "spot":
        light.update(direction=(-to_light + [0.01, 0.0, 0.0]).tolist(), cutoff=45.0, exponent=4.0)
    e = math.radians(case.eye_angle)
    eye = np.array([-3.0 * math.sin(e), 0.3, 3.0 * math.cos(e)])
    return light, np.array([0.0, 0.0, case.normal_scale]), eye


def shade(light, convention, point, normal, eye, material, dtype, *, keep_grads=True):
    """torchphong on the surface point plus a NaN background pixel; output and gradients
    (without ``keep_grads``: the output of the fast, no-gradient form alone)."""
    lights = tp.parse_lights([light], convention=convention, dtype=_compute(dtype))
    group = lights.emitters()[0]
    group.learn(*[name for name in ("position", "diffuse", "specular") if getattr(group, name, None) is not None])
    leaves = {name: torch.tensor(np.stack([value, np.full(len(value), np.nan)], axis=-1))
              .to(dtype).view(1, len(value), 1, 2).requires_grad_(keep_grads)
              for name, value in dict(material, position=point, normal=normal).items()}
    gbuffer = tp.GBuffer(mask=torch.tensor([1.0, 0.0], dtype=dtype).view(1, 1, 1, 2),
                         eye=torch.tensor(eye, dtype=dtype)[None], **leaves)
    if not keep_grads:
        with torch.no_grad():
            out = tp.PhongShading(lights, convention=convention)(gbuffer)
        assert (out[0, :, 0, 1] == 0).all()
        return out[0, :, 0, 0].double().numpy()
    out = tp.PhongShading(lights, convention=convention)(gbuffer)
    assert (out[0, :, 0, 1] == 0).all()  # the background
    out[0, :, 0, 0].float().sum().backward()
    grads = {name: leaf.grad for name, leaf in leaves.items()}
    grads.update({name: p.grad for name, p in group.named_parameters()})
    return out[0, :, 0, 0].double().detach().numpy(), grads


def measure(case: Case) -> Measured | None:
    """Shade ``case`` three ways and compare; None where the float64 answer is not finite."""
    dtype, compute = case.dtype, _compute(case.dtype)
    light, normal, eye = _geometry(case)
    # The light lives in the compute dtype (as relight keeps it), the G-buffer in ``dtype``;
    # every value is rounded first, so the reference sees exactly what torchphong sees.
    for key in ("position", "direction"):
        if key in light:
            light[key] = round_to(light[key], compute).tolist()
    material = {"ka": [0.2, 0.3, 0.4], "kd": [0.5, 0.6, 0.7], "ks": [0.9, 0.8, 0.7],
                "shininess": [min(case.shininess, torch.finfo(dtype).max)]}
    material = {k: round_to(v, dtype) for k, v in material.items()}
    point, normal, eye = round_to(np.zeros(3), dtype), round_to(normal, dtype), round_to(eye, dtype)

    got, grads = shade(light, case.convention, point, normal, eye, material, dtype)
    _, grads64 = shade(light, case.convention, point, normal, eye, material, torch.float64)
    fast = shade(light, case.convention, point, normal, eye, material, dtype, keep_grads=False)
    expected = reference.shade(point[None], normal[None], eye, material["ka"][None], material["kd"][None],
                               material["ks"][None], material["shininess"], [light], convention=case.convention)[0]
    if not np.isfinite(expected).all():
        return None
    limit = torch.finfo(dtype).max / 4
    # The scale of this light's contribution: the error bound is relative to it, so
    # rounding of n.l at grazing angles counts against the light, not the tiny result.
    with np.errstate(over="ignore"):
        att = 1.0 if case.kind == "directional" else 1.0 / np.polyval(light["attenuation"][::-1], case.distance)
    scale = 2.0 * (1.0 + att)
    rtol, atol = BOUNDS[dtype]
    # x^alpha with alpha < 1 has unbounded slope at x = 0: the ~eps absolute rounding of
    # any cosine near 0 becomes (4 eps)^alpha of the highlight there (docs/numerics.md).
    alpha = material["shininess"][0]
    conditioning = 2.0 * att * (4 * torch.finfo(compute).eps) ** min(alpha, 1.0) if 0 < alpha < 1 else 0.0
    with np.errstate(invalid="ignore", over="ignore"):
        error = np.abs(got - expected)
        bound = rtol * np.abs(expected) + atol * scale + conditioning
        fast_bound = rtol * np.abs(got) + atol * scale + conditioning
        significant = np.abs(expected) > 1e-3 * scale
        relative = float((error / np.abs(expected))[significant].max()) if significant.any() else 0.0
        # The worst channel, as a fraction of its own bound (<= 1 holds it).
        used = float(np.max(error / bound))
        fast_used = float(np.max(np.abs(fast - got) / fast_bound))
    finite_grads, zero_background = True, True
    for name, grad in grads.items():
        # Finite wherever the dtype can hold the true (float64) gradient.
        representable = grads64[name].abs() < limit
        finite_grads &= bool(torch.isfinite(grad[representable]).all())
        if grad.ndim == 4:
            zero_background &= bool((grad[..., 1] == 0).all())
    finite_grads &= all(bool(torch.isfinite(g).all()) for g in grads64.values())
    return Measured(expected=expected, got=got, bound_used=used, fast_bound_used=fast_used,
                    absolute_error=float(error.max() / scale), relative_error=relative, outputs_finite=bool(np.isfinite(got).all()),
                    gradients_finite=finite_grads, background_gradients_zero=zero_background,
                    holds_the_answer=bool(np.abs(expected).max() < limit))
