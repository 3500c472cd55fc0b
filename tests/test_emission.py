"""The emission term ``ke``: added as it is, unlit and unattenuated, in every shading mode,
the G-buffer stage and the ONNX model; read from scene files, G-buffer files and mesh
files (MTL ``Ke``/``map_Ke``, glTF ``emissiveFactor``/``emissiveTexture``); and no work
for a scene without it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

import torchphong as tp
from torchphong._checks import DamagedFile, InputError
from torchphong.cli import main
from torchphong.export.export_shading import export_shading, run_onnxruntime, scene_shading
from torchphong.relight import drop_absent_terms

from . import reference
from .conftest import gbuffer_from_arrays, random_gbuffer_arrays, random_lights_json
from .test_assets import HEAD_ON, scene_file, srgb_to_linear, write_quad

KE = [0.25, 0.0, 1.75]  # an emission may exceed 1
SPHERE = {"primitive": "icosphere", "subdivisions": 2}
FAR_LIGHT = [{"type": "point", "position": [2.0, 2.0, 3.0], "color": 1.0}]


def sphere_scene(material: dict, lights: list, **options) -> tp.Scene:
    return tp.load_scene({"image": {"width": 20, "height": 16, "background": [0.1, 0.2, 0.3]},
                          "meshes": [dict(SPHERE, material=material)], "lights": lights, **options})


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
@pytest.mark.parametrize("convention", ["lecture", "opengl"])
def test_emission_is_added_unlit_and_unattenuated_in_every_mode(shading, convention):
    material = {"ka": 0.2, "kd": [0.7, 0.5, 0.3], "ks": 0.4, "shininess": 12}
    lights = [{"type": "ambient", "color": 0.1}, *FAR_LIGHT]
    lit = tp.render(sphere_scene(material, lights, convention=convention), shading=shading, dtype=torch.float64)
    emitting = tp.render(sphere_scene(dict(material, ke=KE), lights, convention=convention), shading=shading,
                         dtype=torch.float64)
    alone, gbuffer = tp.render_with_gbuffer(sphere_scene({"kd": 0.0, "ke": KE}, [], convention=convention),
                                            shading=shading, dtype=torch.float64)
    hit = gbuffer.mask > 0.5
    assert 0 < int(hit.sum()) < hit.numel()
    expected = torch.where(hit, torch.tensor(KE, dtype=torch.float64).view(1, 3, 1, 1), alone)
    torch.testing.assert_close(alone, expected, rtol=0, atol=1e-12)  # no lights: the emission exactly
    torch.testing.assert_close(emitting - lit, torch.where(hit, expected, 0.0), rtol=0, atol=1e-12)


@pytest.mark.parametrize("convention", ["lecture", "opengl"])
def test_relight_matches_the_float64_reference(convention):
    rng = np.random.default_rng(7)
    arrays = random_gbuffer_arrays(rng, 9, 11)
    arrays["ke"] = (rng.uniform(0, 3, (9, 11, 3)) * arrays["mask"]).astype(np.float32)
    lights = random_lights_json(rng)
    got = tp.relight(gbuffer_from_arrays(arrays, torch.float64), tp.parse_lights(lights, convention=convention,
                                                                                 dtype=torch.float64),
                     convention=convention)
    expected = reference.shade_gbuffer(arrays, lights, convention=convention)
    np.testing.assert_allclose(got[0].permute(1, 2, 0).numpy(), expected, rtol=1e-10, atol=1e-12)


def test_gradients_reach_the_emission():
    gbuffer = tp.sphere_gbuffer(height=5, width=6, kd=(0.5, 0.5, 0.5), ke=(0.1, 0.2, 0.3))
    ke = gbuffer.ke.clone().requires_grad_(True)
    lights = tp.load_lights(FAR_LIGHT, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda ke: tp.relight(gbuffer.replace(ke=ke), lights), (ke,))


def test_a_scene_without_emission_reads_and_computes_none():
    scene = sphere_scene({"kd": 0.5}, FAR_LIGHT)
    image, gbuffer = tp.render_with_gbuffer(scene)
    assert gbuffer.ke is None  # render --gbuffer writes no ke
    assert "ke" not in scene_shading(scene).requires  # nor does the model take one
    assert scene_shading(sphere_scene({"kd": 0.5, "ke": KE}, FAR_LIGHT)).requires[-1] == "ke"
    # A G-buffer whose emission is 0 everywhere is shaded as one without (and equally).
    zero = gbuffer.replace(ke=torch.zeros_like(gbuffer.normal))
    assert drop_absent_terms(zero).ke is None
    torch.testing.assert_close(tp.relight(zero, scene.lights), tp.relight(gbuffer, scene.lights), rtol=0, atol=0)


def test_scene_material_ke_is_checked():
    assert sphere_scene({"ke": 2.5}, []).meshes[0][1]["ke"] == [2.5, 2.5, 2.5]
    assert sphere_scene({}, []).meshes[0][1]["ke"] == [0.0, 0.0, 0.0]
    for bad, says in (([-0.1, 0, 0], "ke"), ([1, 2], "ke"), ("bright", "ke"), (float("nan"), "ke")):
        with pytest.raises(InputError, match=says):
            sphere_scene({"ke": bad}, [])


def test_render_gbuffer_relight_and_onnx_agree_with_emission(tmp_path):
    """The CLI's G-buffer holds ke; relighting it and the exported model (which takes ke)
    reproduce the rendered image."""
    document = {"image": {"width": 24, "height": 20}, "meshes": [dict(SPHERE, material={
        "kd": [0.6, 0.5, 0.4], "ks": 0.3, "shininess": 10, "ke": KE})], "lights": FAR_LIGHT}
    (tmp_path / "scene.json").write_text(json.dumps(document))
    assert main(["render", str(tmp_path / "scene.json"), "-o", str(tmp_path / "image.npy"), "--shading", "phong",
                 "--gbuffer", str(tmp_path / "g.npz")]) == 0
    image = np.load(tmp_path / "image.npy")
    with np.load(tmp_path / "g.npz") as arrays:
        assert arrays["ke"].shape == (20, 24, 3) and arrays["ke"].dtype == np.float32
        fields = {name: arrays[name] for name in arrays.files}
    np.testing.assert_allclose(reference.shade_gbuffer(fields, FAR_LIGHT), image, rtol=0, atol=1e-5)
    assert main(["relight", str(tmp_path / "g.npz"), "--lights", str(tmp_path / "scene.json"), "-o",
                 str(tmp_path / "out"), "--format", "npy"]) == 0
    np.testing.assert_allclose(np.load(tmp_path / "out" / "g.npy"), image, rtol=0, atol=1e-6)
    model = export_shading(tp.load_scene(tmp_path / "scene.json"), tmp_path / "shade.onnx")
    assert "ke" in model.input_names
    inputs = {name: (fields[name] if name == "eye" else fields[name].transpose(2, 0, 1))[None].astype(np.float32)
              for name in model.input_names}
    rgb = run_onnxruntime(tmp_path / "shade.onnx", inputs)[0].transpose(1, 2, 0)
    np.testing.assert_allclose(rgb, image, rtol=0, atol=1e-4)


def test_gbuffer_files_keep_ke_and_refuse_a_damaged_one(tmp_path):
    gbuffer = tp.sphere_gbuffer(height=6, width=7, ke=(0.5, 1.5, 0.0), dtype=torch.float32)
    gbuffer.save(tmp_path / "g.npz")
    again = tp.load_gbuffer(tmp_path / "g.npz")
    torch.testing.assert_close(again.ke, gbuffer.ke, rtol=0, atol=0)
    assert tp.load_gbuffer(tmp_path / "g.npz", fields=["normal"]).ke is None  # read only when asked
    hit = gbuffer.mask[0, 0].nonzero()[0].tolist()
    for bad, says in ((-1.0, "negative 'ke'"), (float("nan"), "non-finite 'ke'")):
        ke = gbuffer.ke.clone()
        ke[0, 1, hit[0], hit[1]] = bad
        gbuffer.replace(ke=ke).save(tmp_path / "bad.npz")
        with pytest.raises(DamagedFile, match=says):
            tp.load_gbuffer(tmp_path / "bad.npz")


def test_a_relight_batch_may_mix_frames_with_and_without_emission(tmp_path):
    lights = tp.load_lights(FAR_LIGHT)
    plain = tp.sphere_gbuffer(height=6, width=7, kd=(0.5, 0.5, 0.5), dtype=torch.float32)
    emitting = tp.sphere_gbuffer(height=6, width=7, kd=(0.5, 0.5, 0.5), ke=KE, dtype=torch.float32)
    plain.save(tmp_path / "a.npz")
    emitting.save(tmp_path / "b.npz")
    (tmp_path / "lights.json").write_text(json.dumps(FAR_LIGHT))
    assert main(["relight", str(tmp_path / "a.npz"), str(tmp_path / "b.npz"), "--lights",
                 str(tmp_path / "lights.json"), "-o", str(tmp_path / "out"), "--format", "npy",
                 "--batch-size", "2"]) == 0
    for name, gbuffer in (("a", plain), ("b", emitting)):
        expected = tp.relight(gbuffer, lights)[0].permute(1, 2, 0).numpy()
        np.testing.assert_allclose(np.load(tmp_path / "out" / f"{name}.npy"), expected, rtol=0, atol=1e-6)


UNIFORM = np.full((2, 2, 3), (200, 90, 30), np.uint8)  # one sRGB colour: no filtering to model


@pytest.mark.parametrize("shading", ["phong", "gouraud", "flat"])
def test_mtl_ke_and_map_ke(tmp_path, shading):
    """``Ke`` times ``map_Ke``, unlit, equals ``Kd`` times ``map_Kd`` under a head-on unit light."""
    write_quad(tmp_path, "newmtl mat\nKd 0 0 0\nKe 0.5 2 1\nmap_Ke tex.png\n", UNIFORM)
    emitted = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}], lights=[])), shading=shading)
    expected = srgb_to_linear(UNIFORM[0, 0]) * [0.5, 2.0, 1.0]
    np.testing.assert_allclose(emitted[0].permute(1, 2, 0).numpy(), np.broadcast_to(expected, (4, 4, 3)),
                               rtol=1e-6, atol=1e-6)
    write_quad(tmp_path, "newmtl mat\nKd 0.5 1 1\nmap_Kd tex.png\n")
    lit = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}])), shading=shading)
    write_quad(tmp_path, "newmtl mat\nKd 0 0 0\nKe 0.5 1 1\nmap_Ke tex.png\n")
    glowing = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}], lights=[])), shading=shading)
    torch.testing.assert_close(glowing, lit, rtol=0, atol=1e-6)


def _emissive_quad(tmp_path, **material) -> str:
    write_quad(tmp_path, "newmtl mat\nKd 1 1 1\n", UNIFORM)
    mesh = trimesh.load(tmp_path / "quad.obj", process=False)
    pbr = trimesh.visual.material.PBRMaterial(baseColorFactor=[0, 0, 0, 255], **material)
    mesh.visual = trimesh.visual.TextureVisuals(uv=mesh.visual.uv, material=pbr)
    mesh.export(tmp_path / "quad.glb")
    return scene_file(tmp_path, [{"path": "quad.glb"}], lights=HEAD_ON)


def test_gltf_emissive_factor_times_texture(tmp_path):
    texture = Image.fromarray(UNIFORM)
    scene = tp.load_scene(_emissive_quad(tmp_path, emissiveFactor=[1.0, 0.5, 0.25], emissiveTexture=texture))
    assert scene.meshes[0][0].material["ke"] == [1.0, 0.5, 0.25]
    image = tp.render(scene)[0].permute(1, 2, 0).numpy()
    expected = srgb_to_linear(UNIFORM[0, 0]) * [1.0, 0.5, 0.25]
    np.testing.assert_allclose(image, np.broadcast_to(expected, (4, 4, 3)), rtol=1e-6, atol=1e-6)


def test_gltf_emissive_texture_without_a_factor_emits_nothing(tmp_path):
    scene = tp.load_scene(_emissive_quad(tmp_path, emissiveTexture=Image.fromarray(UNIFORM)))
    assert "ke" not in scene.meshes[0][0].material
    assert float(tp.render(scene).abs().max()) == 0.0  # black base colour, no emission


def test_a_scene_overrides_a_files_emission(tmp_path):
    assert float(tp.render(tp.load_scene(_emissive_quad(tmp_path, emissiveFactor=[1.0, 0.5, 0.25]))).min()) > 0
    overridden = scene_file(tmp_path, [{"path": "quad.glb", "material": {"ke": 0}}], lights=HEAD_ON)
    assert float(tp.render(tp.load_scene(overridden)).abs().max()) == 0.0
