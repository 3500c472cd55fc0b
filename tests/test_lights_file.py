"""Lights JSON: the three forms, shorthands and defaults, and clear errors."""

from __future__ import annotations

import json

import pytest
import torch

import torchphong as tp
from torchphong._checks import InputError

POINT = {"type": "point", "position": [1, 2, 3], "color": 0.5}


def test_forms(tmp_path):
    one = tp.load_light_variants([POINT])
    many = tp.load_light_variants([[POINT], [POINT, POINT]])
    scene = tp.load_light_variants({"lights": [POINT], "camera": {}, "meshes": []})
    assert len(one) == 1 and len(many) == 2 and len(scene) == 1
    assert many[1].point.count == 2
    path = tmp_path / "lights.json"
    path.write_text(json.dumps([[POINT], [POINT]]))
    assert tp.load_lights(path, variant=1).point.count == 1
    with pytest.raises(InputError, match="variant 2"):
        tp.load_lights(path, variant=2)


def _f64(values) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float64)


def test_shorthands_and_defaults():
    lights = tp.load_lights([POINT, {"type": "point", "position": [0, 0, 0], "diffuse": [1, 0, 0]},
                             {"type": "ambient", "color": [0.1, 0.2, 0.3]}])
    point = lights.point
    assert point.position.dtype == torch.float64  # JSON numbers kept exactly
    torch.testing.assert_close(point.diffuse[0], _f64([[0.5] * 3, [1.0, 0, 0]]))
    torch.testing.assert_close(point.specular[0], _f64([[0.5] * 3, [0.0] * 3]))
    assert point.ambient is None  # no light has an ambient term: structurally absent
    torch.testing.assert_close(point.attenuation[0], _f64([[0.0, 0, 1]] * 2))
    opengl = tp.load_lights([POINT], convention="opengl", dtype=torch.float32)
    torch.testing.assert_close(opengl.point.attenuation[0], torch.tensor([[1.0, 0, 0]]))
    assert lights.directional is None and lights.spot is None
    torch.testing.assert_close(lights.ambient.total(), _f64([[0.1, 0.2, 0.3]]))


def test_scene_convention_sets_default_attenuation():
    lights = tp.load_lights({"convention": "opengl", "lights": [POINT]})
    torch.testing.assert_close(lights.point.attenuation[0], _f64([[1.0, 0, 0]]))


def test_opengl_cutoff_180_is_a_point_light():
    spot = {"type": "spot", "position": [0, 1, 0], "direction": [0, -1, 0], "cutoff": 180, "color": 1}
    lights = tp.load_lights([spot], convention="opengl")
    assert lights.spot is None and lights.point.count == 1
    with pytest.raises(InputError, match=r"lights\[0\].cutoff"):
        tp.load_lights([spot])


def test_spot_fields():
    spot = {"type": "spot", "position": [0, 1, 0], "direction": [0, -1, 0], "cutoff": 30, "diffuse": 1}
    lights = tp.load_lights([spot, dict(spot, exponent=4)])
    assert lights.spot.exponent.tolist() == [[0.0, 4.0]] and lights.spot.cutoff.tolist() == [[30.0, 30.0]]


@pytest.mark.parametrize(
    "light, message",
    [
        ({"type": "laser", "position": [0, 0, 0]}, r"lights\[0\].type: unknown light type 'laser'"),
        ({"position": [0, 0, 0]}, r"lights\[0\]: missing key 'type'"),
        ({"type": "point"}, r"lights\[0\]: missing key 'position'"),
        ({"type": "point", "position": [0, 0]}, r"lights\[0\].position: expected a list of 3 numbers, got 2"),
        ({"type": "point", "position": [0, 0, 0], "attenuation": [1, -1, 0]}, r"attenuation\[1\]: must be >= 0"),
        ({"type": "point", "position": [0, 0, 0], "attenuation": [0, 0, 0]}, r"attenuation: at least one"),
        ({"type": "point", "position": [0, float("nan"), 0]}, r"position\[1\]: must be finite"),
        ({"type": "point", "position": [0, 0, 0], "colour": 1}, r"unknown key 'colour'"),
        ({"type": "point", "position": [0, 0, 0], "diffuse": -1}, r"diffuse: must be >= 0"),
        ({"type": "point", "position": [0, 0, True]}, r"position\[2\]: expected a number, got a boolean"),
        ({"type": "directional", "direction": [0, 0, 0]}, r"direction: must not be the zero vector"),
        ({"type": "spot", "position": [0, 0, 0], "direction": [0, 0, 1]}, r"missing key 'cutoff'"),
        ({"type": "spot", "position": [0, 0, 0], "direction": [0, 0, 1], "cutoff": 95}, r"cutoff: must be in \[0, 90\]"),
        ({"type": "spot", "position": [0, 0, 0], "direction": [0, 0, 1], "cutoff": 9, "exponent": -1},
         r"exponent: must be >= 0"),
    ],
)
def test_raises(light, message):
    with pytest.raises(InputError, match=message):
        tp.load_lights([light])


def test_raises_on_files(tmp_path):
    with pytest.raises(InputError, match="cannot read lights JSON"):
        tp.load_lights(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("[{]")
    with pytest.raises(InputError, match="bad.json: cannot read"):
        tp.load_lights(bad)
    bad.write_text(json.dumps([{"type": "point"}]))
    with pytest.raises(InputError, match=r"bad.json: lights\[0\]: missing key 'position'"):
        tp.load_lights(bad)
    with pytest.raises(InputError, match="'lights' key"):
        tp.load_lights({"meshes": []})
    with pytest.raises(InputError, match="convention"):
        tp.load_lights({"lights": [], "convention": "directx"})
