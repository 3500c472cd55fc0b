"""Mesh files as their authors wrote them: the forms real assets use that a plain reading
gets wrong (names with spaces, out-of-range legacy materials, compressed glTF geometry,
relative OBJ indices, 16-bit and palette textures, authored hard edges), each written
here in a small file, and the one rule by which a texture applies in every mode.
"""

from __future__ import annotations

import dataclasses
import io
import json
import sys
import warnings

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

import torchphong as tp
from torchphong.cli import main
from torchphong.mesh import MeshBatch, load_mesh_file
from torchphong.mesh_files import absolute_obj_indices, map_file_name
from torchphong.textures import TextureCache, image_texels, linear_texels
from torchphong.unread import AssetNotice

from .test_assets import HEAD_ON, QUAD_OBJ, scene_file, srgb_to_linear, write_quad


def render_cli(tmp_path, scene: str, capsys) -> tuple[int, str]:
    code = main(["render", scene, "-o", str(tmp_path / "out.png")])
    return code, capsys.readouterr().err


# 1. Texture names with spaces, after any options.

@pytest.mark.parametrize(("line", "name"), [
    ("map_Kd fuze uv.jpg", "fuze uv.jpg"),
    ("map_Kd -s 1 1 1 -o 0 0 my  tex.png", "my  tex.png"),
    ("map_Kd -blendu on -mm 0 1 -clamp off -bm 0.5 -imfchan r a b.png", "a b.png"),
    ("map_Kd -o 0.5 tex.png", "tex.png"),
    ('map_Kd "quoted name.png"', "quoted name.png"),
    ("map_Kd -s 2 2.png", "2.png"),  # the last word is always the file's
    ("map_Ks 12.png", "12.png"),
    # Options of up to three numbers, with and without signs, fewer than three, exponents.
    ("map_Kd -o 0.5 0.5 1 name.png", "name.png"),
    ("map_Kd -o 0.5 -0.25 +1 name.png", "name.png"),
    ("map_Kd -s 1 2 3 -t 0.1 0.2 0.3 a b.png", "a b.png"),
    ("map_Kd -t .5 2. 1e-2 name.png", "name.png"),
    ("map_Kd -s 2E+0 1 name.png", "name.png"),
    ("map_Kd -o 1 2 3 4.png", "4.png"),
    ("map_Kd -o 1 2 3 4 5.png", "4 5.png"),  # a fourth number starts the name
    ("map_Kd -t 7 -o 0.5 name.png", "name.png"),
    ("map_Kd -mm 0.1 0.9 -bm 2 name.png", "name.png"),
    ("map_Kd -S 1 1 1 -O 0 0 0 name.png", "name.png"),  # options in any case
    ("map_Ks -clamp on -texres 512 spec 2.png", "spec 2.png"),
])
def test_a_map_names_the_rest_of_its_line_after_the_options(line, name):
    assert map_file_name(line) == name


def test_texture_and_library_names_with_spaces_load(tmp_path):
    Image.fromarray(np.full((2, 2, 3), [200, 100, 50], np.uint8)).save(tmp_path / "fuze uv.png")
    (tmp_path / "quad.obj").write_text(QUAD_OBJ.replace("mtllib quad.mtl", "mtllib my materials.mtl"))
    (tmp_path / "my materials.mtl").write_text("newmtl mat\nKd 1 1 1\nmap_Kd -s 1 1 1 fuze uv.png\n")
    image = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}])))
    np.testing.assert_allclose(image[0].numpy(), np.broadcast_to(srgb_to_linear([200, 100, 50])[:, None, None],
                                                                 (3, 4, 4)), atol=1e-6)


# 2. A file's material out of range: an error unless the scene overrides it.

def test_out_of_range_file_material_is_overridable(tmp_path, capsys):
    write_quad(tmp_path, "newmtl light\nKa 20 20 20\nKd 0.5 0.5 0.5\n")
    scene = scene_file(tmp_path, [{"path": "quad.obj"}])
    with pytest.raises(tp.InputError, match=r"meshes\[0\]\.path: .*quad\.obj.*ka.*\[0, 1\].*meshes\[0\]\.material\.ka"):
        tp.load_scene(scene)
    code, err = render_cli(tmp_path, scene, capsys)
    assert code == 2 and "quad.obj" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out.png").exists()
    overridden = tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj", "material": {"ka": 0.1}}]))
    assert overridden.meshes[0][1]["ka"] == [0.1] * 3 and overridden.meshes[0][1]["kd"] == [0.5] * 3
    np.testing.assert_allclose(tp.render(overridden).numpy(), 0.5, atol=1e-6)  # head-on: kd, no ambient light


def test_illum_without_highlights_drops_the_files_ks(tmp_path):
    write_quad(tmp_path, "newmtl mat\nKs 1 1 1\nNs 10\nillum 1\n")
    assert tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}])).meshes[0][1]["ks"] == [0.0] * 3


# 3. Compressed glTF geometry.

def _draco_glb(path) -> None:
    """A glTF whose one primitive is Draco-compressed: its accessors have no buffer view,
    the geometry lies in the extension's (here, bytes no decoder reads)."""
    blob = b"DRACO\x02\x02\x01\x01\x00\x00\x00" + bytes(20)
    document = {
        "asset": {"version": "2.0"}, "extensionsUsed": ["KHR_draco_mesh_compression"],
        "extensionsRequired": ["KHR_draco_mesh_compression"], "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}], "buffers": [{"byteLength": len(blob)}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": len(blob)}],
        "accessors": [{"componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
                      {"componentType": 5125, "count": 3, "type": "SCALAR"}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1, "extensions": {
            "KHR_draco_mesh_compression": {"bufferView": 0, "attributes": {"POSITION": 0}}}}]}],
    }
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    chunks = (len(text).to_bytes(4, "little") + b"JSON" + text + len(blob).to_bytes(4, "little") + b"BIN\x00" + blob)
    path.write_bytes(b"glTF" + (2).to_bytes(4, "little") + (12 + len(chunks)).to_bytes(4, "little") + chunks)


def test_undecodable_draco_geometry_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    _draco_glb(tmp_path / "box.glb")
    scene = scene_file(tmp_path, [{"path": "box.glb"}])
    monkeypatch.setitem(sys.modules, "DracoPy", None)  # no decoder installed
    with pytest.raises(tp.InputError, match=r"box\.glb.*KHR_draco_mesh_compression.*DracoPy.*torchphong\[draco\]"):
        tp.load_scene(scene)
    code, err = render_cli(tmp_path, scene, capsys)
    assert code == 2 and "box.glb" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out.png").exists()
    monkeypatch.delitem(sys.modules, "DracoPy")
    if importlib_available("DracoPy"):  # installed, the damaged blob is named as such
        with pytest.raises(tp.InputError, match=r"box\.glb.*could not decode"):
            tp.load_scene(scene)


