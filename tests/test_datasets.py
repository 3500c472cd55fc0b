"""Relighting datasets made elsewhere: multi-channel EXR G-buffers by channel mapping,
streaming through a DataLoader with workers, random light variants per frame, damaged
frames skipped and reported.

Each EXR is written here from the same arrays as an ``.npz``, with the pass names of
Blender, Arnold and V-Ray; the float64 reference shades those arrays directly.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

import torchphong as tp
from torchphong._checks import DamagedFile
from torchphong.cli import main
from torchphong.exr_gbuffer import ChannelMapping, parse_mapping, resolve_channels
from torchphong.random_lights import RandomLights
from torchphong.relight_job import run_relight

from . import reference
from .conftest import random_gbuffer_arrays, random_lights_json, write_gbuffer_files

OpenEXR = pytest.importorskip("OpenEXR")

#: field -> the channel names each renderer's convention gives it.
BLENDER = {"position": ["ViewLayer.Position.X", "ViewLayer.Position.Y", "ViewLayer.Position.Z"],
           "normal": ["ViewLayer.Normal.X", "ViewLayer.Normal.Y", "ViewLayer.Normal.Z"],
           "kd": ["ViewLayer.DiffCol.R", "ViewLayer.DiffCol.G", "ViewLayer.DiffCol.B"],
           "ks": ["ViewLayer.GlossCol.R", "ViewLayer.GlossCol.G", "ViewLayer.GlossCol.B"],
           "mask": ["ViewLayer.Combined.A"], "depth": ["ViewLayer.Depth.Z"]}
ARNOLD = {"position": ["P.X", "P.Y", "P.Z"], "normal": ["N.X", "N.Y", "N.Z"],
          "kd": ["diffuse_albedo.R", "diffuse_albedo.G", "diffuse_albedo.B"], "mask": ["A"], "depth": ["Z"]}
VRAY = {"position": ["VRayWorldPositions.R", "VRayWorldPositions.G", "VRayWorldPositions.B"],
        "normal": ["VRayNormals.X", "VRayNormals.Y", "VRayNormals.Z"],
        "kd": ["VRayDiffuseFilter.R", "VRayDiffuseFilter.G", "VRayDiffuseFilter.B"], "mask": ["alpha"]}


def write_exr(path, arrays: dict, names: dict, header: dict | None = None, *, background=np.nan) -> None:
    """``arrays`` (``H x W x C``) as an EXR with channel ``names``; off-mask pixels hold ``background``."""
    covered = arrays["mask"][..., 0] > 0.5
    channels = {}
    for field, channel_names in names.items():
        for c, name in enumerate(channel_names):
            plane = arrays[field][..., c].astype(np.float32)
            if field != "mask":
                plane = np.where(covered, plane, np.float32(background))
            channels[name] = plane
    OpenEXR.File(dict({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, **(header or {})),
                 channels).write(str(path))


@pytest.fixture
def frame():
    rng = np.random.default_rng(3)
    arrays = random_gbuffer_arrays(rng, 5, 6)
    return arrays, random_lights_json(rng)


def _expected(arrays, lights, **fields):
    """The reference image, with only the fields an EXR carries (others take the defaults)."""
    defaults = {"ka": np.zeros_like(arrays["kd"]), "ks": np.zeros_like(arrays["kd"]),
                "shininess": np.ones_like(arrays["mask"])}
    return reference.shade_gbuffer(dict(arrays, **{k: defaults[k] for k in fields.get("absent", ())}), lights)


@pytest.mark.parametrize("names", [BLENDER, ARNOLD, VRAY], ids=["blender", "arnold", "vray"])
def test_default_pass_names_of_other_renderers(tmp_path, frame, names):
    arrays, lights = frame
    write_exr(tmp_path / "f.exr", arrays, names)
    mapping = ChannelMapping(eye=tuple(arrays["eye"].tolist()))
    gbuffer = tp.load_gbuffer(tmp_path / "f.exr", mapping)
    absent = [k for k in ("ka", "ks", "shininess") if k not in names]
    got = tp.relight(gbuffer, tp.load_lights(lights), compile=False)[0].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(got, _expected(arrays, lights, absent=absent), rtol=1e-4, atol=1e-5)
    assert torch.isfinite(gbuffer.position).all()  # the NaN background is not read
    if "depth" in names:
        np.testing.assert_allclose(gbuffer.depth[0, 0].numpy(), arrays["depth"][..., 0], rtol=1e-6)


@pytest.mark.parametrize("emission", ["ViewLayer.Emit", "emission", "VRaySelfIllumination"])
def test_an_emission_pass_is_ke(tmp_path, frame, emission):
    arrays, lights = frame
    ke = np.random.default_rng(5).uniform(0, 2, arrays["kd"].shape) * arrays["mask"]
    arrays = dict(arrays, ke=ke.astype(np.float32))
    write_exr(tmp_path / "f.exr", arrays, dict(BLENDER, ke=[f"{emission}.{c}" for c in "RGB"]))
    gbuffer = tp.load_gbuffer(tmp_path / "f.exr", ChannelMapping(eye=tuple(arrays["eye"].tolist())))
    got = tp.relight(gbuffer, tp.load_lights(lights), compile=False)[0].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(got, _expected(arrays, lights, absent=("ka", "shininess")), rtol=1e-4, atol=1e-5)


def test_eye_and_camera_space_from_the_header_or_the_mapping(tmp_path, frame):
    arrays, lights = frame
    rng = np.random.default_rng(0)
    rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rotation *= np.sign(np.linalg.det(rotation))
    camera_to_world = np.eye(4)
    camera_to_world[:3, :3], camera_to_world[:3, 3] = rotation, arrays["eye"]
    world_to_camera = np.linalg.inv(camera_to_world)
    camera = dict(arrays)
    camera["position"] = (arrays["position"] @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]) * arrays["mask"]
    camera["normal"] = arrays["normal"] @ rotation  # R^T n
    write_exr(tmp_path / "cam.exr", camera, ARNOLD, {"worldToCamera": np.ascontiguousarray(world_to_camera.T, dtype=np.float32)})
    expected = _expected(arrays, lights, absent=("ka", "ks", "shininess"))
    lights_t = tp.load_lights(lights)
    # Imath's worldToCamera in the header gives the eye and the transform.
    header_only = ChannelMapping(normal_space="camera", position_space="camera")
    got = tp.relight(tp.load_gbuffer(tmp_path / "cam.exr", header_only), lights_t, compile=False)
    np.testing.assert_allclose(got[0].permute(1, 2, 0).numpy(), expected, rtol=1e-4, atol=1e-5)
    # The mapping's camera_to_world (column vectors, as a scene's transform) does the same.
    write_exr(tmp_path / "plain.exr", camera, ARNOLD)
    mapping = parse_mapping({"normal_space": "camera", "position_space": "camera",
                             "camera_to_world": camera_to_world.tolist()})
    got = tp.relight(tp.load_gbuffer(tmp_path / "plain.exr", mapping), lights_t, compile=False)
    np.testing.assert_allclose(got[0].permute(1, 2, 0).numpy(), expected, rtol=1e-4, atol=1e-5)


def test_explicit_mapping_and_unsigned_normals_through_the_cli(tmp_path, frame):
    arrays, lights = frame
    encoded = dict(arrays, normal=(arrays["normal"] + 1) / 2 * arrays["mask"])
    names = {"position": ["pos.x", "pos.y", "pos.z"], "normal": ["nrm.x", "nrm.y", "nrm.z"],
             "kd": ["col.r", "col.g", "col.b"], "mask": ["cov"]}
    write_exr(tmp_path / "f.exr", encoded, names, background=0.0)
    mapping = {"channels": {"position": names["position"], "normal": names["normal"], "kd": names["kd"],
                            "mask": "cov"}, "normal_encoding": "unsigned", "eye": arrays["eye"].tolist()}
    (tmp_path / "mapping.json").write_text(json.dumps(mapping))
    (tmp_path / "lights.json").write_text(json.dumps(lights))
    assert main(["relight", str(tmp_path / "f.exr"), "--lights", str(tmp_path / "lights.json"), "--mapping",
                 str(tmp_path / "mapping.json"), "-o", str(tmp_path / "out"), "--format", "npy", "--quiet"]) == 0
    got = np.load(tmp_path / "out" / "f.npy")
    np.testing.assert_allclose(got, _expected(arrays, lights, absent=("ka", "ks", "shininess")), rtol=1e-4,
                               atol=1e-4)  # 1e-4: the normals went through (n + 1) / 2 in float32


def test_bad_exr_input_exits_2_naming_it_and_writes_nothing(tmp_path, frame, capsys):
    arrays, lights = frame
    (tmp_path / "lights.json").write_text(json.dumps(lights))
    write_exr(tmp_path / "nonormal.exr", arrays, {k: v for k, v in ARNOLD.items() if k != "normal"})
    write_exr(tmp_path / "two.exr", arrays, dict(BLENDER, kd=["Layer2.Normal.X", "Layer2.Normal.Y",
                                                              "Layer2.Normal.Z"]))
    (tmp_path / "mapping.json").write_text(json.dumps({"channels": {"kd": ["C.R", "C.G", "C.B"]},
                                                       "eye": [0, 0, 3]}))
    (tmp_path / "badkey.json").write_text(json.dumps({"chanels": {}}))
    cases = [(["nonormal.exr"], [], ["nonormal.exr", "no normal channels"]),
             (["nonormal.exr"], ["--mapping", "mapping.json"], ["'C.R'", "kd"]),
             (["two.exr"], [], ["several layers", "Layer2.Normal"]),
             (["nonormal.exr"], ["--mapping", "badkey.json"], ["badkey.json", "chanels"])]
    for files, extra, needles in cases:
        args = [str(tmp_path / f) for f in files] + ["--lights", str(tmp_path / "lights.json"), "-o",
                                                     str(tmp_path / "out")] + [str(tmp_path / e) if e.endswith(
                                                         ".json") else e for e in extra]
        assert main(["relight", *args]) == 2
        err = capsys.readouterr().err
        assert all(n in err for n in needles), (needles, err)
    write_exr(tmp_path / "noeye.exr", arrays, ARNOLD)
    assert main(["relight", str(tmp_path / "noeye.exr"), "--lights", str(tmp_path / "lights.json"), "-o",
                 str(tmp_path / "out")]) == 2
    assert '"eye"' in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.fixture
def dataset(tmp_path):
    """Twelve small frames (two sizes), a lights file with two variants and a random spec."""
    folder = tmp_path / "frames"
    write_gbuffer_files(folder, np.random.default_rng(11), [(4, 5) if i % 3 else (6, 3) for i in range(12)],
                        name="f{:02d}")
    spec = {"lights": [{"type": "ambient", "color": 0.05},
                       {"type": "point", "position": {"uniform": [[-3, 1, 2], [3, 4, 4]]},
                        "color": {"uniform": [0.5, 1.5]}, "attenuation": [1, 0, 0.05]},
                       {"type": "directional", "direction": {"choice": [[0, -1, -1], [1, -1, 0]]},
                        "diffuse": {"uniform": [[0.2, 0.2, 0.2], [0.6, 0.5, 0.4]]}}]}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    return tmp_path, sorted(folder.iterdir())


def _outputs(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_workers_give_the_same_outputs(dataset):
    root, files = dataset
    variants = [tp.load_lights(random_lights_json(np.random.default_rng(k))) for k in range(2)]
    for workers in (0, 2):
        summary = run_relight(files, variants, root / f"w{workers}", fmt="npy", workers=workers, batch_size=3,
                              progress=False, compile=False)
        assert summary.written == 24 and not summary.failed
    assert _outputs(root / "w0") == _outputs(root / "w2")


@pytest.mark.parametrize("workers, batch_size", [(0, 1), (1, 1), (2, 1), (2, 3)])
def test_a_job_holds_at_most_2n_plus_1_batches_of_frames(dataset, monkeypatch, workers, batch_size):
    """Frames read (in the reader processes) but not yet written never exceed
    ``(2 N + 1) x batch_size``, with writing slowed so the readers get as far ahead as the
    loader lets them."""
    import time

    from torchphong import relight_job

    root, files = dataset
    log = root / f"log_{workers}_{batch_size}"
    read_one, write_one = relight_job.FrameFiles.__getitem__, relight_job.write_image

    def logged_read(self, index):
        with open(log, "a") as f:
            f.write("r\n")
        return read_one(self, index)

    def slow_write(target, image):
        time.sleep(0.02)
        with open(log, "a") as f:
            f.write("w\n")
        write_one(target, image)

    monkeypatch.setattr(relight_job.FrameFiles, "__getitem__", logged_read)
    monkeypatch.setattr(relight_job, "write_image", slow_write)
    equal_sizes = [f for f in files if np.load(f)["mask"].shape == (4, 5, 1)]  # one size: full batches
    variant = [tp.load_lights(random_lights_json(np.random.default_rng(0)))]
    run_relight(equal_sizes, variant, root / "out", fmt="npy", workers=workers, batch_size=batch_size,
                progress=False, compile=False)
    events = log.read_text().split()
    assert events.count("r") == events.count("w") == len(equal_sizes)
    held = np.cumsum([1 if e == "r" else -1 for e in events])
    assert held.max() <= (2 * workers + 1) * batch_size, held.max()


def test_threads_change_no_output_and_are_restored(dataset):
    """One shading thread or two: the same bytes; torch's thread count afterwards as before."""
    root, files = dataset
    variants = [tp.load_lights(random_lights_json(np.random.default_rng(1)))]
    before = torch.get_num_threads()
    for threads in (1, 2):
        run_relight(files, variants, root / f"t{threads}", fmt="npy", threads=threads, progress=False,
                    compile=False)
        assert torch.get_num_threads() == before
    assert _outputs(root / "t1") == _outputs(root / "t2")
    with pytest.raises(tp.InputError, match="threads must be 1 or more"):
        run_relight(files, variants, root / "t0", fmt="npy", threads=0, progress=False)


