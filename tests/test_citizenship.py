"""PyTorch citizenship of the shading stage: dtype/device moves, state_dict, the module
against the function, tiling, torch.compile(fullgraph=True) and torch.export."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torchphong as tp
from torchphong.relight import drop_absent_terms, shade_in_tiles
from torchphong.shading import count_compute_ops

from .conftest import gbuffer_from_arrays, random_gbuffer_arrays, random_lights_json


def _scene(rng, kinds=("ambient", "point", "spot", "directional"), size=(6, 7)):
    return gbuffer_from_arrays(random_gbuffer_arrays(rng, *size)), tp.parse_lights(random_lights_json(rng, kinds=kinds))


def test_module_matches_function(device, dtype):
    gbuffer, lights = _scene(np.random.default_rng(0))
    gbuffer = gbuffer.to(device, dtype)
    shading = tp.PhongShading(lights, background=(0.1, 0.2, 0.3)).to(device)
    out = shading(gbuffer)
    material = tp.PhongMaterial(ka=gbuffer.ka, kd=gbuffer.kd, ks=gbuffer.ks, shininess=gbuffer.shininess)
    direct = tp.phong_illumination(gbuffer.position, gbuffer.normal, gbuffer.eye, material, lights)
    hit = gbuffer.mask > 0.5
    torch.testing.assert_close(out, torch.where(hit, direct, torch.tensor([0.1, 0.2, 0.3], device=device,
                                                                          dtype=dtype).view(1, 3, 1, 1)))
    assert out.dtype == dtype and out.device.type == device


def test_tiles_and_dropped_terms_change_nothing():
    gbuffer, lights = _scene(np.random.default_rng(1), size=(13, 5))
    shading = tp.PhongShading(lights)
    whole = shading(gbuffer)
    torch.testing.assert_close(shade_in_tiles(shading, gbuffer, tile_pixels=11), whole)
    diffuse_only = gbuffer.replace(ks=torch.zeros_like(gbuffer.ks))
    assert drop_absent_terms(diffuse_only).ks is None and drop_absent_terms(diffuse_only).shininess is None
    torch.testing.assert_close(tp.relight(diffuse_only, lights), shading(diffuse_only))


def test_to_dtype_and_state_dict():
    gbuffer, lights = _scene(np.random.default_rng(2))
    shading = tp.PhongShading(lights).double()
    assert all(b.dtype == torch.float64 for b in shading.buffers())
    keys = set(shading.state_dict())
    assert {"lights.point.position", "lights.spot.cutoff", "lights.ambient.color", "background"} <= keys
    fresh = tp.PhongShading(tp.parse_lights(random_lights_json(np.random.default_rng(9)))).double()
    fresh.load_state_dict(shading.state_dict())
    torch.testing.assert_close(fresh(gbuffer.to(dtype=torch.float64)), shading(gbuffer.to(dtype=torch.float64)))


def test_requires_follows_the_lights():
    directional = tp.parse_lights([{"type": "directional", "direction": [0, 0, -1], "diffuse": 1}])
    full = tp.parse_lights([{"type": "ambient", "color": 0.1},
                            {"type": "point", "position": [0, 0, 1], "color": 1}])
    assert tp.PhongShading(directional).requires == ("normal", "mask", "kd", "ke")  # ke: a G-buffer's, if it has one
    assert tp.PhongShading(directional, two_sided=True).requires == ("position", "normal", "mask", "eye", "kd", "ke")
    assert tp.PhongShading(full).requires == ("position", "normal", "mask", "eye", "ka", "kd", "ks", "shininess",
                                              "ke")
    assert tp.PhongShading(full, material_terms=("ka", "kd")).requires == ("position", "normal", "mask", "ka", "kd")
    assert tp.PhongShading(tp.Lights(), material_terms=("ke",)).requires == ("normal", "mask", "ke")


def test_relight_rejects_lights_that_do_not_fit():
    gbuffer, lights = _scene(np.random.default_rng(3))
    with pytest.raises(tp.InputError, match="is on cpu, the G-buffer on meta"):
        tp.relight(gbuffer.to("meta"), lights)
    two = tp.Lights(point=tp.PointLights(torch.zeros(2, 1, 3), diffuse=torch.ones(2, 1, 3)))
    with pytest.raises(tp.InputError, match="batch size 2, the G-buffer 3"):
        tp.relight(tp.GBuffer.cat([gbuffer] * 3), two)
    with pytest.raises(tp.InputError, match="has no 'normal'"):
        tp.relight(gbuffer.replace(normal=None), lights)


def test_compile_fullgraph_matches_eager():
    gbuffer, lights = _scene(np.random.default_rng(4), kinds=("ambient", "point", "directional"))
    for group in lights.emitters():
        group.learn("position" if hasattr(group, "attenuation") else "direction")
    shading = tp.PhongShading(lights, convention="opengl")
    gbuffer = drop_absent_terms(gbuffer)
    torch._dynamo.reset()
    compiled = torch.compile(shading, fullgraph=True)  # fullgraph: any graph break raises
    eager = shading(gbuffer)
    torch.testing.assert_close(compiled(gbuffer), eager)
    compiled(gbuffer).sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in shading.parameters())


def _call_ops(shading, gbuffer):
    """The exported program and its count of aten calls that compute (metadata ops left out)."""
    program = torch.export.export(shading, (gbuffer,))
    return program, count_compute_ops(program)


def test_export_and_op_counts_follow_the_scene():
    """torch.export works; a diffuse-only directional scene has far fewer ops than the full model."""
    rng = np.random.default_rng(5)
    gbuffer, full_lights = _scene(rng)
    program, full_ops = _call_ops(tp.PhongShading(full_lights), gbuffer)
    torch.testing.assert_close(program.module()(gbuffer), tp.PhongShading(full_lights)(gbuffer))
    directional = tp.parse_lights([{"type": "directional", "direction": [0, -1, -1], "diffuse": 1}])
    simple = gbuffer.replace(ka=None, ks=None, shininess=None, position=None, eye=None)
    _, simple_ops = _call_ops(tp.PhongShading(directional), simple)
    with_specular = tp.parse_lights([{"type": "directional", "direction": [0, -1, -1], "color": 1}])
    _, specular_ops = _call_ops(tp.PhongShading(with_specular), gbuffer)
    assert simple_ops < specular_ops < full_ops
    assert simple_ops * 10 < full_ops


def test_light_with_only_global_ambient_does_no_per_point_work():
    """Under the lecture convention a point light's ambient is global: no direction, no attenuation."""
    gbuffer = _scene(np.random.default_rng(6))[0]
    point = tp.parse_lights([{"type": "point", "position": [1, 2, 3], "ambient": 0.2}])
    ambient = tp.parse_lights([{"type": "ambient", "color": 0.2}])
    _, point_ops = _call_ops(tp.PhongShading(point), gbuffer.replace(kd=None, ks=None, shininess=None))
    _, ambient_ops = _call_ops(tp.PhongShading(ambient), gbuffer.replace(kd=None, ks=None, shininess=None))
    assert point_ops == ambient_ops
    torch.testing.assert_close(tp.PhongShading(point)(gbuffer), tp.PhongShading(ambient)(gbuffer))


