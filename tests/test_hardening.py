"""Bad input at the boundary: one line naming what is wrong and exit 2 with nothing written,
or a damaged frame named, skipped and exit 1; resource limits checked before allocation;
output destinations checked before work; jobs that leave each other's files alone."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

import torchphong as tp
from torchphong import cli
from torchphong._atomic import PARTIAL, remove_stale_partials
from torchphong._checks import DamagedFile
from torchphong.limits import LIMITS

SCENE = {"image": {"width": 12, "height": 9}, "camera": {"eye": [0, 0, 3], "fov_y": 45, "near": 0.1},
         "meshes": [{"primitive": "icosphere", "subdivisions": 1}],
         "lights": [{"type": "point", "position": [2, 2, 3], "color": 1}]}
LIGHTS = [{"type": "point", "position": [2, 2, 3], "color": 1}]


def scene_with(**changes) -> dict:
    document = json.loads(json.dumps(SCENE))
    document.update(changes)
    return document


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "lights.json").write_text(json.dumps(LIGHTS))
    tp.sphere_gbuffer(height=8, width=8, ks=(0.5,) * 3, dtype=torch.float32).save(tmp_path / "good.npz")
    return tmp_path


def files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def one_line_error(capsys, verb: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"torchphong {verb}: error: "), err
    return err[0]


BAD_SCENES = {
    "a light type that is a list": (scene_with(lights=[{"type": ["point"], "position": [0, 0, 0]}]), "lights[0].type"),
    "a light type that is an object": (scene_with(lights=[{"type": {}}]), "lights[0].type"),
    "a width beyond any float": ('{"image": {"width": 1' + "0" * 400 + '}, "meshes": [{"primitive": "box"}]}',
                                 "image"),
    "JSON nested 100k deep": ('{"meshes": ' + "[" * 100_000 + "]" * 100_000 + "}", "nested too deeply"),
    "200000 x 200000 pixels": (scene_with(image={"width": 200_000, "height": 200_000}), "TORCHPHONG_MAX_PIXELS"),
    "icosphere subdivisions 12": (scene_with(meshes=[{"primitive": "icosphere", "subdivisions": 12}]),
                                  "TORCHPHONG_MAX_FACES"),
    "a light at 1e308": (scene_with(lights=[{"type": "point", "position": [1e308, 0, 0], "color": 1}]),
                         "lights[0].position[0]"),
    "an intensity of 1e308": (scene_with(lights=[{"type": "point", "position": [1, 1, 1], "color": 1e308}]),
                              "lights[0].color"),
    "a transform entry of 1e300": (scene_with(meshes=[{"primitive": "box", "transform": [[1e300, 0, 0, 0], [0, 1, 0, 0],
                                                                                          [0, 0, 1, 0], [0, 0, 0, 1]]}]),
                                   "meshes[0].transform[0][0]"),
    "a glTF whose buffers are a number": (scene_with(meshes=[{"path": "box.gltf"}]), "'buffers' must be a list"),
}


@pytest.mark.parametrize("name", sorted(BAD_SCENES))
def test_a_bad_scene_is_one_line_and_exit_2(name, folder, capsys):
    document, named = BAD_SCENES[name]
    (folder / "box.gltf").write_text(json.dumps({"asset": {"version": "2.0"}, "buffers": 5}))
    (folder / "s.json").write_text(document if isinstance(document, str) else json.dumps(document))
    before = files(folder)
    assert cli.main(["render", "s.json", "-o", "o.png", "--gbuffer", "g.npz"]) == 2
    assert named in one_line_error(capsys, "render")
    assert files(folder) == before


@pytest.mark.parametrize("source", ["fifo", "/dev/zero", "folder"])
def test_json_inputs_must_be_regular_files(source, folder, capsys):
    os.mkfifo(folder / "fifo")
    (folder / "folder").mkdir()
    assert cli.main(["render", source, "-o", "o.png"]) == 2
    assert "not a regular file" in one_line_error(capsys, "render")


def test_samples_per_pixel_are_bounded_by_the_pixel_limit(folder, capsys):
    (folder / "s.json").write_text(json.dumps(SCENE))
    assert cli.main(["render", "s.json", "-o", "x.npy", "--samples-per-pixel", "1" + "0" * 30]) == 2
    assert "TORCHPHONG_MAX_PIXELS" in one_line_error(capsys, "render")
    assert not (folder / "x.npy").exists()


def test_a_json_file_over_its_limit_is_refused_unread(folder, capsys, monkeypatch):
    (folder / "s.json").write_text(json.dumps(SCENE))
    monkeypatch.setenv("TORCHPHONG_MAX_JSON_BYTES", "10")
    assert cli.main(["render", "s.json", "-o", "o.png"]) == 2
    assert "TORCHPHONG_MAX_JSON_BYTES" in one_line_error(capsys, "render")
    monkeypatch.setenv("TORCHPHONG_MAX_JSON_BYTES", "ten")
    assert cli.main(["render", "s.json", "-o", "o.png"]) == 2
    assert "must be a positive integer" in one_line_error(capsys, "render")


@pytest.mark.parametrize("argv, named", [
    (["render", "s.json", "-o", "nodir/x.png"], "nodir does not exist"),
    (["render", "s.json", "-o", "adir.png"], "is a folder"),
    (["render", "s.json", "-o", "x.png", "--gbuffer", "nodir/g.npz"], "--gbuffer"),
    (["export", "s.json", "-o", "nodir/m.onnx"], "nodir does not exist"),
    (["relight", "good.npz", "--lights", "lights.json", "-o", "afile/out"], "afile is a file"),
    (["render", "s.json", "-o", "x" * 240 + ".png"], "too long a file name"),
])
def test_output_destinations_are_checked_before_any_work(argv, named, folder, capsys, monkeypatch):
    (folder / "s.json").write_text(json.dumps(SCENE))
    (folder / "adir.png").mkdir()
    (folder / "afile").write_text("x")
    rendered = []
    monkeypatch.setattr(cli, "load_scene", lambda *a: rendered.append(a) or pytest.fail("loaded the scene"))
    before = files(folder)
    assert cli.main(argv) == 2
    assert named in one_line_error(capsys, argv[0])
    assert files(folder) == before


@pytest.mark.parametrize("option", [["--seed", "-1"], ["--variants", "0"], ["--background", "nan,0,0"],
                                    ["--background", "inf,0,0"], ["--batch-size", "0"], ["--workers", "-2"]])
def test_bad_numbers_in_options_are_usage_errors(option, folder, capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["relight", "good.npz", "--lights", "lights.json", "-o", "out", *option])
    assert stop.value.code == 2 and option[0] in capsys.readouterr().err
    assert not (folder / "out").exists()


def test_too_many_random_variants_are_refused(folder, capsys):
    (folder / "spec.json").write_text(json.dumps({"lights": [{"type": "point", "position": [0, 2, 3], "color": 1}]}))
    assert cli.main(["relight", "good.npz", "--random-lights", "spec.json", "--variants", "1000000000", "-o", "out"]) == 2
    assert "TORCHPHONG_MAX_VARIANTS" in one_line_error(capsys, "relight")
    assert not (folder / "out").exists()


def _scene_of(folder: Path, **changes) -> str:
    (folder / "s.json").write_text(json.dumps(scene_with(**changes)))
    return str(folder / "s.json")


def _obj_with_texture(folder: Path, width: int, height: int) -> str:
    from PIL import Image

    Image.fromarray(np.full((height, width, 3), 90, np.uint8)).save(folder / "t.png")
    (folder / "m.mtl").write_text("newmtl m\nmap_Kd t.png\n")
    (folder / "m.obj").write_text("mtllib m.mtl\nusemtl m\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\n"
                                  "vt 0 1\nf 1/1 2/2 3/3\nf 2/2 4/1 3/3\n")
    return _scene_of(folder, meshes=[{"path": "m.obj"}])


def _glb_with_texture(folder: Path, width: int, height: int) -> str:
    import trimesh
    from PIL import Image

    quad = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]], process=False)
    quad.visual = trimesh.visual.TextureVisuals(uv=[[0, 0], [1, 0], [0, 1], [1, 1]],
                                                image=Image.fromarray(np.full((height, width, 3), 90, np.uint8)))
    quad.export(folder / "m.glb")
    return _scene_of(folder, meshes=[{"path": "m.glb"}])


def _npz_frame(folder: Path) -> Path:
    tp.sphere_gbuffer(height=4, width=5, dtype=torch.float32).save(folder / "f.npz")
    return folder / "f.npz"


def _exr_frame(folder: Path) -> Path:
    OpenEXR = pytest.importorskip("OpenEXR")
    plane = np.zeros((4, 5), np.float32)
    channels = {name: plane for name in ("P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "A")}
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, channels).write(
        str(folder / "f.exr"))
    return folder / "f.exr"


#: name: (the limit, the size of the input that ``load(folder)`` makes and reads).
AT_THE_LIMIT = {
    "image pixels": ("pixels", 12 * 9, lambda f: tp.load_scene(_scene_of(f))),
    "samples per pixel": ("pixels", 6 * 4 * 4,
                          lambda f: tp.render(tp.load_scene(_scene_of(f, image={"width": 6, "height": 4})),
                                              samples_per_pixel=4)),
    "npz header pixels": ("pixels", 20, lambda f: tp.load_gbuffer(_npz_frame(f))),
    "npz header pixels, inspected": ("pixels", 20, lambda f: tp.gbuffer.inspect_gbuffer(_npz_frame(f))),
    "exr header pixels": ("pixels", 20, lambda f: tp.load_gbuffer(
        _exr_frame(f), tp.exr_gbuffer.ChannelMapping(eye=(0.0, 0.0, 3.0)))),
    "icosphere faces": ("faces", 80, lambda f: tp.load_scene(_scene_of(f))),
    "primitive faces": ("faces", 12, lambda f: tp.load_scene(_scene_of(f, meshes=[{"primitive": "box"}]))),
    "mesh file faces": ("faces", 2, lambda f: tp.load_scene(_obj_with_texture(f, 2, 2))),
    "texture pixels (even)": ("texture_pixels", 16, lambda f: tp.load_scene(_obj_with_texture(f, 4, 4))),
    "texture pixels (odd)": ("texture_pixels", 15, lambda f: tp.load_scene(_obj_with_texture(f, 5, 3))),
    "glb texture pixels (even)": ("texture_pixels", 16, lambda f: tp.load_scene(_glb_with_texture(f, 4, 4))),
    "glb texture pixels (odd)": ("texture_pixels", 15, lambda f: tp.load_scene(_glb_with_texture(f, 5, 3))),
    "json bytes": ("json_bytes", len(json.dumps(SCENE)), lambda f: tp.load_scene(_scene_of(f))),
    "variants": ("variants", 7, lambda f: tp.RandomLights(LIGHTS, count=7)),
}


@pytest.mark.parametrize("case", sorted(AT_THE_LIMIT))
def test_a_size_at_its_limit_is_accepted_and_one_past_it_refused(case, tmp_path, monkeypatch):
    limit, size, load = AT_THE_LIMIT[case]
    variable = LIMITS[limit].variable
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(variable, str(size))
    load(tmp_path)
    monkeypatch.setenv(variable, str(size - 1))
    with pytest.raises(tp.InputError, match=f"{size:,} is more than the limit of {size - 1:,} .*set {variable}"):
        load(tmp_path)


def bomb_png(width: int, height: int) -> bytes:
    """A PNG of a few hundred bytes that declares ``width x height`` grey pixels: its rows are
    one zlib stream of zeros (a decompression bomb)."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    rows = zlib.compressobj(9)
    data = rows.compress(b"\0" * (width + 1) * 64) + rows.flush()  # the first rows; the rest never come
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", data) + chunk(b"IEND", b""))


