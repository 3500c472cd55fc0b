"""Real assets: mesh files with their own materials and textures, scenes of several meshes,
and the awkward meshes real files hold (degenerate faces, duplicate vertices, open
boundaries, inconsistent winding).

Textured quads fill an orthographic view, lit head-on by a unit directional light, so a
pixel's value is its texture's value there; the expected values come from the sRGB
formula and bilinear weights written out here.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

import torchphong as tp
from torchphong.cli import main
from torchphong.mesh import MeshBatch, average_vertex_normals, load_mesh_file
from torchphong.textures import sample

#: Texel rows top to bottom (v = 1 at the top), 8-bit sRGB.
TEXELS = np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], np.uint8)
QUAD_OBJ = """mtllib quad.mtl
v -1 -1 0
v 1 -1 0
v 1 1 0
v -1 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
usemtl mat
f 1/1 2/2 3/3
f 1/1 3/3 4/4
"""
HEAD_ON = [{"type": "directional", "direction": [0, 0, -1], "diffuse": 1}]


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def write_quad(folder, mtl: str, texels: np.ndarray = TEXELS) -> None:
    Image.fromarray(texels).save(folder / "tex.png")
    (folder / "quad.obj").write_text(QUAD_OBJ)
    (folder / "quad.mtl").write_text(mtl)


def scene_file(folder, meshes, size=4, lights=HEAD_ON, **extra) -> str:
    document = {"image": {"width": size, "height": size},
                "camera": {"eye": [0, 0, 3], "projection": "orthographic", "ortho_height": 2.0},
                "meshes": meshes, "lights": lights, **extra}
    (folder / "scene.json").write_text(json.dumps(document))
    return str(folder / "scene.json")


@pytest.mark.parametrize("shading", ["phong", "gouraud", "flat"])
def test_obj_texture_times_the_mtl_factor(tmp_path, shading):
    write_quad(tmp_path, "newmtl mat\nKd 0.5 1 1\nmap_Kd tex.png\n")
    image = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}])), shading=shading)[0]
    linear = srgb_to_linear(TEXELS) * [0.5, 1.0, 1.0]  # factor times texture
    # Pixel centres of a 4x4 image at uv = (2i + 1) / 8: the corner pixels sit a quarter
    # texel from the texture's border, where GL_REPEAT blends with the opposite side.
    def expected(u, v):
        x, y = u * 2 - 0.5, (1 - v) * 2 - 0.5  # texel coordinates, centres at integers
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        at = lambda i, j: linear[j % 2, i % 2]  # noqa: E731
        return ((1 - fx) * (1 - fy) * at(x0, y0) + fx * (1 - fy) * at(x0 + 1, y0)
                + (1 - fx) * fy * at(x0, y0 + 1) + fx * fy * at(x0 + 1, y0 + 1))
    for row in range(4):
        for col in range(4):
            u, v = (2 * col + 1) / 8, 1 - (2 * row + 1) / 8
            np.testing.assert_allclose(image[:, row, col].numpy(), expected(u, v), atol=2e-6)


def test_sample_is_bilinear_and_repeats():
    texture = torch.rand(3, 5, 7, dtype=torch.float64)
    uv = torch.rand(50, 2, dtype=torch.float64)
    np.testing.assert_allclose(sample(texture, uv + torch.tensor([2.0, -3.0], dtype=torch.float64)),
                               sample(texture, uv), atol=1e-12)
    # At texel centres, the texel itself.
    i, j = torch.meshgrid(torch.arange(7.0, dtype=torch.float64), torch.arange(5.0, dtype=torch.float64), indexing="xy")
    centres = torch.stack([(i.flatten() + 0.5) / 7, 1 - (j.flatten() + 0.5) / 5], dim=1).to(torch.float64)
    np.testing.assert_allclose(sample(texture, centres), texture[:, j.flatten().long(), i.flatten().long()], atol=1e-12)
    texture.requires_grad_()
    sample(texture, uv).sum().backward()
    assert torch.isfinite(texture.grad).all() and texture.grad.sum().item() == pytest.approx(150.0)


def test_sampling_is_differentiable_in_the_uvs_and_a_float_texture(tmp_path):
    """Against central finite differences (away from texel centres, where bilinear sampling
    has its kinks), and through a render to a mesh's UVs."""
    texture = torch.rand(3, 4, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    uv = torch.rand(20, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    assert torch.autograd.gradcheck(sample, (texture.requires_grad_(), uv.requires_grad_()))
    write_quad(tmp_path, "newmtl mat\nKd 1 1 1\nmap_Kd tex.png\n")
    scene = tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}], size=8))
    mesh, material = scene.meshes[0]
    learned = mesh.uv.clone().requires_grad_()
    batch = MeshBatch.pack([[(dataclasses.replace(mesh, uv=learned), material)]])
    image = tp.renderer.Renderer(scene.lights)(batch, scene.camera, 8, 8)
    (image * torch.rand_like(image)).sum().backward()
    assert torch.isfinite(learned.grad).all() and learned.grad.abs().sum() > 0