@pytest.mark.parametrize("idle, workers, expected", [(None, 0, "all"), (2.0, 0, 2), (1.1, 0, 1), (0.2, 0, 1),
                                                     (2.0, 1, 1), (7.6, 2, "all-2"), (None, 1, "all-1")])
def test_a_job_shades_with_the_idle_cores_less_its_readers(monkeypatch, idle, workers, expected):
    from torchphong import _threads

    monkeypatch.setattr(_threads, "usable_cores", lambda: 8)
    monkeypatch.setattr(_threads, "idle_cores", lambda: idle)
    want = {"all": 8, "all-1": 7, "all-2": 6}.get(expected, expected)
    assert _threads.job_threads(workers) == want
    assert _threads.job_threads(workers, threads=3) == 3  # given: taken as it is


def test_idle_cores_are_read_from_the_machine():
    from torchphong import _threads

    idle = _threads.idle_cores(0.05)  # the machine's cores, of which this process may use some
    assert idle is None or 0.0 <= idle <= (os.cpu_count() or 1)


def test_random_variants_are_seeded_per_frame_and_resume(dataset):
    root, files = dataset
    spec = RandomLights.load(root / "spec.json", count=2, seed=5)
    run_relight(files, spec, root / "all", fmt="npy", batch_size=4, workers=2, progress=False, compile=False)
    outputs = _outputs(root / "all")
    assert len(outputs) == 12 * 2 * 2  # an image and its lights per frame and variant
    drawn = [json.loads(outputs[f"f00_{k}.lights.json"]) for k in range(2)]
    assert drawn[0] != drawn[1] and drawn[0] != json.loads(outputs["f01_0.lights.json"])
    # Each image is its frame shaded under the lights written beside it.
    arrays = dict(np.load(files[4]))
    np.testing.assert_allclose(np.load(root / "all" / "f04_1.npy"),
                               reference.shade_gbuffer(arrays, json.loads(outputs["f04_1.lights.json"])),
                               rtol=1e-4, atol=1e-5)
    # Reproducible whatever the order, the batching and the resumption: half, then the rest.
    run_relight(files[::2], spec, root / "resumed", fmt="npy", batch_size=1, progress=False, compile=False)
    summary = run_relight(files[::-1], spec, root / "resumed", fmt="npy", batch_size=2, progress=False,
                          compile=False)
    assert summary.written == 12 and summary.skipped == 12
    assert _outputs(root / "resumed") == outputs
    other_seed = RandomLights.load(root / "spec.json", count=2, seed=6)
    assert other_seed.draw("f00", 0) != spec.draw("f00", 0)