def replace_glb_image(path: Path, data: bytes) -> None:
    """Put ``data`` in place of the first image embedded in the ``.glb`` at ``path``."""
    import struct

    glb = path.read_bytes()
    json_length = struct.unpack_from("<I", glb, 12)[0]
    document = json.loads(glb[20:20 + json_length])
    binary = glb[20 + json_length + 8:]
    image_view = document["images"][0]["bufferView"]
    pieces, offset = [], 0
    for index, view in enumerate(document["bufferViews"]):
        piece = data if index == image_view else binary[view.get("byteOffset", 0):][:view["byteLength"]]
        piece += b"\0" * (-len(piece) % 4)
        view.update(byteOffset=offset, byteLength=len(data) if index == image_view else view["byteLength"])
        pieces.append(piece)
        offset += len(piece)
    document["buffers"][0]["byteLength"] = offset
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", offset, b"BIN\0") + b"".join(pieces)
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks)


@pytest.mark.parametrize("container", ["obj", "glb"])
def test_a_decompression_bomb_texture_is_the_one_line_limit_error(container, tmp_path, capsys, monkeypatch):
    """30000 x 30000 pixels declared in a small PNG: refused from its header, before decoding,
    by the texture limit (not by Pillow's own check, an error from deep inside trimesh)."""
    from PIL import Image

    monkeypatch.chdir(tmp_path)
    scene = (_obj_with_texture if container == "obj" else _glb_with_texture)(tmp_path, 2, 2)
    bomb = bomb_png(30000, 30000)
    if container == "obj":
        (tmp_path / "t.png").write_bytes(bomb)
    else:
        replace_glb_image(tmp_path / "m.glb", bomb)
    before = Image.MAX_IMAGE_PIXELS
    assert cli.main(["render", scene, "-o", "o.png"]) == 2
    assert "900,000,000 is more than the limit" in one_line_error(capsys, "render")
    assert not (tmp_path / "o.png").exists() and Image.MAX_IMAGE_PIXELS == before


