"""The reflection model against closed forms and the float64 reference (docs/lighting.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchphong as tp
from torchphong._checks import InputError

from . import reference
from .conftest import TOLERANCE, assert_close_report, random_lights_json


def shade_points(position, normal, eye, lights_json, *, ka=0.0, kd=1.0, ks=0.0, shininess=1.0, ke=None,
                 convention="lecture", two_sided=False, dtype=torch.float64):
    """torchphong on N points given as ``(N, 3)`` arrays; returns ``(N, 3)`` float64."""
    to = lambda x: torch.tensor(np.asarray(x, np.float64)).to(dtype)  # noqa: E731
    position, normal = to(position), to(normal)
    n = position.shape[0]
    rgb = lambda x: to(np.broadcast_to(np.asarray(x, np.float64), (n, 3))).T[None]  # noqa: E731
    material = tp.PhongMaterial(ka=rgb(ka), kd=rgb(kd), ks=rgb(ks),
                                shininess=to(np.broadcast_to(shininess, (n,)))[None, None],
                                ke=None if ke is None else rgb(ke))
    lights = tp.parse_lights(lights_json, convention=convention, dtype=dtype)
    out = tp.phong_illumination(position.T[None], normal.T[None], to(eye)[None], material, lights,
                                convention=convention, two_sided=two_sided)
    return out[0].T.double().numpy()


UP = [[0.0, 0.0, 1.0]]
ORIGIN = [[0.0, 0.0, 0.0]]


def directional_at(degrees: float) -> list[float]:
    """The direction of travel of a light hitting the z = 0 plane at ``degrees`` from the normal."""
    if degrees == 90:
        return [-1.0, 0.0, 0.0]  # exactly grazing (cos(pi/2) is 6e-17 in floating point)
    t = math.radians(degrees)
    return [-math.sin(t), 0.0, -math.cos(t)]


@pytest.mark.parametrize("convention", ["lecture", "opengl"])
def test_diffuse_analytic(convention):
    lights = lambda deg: [{"type": "directional", "direction": directional_at(deg), "diffuse": [1, 0.5, 2]}]  # noqa: E731
    at_45 = shade_points(ORIGIN, UP, [0, 0, 5], lights(45), kd=0.5, convention=convention)
    np.testing.assert_allclose(at_45[0], 0.5 * np.array([1, 0.5, 2]) * math.cos(math.radians(45)), rtol=1e-12)
    at_90 = shade_points(ORIGIN, UP, [0, 0, 5], lights(90), kd=0.5, ks=1.0, convention=convention)
    assert at_90.tolist() == [[0.0, 0.0, 0.0]]  # grazing: exactly zero, and no highlight either


def test_specular_mirror_direction_gives_full_highlight():
    # Light at 30 degrees on one side, eye on the mirror direction: r = v, (r.v)^alpha = 1.
    t = math.radians(30)
    lights = [{"type": "directional", "direction": [-math.sin(t), 0, -math.cos(t)], "specular": [0.7, 0.8, 0.9]}]
    eye = [-5 * math.sin(t), 0, 5 * math.cos(t)]
    out = shade_points(ORIGIN, UP, eye, lights, kd=0.0, ks=0.5, shininess=1e4)
    np.testing.assert_allclose(out[0], 0.5 * np.array([0.7, 0.8, 0.9]), rtol=1e-12)


def test_specular_behind_mirror_and_below_horizon_is_zero():
    # Eye on the same side as the light: r.v < 0, no highlight even at shininess 0.
    lights = [{"type": "directional", "direction": directional_at(30), "specular": 1}]
    t = math.radians(60)
    same_side = shade_points(ORIGIN, UP, [5 * math.sin(t), 0, 5 * math.cos(t)], lights, kd=0.0, ks=1.0, shininess=2)
    assert same_side.tolist() == [[0.0, 0.0, 0.0]]
    # Light below the horizon: no specular at all, even where r.v would be positive.
    below = [{"type": "directional", "direction": [0.3, 0, 1.0], "specular": 1}]
    assert shade_points(ORIGIN, UP, [0.3, 0, -1.0], below, kd=0.0, ks=1.0, shininess=0).tolist() == [[0, 0, 0]]


def test_shininess_zero_is_constant_where_lit():
    lights = [{"type": "directional", "direction": directional_at(80), "specular": 1}]
    out = shade_points([[0, 0, 0]] * 2, UP * 2, [5, 0, 0.1], lights, kd=0.0, ks=0.25, shininess=0.0)
    np.testing.assert_allclose(out, 0.25)


def test_half_vector_analytic():
    # Light straight above, eye at 60 degrees: h at 30 degrees from n, n.h = cos 30.
    t = math.radians(60)
    lights = [{"type": "directional", "direction": [0, 0, -1], "specular": 1}]
    out = shade_points(ORIGIN, UP, [5 * math.sin(t), 0, 5 * math.cos(t)], lights, kd=0.0, ks=1.0,
                       shininess=3.0, convention="opengl")
    np.testing.assert_allclose(out[0], math.cos(math.radians(30)) ** 3, rtol=1e-12)


@pytest.mark.parametrize("convention, expected", [("lecture", 0.3 * 0.5), ("opengl", 0.3 * 0.5 * 0.25)])
def test_per_light_ambient_attenuated_only_under_opengl(convention, expected):
    lights = [{"type": "point", "position": [0, 0, 2], "ambient": 0.5, "attenuation": [0, 0, 1]}]
    out = shade_points(ORIGIN, UP, [0, 0, 5], lights, ka=0.3, kd=0.0, convention=convention)
    np.testing.assert_allclose(out[0], expected, rtol=1e-12)


def test_global_ambient_only_multiplies_ka():
    out = shade_points(ORIGIN, [[0, 0, -1.0]], [0, 0, 5], [{"type": "ambient", "color": [0.1, 0.2, 0.3]}],
                       ka=[0.5, 1, 2])
    np.testing.assert_allclose(out[0], [0.05, 0.2, 0.6], rtol=1e-12)


def test_two_sided_flips_back_facing_normals():
    lights = [{"type": "point", "position": [0, 0, 2], "diffuse": 1, "attenuation": [1, 0, 0]}]
    back = [[0.0, 0.0, -1.0]]
    assert shade_points(ORIGIN, back, [0, 0, 5], lights).tolist() == [[0, 0, 0]]
    np.testing.assert_allclose(shade_points(ORIGIN, back, [0, 0, 5], lights, two_sided=True), 1.0)


def test_zero_length_normal_reflects_only_ambient():
    lights = [{"type": "ambient", "color": 0.1}, {"type": "point", "position": [0, 0, 2], "color": 1}]
    out = shade_points(ORIGIN, [[0.0, 0.0, 0.0]], [0, 0, 5], lights, ka=1.0, kd=1.0, ks=1.0)
    np.testing.assert_allclose(out[0], 0.1, rtol=1e-12)


@pytest.mark.parametrize("convention", ["lecture", "opengl"])
@pytest.mark.parametrize("two_sided", [False, True])
def test_matches_reference(dtype, convention, two_sided):
    rng = np.random.default_rng(1)
    n = 500
    position = rng.uniform(-1, 1, (n, 3))
    normal = rng.normal(size=(n, 3)) * rng.uniform(0.5, 2, (n, 1))  # unnormalised on purpose
    material = dict(ka=rng.uniform(0, 1, (n, 3)), kd=rng.uniform(0, 1, (n, 3)), ks=rng.uniform(0, 1, (n, 3)),
                    shininess=rng.uniform(0, 200, n), ke=rng.uniform(0, 2, (n, 3)) * (rng.uniform(size=(n, 1)) < 0.5))
    lights = random_lights_json(rng)
    if convention == "opengl":
        lights.append({"type": "spot", "position": [0, 0, 3], "direction": [0, 0, -1], "cutoff": 180,
                       "exponent": 5, "color": 0.5})
    eye = [0.5, -0.2, 4.0]
    got = shade_points(position, normal, eye, lights, convention=convention, two_sided=two_sided, dtype=dtype,
                       **material)
    want = reference.shade(position, normal, eye, convention=convention, two_sided=two_sided, lights=lights,
                           **material)
    rtol, atol = TOLERANCE[dtype]
    assert_close_report(got, want, rtol=rtol, atol=atol)


def test_shape_broadcasting():
    lights = tp.Lights(point=tp.PointLights(torch.randn(4, 2, 3), diffuse=torch.rand(4, 2, 3)))
    material = tp.PhongMaterial(kd=torch.rand(1, 3))
    for points in [(1, 3, 5), (1, 3, 5, 6), (1, 3, 0)]:
        out = tp.phong_illumination(torch.randn(points), torch.randn(points), torch.randn(1, 3), material, lights)
        assert out.shape == (4,) + points[1:]


def test_no_terms_gives_zeros():
    out = tp.phong_illumination(torch.randn(2, 3, 4), torch.randn(2, 3, 4), torch.zeros(2, 3),
                                tp.PhongMaterial(), tp.Lights())
    assert out.shape == (2, 3, 4) and not out.any()


def test_raises():
    lights, material = tp.Lights(), tp.PhongMaterial(kd=torch.ones(1, 3))
    with pytest.raises(InputError, match=r"normal.*\(1, 4, 5\)"):
        tp.phong_illumination(torch.zeros(1, 3, 5), torch.zeros(1, 4, 5), torch.zeros(1, 3), material, lights)
    with pytest.raises(InputError, match="convention"):
        tp.phong_illumination(torch.zeros(1, 3, 5), torch.zeros(1, 3, 5), torch.zeros(1, 3), material, lights,
                              convention="directx")
    with pytest.raises(InputError, match=r"material kd"):
        tp.PhongMaterial(kd=torch.ones(3))


def test_gradcheck_including_background_and_grazing():
    """float64 gradcheck w.r.t. positions, normals, light position and colours, material."""
    torch.manual_seed(3)
    position = torch.randn(1, 3, 5, dtype=torch.float64, requires_grad=True)
    normal = torch.randn(1, 3, 5, dtype=torch.float64)
    normal[0, :, 0] = torch.tensor([1.0, 0, 0], dtype=torch.float64)  # grazing for a light along z
    normal.requires_grad_()
    light_position = torch.tensor([[[0.5, 0.3, 3.0]]], dtype=torch.float64, requires_grad=True)
    light_color = torch.rand(1, 1, 3, dtype=torch.float64, requires_grad=True)
    kd = torch.rand(1, 3, 5, dtype=torch.float64, requires_grad=True)
    ks = torch.rand(1, 3, 5, dtype=torch.float64, requires_grad=True)
    shininess = torch.full((1, 1, 5), 7.0, dtype=torch.float64, requires_grad=True)
    mask = torch.tensor([1.0, 1, 0, 1, 1], dtype=torch.float64).view(1, 1, 1, 5)

    def render(position, normal, light_position, light_color, kd, ks, shininess):
        lights = tp.Lights(spot=tp.SpotLights(light_position, torch.tensor([[[0.0, 0, -1]]], dtype=torch.float64),
                                              torch.tensor([[80.0]], dtype=torch.float64),
                                              exponent=torch.tensor([[2.0]], dtype=torch.float64),
                                              diffuse=light_color, specular=light_color))
        gbuffer = tp.GBuffer(position=position[..., None, :], normal=normal[..., None, :], kd=kd[..., None, :],
                             ks=ks[..., None, :], shininess=shininess[..., None, :], mask=mask,
                             eye=torch.tensor([[0.0, 0, 4]], dtype=torch.float64))
        return tp.PhongShading(lights).double()(gbuffer)

    inputs = (position, normal, light_position, light_color, kd, ks, shininess)
    assert torch.autograd.gradcheck(render, inputs)
    render(*inputs).sum().backward()
    for tensor in (position, normal, kd, ks, shininess):
        assert torch.isfinite(tensor.grad).all()
        assert (tensor.grad[..., 2] == 0).all()  # the background pixel
