"""The scene file: defaults, primitives and files, and a clear error for every bad key."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import torch
import trimesh

import torchphong as tp

SCENE = {
    "image": {"width": 32, "height": 24, "background": [0.1, 0.2, 0.3]},
    "camera": {"eye": [0, 0, 3], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 45.0, "near": 0.01, "far": 100.0},
    "shading": "phong",
    "meshes": [{"primitive": "icosphere", "subdivisions": 2, "radius": 1.0,
                "material": {"ka": 0.1, "kd": [0.8, 0.8, 0.8], "ks": [0.5, 0.5, 0.5], "shininess": 32}}],
    "lights": [{"type": "ambient", "color": 0.05}, {"type": "point", "position": [2, 2, 3], "color": 1}],
}


def test_example_scene_and_defaults(tmp_path):
    scene = tp.load_scene("examples/scene.json")
    assert scene.width == 320 and scene.height == 240 and scene.shading == "phong" and len(scene.meshes) == 3
    minimal = tp.load_scene({"meshes": [{"primitive": "box"}]})
    assert (minimal.width, minimal.height, minimal.background) == (256, 256, (0.0, 0.0, 0.0))
    mesh, material = minimal.meshes[0]
    assert material == {"ka": [0.0] * 3, "kd": [1.0] * 3, "ks": [0.0] * 3, "shininess": 1.0}
    assert minimal.convention == "lecture" and minimal.two_sided is False


def test_mesh_path_relative_to_scene(tmp_path):
    (tmp_path / "models").mkdir()
    trimesh.creation.icosphere(subdivisions=1).export(tmp_path / "models" / "ball.obj")
    scene = dict(SCENE, meshes=[{"path": "models/ball.obj", "material": {"kd": [0.7, 0.2, 0.2]}}])
    (tmp_path / "scene.json").write_text(json.dumps(scene))
    loaded = tp.load_scene(tmp_path / "scene.json")
    assert len(loaded.meshes[0][0].faces) == 80


def _broken(change):
    scene = copy.deepcopy(SCENE)
    change(scene)
    return scene


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda s: s.update(colour=1), r"scene: unknown key 'colour'"),
        (lambda s: s.pop("meshes"), r"scene: missing key 'meshes'"),
        (lambda s: s["image"].update(width=0), r"image.width: must be >= 1"),
        (lambda s: s["image"].update(height=2.5), r"image.height: expected an integer"),
        (lambda s: s["image"].update(background=[0, 0]), r"image.background: expected a list of 3 numbers"),
        (lambda s: s["camera"].update(fov_y=180), r"camera.fov_y"),
        (lambda s: s["camera"].update(near=5, far=1), r"camera: need 0 < near < far"),
        (lambda s: s["camera"].update(eye=[0, 0, 0], target=[0, 0, 0]), r"camera: eye and target coincide"),
        (lambda s: s["camera"].update(lens=50), r"camera: unknown key 'lens'"),
        (lambda s: s.update(shading="toon"), r"shading: must be one of"),
        (lambda s: s.update(convention="directx"), r"convention: must be one of"),
        (lambda s: s.update(two_sided="yes"), r"two_sided: expected true or false"),
        (lambda s: s.update(specular_power="fastest"), r"specular_power: must be one of 'exact', 'schlick'"),
        (lambda s: s["meshes"][0].update(primitive="teapot"), r"meshes\[0\].primitive: unknown primitive 'teapot'"),
        (lambda s: s["meshes"][0].update(radius_x=2), r"meshes\[0\]: unknown key 'radius_x'"),
        (lambda s: s["meshes"][0].update(subdivisions="many"), r"meshes\[0\]: trimesh.creation.icosphere"),
        (lambda s: s["meshes"][0]["material"].update(kd=[1, 2, 0]), r"meshes\[0\].material.kd: coefficients must be in"),
        (lambda s: s["meshes"][0]["material"].update(ks=-0.5), r"meshes\[0\].material.ks: must be >= 0"),
        (lambda s: s["meshes"][0]["material"].update(gloss=1), r"meshes\[0\].material: unknown key 'gloss'"),
        (lambda s: s["meshes"][0].update(transform=[[1, 0, 0], [0, 1, 0]]), r"meshes\[0\].transform: expected a 4x4"),
        (lambda s: s["meshes"][0].update(vertex_normals="smooth"), r"meshes\[0\].vertex_normals: must be one of"),
        (lambda s: s["meshes"][0].update(path="x.obj"), r"meshes\[0\]: give exactly one of 'path' and 'primitive'"),
        (lambda s: s.update(meshes=[{"path": "missing.obj"}]), r"meshes\[0\].path: mesh file .*missing.obj does not exist"),
        (lambda s: s.update(meshes={}), r"meshes: expected a list of meshes, got an object"),
        (lambda s: s["lights"].append({"type": "point"}), r"lights\[2\]: missing key 'position'"),
    ],
)
def test_raises_naming_the_key(change, message):
    with pytest.raises(ValueError, match=message):
        tp.load_scene(_broken(change))


def test_unreadable_scene_file(tmp_path):
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="bad.json: cannot read scene JSON"):
        tp.load_scene(tmp_path / "bad.json")
    (tmp_path / "worse.json").write_text(json.dumps(dict(SCENE, shading=3)))
    with pytest.raises(ValueError, match="worse.json: shading"):
        tp.load_scene(tmp_path / "worse.json")


def test_corrupt_mesh_file(tmp_path):
    (tmp_path / "broken.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    (tmp_path / "scene.json").write_text(json.dumps(dict(SCENE, meshes=[{"path": "broken.ply"}])))
    with pytest.raises(ValueError, match=r"meshes\[0\].path.*broken.ply"):
        tp.load_scene(tmp_path / "scene.json")


def test_transform_is_row_major_on_column_vectors():
    scene = tp.load_scene(_broken(lambda s: s["meshes"][0].update(
        transform=[[1, 0, 0, 5], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])))
    assert np.isclose(scene.meshes[0][0].vertices[:, 0].mean().item(), 5.0)


def test_empty_scene_renders_its_background():
    scene = tp.load_scene({"image": {"width": 5, "height": 4, "background": [0.25, 0.5, 1.0]}, "meshes": []})
    for mode in ("flat", "gouraud", "phong"):
        image = tp.render(scene, shading=mode)
        assert (image == torch.tensor([0.25, 0.5, 1.0]).view(1, 3, 1, 1)).all()