def test_an_exported_program_and_a_gbuffer_load_quietly_with_weights_only(tmp_path, capfd, caplog):
    """A .pt2 whose example inputs hold a GBuffer, and a saved GBuffer, load with
    weights_only=True: no fallback to full unpickling, nothing logged."""
    gbuffer, lights = _scene(np.random.default_rng(7))
    shading = tp.PhongShading(lights)
    torch.export.save(torch.export.export(shading, (gbuffer,)), tmp_path / "shading.pt2")
    torch.save(gbuffer, tmp_path / "frame.pt")
    capfd.readouterr()
    loaded = torch.export.load(tmp_path / "shading.pt2")
    frame = torch.load(tmp_path / "frame.pt", weights_only=True)
    state = torch.load(_saved_state(shading, tmp_path), weights_only=True)
    out, err = capfd.readouterr()
    assert not [r for r in caplog.records if r.levelno >= 30] and "Logging error" not in err and "Fallback" not in err + out
    assert torch.equal(frame.mask, gbuffer.mask) and set(state) == set(shading.state_dict())
    torch.testing.assert_close(loaded.module()(gbuffer), shading(gbuffer))


def _saved_state(module: torch.nn.Module, folder) -> str:
    path = folder / "state.pt"
    torch.save(module.state_dict(), path)
    return path
