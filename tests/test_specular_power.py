"""The specular power's exact fast paths and approximations.

- Each exact fast path (shininess 0, 1, small integers by repeated squaring, a number
  beyond them) equals the general path to float rounding over cos in [0, 1] and shininess
  0 to 1e6, against the float64 reference, and end to end through the shading stage in
  every dtype.
- Each approximation stays within its stated bound (and the bound is the measured one,
  not a loose number), and is used by the scene file, ``relight`` and the ONNX model.
- Values and gradients are finite everywhere, in every dtype.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import torchphong as tp
from torchphong.cli import main
from torchphong.relight import specialize
from torchphong.specular_power import ERROR_BOUNDS, MAX_SQUARING_EXPONENT, SPECULAR_POWERS, integer_power, \
    shared_shininess, specular_power

#: Shininess values that take each exact path, and the general one.
EXACT_CASES = [0.0, 1.0, 2.0, 3.0, 5.0, 8.0, 17.0, 32.0, 63.0, 64.0, 64.5, 65.0, 100.0, 1e4, 1e6]
DTYPES = [torch.float16, torch.bfloat16, torch.float32, torch.float64]


def _cosines() -> np.ndarray:
    """cos in [0, 1]: uniform, and log-spaced towards both ends."""
    return np.unique(np.concatenate([np.linspace(0, 1, 20001), np.logspace(-12, 0, 2001),
                                     1 - np.logspace(-12, 0, 2001)]))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=str)
@pytest.mark.parametrize("shininess", EXACT_CASES)
def test_exact_paths_equal_the_general_path_and_the_reference(dtype, shininess):
    u = torch.tensor(1 - _cosines(), dtype=dtype)
    fast = specular_power(u, shininess)  # a number: the fast paths
    general = specular_power(u, torch.tensor(shininess, dtype=dtype))
    reference = (1 - u.double()).clamp_min(0) ** shininess  # on the same (rounded) u
    eps = torch.finfo(dtype).eps
    # Rounding: cos = 1 - u is exact to eps/2, so cos^n is exact to n * eps/2 absolute.
    bound = 2 * max(shininess, 1.0) * eps if shininess <= MAX_SQUARING_EXPONENT else 0.0
    assert (fast.double() - reference).abs().max() <= bound + 8 * eps
    assert (fast.double() - general.double()).abs().max() <= bound + 8 * eps
    assert fast.dtype == dtype and ((fast >= 0) & (fast <= 1)).all()


def test_fast_paths_compute_no_power():
    """0 and 1 take no power; small integers a handful of multiplies."""
    u = torch.tensor([0.0, 0.25, 1.0, 1.5])
    assert specular_power(u, 0.0).tolist() == [1.0, 1.0, 1.0, 1.0]  # 0^0 = 1
    assert specular_power(u, 1.0).tolist() == [1.0, 0.75, 0.0, 0.0]
    assert integer_power(torch.tensor(0.75), 13).item() == pytest.approx(0.75**13, rel=1e-6)


@pytest.mark.parametrize("dtype", DTYPES, ids=str)
@pytest.mark.parametrize("shininess", [0.0, 1.0, 7.0, 64.0, 200.0, 1e4])
def test_shading_with_a_known_shininess_equals_the_map(dtype, shininess):
    """End to end in every dtype: the stage with the shininess as a number equals the stage
    reading the map (r.v over the whole of [0, 1] across the sphere's pixels)."""
    shininess = float(torch.tensor(shininess).to(dtype))  # as the dtype holds it
    gbuffer = tp.sphere_gbuffer(height=48, width=48, ka=(0.1,) * 3, kd=(0.5,) * 3, ks=(0.8,) * 3,
                                shininess=shininess, dtype=dtype)
    lights = tp.load_lights([{"type": "point", "position": [1, 2, 3], "color": 1, "attenuation": [1, 0, 0]},
                             {"type": "directional", "direction": [0.3, -0.2, -1], "specular": 0.5}])
    stage = tp.PhongShading(lights)
    fitted, trimmed = specialize(stage, gbuffer)
    assert fitted.shininess == shininess and "shininess" not in fitted.requires and trimmed.shininess is None
    with torch.no_grad():
        general, fast = stage(gbuffer).double(), fitted(trimmed).double()
    out_eps = torch.finfo(dtype).eps
    rounding = 2 * max(shininess, 1.0) * 1.2e-7 if shininess <= MAX_SQUARING_EXPONENT else 0.0
    assert ((fast - general).abs() <= 2 * out_eps * general.abs() + 1.5 * (rounding + 4e-7)).all()


@pytest.mark.parametrize("name", list(ERROR_BOUNDS))
def test_approximation_error_is_the_stated_bound(name):
    """Over the stated shininess range: error within the bound, and the bound is the measured
    maximum (not a loose number)."""
    (low, high), bound = ERROR_BOUNDS[name]
    u = torch.tensor(1 - _cosines(), dtype=torch.float64)
    worst = 0.0
    for alpha in np.concatenate([[low, high], np.geomspace(low, high, 120)]):
        error = (specular_power(u, float(alpha), method=name) - (1 - u) ** alpha).abs().max().item()
        worst = max(worst, error)
    assert worst <= bound
    assert worst >= 0.97 * bound
    # float32 evaluation stays within the bound plus rounding, for a per-pixel shininess map too.
    alpha = torch.tensor(np.geomspace(low, high, 50), dtype=torch.float32)[:, None]
    u32 = u.float()[None]
    error = specular_power(u32, alpha, method=name).double() - (1 - u32.double()) ** alpha.double()
    assert error.abs().max() <= bound + 1e-5


@pytest.mark.parametrize("dtype", DTYPES, ids=str)
@pytest.mark.parametrize("method", SPECULAR_POWERS)
@pytest.mark.parametrize("shininess", [0.0, 1.0, 2.0, 64.0, 1e6])
def test_values_and_gradients_are_finite(dtype, method, shininess):
    """Through the whole stage, with gradients w.r.t. normals, ks and shininess, in every dtype."""
    torch.manual_seed(0)
    normal = torch.randn(1, 3, 6, 6, dtype=dtype)
    normal[..., 0, 0] = 0.0  # a zero-length normal
    normal.requires_grad_()
    shininess_map = torch.full((1, 1, 6, 6), min(shininess, float(torch.finfo(dtype).max)), dtype=dtype,
                               requires_grad=True)
    ks = torch.full((1, 3, 6, 6), 0.7, dtype=dtype, requires_grad=True)
    gbuffer = tp.GBuffer(position=torch.randn(1, 3, 6, 6, dtype=dtype), normal=normal, ks=ks,
                         kd=torch.full((1, 3, 6, 6), 0.5, dtype=dtype), shininess=shininess_map,
                         mask=torch.ones(1, 1, 6, 6, dtype=dtype), eye=torch.tensor([[0.0, 0.0, 4.0]], dtype=dtype))
    lights = tp.load_lights([{"type": "point", "position": [0.5, 1, 3], "color": 1},
                             {"type": "spot", "position": [0, 0, 2], "direction": [0, 0, -1], "cutoff": 40,
                              "exponent": 3, "color": 1}])
    out = tp.PhongShading(lights, specular_power=method)(gbuffer)
    assert torch.isfinite(out).all()
    out.float().sum().backward()
    for leaf in (normal, ks, shininess_map):
        assert torch.isfinite(leaf.grad).all()
    with torch.no_grad():  # the fast form: the same values
        fast = tp.PhongShading(lights, specular_power=method)(gbuffer)
    torch.testing.assert_close(fast, out.detach(), rtol=1e-5, atol=1e-5)


def test_shared_shininess_only_when_every_selected_pixel_agrees():
    shininess = torch.tensor([[[[8.0, 8.0, 3.0]]]])
    assert shared_shininess(shininess, torch.tensor([[[[1.0, 1.0, 0.0]]]])) == 8.0
    assert shared_shininess(shininess, torch.ones(1, 1, 1, 3)) is None
    assert shared_shininess(shininess, torch.zeros(1, 1, 1, 3)) is None
    assert shared_shininess(torch.tensor([[[[np.inf, np.inf]]]]), 1.0) is None


def _scene(specular_power: str) -> dict:
    return {"image": {"width": 40, "height": 32}, "specular_power": specular_power,
            "meshes": [{"primitive": "icosphere", "subdivisions": 3,
                        "material": {"kd": 0.5, "ks": 0.8, "shininess": 40}}],
            "lights": [{"type": "point", "position": [2, 2, 3], "color": 1, "attenuation": [1, 0, 0]}]}


@pytest.mark.parametrize("name", list(ERROR_BOUNDS))
def test_scene_and_relight_use_the_approximation(name):
    """The scene's ``specular_power`` changes the image by no more than the bound allows,
    and relighting its G-buffer with the same name reproduces it."""
    exact = tp.render(tp.load_scene(_scene("exact")))
    image, gbuffer = tp.render_with_gbuffer(tp.load_scene(_scene(name)))
    difference = (image - exact).abs().max().item()
    assert 1e-3 < difference <= ERROR_BOUNDS[name][1] * 0.8 + 1e-6  # ks * Ls = 0.8
    lights = tp.load_scene(_scene(name)).lights
    torch.testing.assert_close(tp.relight(gbuffer, lights, specular_power=name, compile=False), image,
                               rtol=1e-5, atol=1e-5)


def test_cli_relight_and_export_take_the_approximation(tmp_path):
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps(_scene("schlick")))
    assert main(["render", str(scene), "-o", str(tmp_path / "a.npy"), "--gbuffer", str(tmp_path / "g.npz")]) == 0
    (tmp_path / "lights.json").write_text(json.dumps(_scene("schlick")["lights"]))
    assert main(["relight", str(tmp_path / "g.npz"), "--lights", str(tmp_path / "lights.json"), "-o",
                 str(tmp_path / "out"), "--format", "npy", "--specular-power", "schlick", "--quiet"]) == 0
    np.testing.assert_allclose(np.load(tmp_path / "out" / "g.npy"), np.load(tmp_path / "a.npy"), atol=1e-5)
    with pytest.raises(SystemExit) as refused:  # argparse's usage error
        main(["relight", str(tmp_path / "g.npz"), "--lights", str(tmp_path / "lights.json"), "-o",
              str(tmp_path / "bad"), "--specular-power", "fastest"])
    assert refused.value.code == 2
    assert not (tmp_path / "bad").exists()
    assert main(["export", str(scene), "-o", str(tmp_path / "m.onnx")]) == 0
    import onnx

    metadata = {p.key: p.value for p in onnx.load(str(tmp_path / "m.onnx")).metadata_props}
    assert metadata["specular_power"] == "schlick"


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("safe_gradients", [False, True])
def test_the_general_power_writes_no_subnormal_numbers(compiled, safe_gradients):
    """A power below the square root of float32's smallest normal number is 0: ``exp`` of an
    argument whose result would be subnormal takes 15-150x as long. The rest is as before
    (within float32 rounding of the float64 value), in the fast form and the safe one."""
    from torchphong._numerics import SUBNORMAL_MARGIN, power_of_cosine

    power = torch.compile(power_of_cosine, dynamic=True) if compiled else power_of_cosine
    u = torch.linspace(0.0, 2.0, 20001)
    shininess = torch.tensor([30.5, 200.0, 1e6]).view(3, 1)
    fast = power(u, shininess, safe_gradients=safe_gradients)
    exact = (1.0 - u.double()).clamp_min(0.0) ** shininess.double()
    tiny = torch.finfo(torch.float32).tiny
    assert ((exact > 0) & (exact < tiny)).sum() > 1000  # the tail is there
    assert not ((fast != 0) & (fast < tiny)).any()
    # Zeroed: at most the bound. Kept: float32's rounding of exp(s log c), which grows with
    # |s log c| = |log exact| (2 eps per unit of it, measured: 0.91 of that at most).
    zeroed = SUBNORMAL_MARGIN * tiny**0.5
    rounding = 2 * torch.finfo(torch.float32).eps * (1 - exact.clamp_min(1e-300).log()) * exact
    assert ((fast.double() - exact).abs() <= zeroed + rounding).all()
