"""``torchphong relight`` end to end: outputs, variants, resume, atomicity, bad input."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

import torchphong as tp
from torchphong.cli import DTYPES, main

from . import reference
from .conftest import TOLERANCE, gbuffer_from_arrays, random_gbuffer_arrays, random_lights_json


@pytest.fixture
def dataset(tmp_path):
    """Three G-buffer files (two sizes) and a lights file with every kind."""
    rng = np.random.default_rng(7)
    inputs = tmp_path / "in"
    inputs.mkdir()
    frames = {}
    for name, size in [("a", (6, 7)), ("b", (6, 7)), ("c", (4, 5))]:
        arrays = random_gbuffer_arrays(rng, *size)
        np.savez(inputs / f"{name}.npz", **arrays)
        frames[name] = arrays
    lights = random_lights_json(rng)
    (tmp_path / "lights.json").write_text(json.dumps(lights))
    return tmp_path, frames, lights


def _digests(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_relight_npy_matches_reference_and_leaves_inputs(dataset):
    root, frames, lights = dataset
    before = _digests(root / "in")
    args = [str(root / "in" / f"{n}.npz") for n in frames] + ["--lights", str(root / "lights.json"), "-o",
                                                              str(root / "out"), "--format", "npy", "--quiet",
                                                              "--batch-size", "2", "--background", "0.1,0.2,0.3"]
    assert main(["relight", *args]) == 0
    assert _digests(root / "in") == before
    assert sorted(p.name for p in (root / "out").iterdir()) == ["a.npy", "b.npy", "c.npy"]
    for name, arrays in frames.items():
        image = np.load(root / "out" / f"{name}.npy")
        assert image.dtype == np.float32 and image.shape == arrays["mask"].shape[:2] + (3,)
        expected = reference.shade_gbuffer(arrays, lights, background=(0.1, 0.2, 0.3))
        np.testing.assert_allclose(image, expected, rtol=1e-4, atol=1e-6)


def test_variants_png_resume_and_overwrite(dataset):
    root, frames, lights = dataset
    (root / "variants.json").write_text(json.dumps([lights, lights[:2]]))
    args = ["relight", str(root / "in" / "a.npz"), str(root / "in" / "c.npz"), "--lights",
            str(root / "variants.json"), "-o", str(root / "out"), "--quiet"]
    assert main(args) == 0
    names = sorted(p.name for p in (root / "out").iterdir())
    assert names == ["a_0.png", "a_1.png", "c_0.png", "c_1.png"]
    (root / "out" / "c_1.png").unlink()  # as if the run had stopped before it
    stamps = {p.name: p.stat().st_mtime_ns for p in (root / "out").iterdir()}
    assert main(args) == 0
    assert (root / "out" / "c_1.png").exists()
    assert all((root / "out" / n).stat().st_mtime_ns == t for n, t in stamps.items())
    assert main(args + ["--overwrite"]) == 0
    assert all((root / "out" / n).stat().st_mtime_ns != t for n, t in stamps.items())
    assert not [p for p in (root / "out").iterdir() if p.name.startswith(".")]


def test_png_is_srgb_of_the_linear_image(dataset):
    root, frames, lights = dataset
    out = root / "out"
    main(["relight", str(root / "in" / "a.npz"), "--lights", str(root / "lights.json"), "-o", str(out), "--quiet"])
    main(["relight", str(root / "in" / "a.npz"), "--lights", str(root / "lights.json"), "-o", str(out), "--quiet",
          "--format", "npy"])
    import kornia

    png = kornia.io.load_image(out / "a.png", kornia.io.ImageLoadType.RGB8)
    linear = torch.from_numpy(np.load(out / "a.npy")).permute(2, 0, 1)
    srgb = kornia.color.linear_rgb_to_rgb(linear.clamp(0, 1))
    assert (png.float() - srgb * 255).abs().max() <= 0.5 + 1e-3


@pytest.mark.parametrize("dtype", ["float16", "bfloat16", "float64"])
def test_dtypes(dataset, dtype):
    root, frames, lights = dataset
    out = root / dtype
    assert main(["relight", str(root / "in" / "a.npz"), "--lights", str(root / "lights.json"), "-o", str(out),
                 "--format", "npy", "--dtype", dtype, "--quiet"]) == 0
    # The reference sees the G-buffer as the dtype holds it; what is left is the output's rounding.
    rounded = {name: torch.from_numpy(np.asarray(value)).to(DTYPES[dtype]).double().numpy()
               if name != "face_id" else value for name, value in frames["a"].items()}
    expected = reference.shade_gbuffer(rounded, lights)
    rtol, atol = TOLERANCE[DTYPES[dtype]]
    np.testing.assert_allclose(np.load(out / "a.npy"), expected, rtol=rtol, atol=atol)


def test_exr_output(dataset):
    openexr = pytest.importorskip("OpenEXR")
    root, frames, lights = dataset
    out = root / "exr"
    assert main(["relight", str(root / "in" / "a.npz"), "--lights", str(root / "lights.json"), "-o", str(out),
                 "--format", "exr", "--quiet"]) == 0
    with openexr.File(str(out / "a.exr")) as exr:
        pixels = exr.channels()["RGB"].pixels
    assert pixels.dtype == np.float16 and pixels.shape == (6, 7, 3)
    np.testing.assert_allclose(pixels, reference.shade_gbuffer(frames["a"], lights), rtol=1e-3, atol=1e-4)


def _fails(capsys, args, *needles):
    assert main(["relight", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and all(n in err for n in needles), err


def test_bad_input_exits_2_and_writes_nothing(dataset, capsys):
    root, frames, lights = dataset
    out = root / "out"
    good = [str(root / "in" / "a.npz")]
    broken = dict(frames["b"])
    broken.pop("normal")
    np.savez(root / "no_normal.npz", **broken)
    mismatched = dict(frames["b"], kd=np.zeros((2, 2, 3), np.float32))
    np.savez(root / "mismatched.npz", **mismatched)
    _fails(capsys, good + [str(root / "no_normal.npz"), "--lights", str(root / "lights.json"), "-o", str(out)],
           "no_normal.npz", "'normal'")
    _fails(capsys, [str(root / "mismatched.npz"), "--lights", str(root / "lights.json"), "-o", str(out)],
           "mismatched.npz", "'kd'")
    _fails(capsys, good + [str(root / "missing.npz"), "--lights", str(root / "lights.json"), "-o", str(out)],
           "missing.npz")
    for bad_lights, needle in [([{"type": "torch", "position": [0, 0, 0]}], "unknown light type"),
                               ([{"type": "point"}], "'position'"),
                               ([{"type": "point", "position": [0, 0]}], "position"),
                               ([{"type": "point", "position": [0, 0, 0], "attenuation": [-1, 0, 0]}], "attenuation"),
                               ([{"type": "point", "position": [0, 0, float("nan")]}], "finite")]:
        (root / "bad.json").write_text(json.dumps(bad_lights))
        _fails(capsys, good + ["--lights", str(root / "bad.json"), "-o", str(out)], "bad.json", needle)
    _fails(capsys, good + ["--lights", str(root / "lights.json"), "-o", str(out), "--device", "cuda:7"], "cuda")
    (root / "other").mkdir()
    np.savez(root / "other" / "a.npz", **frames["a"])
    _fails(capsys, good + [str(root / "other" / "a.npz"), "--lights", str(root / "lights.json"), "-o", str(out)],
           "same outputs")
    assert not out.exists()


def test_python_m_help():
    done = subprocess.run([sys.executable, "-m", "torchphong", "relight", "--help"], capture_output=True, text=True,
                          env=dict(os.environ))
    assert done.returncode == 0 and "--lights" in done.stdout and "--overwrite" in done.stdout


def test_tp_relight_matches_cli_and_reference(dataset):
    root, frames, lights = dataset
    gbuffer = tp.load_gbuffer(root / "in" / "a.npz")
    image = tp.relight(gbuffer, tp.load_lights(root / "lights.json"))
    assert image.shape == (1, 3, 6, 7) and image.dtype == torch.float32
    np.testing.assert_allclose(image[0].permute(1, 2, 0).numpy(), reference.shade_gbuffer(frames["a"], lights),
                               rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(gbuffer_from_arrays(frames["a"]).position, gbuffer.position)


def test_stopped_run_leaves_no_partial_files_and_resumes(dataset):
    """SIGTERM mid-run leaves only whole images; the next run removes stale partials and finishes."""
    import signal
    import time

    root, frames, lights = dataset
    many = root / "many"
    many.mkdir()
    # Frames of 192 lights each (about 0.5 s a frame, eager): the nine left after the third
    # take seconds, time enough to stop the run between them on a busy machine.
    big = {name: array.astype(np.float32) for name, array in random_gbuffer_arrays(np.random.default_rng(8), 200,
                                                                                       200).items()}
    for i in range(12):
        np.savez(many / f"f{i:02d}.npz", **big)
    many_lights = root / "many_lights.json"
    many_lights.write_text(json.dumps(random_lights_json(np.random.default_rng(9), kinds=("point", "spot"), count=96)))
    out = root / "out"
    out.mkdir()
    (out / ".f00.99999.partial.npy").write_bytes(b"left by a killed run")
    command = [sys.executable, "-m", "torchphong", "relight", *sorted(str(p) for p in many.iterdir()), "--lights",
               str(many_lights), "-o", str(out), "--format", "npy", "--batch-size", "1", "--quiet"]
    eager = dict(os.environ, TORCHPHONG_COMPILE="0")  # eager frames are slow enough to stop mid-run
    process = subprocess.Popen(command, stderr=subprocess.PIPE, env=eager)
    while process.poll() is None and len(list(out.glob("f*.npy"))) < 3:  # the event: three whole outputs
        time.sleep(0.05)
    process.send_signal(signal.SIGTERM)
    assert process.wait() == 128 + signal.SIGTERM  # stopped mid-run, by the signal
    assert not list(out.glob(".*partial*"))
    done = list(out.glob("f*.npy"))
    assert 3 <= len(done) < 12
    for written in done:
        assert np.load(written).shape == (200, 200, 3)  # whole files only
    assert subprocess.run(command, capture_output=True, env=eager).returncode == 0
    assert len(list(out.glob("f*.npy"))) == 12 and not list(out.glob(".*"))