def importlib_available(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def test_draco_compressed_glb_renders_like_the_uncompressed(tmp_path):
    pytest.importorskip("DracoPy")
    mesh = trimesh.creation.icosphere(subdivisions=2)
    mesh.export(tmp_path / "plain.glb")
    mesh.export(tmp_path / "draco.glb", extension_draco=True)
    lights = [{"type": "point", "position": [2, 2, 3], "color": 1}]
    images = [tp.render(tp.load_scene(scene_file(tmp_path, [{"path": f"{name}.glb"}], size=24, lights=lights,
                                                 camera={"eye": [0, 0, 3]})), shading="gouraud")
              for name in ("plain", "draco")]
    assert images[0].abs().max() > 0.05
    torch.testing.assert_close(images[1], images[0], atol=2e-3, rtol=0)  # Draco quantises positions to 14 bits


# 4. Relative (negative) OBJ face indices.

RELATIVE_OBJ = """v -1 -1 0
v 1 -1 0
v 1 1 0
v -1 1 0
vn 0 0 1
f -4//-1 -3//-1 -2//-1 -1//-1
v -0.5 -0.5 0.5
v 0.5 -0.5 0.5
v 0 0.5 0.5
vn 0 0 1
f -3//-1 -2//-1 -1//-1 # a comment
"""


def test_relative_indices_count_back_from_the_face():
    assert absolute_obj_indices("v 0 0 0\nf 1 2 3\n") is None
    assert absolute_obj_indices(RELATIVE_OBJ).splitlines()[5] == "f 1//1 2//1 3//1 4//1"
    assert absolute_obj_indices(RELATIVE_OBJ).splitlines()[10] == "f 5//2 6//2 7//2"
    assert absolute_obj_indices("v 0 0 0\nv 1 0 0\nvt 0 0\nv 0 1 0\nf -3/-1 2/1 -1/-1\n").splitlines()[-1] == \
        "f 1/1 2/1 3/1"


def test_relative_indices_give_the_geometry_ray_casting_sees(tmp_path):
    """The square and the triangle in front of it, against trimesh's ray casting of the
    same geometry written with absolute indices."""
    (tmp_path / "relative.obj").write_text(RELATIVE_OBJ)
    scene = tp.load_scene(scene_file(tmp_path, [{"path": "relative.obj"}], size=16))
    _, gbuffer = tp.render_with_gbuffer(scene)
    absolute = trimesh.Trimesh([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0], [-0.5, -0.5, 0.5], [0.5, -0.5, 0.5],
                                [0, 0.5, 0.5]], [[0, 1, 2], [0, 2, 3], [4, 5, 6]], process=False)
    centres = (np.arange(16) + 0.5) / 8 - 1
    x, y = np.meshgrid(centres, -centres)
    origins = np.stack([x.ravel(), y.ravel(), np.full(x.size, 3.0)], axis=1)
    locations, rays, _ = absolute.ray.intersects_location(origins, np.tile([0.0, 0, -1], (x.size, 1)),
                                                         multiple_hits=False)
    expected = np.zeros((x.size, 3))
    expected[rays] = locations
    hit = np.zeros(x.size, bool)
    hit[rays] = True
    np.testing.assert_array_equal(gbuffer.mask[0, 0].numpy().ravel() > 0, hit)
    np.testing.assert_allclose(gbuffer.position[0].numpy().reshape(3, -1).T[hit], expected[hit], atol=1e-9)


# 5. Textures of every 8- and 16-bit kind, as linear values.

def _png16(path, texels: np.ndarray) -> None:
    import kornia_rs

    mode = {1: "mono", 3: "rgb", 4: "rgba"}[texels.shape[2]]
    kornia_rs.io.write_image_png_u16(str(path), np.ascontiguousarray(texels), mode)


TEXTURE_KINDS = {
    # name: (write the file, the linear RGB every texel should read as)
    "gray16": (lambda p: _png16(p, np.full((2, 2, 1), 1000, np.uint16)), srgb_to_linear([1000 * 255 / 65535] * 3)),
    "rgb16": (lambda p: _png16(p, np.full((2, 2, 3), [1000, 30000, 65535], np.uint16)),
              srgb_to_linear(np.array([1000, 30000, 65535]) * 255 / 65535)),
    "rgba16": (lambda p: _png16(p, np.full((2, 2, 4), [1000, 30000, 65535, 9], np.uint16)),
               srgb_to_linear(np.array([1000, 30000, 65535]) * 255 / 65535)),
    "palette": (lambda p: _palette(p), srgb_to_linear([10, 200, 30])),
    "gray_alpha": (lambda p: Image.fromarray(np.full((2, 2, 2), [90, 7], np.uint8), mode="LA").save(p),
                   srgb_to_linear([90] * 3)),
    "gray": (lambda p: Image.fromarray(np.full((2, 2), 77, np.uint8), mode="L").save(p), srgb_to_linear([77] * 3)),
    "rgba": (lambda p: Image.fromarray(np.full((2, 2, 4), [1, 2, 3, 0], np.uint8), mode="RGBA").save(p),
             srgb_to_linear([1, 2, 3])),
}


def _palette(path) -> None:
    image = Image.new("P", (2, 2), 1)
    image.putpalette([0, 0, 0, 10, 200, 30] + [0] * 762)
    image.save(path)


@pytest.mark.parametrize("kind", sorted(TEXTURE_KINDS))
def test_texture_kinds_read_as_their_linear_values(tmp_path, kind):
    write, expected = TEXTURE_KINDS[kind]
    write(tmp_path / "tex.png")
    (tmp_path / "quad.obj").write_text(QUAD_OBJ)
    (tmp_path / "quad.mtl").write_text("newmtl mat\nKd 1 1 1\nmap_Kd tex.png\n")
    image = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}])), dtype=torch.float64)
    np.testing.assert_allclose(image[0].numpy(), np.broadcast_to(expected[:, None, None], (3, 4, 4)), atol=1e-9)


#: A 3 x 5 image whose texels all differ (grey: one channel): rows and columns cannot swap
#: unseen.
NON_SQUARE = (np.arange(3 * 5 * 4).reshape(3, 5, 4) * 997 % 65536).astype(np.uint16)


@pytest.mark.parametrize("kind", ["gray16", "rgb16", "rgba16", "gray8", "rgb8", "rgba8"])
def test_a_non_square_texture_keeps_its_rows_and_columns(tmp_path, kind):
    channels = {"gray": 1, "rgb": 3, "rgba": 4}[kind.rstrip("0123456789")]
    texels = NON_SQUARE[..., :channels]
    if kind.endswith("16"):
        _png16(tmp_path / "t.png", texels)
    else:
        texels = (texels % 256).astype(np.uint8)
        Image.fromarray(texels[..., 0] if channels == 1 else texels).save(tmp_path / "t.png")
    read = TextureCache().file(tmp_path / "t.png", "t")
    expected = np.repeat(texels, 3, axis=2) if channels == 1 else texels[..., :3]
    assert read.shape == (3, 3, 5)
    np.testing.assert_array_equal(read.permute(1, 2, 0).numpy(), expected.astype(np.int64))


def test_an_embedded_16_bit_png_keeps_its_16_bits(tmp_path):
    """What trimesh gives for a glTF image: a PIL image opened on the buffer's bytes."""
    _png16(tmp_path / "t.png", np.full((2, 2, 3), [1000, 30000, 65535], np.uint16))
    image = Image.open(io.BytesIO((tmp_path / "t.png").read_bytes()))
    texels = TextureCache().image(image, "glb")
    assert texels.dtype == torch.int32 and texels[:, 0, 0].tolist() == [1000, 30000, 65535]


