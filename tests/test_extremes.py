"""Numerics at the extremes, in float16, bfloat16, float32 and float64.

The grid: shininess 0 to 1e6, light distance 1e-6 to 1e6, grazing and back-facing light,
normals of length 0 and 1e-3 to 1e3, both conventions, every positional kind, and a
background pixel holding NaN garbage beside every surface pixel. For each case:

- outputs are finite wherever the dtype can hold the answer;
- the result matches the float64 reference evaluated on the *same* inputs (rounded to
  the dtype first) within the tolerance stated in README ("Numerics"), which for
  shininess below 1 includes the conditioning of ``x^alpha`` at ``x = 0``;
- gradients w.r.t. light position and colour, material and normals are finite, and those
  of the background pixel are exactly zero.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import torchphong as tp
from torchphong._numerics import power_of_cosine

from . import reference

DTYPES = [torch.float16, torch.bfloat16, torch.float32, torch.float64]
#: (relative, absolute-per-unit-of-light) bounds of README's "Numerics" table: half types
#: are evaluated in float32 and rounded once (float16: 2^-11, bfloat16: 2^-8, relative).
BOUNDS = {torch.float16: (1e-3, 1e-4), torch.bfloat16: (8e-3, 1e-3), torch.float32: (2e-4, 1e-5),
          torch.float64: (1e-9, 1e-12)}

shininess_values = st.one_of(st.just(0.0), st.just(1.0), st.floats(1e-3, 1e6).map(float),
                             st.sampled_from([8.0, 64.0, 512.0, 1e4, 1e6]))
log_distance = st.floats(-6.0, 6.0)


def _round(x: np.ndarray, dtype: torch.dtype) -> np.ndarray:
    """``x`` as the dtype holds it, back in float64."""
    return torch.tensor(np.asarray(x, np.float64)).to(dtype).double().numpy()


@st.composite
def extreme_cases(draw):
    dtype = draw(st.sampled_from(DTYPES))
    kind = draw(st.sampled_from(["point", "spot", "directional"]))
    convention = draw(st.sampled_from(["lecture", "opengl"]))
    distance = 10.0 ** draw(log_distance) if kind != "directional" else 1.0
    incidence = draw(st.one_of(st.floats(0, 89.0), st.floats(89.0, 90.0), st.floats(90.0, 180.0)))
    normal_scale = draw(st.one_of(st.just(0.0), st.floats(-3.0, 3.0).map(lambda e: 10.0**e)))
    eye_angle = draw(st.floats(-89.0, 89.0))
    shininess = draw(shininess_values)
    return dtype, kind, convention, distance, incidence, normal_scale, eye_angle, shininess


def _scene(kind, distance, incidence, normal_scale, eye_angle):
    """One surface point at the origin with normal +z, its light and eye; plain floats."""
    t = math.radians(incidence)
    to_light = np.array([math.sin(t), 0.0, math.cos(t)])
    light = {"type": kind, "ambient": 0.25, "diffuse": [1.0, 0.5, 0.25], "specular": [0.5, 1.0, 2.0]}
    if kind == "directional":
        light["direction"] = (-to_light).tolist()
    else:
        light["position"] = (distance * to_light).tolist()
        light["attenuation"] = [0.0, 0.0, 1.0] if distance > 1e-3 else [1.0, 0.5, 0.25]
    if kind == "spot":
        light.update(direction=(-to_light + [0.01, 0.0, 0.0]).tolist(), cutoff=45.0, exponent=4.0)
    e = math.radians(eye_angle)
    eye = np.array([-3.0 * math.sin(e), 0.3, 3.0 * math.cos(e)])
    return light, np.array([0.0, 0.0, normal_scale]), eye


def _shade_with_grads(light, convention, point, normal, eye, material, dtype, *, keep_grads=True):
    """torchphong on the surface point plus a NaN background pixel; output and gradients
    (without ``keep_grads``: the output of the fast, no-gradient form alone)."""
    compute = torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype
    lights = tp.parse_lights([light], convention=convention, dtype=compute)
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


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(extreme_cases())
def test_extremes(case):
    dtype, kind, convention, distance, incidence, normal_scale, eye_angle, shininess = case
    light, normal, eye = _scene(kind, distance, incidence, normal_scale, eye_angle)
    compute = torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype
    # The light lives in the compute dtype (as relight keeps it), the G-buffer in ``dtype``;
    # every value is rounded first, so the reference sees exactly what torchphong sees.
    for key in ("position", "direction"):
        if key in light:
            light[key] = _round(light[key], compute).tolist()
    material = {"ka": [0.2, 0.3, 0.4], "kd": [0.5, 0.6, 0.7], "ks": [0.9, 0.8, 0.7],
                "shininess": [min(shininess, torch.finfo(dtype).max)]}
    material = {k: _round(v, dtype) for k, v in material.items()}
    point, normal, eye = _round(np.zeros(3), dtype), _round(normal, dtype), _round(eye, dtype)

    got, grads = _shade_with_grads(light, convention, point, normal, eye, material, dtype)
    _, grads64 = _shade_with_grads(light, convention, point, normal, eye, material, torch.float64)
    expected = reference.shade(point[None], normal[None], eye, material["ka"][None], material["kd"][None],
                               material["ks"][None], material["shininess"], [light], convention=convention)[0]
    assume(np.isfinite(expected).all())
    limit = torch.finfo(dtype).max / 4
    if np.abs(expected).max() < limit:
        assert np.isfinite(got).all(), (got, expected)
        # The scale of this light's contribution: the error bound is relative to it, so
        # rounding of n.l at grazing angles counts against the light, not the tiny result.
        with np.errstate(over="ignore"):
            att = 1.0 if kind == "directional" else 1.0 / np.polyval(light["attenuation"][::-1], distance)
        scale = 2.0 * (1.0 + att)
        rtol, atol = BOUNDS[dtype]
        # x^alpha with alpha < 1 has unbounded slope at x = 0: the ~eps absolute rounding of
        # any cosine near 0 becomes (4 eps)^alpha of the highlight there (README, "Numerics").
        eps = torch.finfo(compute).eps
        alpha = material["shininess"][0]
        conditioning = 2.0 * att * (4 * eps) ** min(alpha, 1.0) if 0 < alpha < 1 else 0.0
        excess = np.abs(got - expected) - (rtol * np.abs(expected) + atol * scale + conditioning)
        assert (excess <= 0).all(), (got, expected, case)
        # The fast form (no gradients kept) gives the same values.
        fast = _shade_with_grads(light, convention, point, normal, eye, material, dtype, keep_grads=False)
        excess = np.abs(fast - got) - (rtol * np.abs(got) + atol * scale + conditioning)
        assert (excess <= 0).all(), (fast, got, case)
    for name, grad in grads.items():
        # Finite wherever the dtype can hold the true (float64) gradient.
        representable = grads64[name].abs() < limit
        assert torch.isfinite(grad[representable]).all(), (name, grad, grads64[name], case)
        if grad.ndim == 4:
            assert (grad[..., 1] == 0).all(), name  # background: exactly zero
    for name, grad in grads64.items():
        assert torch.isfinite(grad).all(), (name, grad, case)


@pytest.mark.parametrize("dtype", DTYPES, ids=str)
@settings(max_examples=200, deadline=None)
@given(u=st.floats(0.0, 2.0), exponent=shininess_values)
def test_power_of_cosine(dtype, u, exponent):
    """Finite, in [0, 1], equal to (1 - u)^e for cos = 1 - u > 0; 0^0 = 1; finite gradients."""
    u_t = torch.tensor(u, dtype=dtype, requires_grad=True)
    e_t = torch.tensor(exponent, dtype=dtype, requires_grad=True)
    assume(math.isfinite(e_t.item()))  # float16 cannot hold 1e6: it saturates earlier (GBuffer.to)
    value = power_of_cosine(u_t, e_t)
    cos = 1.0 - u_t.double().item()
    want = (max(cos, 0.0) ** e_t.double().item()) if cos > 0 or e_t.item() == 0 else 0.0
    assert 0.0 <= value.item() <= 1.0
    assert value.double().item() == pytest.approx(want, rel=BOUNDS[dtype][0] * 10, abs=BOUNDS[dtype][1])
    value.backward()
    assert torch.isfinite(u_t.grad) and torch.isfinite(e_t.grad)


def test_light_on_the_surface_gives_no_direction_and_no_nan():
    """A point light exactly at the shaded point: l is undefined, so only ambient is left."""
    lights = tp.load_lights([{"type": "point", "position": [0, 0, 0], "color": 1, "ambient": 0.5}])
    lights.point.learn("position")
    gbuffer = tp.GBuffer(position=torch.zeros(1, 3, 1, 1, requires_grad=True),
                         normal=torch.tensor([0.0, 0, 1]).view(1, 3, 1, 1), ka=torch.ones(1, 3, 1, 1),
                         kd=torch.ones(1, 3, 1, 1), ks=torch.ones(1, 3, 1, 1), shininess=torch.ones(1, 1, 1, 1),
                         mask=torch.ones(1, 1, 1, 1), eye=torch.tensor([[0.0, 0, 3]]))
    out = tp.PhongShading(lights)(gbuffer)
    torch.testing.assert_close(out.flatten(), torch.full((3,), 0.5))
    out.sum().backward()
    assert torch.isfinite(gbuffer.position.grad).all() and torch.isfinite(lights.point.position.grad).all()