#: Bounds without a variable: coordinates at most 1e18 in magnitude, intensities and
#: attenuation coefficients at most 1e30. Each key at its bound (accepted) and just past it.
BOUNDED_KEYS = [
    (lambda v: scene_with(lights=[{"type": "point", "position": [v, 0, 0], "color": 1}]), 1e18,
     "lights[0].position[0]"),
    (lambda v: scene_with(lights=[{"type": "directional", "direction": [0, -v, 0], "color": 1}]), 1e18,
     "lights[0].direction[1]"),
    (lambda v: scene_with(camera={"eye": [0, 0, v], "far": 1e19}), 1e18, "camera.eye[2]"),
    (lambda v: scene_with(meshes=[{"primitive": "box", "transform": [[1, 0, 0, v], [0, 1, 0, 0], [0, 0, 1, 0],
                                                                      [0, 0, 0, 1]]}]), 1e18,
     "meshes[0].transform[0][3]"),
    (lambda v: scene_with(lights=[{"type": "point", "position": [1, 1, 1], "color": v}]), 1e30, "lights[0].color"),
    (lambda v: scene_with(lights=[{"type": "ambient", "color": [0, v, 0]}]), 1e30, "lights[0].color"),
    (lambda v: scene_with(lights=[{"type": "point", "position": [1, 1, 1], "color": 1, "attenuation": [v, 0, 0]}]),
     1e30, "lights[0].attenuation"),
]


@pytest.mark.parametrize("document, bound, key", BOUNDED_KEYS, ids=[k for _, _, k in BOUNDED_KEYS])
def test_coordinates_and_intensities_at_their_bound_and_past_it(document, bound, key):
    tp.load_scene(document(bound))
    with pytest.raises(tp.InputError, match=re.escape(key)):
        tp.load_scene(document(bound * (1 + 1e-9)))


@pytest.mark.parametrize("setting", ["0", "-3", "1.5", "", "lots", "1e6"])
def test_a_limit_variable_must_be_a_positive_integer(setting, folder, monkeypatch):
    monkeypatch.setenv("TORCHPHONG_MAX_PIXELS", setting)
    with pytest.raises(tp.InputError, match=f"TORCHPHONG_MAX_PIXELS must be a positive integer, got {setting!r}"):
        tp.load_scene(_scene_of(folder))


def test_an_npz_header_declaring_a_billion_pixels_is_refused_unread(folder, capsys):
    """Only the header says 40000 x 40000: the data is not there, and is never asked for."""
    import zipfile

    arrays = dict(np.load(folder / "good.npz"))
    with zipfile.ZipFile(folder / "huge.npz", "w") as archive:
        for name, value in arrays.items():
            with archive.open(f"{name}.npy", "w") as f:
                if name == "eye":
                    np.lib.format.write_array(f, value)
                else:
                    header = {"descr": np.lib.format.dtype_to_descr(value.dtype), "fortran_order": False,
                              "shape": (40000, 40000, value.shape[2])}
                    np.lib.format.write_array_header_1_0(f, header)
    assert cli.main(["relight", "huge.npz", "--lights", "lights.json", "-o", "out"]) == 2
    assert "1,600,000,000 is more than the limit" in one_line_error(capsys, "relight")
    assert not (folder / "out").exists()