def test_texels_stay_integers_and_decode_where_sampled():
    texels = image_texels(Image.fromarray(np.full((3, 5, 3), [0, 128, 255], np.uint8)), "t")
    assert texels.dtype == torch.uint8 and texels.shape == (3, 3, 5)
    np.testing.assert_allclose(linear_texels(texels[:, 0, 0], torch.float64).numpy(),
                               srgb_to_linear([0, 128, 255]), atol=1e-12)
    assert linear_texels(texels[:, 0, 0], torch.float32).dtype == torch.float32


@pytest.mark.parametrize("term", ["kd", "ks"])
@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_a_texture_multiplies_its_term_against_the_reference(tmp_path, shading, term):
    """A ``map_Kd`` or ``map_Ks`` triangle beside a mesh of another shininess (so no shininess
    is shared by the scene), against the float64 reference: flat at the centroid, Gouraud at
    the corners interpolated, Phong per pixel; the term times the texture, lit with the
    triangle's own shininess."""
    from . import reference

    colour = np.array([180, 60, 240], np.uint8)
    Image.fromarray(np.full((2, 3, 3), colour, np.uint8)).save(tmp_path / "spec.png")
    corners = np.array([[-1.2, -1.0, 0.0], [1.3, -0.9, 0.4], [-0.1, 1.1, -0.2]])
    (tmp_path / "tri.obj").write_text("mtllib tri.mtl\nusemtl m\n" + "".join(
        f"v {x} {y} {z}\n" for x, y, z in corners) + "vt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    material = {"ka": [0.2, 0.1, 0.3], "kd": [0.5, 0.6, 0.4], "ks": [0.7, 0.5, 0.9], "shininess": 6}
    (tmp_path / "tri.mtl").write_text(f"newmtl m\nmap_K{term[1]} spec.png\n")
    lights = [{"type": "ambient", "color": 0.2}, {"type": "point", "position": [0.3, 0.6, 1.5], "color": 2.0},
              {"type": "directional", "direction": [-0.2, -0.3, -1], "specular": 0.8}]
    other = {"primitive": "box", "extents": [0.3, 0.3, 0.3], "transform": [[1, 0, 0, 1.1], [0, 1, 0, 0.9],
                                                                           [0, 0, 1, 0], [0, 0, 0, 1]],
             "material": {"ks": 0.4, "shininess": 50}}
    scene = tp.load_scene({"image": {"width": 32, "height": 28}, "camera": {"eye": [0.1, 0.2, 3.0]},
                           "meshes": [{"path": str(tmp_path / "tri.obj"), "material": material}, other],
                           "lights": lights})
    image, gbuffer = tp.render_with_gbuffer(scene, shading=shading, dtype=torch.float64)
    hit = (gbuffer.face_id[0, 0] == 0).numpy()
    assert hit.sum() > 100
    eye = np.array([0.1, 0.2, 3.0])
    normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
    normal /= np.linalg.norm(normal)

    def lit(points):
        count = len(points)
        return reference.shade(points, np.broadcast_to(normal, (count, 3)), eye,
                               *(np.broadcast_to(np.array(material[k], np.float64) * (srgb_to_linear(colour)
                                                 if k == term else 1.0), (count, 3)) for k in ("ka", "kd", "ks")),
                               np.full(count, 6.0), lights)

    if shading == "flat":
        expected = np.broadcast_to(lit(corners.mean(axis=0)[None]), (int(hit.sum()), 3))
    elif shading == "gouraud":
        expected = gbuffer.bary[0].permute(1, 2, 0).numpy()[hit] @ lit(corners)
    else:
        expected = lit(gbuffer.position[0].permute(1, 2, 0).numpy()[hit])
    np.testing.assert_allclose(image[0].permute(1, 2, 0).numpy()[hit], expected, rtol=1e-9, atol=1e-12)


# 6. Vertex normals: the file's by default, so authored hard edges stay hard.

def _hard_box(path, **export) -> None:
    """A cube with split vertices per face and each face's normal at its corners."""
    box = trimesh.creation.box()
    faces = np.arange(36).reshape(-1, 3)
    normals = np.repeat(box.face_normals, 3, axis=0)
    trimesh.Trimesh(box.vertices[box.faces].reshape(-1, 3), faces, vertex_normals=normals,
                    process=False).export(path, **export)


@pytest.mark.parametrize("suffix", ["glb", "obj"])
def test_auto_normals_keep_authored_hard_edges(tmp_path, suffix):
    _hard_box(tmp_path / f"box.{suffix}", **({"include_normals": True} if suffix == "obj" else {}))
    lights = [{"type": "directional", "direction": [-1, -2, -3], "diffuse": 1}]
    camera = {"eye": [2, 2.5, 3], "projection": "perspective"}

    def image(shading, **entry):
        return tp.render(tp.load_scene(scene_file(tmp_path, [{"path": f"box.{suffix}", **entry}], size=32,
                                                  lights=lights, camera=camera)), shading=shading)

    flat = image("flat")
    for shading in ("gouraud", "phong"):
        torch.testing.assert_close(image(shading), flat, atol=1e-5, rtol=0)  # each face lit as one
        torch.testing.assert_close(image(shading, vertex_normals="file"), flat, atol=1e-5, rtol=0)
        assert (image(shading, vertex_normals="average") - flat).abs().max() > 0.1  # smoothed corners


def test_auto_normals_average_where_the_file_has_none(tmp_path):
    trimesh.creation.icosphere(subdivisions=2).export(tmp_path / "sphere.stl")
    scene = lambda **entry: scene_file(tmp_path, [{"path": "sphere.stl", **entry}], size=16)  # noqa: E731
    auto = tp.load_scene(scene()).meshes[0][0]
    average = tp.load_scene(scene(vertex_normals="average")).meshes[0][0]
    torch.testing.assert_close(auto.vertex_normals, average.vertex_normals, atol=0, rtol=0)
    assert len(auto.vertices) == 162  # the STL's triangle soup welded
    with pytest.raises(tp.InputError, match="no vertex normals"):
        tp.load_scene(scene(vertex_normals="file"))


# 7. One decoded image per file, shared.

def test_an_image_is_decoded_once_and_sampled_as_one(tmp_path):
    write_quad(tmp_path, "newmtl mat\nKd 1 1 1\nmap_Kd tex.png\n")
    scene = tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}, {"path": "quad.obj", "transform": [
        [1, 0, 0, 3], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}]))
    first, second = (mesh.textures["kd"] for mesh, _ in scene.meshes)
    assert first is second and first.dtype == torch.uint8
    packed = MeshBatch.pack([scene.meshes])
    assert len(packed.textures["kd"][0]) == 1 and packed.textures["kd"][1].tolist() == [0] * 4
    wheels = trimesh.Scene()
    textured = trimesh.load(tmp_path / "quad.obj", process=False)
    for offset in (-2, 2):
        wheels.add_geometry(textured, geom_name="wheel", node_name=f"wheel{offset}",
                            transform=trimesh.transformations.translation_matrix([offset, 0, 0]))
    wheels.export(tmp_path / "wheels.glb")
    meshes = load_mesh_file(tmp_path / "wheels.glb")
    assert len(meshes) == 2 and meshes[0].textures["kd"] is meshes[1].textures["kd"]