def test_mtl_values_are_defaults_the_scene_overrides(tmp_path):
    write_quad(tmp_path, "newmtl mat\nKa 0.1 0.2 0.3\nKd 0.25 0.5 0.75\nKs 0.4\nNs 77\n")
    loaded = tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}]))
    material = loaded.meshes[0][1]
    assert material == {"ka": [0.1, 0.2, 0.3], "kd": [0.25, 0.5, 0.75], "ks": [0.4] * 3, "shininess": 77.0,
                        "ke": [0.0] * 3}
    overridden = tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj", "material": {"kd": 1, "shininess": 5}}]))
    assert overridden.meshes[0][1] == {"ka": [0.1, 0.2, 0.3], "kd": [1.0] * 3, "ks": [0.4] * 3, "shininess": 5.0,
                                       "ke": [0.0] * 3}
    image = tp.render(loaded)[0, :, 1, 1]
    np.testing.assert_allclose(image.numpy(), [0.25, 0.5, 0.75], atol=1e-6)  # no ambient light, no highlight


def test_ks_texture_multiplies_the_highlight(tmp_path):
    Image.fromarray(np.full((2, 2, 3), 128, np.uint8)).save(tmp_path / "spec.png")
    write_quad(tmp_path, "newmtl mat\nKd 0 0 0\nKs 1 1 1\nNs 1\nmap_Ks spec.png\n")
    lights = [{"type": "directional", "direction": [0, 0, -1], "specular": 1}]
    image = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}], lights=lights)))[0]
    # The mirror direction is +z; the view vector points to the eye at (0, 0, 3): r.v = 3 / |eye - p|.
    centres = (np.arange(4) + 0.5) / 2 - 1
    x, y = np.meshgrid(centres, -centres)
    expected = srgb_to_linear(128) * 3 / np.sqrt(x**2 + y**2 + 9)
    np.testing.assert_allclose(image.numpy(), np.broadcast_to(expected, (3, 4, 4)), atol=1e-6)


def test_gltf_texture_and_factor_match_the_obj(tmp_path):
    write_quad(tmp_path, "newmtl mat\nKd 1 1 1\nmap_Kd tex.png\n")
    mesh = trimesh.load(tmp_path / "quad.obj", process=False)
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.open(tmp_path / "tex.png"),
                                                   baseColorFactor=[255, 255, 255, 255])
    mesh.visual = trimesh.visual.TextureVisuals(uv=mesh.visual.uv, material=material)
    mesh.export(tmp_path / "quad.glb")
    obj = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}])))
    glb = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "quad.glb"}])))
    torch.testing.assert_close(glb, obj, atol=1e-6, rtol=0)


def test_gltf_scene_graph_meshes_keep_their_transforms_and_materials(tmp_path):
    scene = trimesh.Scene()
    for x, color in ((-0.5, [255, 0, 0, 255]), (0.5, [0, 0, 255, 255])):
        box = trimesh.creation.box(extents=[0.8, 0.8, 0.8])
        box.visual = trimesh.visual.TextureVisuals(
            material=trimesh.visual.material.PBRMaterial(baseColorFactor=color))
        scene.add_geometry(box, transform=trimesh.transformations.translation_matrix([x, 0, 0]))
    scene.export(tmp_path / "two.glb")
    meshes = load_mesh_file(tmp_path / "two.glb")
    assert len(meshes) == 2 and sorted(round(float(m.vertices[:, 0].mean()), 6) for m in meshes) == [-0.5, 0.5]
    image = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "two.glb"}], size=8)), shading="flat")[0]
    left, right = image[:, 4, 1], image[:, 4, 6]
    np.testing.assert_allclose(left.numpy(), [1, 0, 0], atol=1e-6)  # front faces, head-on: kd
    np.testing.assert_allclose(right.numpy(), [0, 0, 1], atol=1e-6)


