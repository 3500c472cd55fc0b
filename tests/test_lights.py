"""Light groups: attenuation, the spot cone, storage (buffers, parameters, dtype, device)."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import torchphong as tp
from torchphong._checks import InputError
from torchphong._numerics import unit
from torchphong.vectors import Vectors


@pytest.mark.parametrize(
    "coefficients, distance, expected",
    [((1, 0, 0), 0.0, 1.0), ((1, 0, 0), 7.0, 1.0), ((0, 0, 1), 1.0, 1.0), ((0, 0, 1), 2.0, 0.25),
     ((1, 1, 1), 1.0, 1 / 3), ((0, 2, 0), 4.0, 1 / 8)],
)
def test_attenuation_analytic(coefficients, distance, expected):
    d = torch.tensor([[[distance]]], dtype=torch.float64)
    out = tp.attenuation(d, d * d, torch.tensor([coefficients], dtype=torch.float64))
    assert out.item() == pytest.approx(expected, rel=1e-15)


def test_attenuation_at_zero_distance_is_finite():
    d = torch.zeros(1, 1, 1)
    assert torch.isfinite(tp.attenuation(d, d, torch.tensor([[0.0, 0.0, 1.0]]))).all()


def _spot(angle_degrees: float, exponent: float, cutoff: float) -> float:
    """The cone factor at ``angle_degrees`` off the axis -z."""
    t = math.radians(angle_degrees)
    from_light = Vectors.of(torch.tensor([math.sin(t), 0.0, -math.cos(t)], dtype=torch.float64).view(1, 3, 1))
    axis = Vectors.of(torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64).view(1, 3, 1))
    cos_cutoff = torch.tensor(math.cos(math.radians(cutoff)), dtype=torch.float64)
    return tp.spot_falloff(-from_light, axis, torch.tensor(exponent, dtype=torch.float64), cos_cutoff).item()


def test_spot_falloff_analytic():
    assert _spot(0, 8, 30) == 1.0  # on the axis
    assert _spot(20, 2, 30) == pytest.approx(math.cos(math.radians(20)) ** 2, rel=1e-12)
    assert _spot(29.999, 3, 30) == pytest.approx(math.cos(math.radians(29.999)) ** 3, rel=1e-12)  # at the cutoff
    assert _spot(30.001, 3, 30) == 0.0  # just outside
    assert _spot(60, 0, 61) == 1.0  # exponent 0: a hard-edged cone
    assert _spot(0.5, 1e6, 30) == pytest.approx(math.cos(math.radians(0.5)) ** 1e6, rel=1e-6)  # very large e
    assert _spot(89.9, 0, 90) == 1.0 and _spot(90.1, 0, 90) == 0.0


def test_spot_is_point_light_times_cone():
    points = Vectors.of(torch.randn(1, 3, 50, dtype=torch.float64))
    common = dict(diffuse=torch.ones(1, 1, 3, dtype=torch.float64),
                  attenuation=torch.tensor([[[0.5, 0.1, 0.2]]], dtype=torch.float64))
    position = torch.tensor([[[0.0, 0.0, 3.0]]], dtype=torch.float64)
    spot = tp.SpotLights(position, torch.tensor([[[0.0, 0, -1]]], dtype=torch.float64),
                         torch.tensor([[40.0]], dtype=torch.float64), exponent=torch.tensor([[3.0]], dtype=torch.float64),
                         **common)
    point = tp.PointLights(position, **common)
    l_spot, f_spot = spot.incident(points, 0)
    l_point, f_point = point.incident(points, 0)
    torch.testing.assert_close(l_spot.tensor(), l_point.tensor())
    axis = Vectors.of(torch.tensor([0.0, 0, -1], dtype=torch.float64).view(1, 3, 1))
    cone = tp.spot_falloff(l_point, axis, torch.tensor(3.0, dtype=torch.float64),
                           torch.tensor(math.cos(math.radians(40)), dtype=torch.float64))
    torch.testing.assert_close(f_spot, f_point * cone)


def test_directional_incident_is_reversed_unit_direction():
    light = tp.DirectionalLights(torch.tensor([[[0.0, -2.0, 0.0]]]), diffuse=torch.ones(1, 1, 3))
    to_light, factor = light.incident(Vectors.of(torch.zeros(1, 3, 4, 4)), 0)
    assert factor is None and to_light.tensor().flatten().tolist() == [0.0, 1.0, 0.0]


def test_point_incident_shape_and_unit():
    light = tp.PointLights(torch.randn(2, 3, 3), diffuse=torch.ones(2, 3, 3))
    to_light, factor = light.incident(Vectors.of(torch.randn(2, 3, 5, 6)), 1)
    assert to_light.shape == (2, 3, 5, 6) and factor.shape == (2, 1, 5, 6)
    torch.testing.assert_close(to_light.tensor().norm(dim=1), torch.ones(2, 5, 6))


def test_learn_state_dict_and_dtype():
    light = tp.PointLights(torch.zeros(1, 2, 3), diffuse=torch.ones(1, 2, 3)).learn("position", "diffuse")
    assert sorted(name for name, _ in light.named_parameters()) == ["diffuse", "position"]
    assert sorted(light.state_dict()) == ["attenuation", "diffuse", "position"]
    light.double()
    assert light.position.dtype == torch.float64 and isinstance(light.position, torch.nn.Parameter)
    clone = tp.PointLights(torch.ones(1, 2, 3), diffuse=torch.zeros(1, 2, 3))
    clone.load_state_dict({k: v.float() for k, v in light.state_dict().items()})
    assert (clone.position == 0).all()
    with pytest.raises(InputError, match="specular"):
        light.learn("specular")  # absent: nothing to learn


def test_raises():
    with pytest.raises(InputError, match=r"PointLights.position.*\(1, 3\)"):
        tp.PointLights(torch.zeros(1, 3))
    with pytest.raises(InputError, match="number of lights"):
        tp.PointLights(torch.zeros(1, 2, 3), diffuse=torch.ones(1, 3, 3))
    with pytest.raises(InputError, match="batch size"):
        tp.Lights(point=tp.PointLights(torch.zeros(2, 1, 3)), directional=tp.DirectionalLights(torch.ones(3, 1, 3)))


def test_global_ambient_sums_what_needs_no_per_point_work():
    lights = tp.Lights(
        ambient=tp.AmbientLights(torch.full((1, 2, 3), 0.1)),
        directional=tp.DirectionalLights(torch.ones(1, 1, 3), ambient=torch.full((1, 1, 3), 0.2)),
        point=tp.PointLights(torch.ones(1, 1, 3), ambient=torch.full((1, 1, 3), 0.4)),
    )
    torch.testing.assert_close(lights.global_ambient(attenuated_ambient=False), torch.full((1, 3), 0.8))
    torch.testing.assert_close(lights.global_ambient(attenuated_ambient=True), torch.full((1, 3), 0.4))
    assert tp.Lights().global_ambient(attenuated_ambient=False) is None


def test_unit_of_zero_vector_has_zero_gradient():
    v = torch.zeros(1, 3, 1, requires_grad=True)
    unit(Vectors.of(v)).tensor().sum().backward()
    assert (v.grad == 0).all()


def test_near_light_keeps_its_distance_in_float32():
    """A float64 light 1e-6 from a float32 point at distance ~1 keeps d to ~1e-7 relative."""
    point = torch.tensor([0.7, -0.3, 0.9])
    offset = torch.tensor([3e-7, -5e-7, 8e-7], dtype=torch.float64)
    light = tp.PointLights((point.double() + offset).view(1, 1, 3))
    _, att = light.incident(Vectors.of(point.view(1, 3, 1)), 0)
    exact = 1.0 / (offset @ offset).item()
    assert att.dtype == torch.float32
    assert abs(att.item() / exact - 1) < 1e-6


@settings(max_examples=60, deadline=None)
@given(st.tuples(*[st.sampled_from([0.0, 1.0, 0.02, 0.5, 3.0])] * 3), st.sampled_from([torch.float32, torch.float64]))
def test_fixed_lights_attenuate_bitwise_alike(coefficients, dtype):
    """Lights.fixed() leaves out zero terms and products by 1, and changes no value."""
    generator = torch.Generator().manual_seed(1)
    points = Vectors.of(torch.randn(2, 3, 5, 4, generator=generator, dtype=dtype))
    for component, value in zip((points.x, points.y, points.z), (2.0, 0.0, 0.0)):
        component[0, 0, 0, 0] = value  # a point on light 0: d = 0
    rows = torch.tensor([[coefficients, coefficients]], dtype=torch.float64)
    positions = torch.tensor([[[2.0, 0.0, 0.0], [0.0, 1.0, 3.0]]], dtype=torch.float64)
    lights = tp.Lights(point=tp.PointLights(positions, diffuse=torch.ones(1, 2, 3), attenuation=rows))
    fixed = lights.fixed()
    assert fixed.point.known_attenuation == (coefficients, coefficients)
    for k in range(2):
        for safe in (True, False):
            general = lights.point.incident(points, k, safe_gradients=safe)[1]
            known = fixed.point.incident(points, k, safe_gradients=safe)[1]
            assert torch.equal(*torch.broadcast_tensors(general, known))


def test_fixed_keeps_learned_or_batch_varying_attenuation():
    learned = tp.PointLights(torch.zeros(1, 1, 3), diffuse=torch.ones(1, 1, 3)).learn("attenuation")
    varying = tp.PointLights(torch.zeros(2, 1, 3), attenuation=torch.tensor([[[1.0, 0, 0]], [[0.0, 0, 1]]]))
    assert learned.fixed() is learned and varying.fixed() is varying


@pytest.mark.parametrize("convention", ["lecture", "opengl"])
def test_shading_with_fixed_lights_is_bitwise_the_same(convention):
    """Constant attenuation (OpenGL's default), attenuated ambient and spots included."""
    from torchphong.export.export_shading import synthetic_gbuffer

    gbuffer = synthetic_gbuffer(2, 6, 5, dtype=torch.float64)
    lights = tp.parse_lights([
        {"type": "point", "position": [1, 2, 3], "ambient": 0.3, "diffuse": [1, 0.5, 0.2], "specular": 1},
        {"type": "point", "position": [-1, 2, 3], "ambient": 0.2, "diffuse": 1, "attenuation": [1, 0, 0]},
        {"type": "spot", "position": [0, 0, 3], "direction": [0, 0, -1], "cutoff": 40, "ambient": 0.1, "diffuse": 1},
    ], convention=convention, dtype=torch.float64)
    shading = tp.PhongShading(lights, convention=convention)
    assert torch.equal(shading.with_lights(lights.fixed())(gbuffer), shading(gbuffer))