# 8. One rule in every mode: a texture multiplies its own term.

@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_a_texture_multiplies_its_term_in_every_mode(tmp_path, shading):
    """A constant texture t renders as the untextured mesh with kd * t (ks * t), with a
    point light, ambient light and highlights, in every mode."""
    colour = np.array([200, 90, 30], np.uint8)
    Image.fromarray(np.full((2, 2, 3), colour, np.uint8)).save(tmp_path / "tex.png")
    t = srgb_to_linear(colour)
    sphere = trimesh.creation.uv_sphere(count=[12, 12])
    uv = np.random.default_rng(0).random((len(sphere.vertices), 2))
    (tmp_path / "ball.obj").write_text("mtllib ball.mtl\nusemtl mat\n" + "".join(
        [f"v {x} {y} {z}\n" for x, y, z in sphere.vertices] + [f"vt {u} {v}\n" for u, v in uv]
        + [f"f {a}/{a} {b}/{b} {c}/{c}\n" for a, b, c in sphere.faces + 1]))
    lights = [{"type": "ambient", "color": 0.2}, {"type": "point", "position": [2, 2, 3], "color": 1}]
    base = {"ka": [0.5, 0.4, 0.3], "kd": [0.8, 0.7, 0.6], "ks": [0.3, 0.5, 0.7], "shininess": 12, "ke": [0.4, 0.2, 1.5]}

    def render(mtl_maps: str, **material):
        (tmp_path / "ball.mtl").write_text(f"newmtl mat\n{mtl_maps}")
        scene = scene_file(tmp_path, [{"path": "ball.obj", "material": {**base, **material}}], size=24, lights=lights)
        return tp.render(tp.load_scene(scene), shading=shading, dtype=torch.float64)

    for term, key in (("kd", "map_Kd"), ("ks", "map_Ks"), ("ke", "map_Ke")):
        textured = render(f"{key} tex.png\n")
        plain = render("", **{term: (np.array(base[term]) * t).tolist()})
        assert plain.abs().max() > 0.1
        torch.testing.assert_close(textured, plain, atol=1e-12, rtol=0)
    torch.testing.assert_close(render("map_Kd tex.png\nmap_Ks tex.png\n"),
                               render("", kd=(np.array(base["kd"]) * t).tolist(), ks=(np.array(base["ks"]) * t).tolist()),
                               atol=1e-12, rtol=0)


# 9. Non-finite coordinates: an error naming the mesh, never a blank image.

@pytest.mark.parametrize("bad", ["nan", "-NaN", "inf", "-inf", "Infinity"])
def test_non_finite_obj_coordinates_are_an_error_naming_the_line(tmp_path, capsys, bad):
    write_quad(tmp_path, "newmtl mat\nKd 1 1 1\n")
    (tmp_path / "quad.obj").write_text(QUAD_OBJ.replace("v 1 -1 0", f"v 1 {bad} 0"))
    scene = scene_file(tmp_path, [{"path": "quad.obj"}])
    with pytest.raises(tp.InputError, match=r"meshes\[0\]\.path: .*quad\.obj line 3: coordinates must be finite"):
        tp.load_scene(scene)
    code, err = render_cli(tmp_path, scene, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and not (tmp_path / "out.png").exists()


def test_vertices_that_become_non_finite_are_an_error_naming_the_mesh(tmp_path, capsys):
    """An OBJ number too large for a float, and a glTF node transform that overflows."""
    write_quad(tmp_path, "newmtl mat\nKd 1 1 1\n")
    (tmp_path / "quad.obj").write_text(QUAD_OBJ.replace("v 1 -1 0", "v 1 1e400 0"))
    with pytest.raises(tp.InputError, match=r"meshes\[0\]: 1 of its 4 vertices are not finite"):
        tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}]))
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(extents=(1e10, 1e10, 1e10)), transform=np.diag([1e300, 1e300, 1e300, 1]))
    scene.export(tmp_path / "huge.glb")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(tp.InputError, match=r"meshes\[0\]: 8 of its 8 vertices are not finite"):
            tp.load_scene(scene_file(tmp_path, [{"path": "huge.glb"}]))
    assert not [w for w in caught if "torchphong" in w.filename]  # numpy's "overflow in matmul" is not the message
    with pytest.raises(tp.InputError, match="Mesh.vertices must be finite"):
        tp.Mesh(torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, float("nan"), 0]]), torch.tensor([[0, 1, 2]]))


# 10. An MTL written on Windows names its files with backslashes.

def test_a_windows_mtl_names_the_files_in_its_folder(tmp_path):
    (tmp_path / "maps").mkdir()
    Image.fromarray(np.full((2, 2, 3), [200, 100, 50], np.uint8)).save(tmp_path / "maps" / "wal67ar_small.png")
    (tmp_path / "quad.obj").write_text(QUAD_OBJ.replace("mtllib quad.mtl", "mtllib .\\quad.mtl"))
    (tmp_path / "quad.mtl").write_text("newmtl mat\nKd 1 1 1\nmap_Kd .\\maps\\wal67ar_small.png\n")
    image = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}])))
    np.testing.assert_allclose(image[0].numpy(), np.broadcast_to(srgb_to_linear([200, 100, 50])[:, None, None],
                                                                 (3, 4, 4)), atol=1e-6)
    (tmp_path / "quad.mtl").write_text("newmtl mat\nmap_Kd ..\\outside.png\n")
    with pytest.raises(tp.InputError, match="outside its folder"):  # confined as any other name
        tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}]))


# 11. glTF vertex colours beside UVs and a material: COLOR_0 x baseColorFactor x texture.

def _coloured_quad(tmp_path, colours: np.ndarray, *, textured: bool) -> str:
    """The quad as a .glb with per-vertex ``COLOR_0`` (8-bit RGBA), a base colour factor
    and, when ``textured``, the uniform texture at UVs."""
    write_quad(tmp_path, "newmtl mat\nKd 1 1 1\n", np.full((2, 2, 3), (200, 90, 30), np.uint8))
    mesh = trimesh.load(tmp_path / "quad.obj", process=False)
    material = trimesh.visual.material.PBRMaterial(
        baseColorFactor=[255, 128, 64, 255], baseColorTexture=Image.open(tmp_path / "tex.png") if textured else None)
    mesh.visual = trimesh.visual.TextureVisuals(uv=mesh.visual.uv, material=material)
    mesh.visual.vertex_attributes["color"] = colours
    mesh.export(tmp_path / "quad.glb")
    return scene_file(tmp_path, [{"path": "quad.glb"}])


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_gltf_vertex_colours_multiply_the_base_colour_and_its_texture(tmp_path, shading):
    rgba = np.array([[255, 255, 255, 255], [128, 0, 255, 255], [0, 255, 128, 255], [64, 64, 64, 255]], np.uint8)
    untextured = tp.render(tp.load_scene(_coloured_quad(tmp_path, rgba, textured=False)), shading=shading)
    textured = tp.render(tp.load_scene(_coloured_quad(tmp_path, rgba, textured=True)), shading=shading)
    texture = torch.tensor(srgb_to_linear([200, 90, 30]), dtype=torch.float32).view(1, 3, 1, 1)
    torch.testing.assert_close(textured, untextured * texture, rtol=1e-6, atol=1e-6)
    uniform = np.tile(rgba[1], (4, 1))
    image = tp.render(tp.load_scene(_coloured_quad(tmp_path, uniform, textured=True)), shading=shading)
    expected = rgba[1, :3] / 255 * np.array([1.0, 128 / 255, 64 / 255]) * srgb_to_linear([200, 90, 30])
    np.testing.assert_allclose(image[0].permute(1, 2, 0).numpy(), np.broadcast_to(expected, (4, 4, 3)), atol=1e-6)