def test_scene_of_several_meshes_each_with_its_material_and_transform(tmp_path):
    def shifted(x):
        return [[1, 0, 0, x], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    meshes = [{"primitive": "box", "extents": [0.8, 0.8, 0.8], "transform": shifted(-0.5), "material": {"kd": [1, 0, 0]}},
              {"primitive": "icosphere", "radius": 0.4, "transform": shifted(0.5), "material": {"kd": [0, 1, 0]}}]
    image = tp.render(tp.load_scene(scene_file(tmp_path, meshes, size=8)), shading="flat")[0]
    np.testing.assert_allclose(image[:, 4, 1].numpy(), [1, 0, 0], atol=1e-6)  # the box's front face, head-on
    assert image[1, 4, 6] > 0.5 and image[0, 4, 6] == 0 and image[2, 4, 6] == 0  # the sphere: green only
    assert image[:, 0, 4].abs().max() == 0  # the background


def test_missing_texture_or_library_is_an_error_naming_it(tmp_path, capsys):
    write_quad(tmp_path, "newmtl mat\nmap_Kd nowhere.png\n")
    with pytest.raises(tp.InputError, match="nowhere.png"):
        tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}]))
    assert main(["render", str(tmp_path / "scene.json"), "-o", str(tmp_path / "out.png")]) == 2
    assert "nowhere.png" in capsys.readouterr().err and not (tmp_path / "out.png").exists()
    (tmp_path / "quad.mtl").unlink()
    with pytest.raises(tp.InputError, match="quad.mtl"):
        tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}]))
    (tmp_path / "quad.mtl").write_text("newmtl mat\nmap_Kd tex.png\n")
    (tmp_path / "tex.png").write_bytes(b"not a png")
    with pytest.raises(tp.InputError, match="tex.png"):
        tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}]))
    gltf = {"asset": {"version": "2.0"}, "buffers": [{"uri": "gone.bin", "byteLength": 4}]}
    (tmp_path / "m.gltf").write_text(json.dumps(gltf))
    with pytest.raises(tp.InputError, match="gone.bin"):
        tp.load_scene(scene_file(tmp_path, [{"path": "m.gltf"}]))


def test_awkward_meshes_render_like_clean_ones(tmp_path):
    """A sphere written with every vertex duplicated per face, a zero-area face, a face
    wound backwards, renders like the clean sphere (Phong and Gouraud)."""
    clean = trimesh.creation.icosphere(subdivisions=2)
    faces = clean.faces.copy()
    faces[::7] = faces[::7, ::-1]  # inconsistent winding
    soup = clean.vertices[faces].reshape(-1, 3)  # duplicated vertices: three per face
    soup_faces = np.arange(len(soup)).reshape(-1, 3)
    soup = np.vstack([soup, soup[:1]])
    soup_faces = np.vstack([soup_faces, [[0, 1, len(soup) - 1]]])  # a zero-area face (two corners equal)
    clean.export(tmp_path / "clean.obj")
    trimesh.Trimesh(soup, soup_faces, process=False).export(tmp_path / "awkward.obj")
    lights = [{"type": "point", "position": [2, 2, 3], "color": 1}]
    for shading in ("phong", "gouraud"):
        images = [tp.render(tp.load_scene(scene_file(tmp_path, [{"path": f"{name}.obj"}], size=32, lights=lights,
                                                     camera={"eye": [0, 0, 3]})), shading=shading)
                  for name in ("clean", "awkward")]
        torch.testing.assert_close(images[1], images[0], atol=1e-5, rtol=0)


def test_open_boundary_is_seen_from_both_sides_when_two_sided(tmp_path):
    """A single quad (an open surface) seen from behind: dark when one-sided, lit when two-sided."""
    write_quad(tmp_path, "newmtl mat\nKd 1 1 1\n")
    behind = {"eye": [0, 0, -3], "projection": "orthographic", "ortho_height": 2.0}
    lights = [{"type": "directional", "direction": [0, 0, 1], "diffuse": 1}]  # lighting the back
    one_sided = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}], lights=lights, camera=behind)))
    two_sided = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}], lights=lights, camera=behind,
                                                   two_sided=True)))
    assert one_sided.abs().max() == 0
    np.testing.assert_allclose(two_sided.numpy(), 1.0, atol=1e-6)


def test_welded_normals_are_differentiable():
    vertices = torch.tensor(trimesh.creation.icosphere(subdivisions=1).vertices, requires_grad=True)
    faces = torch.tensor(trimesh.creation.icosphere(subdivisions=1).faces)
    average_vertex_normals(vertices, faces).sum().backward()
    assert torch.isfinite(vertices.grad).all() and vertices.grad.abs().sum() > 0
