"""Numerics at the extremes, in float16, bfloat16, float32 and float64.

The grid: shininess 0 to 1e6, light distance 1e-6 to 1e6, grazing and back-facing light,
normals of length 0 and 1e-3 to 1e3, both conventions, every positional kind, and a
background pixel holding NaN garbage beside every surface pixel. For each case:

- outputs are finite wherever the dtype can hold the answer;
- the result matches the float64 reference evaluated on the *same* inputs (rounded to
  the dtype first) within the tolerance stated in docs/numerics.md, which for
  shininess below 1 includes the conditioning of ``x^alpha`` at ``x = 0``;
- gradients w.r.t. light position and colour, material and normals are finite, and those
  of the background pixel are exactly zero.
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import torchphong as tp
from torchphong._numerics import power_of_cosine

from .extreme_cases import BOUNDS, CONVENTIONS, DTYPES, KINDS, Case, measure

shininess_values = st.one_of(st.just(0.0), st.just(1.0), st.floats(1e-3, 1e6).map(float),
                             st.sampled_from([8.0, 64.0, 512.0, 1e4, 1e6]))
log_distance = st.floats(-6.0, 6.0)


@st.composite
def extreme_cases(draw):
    dtype = draw(st.sampled_from(DTYPES))
    kind = draw(st.sampled_from(KINDS))
    convention = draw(st.sampled_from(CONVENTIONS))
    distance = 10.0 ** draw(log_distance) if kind != "directional" else 1.0
    incidence = draw(st.one_of(st.floats(0, 89.0), st.floats(89.0, 90.0), st.floats(90.0, 180.0)))
    normal_scale = draw(st.one_of(st.just(0.0), st.floats(-3.0, 3.0).map(lambda e: 10.0**e)))
    eye_angle = draw(st.floats(-89.0, 89.0))
    shininess = draw(shininess_values)
    return dtype, kind, convention, distance, incidence, normal_scale, eye_angle, shininess


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(extreme_cases())
def test_extremes(case):
    measured = measure(Case(*case))
    assume(measured is not None)
    if measured.holds_the_answer:
        assert measured.outputs_finite, (measured, case)
        assert measured.bound_used <= 1.0, (measured, case)
        assert measured.fast_bound_used <= 1.0, (measured, case)  # the fast form: the same values
    assert measured.gradients_finite, (measured, case)
    assert measured.background_gradients_zero, (measured, case)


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