def damage_array(path, array: str, where: str = "end") -> None:
    """Overwrite 16 bytes of ``array``'s data in the ``.npz`` at ``path``: at the ``"start"`` (its
    header does not read), in the ``"middle"`` or at the ``"end"`` of its data (its header,
    and the archive's directory, still read; its data does not)."""
    import zipfile

    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo(f"{array}.npy")
    data = bytearray(path.read_bytes())
    # The local header: 30 bytes, then the name and the extra field, whose lengths it holds.
    offset = info.header_offset
    start = offset + 30 + int.from_bytes(data[offset + 26:offset + 28], "little") \
        + int.from_bytes(data[offset + 28:offset + 30], "little")
    at = {"start": start + 2, "middle": start + info.compress_size // 2, "end": start + info.compress_size - 16}[where]
    data[at:at + 16] = b"\xff" * 16  # in a deflate stream's middle, codes that do not decode
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("where", ["start", "middle", "end"])
@pytest.mark.parametrize("save", [np.savez, np.savez_compressed], ids=["stored", "deflated"])
def test_a_frame_whose_data_is_damaged_is_a_damaged_file(tmp_path, save, where):
    """Damaged past its headers (found when the data is read) or in them (found when they
    are): a DamagedFile naming the file, never an error from the zip or zlib reader."""
    arrays = random_gbuffer_arrays(np.random.default_rng(2), 64, 48)  # more than the zip reader's 4 kB reads
    save(tmp_path / "f.npz", **arrays)
    tp.load_gbuffer(tmp_path / "f.npz")
    damage_array(tmp_path / "f.npz", "position", where)
    if where != "start":
        assert tp.gbuffer.inspect_gbuffer(tmp_path / "f.npz") == (64, 48)  # the headers read
        named = r"f.npz: G-buffer data cannot be read \((BadZipFile|error): "
    else:
        named = r"f.npz: not a readable G-buffer .npz"
    with pytest.raises(DamagedFile, match=named):
        tp.load_gbuffer(tmp_path / "f.npz")


def test_a_job_reads_only_the_fields_its_shading_reads(tmp_path):
    """Under a diffuse directional light the stage reads normal, mask, kd (and ke, absent
    here): a frame whose
    ka, ks, shininess and position are NaN, and whose bary, depth and face_id data are
    damaged, relights as the sound frame does; under random lights every shading field
    is read, never depth, face_id or bary."""
    from torchphong.relight_job import Shader

    arrays = random_gbuffer_arrays(np.random.default_rng(4), 64, 48)
    arrays["bary"] = np.zeros((64, 48, 3), np.float32)
    np.savez(tmp_path / "sound.npz", **arrays)
    spoiled = dict(arrays, **{name: np.full_like(arrays[name], np.nan) for name in ("ka", "ks", "shininess", "position")})
    np.savez(tmp_path / "spoiled.npz", **spoiled)
    for name in ("bary", "depth", "face_id"):
        damage_array(tmp_path / "spoiled.npz", name, "middle")
    diffuse = [tp.load_lights([{"type": "directional", "direction": [0, 0, -1], "diffuse": 0.7}])]
    assert Shader(diffuse, {}).fields() == ("kd", "ke", "mask", "normal")
    for name in ("sound", "spoiled"):
        summary = run_relight([tmp_path / f"{name}.npz"], diffuse, tmp_path / "out", fmt="npy", progress=False)
        assert summary.written == 1 and not summary.failed
    assert np.array_equal(np.load(tmp_path / "out" / "sound.npy"), np.load(tmp_path / "out" / "spoiled.npy"))
    random = RandomLights([{"type": "point", "position": [0, 1, 3], "color": {"uniform": [0, 1]}}])
    assert Shader(random, {}).fields() == ("position", "normal", "ka", "kd", "ks", "shininess", "ke", "mask", "eye")
    with pytest.raises(DamagedFile, match="non-finite 'position'"):
        tp.load_gbuffer(tmp_path / "spoiled.npz", fields=("position", "normal"))


def test_damaged_frames_are_skipped_and_listed(dataset, capsys):
    root, files = dataset
    (root / "frames" / "f03.npz").write_bytes(b"not a zip at all")
    np.savez(root / "frames" / "f07.npz", **random_gbuffer_arrays(np.random.default_rng(7), 64, 48))
    damage_array(root / "frames" / "f07.npz", "position")  # its headers read, its data does not
    (root / "frames" / "zz.exr").write_bytes(b"\x76\x2f\x31\x01garbage")
    (root / "lights.json").write_text(json.dumps([{"type": "point", "position": [1, 2, 3], "color": 1}]))
    inputs = [str(p) for p in sorted((root / "frames").iterdir())]
    before = _outputs(root / "frames")
    status = main(["relight", str(root / "frames"), "--lights", str(root / "lights.json"), "-o", str(root / "out"), "--quiet",
                   "--format", "npy", "--workers", "2"])
    err = capsys.readouterr().err
    assert status == 1
    written = sorted(p.name for p in (root / "out").iterdir())
    assert written == [f"f{i:02d}.npy" for i in range(12) if i not in (3, 7)]
    assert "3 damaged input(s)" in err and all(name in err for name in ("f03.npz", "f07.npz", "zz.exr"))
    assert "f07.npz: G-buffer data cannot be read" in err  # its headers read: the data's check caught it
    assert _outputs(root / "frames") == before  # inputs only read
    assert sorted(p.name for p in root.iterdir()) == ["frames", "lights.json", "out", "spec.json"]  # nothing else
    # Nothing but damaged frames: an error, nothing written.
    assert main(["relight", inputs[3], "--lights", str(root / "lights.json"), "-o", str(root / "none")]) == 2
    assert not (root / "none").exists()


def test_random_spec_errors_name_the_key(tmp_path):
    bad = {"lights": [{"type": "point", "position": {"uniform": [[0, 0], [1, 1, 1]]}}]}
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(tp.InputError, match=r"lights\[0\].position.uniform"):
        RandomLights.load(tmp_path / "bad.json")
    with pytest.raises(tp.InputError, match="position"):
        RandomLights([{"type": "point", "position": {"choice": [[0, 0]]}}])


def test_resolve_channels_prefers_the_mapping():
    names = ["P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "custom.R", "custom.G", "custom.B"]
    mapping = parse_mapping({"channels": {"kd": ["custom.R", "custom.G", "custom.B"]}})
    assert resolve_channels(names, mapping, "f")["kd"] == ("custom.R", "custom.G", "custom.B")
    assert "mask" not in resolve_channels(names, ChannelMapping(), "f")  # then the normal's length decides


def test_multipart_exr_with_half_channels(tmp_path, frame):
    """Passes split over parts (each with its name) and stored as half floats are read."""
    arrays, lights = frame
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    parts = []
    for name, field, kind in (("normals", "normal", np.float16), ("positions", "position", np.float32)):
        channels = {f"{field}.{c}": arrays[field][..., i].astype(kind) for i, c in enumerate("XYZ")}
        parts.append(OpenEXR.Part(dict(header, name=name), channels, name))
    OpenEXR.File(parts).write(str(tmp_path / "parts.exr"))
    gbuffer = tp.load_gbuffer(tmp_path / "parts.exr", ChannelMapping(eye=tuple(arrays["eye"].tolist())))
    np.testing.assert_allclose(gbuffer.normal[0].permute(1, 2, 0).numpy(), arrays["normal"], atol=5e-4)  # half
    np.testing.assert_allclose(gbuffer.position[0].permute(1, 2, 0).numpy(), arrays["position"], atol=1e-7)
    # No mask pass: covered where the normal is non-zero.
    np.testing.assert_array_equal(gbuffer.mask[0, 0].numpy(), arrays["mask"][..., 0])