# 12. What a file asks for and is not read is said once per file; what it requires and
# cannot be read is an error naming it.

def _edited_gltf(tmp_path, edit) -> str:
    """The textured quad as a .gltf (JSON and buffers beside it), its JSON changed by ``edit``."""
    write_quad(tmp_path, "newmtl mat\nKd 1 1 1\nmap_Kd tex.png\n")
    mesh = trimesh.load(tmp_path / "quad.obj", process=False)
    mesh.visual = trimesh.visual.TextureVisuals(uv=mesh.visual.uv, material=trimesh.visual.material.PBRMaterial(
        baseColorTexture=Image.open(tmp_path / "tex.png"), baseColorFactor=[255, 255, 255, 255]))
    files = trimesh.exchange.gltf.export_gltf(mesh)
    document = json.loads(files.pop("model.gltf"))
    edit(document)
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    (tmp_path / "quad.gltf").write_text(json.dumps(document))
    return scene_file(tmp_path, [{"path": "quad.gltf"}])


def _notices(scene: str) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tp.render(tp.load_scene(scene))
    return [str(w.message) for w in caught if issubclass(w.category, AssetNotice)]


def test_a_gltf_says_once_what_it_uses_and_is_not_read(tmp_path):
    def ask(document):
        material = document["materials"][0]
        material.update(normalTexture={"index": 0, "scale": 2}, occlusionTexture={"index": 0, "strength": 0.5},
                        alphaMode="BLEND")
        material["pbrMetallicRoughness"].update(metallicFactor=0.0, baseColorTexture={"index": 0, "texCoord": 2},
                                                metallicRoughnessTexture={"index": 0})
        document["extensionsUsed"] = ["KHR_materials_emissive_strength", "KHR_materials_transmission"]
    notices = _notices(_edited_gltf(tmp_path, ask))
    assert len(notices) == 1 and "quad.gltf" in notices[0]
    for said in ("normalTexture scale 2", "occlusionTexture strength 0.5", "alpha mode BLEND",
                 "metallicRoughnessTexture (its factors are used)", "texCoord 2",
                 "KHR_materials_emissive_strength", "KHR_materials_transmission"):
        assert said in notices[0]
    assert _notices(_edited_gltf(tmp_path, lambda document: None)) == []  # a plain file says nothing


@pytest.mark.parametrize("extension", ["EXT_meshopt_compression", "KHR_texture_basisu", "KHR_mesh_quantization",
                                       "EXT_made_up"])
def test_a_required_extension_that_cannot_be_read_is_an_error_naming_it(tmp_path, capsys, extension):
    def require(document):
        document["extensionsUsed"] = document["extensionsRequired"] = [extension]
    scene = _edited_gltf(tmp_path, require)
    with pytest.raises(tp.InputError, match=rf"quad\.gltf requires glTF extensions that cannot be read \({extension}: "):
        tp.load_scene(scene)
    code, err = render_cli(tmp_path, scene, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and extension in err


def test_a_glb_is_checked_as_a_gltf_is(tmp_path):
    write_quad(tmp_path, "newmtl mat\nKd 1 1 1\n")
    glb = trimesh.load(tmp_path / "quad.obj", process=False).export(file_type="glb")
    length = int.from_bytes(glb[12:16], "little")
    document = json.loads(glb[20:20 + length])
    document["extensionsUsed"] = document["extensionsRequired"] = ["EXT_meshopt_compression"]
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    rest = glb[20 + length:]
    (tmp_path / "quad.glb").write_bytes(b"glTF" + (2).to_bytes(4, "little") + (20 + len(text) + len(rest)).to_bytes(
        4, "little") + len(text).to_bytes(4, "little") + b"JSON" + text + rest)
    with pytest.raises(tp.InputError, match="EXT_meshopt_compression: meshopt"):
        tp.load_scene(scene_file(tmp_path, [{"path": "quad.glb"}]))


def test_an_mtl_says_what_it_asks_for_and_is_not_read(tmp_path):
    write_quad(tmp_path, "newmtl mat\nKd 1 1 1\nNi 1.5\nd 1\nmap_d tex.png\nd 0.5\nmap_Pr tex.png\n")
    notices = _notices(scene_file(tmp_path, [{"path": "quad.obj"}]))
    assert len(notices) == 1
    assert all(said in notices[0] for said in ("alpha maps (map_d)", "transparency (d 0.5", "map_Pr"))
    assert "Ni" not in notices[0]
    write_quad(tmp_path, "newmtl mat\nKd 1 1 1\nNi 1.5\nd 1\nTr 0\nillum 2\n")
    assert _notices(scene_file(tmp_path, [{"path": "quad.obj"}])) == []


# 13. Concave OBJ polygons are ear-clipped, convex ones fanned as before.

def _polygon_obj(points: np.ndarray) -> str:
    return "".join(f"v {x} {y} 0\n" for x, y in points) + "f " + " ".join(str(i + 1) for i in range(len(points))) + "\n"


def _ring(segments: int, outer: float = 1.0, inner: float = 0.6) -> np.ndarray:
    """A ring as one polygon: the outer circle counter-clockwise, a slit, the inner one back."""
    angles = np.linspace(0, 2 * np.pi, segments + 1)
    circle = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return np.concatenate([outer * circle, inner * circle[::-1]])


@pytest.mark.parametrize("points", [_ring(32),  # a 66-gon ring with its slit
                                    np.array([[0, 0], [2, 0], [2, 2], [1, 0.5], [0, 2]]),  # a notch
                                    np.array([[0, 0], [1, 0], [1, 1], [0, 1]])[::-1]],  # convex, clockwise
                         ids=["ring", "notch", "clockwise square"])
def test_an_obj_polygon_is_triangulated_within_its_outline(tmp_path, points):
    (tmp_path / "polygon.obj").write_text(_polygon_obj(points))
    mesh = load_mesh_file(tmp_path / "polygon.obj", vertex_normals="average")[0]
    corners = mesh.vertices[mesh.faces].numpy()[..., :2]  # (F, 3, 2)
    (ax, ay), (bx, by) = (corners[:, 1] - corners[:, 0]).T, (corners[:, 2] - corners[:, 0]).T
    signed = (ax * by - ay * bx) / 2
    x, y = points[:, 0], points[:, 1]
    polygon_area = (x * np.roll(y, -1) - np.roll(x, -1) * y).sum() / 2  # the shoelace formula
    np.testing.assert_allclose(signed.sum(), polygon_area, rtol=1e-9)  # the faces tile the outline exactly
    drawn = np.abs(signed) > 1e-12  # the ring's slit may leave faces of no area
    assert (np.sign(signed[drawn]) == np.sign(polygon_area)).all()  # the polygon's winding: its front stays front
    outline = pytest.importorskip("matplotlib.path").Path(points)
    assert outline.contains_points(corners.mean(axis=1)[drawn]).all()  # every face inside the outline


def test_a_convex_polygon_is_fanned_as_trimesh_fans_it(tmp_path):
    square = np.array([[0, 0], [1, 0], [1.2, 1], [0, 1], [-0.3, 0.5]])
    (tmp_path / "square.obj").write_text(_polygon_obj(square))
    ours = load_mesh_file(tmp_path / "square.obj")[0]
    theirs = trimesh.load(tmp_path / "square.obj", process=False)
    assert ours.faces.tolist() == np.asarray(theirs.faces).tolist()


# 14. Texture coordinates as authored: texCoord 1 and KHR_texture_transform.

def _with_accessor(document, name: str, values: np.ndarray, folder) -> int:
    """A float32 VEC2 accessor of ``values`` in a buffer file of its own; its index."""
    (folder / f"{name}.bin").write_bytes(values.astype(np.float32).tobytes())
    document["buffers"].append({"byteLength": values.size * 4, "uri": f"{name}.bin"})
    document["bufferViews"].append({"buffer": len(document["buffers"]) - 1, "byteLength": values.size * 4})
    document["accessors"].append({"bufferView": len(document["bufferViews"]) - 1, "componentType": 5126,
                                  "count": len(values), "type": "VEC2"})
    return len(document["accessors"]) - 1


#: The quad's UVs as glTF stores them (v down), from the OBJ's.
QUAD_GLTF_UV = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float64)


