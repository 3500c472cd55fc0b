"""The ONNX shading stage, run in onnxruntime.

Exporter: ``torch.onnx.export(..., dynamo=True)`` at opset 18 (pinned in
``torchphong.export.export_shading``), dynamic batch, height and width. What is checked:
the graph's inputs are exactly what the scene needs, and onnxruntime agrees with PyTorch
and with the float64 reference of docs/lighting.md, for every light kind, both
conventions, extreme values, the dynamic-lights model and the float16 variant. Not tested
here: the rasterizer, which is not exported.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import torchphong as tp
from torchphong.cli import main

from . import reference

onnx = pytest.importorskip("onnx")
onnxruntime = pytest.importorskip("onnxruntime")

#: The module's models are exported once: its tests run in one worker (``--dist loadgroup``).
pytestmark = pytest.mark.xdist_group("onnx_models")

from torchphong.export.export_shading import (  # noqa: E402
    check_onnxruntime,
    export_shading,
    run_onnxruntime,
    scene_shading,
    synthetic_gbuffer,
)
from torchphong.export.shading_model import ShadingModel  # noqa: E402

LIGHTS = [
    {"type": "ambient", "color": [0.05, 0.04, 0.03]},
    {"type": "point", "position": [0.3, 0.2, 1.5], "color": 1, "ambient": 0.1, "attenuation": [0.2, 0.1, 0.5]},
    {"type": "point", "position": [0.1, 0.1, 0.05], "diffuse": 0.5, "specular": 1},  # very near the surface
    {"type": "spot", "position": [-1, 2, 2], "direction": [0.5, -1, -1], "cutoff": 40, "exponent": 6, "color": 0.8},
    {"type": "directional", "direction": [1, -1, -0.5], "diffuse": [0.3, 0.2, 0.1], "specular": 0.5},
]
MESH = {"primitive": "icosphere", "subdivisions": 2,
        "material": {"ka": 0.2, "kd": [0.7, 0.5, 0.3], "ks": 0.6, "shininess": 40}}


def _scene(lights=LIGHTS, mesh=MESH, **options):
    return tp.load_scene({"image": {"width": 24, "height": 20}, "meshes": [mesh], "lights": lights, **options})


def _extreme(gbuffer: tp.GBuffer) -> tp.GBuffer:
    """Shininess up to 1e4 on a quarter of the pixels, points next to the near light on another."""
    shininess = gbuffer.shininess.clone()
    shininess[..., ::2, ::2] = 1e4
    position = gbuffer.position.clone()
    position[..., 1::2, 1::2] = torch.tensor([0.1, 0.1, 0.0499]).view(1, 3, 1, 1)
    return gbuffer.replace(shininess=shininess * gbuffer.mask, position=position * gbuffer.mask)


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    path = tmp_path_factory.mktemp("onnx") / "full.onnx"
    return path, export_shading(_scene(), path)


@pytest.fixture(scope="module")
def two_sided(tmp_path_factory):
    """The other model the tests share: OpenGL's convention, two-sided, on a coloured
    background: ``(scene file, scene, model file, model)``."""
    folder = tmp_path_factory.mktemp("two_sided")
    scene_file, path = folder / "scene.json", folder / "two_sided.onnx"
    scene_file.write_text(json.dumps({"image": {"width": 24, "height": 20, "background": [0.1, 0.2, 0.3]},
                                      "meshes": [MESH], "lights": LIGHTS, "convention": "opengl",
                                      "two_sided": True}))
    scene = tp.load_scene(scene_file)
    return scene_file, scene, path, export_shading(scene, path)


def test_inputs_are_what_the_scene_needs(full):
    path, model = full
    graph_inputs = [i.name for i in onnx.load(str(path)).graph.input]
    assert graph_inputs == list(scene_shading(_scene()).requires) == model.input_names
    metadata = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert json.loads(metadata["lights"]) == {"ambient": 1, "directional": 1, "point": 2, "spot": 1}
    assert json.loads(metadata["inputs"])["position"] == ["B", "3", "H", "W"] and metadata["convention"] == "lecture"


@pytest.mark.parametrize("batch, height, width", [(1, 4, 6), (3, 17, 9)])
def test_matches_pytorch_and_the_float64_reference(full, batch, height, width):
    path, model = full
    gbuffer = _extreme(synthetic_gbuffer(batch, height, width, seed=batch))
    assert check_onnxruntime(path, model, gbuffer) < 1e-4
    got = run_onnxruntime(path, {n: t.numpy() for n, t in zip(model.input_names, model.example_inputs(gbuffer))})
    for b in range(batch):
        fields = {name: value[b].permute(1, 2, 0).double().numpy() for name, value in gbuffer.fields().items()
                  if name != "eye" and name in model.input_names}  # the scene emits no light: no ke
        fields["eye"] = gbuffer.eye[b].double().numpy()
        expected = reference.shade_gbuffer(fields, LIGHTS)
        relative = np.abs(got[b].transpose(1, 2, 0) - expected) / np.maximum(np.abs(expected), 1e-3)
        assert np.quantile(relative, 0.999) < 1e-4 and np.isfinite(got).all()


def test_opengl_two_sided_and_the_rendered_gbuffer(two_sided, tmp_path):
    """The model, run on the G-buffer ``render --gbuffer`` wrote, reproduces the image to 1e-4."""
    scene_file, _, path, model = two_sided
    assert main(["render", str(scene_file), "-o", str(tmp_path / "image.npy"), "--shading", "phong",
                 "--gbuffer", str(tmp_path / "g.npz")]) == 0
    with np.load(tmp_path / "g.npz") as arrays:
        inputs = {name: (arrays[name] if name == "eye" else arrays[name].transpose(2, 0, 1))[None].astype(np.float32)
                  for name in model.input_names}
    rgb = run_onnxruntime(path, inputs)[0].transpose(1, 2, 0)
    np.testing.assert_allclose(rgb, np.load(tmp_path / "image.npy"), rtol=0, atol=1e-4)


def test_dynamic_lights_relight_with_other_lights(tmp_path):
    """Other lights, each sample its own, at batch sizes other than the export example's (2):
    the batch stays dynamic with the lights as inputs."""
    scene = _scene()
    model = export_shading(scene, tmp_path / "dynamic.onnx", dynamic_lights=True)
    other = json.loads(json.dumps(LIGHTS))
    for light in other[1:]:
        for key in ("position", "direction"):
            if key in light:
                light[key] = (np.asarray(light[key]) * [1.3, -0.7, 1.1]).tolist()
        light["diffuse"] = 0.25
    for batch in (1, 3):
        gbuffer = synthetic_gbuffer(batch, 6, 8, seed=3)
        variants = [tp.parse_lights(other if b % 2 else LIGHTS, dtype=torch.float32) for b in range(batch)]
        inputs = {name: t.numpy() for name, t in zip(model.gbuffer_names, model.example_inputs(gbuffer))}
        for name, kind, field, _ in model.light_specs:
            inputs[name] = torch.cat([getattr(getattr(lights, kind), field) for lights in variants]).numpy()
        got = run_onnxruntime(tmp_path / "dynamic.onnx", inputs)
        for b, lights in enumerate(variants):
            sample = gbuffer.replace(**{name: value[b:b + 1] for name, value in gbuffer.fields().items()})
            expected = tp.PhongShading(lights, material_terms=model.shading.material_terms)(sample)
            np.testing.assert_allclose(got[b:b + 1], expected.numpy(), rtol=1e-5, atol=1e-6)
    assert "point_position" in model.input_names and "spot_cutoff" in model.input_names


def test_a_simpler_scene_gives_a_smaller_graph(full, tmp_path):
    diffuse = {"primitive": "icosphere", "material": {"kd": 0.8}}
    model = export_shading(_scene([{"type": "directional", "direction": [0, -1, -1], "color": 1}], diffuse),
                           tmp_path / "diffuse.onnx")
    assert model.input_names == ["normal", "mask", "kd"]  # no ks/shininess/ka, no position or eye
    simple_nodes = len(onnx.load(str(tmp_path / "diffuse.onnx")).graph.node)
    full_nodes = len(onnx.load(str(full[0])).graph.node)
    assert simple_nodes * 5 < full_nodes
    assert check_onnxruntime(tmp_path / "diffuse.onnx", model, synthetic_gbuffer(2, 5, 4)) < 1e-5


def test_float16_model(full, tmp_path):
    model16 = export_shading(_scene(), tmp_path / "half.onnx", dtype=torch.float16)
    gbuffer = synthetic_gbuffer(2, 8, 8, seed=5)
    inputs32 = {n: t.numpy() for n, t in zip(full[1].input_names, full[1].example_inputs(gbuffer))}
    inputs16 = {n: t.astype(np.float16) for n, t in inputs32.items()}
    got16 = run_onnxruntime(tmp_path / "half.onnx", inputs16)
    got32 = run_onnxruntime(full[0], inputs32)
    assert got16.dtype == np.float16
    assert np.abs(got16.astype(np.float32) - got32).max() < 5e-3  # float16 inputs and output (measured: 8.4e-4)
    assert check_onnxruntime(tmp_path / "half.onnx", model16, gbuffer.to(dtype=torch.float16)) < 1e-2


def test_cli_export(tmp_path, capsys):
    (tmp_path / "scene.json").write_text(json.dumps({"meshes": [MESH], "lights": LIGHTS[:2]}))
    assert main(["export", str(tmp_path / "scene.json"), "-o", str(tmp_path / "m.onnx")]) == 0
    assert "largest difference" in capsys.readouterr().out and (tmp_path / "m.onnx").exists()
    (tmp_path / "bad.json").write_text(json.dumps({"meshes": [MESH], "lights": [{"type": "laser"}]}))
    assert main(["export", str(tmp_path / "bad.json"), "-o", str(tmp_path / "bad.onnx")]) == 2
    assert main(["export", str(tmp_path / "scene.json"), "-o", str(tmp_path / "m.txt")]) == 2
    assert not (tmp_path / "bad.onnx").exists() and not (tmp_path / "m.txt").exists()
    assert not list(tmp_path.glob(".*partial*"))


def test_model_matches_phong_shading():
    scene = _scene()
    model = ShadingModel(scene_shading(scene))
    gbuffer = synthetic_gbuffer(2, 5, 6)
    torch.testing.assert_close(model(*model.example_inputs(gbuffer)), scene_shading(scene)(gbuffer))


def test_light_positions_keep_their_precision(tmp_path):
    """A float32 position needs no low-order term (an Add per component and light); a float64 one keeps it."""
    nodes = {}
    for position, float32_lights in (([1.0, 2.0, -4.5], True), ([0.1, 2.0, -4.5], False)):
        scene = _scene([{"type": "point", "position": position, "color": 1, "attenuation": [1, 0, 0.02]}])
        assert (scene_shading(scene).lights.point.position.dtype == torch.float32) == float32_lights
        assert scene.lights.point.position.dtype == torch.float64  # the scene's own lights untouched
        model = export_shading(scene, tmp_path / "m.onnx")
        nodes[float32_lights] = len(onnx.load(str(tmp_path / "m.onnx")).graph.node)
        gbuffer = synthetic_gbuffer(2, 6, 5, seed=3)
        near = torch.tensor(position).view(1, 3, 1, 1) + torch.tensor([0, 0, 1e-6]).view(1, 3, 1, 1)
        gbuffer = gbuffer.replace(position=torch.where(gbuffer.mask > 0, near.float(), 0.0))  # next to the light
        assert check_onnxruntime(tmp_path / "m.onnx", model, gbuffer) < 1e-4
    assert nodes[True] == nodes[False] - 3


@pytest.mark.parametrize("background", [(0.0, 0.0, 0.0), (0.1, 0.2, 0.3)], ids=["black", "coloured"])
def test_background_is_exact_over_garbage(full, two_sided, capfd, background):
    """Background pixels are the background exactly, whether they hold zeros (the arithmetic
    compositing) or NaN and infinities (the ``where`` the model falls back to); hit pixels
    are the same either way. The model survives ``onnx.compose``'s renaming, and
    onnxruntime loads it without a warning. (Black, the default: the module's one-sided
    model; coloured: its two-sided one.)"""
    (path, model), scene = (full, _scene()) if background == (0.0, 0.0, 0.0) else (two_sided[2:], two_sided[1])
    capfd.readouterr()  # from here on, only onnxruntime's loading and runs
    prefixed = onnx.compose.add_prefix(onnx.load(str(path)), "chained/")
    onnx.checker.check_model(prefixed)
    prefixed_session = onnxruntime.InferenceSession(prefixed.SerializeToString(), providers=["CPUExecutionProvider"])
    clean = synthetic_gbuffer(2, 9, 7, seed=11)
    hit = clean.mask > 0.5
    garbage = clean.replace(**{name: torch.where(hit, getattr(clean, name), value)
                               for name, value in (("position", float("inf")), ("normal", float("nan")),
                                                   ("kd", float("-inf")), ("shininess", float("nan")))})
    outputs = []
    for gbuffer in (clean, garbage):
        feeds = {n: t.numpy() for n, t in zip(model.input_names, model.example_inputs(gbuffer))}
        outputs.append(run_onnxruntime(path, feeds))
        (prefixed_rgb,) = prefixed_session.run(None, {f"chained/{n}": v for n, v in feeds.items()})
        np.testing.assert_array_equal(prefixed_rgb, outputs[-1])
    assert "onnxruntime" not in capfd.readouterr().err
    shape = outputs[0].shape
    background_pixels = np.broadcast_to(~hit.numpy(), shape)
    expected = np.broadcast_to(np.asarray(background, np.float32).reshape(1, 3, 1, 1), shape)[background_pixels]
    for rgb in outputs:
        assert np.isfinite(rgb).all()
        np.testing.assert_array_equal(rgb[background_pixels], expected)
    np.testing.assert_array_equal(outputs[0], outputs[1])
    torch.testing.assert_close(torch.from_numpy(outputs[0]), scene_shading(scene)(clean), rtol=1e-5, atol=1e-6)


def test_highlights_write_no_subnormal_numbers(tmp_path):
    """A highlight's tail, whose exact value lies below float32's smallest normal number, is
    written as a normal number: onnxruntime's Exp and each product after it take ~20x as long
    on subnormal (denormal) values. The image stays within 1e-4 of PyTorch's."""
    light = {"type": "point", "position": [1.0, 2.0, 3.0], "specular": 1.0}
    scene = _scene([light], {"primitive": "icosphere", "material": {"ks": 0.6, "shininess": 200}})
    model = export_shading(scene, tmp_path / "m.onnx")
    exact, rgb = (tp.sphere_gbuffer(height=40, width=40, ka=(0.0,) * 3, kd=(0.0,) * 3, ks=(0.6,) * 3, shininess=200.0,
                                    dtype=dtype) for dtype in (torch.float64, torch.float32))
    rgb = run_onnxruntime(tmp_path / "m.onnx", {n: t.float().numpy() for n, t in zip(model.input_names,
                                                                                     model.example_inputs(rgb))})
    exact = tp.relight(exact, scene.lights, compile=False).numpy()
    tiny = np.finfo(np.float32).tiny
    assert ((exact > 0) & (exact < tiny)).sum() > 100  # the tail is there to be written
    assert not ((rgb != 0) & (np.abs(rgb) < tiny)).any()
    np.testing.assert_allclose(rgb, exact, atol=1e-4, rtol=0)


def test_two_sided_models_flip_normals_that_face_away(full, two_sided):
    """Two-sided shading of normals turned away from the eye is the shading of the normals
    themselves (seen from outside, a closed sphere has none turned away, so flip them all),
    as PyTorch shades them; a one-sided model shades them differently."""
    _, gbuffer = tp.render_with_gbuffer(_scene(), shading="phong")
    flipped = gbuffer.replace(normal=-gbuffer.normal)
    images = {}
    for sides, (path, model) in (("two", two_sided[2:]), ("one", full)):
        for name, g in (("front", gbuffer), ("flipped", flipped)):
            inputs = {n: t.numpy() for n, t in zip(model.input_names, model.example_inputs(g))}
            images[sides, name] = run_onnxruntime(path, inputs)
    np.testing.assert_allclose(images["two", "flipped"], images["two", "front"], rtol=0, atol=1e-5)
    expected = scene_shading(two_sided[1])(gbuffer.to(dtype=torch.float32)).numpy()
    np.testing.assert_allclose(images["two", "front"], expected, rtol=0, atol=1e-5)
    assert np.abs(images["one", "flipped"] - images["one", "front"]).max() > 0.1