def test_the_limits_table_in_the_docs_is_the_library_s():
    page = (Path(__file__).resolve().parents[1] / "docs" / "limits.md").read_text()
    rows = {m.group(1): (int(m.group(2).replace(",", "")), m.group(3))
            for m in re.finditer(r"^\| `(\w+)` \| ([\d,]+) \| (.+?) \|", page, flags=re.M)}
    assert rows == {limit.variable: (limit.default, limit.counts) for limit in LIMITS.values()}


def damage(path: Path, **changes) -> None:
    arrays = dict(np.load(path))
    hit = arrays["mask"] > 0.5
    for name, value in changes.items():
        arrays[name] = value if name == "eye" else np.where(hit, value, arrays[name]).astype(arrays[name].dtype)
    np.savez(path, **arrays)


@pytest.mark.parametrize("changes, named", [
    (dict(position=np.nan), "non-finite 'position'"),
    (dict(normal=np.inf), "non-finite 'normal'"),
    (dict(shininess=-1.0), "negative 'shininess'"),
    (dict(kd=-0.5), "negative 'kd'"),
    (dict(ka=-0.5), "negative 'ka'"),
    (dict(ks=np.nan), "non-finite 'ks'"),
    (dict(eye=np.array([np.nan, 0, 3], np.float32)), "'eye' is not finite"),
])
def test_a_frame_with_bad_values_is_damaged_named_and_skipped(changes, named, folder, capsys):
    """Checked when the frame is read, before it is shaded: the others are written, exit 1.
    (An ambient light too, so that the shading reads every material map.)"""
    bad = folder / "a_bad.npz"
    bad.write_bytes((folder / "good.npz").read_bytes())
    damage(bad, **changes)
    (folder / "all_terms.json").write_text(json.dumps(LIGHTS + [{"type": "ambient", "color": 0.1}]))
    assert cli.main(["relight", str(bad), "good.npz", "--lights", "all_terms.json", "-o", "out", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert named in err and "a_bad.npz" in err
    assert sorted(os.listdir(folder / "out")) == ["good.png"]


#: What damages a frame where a surface was hit, per field: the values that are not finite,
#: and for the material maps the negative ones too (positions and normals may be negative).
FRAME_FIELDS = {"position": False, "normal": False, "ka": True, "kd": True, "ks": True, "shininess": True}


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf, -0.5], ids=["nan", "inf", "-inf", "negative"])
@pytest.mark.parametrize("field", sorted(FRAME_FIELDS))
def test_one_bad_value_on_one_hit_pixel_damages_the_frame_and_none_off_it(field, value, folder):
    """One channel of one covered pixel (the last one, in the last channel) is enough; the
    same value on a background pixel is never read, so the frame is sound."""
    arrays = dict(np.load(folder / "good.npz"))
    hit_rows, hit_columns = np.nonzero(arrays["mask"][..., 0] > 0.5)
    miss_rows, miss_columns = np.nonzero(arrays["mask"][..., 0] <= 0.5)
    harmless = value < 0 and not np.isinf(value) and not FRAME_FIELDS[field]  # a negative coordinate
    for row, column, on_a_hit in ((hit_rows[-1], hit_columns[-1], True), (miss_rows[0], miss_columns[0], False)):
        changed = {k: v.copy() for k, v in arrays.items()}
        changed[field][row, column, -1] = value
        np.savez(folder / "f.npz", **changed)
        if on_a_hit and not harmless:
            with pytest.raises(DamagedFile, match=rf"f.npz: (non-finite|negative) '{field}' values on covered pixels"):
                tp.load_gbuffer(folder / "f.npz")
        else:
            assert tp.load_gbuffer(folder / "f.npz").mask.sum() == arrays["mask"].sum()


def test_big_endian_arrays_read_as_their_values(folder):
    arrays = dict(np.load(folder / "good.npz"))
    np.savez(folder / "swapped.npz", **{k: v.astype(v.dtype.newbyteorder(">")) for k, v in arrays.items()})
    native, swapped = tp.load_gbuffer(folder / "good.npz"), tp.load_gbuffer(folder / "swapped.npz")
    for name, value in native.fields().items():
        assert torch.equal(getattr(swapped, name), value), name


def test_stale_temporaries_are_removed_only_when_their_writer_is_gone(tmp_path):
    target = tmp_path / "f[1]*.npy"  # glob's special characters in the name
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True).stdout.strip()
    stale = tmp_path / f".{target.stem}.{dead}{PARTIAL}.npy"
    alive = tmp_path / f".{target.stem}.{os.getpid()}{PARTIAL}.npy"
    other = tmp_path / f".f1x.{dead}{PARTIAL}.npy"  # what the unescaped pattern would match
    for path in (stale, alive, other):
        path.write_bytes(b"partial")
    remove_stale_partials(target)
    assert not stale.exists() and alive.exists() and other.exists()


@pytest.mark.parametrize("option, chosen", [([], None), (["--compile"], True), (["--no-compile"], False)])
def test_compile_options_choose_the_job_s_path(option, chosen, folder, monkeypatch):
    """--compile and --no-compile decide; without them the policy does (by the job's work)."""
    from torchphong import relight_job

    asked = []
    real = relight_job.run_stage
    monkeypatch.setattr(relight_job, "run_stage", lambda *a, compile, **k: asked.append(compile) or real(
        *a, compile=False, **k))
    assert cli.main(["relight", "good.npz", "--lights", "lights.json", "-o", "out", "--quiet", *option]) == 0
    assert asked == [chosen]


