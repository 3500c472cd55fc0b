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
    assert material == {"ka": [0.0] * 3, "kd": [1.0] * 3, "ks": [0.0] * 3, "shininess": 1.0, "ke": [0.0] * 3}
    assert minimal.convention == "lecture" and minimal.two_sided is False


IDENTITY = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
#: A minimal scene and the same with every default the scene-file page states written out.
MINIMAL = {"meshes": [{"primitive": "box"}], "lights": [{"type": "point", "position": [2, 2, 3], "color": 1}]}
SPELLED_OUT = {
    "image": {"width": 256, "height": 256, "background": [0, 0, 0]},
    "camera": {"eye": [0, 0, 3], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 45, "near": 0.01, "far": 100,
               "projection": "perspective"},
    "shading": "phong", "convention": "lecture", "two_sided": False, "specular_power": "exact", "antialias": False,
    "meshes": [{"primitive": "box", "transform": IDENTITY, "vertex_normals": "auto",
                "material": {"ka": [0, 0, 0], "kd": [1, 1, 1], "ks": [0, 0, 0], "shininess": 1, "ke": [0, 0, 0]}}],
    "lights": MINIMAL["lights"],
}


def assert_same_scene(a: tp.Scene, b: tp.Scene) -> None:
    for name in ("width", "height", "background", "shading", "convention", "two_sided", "specular_power", "antialias"):
        assert getattr(a, name) == getattr(b, name), name
    for name in ("view_from_world", "clip_from_view", "eye", "near", "far"):
        assert torch.equal(getattr(a.camera, name), getattr(b.camera, name)), name
    assert len(a.meshes) == len(b.meshes)
    for (mesh_a, material_a), (mesh_b, material_b) in zip(a.meshes, b.meshes):
        assert material_a == material_b
        for name in ("vertices", "faces", "vertex_normals"):
            assert torch.equal(getattr(mesh_a, name), getattr(mesh_b, name)), name
    assert all(torch.equal(x, y) for x, y in zip(a.lights.buffers(), b.lights.buffers()))


def test_every_stated_default_is_the_default():
    assert_same_scene(tp.load_scene(MINIMAL), tp.load_scene(SPELLED_OUT))
    assert tp.load_scene({"meshes": []}).lights.emitters() == []  # lights: [] by default
    orthographic = {"meshes": [{"primitive": "box"}], "camera": {"projection": "orthographic"}}
    assert_same_scene(tp.load_scene(orthographic),
                      tp.load_scene({**orthographic, "camera": {"projection": "orthographic", "ortho_height": 2}}))


def test_an_rgb_may_be_one_number():
    one = tp.load_scene(dict(MINIMAL, image={"background": 0.25}, meshes=[{"primitive": "box", "material": {
        "ka": 0.1, "kd": 0.5, "ks": 0.3}}]))
    three = tp.load_scene(dict(MINIMAL, image={"background": [0.25] * 3}, meshes=[{"primitive": "box", "material": {
        "ka": [0.1] * 3, "kd": [0.5] * 3, "ks": [0.3] * 3}}]))
    assert_same_scene(one, three)


#: Values at the edges of the stated ranges: each accepted, and a value just past it refused.
EDGES = [
    (("image", "width"), 1, 0, "image.width: must be >= 1"),
    (("image", "height"), 1, -1, "image.height: must be >= 1"),
    (("camera", "fov_y"), 179.9, 180, "camera.fov_y"),
    (("camera", "fov_y"), 1e-3, 0, "camera.fov_y"),
    (("camera", "near"), 1e-9, 0, "camera: need 0 < near < far"),
    (("camera", "far"), 0.0100001, 0.01, "camera: need 0 < near < far"),
    (("camera", "up"), [0, 1, 1e-3], [0, 0, 1], "camera: up is parallel to the viewing direction"),
    (("camera", "up"), [1e-9, 1, 0], [0, 0, 0], r"camera(.up|: up)"),
    (("camera", "eye"), [0, 0, 1e-9], [0, 0, 0], "camera: eye and target coincide"),
    (("camera", "ortho_height"), 1e-6, 0, "camera.ortho_height"),
    (("camera", "projection"), "orthographic", "fisheye", "camera.projection: must be one of"),
    (("meshes", 0, "material", "ka"), 1, 1.0001, r"meshes\[0\].material.ka: coefficients must be in"),
    (("meshes", 0, "material", "kd"), 0, -1e-9, r"meshes\[0\].material.kd"),
    (("meshes", 0, "material", "ks"), [1, 0, 1], [1, 0, 1.5], r"meshes\[0\].material.ks: coefficients must be in"),
    (("meshes", 0, "material", "shininess"), 0, -1e-9, r"meshes\[0\].material.shininess: must be >= 0"),
    (("meshes", 0, "material", "shininess"), 1e6, "glossy", r"meshes\[0\].material.shininess"),
]


@pytest.mark.parametrize("key, accepted, refused, message", EDGES, ids=lambda v: str(v) if isinstance(v, tuple) else None)
def test_the_edges_of_each_range(key, accepted, refused, message):
    def scene_with(value):
        document = copy.deepcopy(SCENE)
        if key[0] == "camera" and key[1] == "ortho_height":
            document["camera"]["projection"] = "orthographic"
        inner = document
        for part in key[:-1]:
            inner = inner[part]
        inner[key[-1]] = value
        return document

    tp.load_scene(scene_with(accepted))
    with pytest.raises(tp.InputError, match=message):
        tp.load_scene(scene_with(refused))


@pytest.mark.parametrize("text", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_every_number_must_be_finite(text, tmp_path):
    for where, document in (("image.background", '{"image": {"background": [X, 0, 0]}, "meshes": []}'),
                            ("camera.eye", '{"camera": {"eye": [0, X, 3]}, "meshes": []}'),
                            (r"meshes\[0\].material.kd", '{"meshes": [{"primitive": "box", "material": {"kd": X}}]}'),
                            (r"lights\[0\].position", '{"meshes": [], "lights": [{"type": "point", "position": '
                                                       '[X, 0, 0], "color": 1}]}')):
        (tmp_path / "s.json").write_text(document.replace("X", text))
        with pytest.raises(tp.InputError, match=where):
            tp.load_scene(tmp_path / "s.json")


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
