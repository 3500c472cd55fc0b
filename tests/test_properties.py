"""Invariants of the reflection model, each stated in its test's docstring."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import torchphong as tp
from torchphong.reflection import reflect, specular_one_minus_cosine
from torchphong.vectors import Vectors

from .conftest import gbuffer_from_arrays, random_gbuffer_arrays, random_lights_json

EMITTERS = ("point", "spot", "directional")


def _render(arrays, lights_json, **options):
    gbuffer = gbuffer_from_arrays(arrays, torch.float64)
    return tp.relight(gbuffer, tp.parse_lights(lights_json, dtype=torch.float64), **options)


def test_superposition_of_lights():
    """A render with two sets of lights equals the sum of the renders with each (no global ambient)."""
    rng = np.random.default_rng(2)
    arrays = random_gbuffer_arrays(rng, 8, 9)
    first, second = random_lights_json(rng, kinds=EMITTERS), random_lights_json(rng, kinds=EMITTERS)
    for convention in ("lecture", "opengl"):
        both = _render(arrays, first + second, convention=convention)
        torch.testing.assert_close(both, _render(arrays, first, convention=convention)
                                   + _render(arrays, second, convention=convention))


def test_linearity_in_light_intensity():
    """Scaling every intensity of a light by s scales its contribution by s."""
    rng = np.random.default_rng(3)
    arrays = random_gbuffer_arrays(rng, 8, 9)
    lights = random_lights_json(rng, kinds=EMITTERS, count=1)
    scaled = [dict(light, **{k: (np.asarray(light[k]) * 3.5).tolist() for k in ("ambient", "diffuse", "specular")})
              for light in lights]
    torch.testing.assert_close(_render(arrays, scaled), 3.5 * _render(arrays, lights))


def _random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_rigid_motion_invariance():
    """Moving surface, lights and camera by one rigid motion leaves the image unchanged."""
    rng = np.random.default_rng(4)
    arrays = random_gbuffer_arrays(rng, 8, 9)
    lights = random_lights_json(rng)
    rotation, shift = _random_rotation(rng), rng.normal(size=3) * 5
    moved = dict(arrays)
    moved["position"] = (arrays["position"].astype(np.float64) @ rotation.T + shift) * arrays["mask"]
    moved["normal"] = arrays["normal"].astype(np.float64) @ rotation.T
    moved["eye"] = arrays["eye"] @ rotation.T + shift
    moved_lights = []
    for light in lights:
        light = dict(light)
        if "position" in light:
            light["position"] = (np.asarray(light["position"]) @ rotation.T + shift).tolist()
        if "direction" in light:
            light["direction"] = (np.asarray(light["direction"]) @ rotation.T).tolist()
        moved_lights.append(light)
    moved = {k: v.astype(np.float64) if k != "face_id" else v for k, v in moved.items()}
    for convention in ("lecture", "opengl"):
        torch.testing.assert_close(_render(moved, moved_lights, convention=convention),
                                   _render({k: v.astype(np.float64) if k != "face_id" else v for k, v in arrays.items()},
                                           lights, convention=convention))


vectors = st.lists(st.floats(-1, 1), min_size=3, max_size=3)


@settings(max_examples=100, deadline=None)
@given(vectors, vectors)
def test_reflect_twice_is_identity_and_unit(light, normal):
    """reflect(reflect(l, n), n) = l, and the reflection of a unit vector is a unit vector."""
    light, normal = torch.tensor(light, dtype=torch.float64), torch.tensor(normal, dtype=torch.float64)
    assume(light.norm() > 1e-3 and normal.norm() > 1e-3)
    light, normal = (Vectors.of((v / v.norm()).view(1, 3, 1)) for v in (light, normal))
    once = reflect(light, normal)
    torch.testing.assert_close(reflect(once, normal).tensor(), light.tensor())
    torch.testing.assert_close(once.tensor().norm(dim=1), torch.ones(1, 1, dtype=torch.float64))


@settings(max_examples=200, deadline=None)
@given(vectors, vectors, vectors)
def test_highlight_cosine_against_the_mirrored_eye(light, normal, eye):
    """``r.v = l.r_v`` (a reflection is symmetric): the lecture highlight's ``1 - cos`` as
    shading takes it, against the eye mirrored once per point, is ``1 - reflect(l, n).v``."""
    light, normal, eye = (torch.tensor(v, dtype=torch.float64) for v in (light, normal, eye))
    assume(min(v.norm() for v in (light, normal, eye)) > 1e-3)
    light, normal, eye = (Vectors.of((v / v.norm()).view(1, 3, 1)) for v in (light, normal, eye))
    taken = specular_one_minus_cosine(normal, light, reflect(eye, normal), half_vector=False)
    torch.testing.assert_close(taken, 1.0 - reflect(light, normal).dot(eye), rtol=0, atol=1e-12)


def test_diffuse_never_exceeds_kd_times_irradiance():
    """With no ambient or specular term, the radiance is at most kd times the summed irradiance."""
    rng = np.random.default_rng(5)
    arrays = random_gbuffer_arrays(rng, 8, 9)
    arrays["ka"] = arrays["ks"] = np.zeros_like(arrays["ka"])
    lights = random_lights_json(rng, kinds=("point", "directional"))
    gbuffer = gbuffer_from_arrays(arrays, torch.float64)
    out = _render(arrays, lights)
    irradiance = torch.zeros_like(out)
    parsed = tp.parse_lights(lights, dtype=torch.float64)
    for group in parsed.emitters():
        for k in range(group.count):
            _, att = group.incident(Vectors.of(gbuffer.position), k)
            diffuse = group.intensity("diffuse", k, torch.float64).view(-1, 3, 1, 1)
            irradiance = irradiance + diffuse * (1.0 if att is None else att)
    assert (out <= gbuffer.kd * irradiance + 1e-12).all()


def test_per_sample_lights_match_separate_renders():
    """Lights with B = 2 shade each batch element with its own lights."""
    rng = np.random.default_rng(6)
    arrays = random_gbuffer_arrays(rng, 5, 5)
    gbuffer = tp.GBuffer.cat([gbuffer_from_arrays(arrays, torch.float64)] * 2)
    variants = [tp.parse_lights(random_lights_json(rng, kinds=("point",)), dtype=torch.float64) for _ in range(2)]
    stacked = tp.Lights(point=tp.PointLights(
        torch.cat([v.point.position for v in variants]), attenuation=torch.cat([v.point.attenuation for v in variants]),
        ambient=torch.cat([v.point.ambient for v in variants]), diffuse=torch.cat([v.point.diffuse for v in variants]),
        specular=torch.cat([v.point.specular for v in variants])))
    together = tp.relight(gbuffer, stacked)
    for b, lights in enumerate(variants):
        torch.testing.assert_close(together[b : b + 1], tp.relight(gbuffer_from_arrays(arrays, torch.float64), lights))