def test_an_interrupt_while_writing_leaves_whole_files_only(folder, capsys, monkeypatch):
    """Ctrl-C half-way through the second output: the first stays whole, the second's
    partial file is removed, one line, exit 130; a new run finishes the job."""
    from torchphong import image_io

    for name in ("a", "b", "c"):
        (folder / f"{name}.npz").write_bytes((folder / "good.npz").read_bytes())
    real = image_io.np.save
    calls = []

    def interrupted(f, array):
        calls.append(1)
        if len(calls) == 2:
            f.write(b"half an image")
            raise KeyboardInterrupt
        real(f, array)

    monkeypatch.setattr(image_io.np, "save", interrupted)
    command = ["relight", "a.npz", "b.npz", "c.npz", "--lights", "lights.json", "-o", "out", "--format", "npy",
               "--quiet"]
    assert cli.main(command) == 130
    assert capsys.readouterr().err.strip() == "torchphong relight: interrupted"
    assert os.listdir(folder / "out") == ["a.npy"] and np.load(folder / "out" / "a.npy").shape == (8, 8, 3)
    monkeypatch.setattr(image_io.np, "save", real)
    assert cli.main(command) == 0 and sorted(os.listdir(folder / "out")) == ["a.npy", "b.npy", "c.npy"]


def test_sigint_stops_without_a_traceback(folder):
    """The interrupt leaves whole files only and prints one line (exit 130)."""
    script = ("import signal, sys, torchphong.cli as cli\n"
              "cli.render = lambda *a, **k: signal.raise_signal(signal.SIGINT)\n"
              "sys.exit(cli.main(['render', 's.json', '-o', 'o.png']))\n")
    (folder / "s.json").write_text(json.dumps(SCENE))
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=folder)
    assert done.returncode == 130 and done.stderr.strip() == "torchphong render: interrupted"
    assert not (folder / "o.png").exists()


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12)
SCENE_KEYS = [("image",), ("image", "width"), ("image", "background"), ("camera",), ("camera", "eye"),
              ("camera", "fov_y"), ("camera", "near"), ("shading",), ("meshes",), ("meshes", 0),
              ("meshes", 0, "primitive"), ("meshes", 0, "subdivisions"), ("meshes", 0, "material"),
              ("meshes", 0, "transform"), ("lights",), ("lights", 0), ("lights", 0, "type"),
              ("lights", 0, "position"), ("lights", 0, "color"), ("lights", 0, "attenuation"), ("convention",),
              ("two_sided",), ("specular_power",), ("extra",)]


def replaced(document: dict, key: tuple, value) -> dict:
    document = json.loads(json.dumps(document))
    inner = document
    for part in key[:-1]:
        inner = inner[part]
    inner[key[-1]] = value
    return document


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(SCENE_KEYS), value=JSON_VALUES)
def test_fuzzed_scenes_render_or_fail_in_one_line(key, value, tmp_path_factory, capsys, monkeypatch):
    """Any value at any key: success with the image written, or exit 2, one line, nothing written
    (under small limits, which is what they are for: no fuzzed size takes minutes)."""
    monkeypatch.setenv("TORCHPHONG_MAX_PIXELS", "4096")
    monkeypatch.setenv("TORCHPHONG_MAX_FACES", "5000")
    folder = tmp_path_factory.mktemp("fuzz")
    (folder / "s.json").write_text(json.dumps(replaced(scene_with(image={"width": 6, "height": 4}), key, value)))
    status = cli.main(["render", str(folder / "s.json"), "-o", str(folder / "o.npy")])
    if status == 0:
        image = np.load(folder / "o.npy")
        assert image.ndim == 3 and image.shape[2] == 3
    else:
        assert status == 2
        one_line_error(capsys, "render")
        assert files(folder) == {"s.json"}


#: A child's address-space limit: a regression that sizes work by garbage fails in it, not
#: by taking the machine's memory.
CHILD_MEMORY = 4 * 2**30


@pytest.mark.parametrize("camera", [{"fov_y": 1e-300}, {"near": 5e-324}, {"fov_y": 1e-300, "near": 5e-324}],
                         ids=["fov_y 1e-300", "near 5e-324", "both"])
@pytest.mark.parametrize("antialias", [False, True])
def test_screen_coordinates_that_overflow_render_in_bounded_memory(tmp_path, camera, antialias):
    """Cameras that put corners at 1e300 pixels and beyond: those triangles are clipped to the
    guard band, or not drawn where their coordinates overflow; nothing sizes work by a NaN
    turned into an integer (such a frame once asked for tens of gigabytes)."""
    import resource

    document = scene_with(image={"width": 6, "height": 4}, antialias=antialias)
    document["camera"].update(camera)
    (tmp_path / "s.json").write_text(json.dumps(document))
    done = subprocess.run([sys.executable, "-m", "torchphong", "render", "s.json", "-o", "o.npy"], cwd=tmp_path,
                          capture_output=True, text=True,
                          preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (CHILD_MEMORY, CHILD_MEMORY)))
    assert done.returncode == 0, done.stderr
    assert np.isfinite(np.load(tmp_path / "o.npy")).all()


NUMBERS = st.one_of(st.integers(-2, 3), st.floats(-5, 5), st.floats(allow_nan=True, allow_infinity=True))
VECTORS = st.one_of(NUMBERS, st.lists(NUMBERS, min_size=2, max_size=4))
#: The keys each light type takes, and valid values for them.
LIGHT_KEYS = {"ambient": ("color",), "directional": ("direction", "color", "diffuse", "specular", "attenuation"),
              "point": ("position", "attenuation", "color", "ambient", "diffuse", "specular"),
              "spot": ("position", "direction", "cutoff", "exponent", "color", "specular", "attenuation")}
