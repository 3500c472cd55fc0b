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
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import torchphong as tp
from torchphong import cli
from torchphong._atomic import PARTIAL, remove_stale_partials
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
    (dict(eye=np.array([np.nan, 0, 3], np.float32)), "'eye' is not finite"),
])
def test_a_frame_with_bad_values_is_damaged_named_and_skipped(changes, named, folder, capsys):
    """Checked when the frame is read, before it is shaded: the others are written, exit 1."""
    bad = folder / "a_bad.npz"
    bad.write_bytes((folder / "good.npz").read_bytes())
    damage(bad, **changes)
    assert cli.main(["relight", str(bad), "good.npz", "--lights", "lights.json", "-o", "out", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert named in err and "a_bad.npz" in err
    assert sorted(os.listdir(folder / "out")) == ["good.png"]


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
    """Cameras that put corners at 1e300 pixels and beyond (their edge functions overflow):
    those triangles are not drawn; nothing sizes work by a NaN turned into an integer (such
    a frame once asked for tens of gigabytes)."""
    import resource

    document = scene_with(image={"width": 6, "height": 4}, antialias=antialias)
    document["camera"].update(camera)
    (tmp_path / "s.json").write_text(json.dumps(document))
    done = subprocess.run([sys.executable, "-m", "torchphong", "render", "s.json", "-o", "o.npy"], cwd=tmp_path,
                          capture_output=True, text=True,
                          preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (CHILD_MEMORY, CHILD_MEMORY)))
    assert done.returncode == 0, done.stderr
    assert np.isfinite(np.load(tmp_path / "o.npy")).all()


@settings(max_examples=300, deadline=None)
@given(value=JSON_VALUES)
def test_fuzzed_lights_files_load_or_raise_input_errors(value):
    try:
        tp.load_light_variants(value)
    except tp.InputError:
        pass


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


@pytest.mark.parametrize("mtl_line, obj_line, named", [
    ("newmtl m\nKd 1 1 1\n", "mtllib ../outside/lib.mtl", "material library"),
    ("newmtl m\nmap_Kd ../outside/tex.png\n", "mtllib lib.mtl", "texture"),
])
def test_mesh_files_name_only_files_in_their_folder_tree(mtl_line, obj_line, named, tmp_path, monkeypatch):
    """A mesh's material library and textures must lie beside it (or below), unless allowed."""
    from PIL import Image

    from torchphong.mesh import load_mesh_file

    (tmp_path / "outside").mkdir()
    (tmp_path / "asset").mkdir()
    for folder in ("outside", "asset"):
        (tmp_path / folder / "lib.mtl").write_text(mtl_line)
        Image.fromarray(np.full((2, 2, 3), 200, np.uint8)).save(tmp_path / folder / "tex.png")
    obj = tmp_path / "asset" / "quad.obj"
    obj.write_text(f"{obj_line}\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl m\nf 1/1 2/2 3/3\n")
    with pytest.raises(tp.InputError, match=f"names {named} .*outside its folder.*TORCHPHONG_ASSETS_ANYWHERE"):
        load_mesh_file(obj)
    monkeypatch.setenv("TORCHPHONG_ASSETS_ANYWHERE", "1")
    assert len(load_mesh_file(obj)) == 1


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