def test_a_texture_is_sampled_at_the_set_it_names(tmp_path):
    def second_set(document):
        primitive = document["meshes"][0]["primitives"][0]
        primitive["attributes"]["TEXCOORD_1"] = primitive["attributes"]["TEXCOORD_0"]
        primitive["attributes"]["TEXCOORD_0"] = _with_accessor(document, "zeros", np.zeros((4, 2)), tmp_path)
        document["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["texCoord"] = 1
    expected = tp.render(tp.load_scene(_edited_gltf(tmp_path, lambda document: None)))
    got = tp.render(tp.load_scene(_edited_gltf(tmp_path, second_set)))
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-6)


@pytest.mark.parametrize("transform", [{"offset": [0.25, -0.5]}, {"rotation": 0.7}, {"scale": [2.0, 0.5]},
                                       {"offset": [0.1, 0.3], "rotation": -1.2, "scale": [1.5, 3.0]}])
def test_khr_texture_transform_moves_the_uvs_as_the_extension_defines(tmp_path, transform):
    ox, oy = transform.get("offset", [0, 0])
    r = transform.get("rotation", 0.0)
    sx, sy = transform.get("scale", [1, 1])

    def baked(document):  # the extension's formula, written out: T * R * S on (u, v, 1)
        u, v = QUAD_GLTF_UV.T
        su, sv = sx * u, sy * v
        moved = np.stack([np.cos(r) * su + np.sin(r) * sv + ox, -np.sin(r) * su + np.cos(r) * sv + oy], axis=1)
        document["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"] = _with_accessor(
            document, "moved", moved, tmp_path)

    def extension(document):
        document["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["extensions"] = {
            "KHR_texture_transform": transform}
        document["extensionsUsed"] = document["extensionsRequired"] = ["KHR_texture_transform"]
    plain = tp.render(tp.load_scene(_edited_gltf(tmp_path, lambda document: None)), dtype=torch.float64)
    expected = tp.render(tp.load_scene(_edited_gltf(tmp_path, baked)), dtype=torch.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("error", AssetNotice)  # read: nothing to say
        got = tp.render(tp.load_scene(_edited_gltf(tmp_path, extension)), dtype=torch.float64)
    assert float((expected - plain).abs().max()) > 0.05  # the transform shows
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-6)  # the baked UVs are float32


# 15. Occlusion: a factor on the ambient term (glTF occlusionTexture, MTL map_Ka).

@pytest.mark.parametrize("shading", ["phong", "gouraud", "flat"])
def test_occlusion_scales_the_ambient_term_alone(tmp_path, shading):
    red = np.zeros((2, 2, 3), np.uint8)
    red[..., 0] = 51  # occlusion 0.2, a linear value; green and blue are not occlusion
    Image.fromarray(red).save(tmp_path / "ao.png")

    def occluded(document):
        document["images"].append({"uri": "ao.png"})
        document["textures"].append({"source": len(document["images"]) - 1})
        document["materials"][0]["occlusionTexture"] = {"index": len(document["textures"]) - 1}
    lights = [{"type": "ambient", "color": 0.5}, *HEAD_ON]

    def render(edit):
        scene = json.loads(open(_edited_gltf(tmp_path, edit)).read())
        scene["meshes"][0]["material"] = {"ka": 1.0}
        scene["lights"] = lights
        (tmp_path / "scene.json").write_text(json.dumps(scene))
        return tp.render(tp.load_scene(tmp_path / "scene.json"), shading=shading, dtype=torch.float64)
    plain, with_occlusion = render(lambda document: None), render(occluded)
    torch.testing.assert_close(plain - with_occlusion, torch.full_like(plain, 0.5 * (1 - 0.2)), rtol=0, atol=1e-6)


def test_an_mtl_ambient_map_multiplies_ka(tmp_path):
    write_quad(tmp_path, "newmtl mat\nKa 0.5 1 1\nKd 0 0 0\nmap_Ka tex.png\n", UNIFORM_TEXELS)
    image = tp.render(tp.load_scene(scene_file(tmp_path, [{"path": "quad.obj"}], lights=[{"type": "ambient",
                                                                                             "color": 0.5}])))
    expected = 0.5 * np.array([0.5, 1, 1]) * srgb_to_linear(UNIFORM_TEXELS[0, 0])
    np.testing.assert_allclose(image[0].permute(1, 2, 0).numpy(), np.broadcast_to(expected, (4, 4, 3)), atol=1e-6)


UNIFORM_TEXELS = np.full((2, 2, 3), (200, 90, 30), np.uint8)


# 16. Normal maps perturb the shading normal in Phong shading.

#: A uniform normal-map texel and the world normal it stands for on the quad (u along +x,
#: v along +y, normal +z): (2 r - 1, 2 g - 1, 2 b - 1), normalised.
NORMAL_TEXEL = np.array([200, 90, 220], np.uint8)
TILTED = (NORMAL_TEXEL / 255 * 2 - 1) / np.linalg.norm(NORMAL_TEXEL / 255 * 2 - 1)
SIDE_LIGHT = [{"type": "directional", "direction": [-0.3, 0.5, -0.8], "diffuse": 1}]