INTENSITIES = st.one_of(st.floats(0, 5), st.lists(st.floats(0, 5), min_size=3, max_size=3))
VALID = {"position": st.lists(st.floats(-5, 5), min_size=3, max_size=3),
         "direction": st.tuples(st.floats(0.1, 5) | st.floats(-5, -0.1), st.floats(-5, 5), st.floats(-5, 5)).flatmap(
             lambda xyz: st.permutations(list(xyz))),  # never zero
         "cutoff": st.floats(0, 90), "exponent": st.floats(0, 50),
         "attenuation": st.lists(st.floats(0.1, 2), min_size=3, max_size=3),
         **{key: INTENSITIES for key in ("color", "ambient", "diffuse", "specular")}}


@st.composite
def light_entries(draw, *, valid: bool = False):
    """A light of some type with the keys it takes, each valid; unless ``valid``, perhaps an
    unknown type or one thing wrong (a bad value, a missing key or an unknown one)."""
    kind = draw(st.sampled_from([*LIGHT_KEYS, "distant"] if valid else [*LIGHT_KEYS] * 3 + ["distant", "area"]))
    keys = LIGHT_KEYS.get({"distant": "directional"}.get(kind, kind), ("position",))
    entry = {"type": kind, **{key: draw(VALID[key]) for key in keys}}
    if not valid and draw(st.integers(0, 9)) == 0:
        wrong = draw(st.sampled_from([*keys, "range"]))
        if draw(st.booleans()):
            entry[wrong] = draw(VECTORS)
        else:
            entry.pop(wrong, None)
    return entry


def lights_files(entries: st.SearchStrategy, conventions: st.SearchStrategy) -> st.SearchStrategy:
    """The three forms of a lights file of ``entries``: a list, a list of variants, an object."""
    return st.one_of(
        st.lists(entries, max_size=7),
        st.lists(st.lists(entries, max_size=4), min_size=1, max_size=3),
        st.fixed_dictionaries({"lights": st.lists(entries, max_size=7)}, optional={"convention": conventions}))


LIGHTS_FILES = st.one_of(lights_files(light_entries(), st.sampled_from(["lecture", "opengl", "directx"])),
                         JSON_VALUES)
#: Lights files that are valid, so must load: under the opengl convention a spot's cutoff
#: may also be 180 (it is then a point light).
VALID_LIGHTS_FILES = st.one_of(
    lights_files(light_entries(valid=True), st.just("lecture")),
    st.fixed_dictionaries({"convention": st.just("opengl"), "lights": st.lists(light_entries(valid=True).map(
        lambda e: dict(e, cutoff=180) if e["type"] == "spot" else e), max_size=7)}))


def expected_light_counts(value) -> list[dict[str, int]]:
    """Per variant, the lights of each kind that a valid lights file ``value`` makes: ambient
    lights only where one has a non-zero colour, an OpenGL spot of cutoff 180 a point."""
    opengl = isinstance(value, dict) and value.get("convention") == "opengl"
    lists = value["lights"] if isinstance(value, dict) else value
    variants = lists if lists and all(isinstance(v, list) for v in lists) else [lists]
    counts = []
    for entries in variants:
        kinds = [{"distant": "directional"}.get(e["type"], e["type"]) for e in entries]
        kinds = ["point" if k == "spot" and opengl and e["cutoff"] == 180 else k for k, e in zip(kinds, entries)]
        count = {k: kinds.count(k) for k in ("directional", "point", "spot") if k in kinds}
        colours = [np.broadcast_to(e.get("color", 0), 3) for e in entries if e["type"] == "ambient"]
        if any(np.any(np.asarray(c) != 0) for c in colours):
            count["ambient"] = len(colours)
        counts.append(count)
    return counts


def light_counts(variants: list) -> list[dict[str, int]]:
    return [{kind: getattr(v, kind).count for kind in ("ambient", "directional", "point", "spot")
             if getattr(v, kind) is not None} for v in variants]


