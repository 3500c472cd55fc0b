"""Rendering scenes: the three modes, the analytic sphere, the G-buffer, and ``torchphong render``."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import torch

import torchphong as tp
from torchphong.cli import main

from .test_scene import SCENE


def _scene(**changes):
    scene = copy.deepcopy(SCENE)
    scene.update(changes)
    return tp.load_scene(scene)


def test_modes_agree_on_a_planar_triangle_under_a_directional_light(tmp_path):
    """Diffuse light from a distant source is constant over a plane: all three modes agree."""
    (tmp_path / "triangle.obj").write_text("v -1.5 -1 0\nv 1.5 -1 0.5\nv 0 1.2 -0.3\nf 1 2 3\n")
    triangle = {"path": str(tmp_path / "triangle.obj"), "material": {"kd": [0.6, 0.5, 0.4]}}
    lights = [{"type": "directional", "direction": [0.3, -0.2, -1.0], "diffuse": [1, 0.8, 0.6]}]
    scene = _scene(meshes=[triangle], lights=lights)
    images = [tp.render(scene, shading=mode, dtype=torch.float64) for mode in ("flat", "gouraud", "phong")]
    torch.testing.assert_close(images[0], images[1])
    torch.testing.assert_close(images[0], images[2])


def test_render_shapes_dtypes_and_background():
    scene = _scene()
    for mode in ("flat", "gouraud", "phong"):
        image = tp.render(scene, shading=mode)
        assert image.shape == (1, 3, 24, 32) and image.dtype == torch.float32
        corner = image[0, :, 0, 0]
        assert corner.tolist() == pytest.approx([0.1, 0.2, 0.3]) and (corner == torch.tensor([0.1, 0.2, 0.3])).all()
    assert tp.render(scene, dtype=torch.float64).dtype == torch.float64


def _sphere_error(subdivisions: int, shading: str) -> float:
    """Max error over interior pixels against the exact sphere (ray-sphere G-buffer) shaded in float64."""
    lights = [{"type": "point", "position": [2, 2, 3], "color": 1, "attenuation": [1, 0, 0]}]
    material = {"kd": [0.8, 0.8, 0.8], "ks": [0.5, 0.5, 0.5], "shininess": 16}
    mesh = {"primitive": "icosphere", "subdivisions": subdivisions, "radius": 1.0, "material": material}
    scene = _scene(meshes=[mesh], lights=lights, image={"width": 64, "height": 64})
    image = tp.render(scene, shading=shading, dtype=torch.float64)
    exact = tp.sphere_gbuffer(height=64, width=64, kd=(0.8,) * 3, ks=(0.5,) * 3, shininess=16.0)
    truth = tp.relight(exact, tp.load_lights(lights))
    interior = torch.nn.functional.max_pool2d(1 - exact.mask, 5, stride=1, padding=2) == 0  # 2 px from the rim
    return (image - truth).abs().amax(dim=1, keepdim=True)[interior].max().item()


def test_tessellated_sphere_converges_to_the_exact_one():
    """Finer tessellation approaches the analytic sphere; Phong beats Gouraud beats flat.

    Phong's error halves per subdivision (first order): the lecture's vertex normals, plain
    averages of face normals, are first-order accurate on an irregular mesh (measured here:
    0.026, 0.015, 0.0067, 0.0033, 0.0016 for subdivisions 2 to 6).
    """
    phong = [_sphere_error(s, "phong") for s in (2, 4)]
    assert phong[1] < phong[0] / 3 and phong[1] < 1e-2
    assert _sphere_error(4, "phong") < _sphere_error(4, "gouraud") < _sphere_error(4, "flat")


def test_gbuffer_relight_reproduces_the_phong_image():
    scene = _scene(two_sided=True, convention="opengl")
    image, gbuffer = tp.render_with_gbuffer(scene, shading="phong")
    torch.testing.assert_close(tp.render(scene), image)
    relit = tp.relight(gbuffer, scene.lights, convention="opengl", two_sided=True, background=scene.background)
    torch.testing.assert_close(relit, image, rtol=0, atol=1e-6)
    assert set(gbuffer.fields()) == {"position", "normal", "ka", "kd", "ks", "shininess", "mask", "depth",
                                     "face_id", "bary", "eye"}
    hit = gbuffer.mask > 0
    assert ((gbuffer.face_id >= 0) == hit).all()
    torch.testing.assert_close(gbuffer.normal.norm(dim=1, keepdim=True)[hit], torch.ones_like(gbuffer.depth[hit]))


def test_cli_render_writes_image_and_gbuffer(tmp_path):
    (tmp_path / "scene.json").write_text(json.dumps(SCENE))
    assert main(["render", str(tmp_path / "scene.json"), "-o", str(tmp_path / "out.npy"),
                 "--gbuffer", str(tmp_path / "g.npz")]) == 0
    image = np.load(tmp_path / "out.npy")
    assert image.shape == (24, 32, 3) and image.dtype == np.float32
    np.testing.assert_allclose(image, tp.render(tp.load_scene(tmp_path / "scene.json"))[0].permute(1, 2, 0).numpy())
    gbuffer = tp.load_gbuffer(tmp_path / "g.npz")
    with np.load(tmp_path / "g.npz") as arrays:
        assert arrays["face_id"].dtype == np.int64 and arrays["eye"].shape == (3,) and "bary" in arrays
    relit = tp.relight(gbuffer, tp.load_scene(tmp_path / "scene.json").lights, background=(0.1, 0.2, 0.3))
    np.testing.assert_allclose(relit[0].permute(1, 2, 0).numpy(), image, atol=1e-6)
    for mode in ("flat", "gouraud"):
        assert main(["render", str(tmp_path / "scene.json"), "-o", str(tmp_path / f"{mode}.png"),
                     "--shading", mode]) == 0
    assert not list(tmp_path.glob(".*partial*"))


def test_cli_render_bad_input_writes_nothing(tmp_path, capsys):
    bad = dict(SCENE, meshes=[{"primitive": "icosphere", "radius": "large"}])
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    (tmp_path / "good.json").write_text(json.dumps(SCENE))
    cases = [
        (["render", str(tmp_path / "bad.json"), "-o", str(tmp_path / "a.png"), "--gbuffer", str(tmp_path / "a.npz")],
         "meshes[0]"),
        (["render", str(tmp_path / "missing.json"), "-o", str(tmp_path / "a.png")], "missing.json"),
        (["render", str(tmp_path / "good.json"), "-o", str(tmp_path / "a.jpg")], "unknown image format"),
        (["render", str(tmp_path / "good.json"), "-o", str(tmp_path / "a.png"), "--gbuffer", str(tmp_path / "a.txt")],
         "--gbuffer"),
    ]
    for args, needle in cases:
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json", "good.json"]


def test_supersampling_is_a_box_filter_of_a_finer_render():
    scene = _scene()
    fine = tp.load_scene(dict(copy.deepcopy(SCENE), image={"width": 64, "height": 48, "background": [0.1, 0.2, 0.3]}))
    expected = torch.nn.functional.avg_pool2d(tp.render(fine), 2)
    torch.testing.assert_close(tp.render(scene, samples_per_pixel=4), expected)
    with pytest.raises(ValueError, match="must be a square"):
        tp.render(scene, samples_per_pixel=3)


def test_phong_render_reads_no_maps_for_terms_no_mesh_has():
    """A diffuse-only scene under a specular light: the stage needs no ks, shininess or eye."""
    scene = _scene(meshes=[{"primitive": "icosphere", "material": {"kd": 0.7}}],
                   lights=[{"type": "point", "position": [2, 2, 3], "color": 1}])
    renderer = tp.renderer.Renderer(scene.lights)
    meshes = tp.mesh.MeshBatch.pack([scene.meshes])
    assert renderer.shading.specialized(material_terms=meshes.material_terms).requires == ("position", "normal", "mask", "kd")
    image, gbuffer = tp.render_with_gbuffer(scene)
    torch.testing.assert_close(image, tp.relight(gbuffer, scene.lights, background=scene.background))


def test_flat_shading_evaluates_each_triangle_at_its_centroid(tmp_path):
    """Under a point light, with a highlight and per-vertex colours, each flat triangle is
    the float64 reference at its centroid, with its geometric normal and the mean of its
    corners' colours (none of which the corners themselves give)."""
    from . import reference

    colours = np.array([[51, 102, 204], [204, 51, 102], [102, 204, 51]]) / 255.0  # exact in 8 bits
    corners = np.array([[-1.5, -1.0, 0.0], [1.5, -1.0, 0.5], [0.0, 1.2, -0.3]])
    (tmp_path / "triangle.obj").write_text("".join(f"v {' '.join(map(str, p))} {' '.join(map(str, c))}\n"
                                                   for p, c in zip(corners, colours)) + "f 1 2 3\n")
    lights = [{"type": "point", "position": [0.8, 0.5, 1.2], "color": 2.0}]
    scene = _scene(meshes=[{"path": str(tmp_path / "triangle.obj"), "material": {"ks": 0.5, "shininess": 8}}],
                   lights=lights)
    image, gbuffer = tp.render_with_gbuffer(scene, shading="flat", dtype=torch.float64)
    normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
    expected = reference.shade(corners.mean(axis=0)[None], (normal / np.linalg.norm(normal))[None],
                               np.array(SCENE["camera"]["eye"], np.float64), np.zeros((1, 3)),
                               colours.mean(axis=0)[None], np.full((1, 3), 0.5), np.array([8.0]), lights)[0]
    hit = gbuffer.mask[0, 0] > 0.5
    assert hit.sum() > 20
    torch.testing.assert_close(image[0].permute(1, 2, 0)[hit], torch.from_numpy(expected).expand(int(hit.sum()), 3),
                               rtol=1e-9, atol=1e-12)