def _normal_mapped_quad(tmp_path, statement: str, uv_obj: str = QUAD_OBJ) -> str:
    Image.fromarray(np.full((2, 2, 3), NORMAL_TEXEL, np.uint8)).save(tmp_path / "normal.png")
    (tmp_path / "quad.obj").write_text(uv_obj)
    (tmp_path / "quad.mtl").write_text(f"newmtl mat\nKd 0.5 0.5 0.5\n{statement}\n")
    return scene_file(tmp_path, [{"path": "quad.obj"}], lights=SIDE_LIGHT)


def _lambert(normal: np.ndarray) -> np.ndarray:
    to_light = -np.array(SIDE_LIGHT[0]["direction"]) / np.linalg.norm(SIDE_LIGHT[0]["direction"])
    return np.full(3, 0.5 * max(float(normal @ to_light), 0.0))


@pytest.mark.parametrize("statement", ["norm normal.png", "map_Bump normal.png", "bump -bm 1 normal.png"])
def test_a_normal_map_tilts_the_phong_normal_by_its_texels(tmp_path, statement):
    image = tp.render(tp.load_scene(_normal_mapped_quad(tmp_path, statement)), dtype=torch.float64)
    np.testing.assert_allclose(image[0].permute(1, 2, 0).numpy(), np.broadcast_to(_lambert(TILTED), (4, 4, 3)),
                               atol=1e-6)
    _, gbuffer = tp.render_with_gbuffer(tp.load_scene(_normal_mapped_quad(tmp_path, statement)), dtype=torch.float64)
    np.testing.assert_allclose(gbuffer.normal[0, :, 1, 1].numpy(), TILTED, atol=1e-9)  # the G-buffer's normal too


@pytest.mark.parametrize("turn", ["rotated", "mirrored"])
def test_the_tangent_frame_follows_the_uvs(tmp_path, turn):
    """UVs turned a quarter (u along +y) or mirrored (u along -x): the map's red follows u."""
    corners = {"rotated": ["0 1", "0 0", "1 0", "1 1"], "mirrored": ["1 0", "0 0", "0 1", "1 1"]}[turn]
    obj = QUAD_OBJ.split("vt ")[0] + "".join(f"vt {uv}\n" for uv in corners) + "usemtl" + QUAD_OBJ.split("usemtl")[1]
    x, y, z = TILTED
    expected = {"rotated": np.array([-y, x, z]), "mirrored": np.array([-x, y, z])}[turn]
    image = tp.render(tp.load_scene(_normal_mapped_quad(tmp_path, "norm normal.png", obj)), dtype=torch.float64)
    np.testing.assert_allclose(image[0, :, 1, 1].numpy(), _lambert(expected), atol=1e-6)


@pytest.mark.parametrize("shading", ["flat", "gouraud"])
def test_the_mesh_modes_leave_a_normal_map_out(tmp_path, shading):
    mapped = tp.render(tp.load_scene(_normal_mapped_quad(tmp_path, "norm normal.png")), shading=shading)
    plain = tp.render(tp.load_scene(_normal_mapped_quad(tmp_path, "")), shading=shading)
    torch.testing.assert_close(mapped, plain, rtol=0, atol=0)


def test_a_height_map_named_as_a_bump_map_is_said_and_left_out(tmp_path):
    Image.fromarray(np.full((2, 2, 3), 128, np.uint8)).save(tmp_path / "height.png")
    scene = _normal_mapped_quad(tmp_path, "map_Bump height.png")
    notices = _notices(scene)
    assert len(notices) == 1 and "height.png" in notices[0] and "bump (height) map" in notices[0]
    plain = tp.render(tp.load_scene(_normal_mapped_quad(tmp_path, "")))
    torch.testing.assert_close(tp.render(tp.load_scene(scene)), plain, rtol=0, atol=0)


def test_a_gltf_normal_texture_is_read_as_an_mtl_norm_is(tmp_path):
    def normal_mapped(document):
        document["images"].append({"uri": "normal.png"})
        document["textures"].append({"source": len(document["images"]) - 1})
        document["materials"][0]["normalTexture"] = {"index": len(document["textures"]) - 1}
    Image.fromarray(np.full((2, 2, 3), NORMAL_TEXEL, np.uint8)).save(tmp_path / "normal.png")
    scene = json.loads(open(_edited_gltf(tmp_path, normal_mapped)).read())
    scene["lights"], scene["meshes"][0]["material"] = SIDE_LIGHT, {"kd": 0.5}
    (tmp_path / "scene.json").write_text(json.dumps(scene))
    image = tp.render(tp.load_scene(tmp_path / "scene.json"), dtype=torch.float64)
    # The base colour texture multiplies kd: the same quad without its normal map, lit head on, is kd x texture.
    plain = json.loads(open(_edited_gltf(tmp_path, lambda document: None)).read())
    plain["meshes"][0]["material"] = {"kd": 0.5}
    (tmp_path / "plain.json").write_text(json.dumps(plain))
    colour = tp.render(tp.load_scene(tmp_path / "plain.json"), dtype=torch.float64)
    np.testing.assert_allclose(image[0].numpy(), colour[0].numpy() * _lambert(TILTED)[0] / 0.5, atol=1e-6)


def test_gradients_flow_through_a_normal_map(tmp_path):
    _normal_mapped_quad(tmp_path, "norm normal.png")
    meshes = tp.load_mesh(tmp_path / "quad.obj", dtype=torch.float64)
    vertices = meshes.vertices.clone().requires_grad_(True)
    lights = tp.load_lights(SIDE_LIGHT, dtype=torch.float64)
    camera = tp.Camera.look_at(torch.tensor([[0.3, 0.2, 3.0]], dtype=torch.float64))
    image = tp.Renderer(lights)(meshes.replace(vertices=vertices), camera, 8, 8)
    (gradient,) = torch.autograd.grad(image.sum(), vertices)
    assert torch.isfinite(gradient).all() and gradient.abs().sum() > 0
    # The frame and the map's normal, against finite differences (float64).
    from torchphong.normal_maps import mapped_normals, vertex_tangents

    uv = meshes.uv.detach().double().clone().requires_grad_(True)
    texels = torch.rand(1, 3, 2, 2, dtype=torch.float64, requires_grad=True)

    def frame(vertices, uv, texels):
        tangent, bitangent = vertex_tangents(vertices, meshes.faces, uv)
        pixel = lambda values: values[:2].T.reshape(1, 3, 1, 2).expand(1, 3, 2, 2)  # noqa: E731
        normal = pixel(meshes.vertex_normals.detach().double() + 0.1 * vertices)
        return mapped_normals(normal, pixel(tangent), pixel(bitangent), texels, torch.ones(1, 1, 2, 2, dtype=torch.bool))
    assert torch.autograd.gradcheck(frame, (vertices.detach().clone().requires_grad_(True), uv, texels))


# 17. Metallic-roughness as kd, ks and shininess, by the stated approximation.