@settings(max_examples=300, deadline=None)
@given(value=LIGHTS_FILES)
@example(value="\n")  # a path holding a newline, printed escaped
def test_fuzzed_lights_files_load_as_written_or_raise_one_line(value):
    """Any lights file: its variants, each with as many lights of each kind as it lists and
    every value finite; or an InputError of one line."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tp.lights.NoIntensityWarning)
        try:
            variants = tp.load_light_variants(value)
        except tp.InputError as error:
            assert str(error) and "\n" not in str(error), str(error)
            event("refused")
            return
    event("loaded")
    assert light_counts(variants) == expected_light_counts(value)
    for lights in variants:
        assert all(bool(torch.isfinite(t).all()) for t in lights.buffers())


@settings(max_examples=100, deadline=None)
@given(value=VALID_LIGHTS_FILES)
def test_valid_lights_files_load_as_written(value):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tp.lights.NoIntensityWarning)
        assert light_counts(tp.load_light_variants(value)) == expected_light_counts(value)


ARRAYS = st.sampled_from(["position", "normal", "mask", "eye", "kd", "ks", "shininess", "face_id"])
ODD_ARRAYS = st.one_of(
    st.builds(np.zeros, st.tuples(st.integers(0, 3), st.integers(0, 3), st.integers(0, 4))),
    st.builds(np.full, st.just((4, 4, 3)), st.sampled_from([np.nan, np.inf, -1.0, 1e39, 0.5])),
    st.just(np.array(["text"])), st.just(np.zeros(3, dtype=np.complex64)), st.just(np.float32(3)))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=ARRAYS, array=ODD_ARRAYS)
def test_fuzzed_gbuffers_relight_or_fail_cleanly(name, array, tmp_path_factory, capsys):
    """Any odd array in a frame: written (exit 0), damaged and skipped (exit 1), or exit 2 with
    one line and nothing written."""
    folder = tmp_path_factory.mktemp("fuzz_npz")
    tp.sphere_gbuffer(height=4, width=4, ks=(0.5,) * 3, dtype=torch.float32).save(folder / "f.npz")
    arrays = dict(np.load(folder / "f.npz"))
    arrays[name] = array
    np.savez(folder / "f.npz", **arrays)
    (folder / "lights.json").write_text(json.dumps(LIGHTS))
    status = cli.main(["relight", str(folder / "f.npz"), "--lights", str(folder / "lights.json"), "-o",
                       str(folder / "out"), "--quiet"])
    err = capsys.readouterr().err
    if status == 2:
        assert len(err.strip().splitlines()) == 1 and not (folder / "out").exists()
    else:
        assert status in (0, 1)
        assert (folder / "out" / "f.png").exists() == (status == 0)


def _asset_naming_outside(root: Path, kind: str) -> Path:
    """A mesh file in ``root/asset`` that names a file of ``kind`` in ``root/outside``."""
    import trimesh
    from PIL import Image

    for folder in ("outside", "asset"):
        (root / folder).mkdir(parents=True)
        (root / folder / "lib.mtl").write_text("newmtl m\nKd 1 1 1\n" if kind == "material library" else
                                               "newmtl m\nmap_Kd ../outside/tex.png\n")
        Image.fromarray(np.full((2, 2, 3), 200, np.uint8)).save(root / folder / "tex.png")
    if kind in ("material library", "texture"):
        library = "../outside/lib.mtl" if kind == "material library" else "lib.mtl"
        obj = root / "asset" / "quad.obj"
        obj.write_text(f"mtllib {library}\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl m\n"
                       "f 1/1 2/2 3/3\n")
        return obj
    triangle = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)
    files = triangle.export(file_type="gltf")
    document = json.loads(files.pop("model.gltf"))
    for name, data in files.items():
        (root / ("outside" if kind == "buffer" else "asset") / name).write_bytes(data)
    if kind == "buffer":
        for buffer in document["buffers"]:
            buffer["uri"] = "../outside/" + buffer["uri"]
    else:
        document["images"] = [{"uri": "../outside/tex.png"}]
    (root / "asset" / "tri.gltf").write_text(json.dumps(document))
    return root / "asset" / "tri.gltf"


OUTSIDE_KINDS = ["material library", "texture", "buffer", "image"]
#: Spellings of TORCHPHONG_ASSETS_ANYWHERE that do not say 1, each of which keeps assets confined.
NOT_ONE = ["", "0", "false", "False", "no", "off", "true", "yes", "on", "TRUE", " 1", "1 ", "01", "1.0", "2", "-1"]


@pytest.mark.parametrize("kind", OUTSIDE_KINDS)
def test_mesh_files_name_only_files_in_their_folder_tree(kind, tmp_path, monkeypatch):
    """A mesh's material library, textures, buffers and images must lie beside it (or below);
    ``TORCHPHONG_ASSETS_ANYWHERE=1`` allows them anywhere."""
    from torchphong.mesh import load_mesh_file

    mesh = _asset_naming_outside(tmp_path, kind)
    monkeypatch.delenv("TORCHPHONG_ASSETS_ANYWHERE", raising=False)
    with pytest.raises(tp.InputError, match=f"names {kind} .*outside its folder.*TORCHPHONG_ASSETS_ANYWHERE=1"):
        load_mesh_file(mesh)
    monkeypatch.setenv("TORCHPHONG_ASSETS_ANYWHERE", "1")
    assert len(load_mesh_file(mesh)) == 1


@pytest.mark.parametrize("setting", NOT_ONE, ids=repr)
def test_only_the_spelling_1_lets_assets_out_of_their_folder(setting, tmp_path, monkeypatch):
    """A security promise: any other value (0, empty, words, numbers like 1) keeps them in."""
    from torchphong.mesh import load_mesh_file

    monkeypatch.setenv("TORCHPHONG_ASSETS_ANYWHERE", setting)
    for kind in OUTSIDE_KINDS:
        with pytest.raises(tp.InputError, match=f"names {kind} .*outside its folder"):
            load_mesh_file(_asset_naming_outside(tmp_path / kind.replace(" ", "_"), kind))


def test_an_mtl_line_that_does_not_parse_is_not_echoed(tmp_path):
    from torchphong.mesh import load_mesh_file

    (tmp_path / "lib.mtl").write_text("newmtl m\nKd secret-content here\n")
    (tmp_path / "q.obj").write_text("mtllib lib.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl m\nf 1 2 3\n")
    with pytest.raises(tp.InputError, match="line 2: Kd needs a number") as error:
        load_mesh_file(tmp_path / "q.obj")
    assert "secret" not in str(error.value)


def test_a_resumed_job_takes_the_path_of_the_whole_job(folder, monkeypatch):
    """Compiled and eager shading differ in the last bits, so a resumed job must decide as its
    first run did: by the whole job's work, however much of it is done."""
    from torchphong import relight_job

    decided = []
    real = relight_job.run_stage
    monkeypatch.setattr(relight_job, "run_stage", lambda *a, work, **k: decided.append(work) or real(*a, work=work, **k))
    for k in range(3):
        (folder / f"f{k}.npz").write_bytes((folder / "good.npz").read_bytes())
    inputs = [str(folder / f"f{k}.npz") for k in range(3)]
    lights = tp.load_light_variants(LIGHTS)
    relight_job.run_relight(inputs[:1], lights, folder / "out", fmt="npy", progress=False)
    relight_job.run_relight(inputs, lights, folder / "out", fmt="npy", progress=False)  # resumes: 2 to do
    fresh = folder / "fresh"
    relight_job.run_relight(inputs, lights, fresh, fmt="npy", progress=False)
    assert decided[1] == decided[-1] == 3 * 8 * 8 * 1  # 3 frames of 8x8, 1 light, done or not
    for k in range(3):
        assert (folder / "out" / f"f{k}.npy").read_bytes() == (fresh / f"f{k}.npy").read_bytes()


def test_a_failed_write_leaves_the_old_file_and_no_partial(tmp_path, monkeypatch):
    """Written beside the target and renamed: a write that fails half-way changes nothing."""
    from torchphong import image_io

    target = tmp_path / "image.npy"
    target.write_bytes(b"the previous image")

    def fails_half_way(f, array):
        f.write(b"half an image")
        raise OSError("no space left on device")

    monkeypatch.setattr(image_io.np, "save", fails_half_way)
    with pytest.raises(OSError, match="no space"):
        image_io.write_image(target, torch.zeros(3, 2, 2))
    assert target.read_bytes() == b"the previous image" and sorted(os.listdir(tmp_path)) == ["image.npy"]


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.float32, torch.float64])
@pytest.mark.parametrize("coefficients", [[0, 0, 1e-30], [1e-20, 0, 0], [0, 1e-25, 0]])
def test_light_gradients_stay_finite_at_the_smallest_attenuation_denominators(dtype, coefficients):
    """1 / x has the gradient -1 / x^2, which overflows float32 below x ~ 1e-19: it saturates."""
    gbuffer = tp.sphere_gbuffer(height=8, width=8).to(dtype=dtype)
    lights = tp.load_lights([{"type": "point", "position": [0, 0, 1.5], "color": 1e-12,
                              "attenuation": coefficients}])
    lights.point.learn("position")
    image = tp.relight(gbuffer, lights)
    image.float().sum().backward()
    assert torch.isfinite(lights.point.position.grad).all()
    if dtype != torch.float16:  # 1e-12 x 1e30 is beyond float16 (65504), whatever the code
        assert torch.isfinite(image).all()


NORMAL_TOLERANCE = {torch.float16: 2e-2, torch.bfloat16: 5e-2, torch.float32: 1e-6, torch.float64: 1e-12}


@pytest.mark.parametrize("dtype", sorted(NORMAL_TOLERANCE, key=str))
@pytest.mark.parametrize("scale", ["tiny", "1e-19", "1e19", "huge"])
def test_normals_of_any_finite_length_shade_as_unit_normals_in_both_forms(dtype, scale):
    """Scaled by their largest component before squaring: no overflow (beyond 1.8e19 in
    float32) and no underflow (below 1.1e-19), and the gradient (safe) and fast forms agree,
    from a thousand times the dtype's smallest normal number to a thousandth of its largest."""
    info = torch.finfo(dtype)
    length = {"tiny": info.tiny * 1e3, "huge": info.max / 1e3}[scale] if scale in ("tiny", "huge") else float(scale)
    if not info.tiny * 1e3 <= length <= info.max / 1e3:
        pytest.skip(f"{dtype} cannot hold a normal {scale} long")
    lights = tp.load_lights([{"type": "point", "position": [1, 1, 3], "color": 5}, {"type": "ambient", "color": 0.1}])
    gbuffer = tp.sphere_gbuffer(height=6, width=6, ka=(0.3,) * 3, ks=(0.5,) * 3, shininess=10.0).to(dtype=dtype)
    unit_image = tp.relight(gbuffer, lights, compile=False)
    for gradients in (False, True):
        normal = (gbuffer.normal.double() * length).to(dtype).requires_grad_(gradients)
        image = tp.relight(gbuffer.replace(normal=normal), lights, compile=False)
        torch.testing.assert_close(image.detach(), unit_image, rtol=0, atol=NORMAL_TOLERANCE[dtype])


def test_a_full_disk_while_writing_is_one_line(folder, capsys, monkeypatch):
    """An OSError while writing (a full disk, a read-only file system) is one line and exit 2;
    nothing partial is left."""
    from torchphong import image_io

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device", "out/good.npy")

    monkeypatch.setattr(image_io.np, "save", full)
    assert cli.main(["relight", "good.npz", "--lights", "lights.json", "-o", "out", "--format", "npy", "--quiet"]) == 2
    assert "No space left on device" in one_line_error(capsys, "relight")
    assert os.listdir(folder / "out") == []


@pytest.mark.parametrize("matrix", [np.zeros((4, 4)), np.full((4, 4), np.inf)], ids=["singular", "infinite"])
def test_an_exr_whose_world_to_camera_cannot_be_inverted_is_damaged(matrix, folder, capsys):
    OpenEXR = pytest.importorskip("OpenEXR")
    arrays = dict(np.load(folder / "good.npz"))
    channels = {f"P.{c}": arrays["position"][..., i] for i, c in enumerate("XYZ")}
    channels.update({f"N.{c}": arrays["normal"][..., i] for i, c in enumerate("XYZ")})
    channels["A"] = arrays["mask"][..., 0]
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              "worldToCamera": matrix.astype(np.float32)}
    OpenEXR.File(header, {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in channels.items()}).write(
        str(folder / "bad.exr"))
    assert cli.main(["relight", "bad.exr", "good.npz", "--lights", "lights.json", "-o", "out", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "bad.exr" in err and "worldToCamera" in err and "Traceback" not in err
    assert sorted(os.listdir(folder / "out")) == ["good.png"]


def test_a_truncated_exr_is_damaged(folder, capsys):
    (folder / "cut.exr").write_bytes(b"v/1\x01\x02\x00\x00\x00channels\x00chlist\x00")
    assert cli.main(["relight", "cut.exr", "good.npz", "--lights", "lights.json", "-o", "out", "--quiet"]) == 1
    assert "cut.exr" in capsys.readouterr().err