def test_the_metallic_roughness_approximation_in_closed_form():
    from torchphong.gltf_material import phong_of_metallic_roughness

    base = [0.8, 0.4, 0.2]
    dielectric = phong_of_metallic_roughness(base, 0.0, 0.5)
    np.testing.assert_allclose(dielectric["kd"], base)
    np.testing.assert_allclose(dielectric["ks"], [0.04] * 3)
    assert dielectric["shininess"] == pytest.approx(2 / 0.5**4 - 2)  # 30
    metal = phong_of_metallic_roughness(base, 1.0, 1.0)
    assert metal["kd"] == [0.0] * 3 and metal["shininess"] == 0.0
    np.testing.assert_allclose(metal["ks"], base)
    half = phong_of_metallic_roughness(base, 0.25, 0.6)
    np.testing.assert_allclose(half["kd"], np.array(base) * 0.75)
    np.testing.assert_allclose(half["ks"], 0.04 * 0.75 + np.array(base) * 0.25)
    assert phong_of_metallic_roughness(base, 0.0, 0.0)["shininess"] == 1e4  # a mirror, bounded


def _pbr_quad(tmp_path, metallic_roughness: str | None = None, **pbr) -> tp.Scene:
    def stated(document):
        document["materials"][0]["pbrMetallicRoughness"].update(baseColorFactor=[0.8, 0.4, 0.2, 1.0], **pbr)
    path = _edited_gltf(tmp_path, stated)
    if metallic_roughness is not None:
        scene = json.loads(open(path).read())
        scene["meshes"][0]["metallic_roughness"] = metallic_roughness
        (tmp_path / "scene.json").write_text(json.dumps(scene))
    return tp.load_scene(tmp_path / "scene.json")


def test_a_gltf_states_its_metallic_roughness_and_is_read_by_it(tmp_path):
    from torchphong.gltf_material import phong_of_metallic_roughness

    base = [0.8, 0.4, 0.2]  # as trimesh keeps it, in 8 bits
    base = (np.round(np.array(base) * 255) / 255).tolist()
    material = _pbr_quad(tmp_path, metallicFactor=0.25, roughnessFactor=0.6).meshes[0][1]
    expected = phong_of_metallic_roughness(base, 0.25, 0.6)
    for name in ("kd", "ks"):
        np.testing.assert_allclose(material[name], expected[name], rtol=1e-12)
    assert material["shininess"] == pytest.approx(expected["shininess"])
    ignored = _pbr_quad(tmp_path, "ignore", metallicFactor=0.25, roughnessFactor=0.6).meshes[0][1]
    np.testing.assert_allclose(ignored["kd"], base, rtol=1e-12)
    assert ignored["ks"] == [0.0] * 3 and ignored["shininess"] == 1.0  # the scene's defaults
    plain = _pbr_quad(tmp_path).meshes[0][1]  # states neither: a plain colour
    np.testing.assert_allclose(plain["kd"], base, rtol=1e-12)
    assert plain["ks"] == [0.0] * 3
    with pytest.raises(tp.InputError, match="metallic_roughness"):
        _pbr_quad(tmp_path, "phong")


def test_a_metal_textures_its_highlight(tmp_path):
    """A rough metal (shininess 0: the highlight is ks wherever lit) lit head on reflects its
    base colour times its texture as a highlight, as the plain reading's diffuse term does."""
    metal = _pbr_quad(tmp_path, metallicFactor=1.0, roughnessFactor=1.0)
    mesh = metal.meshes[0][0]
    assert mesh.textures["ks"] is mesh.textures["kd"] and metal.meshes[0][1]["kd"] == [0.0] * 3
    highlight = [{"type": "directional", "direction": [0, 0, -1], "specular": 1}]
    image = tp.render(dataclasses.replace(metal, lights=tp.load_lights(highlight)))
    plain = tp.render(_pbr_quad(tmp_path, "ignore", metallicFactor=1.0, roughnessFactor=1.0))  # head-on diffuse
    assert float(plain.max()) > 0.1
    torch.testing.assert_close(image, plain, rtol=0, atol=1e-6)


# 18. Alpha-tested cut-outs (glTF alphaMode MASK): what lies behind shows.

def _cut_out_scene(tmp_path, **material) -> str:
    """A textured quad (its texture's left column transparent) in front of a plain red one."""
    rgba = np.zeros((2, 2, 4), np.uint8)
    rgba[..., :3] = 200
    rgba[:, 1, 3] = 255  # the right column opaque, the left one transparent
    write_quad(tmp_path, "newmtl mat\nKd 1 1 1\n")
    front = trimesh.load(tmp_path / "quad.obj", process=False)
    front.visual = trimesh.visual.TextureVisuals(uv=front.visual.uv, material=trimesh.visual.material.PBRMaterial(
        baseColorTexture=Image.fromarray(rgba, "RGBA"), **material))
    back = trimesh.load(tmp_path / "quad.obj", process=False)
    back.apply_translation([0, 0, -0.5])
    back.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
        baseColorFactor=[255, 0, 0, 255]))
    scene = trimesh.Scene()
    scene.add_geometry(front, geom_name="front")
    scene.add_geometry(back, geom_name="back")
    scene.export(tmp_path / "cut.glb")
    return scene_file(tmp_path, [{"path": "cut.glb"}])


@pytest.mark.parametrize("shading", ["phong", "gouraud", "flat"])
def test_a_masked_texture_cuts_its_surface_out(tmp_path, shading):
    scene = tp.load_scene(_cut_out_scene(tmp_path, alphaMode="MASK", alphaCutoff=0.5))
    image = tp.render(scene, shading=shading)[0].permute(1, 2, 0).numpy()
    # Bilinear alpha at the 4 pixel centres of a row: 0.25, 0.25, 0.75, 0.75 (the texture repeats).
    np.testing.assert_allclose(image[:, :2], np.broadcast_to([1.0, 0.0, 0.0], (4, 2, 3)), atol=1e-6)  # the red quad
    front = srgb_to_linear([200, 200, 200])
    np.testing.assert_allclose(image[:, 2:], np.broadcast_to(front, (4, 2, 3)), atol=1e-6)
    opaque = tp.render(tp.load_scene(_cut_out_scene(tmp_path)), shading=shading)[0].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(opaque, np.broadcast_to(front, (4, 4, 3)), atol=1e-6)  # alphaMode OPAQUE: drawn


def test_a_cut_out_over_nothing_is_background_in_the_gbuffer(tmp_path):
    def masked(document):
        document["materials"][0].update(alphaMode="MASK", alphaCutoff=0.3)
        document["materials"][0]["pbrMetallicRoughness"]["baseColorFactor"] = [1, 1, 1, 0.25]
    _, gbuffer = tp.render_with_gbuffer(tp.load_scene(_edited_gltf(tmp_path, masked)))
    assert float(gbuffer.mask.sum()) == 0 and bool((gbuffer.face_id == -1).all())  # alpha 0.25 < 0.3: not there
    def kept(document):
        masked(document)
        document["materials"][0]["alphaCutoff"] = 0.2
    _, gbuffer = tp.render_with_gbuffer(tp.load_scene(_edited_gltf(tmp_path, kept)))
    assert float(gbuffer.mask.sum()) == 16
